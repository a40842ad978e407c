"""Rows compared on the same pairs: common pairs, per-pair quantities, intervals, paired tests and their marks.

A report's rows are compared only on pairs they share. A pair is known by its run's seed and its id
(``0:00/000012-000011``): runs of one split and seed see the same pairs and the same seeded perturbations, so the
tests are paired. Several seeds of one method and split are one row: its numbers are the mean over the seeds,
its tests pool the seeds' pairs (each kept apart by its key), its interval resamples each seed's pairs with the
same draws and averages.

Every number here is recomputed from the per-pair columns of the store (:class:`~regbench.reports.stats.
PairStat`), and equals the metrics' own summary on the same pairs (tested).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ..errors import RegbenchError
from ..metrics.pose_error import Thresholds
from . import stats
from .stats import PairStat

PAIR_MODES = ("common", "all")
CI_STYLES = ("pm", "interval")
TIE_MARK = "≈"


@dataclass(frozen=True)
class ReportOptions:
    """How a report compares its rows: on common pairs or all, the interval's level (None: no intervals),
    how it prints, the seed and size of the bootstrap, the tests' level."""

    pairs: str = "common"
    ci: float | None = stats.CONFIDENCE
    ci_style: str = "pm"
    seed: int = 0
    resamples: int = stats.N_RESAMPLES
    alpha: float = stats.ALPHA

    def __post_init__(self):
        if self.pairs not in PAIR_MODES:
            raise RegbenchError(f"--pairs must be one of {', '.join(PAIR_MODES)}, got {self.pairs!r}")
        if self.ci_style not in CI_STYLES:
            raise RegbenchError(f"--ci-style must be one of {', '.join(CI_STYLES)}, got {self.ci_style!r}")
        if self.ci is not None and not 0.5 <= self.ci < 1:
            raise RegbenchError(f"--ci is a confidence level in [0.5, 1), e.g. 0.9 or 0.95; got {self.ci}")
        if self.resamples < 100:
            raise RegbenchError(f"a bootstrap needs at least 100 resamples, got {self.resamples}")


def pair_keys(run) -> np.ndarray:
    """``seed:pair_id`` of every stored pair of a run."""
    return (f"{run.meta.get('seed', 0)}:" + run.pairs["pair_id"].astype(str)).to_numpy()


def sequences_of(keys: np.ndarray) -> np.ndarray:
    """The sequence (or scene) of each pair key: its id's part before ``/``, "" where there is none."""
    ids = (str(k).split(":", 1)[1] for k in keys)
    return np.array([i.rsplit("/", 1)[0] if "/" in i else "" for i in ids], dtype=str)


@dataclass(frozen=True)
class PairCount:
    """How many pairs a row had in its column group and how many the comparison used."""

    row: str
    group: str
    stored: int
    used: int

    @property
    def left_out(self) -> int:
        return self.stored - self.used


def restrict_to_common(runs: list, mode: str = "common") -> tuple[list, list[PairCount], list[str]]:
    """``runs`` (grouped: :func:`~regbench.reports.tables.unique_runs`) with each column group's runs cut to the
    pairs every row of that group has (``mode="common"``), the pair counts per row, and notes (a group whose
    rows share no pair is kept whole, and said to be not comparable)."""
    by_group: dict[str, dict[str, list]] = {}
    for run in runs:
        by_group.setdefault(run.split_group, {}).setdefault(run.row, []).append(run)
    keep: dict[str, np.ndarray] = {}
    counts, notes = [], []
    for group, rows in by_group.items():
        keysets = {row: set().union(*(set(pair_keys(r)) for r in members)) for row, members in rows.items()}
        common = set.intersection(*keysets.values()) if mode == "common" else None
        if common is not None and not common and len(rows) > 1:
            notes.append(f"`{group}`: its rows share no pair (different seeds or pair sets?), so they are shown on "
                         f"all their pairs and not ranked")
            common = None
        for row, members in rows.items():
            used = 0
            for run in members:
                keys = pair_keys(run)
                mask = np.ones(keys.size, bool) if common is None else pd.Index(keys).isin(list(common))
                keep[run.run_id] = mask
                used += int(mask.sum())
            counts.append(PairCount(row, group, len(keysets[row]), used))
    out = []
    for run in runs:
        mask = keep[run.run_id]
        if mask.all():
            out.append(run)
        elif mask.any():
            out.append(replace(run, pairs=run.pairs[mask].reset_index(drop=True)))
        else:
            notes.append(f"run {run.run_id}: none of its pairs is common to the rows of `{run.split_group}` "
                         f"(seed {run.meta.get('seed', 0)}), so it is left out")
    return out, counts, notes


