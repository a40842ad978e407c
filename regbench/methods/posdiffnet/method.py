"""The registry's PosDiffNet methods: the full model and its ablations.

Importing this module loads neither torch nor torchdiffeq (``regbench list`` stays fast); the network is built on
the first :meth:`PosDiffNet.register`, from a checkpoint (``-o checkpoint=PATH``), else from the shipped weights of
its variant when the configuration is the one they were trained for (``weights/posdiffnet-mini.pt``,
``weights/posdiffnet-nodiff-mini.pt``: the ``mini`` preset without architecture overrides), else from a seeded
random initialisation that ``Estimate.info["weights"]`` reports as ``"random (untrained)"`` (with the reason in
``info["weights_note"]``). ``-o checkpoint=random`` asks for the random initialisation explicitly.

The method shell (network built on first use, checkpoint / shipped / random weights, device, weights-only load,
the training protocol ``build_model()``, ``training_losses(model, pair)``, ``estimate(model, source, target)``,
``checkpoint_state(model)`` and ``load_state(model, data)``) is the learned baselines' one,
:class:`~regbench.methods._learned.LearnedMethod`; PosDiffNet adds its choice of shipped weights per ablation and
per pair (:func:`shipped_weights`) and its own checkpoint format (checkpoint.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ... import se3
from ...core import Estimate
from ...errors import ConfigError
from .._learned import UNTRAINED, LearnedMethod, check_shipped  # noqa: F401 - UNTRAINED: also this module's name
from ..nn.pyramid import PyramidCache, PyramidParams, build_pyramid, frame_origin
from .config import VARIANTS, PosDiffNetConfig, Variant, variant_name

WEIGHTS_DIR = Path(__file__).parent / "weights"
# The weights shipped in the package, per ablation; each is for the ``mini`` preset without overrides, trained on
# full scans (the 4096-point budget) or in the paper's setting (1024 points per cloud: ``-o max_points=1024``, or
# inputs of at most 1024 points, e.g. the *-paper splits).
SHIPPED_WEIGHTS = {"full": "posdiffnet-mini.pt", "nodiff": "posdiffnet-nodiff-mini.pt"}
PAPER_SETTING_WEIGHTS = {"full": "posdiffnet-mini-1024.pt", "nodiff": "posdiffnet-nodiff-mini-1024.pt"}
PAPER_POINTS = 1024
INFERENCE_FIELDS = ("ode_method", "ode_step", "ode_rtol", "ode_atol", "beltrami_time", "transformer_time",
                    "sinkhorn_temperature", "sinkhorn_iters")


def paper_setting(config: PosDiffNetConfig, input_points: int | None = None) -> bool:
    """The paper's input setting: a point budget of at most 1024, or inputs that small."""
    return config.max_points <= PAPER_POINTS or (input_points is not None and input_points <= PAPER_POINTS)


def shipped_weights(config: PosDiffNetConfig, input_points: int | None = None) -> tuple[Path | None, str]:
    """(path of the shipped weights that fit ``config``, a note or "") or (None, why there are none).

    In the paper's setting (:func:`paper_setting`) the weights trained with 1024 points per cloud, when shipped;
    otherwise (or when they are not) the full-scan ones.
    """
    name = SHIPPED_WEIGHTS.get(config.ablation)
    if name is None:
        return None, f"no shipped weights for the {config.ablation!r} variant"
    paper_name = PAPER_SETTING_WEIGHTS.get(config.ablation)
    if paper_setting(config, input_points) and paper_name and (WEIGHTS_DIR / paper_name).is_file():
        name = paper_name
    # Solver and matching settings change no weight's shape, so the weights still load; but they were trained
    # with the preset's values, and the estimate should say when a run integrates or matches differently.
    return check_shipped(WEIGHTS_DIR / name, config, _shipped_differences(config), INFERENCE_FIELDS)


def _shipped_differences(config: PosDiffNetConfig):
    """The architecture fields on which the checkpoint at a path and ``config`` disagree (loads torch)."""

    def differences(path: Path) -> list[str]:
        from .checkpoint import arch_differences, read_checkpoint

        return arch_differences(read_checkpoint(path), config)

    return differences


