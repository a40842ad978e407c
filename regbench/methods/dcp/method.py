"""The registry's ``dcp``: Deep Closest Point v2 (Wang & Solomon, ICCV 2019) behind ``register(P, Q)``.

Importing this module loads no torch. The network (model.py) sees ``num_points`` points of each cloud, in units
of ``scale`` metres: the points within ``max_range`` of the sensor, voxel-downsampled at ``voxel_size`` and
subsampled to ``num_points`` (DCP's 1024) without replacement, by a generator seeded with ``seed`` at inference
(so a run is deterministic) and drawn anew at every training step (torch's seeded stream of the step).

Presets: ``paper`` is DCP-v2 as published (DGCNN embedding 512, one encoder / decoder block, 4 heads, FFN 1024,
k = 20, SVD head; its checkpoint would be ~22 MB); ``mini`` (the default, shipped weights) halves the widths.
``v1`` and ``v2`` are the authors' released ModelNet40 networks, layer for layer (BatchNorm DGCNN, their LayerNorm),
so that their ``.t7`` state dicts load (``-o checkpoint=dcp_v1.t7``, mapped by release.py); they take the clouds as
given (the authors' inputs are objects inside the unit ball): no range crop, no voxelisation, no rescaling.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from ... import se3
from ...core import Estimate
from ...errors import DataError
from .._common import check_non_negative, check_positive, crop_range
from .._learned import LearnedMethod, PresetConfig

_COMMON: dict[str, Any] = {"num_points": 1024, "k": 20, "blocks": 1, "heads": 4, "max_range": 40.0,
                           "voxel_size": 0.3, "scale": 10.0, "cycle_weight": 0.0, "pointer": "transformer",
                           "layers": "regbench"}
_RELEASED: dict[str, Any] = {**_COMMON, "emb_dims": 512, "ff_dims": 1024, "max_range": 0.0, "voxel_size": 0.0,
                             "scale": 1.0, "layers": "released"}
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**_COMMON, "emb_dims": 512, "ff_dims": 1024},
    "mini": {**_COMMON, "emb_dims": 256, "ff_dims": 512},
    "v1": {**_RELEASED, "pointer": "identity"},
    "v2": _RELEASED,
}


@dataclass(frozen=True)
class DCPConfig(PresetConfig):
    """Options of DCP (distances in metres). ``None``: from the preset.

    Attributes:
        preset: ``mini`` (default, shipped weights), ``paper`` (the published DCP-v2 widths), ``v1`` / ``v2``
            (the authors' released networks, for their ``.t7`` files).
        device: ``cpu`` or ``cuda`` (``cuda:N``).
        checkpoint: a checkpoint to load; empty: the shipped weights where they fit, else the random initialisation.
        seed: seed of the random initialisation and of the inference subsampling.
        num_points: points per cloud the network sees (DCP: 1024).
        k: neighbours of the DGCNN graph.
        emb_dims: width of the DGCNN embedding and of the transformer (a multiple of 8 and of ``heads``).
        blocks: encoder / decoder blocks of the transformer.
        heads: attention heads.
        ff_dims: hidden width of the transformer's feed-forward networks.
        max_range: only points within this range of the sensor are used (0: all).
        voxel_size: voxel downsampling before the subsampling (0: none).
        scale: coordinates are divided by this (DCP was designed for clouds in the unit sphere).
        cycle_weight: weight of DCP's cycle-consistency term (0: off, as in the released DCP-v2 training).
        pointer: ``transformer`` (DCP-v2) or ``identity`` (DCP-v1: the embeddings as they are).
        layers: ``regbench`` (LayerNorm edge MLPs) or ``released`` (the authors' BatchNorm DGCNN and LayerNorm).
    """

    preset: Literal["mini", "paper", "v1", "v2"] = "mini"
    device: str = "cpu"
    checkpoint: str = ""
    seed: int = 0
    num_points: int | None = None
    k: int | None = None
    emb_dims: int | None = None
    blocks: int | None = None
    heads: int | None = None
    ff_dims: int | None = None
    max_range: float | None = None
    voxel_size: float | None = None
    scale: float | None = None
    cycle_weight: float | None = None
    pointer: Literal["transformer", "identity"] | None = None
    layers: Literal["regbench", "released"] | None = None

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = PRESETS
    ARCH_FIELDS: ClassVar[tuple[str, ...]] = ("k", "emb_dims", "blocks", "heads", "ff_dims", "scale", "pointer",
                                              "layers")
    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = ("num_points", "max_range", "voxel_size")
    ARCH_DEFAULTS: ClassVar[dict[str, Any]] = {"pointer": "transformer", "layers": "regbench"}

    def _validate(self) -> None:
        from ...errors import ConfigError

        check_positive(self, "num_points", "k", "emb_dims", "blocks", "heads", "ff_dims", "scale")
        check_non_negative(self, "seed", "max_range", "voxel_size", "cycle_weight")
        if self.emb_dims % 8 or self.emb_dims % self.heads:
            raise ConfigError(f"emb_dims ({self.emb_dims}) must be a multiple of 8 and of heads ({self.heads})")
        if self.num_points < self.k:
            raise ConfigError(f"num_points ({self.num_points}) must be >= k ({self.k})")


def sample_cloud(points: np.ndarray, config: DCPConfig, rng: np.random.Generator) -> np.ndarray:
    """The (n <= num_points, 3) float32 network input of a cloud (N, 3), in units of ``config.scale``."""
    from ..nn.pyramid import voxel_downsample

    kept = crop_range(points, config.max_range)
    if config.voxel_size > 0 and len(kept):
        kept = voxel_downsample(kept, config.voxel_size)[0]
    if len(kept) < config.k:
        raise DataError(f"dcp needs at least k={config.k} points within max_range={config.max_range} m after "
                        f"voxelisation, got {len(kept)}")
    if len(kept) > config.num_points:
        kept = kept[np.sort(rng.choice(len(kept), config.num_points, replace=False))]
    return (kept / config.scale).astype(np.float32)


class DCP(LearnedMethod):
    name = "dcp"
    description = "DCP-v2 (ICCV 2019): DGCNN embedding, transformer, soft pointer and SVD head on 1024 points."
    Config = DCPConfig
    FORMAT = "regbench-dcp/1"
    WEIGHTS_DIR = Path(__file__).parent / "weights"
    SHIPPED = "dcp-mini.pt"

    def _network(self):
        from .model import DCPNet

        return DCPNet(self.config)

    def from_release(self, data: Any, origin: str) -> dict | None:
        """The authors' ``.t7`` state dict as a checkpoint of this configuration (None: not one of theirs)."""
        from .release import checkpoint_from_release

        return checkpoint_from_release(data, self.config, self.FORMAT, origin)

    def _prepare(self, source: np.ndarray, target: np.ndarray, cached: bool = True,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Both network inputs; inference draws from a generator seeded with ``seed`` (deterministic)."""
        rng = rng if rng is not None else np.random.default_rng(self.config.seed)
        return sample_cloud(source, self.config, rng), sample_cloud(target, self.config, rng)

    def _inputs(self, model, prepared):
        import torch

        return tuple(torch.as_tensor(p, device=self.device(model)) for p in prepared)

    def training_losses(self, model, source: np.ndarray, target: np.ndarray, T_gt: np.ndarray) -> dict:
        """DCP's loss: ||R^T R_gt - I||^2 + ||t - t_gt||^2 (means, t in network units) [+ cycle term]."""
        import torch

        rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,))))  # the step's seeded torch stream
        src, tgt = self._inputs(model, self._prepare(source, target, rng=rng))
        T_net = se3.make_T(T_gt[:3, :3], T_gt[:3, 3] / self.config.scale)
        return model.losses(src, tgt, torch.as_tensor(T_net, device=src.device), self.config.cycle_weight)

    def estimate(self, model, source: np.ndarray, target: np.ndarray, prepared=None) -> Estimate:
        """Register with ``model`` (e.g. one being trained), from :meth:`prepare`'s inputs when given."""
        import torch

        src, tgt = self._inputs(model, prepared if prepared is not None else self._prepare(source, target))
        with torch.inference_mode():
            T_net = model(src, tgt)[0].cpu().numpy()
        T = se3.make_T(T_net[:3, :3], T_net[:3, 3] * self.config.scale)
        return Estimate(T, {"preset": self.config.preset, "weights": self._weights,
                            "source_points": len(src), "target_points": len(tgt)})
