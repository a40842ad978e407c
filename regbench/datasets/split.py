"""Named splits: a versioned recipe of dataset + protocol + perturbations, stored as TOML.

Built-in splits live in ``regbench/datasets/splits/*.toml``; a path to any ``.toml`` file works as a split name.
``-s key=value`` overrides a dataset or protocol parameter (``-s frames=20``, ``-s stride=2``), or a
perturbation's (``-s gaussian.sigma=0.5``); ``dataset.KEY`` / ``protocol.KEY`` disambiguate.
"""

from __future__ import annotations

import dataclasses
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import config as cfg
from ..core import Pair
from ..errors import ConfigError, UnknownNameError
from .protocols import PROTOCOLS, relative

SPLIT_DIR = Path(__file__).parent / "splits"


def builtin_splits() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SPLIT_DIR.glob("*.toml"))}


def read_split_file(name: str) -> tuple[str, dict[str, Any]]:
    """(split name, parsed TOML) for a built-in name or a path to a .toml file."""
    path = Path(name)
    if path.suffix == ".toml":
        if not path.is_file():
            raise ConfigError(f"split file not found: {path}")
        name = path.stem
    else:
        known = builtin_splits()
        if name not in known:
            raise UnknownNameError("split", name, known)
        path = known[name]
    try:
        return name, tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"split file {path} is not valid TOML: {exc}") from None


@dataclass(frozen=True)
class PairSpec:
    """A pair before its scans are read: frames (i, j) of a sequence and the ground truth mapping j into i."""

    index: int
    pair_id: str
    seq: str
    target_frame: int
    source_frame: int
    T_gt: np.ndarray = field(compare=False)


class Split:
    """A resolved split: dataset, protocol and perturbation chain, with every parameter typed."""

    def __init__(self, name: str, overrides: dict[str, str] | None = None, data_root: Path | None = None,
                 extra_perturb: list[str] | None = None):
        from ..perturbations.base import build as build_perturbation, parse_spec
        from ..registry import datasets

        self.name, raw = read_split_file(name)
        self.description = str(raw.get("description", ""))
        self.version = int(raw.get("version", 1))
        dataset_raw = dict(raw.get("dataset", {}))
        protocol_raw = dict(raw.get("protocol", {"name": "consecutive"}))
        perturb_raw = [dict(p) for p in raw.get("perturb", [])]
        for spec in extra_perturb or []:
            pname, params = parse_spec(spec)
            perturb_raw.append({"name": pname, **params})
        if "name" not in dataset_raw:
            raise ConfigError(f"split {self.name!r} has no [dataset] name")
        dataset_cls = datasets.get(dataset_raw.pop("name"))
        protocol_name = protocol_raw.pop("name", "consecutive")
        if protocol_name not in PROTOCOLS:
            raise UnknownNameError("protocol", protocol_name, PROTOCOLS)
        protocol_cls, self._protocol_fn, _ = PROTOCOLS[protocol_name]
        perturb_names = [p.get("name", "") for p in perturb_raw]
        _apply_overrides(overrides or {}, dataset_raw, dataset_cls.Params, protocol_raw, protocol_cls,
                         perturb_raw, perturb_names)

        self.dataset = dataset_cls(cfg.build(dataset_cls.Params, dataset_raw, what=f"{dataset_cls.name} parameter"),
                                   data_root=data_root)
        self.protocol_name = protocol_name
        self.protocol = cfg.build(protocol_cls, protocol_raw, what=f"{protocol_name} protocol parameter")
        self.perturbations = [build_perturbation(p.pop("name"), p) for p in perturb_raw]

    def resolved(self) -> dict[str, Any]:
        """Every parameter as it will be used, for the run's metadata."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            "dataset": {"name": self.dataset.name, **cfg.as_dict(self.dataset.params)},
            "protocol": {"name": self.protocol_name, **cfg.as_dict(self.protocol)},
            "perturb": [{"name": p.name, **cfg.as_dict(p.params)} for p in self.perturbations],
        }

    def pairs(self) -> list[PairSpec]:
        """All pairs of the split, from poses alone."""
        out: list[PairSpec] = []
        for seq in self.dataset.sequences():
            frames = self.dataset.frame_ids(seq)
            poses = self.dataset.poses(seq)
            for a, b in self._protocol_fn(frames, poses, self.protocol):
                target, source = frames[a], frames[b]
                out.append(PairSpec(len(out), f"{seq}/{target:06d}-{source:06d}", seq, target, source,
                                    relative(poses, a, b)))
        return out

    def load_pair(self, spec: PairSpec, rng: np.random.Generator) -> Pair:
        """Read the scans of ``spec`` and apply the perturbation chain with ``rng``."""
        target = self.dataset.load(spec.seq, spec.target_frame).validate(f"scan {spec.seq}/{spec.target_frame:06d}")
        source = self.dataset.load(spec.seq, spec.source_frame).validate(f"scan {spec.seq}/{spec.source_frame:06d}")
        pair = Pair(spec.pair_id, source, target, np.array(spec.T_gt), gt_provenance=self.dataset.gt_provenance)
        for perturbation in self.perturbations:
            pair = perturbation.apply(pair, rng)
        return pair


def _apply_overrides(overrides: dict[str, str], dataset_raw: dict, dataset_params: type, protocol_raw: dict,
                     protocol_params: type, perturb_raw: list[dict], perturb_names: list[str]) -> None:
    dataset_keys = {f.name for f in dataclasses.fields(dataset_params)}
    protocol_keys = {f.name for f in dataclasses.fields(protocol_params)}
    for key, value in overrides.items():
        section, dot, leaf = key.rpartition(".")
        if dot and section == "dataset":
            dataset_raw[leaf] = value
        elif dot and section == "protocol":
            protocol_raw[leaf] = value
        elif dot:
            if section not in perturb_names:
                raise UnknownNameError("split section", section, ["dataset", "protocol", *perturb_names])
            for params, pname in zip(perturb_raw, perturb_names):
                if pname == section:
                    params[leaf] = value
        elif key in dataset_keys and key in protocol_keys:
            raise ConfigError(f"-s {key} is ambiguous: write dataset.{key} or protocol.{key}")
        elif key in dataset_keys:
            dataset_raw[key] = value
        elif key in protocol_keys:
            protocol_raw[key] = value
        else:
            raise UnknownNameError("split parameter", key, dataset_keys | protocol_keys)


def pair_seed(seed: int, pair_id: str) -> np.random.SeedSequence:
    """The random stream of one pair: a function of (run seed, pair id) only, never of worker or order."""
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(pair_id.encode())])


__all__ = ["Split", "PairSpec", "builtin_splits", "pair_seed"]
