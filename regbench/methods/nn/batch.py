"""What the network consumes: a pyramid as tensors, and a pair of them (with ground truth when training)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .pyramid import Pyramid
from .supervision import pair_overlaps


@dataclass
class CloudTensors:
    """A :class:`~.preprocess.Pyramid` on a device (same fields and shapes, as tensors)."""

    points: list[torch.Tensor]
    neighbors: list[torch.Tensor]
    subsampling: list[torch.Tensor]
    upsampling: list[torch.Tensor]
    patch_points: torch.Tensor
    windows: torch.Tensor
    window_of_patch: torch.Tensor

    @classmethod
    def from_pyramid(cls, pyramid: Pyramid, device: torch.device | str = "cpu") -> CloudTensors:
        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a).to(device)

        return cls([t(p) for p in pyramid.points], [t(n) for n in pyramid.neighbors],
                   [t(n) for n in pyramid.subsampling], [t(n) for n in pyramid.upsampling], t(pyramid.patch_points),
                   t(pyramid.windows), t(pyramid.window_of_patch))

    @property
    def patches(self) -> torch.Tensor:
        """(P, 3) patch centres."""
        return self.points[-1]


def stack_clouds(first: CloudTensors, second: CloudTensors) -> CloudTensors:
    """The two clouds as one (the released GeoTransformer's "stack mode": its backbone's GroupNorm statistics
    are taken over both): points concatenated level by level, ``second``'s indices shifted past ``first``'s
    points and every padding index moved to the new end. Patches and windows are ``first``'s (unused)."""

    def shift(a: torch.Tensor, b: torch.Tensor, na: int, nb: int) -> torch.Tensor:
        pad = na + nb
        return torch.cat([torch.where(a >= na, pad, a), torch.where(b >= nb, pad, b + na)])

    n1, n2 = [len(p) for p in first.points], [len(p) for p in second.points]
    levels = range(len(first.points))
    return CloudTensors(
        [torch.cat([a, b]) for a, b in zip(first.points, second.points)],
        [shift(first.neighbors[s], second.neighbors[s], n1[s], n2[s]) for s in levels],
        [shift(first.subsampling[s], second.subsampling[s], n1[s], n2[s]) for s in levels[:-1]],
        [shift(first.upsampling[s], second.upsampling[s], n1[s + 1], n2[s + 1]) for s in levels[:-1]],
        first.patch_points, first.windows, first.window_of_patch)


@dataclass
class Supervision:
    """Ground truth of one pair.

    Attributes:
        T_gt: (4, 4) float32 transform mapping the source into the target frame.
        patch_overlap: (Ps, Pt) symmetric overlap ratios of the patches.
        window_overlap: (Ws, Wt) the same for windows.
    """

    T_gt: torch.Tensor
    patch_overlap: torch.Tensor
    window_overlap: torch.Tensor


@dataclass
class PairBatch:
    """One registration pair; ``gt`` only for training."""

    src: CloudTensors
    tgt: CloudTensors
    gt: Supervision | None = None


def make_batch(src: Pyramid, tgt: Pyramid, config, device: torch.device | str = "cpu",
               T_gt: np.ndarray | None = None) -> PairBatch:
    """Build a pair batch; with ``T_gt`` (4x4, source -> target) it carries the losses' ground truth."""
    gt = None
    if T_gt is not None:
        T_gt = np.asarray(T_gt, dtype=np.float64)
        patches, windows = pair_overlaps(src, tgt, T_gt, config.fine_stage - 1, config.overlap_radius)
        gt = Supervision(torch.as_tensor(T_gt, dtype=torch.float32, device=device),
                         torch.as_tensor(patches, device=device), torch.as_tensor(windows, device=device))
    return PairBatch(CloudTensors.from_pyramid(src, device), CloudTensors.from_pyramid(tgt, device), gt)
