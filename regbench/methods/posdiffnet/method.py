"""The registry's PosDiffNet methods: the full model and its ablations.

Importing this module loads neither torch nor torchdiffeq (``regbench list`` stays fast); the network is built on
the first :meth:`PosDiffNet.register`, from a checkpoint (``-o checkpoint=PATH``) or, without one, from a seeded
random initialisation that ``Estimate.info["weights"]`` reports as ``"random (untrained)"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ... import se3
from ...core import Estimate
from ...errors import ConfigError
from ..base import Method
from .config import PosDiffNetConfig
from .preprocess import PyramidCache, PyramidParams, frame_origin

UNTRAINED = "random (untrained)"


def resolve_device(name: str):
    """The torch device for ``name``; a CUDA device that this machine lacks is a ConfigError."""
    import torch

    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device={name!r} requested but CUDA is not available "
                              f"(torch {torch.__version__}); use device=cpu")
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise ConfigError(f"device={name!r} requested but only {torch.cuda.device_count()} CUDA device(s) exist")
    return torch.device(name)


class PosDiffNet(Method):
    name = "posdiffnet"
    description = "PosDiffNet (AAAI 2024): Beltrami diffusion, feature-position ODE transformer, hierarchical matching."
    Config = PosDiffNetConfig
    libraries = ("torch", "torchdiffeq", "scipy.spatial")

    def __init__(self, config: PosDiffNetConfig | None = None, threads: int = 1):
        super().__init__(config, threads)
        if self.config.device != "cpu":
            resolve_device(self.config.device)  # fail at construction, before any pair runs
        self._model = None
        self._weights = UNTRAINED
        self._cache = PyramidCache()
        self._params = PyramidParams.from_config(self.config)

    @property
    def model(self):
        """The network, built (and loaded) on first use, in eval mode on the configured device."""
        if self._model is None:
            import torch

            from .checkpoint import load_checkpoint
            from .model import PosDiffNetModel

            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.config.seed)
                model = PosDiffNetModel(self.config)
            if self.config.checkpoint:
                load_checkpoint(self.config.checkpoint, model, self.config)
                self._weights = f"checkpoint {self.config.checkpoint}"
            self._model = model.to(resolve_device(self.config.device)).eval()
        return self._model

    def warm_up(self) -> None:
        """Import torch and friends and build the network (loading the checkpoint): no pair's time pays for it."""
        super().warm_up()
        _ = self.model  # the property builds the network and loads the checkpoint

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        import torch

        from .batch import make_batch

        torch.set_num_threads(self.threads)
        model = self.model
        o_s, o_t = (frame_origin(p, self.config.position_origin) for p in (source, target))
        src = self._cache.get(source.astype(np.float64) - o_s, self._params)
        tgt = self._cache.get(target.astype(np.float64) - o_t, self._params)
        device = next(model.parameters()).device
        with torch.inference_mode():
            T_local, facts = model(make_batch(src, tgt, self.config, device))
        T = se3.make_T(t=o_t) @ T_local.cpu().numpy() @ se3.make_T(t=-o_s)
        info: dict[str, Any] = {
            "weights": self._weights, "preset": self.config.preset, "device": str(device),
            "source_points": len(src.points[0]), "target_points": len(tgt.points[0]),
            "source_patches": len(src.patches), "target_patches": len(tgt.patches),
            "subsampled": bool(src.subsampled or tgt.subsampled), **facts,
        }
        return Estimate(T, info)


# The ablations: each only changes the defaults of its configuration (config.ABLATIONS[ablation]).


@dataclass(frozen=True)
class NoDiffConfig(PosDiffNetConfig):
    ablation: ClassVar[str] = "nodiff"


@dataclass(frozen=True)
class GATConfig(PosDiffNetConfig):
    ablation: ClassVar[str] = "gat"


@dataclass(frozen=True)
class AttnKNNConfig(PosDiffNetConfig):
    ablation: ClassVar[str] = "attnknn"


@dataclass(frozen=True)
class PointPNConfig(PosDiffNetConfig):
    ablation: ClassVar[str] = "pointpn"


@dataclass(frozen=True)
class FeatRewireConfig(PosDiffNetConfig):
    ablation: ClassVar[str] = "featrewire"


class PosDiffNetNoDiff(PosDiffNet):
    name = "posdiffnet-nodiff"
    description = "PosDiffNet without Beltrami diffusion or ODE transformer (the GeoTransformer-like variant)."
    Config = NoDiffConfig


class PosDiffNetGAT(PosDiffNet):
    name = "posdiffnet-gat"
    description = "PosDiffNet with GAT layers as the Beltrami diffusion's graph learner."
    Config = GATConfig


class PosDiffNetAttnKNN(PosDiffNet):
    name = "posdiffnet-attnknn"
    description = "PosDiffNet with kNN self-attention as the Beltrami diffusion's graph learner."
    Config = AttnKNNConfig


class PosDiffNetPointPN(PosDiffNet):
    name = "posdiffnet-pointpn"
    description = "PosDiffNet with Point-PN as the Beltrami diffusion's graph learner."
    Config = PointPNConfig


class PosDiffNetFeatRewire(PosDiffNet):
    name = "posdiffnet-featrewire"
    description = "PosDiffNet with the original Beltrami rewiring (positions learnt from the features)."
    Config = FeatRewireConfig
