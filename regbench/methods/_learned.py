"""What the learned methods share (``geotransformer``, ``dcp``; ``posdiffnet`` the method shell): preset
configurations, checkpoints and the method shell that builds a network, loads its weights and implements the
training protocol.

Importing this module loads no heavy library; torch is imported by the functions that need it.

- :class:`PresetConfig`: a frozen dataclass whose ``None`` fields are filled from ``PRESETS[preset]``; its
  ``ARCH_FIELDS`` decide the weights (a checkpoint must agree on all of them).
- Checkpoints: plain dicts ``{"format", "arch", "preset", "state_dict", "extra"}`` read with
  ``torch.load(weights_only=True)``; one made for another architecture is refused before any weight is touched.
  A method whose authors released weights converts their files through ``from_release`` (a key mapping per
  method, read with ``weights_only=True`` as well).
- :class:`LearnedMethod`: ``register()`` with the network from ``-o checkpoint=PATH``, else the shipped weights of
  the ``mini`` preset (when the configuration is the one they were trained for), else the seeded random
  initialisation, which ``Estimate.info["weights"]`` reports as ``"random (untrained)"``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..core import UNTRAINED, Estimate
from ..errors import ConfigError
from .base import Method

RANDOM_CHECKPOINTS = ("random", "none")


class PresetConfig:
    """Mixin of the frozen config dataclasses: unset (``None``) fields come from ``PRESETS[self.preset]``.

    Subclasses define ``PRESETS`` (name -> field defaults), ``ARCH_FIELDS`` and ``_validate()``.
    """

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}
    ARCH_FIELDS: ClassVar[tuple[str, ...]] = ()
    #: Fields that change no weight but that the shipped weights were trained with (info says when they differ).
    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = ()
    #: Values of architecture fields that checkpoints written before the field existed were made with.
    ARCH_DEFAULTS: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        if self.preset not in self.PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; choose one of {', '.join(self.PRESETS)}")
        defaults = self.PRESETS[self.preset]
        for f in dataclasses.fields(self):
            if getattr(self, f.name) is None:
                object.__setattr__(self, f.name, defaults[f.name])
        if not (self.device == "cpu" or self.device == "cuda" or self.device.startswith("cuda:")):
            raise ConfigError(f"device must be cpu, cuda or cuda:N, got {self.device!r}")
        self._validate()

    def _validate(self) -> None:  # pragma: no cover - every subclass overrides it
        pass

    def arch(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.ARCH_FIELDS}


# Checkpoints


def checkpoint_dict(model, fmt: str, config, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The weights of ``model`` with the architecture fields of ``config`` (a trainer adds its own keys)."""
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return {"format": fmt, "arch": config.arch(), "preset": config.preset, "state_dict": state,
            "extra": dict(extra or {})}


def load_weights_file(path: str | Path) -> Any:
    """What the torch file ``path`` holds, unpickled with ``weights_only=True`` (tensors and containers, no code)."""
    import torch

    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's configuration problem
        raise ConfigError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}") from None


def read_checkpoint(path: str | Path, fmt: str, what: str) -> dict[str, Any]:
    """The checkpoint dict of ``path`` (``weights_only=True``), checked to be of format ``fmt``."""
    return check_format(load_weights_file(path), Path(path).expanduser(), fmt, what)


def check_format(data: Any, path: str | Path, fmt: str, what: str) -> dict[str, Any]:
    """``data`` when it is a regbench checkpoint of format ``fmt``, else a ConfigError naming ``path``."""
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise ConfigError(f"{path} is not a {what} checkpoint (expected format {fmt!r})")
    return data


def arch_differences(data: dict[str, Any], config) -> list[str]:
    """The architecture fields on which checkpoint ``data`` and ``config`` disagree (empty: it fits)."""
    saved = {**config.ARCH_DEFAULTS, **data.get("arch", {})}
    return [f"{k}={saved.get(k)!r} (this run: {v!r})" for k, v in config.arch().items() if saved.get(k) != v]


