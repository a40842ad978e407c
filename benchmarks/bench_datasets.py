"""Dataset speed: KITTI scan load + voxelisation, cold and from the scan cache; 10 m pair-list generation.

    .venv/bin/python benchmarks/bench_datasets.py [--kitti ../shared/data/kitti] [--repeats 5]

Uses the real scans of the shared KITTI slice (sequence 00, frames 0-5) and its pose files for 08-10. "Cold"
is a first run: read the raw .bin, hash it for the cache key, voxelise (Open3D, 0.3 m), write the entry; the raw
file itself is in the OS page cache after the first repeat, so cold times are CPU-bound, not disk-bound. "Warm"
is a later run: one stat per scan and the prepared entry read back. The pair list is the kitti-10m split from
poses alone (reading 3 pose files, the walk, the relative poses) plus writing the file.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regbench.datasets import pairlist  # noqa: E402
from regbench.datasets.kitti import KittiDataset, KittiParams  # noqa: E402
from regbench.datasets.scan_cache import ScanCache, ScanParams, load_prepared, preprocess  # noqa: E402
from regbench.errors import DataWarning  # noqa: E402
from regbench.split import Split  # noqa: E402


def _ms(samples: list[float]) -> str:
    return f"{statistics.median(samples) * 1e3:8.1f} ms (min {min(samples) * 1e3:.1f})"


def bench_scans(kitti: Path, repeats: int) -> None:
    warnings.simplefilter("ignore", DataWarning)
    ds = KittiDataset(KittiParams(sequences=("00",)), data_root=kitti)
    frames = ds.frame_ids("00")
    params = ScanParams(voxel_m=0.3)
    raw, prep, cold, warm = [], [], [], []
    points_in = points_out = 0
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            cache = ScanCache(Path(tmp))
            for f in frames:
                t = time.perf_counter()
                cloud = ds.load("00", f)
                raw.append(time.perf_counter() - t)
                t = time.perf_counter()
                out = preprocess(cloud, params)
                prep.append(time.perf_counter() - t)
                points_in, points_out = len(cloud), len(out)
            for f in frames:
                t = time.perf_counter()
                load_prepared(ds, "00", f, params, cache)
                cold.append(time.perf_counter() - t)
            for f in frames:
                t = time.perf_counter()
                load_prepared(ds, "00", f, params, ScanCache(Path(tmp)))  # a new process: no memory of the last
                warm.append(time.perf_counter() - t)
    print(f"KITTI scan ({len(frames)} real scans x {repeats}, ~{points_in} -> ~{points_out} points at 0.3 m), per scan:")
    print(f"  raw read (np.fromfile)                  {_ms(raw)}")
    print(f"  voxelise 0.3 m (Open3D)                 {_ms(prep)}")
    print(f"  cold: read + hash + voxelise + write    {_ms(cold)}")
    print(f"  warm: from the scan cache               {_ms(warm)}")


def bench_pairs(kitti: Path, repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "kitti"
        (root / "poses").mkdir(parents=True)
        for seq in ("08", "09", "10"):  # pose files linked; 00's calib.txt stands in (pairs depend on poses only)
            (root / "poses" / f"{seq}.txt").symlink_to(kitti / "poses" / f"{seq}.txt")
            (root / "sequences" / seq).mkdir(parents=True)
            (root / "sequences" / seq / "calib.txt").symlink_to(kitti / "sequences" / "00" / "calib.txt")
        build, write = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            split = Split("kitti-10m", {"gt.refine": "none"}, data_root=root, poses_only=True)
            entries = split.entries()
            build.append(time.perf_counter() - t)
            t = time.perf_counter()
            pairlist.write(Path(tmp) / "kitti-10m.pairs", entries, ["split: kitti-10m"])
            write.append(time.perf_counter() - t)
        back = time.perf_counter()
        assert len(pairlist.read(Path(tmp) / "kitti-10m.pairs")) == len(entries)
        read_s = time.perf_counter() - back
    print(f"KITTI 10 m pair list, sequences 08-10 from poses alone ({len(entries)} pairs, x {repeats}):")
    print(f"  read poses + walk + relative poses      {_ms(build)}")
    print(f"  write the pair-list file                {_ms(write)}")
    print(f"  read it back                            {read_s * 1e3:8.1f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if not (args.kitti / "sequences" / "00" / "velodyne").is_dir():
        sys.exit(f"no KITTI slice at {args.kitti} (pass --kitti)")
    bench_scans(args.kitti, args.repeats)
    bench_pairs(args.kitti, args.repeats)


if __name__ == "__main__":
    main()
