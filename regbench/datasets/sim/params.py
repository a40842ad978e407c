"""The simulator's split parameters (``-s key=value``) and the seeds they imply."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

from ...errors import ConfigError

SUBSETS = ("test", "train")


@dataclass(frozen=True)
class SimParams:
    """What to simulate.

    Attributes:
        subset: ``"test"`` or ``"train"``; the two draw their scenes from disjoint seed streams.
        sequences: how many sequences (named ``"00"``, ``"01"``, ...).
        frames: frames per sequence (10 Hz).
        seed: scene seed offset: sequence k of a subset is scene ``seed + k``.
        dynamic: whether vehicles and pedestrians move through the scene.
        beams: number of lasers (64 like KITTI's HDL-64E).
        azimuth_step_deg: horizontal angle between firings.
        max_range_m: maximum range of a return.
    """

    subset: str = "test"
    sequences: int = 1
    frames: int = 100
    seed: int = 0
    dynamic: bool = True
    beams: int = 64
    azimuth_step_deg: float = 0.17
    max_range_m: float = 80.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), {"str": str, "int": int, "bool": bool, "float": (int, float)}[f.type]
            if not isinstance(value, kind) or (isinstance(value, bool) and f.type != "bool"):
                raise ConfigError(f"invalid sim parameters: {f.name} must be a {f.type}, got {value!r}")
        problems = []
        if self.subset not in SUBSETS:
            problems.append(f"subset must be 'test' or 'train', got {self.subset!r}")
        if not 1 <= self.sequences <= 100:
            problems.append(f"sequences must be 1..100, got {self.sequences}")
        if not 2 <= self.frames <= 100_000:
            problems.append(f"frames must be 2..100000 (a pair needs two frames), got {self.frames}")
        if self.seed < 0:
            problems.append(f"seed must be >= 0, got {self.seed}")
        if not 2 <= self.beams <= 256:
            problems.append(f"beams must be 2..256, got {self.beams}")
        if not 0.05 <= self.azimuth_step_deg <= 10.0:
            problems.append(f"azimuth_step_deg must be in [0.05, 10], got {self.azimuth_step_deg}")
        if not 5.0 <= self.max_range_m <= 300.0:
            problems.append(f"max_range_m must be in [5, 300], got {self.max_range_m}")
        if problems:
            raise ConfigError("invalid sim parameters: " + "; ".join(problems))

    def scene_entropy(self, index: int) -> list[int]:
        """Seed words of sequence ``index``: a different first word keeps train and test scenes apart."""
        return [SUBSETS.index(self.subset), self.seed + index]

    def cache_key(self) -> str:
        """A short hash of everything that shapes a sequence's files (not the sequence count: the cache grows)."""
        fields = {k: v for k, v in dataclasses.asdict(self).items() if k != "sequences"}
        return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:12]
