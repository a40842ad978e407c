"""Checkpoints: the state dict plus the architecture fields it was trained with, read with ``weights_only=True``.

A checkpoint is a plain dict of tensors, strings, numbers and booleans, so the safe unpickler reads it; loading it
into a configuration that differs in any architecture field (:data:`~.config.ARCH_FIELDS`) is refused with a
:class:`~regbench.errors.ConfigError` naming the fields, before any weight is touched.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from ...errors import ConfigError

FORMAT = "regbench-posdiffnet/1"
TRAINING_ONLY = "balance.weights."  # state-dict keys of the learnable loss weights (losses.BalancedLoss)


def save_checkpoint(path: str | Path, model: nn.Module, config, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model``'s weights with ``config``'s architecture fields (and JSON-like ``extra`` facts)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint_dict(model, config, extra), path)
    return path


def load_checkpoint(path: str | Path, model: nn.Module, config) -> dict[str, Any]:
    """Load weights into ``model`` (built from ``config``); returns the checkpoint's facts (without weights).

    Raises:
        ConfigError: the file is missing or unreadable, is not a PosDiffNet checkpoint, or was made for another
            architecture.
    """
    path = Path(path).expanduser()
    data = read_checkpoint(path)
    return apply_checkpoint(data, model, config, path)


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The raw checkpoint dict of ``path`` (read with ``weights_only=True``), checked to be a PosDiffNet one."""
    from .._learned import read_checkpoint as read_learned

    return read_learned(path, FORMAT, "PosDiffNet")


def arch_differences(data: dict[str, Any], config) -> list[str]:
    """The architecture fields on which checkpoint ``data`` and ``config`` disagree (empty: it fits)."""
    from .config import LEGACY_ARCH

    saved, wanted = {**LEGACY_ARCH, **data["arch"]}, config.arch()  # older checkpoints lack the newer fields
    return [f"{k}={saved.get(k)!r} (this run: {v!r})" for k, v in wanted.items() if saved.get(k) != v]


def checkpoint_dict(model: nn.Module, config, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """What :func:`save_checkpoint` writes (a trainer adds its own keys beside these)."""
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return {"format": FORMAT, "arch": config.arch(), "preset": config.preset, "ablation": config.ablation,
            "state_dict": state, "extra": dict(extra or {})}


def apply_checkpoint(data: dict[str, Any], model: nn.Module, config, path: str | Path = "checkpoint") -> dict:
    """Load checkpoint ``data`` (as read by :func:`read_checkpoint`) into ``model``, refusing another architecture."""
    diffs = arch_differences(data, config)
    if diffs:
        raise ConfigError(f"checkpoint {path} was made for another configuration (preset {data.get('preset')!r}, "
                          f"ablation {data.get('ablation')!r}): " + ", ".join(diffs))
    result = model.load_state_dict(data["state_dict"], strict=False)
    # The loss-balancing weights are training-only (never read by forward()); which terms exist follows
    # ``window_loss``, a loss option, so a checkpoint trained with the window term still fits a run without it.
    missing = [k for k in result.missing_keys if not k.startswith(TRAINING_ONLY)]
    unexpected = [k for k in result.unexpected_keys if not k.startswith(TRAINING_ONLY)]
    if missing or unexpected:
        raise ConfigError(f"checkpoint {path} does not fit the model: missing {missing[:5]}, "
                          f"unexpected {unexpected[:5]}")
    return {k: v for k, v in data.items() if k not in ("state_dict", "trainer")}