class PosDiffNet(LearnedMethod):
    """The shell of :class:`~regbench.methods._learned.LearnedMethod` with PosDiffNet's own weights: per ablation,
    and per pair the full-scan or the paper-setting (1024-point) ones; its own checkpoint format."""

    name = "posdiffnet"
    description = "PosDiffNet (AAAI 2024): Beltrami diffusion, feature-position ODE transformer, hierarchical matching."
    Config = PosDiffNetConfig
    libraries = ("torch", "torchdiffeq", "scipy.spatial")
    WEIGHTS_DIR = WEIGHTS_DIR

    def __init__(self, config: PosDiffNetConfig | None = None, threads: int = 1):
        super().__init__(config, threads)
        self._input_points: int | None = None  # the current pair's size: it chooses between shipped weights
        self._cache = PyramidCache()
        self._params = PyramidParams.from_config(self.config)

    def shipped_weights(self) -> tuple[Path | None, str]:
        return shipped_weights(self.config, self._input_points)

    def _load_weights(self, model, source: str | Path) -> None:
        from .checkpoint import load_checkpoint

        load_checkpoint(source, model, self.config)

    def register_prepared(self, source: np.ndarray, target: np.ndarray, prepared) -> Estimate:
        self._choose_setting(max(len(source), len(target)))
        return super().register_prepared(source, target, prepared)

    def _choose_setting(self, points: int) -> None:
        """Per pair: inputs of the paper's size (<= 1024 points) get the weights trained in that setting, larger
        ones the full-scan weights; when the network holds the other shipped weights, rebuild it with these (a
        pair's result never depends on the pairs before it, so neither on the worker count)."""
        if self.config.checkpoint or paper_setting(self.config):
            return
        self._input_points = points
        if self._model is not None and self._weights.startswith("shipped "):
            path, _ = shipped_weights(self.config, points)
            if path is not None and f"shipped {path.name}" != self._weights:
                self._model = None  # the property rebuilds it with the weights of this setting

    # The training protocol (regbench.train): build, losses of one pair, estimate with a given network, state.

    def _network(self):
        from .model import PosDiffNetModel

        return PosDiffNetModel(self.config)

    def _prepare(self, source: np.ndarray, target: np.ndarray, cached: bool = True):
        o_s, o_t = (frame_origin(p, self.config.position_origin) for p in (source, target))
        pyramid = self._cache.get if cached else build_pyramid
        src = pyramid(np.asarray(source, dtype=np.float64) - o_s, self._params)
        tgt = pyramid(np.asarray(target, dtype=np.float64) - o_t, self._params)
        return src, tgt, o_s, o_t

    def training_losses(self, model, source: np.ndarray, target: np.ndarray, T_gt: np.ndarray) -> dict:
        """The loss terms of one pair (``target ~ T_gt @ source``), in the network's frame as inference sees it."""
        from ..nn.batch import make_batch

        src, tgt, o_s, o_t = self._prepare(source, target)
        T_local = se3.make_T(t=-o_t) @ np.asarray(T_gt, dtype=np.float64) @ se3.make_T(t=o_s)
        device = next(model.parameters()).device
        return model.losses(make_batch(src, tgt, self.config, device, T_gt=T_local))

    def estimate(self, model, source: np.ndarray, target: np.ndarray, prepared=None) -> Estimate:
        """Register with ``model`` (any network of this configuration, e.g. one being trained), from
        :meth:`prepare`'s pyramids when given."""
        import torch

        from ..nn.batch import make_batch

        src, tgt, o_s, o_t = prepared if prepared is not None else self._prepare(source, target)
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

    def checkpoint_state(self, model) -> dict[str, Any]:
        """The weights with the architecture they need: a PosDiffNet checkpoint dict (checkpoint.py)."""
        from .checkpoint import checkpoint_dict

        return checkpoint_dict(model, self.config, {"method": self.name})

    def load_state(self, model, data: dict[str, Any], origin: str = "checkpoint") -> None:
        """Load a checkpoint dict into ``model``, refusing one made for another configuration."""
        from .checkpoint import FORMAT, apply_checkpoint

        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"{origin} is not a PosDiffNet checkpoint (expected format {FORMAT!r})")
        apply_checkpoint(data, model, self.config, origin)


# The ablations, generated from config.VARIANTS: each only changes the defaults of its configuration. Module-level
# names (PosDiffNetNoDiff, NoDiffConfig, ...) so that the registry can name them.

def _make_variant(ablation: str, variant: Variant) -> type[PosDiffNet]:
    config = dataclass(frozen=True)(type(f"{variant.stem}Config", (PosDiffNetConfig,), {
        "ablation": ablation, "__annotations__": {"ablation": ClassVar[str]}, "__module__": __name__,
        "__doc__": f"PosDiffNetConfig of the {ablation!r} variant ({variant.paper_row})."}))
    return type(f"PosDiffNet{variant.stem}", (PosDiffNet,), {
        "name": variant_name(ablation), "description": variant.description, "Config": config, "__module__": __name__})


for _ablation, _variant in VARIANTS.items():
    if _ablation != "full":
        _cls = _make_variant(_ablation, _variant)
        globals()[_cls.__name__], globals()[_cls.Config.__name__] = _cls, _cls.Config
