"""Pair protocols: which frames of a sequence make pairs.

The pose-based protocols (``consecutive``, ``distance``) work from poses alone: no scan is read. They see a
sequence as a :class:`Track`: every frame that has a pose, in order, whether or not its scan is on disk, so a
partial download yields a subset of the very pairs a complete one yields (the split drops the pairs whose scans
are missing). ``listed`` takes the pairs a dataset lists with their own ground truth (3DMatch ``gt.log``, a
generic folder's ``pairs.txt``); ``pair-list`` reads pairs frozen in a pair-list file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se3
from ..errors import ConfigError
from .pairlist import PairEntry


@dataclass(frozen=True)
class Track:
    """What a pose-based protocol sees of one sequence.

    Attributes:
        frames: (F,) frame numbers that have a pose, ascending.
        poses: (F, 4, 4) world <- LiDAR poses of those frames.
        positions: (F, 3) the positions the distance walk measures. KITTI: the cam0 positions, as the reference
            walk measures them (the LiDAR sits ~0.27 m behind cam0, so LiDAR positions pick other pairs in turns).
        has_scan: (F,) whether the frame's scan file exists.
    """

    frames: list[int]
    poses: np.ndarray
    positions: np.ndarray
    has_scan: np.ndarray


def track_of(dataset, seq: str, require_scans: bool = True) -> Track:
    """``dataset.track(seq, require_scans)`` (the base class's default: every frame of ``frame_ids``)."""
    return dataset.track(seq, require_scans=require_scans)


@dataclass(frozen=True)
class ProtocolParams:
    """exclude: pair ids (``SEQ/TTTTTT-SSSSSS``) dropped from the split, e.g. the 10 m protocol's bad pair."""

    exclude: tuple[str, ...] = ()


@dataclass(frozen=True)
class ConsecutiveParams(ProtocolParams):
    """stride: frames between source and target (1 = adjacent, the PosDiffNet protocol);
    every: step between consecutive pairs' first frames; start / stop: frame index range (stop -1 = to the end);
    about: if > 0, about this many pairs per sequence: adjacent frames of the sequence thinned to every k-th,
    k = round((frames - 1) / about), i.e. stride = every = k (the paper's ~1500 Boreas pairs per sequence come from an
    unreleased sampling of this kind; an approximation)."""

    stride: int = 1
    every: int = 1
    start: int = 0
    stop: int = -1
    about: int = 0

    def __post_init__(self) -> None:
        if self.stride < 1 or self.every < 1:
            raise ConfigError(f"consecutive protocol: stride and every must be >= 1, got {self.stride}, {self.every}")
        if self.start < 0:
            raise ConfigError(f"consecutive protocol: start must be >= 0, got {self.start}")
        if self.about < 0 or (self.about and (self.stride, self.every) != (1, 1)):
            raise ConfigError(f"consecutive protocol: about (>= 0) sets stride and every itself; got about="
                              f"{self.about} with stride={self.stride}, every={self.every}")


@dataclass(frozen=True)
class DistanceParams(ProtocolParams):
    """The 10 m protocol (FCGF / Predator / GeoTransformer): from the current frame take the first frame within
    ``window`` frames whose position is more than ``min_dist_m`` away, step back one frame (as the reference
    implementation does), record the pair and continue from there."""

    min_dist_m: float = 10.0
    window: int = 100
    step_back: bool = True

    def __post_init__(self) -> None:
        if self.min_dist_m <= 0 or self.window < 1:
            raise ConfigError(f"distance protocol: min_dist_m must be > 0 and window >= 1, got {self}")


@dataclass(frozen=True)
class ListedParams(ProtocolParams):
    """The pairs the dataset lists itself, each with its own ground truth."""


@dataclass(frozen=True)
class PairListParams(ProtocolParams):
    """path: a pair-list file (``regbench data pairs`` writes them). In a split file a relative path is relative
    to the split file's folder; on the command line (``-s path=FILE``) to the current folder."""

    path: str = ""

    def __post_init__(self) -> None:
        if not self.path:
            raise ConfigError("pair-list protocol: set path to a pair-list file (-s path=FILE)")


def consecutive(frames: list[int], poses: np.ndarray, p: ConsecutiveParams,
                positions: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Index pairs (i, j) into ``frames``: j = i + stride where the frame numbers are also stride apart."""
    stop = len(frames) if p.stop < 0 else min(p.stop, len(frames))
    if p.about:
        k = max(1, round((stop - p.start - 1) / p.about))
        p = ConsecutiveParams(stride=k, every=k, start=p.start, stop=p.stop)
    index = {f: k for k, f in enumerate(frames)}
    out = []
    for a in range(p.start, stop, p.every):
        b = index.get(frames[a] + p.stride)
        if b is not None and b < stop:
            out.append((a, b))
    return out


def distance(frames: list[int], poses: np.ndarray, p: DistanceParams,
             positions: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Index pairs of the 10 m walk, exactly as FCGF's ``KITTINMPairDataset`` walks it.

    From frame i, search frames [i, i + window) for the first one more than ``min_dist_m`` (strictly) from
    frame i. None -> move on to i + 1. Found at k -> record (i, k - 1) (the step back) and continue from k. Like
    the reference, a step back onto i itself records the self-pair (i, i); that needs a frame-to-frame motion
    above ``min_dist_m``, which no KITTI sequence has. ``positions`` defaults to the poses' translations; the
    KITTI dataset passes cam0 positions, which is what the reference measures.
    """
    positions = poses[:, :3, 3] if positions is None else np.asarray(positions, dtype=np.float64)
    back = 1 if p.step_back else 0
    out, i = [], 0
    while i < len(frames):
        window = positions[i:i + p.window]
        far = np.flatnonzero(np.linalg.norm(window - positions[i], axis=1) > p.min_dist_m)
        if far.size == 0:
            i += 1
            continue
        j = i + int(far[0]) - back
        out.append((i, j))
        i = j + 1
    return out


def distance_pairs(frames: list[int], poses: np.ndarray, p: DistanceParams,
                   positions: np.ndarray | None = None) -> list[tuple[int, int]]:
    """The 10 m walk's pairs as (target, source) index pairs in the published direction: the earlier frame is
    the source, registered into the later one (FCGF's ``KITTINMPairDataset`` returns ``xyz0`` = the earlier scan
    with ``trans`` mapping it into the later; GeoTransformer's ``metadata/test.pkl`` has ``frame0`` < ``frame1``
    with ``src_points`` = ``frame0``). The direction changes RTE (not RRE) by the rotation acting on the pair's
    translation: up to about 4 cm per pair at the published rotation errors."""
    return [(j, i) for i, j in distance(frames, poses, p, positions)]


class Protocol:
    """How a split picks its pairs: ``Params`` (the ``[protocol]`` section, overridable with ``-s``) and
    :meth:`select`, the pairs of a dataset with their ground truth."""

    name: str = ""
    description: str = ""
    Params: type = ProtocolParams

    def select(self, dataset, params, poses_only: bool = False) -> list[PairEntry]:
        raise NotImplementedError


class PoseProtocol(Protocol):
    """Pairs formed from each sequence's poses by ``pairs(frames, poses, params, positions=...)``; a pair needs
    both scans unless ``poses_only`` (freezing a protocol from poses alone)."""

    def __init__(self, name: str, params: type, pairs, description: str):
        self.name, self.Config, self.pairs, self.description = name, params, pairs, description

    def select(self, dataset, params, poses_only: bool = False) -> list[PairEntry]:
        out = []
        for seq in dataset.sequences():
            track = track_of(dataset, seq, require_scans=not poses_only)
            for a, b in self.pairs(track.frames, track.poses, params, positions=track.positions):
                if poses_only or (track.has_scan[a] and track.has_scan[b]):
                    out.append(PairEntry(seq, track.frames[a], track.frames[b], relative(track.poses, a, b),
                                         dataset.gt_provenance))
        return out


class Listed(Protocol):
    name, Config = "listed", ListedParams
    description = "the pairs the dataset lists (3DMatch gt.log, a generic pairs.txt)"

    def select(self, dataset, params, poses_only: bool = False) -> list[PairEntry]:
        return [e for seq in dataset.sequences() for e in dataset.listed_pairs(seq)]


class PairList(Protocol):
    name, Config = "pair-list", PairListParams
    description = "pairs frozen in a pair-list file"

    def select(self, dataset, params, poses_only: bool = False) -> list[PairEntry]:
        from pathlib import Path

        from . import pairlist

        return pairlist.read(Path(params.path))


PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (
    PoseProtocol("consecutive", ConsecutiveParams, consecutive, "frames (i, i + stride)"),
    PoseProtocol("distance", DistanceParams, distance_pairs,
                 "pairs at least min_dist_m apart, the earlier frame registered into the later (the 10 m protocol)"),
    Listed(),
    PairList(),
)}


def relative(poses: np.ndarray, i: int, j: int) -> np.ndarray:
    """Ground truth of pair (i, j): maps scan j into the frame of scan i."""
    return se3.inv(poses[i]) @ poses[j]


def pair_id(seq: str, target: int, source: int) -> str:
    return f"{seq}/{target:06d}-{source:06d}"