# --- per-pair quantities ----------------------------------------------------------------------------------------

def _col(pairs: pd.DataFrame, name: str) -> np.ndarray:
    return pairs[name].to_numpy(dtype=np.float64) if name in pairs else np.full(len(pairs), np.nan)


def success(pairs: pd.DataFrame, thresholds: Thresholds) -> np.ndarray:
    """The recall's success of every pair (failed pairs never succeed)."""
    ok = (pairs["status"] == "ok").to_numpy()
    return ok & (_col(pairs, "rre_deg") < thresholds.rot_deg) & (_col(pairs, "rte_m") < thresholds.trans_m)


def quantities(pairs: pd.DataFrame, thresholds: Thresholds) -> dict[str, np.ndarray]:
    """Per-pair values the numbers and the tests are made of: the isotropic errors and their squares, the paper
    convention's per-pair mean absolute and mean squared axis errors, and the success."""
    dt = np.stack([_col(pairs, f"dt_{a}_m") for a in "xyz"], axis=1)
    dr = np.stack([_col(pairs, f"dr_{k}_deg") for k in range(3)], axis=1)
    rte, rre = _col(pairs, "rte_m"), _col(pairs, "rre_deg")
    return {"paper_t_abs": np.abs(dt).mean(axis=1), "paper_t_sq": (dt**2).mean(axis=1),
            "paper_r_abs": np.abs(dr).mean(axis=1), "paper_r_sq": (dr**2).mean(axis=1),
            "rte": rte, "rte_sq": rte**2, "rre": rre, "rre_sq": rre**2,
            "success": success(pairs, thresholds).astype(np.float64)}


# column key -> (how the number is made: kind, quantity, scale, root, over successes only) and its paired test
# (quantity, test): the signed-rank test of the per-pair error the number aggregates, McNemar for the recall
_NUMBERS = {
    "paper_rte_mae_cm": ("ratio", "paper_t_abs", 100.0, False, False),
    "paper_rte_rmse_cm": ("ratio", "paper_t_sq", 100.0, True, False),
    "paper_rre_mae_deg": ("ratio", "paper_r_abs", 1.0, False, False),
    "paper_rre_rmse_deg": ("ratio", "paper_r_sq", 1.0, True, False),
    "iso_rte_mae_cm": ("ratio", "rte", 100.0, False, False),
    "iso_rte_rmse_cm": ("ratio", "rte_sq", 100.0, True, False),
    "iso_rte_median_cm": ("median", "rte", 100.0, False, False),
    "iso_rre_mae_deg": ("ratio", "rre", 1.0, False, False),
    "iso_rre_rmse_deg": ("ratio", "rre_sq", 1.0, True, False),
    "iso_rre_median_deg": ("median", "rre", 1.0, False, False),
    "rr_pct": ("ratio", "success", 100.0, False, False),
    "te_cm": ("ratio", "rte", 100.0, False, True),
    "re_deg": ("ratio", "rre", 1.0, False, True),
}
TESTS = {key: (("success", "mcnemar", False) if key == "rr_pct" else
               (quantity.removesuffix("_sq").removesuffix("_abs") + ("_abs" if quantity.startswith("paper") else ""),
                "wilcoxon", successes))
         for key, (_, quantity, _, _, successes) in _NUMBERS.items()}
TESTED_KEYS = tuple(_NUMBERS)


def pair_stats(q: dict[str, np.ndarray]) -> dict[str, PairStat]:
    """The :class:`PairStat` of every printed number with an interval, from :func:`quantities`."""
    out = {}
    for key, (kind, name, scale, root, successes) in _NUMBERS.items():
        if successes:
            s = q["success"]
            out[key] = PairStat("ratio", np.where(s > 0, q[name], 0.0), s, scale)
        else:
            out[key] = PairStat(kind, q[name], None, scale, root)
    return out


