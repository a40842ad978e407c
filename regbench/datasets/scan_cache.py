"""Preprocessed scans (range crop + voxel grid), cached on disk by file content and parameters.

    <cache>/scans/v2/ab/<entry key>.npz     points (N, 3) float32 [+ attr_<name> (N,) per attribute], atomically
    <cache>/scans/v2/stat/<stat key>        the content hash of one raw file, by (path, inode, size, mtime)

An entry's key is sha256 of (raw file content hash, reader, parameters): a renamed or copied dataset hits the
same entries, an edited scan misses. The content hash of a file is computed once (while the file is read
anyway) and remembered by its stat, so a second run reads no raw scan at all. Every file is written to a private
temporary name, flushed, and renamed into place, so a run killed mid-write leaves no entry, only a temporary that
nobody reads; an entry that fails to load (a damaged disk) is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import files
from ..core import Cloud
from ..errors import ConfigError, DataError
from .roots import cache_root

# v2: every attribute is stored (v1 kept only intensity, so a crop-only entry lost ring / time on a cache hit)
CACHE_VERSION = 2
ATTR = "attr_"


@dataclass(frozen=True)
class ScanParams:
    """How scans are prepared before perturbations and methods see them (0 = off).

    Attributes:
        voxel_m: voxel-grid edge; each occupied voxel becomes the mean of its points (and of their intensity).
        crop_range_m: drop points farther than this from the sensor, before the voxel grid.
        cache: keep prepared scans in the scan cache.
    """

    voxel_m: float = 0.0
    crop_range_m: float = 0.0
    cache: bool = True

    def __post_init__(self) -> None:
        if self.voxel_m < 0 or self.crop_range_m < 0:
            raise ConfigError(f"scans: voxel_m and crop_range_m must be >= 0, got {self.voxel_m}, {self.crop_range_m}")

    @property
    def active(self) -> bool:
        return self.voxel_m > 0 or self.crop_range_m > 0


def preprocess(cloud: Cloud, p: ScanParams) -> Cloud:
    """Crop then voxelise (Open3D's voxel grid, centroid per voxel); intensity is averaged per voxel too."""
    if p.crop_range_m > 0:
        cloud = cloud.select(np.linalg.norm(cloud.points, axis=1) <= p.crop_range_m)
    if p.voxel_m <= 0 or len(cloud) == 0:
        return cloud
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points.astype(np.float64)))
    intensity = cloud.attrs.get("intensity")
    if intensity is not None:  # ride along in the colour channel, which the voxel grid averages
        colors = np.zeros((len(cloud), 3))
        colors[:, 0] = intensity
        pcd.colors = o3d.utility.Vector3dVector(colors)
    down = pcd.voxel_down_sample(p.voxel_m)
    attrs = {"intensity": np.asarray(down.colors)[:, 0].astype(np.float32)} if intensity is not None else {}
    return Cloud(np.asarray(down.points), attrs)


class ScanCache:
    """Prepared scans keyed by raw content and parameters (see the module docstring)."""

    def __init__(self, root: Path | None = None):
        self.root = Path(root) if root else cache_root() / "scans" / f"v{CACHE_VERSION}"

    def content_hash(self, path: Path) -> str:
        """sha256 of a file's bytes, remembered by (path, inode, size, mtime) so that it is read only once."""
        path = Path(path).resolve()
        try:
            st = path.stat()
        except FileNotFoundError:  # the same one-line error the readers give, not a traceback
            raise DataError(f"scan file not found: {path}") from None
        stat_id = f"{path}|{st.st_dev}|{st.st_ino}|{st.st_size}|{st.st_mtime_ns}"
        memo = self.root / "stat" / hashlib.sha256(stat_id.encode()).hexdigest()
        try:
            digest = memo.read_text().strip()
            if len(digest) == 64:
                return digest
        except OSError:
            pass
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        digest = h.hexdigest()
        atomic_write(memo, lambda tmp: tmp.write_text(digest))
        return digest

    def key(self, path: Path, reader: str, params: ScanParams) -> str:
        p = {k: v for k, v in asdict(params).items() if k != "cache"}
        text = json.dumps({"content": self.content_hash(path), "reader": reader, "params": p}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def get(self, path: Path, reader: str, params: ScanParams, make: Callable[[], Cloud]) -> Cloud:
        """The prepared scan of ``path``: from the cache, else ``make()`` (which reads and prepares it) and store.

        ``reader`` names how the raw file is parsed (e.g. ``kitti-bin4``), so that two readers of one file never
        share an entry."""
        entry = self._entry(self.key(path, reader, params))
        cloud = self._load(entry)
        if cloud is None:
            cloud = make()
            self._store(entry, cloud)
        return cloud

    def _entry(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    @staticmethod
    def _load(entry: Path) -> Cloud | None:
        try:
            with np.load(entry) as data:
                attrs = {name[len(ATTR):]: data[name] for name in data.files if name.startswith(ATTR)}
                return Cloud(data["points"], attrs)
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None  # damaged: rebuilt and replaced by the caller

    @staticmethod
    def _store(entry: Path, cloud: Cloud) -> None:
        # every attribute, as it is: a hit must give back exactly what the miss returned
        arrays = {"points": cloud.points, **{ATTR + name: np.asarray(v) for name, v in cloud.attrs.items()}}

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)

        atomic_write(entry, write)


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write through ``write(tmp)`` to a private temporary, fsync it, and rename it onto ``path`` (a cache entry
    must survive a crash of the machine, not only of the process)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    files.atomic_write(path, write, fsync=True)


def load_prepared(dataset, seq: str, frame: int, params: ScanParams, cache: ScanCache | None = None) -> Cloud:
    """Scan ``frame`` of ``seq``, validated and prepared by ``params``, through the cache when the dataset can
    name the scan's file (``dataset.scan_path``) and ``params.cache`` is on."""
    what = f"scan {seq}/{frame:06d}"

    def make() -> Cloud:
        return preprocess(dataset.load(seq, frame).validate(what), params)

    if not params.active:
        return dataset.load(seq, frame).validate(what)
    path = dataset.scan_path(seq, frame)
    if not params.cache or path is None:
        return make().validate(f"{what} after preprocessing")
    reader = dataset.scan_reader
    return (cache or ScanCache()).get(path, reader, params, make).validate(f"{what} after preprocessing")
