"""A spinning multi-beam LiDAR modelled on KITTI's Velodyne HDL-64E, ray-cast with Open3D.

The HDL-64E has two laser blocks: the upper one covers +2.0 to -8.33 degrees in steps of about 1/3 degree,
the lower one -8.83 to -24.9 degrees in steps of about 1/2 degree. Any beam count keeps that layout, half
the beams in each block. Points come out in the sensor frame (x forward, y left, z up), column by column
as the head spins clockwise seen from above, starting behind the car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .meshes import Mesh, to_o3d
from .scene import LABEL, REFLECTIVITY
from .texture import displaced_range, displacement

UPPER_BLOCK_DEG = (2.0, -8.33)
LOWER_BLOCK_DEG = (-8.83, -24.9)
NO_HIT = len(REFLECTIVITY)  # material id of a ray that hit nothing
# The lasers do not sit at the sensor's origin: each block fires from its own height in the head (HDL-64E
# calibrations give vertical offsets of about 0.2 m for the upper block and 0.15 m for the lower one). So the
# lowest lasers meet the ground ~9 % further out than from the origin, as KITTI's near-ground returns show.
BLOCK_HEIGHT_M = (0.20, 0.15)
# The ego car in the sensor frame (KITTI's Passat, the sensor 1.73 m up on its roof rack): (min xyz, max xyz) of
# its body; the lowest lasers end on the bonnet and the boot ahead and behind.
EGO_BOXES_M = (((-2.2, -0.92, -1.53), (2.1, 0.92, -0.85)),)


def ego_blocked(origins: np.ndarray, directions: np.ndarray, boxes=EGO_BOXES_M) -> np.ndarray:
    """(R,) True for the rays (sensor frame) that meet one of the ``boxes`` (slab test)."""
    blocked = np.zeros(len(directions), dtype=bool)
    d = np.where(np.abs(directions) < 1e-9, 1e-9, directions).astype(np.float64)
    for lo, hi in boxes:
        t0, t1 = (np.asarray(lo) - origins) / d, (np.asarray(hi) - origins) / d
        near, far = np.minimum(t0, t1).max(axis=1), np.maximum(t0, t1).min(axis=1)
        blocked |= (far >= np.maximum(near, 0.0))
    return blocked


def beam_elevations(beams: int) -> np.ndarray:
    """(beams,) elevation angles in degrees, top beam first, in the HDL-64E's two-block layout."""
    upper = beams // 2
    return np.concatenate([np.linspace(*UPPER_BLOCK_DEG, upper), np.linspace(*LOWER_BLOCK_DEG, beams - upper)])