# --- rows: numbers, intervals, tests -------------------------------------------------------------------------

@dataclass
class Unit:
    """One table row in one column group: its runs (one per seed), each cut to the compared pairs."""

    row: str
    group: str
    runs: list
    keys: list[np.ndarray] = field(default_factory=list)
    q: list[dict[str, np.ndarray]] = field(default_factory=list)

    @property
    def seeds(self) -> list:
        return [run.meta.get("seed", 0) for run in self.runs]

    def pooled(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(keys, values) of a quantity over every seed's pairs, sorted by key (computed once)."""
        cache = self.__dict__.setdefault("_pooled", {})
        if "keys" not in cache:
            keys = np.concatenate(self.keys)
            cache["order"] = np.argsort(keys, kind="stable")
            cache["keys"] = keys[cache["order"]]
        if name not in cache:
            cache[name] = np.concatenate([q[name] for q in self.q])[cache["order"]]
        return cache["keys"], cache[name]


def units(runs: list, thresholds: Thresholds) -> dict[tuple[str, str], Unit]:
    out: dict[tuple[str, str], Unit] = {}
    for run in runs:
        unit = out.setdefault((run.row, run.split_group), Unit(run.row, run.split_group, []))
        unit.runs.append(run)
        unit.keys.append(pair_keys(run))
        unit.q.append(quantities(run.pairs, thresholds))
    return out


def intervals(units_: dict[tuple[str, str], Unit], options: ReportOptions) -> dict[tuple[str, str, str], tuple]:
    """(row, group, key) -> (lo, hi) of every tested number: a percentile bootstrap over pairs, or a cluster
    bootstrap over sequences and their pairs where the pairs come from several (:func:`stats.resample_counts`).
    Runs over the same pairs share the draws (a paired bootstrap), in whatever column group; a row of several
    seeds averages its seeds' replicates."""
    out = {}
    if options.ci is None:
        return out
    draws: dict[tuple, np.ndarray] = {}
    for (row, group), unit in units_.items():
        replicate_sets = []
        for keys, q in zip(unit.keys, unit.q):
            order = np.argsort(keys, kind="stable")  # the draws index pairs by key, whatever the stored order
            signature = tuple(keys[order])  # the same pairs get the same draws, in every column group
            if signature not in draws:
                clusters = sequences_of(keys[order])
                rng = stats.rng_for(options.seed, str(keys.size), str(signature[0]), str(signature[-1]))
                draws[signature] = stats.Draws(stats.resample_counts(keys.size, options.resamples, rng,
                                                                     clusters if len(set(clusters)) > 1 else None))
            ordered = {name: values[order] for name, values in q.items()}
            replicate_sets.append(stats.replicates(pair_stats(ordered), draws[signature]))
        for key in TESTED_KEYS:
            replicates = np.mean([r[key] for r in replicate_sets], axis=0)
            out[(row, group, key)] = stats.interval(replicates, options.ci)
    return out


def bootstrap_kind(unit_keys: Iterable[np.ndarray]) -> str:
    """What an interval resampled: "pairs", or "sequences and their pairs" where they come from several."""
    return "sequences, then their pairs (cluster bootstrap)" if any(
        len(set(sequences_of(k))) > 1 for k in unit_keys) else "pairs"


def paired_test(a: Unit, b: Unit, key: str) -> stats.TestResult:
    """The test of column ``key`` between two rows, on the pairs both have (over successes only: the pairs
    both got right)."""
    quantity, test, successes = TESTS[key]
    keys_a, values_a = a.pooled(quantity)
    keys_b, values_b = b.pooled(quantity)
    if keys_a.size == keys_b.size and (keys_a == keys_b).all():  # the common pairs: no intersection to make
        ia = ib = slice(None)
    else:
        _, ia, ib = np.intersect1d(keys_a, keys_b, assume_unique=True, return_indices=True)
    va, vb = values_a[ia], values_b[ib]
    if test == "mcnemar":
        return stats.mcnemar(va > 0, vb > 0)
    if successes:
        sa, sb = a.pooled("success")[1][ia], b.pooled("success")[1][ib]
        both = (sa > 0) & (sb > 0)
        va, vb = va[both], vb[both]
    return stats.wilcoxon(va, vb)
