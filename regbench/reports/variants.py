"""What tells runs apart: their split's parameters, flattened, and the method configs they ran with.

Runs of one split name may run it with different parameters (``--perturb gaussian:sigma=0.5``, ``-s ...``, a
sweep over a perturbation). Each such variant gets a column group of its own, named by the split and the
parameters in which it differs from the other runs of that name: ``sim [gaussian.sigma=0.5]``. The same flat
parameters find the robustness series (:mod:`regbench.reports.curves`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from ..runs.labels import value_text

_NOT_PARAMETERS = ("name", "description")  # a split's name and wording change no number


def flat_split_parameters(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """A resolved split (``Split.resolved()``) as ``{"dataset.frames": 100, "gaussian.sigma": 0.25, ...}``.

    Perturbations are keyed by their name (``gaussian.sigma``), or by ``name#position`` where the list holds the
    same perturbation twice. Lists are kept as tuples so that values compare and hash.
    """
    if not config:
        return {}
    out: dict[str, Any] = {}
    for section, value in config.items():
        if section in _NOT_PARAMETERS:
            continue
        if section == "perturb":
            names = [p.get("name", "?") for p in value]
            for i, perturbation in enumerate(value):
                prefix = names[i] if names.count(names[i]) == 1 else f"{names[i]}#{i}"
                out[prefix] = True  # presence, so that a perturbation without parameters still tells runs apart
                for key, item in perturbation.items():
                    if key != "name":
                        out[f"{prefix}.{key}"] = _hashable(item)
        elif isinstance(value, Mapping):
            for key, item in value.items():
                out[f"{section}.{key}"] = _hashable(item)
        else:
            out[section] = _hashable(value)
    return out


def _hashable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, Mapping):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return value


def differing_keys(params: Iterable[Mapping[str, Any]]) -> list[str]:
    """Keys whose values are not the same in every mapping (a key missing from one counts as differing)."""
    params = list(params)
    keys = list(dict.fromkeys(k for p in params for k in p))
    missing = object()
    return [k for k in keys if len({repr(p.get(k, missing)) for p in params}) > 1]


def variant_keys(params: Iterable[Mapping[str, Any]]) -> list[str]:
    """The keys that tell flat split parameters apart, as briefly as possible: values that differ among the
    mappings that have them, and for a perturbation only some have, its parameters (all of them where none of
    them differs among those that have it)."""
    params = list(params)
    keys = list(dict.fromkeys(k for p in params for k in p))
    varying = [k for k in keys if len({repr(p[k]) for p in params if k in p}) > 1]
    for key in keys:
        present = [p for p in params if key in p]
        if "." in key or len(present) in (0, len(params)) or present[0][key] is not True:
            continue
        own = [k for k in keys if k.startswith(key + ".")]
        if not any(k in varying for k in own):
            varying += own or [key]
    return [k for k in keys if k in varying]


def describe(params: Mapping[str, Any], keys: Iterable[str]) -> str:
    """``key=value`` for the keys a mapping has; a bare perturbation name for a presence flag."""
    parts = []
    for key in keys:
        if key not in params:
            continue
        value = params[key]
        parts.append(key if (value is True and "." not in key) else f"{key}={value_text(value)}")
    return " ".join(parts)


def split_overrides(meta: Mapping[str, Any]) -> dict[str, str]:
    """The ``-s KEY=VALUE`` overrides a run was made with (``sequences=00``), as its recorded recipe holds them
    (``meta["recipe"]["split_overrides"]``) or, in older runs, as its recorded command line names them."""
    recorded = (meta.get("recipe") or {}).get("split_overrides")
    if isinstance(recorded, list):
        return {str(k): value_text(v) for k, v in recorded}
    command = [str(w) for w in meta.get("command") or []]
    out = {}
    for i, word in enumerate(command):
        value = command[i + 1] if word in ("-s", "--set-split") and i + 1 < len(command) else None
        if value is None and word.startswith("-s") and len(word) > 2 and "=" in word:
            value = word[2:]
        if value and "=" in value:
            key, _, text = value.partition("=")
            out[key.strip()] = text.strip()
    return out


def split_groups(runs: Iterable[Any]) -> dict[str, str]:
    """run id -> the column group of its numbers: the split name, with the differing parameters in brackets
    where runs of one split name ran it differently. Runs that recorded no split parameters keep the name."""
    return {run_id: group for run_id, (group, _) in _variants(runs).items()}


def variant_order(runs: Iterable[Any]) -> dict[str, tuple]:
    """run id -> a sort key that puts the variants of one split in the order of their differing parameters,
    numbers by value (``sigma=0, 0.05, 0.1, 0.25, 0.5``, not the order of the run folders' hashed names), a
    variant without a perturbation the others have before them; runs without recorded parameters first."""
    return {run_id: key for run_id, (_, key) in _variants(runs).items()}


def _variants(runs: Iterable[Any]) -> dict[str, tuple[str, tuple]]:
    by_name: dict[str, list[Any]] = {}
    for run in runs:
        by_name.setdefault(run.split, []).append(run)
    out: dict[str, tuple[str, tuple]] = {}
    for name, members in by_name.items():
        flats = {run.run_id: flat_split_parameters(run.meta.get("split_config")) for run in members}
        recorded = [run.run_id for run in members if run.meta.get("split_config") is not None]
        keys = variant_keys(flats[i] for i in recorded) if len(recorded) > 1 else []
        for run in members:
            if run.meta.get("split_config") is None:
                out[run.run_id] = (name, (False, ()))
                continue
            flat = flats[run.run_id]
            text = describe(flat, keys)
            # an override every run of the split shares still names the column: `kitti [sequences=00]`
            named = {k.rsplit(".", 1)[-1] for k in keys}
            shared = " ".join(f"{k}={v}" for k, v in split_overrides(run.meta).items() if k not in named)
            text = " ".join(t for t in (text, shared) if t)
            out[run.run_id] = (f"{name} [{text}]" if text else name, (True, tuple(_order_key(flat, k) for k in keys)))
    return out


def _order_key(params: Mapping[str, Any], key: str) -> tuple:
    """One parameter's place in the variant order: absent first, then numbers (and flags) by value, then the
    rest by their text."""
    if key not in params:
        return (0, 0.0, "")
    value = params[key]
    if isinstance(value, bool | int | float):
        return (1, float(value), "")
    return (2, 0.0, repr(value))


def method_difference(a: Mapping[str, Any], b: Mapping[str, Any]) -> str:
    """The method-config values in which run metadata ``b`` differs from ``a`` (``use_windows=false``), or ""."""
    config_a, config_b = a.get("method_config") or {}, b.get("method_config") or {}
    keys = differing_keys([config_a, config_b])
    return " ".join(f"{k}={value_text(config_b.get(k))}" for k in keys)