def apply_checkpoint(data: dict[str, Any], model, config, origin: str | Path = "checkpoint") -> None:
    """Load ``data`` into ``model`` (built from ``config``), refusing a checkpoint of another architecture."""
    diffs = arch_differences(data, config)
    if diffs:
        raise ConfigError(f"checkpoint {origin} was made for another configuration (preset "
                          f"{data.get('preset')!r}): " + ", ".join(diffs))
    result = model.load_state_dict(data["state_dict"], strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ConfigError(f"checkpoint {origin} does not fit the model: missing {result.missing_keys[:5]}, "
                          f"unexpected {result.unexpected_keys[:5]}")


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


def check_shipped(path: Path, config, differences: Callable[[Path], list[str]],
                  inference_fields: tuple[str, ...]) -> tuple[Path | None, str]:
    """(``path``, a note or "") when the shipped weights at ``path`` fit ``config``, else (None, why not).

    They fit when the file exists, the run uses the ``mini`` preset they were trained with and
    ``differences(path)`` (the architecture fields that differ) is empty. Fields in ``inference_fields`` change no
    weight, so the weights still load, but the note names the ones that differ from the trained values.
    """
    name = path.name
    if not path.is_file():
        return None, f"shipped weights {name} are missing from this installation"
    if config.preset != "mini":
        return None, f"the shipped weights are for preset 'mini', this run uses {config.preset!r}"
    diffs = differences(path)
    if diffs:
        return None, f"the shipped weights {name} are for another configuration: " + ", ".join(diffs)
    trained = type(config)(preset="mini")
    changed = [f"{f}={getattr(config, f)!r} (trained with {getattr(trained, f)!r})"
               for f in inference_fields if getattr(config, f) != getattr(trained, f)]
    return path, (f"shipped {name} used with other inference settings: " + ", ".join(changed)) if changed else ""


class LearnedMethod(Method):
    """A registry method around a torch network; subclasses set the class attributes and implement
    ``_network()``, ``_prepare(source, target, cached)`` (the CPU preprocessing of a pair),
    :meth:`training_losses` and ``estimate(model, source, target, prepared=None)`` (the training protocol,
    regbench.train; ``prepared`` is :meth:`prepare`'s output, which the compute table times apart).
    """

    FORMAT: ClassVar[str] = ""
    WEIGHTS_DIR: ClassVar[Path] = Path()
    SHIPPED: ClassVar[str] = ""  # file name in WEIGHTS_DIR, for the ``mini`` preset without overrides
    libraries = ("torch",)

    def __init__(self, config: Any | None = None, threads: int = 1):
        super().__init__(config, threads)
        if self.config.device != "cpu":
            resolve_device(self.config.device)  # fail at construction, before any pair runs
        self._model = None
        self._weights = UNTRAINED
        self._weights_path: Path | None = None
        self._note = ""

    def _network(self):  # pragma: no cover - every subclass overrides it
        raise NotImplementedError

    def shipped_weights(self) -> tuple[Path | None, str]:
        """(path of the shipped weights that fit this configuration, note) or (None, why there are none)."""
        return check_shipped(self.WEIGHTS_DIR / self.SHIPPED, self.config,
                             lambda path: arch_differences(read_checkpoint(path, self.FORMAT, self.name), self.config),
                             self.config.INFERENCE_FIELDS)

    def untrained_reason(self) -> str | None:
        """Why this configuration will run at the random initialisation without having asked for it (no
        ``-o checkpoint``, and no shipped weights fit), or None (a checkpoint, fitting shipped weights, or
        ``checkpoint=random``). Checked before a run so that the console says so before the first pair."""
        checkpoint = self.config.checkpoint
        if checkpoint:
            return None
        path, why = self.shipped_weights()
        return None if path is not None else why

    def from_release(self, data: Any, origin: str) -> dict[str, Any] | None:
        """A checkpoint dict of this configuration made from the authors' released file content ``data``, or None
        when ``data`` is not one of their files (a file of theirs that does not fit is a ConfigError)."""
        return None

    def _load_weights(self, model, source: str | Path) -> None:
        """Load the checkpoint file ``source`` (ours or the authors' release) into ``model``, refusing one made
        for another configuration."""
        data = load_weights_file(source)
        converted = self.from_release(data, str(source))
        if converted is None:
            converted = check_format(data, Path(source).expanduser(), self.FORMAT, self.name)
        self.load_state(model, converted, str(source))

    @property
    def model(self):
        """The network, built (and loaded) on first use, in eval mode on the configured device."""
        if self._model is None:
            model = self.build_model()
            checkpoint = self.config.checkpoint
            self._note = ""
            if checkpoint.lower() in RANDOM_CHECKPOINTS:
                self._note = f"checkpoint={checkpoint} asks for the random initialisation (seed {self.config.seed})"
            elif checkpoint:
                self._load_weights(model, checkpoint)
                self._weights, self._weights_path = f"checkpoint {checkpoint}", Path(checkpoint).expanduser()
            else:
                path, self._note = self.shipped_weights()
                if path is not None:
                    self._load_weights(model, path)
                    self._weights, self._weights_path = f"shipped {path.name}", path
            self._model = model.to(resolve_device(self.config.device)).eval()
        return self._model

    def warm_up(self) -> None:
        super().warm_up()
        _ = self.model

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        return self.register_prepared(source, target, None)

    def _prepare(self, source: np.ndarray, target: np.ndarray, cached: bool = True) -> Any:
        raise NotImplementedError  # pragma: no cover - every subclass overrides it

    def prepare(self, source: np.ndarray, target: np.ndarray) -> Any:
        """The pair's CPU preprocessing, made afresh (no cache), so that its time is the pair's own."""
        return self._prepare(source, target, cached=False)

    def register_prepared(self, source: np.ndarray, target: np.ndarray, prepared: Any) -> Estimate:
        import torch

        torch.set_num_threads(self.threads)
        estimate = self.estimate(self.model, source, target, prepared)
        estimate.info["weights"] = self._weights
        if self._note:
            estimate.info["weights_note"] = self._note
        return estimate

    def training_data_note(self, split) -> str | None:
        """A warning when the weights this method will load were trained on another version of generated data
        (the simulator's world) than ``split``'s; None when they agree, or when either side is not generated."""
        version = getattr(split.dataset, "data_version", None)
        checkpoint = self.config.checkpoint
        if version is None or (checkpoint and checkpoint.lower() in RANDOM_CHECKPOINTS):
            return None
        path = Path(checkpoint).expanduser() if checkpoint else self.shipped_weights()[0]
        if path is None or not path.is_file():
            return None
        import torch

        try:  # any format: only the training record is read (a bad file fails later, where the weights load)
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001
            return None
        extra = data.get("extra", {}) if isinstance(data, dict) else {}
        trained_on = str(extra.get("train_split") or "")
        # weights from before the field existed were all trained on the first simulator
        trained = extra.get("train_data_version", 1 if trained_on.startswith("sim") else None)
        if trained is None or trained == version:
            return None
        return (f"{self.name}: its weights ({path.name}) were trained on {trained_on or 'a split'} of simulator "
                f"version {trained}; {split.name} is simulator version {version} (retrain: docs/training.md)")

    def model_facts(self) -> dict[str, Any]:
        """The network's parameter count and the size of the weights file it loaded (0 when none was)."""
        path = self._weights_path
        return {"parameters": int(sum(p.numel() for p in self.model.parameters())),
                "checkpoint_mb": path.stat().st_size / 2**20 if path is not None and path.is_file() else 0.0}

    # The training protocol (regbench/train/protocol.py)

    def build_model(self):
        """A freshly initialised network (seeded by ``config.seed``), on the CPU, in training mode."""
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed)
            return self._network()

    def checkpoint_state(self, model) -> dict[str, Any]:
        return checkpoint_dict(model, self.FORMAT, self.config, {"method": self.name})

    def load_state(self, model, data: dict[str, Any], origin: str = "checkpoint") -> None:
        if not isinstance(data, dict) or data.get("format") != self.FORMAT:
            raise ConfigError(f"{origin} is not a {self.name} checkpoint (expected format {self.FORMAT!r})")
        apply_checkpoint(data, model, self.config, origin)

    def device(self, model):
        return next(model.parameters()).device