class Targets:
    """An Open3D raycasting scene of per-material meshes, remembering each geometry's material.

    Args:
        meshes: material id -> mesh.
        owners: material id -> (T,) an instance id per triangle (moving agents); 0 where absent.
    """

    def __init__(self, meshes: dict[int, Mesh], owners: dict[int, np.ndarray] | None = None):
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        materials, owner_parts, offsets, start = [], [], [], 0
        for material, mesh in meshes.items():
            gid = self.scene.add_triangles(to_o3d(mesh))
            if gid != len(materials):  # geometry ids are handed out 0, 1, 2, ... in a fresh scene
                raise RuntimeError(f"unexpected Open3D geometry id {gid}")
            materials.append(material)
            owner = (owners or {}).get(material)
            owner_parts.append(np.zeros(len(mesh[1]), np.int64) if owner is None else owner + 1)
            offsets.append(start)
            start += len(mesh[1])
        self.material = np.array(materials + [NO_HIT], dtype=np.int64)
        self.offset = np.array(offsets + [0], dtype=np.int64)
        self.owner = np.concatenate(owner_parts + [np.zeros(1, np.int64)])

    def cast(self, rays) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cast an Open3D (N, 6) ray tensor: hit distance, material id, world normal and owner per ray."""
        hits = self.scene.cast_rays(rays)
        t = hits["t_hit"].numpy()
        gid = hits["geometry_ids"].numpy().astype(np.int64)
        gid = np.where(gid >= len(self.material) - 1, len(self.material) - 1, gid)  # INVALID_ID -> no hit
        prim = np.where(np.isfinite(t), hits["primitive_ids"].numpy().astype(np.int64), 0)
        owner = self.owner[np.minimum(self.offset[gid] + prim, len(self.owner) - 1)]
        owner = np.where(gid == len(self.material) - 1, 0, owner)
        return t, self.material[gid], hits["primitive_normals"].numpy(), owner


@dataclass(frozen=True)
class Scan:
    """One sweep in the sensor frame: (N, 3) float32 points, (N,) float32 intensity in [0, 1], and (N,)
    uint32 SemanticKITTI-style labels (class id in the low 16 bits, moving-agent instance in the high 16)."""

    points: np.ndarray
    intensity: np.ndarray
    label: np.ndarray


class Sensor:
    """Beam layout, ray directions and the return model (noise, dropouts, intensity).

    Args:
        beams: number of lasers.
        azimuth_step_deg: horizontal angle between firings.
        max_range_m: returns beyond this are lost.
        range_sigma_m: standard deviation of the range noise.
    """

    def __init__(self, beams: int = 64, azimuth_step_deg: float = 0.17, max_range_m: float = 120.0,
                 range_sigma_m: float = 0.02):
        self.beams, self.max_range_m, self.range_sigma_m = beams, max_range_m, range_sigma_m
        self.elevations_deg = beam_elevations(beams)
        columns = int(round(360.0 / azimuth_step_deg))
        azimuth = np.pi - 2 * np.pi * np.arange(columns) / columns  # clockwise from straight behind
        el = np.radians(self.elevations_deg)
        az, el = np.meshgrid(azimuth, el, indexing="ij")  # column-major firing order
        self.directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
        self.directions = self.directions.reshape(-1, 3).astype(np.float32)
        beam = np.tile(np.arange(beams), columns)
        height = np.where(np.arange(beams) < beams // 2, *BLOCK_HEIGHT_M)[beam]
        origins = np.c_[np.zeros((len(beam), 2)), height]
        fired = ~ego_blocked(origins, self.directions)  # the others end on the ego car
        self.directions, self.origins = self.directions[fired], origins[fired].astype(np.float32)

    @property
    def rays_per_scan(self) -> int:
        return len(self.directions)

    def scan(self, pose: np.ndarray, static: Targets, dynamic: Targets | None, rng: np.random.Generator) -> Scan:
        """Fire every beam once from ``pose`` (world <- sensor) and keep the returns that survive.

        The random draws have a fixed size per sweep, so a frame's noise does not depend on what was hit.
        """
        import open3d as o3d

        R, origin = pose[:3, :3].astype(np.float32), pose[:3, 3].astype(np.float32)
        dirs_world = self.directions @ R.T
        starts = origin + self.origins @ R.T
        rays = o3d.core.Tensor(np.concatenate([starts, dirs_world], axis=1))
        t, material, normal, owner = static.cast(rays)
        if dynamic is not None:
            t_dyn, mat_dyn, normal_dyn, owner_dyn = dynamic.cast(rays)
            closer = t_dyn < t
            t = np.where(closer, t_dyn, t)
            material = np.where(closer, mat_dyn, material)
            normal = np.where(closer[:, None], normal_dyn, normal)
            owner = np.where(closer, owner_dyn, owner)

        t = np.array(t, dtype=np.float32)
        static_hit = np.isfinite(t)
        if dynamic is not None:
            static_hit &= ~closer
        # world-fixed relief of the static surfaces (texture.py): the hit moves along its ray
        k = np.flatnonzero(static_hit)
        if len(k):
            world = starts[k] + t[k, None] * dirs_world[k]
            delta = displacement(material[k], world, normal[k])
            t[k] = displaced_range(t[k], delta, normal[k], dirs_world[k])
        n = len(t)
        noise = rng.standard_normal(n, dtype=np.float32)
        speckle = rng.standard_normal(n, dtype=np.float32)
        draw = rng.random(n, dtype=np.float32)
        hit = np.isfinite(t)
        t = np.where(hit, t, 0.0).astype(np.float32)
        cos = np.clip(np.abs(np.einsum("ij,ij->i", normal, dirs_world)), 1e-3, 1.0)
        refl = np.append(REFLECTIVITY, 0.0)[material]
        near = t / self.max_range_m
        # Returns are lost at grazing incidence (the beam smears over the surface), far away and on dark or
        # specular surfaces (too little light comes back), and now and then for no visible reason.
        p_graze = np.clip((0.1 - cos) / 0.1, 0.0, 1.0) ** 1.5
        p_far = 0.8 * near ** 3 * (1.0 - refl)
        p_dark = 0.3 * np.clip((0.15 - refl) / 0.15, 0.0, 1.0)
        keep_p = 0.96 * (1.0 - p_graze) * (1.0 - p_far) * (1.0 - p_dark)
        r = t + self.range_sigma_m * noise
        keep = hit & (draw < keep_p) & (r > 0.5) & (r <= self.max_range_m)
        intensity = refl * (0.3 + 0.7 * cos) * (1.0 - 0.3 * near) * (1.0 + 0.05 * speckle)
        label = np.append(LABEL, 0)[material] | (np.minimum(owner, 0xFFFF).astype(np.uint32) << 16)
        return Scan(
            points=(self.origins[keep] + self.directions[keep] * r[keep, None]).astype(np.float32),
            intensity=np.clip(intensity[keep], 0.0, 1.0).astype(np.float32),
            label=label[keep].astype(np.uint32),
        )
