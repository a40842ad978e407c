"""Named splits (a module of its own: a split assembles a run from a dataset, a protocol, ground truth, scan
preparation and perturbations; it is not a dataset). A split is a versioned recipe of dataset + protocol + ground truth + scan preparation + perturbations, as TOML.

Built-in splits live in ``regbench/datasets/splits/*.toml``; a path to any ``.toml`` file works as a split name.
Sections: ``[dataset]`` (name + the dataset's parameters), ``[protocol]`` (name + its parameters), ``[gt]``
(ground-truth refinement, refine.py), ``[scans]`` (voxel grid / crop, cached, scan_cache.py), ``[input]`` (points per
cloud every method is given, input.py) and ``[[perturb]]``.
``-s key=value`` overrides any of their parameters (``-s sequences=08,09``, ``-s stride=2``, ``-s voxel_m=0.3``),
a perturbation's (``-s gaussian.sigma=0.5``), or the protocol itself (``-s protocol=distance``);
``SECTION.KEY`` disambiguates, and ``-s gt_refine=icp`` is short for ``-s gt.refine=icp``.
"""

from __future__ import annotations

import copy
import dataclasses
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import config as cfg
from .core import Cloud, Pair
from .datasets import method_input
from .datasets.method_input import InputParams
from .datasets.pairlist import PairEntry
from .datasets.protocols import PROTOCOLS, pair_id
from .datasets.refine import GtParams, provenance, refine_entries
from .datasets.scan_cache import ScanCache, ScanParams, load_prepared
from .errors import ConfigError, UnknownNameError

SPLIT_DIR = Path(__file__).parent / "datasets" / "splits"


def builtin_splits() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SPLIT_DIR.glob("*.toml"))}


def split_path(name: str) -> Path:
    """The file of a built-in split name or of a path to a .toml file."""
    path = Path(name)
    if path.suffix == ".toml":
        if not path.is_file():
            raise ConfigError(f"split file not found: {path}")
        return path
    known = builtin_splits()
    if name not in known:
        raise UnknownNameError("split", name, known)
    return known[name]


def read_split_file(name: str) -> tuple[str, dict[str, Any]]:
    """(split name, parsed TOML) for a built-in name or a path to a .toml file."""
    from .toml_files import read_toml, validate_split

    path = split_path(name)
    return path.stem, validate_split(read_toml(path, "split file"), path)


@dataclass(frozen=True)
class PairSpec:
    """A pair before its scans are read: frames (i, j) of a sequence, the ground truth mapping j into i, and
    where that ground truth came from."""

    index: int
    pair_id: str
    seq: str
    target_frame: int
    source_frame: int
    T_gt: np.ndarray = field(compare=False)
    gt_provenance: str = ""
    # facts about the pair that go into its stored meta: ``gt`` (a refined ground truth's residual and
    # convergence, refine.py), ``missing`` (a listed pair whose scans are absent: scored as a miss, unread)
    info: dict = field(default_factory=dict, compare=False)


