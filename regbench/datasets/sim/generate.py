"""Simulate sequences and cache them in KITTI's own layout, atomically, so the KITTI reader serves them.

    <cache>/sim/v<SIM_VERSION>-<params hash>/
        params.json                     the parameters, for people
        poses/XX.txt                    cam0 poses P_k = Tr @ W_k @ inv(Tr)
        sequences/XX/velodyne/NNNNNN.bin
        sequences/XX/labels/NNNNNN.label SemanticKITTI-style uint32 labels (class | moving instance << 16)
        sequences/XX/calib.txt, times.txt
        sequences/XX/DONE               the manifest, written last

A sequence is built in a private folder next to its final place and renamed into it when complete, so a
reader (or a second process generating the same cache) never sees half a sequence; a folder without DONE
is an interrupted run of an older layout and is rebuilt.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import se3
from ...errors import DataError
from ..kitti import write_bin, write_calib_tr, write_poses
from .params import SimParams
from .scene import Scene, StreetGrid, Terrain
from .sensor import Scan, Sensor, Targets
from .temporaries import before_publish, remove_abandoned, remove_abandoned_files, writing
from .trajectory import MAX_SPEED, Trajectory, drive
from .world import build_scene

# The simulated world's version: part of the cache folder and of every sim split's identity (run fingerprints,
# training fingerprints), so scans, runs and weights of another world are never mixed with this one's.
# 1: box city on a wide-street grid, straight drives. 2: residential streets, front-yard hedges/fences/walls,
# world-fixed ground and facade relief, lane wander and suspension sway, ego-car occlusion, 80 m range.
SIM_VERSION = 2
DT_S = 0.1
MOUNT_HEIGHT_M = 1.73
DONE = "DONE"
NO_GENERATE_VAR = "REGBENCH_SIM_NO_GENERATE"  # set in a sweep's Ray workers: read the driver's sequences, never simulate
# Velodyne -> cam0 as in KITTI: x-forward/y-left/z-up to x-right/y-down/z-forward, plus a small lever arm.
TR_VELO_TO_CAM = se3.make_T(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), [-0.004, -0.076, -0.272])


def cache_root(data_root: Path | None = None) -> Path:
    """``data_root`` if given, else ``$REGBENCH_CACHE``, else ``~/.cache/regbench``."""
    root = data_root or os.environ.get("REGBENCH_CACHE") or Path.home() / ".cache" / "regbench"
    return Path(root).expanduser()


def params_root(params: SimParams, data_root: Path | None = None) -> Path:
    """The folder of every sequence simulated with ``params`` by this simulator version."""
    return cache_root(data_root) / "sim" / f"v{SIM_VERSION}-{params.cache_key()}"


def sequence_name(index: int) -> str:
    return f"{index:02d}"


def is_complete(root: Path, seq: str) -> bool:
    return (root / "sequences" / seq / DONE).is_file()


@dataclass
class World:
    """A sequence's scene, ego trajectory and sensor, before any ray is cast."""

    scene: Scene
    trajectory: Trajectory
    sensor: Sensor
    entropy: list[int]


def build_world(params: SimParams, index: int) -> World:
    """Plan sequence ``index``: streets and relief, then the drive, then the scene around the drive."""
    entropy = params.scene_entropy(index)
    bound = float(np.clip(params.frames * MAX_SPEED * DT_S, 150.0, 300.0))
    grid = StreetGrid.random(np.random.default_rng([*entropy, 1]), bound + params.max_range_m + 150.0)
    terrain = Terrain.random(np.random.default_rng([*entropy, 2]))
    trajectory = drive(grid, terrain, params.frames, np.random.default_rng([*entropy, 3]), bound, DT_S, MOUNT_HEIGHT_M)
    xy = trajectory.poses[:, :2, 3]
    margin = params.max_range_m + 10.0
    extent = (xy[:, 0].min() - margin, xy[:, 0].max() + margin, xy[:, 1].min() - margin, xy[:, 1].max() + margin)
    scene = build_scene([*entropy, 4], grid, terrain, tuple(float(v) for v in extent), params.dynamic)
    sensor = Sensor(params.beams, params.azimuth_step_deg, params.max_range_m)
    return World(scene, trajectory, sensor, entropy)


def simulate(world: World) -> Iterator[Scan]:
    """The scans of the sequence, frame by frame; moving agents are re-posed for every sweep."""
    static = Targets(world.scene.static)
    agents = world.scene.agents
    for frame, pose in enumerate(world.trajectory.poses):
        dynamic = None
        if agents is not None:
            meshes, owners = agents.meshes(frame * DT_S, pose[:2, 3], world.sensor.max_range_m)
            dynamic = Targets(meshes, owners) if meshes else None
        rng = np.random.default_rng([*world.entropy, 5, frame])
        yield world.sensor.scan(pose, static, dynamic, rng)


