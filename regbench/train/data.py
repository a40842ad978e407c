"""Training and validation pairs from splits, with random streams that depend on (seed, epoch, pair) only.

Training pair k of epoch e is read and perturbed (the split's own chain, then the augmentation) with
``SeedSequence([seed, epoch, crc32(pair_id)])``; the epoch's order is a permutation drawn from ``[seed, epoch]``.
Nothing depends on what ran before, so a resumed run replays exactly the pairs and draws of an uninterrupted one.
Validation pairs use the benchmark's own stream (``pair_seed(seed, pair_id)``, first child, as ``regbench run``),
the same draws every epoch.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import dataclass, field

import numpy as np

from .. import se3
from ..errors import RegbenchError

DEFAULT_AUGMENT = ("gaussian:sigma=0.25",)


@dataclass
class TrainPair:
    """One pair as the trainer hands it to a method: the source already moved by the split's initial guess.

    ``T_gt`` maps that moved source into the target; ``T_init`` is the guess it was moved by (a benchmark run scores
    ``estimate @ T_init`` against the split's own ground truth ``T_gt @ T_init``).
    """

    pair_id: str
    source: np.ndarray
    target: np.ndarray
    T_gt: np.ndarray
    T_init: np.ndarray = field(default_factory=lambda: np.eye(4))


class PairSource:
    """The pairs of one split (the first ``limit``), loaded with seeded streams; ``augment``: perturbation specs
    (``NAME:K=V,...``) applied after the split's own chain."""

    def __init__(self, split_name: str, overrides: dict[str, str] | None = None, limit: int | None = None,
                 augment: tuple[str, ...] = (), data_root: str | None = None, role: str = "training"):
        from ..perturbations.base import build as build_perturbation
        from ..perturbations.base import parse_spec
        from ..recipe import Recipe

        if limit is not None and limit < 1:
            raise RegbenchError(f"the {role} limit must be >= 1, got {limit}")
        self.split = Recipe(split=split_name, split_overrides=overrides or {}, data_root=data_root).build_split()
        self.augment = [build_perturbation(name, params) for name, params in map(parse_spec, augment)]
        self.augment_specs = list(augment)
        self.specs = self.split.pairs(limit=limit)
        if not self.specs:
            raise RegbenchError(f"split {self.split.name!r} has no pairs for {role}")
        self.role = role

    def __len__(self) -> int:
        return len(self.specs)

    @property
    def pair_ids(self) -> list[str]:
        return [s.pair_id for s in self.specs]

    def fingerprint(self) -> str:
        """A hash of everything that decides the data: the resolved split (version, dataset, protocol, ground
        truth, scans, perturbations), the augmentation and the pair list."""
        facts = {"split": self.split.resolved(), "augment": self.augment_specs, "pairs": self.pair_ids}
        return hashlib.sha256(json.dumps(facts, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def content_fingerprint(self, seed: int, probes: int = 3) -> str:
        """A hash of the data itself: the pair ids, the augmentation, and the arrays of ``probes`` pairs spread
        over the split (first, middle, last), loaded exactly as the first epoch (training) or a run (validation)
        loads them. A resume compares this, not :meth:`fingerprint`: a new regbench that describes the same split
        with more fields (a new protocol option at its default) still feeds the same data, and can continue."""
        h = hashlib.sha256(json.dumps({"augment": self.augment_specs, "pairs": self.pair_ids}).encode())
        n = len(self)
        for index in sorted({round(k * (n - 1) / max(probes - 1, 1)) for k in range(probes)}):
            pair = (self.training_pair(index, seed, 1)[0] if self.role == "training"
                    else self.validation_pair(index, seed))
            for array in (pair.source, pair.target, pair.T_gt, pair.T_init):
                h.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        return h.hexdigest()[:16]

    def describe(self) -> dict:
        return {"name": self.split.name, "version": self.split.version, "pairs": len(self),
                "augment": self.augment_specs, "fingerprint": self.fingerprint(), "resolved": self.split.resolved()}

    def epoch_order(self, seed: int, epoch: int) -> list[int]:
        return [int(k) for k in np.random.default_rng([int(seed) & 0xFFFFFFFF, epoch]).permutation(len(self))]

    @staticmethod
    def stream(seed: int, epoch: int, pair_id: str) -> np.random.SeedSequence:
        return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(epoch), zlib.crc32(pair_id.encode())])

    def training_pair(self, index: int, seed: int, epoch: int) -> tuple[TrainPair, int]:
        """Pair ``index`` as epoch ``epoch`` sees it, and the torch seed of its step."""
        spec = self.specs[index]
        data_seq, torch_seq = self.stream(seed, epoch, spec.pair_id).spawn(2)
        rng = np.random.default_rng(data_seq)
        pair = self.split.load_pair(spec, rng)
        for perturbation in self.augment:
            pair = perturbation.apply(pair, rng)
        return self._moved(pair), int(torch_seq.generate_state(1)[0])

    def validation_pair(self, index: int, seed: int) -> TrainPair:
        """Pair ``index`` exactly as ``regbench run --seed SEED`` benchmarks it."""
        from ..split import pair_streams

        spec = self.specs[index]
        data_seq, _ = pair_streams(seed, spec.pair_id)
        return self._moved(self.split.load_pair(spec, np.random.default_rng(data_seq)))

    @staticmethod
    def _moved(pair) -> TrainPair:
        """The harness's convention: methods start from the identity, the source moved by ``T_init``."""
        T_init = np.asarray(pair.T_init, dtype=np.float64)
        source = pair.source.points
        if not np.allclose(T_init, np.eye(4)):
            source = se3.apply(T_init, source).astype(np.float32)
        return TrainPair(pair.pair_id, source, pair.target.points, np.asarray(pair.T_gt) @ se3.inv(T_init), T_init)