class Split:
    """A resolved split: dataset, protocol, ground truth, scan preparation and perturbations, every parameter typed.

    ``poses_only`` forms pose-based pairs as on a complete download, even where scans are missing (for freezing a
    protocol from poses alone: ``regbench data pairs --poses-only``).
    """

    def __init__(self, name: str, overrides: dict[str, str] | None = None, data_root: Path | None = None,
                 extra_perturb: list[str] | None = None, poses_only: bool = False):
        from .perturbations.base import build as build_perturbation
        from .perturbations.base import parse_spec
        from .registry import datasets

        path = split_path(name)
        self.name, raw = read_split_file(name)
        self.description = str(raw.get("description", ""))
        self.version = int(raw.get("version", 1))
        self.poses_only = poses_only
        overrides = dict(overrides or {})
        dataset_raw = dict(raw.get("dataset", {}))
        protocol_raw = dict(raw.get("protocol", {"name": "consecutive"}))
        gt_raw, scans_raw = dict(raw.get("gt", {})), dict(raw.get("scans", {}))
        input_raw = dict(raw.get("input", {}))
        perturb_raw = [dict(p) for p in raw.get("perturb", [])]
        for spec in extra_perturb or []:
            pname, params = parse_spec(spec)
            perturb_raw.append({"name": pname, **params})
        if "name" not in dataset_raw:
            raise ConfigError(f"split {self.name!r} has no [dataset] name")
        dataset_cls = datasets.get(dataset_raw.pop("name"))

        protocol_name = protocol_raw.pop("name", "consecutive")
        if "path" in protocol_raw:  # a pair list named in a split file is found beside it
            protocol_raw["path"] = str(path.parent / str(protocol_raw["path"]))
        switched = overrides.pop("protocol.name", None)
        switched = overrides.pop("protocol", None) or switched
        if switched and switched != protocol_name:  # only the parameters every protocol has carry over
            protocol_name = switched
            protocol_raw = {k: v for k, v in protocol_raw.items() if k == "exclude"}
        if protocol_name not in PROTOCOLS:
            raise UnknownNameError("protocol", protocol_name, PROTOCOLS)
        self._protocol = PROTOCOLS[protocol_name]
        protocol_cls = self._protocol.Config

        perturb_names = [p.get("name", "") for p in perturb_raw]
        sections = {"dataset": (dataset_raw, dataset_cls.Config), "protocol": (protocol_raw, protocol_cls),
                    "gt": (gt_raw, GtParams), "scans": (scans_raw, ScanParams), "input": (input_raw, InputParams)}
        _apply_overrides(overrides, sections, perturb_raw, perturb_names)

        self.dataset = dataset_cls(cfg.build(dataset_cls.Config, dataset_raw, what=f"{dataset_cls.name} parameter"),
                                   data_root=data_root)
        self.protocol_name = protocol_name
        self.protocol = cfg.build(protocol_cls, protocol_raw, what=f"{protocol_name} protocol parameter")
        self.gt = cfg.build(GtParams, gt_raw, what="gt parameter")
        self.scans = cfg.build(ScanParams, scans_raw, what="scans parameter")
        self.input = cfg.build(InputParams, input_raw, what="input parameter")
        self.perturbations = [build_perturbation(p.pop("name"), p) for p in perturb_raw]
        self._input_at = method_input.position(self.perturbations)
        base = self.dataset.gt_provenance
        self.gt_provenance = provenance(self.gt, base) if self.gt.active else base
        self._scan_cache: ScanCache | None = None

    def resolved(self) -> dict[str, Any]:
        """Every parameter as it will be used, for the run's metadata."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            "dataset": {"name": self.dataset.name, **cfg.as_dict(self.dataset.params),
                        # a generated dataset's version (the simulator's world); absent for data read from disk,
                        # so their identities (and stored runs) stay as they were
                        **({"data_version": self.dataset.data_version} if self.dataset.data_version else {})},
            "protocol": {"name": self.protocol_name, **cfg.as_dict(self.protocol)},
            "gt": cfg.as_dict(self.gt),
            "scans": cfg.as_dict(self.scans),
            "perturb": [{"name": p.name, **cfg.as_dict(p.params)} for p in self.perturbations],
            # only when set: a full-scan split keeps the identity (and the stored runs) it had before [input]
            **({"input": cfg.as_dict(self.input)} if self.input.active else {}),
        }

    def clean(self) -> Split:
        """This split without its perturbation chain: the scans as the dataset gives them, in the split's input
        setting (what every method of the split is given), for views that show a pair before and after."""
        bare = copy.copy(self)
        bare.perturbations = []
        bare._input_at = method_input.position(bare.perturbations)
        return bare

    def entries(self, progress=None, limit: int | None = None) -> list[PairEntry]:
        """The split's pairs (the first ``limit``) with their ground truth and its provenance, excluded pairs
        dropped, refined when ``gt.refine`` is ``icp`` or ``fcgf`` (which reads the scans of the pairs not refined before;
        ``progress(done, total)``)."""
        excluded = set(self.protocol.exclude)
        entries = [e for e in self._select() if pair_id(e.seq, e.target, e.source) not in excluded]
        entries = entries[:limit] if limit else entries
        if self.gt.active:
            entries = refine_entries(self.dataset, entries, self.gt, progress)
        kinds = sorted({e.provenance for e in entries})
        if kinds:
            self.gt_provenance = kinds[0] if len(kinds) == 1 else "mixed: " + "; ".join(kinds)
        return entries

    def pairs(self, progress=None, limit: int | None = None) -> list[PairSpec]:
        """The pairs of the split (the first ``limit``); from poses alone unless the ground truth is refined."""
        return [PairSpec(k, pair_id(e.seq, e.target, e.source), e.seq, e.target, e.source, e.T, e.provenance, e.info)
                for k, e in enumerate(self.entries(progress, limit))]

    def _select(self) -> list[PairEntry]:
        return self._protocol.select(self.dataset, self.protocol, self.poses_only)

    def load_clouds(self, spec: PairSpec) -> tuple[Cloud, Cloud]:
        """The prepared (source, target) scans of ``spec``, read or taken from the scan cache, not perturbed."""
        if self.scans.active and self._scan_cache is None:
            self._scan_cache = ScanCache()
        target = load_prepared(self.dataset, spec.seq, spec.target_frame, self.scans, self._scan_cache)
        source = load_prepared(self.dataset, spec.seq, spec.source_frame, self.scans, self._scan_cache)
        return source, target

    def load_pair(self, spec: PairSpec, rng: np.random.Generator, clouds: tuple[Cloud, Cloud] | None = None) -> Pair:
        """The scans of ``spec`` (``clouds`` when given, else :meth:`load_clouds`) through the perturbation chain,
        drawing from ``rng``."""
        source, target = clouds if clouds is not None else self.load_clouds(spec)
        pair = Pair(spec.pair_id, source, target, np.array(spec.T_gt),
                    gt_provenance=spec.gt_provenance or self.dataset.gt_provenance)
        pair.meta.update({k: v for k, v in spec.info.items() if k != "missing"})
        for k, perturbation in enumerate(self.perturbations):
            if k == self._input_at:
                pair = method_input.apply(pair, self.input, rng)
            pair = perturbation.apply(pair, rng)
        if self._input_at == len(self.perturbations):
            pair = method_input.apply(pair, self.input, rng)
        return pair


def _apply_overrides(overrides: dict[str, str], sections: dict[str, tuple[dict, type]], perturb_raw: list[dict],
                     perturb_names: list[str]) -> None:
    keys = {name: {f.name for f in dataclasses.fields(cls)} for name, (_, cls) in sections.items()}
    for key, value in overrides.items():
        section, dot, leaf = key.rpartition(".")
        if dot:
            if section in sections:
                sections[section][0][leaf] = value  # an unknown leaf is reported with suggestions when built
            elif section in perturb_names:
                for params, pname in zip(perturb_raw, perturb_names):
                    if pname == section:
                        params[leaf] = value
            else:
                raise UnknownNameError("split section", section, [*sections, *perturb_names])
            continue
        owners = [name for name, fields in keys.items() if key in fields]
        if not owners and key.startswith("gt_") and key[3:] in keys["gt"]:
            owners, key = ["gt"], key[3:]
        if len(owners) > 1:
            raise ConfigError(f"-s {key} is ambiguous: write {' or '.join(f'{o}.{key}' for o in owners)}")
        if not owners:
            known = set().union(*keys.values()) | {f"gt_{k}" for k in keys["gt"]} | {"protocol"}
            raise UnknownNameError("split parameter", key, known)
        sections[owners[0]][0][key] = value


def pair_seed(seed: int, pair_id: str) -> np.random.SeedSequence:
    """The random stream of one pair: a function of (run seed, pair id) only, never of worker or order. Seeds are
    32-bit (limits.check_seed): a wider one would collide with the seed it folds onto."""
    from .limits import check_seed

    return np.random.SeedSequence([check_seed(seed), zlib.crc32(pair_id.encode())])


def pair_streams(seed: int, pair_id: str) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """The pair's two independent streams, (data, method): the data stream draws the perturbations and the input
    sampling, the method stream seeds whatever randomness the method uses. Every caller that evaluates, trains on or
    draws a pair takes them from here, so one pair id gets the same clouds in ``run``, ``train`` and ``show``."""
    data, method = pair_seed(seed, pair_id).spawn(2)
    return data, method


__all__ = ["Split", "PairSpec", "builtin_splits", "pair_seed", "pair_streams"]