def prepare_sequences(params: SimParams, root: Path,
                      progress: Callable[[int, int], None] | None = None) -> None:
    """Generate every sequence of ``params`` that ``root`` lacks; ``progress(done, total)`` counts frames."""
    names = [sequence_name(k) for k in range(params.sequences)]
    missing = [k for k, name in enumerate(names) if not is_complete(root, name)]
    total = params.sequences * params.frames
    done = total - len(missing) * params.frames
    if progress:
        progress(done, total)
    if not missing:
        return
    if os.environ.get(NO_GENERATE_VAR) == "1":  # a sweep's cluster worker: the driver generated them, elsewhere
        import socket

        raise DataError(f"the simulated sequences are not in {root} on host {socket.gethostname()}: the driver "
                        f"generated them in its own cache; put $REGBENCH_CACHE on a filesystem every node sees, "
                        f"or add --ship-data")
    root.mkdir(parents=True, exist_ok=True)
    # what a killed generation left (100+ MB a sequence); never a folder that a live process is still writing
    remove_abandoned(root / "sequences")
    remove_abandoned_files(root / "poses")
    remove_abandoned_files(root)
    _write_atomic(root / "params.json", _json({"sim_version": SIM_VERSION, **_shaping(params)}))
    for k in missing:
        def step(frame: int, base: int = done) -> None:
            if progress:
                progress(base + frame + 1, total)

        write_sequence(params, k, root, step)
        done += params.frames


def write_sequence(params: SimParams, index: int, root: Path, on_frame: Callable[[int], None] | None = None) -> None:
    """Simulate sequence ``index`` into a private folder, then move it into place (or drop it if a
    concurrent run got there first)."""
    seq = sequence_name(index)
    final = root / "sequences" / seq
    tmp = root / "sequences" / f".tmp-{seq}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        with writing(tmp):
            _write_sequence_into(tmp, params, index, root, final, on_frame)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_sequence_into(tmp: Path, params: SimParams, index: int, root: Path, final: Path,
                         on_frame: Callable[[int], None] | None) -> None:
    seq = sequence_name(index)
    (tmp / "velodyne").mkdir()
    (tmp / "labels").mkdir()
    world = build_world(params, index)
    counts = []
    for frame, scan in enumerate(simulate(world)):
        write_bin(tmp / "velodyne" / f"{frame:06d}.bin", scan.points, scan.intensity)
        scan.label.tofile(tmp / "labels" / f"{frame:06d}.label")
        counts.append(len(scan.points))
        if on_frame:
            on_frame(frame)
    write_calib_tr(tmp / "calib.txt", TR_VELO_TO_CAM)
    (tmp / "times.txt").write_text("".join(f"{k * DT_S:.6e}\n" for k in range(params.frames)))
    cam = TR_VELO_TO_CAM[None] @ world.trajectory.poses @ se3.inv(TR_VELO_TO_CAM)[None]
    (root / "poses").mkdir(exist_ok=True)
    pose_tmp = root / "poses" / f".{seq}.txt.tmp{os.getpid()}"
    write_poses(pose_tmp, cam)
    os.replace(pose_tmp, root / "poses" / f"{seq}.txt")
    manifest = {"sim_version": SIM_VERSION, "sequence": seq, "scene_entropy": world.entropy,
                "params": _shaping(params), "frames": params.frames, "points": counts,
                "rays_per_scan": world.sensor.rays_per_scan, "static_triangles": world.scene.triangle_count()}
    (tmp / DONE).write_text(_json(manifest))
    before_publish(tmp)
    _publish(tmp, final)


def _publish(tmp: Path, final: Path) -> None:
    for _ in range(3):
        try:
            os.rename(tmp, final)
            return
        except OSError:
            if is_complete(final.parent.parent, final.name):
                return  # another process finished the same (byte-identical) sequence first
            # An incomplete folder from an interrupted run: move it aside in one step, then delete it.
            stale = final.with_name(f".stale-{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
            try:
                os.rename(final, stale)
            except FileNotFoundError:
                pass
            shutil.rmtree(stale, ignore_errors=True)
    raise DataError(f"could not move the simulated sequence into {final}")


def _shaping(params: SimParams) -> dict:
    return {k: v for k, v in dataclasses.asdict(params).items() if k != "sequences"}


def _json(obj: dict) -> str:
    return json.dumps(obj, indent=1, sort_keys=True) + "\n"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
