"""The statistics of a report: bootstrap intervals, paired tests, Holm's correction, Friedman and Nemenyi.

Every printed number of the accuracy and recall tables is a statistic of per-pair values (:class:`PairStat`):
a ratio of weighted sums (RR, MAE, RMSE, TE / RE over the successes) or a weighted median. With integer
weights that count how often each pair was drawn, one resample is one row of a weight matrix, so the bootstrap
of every number of a run is a matrix product (ratios) or one cumulative sum over the pairs sorted once
(medians): no Python loop per resample or per pair.

- :func:`resample_counts`: the bootstrap's draws as counts, over pairs (``rng.integers``, the same draws a plain
  loop ``x[rng.integers(0, n, (B, n))[b]]`` makes) or, where the pairs come from several sequences or scenes,
  a two-stage cluster bootstrap (sequences drawn with replacement, then each drawn sequence's pairs).
- :func:`interval`: the percentile interval of the replicates (scipy's ``method="percentile"``).
- :func:`wilcoxon` (signed-rank on paired differences, ``scipy.stats.wilcoxon``), :func:`mcnemar` (exact: a
  binomial test on the discordant pairs), :func:`holm` (step-down adjusted p-values).
- :func:`friedman` and :func:`nemenyi_cd`: the critical-difference analysis across splits (Demšar 2006).

This module imports numpy and scipy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

N_RESAMPLES = 1000
CONFIDENCE = 0.95
ALPHA = 0.05
MIN_PAIRS = 6  # below this a two-sided signed-rank or sign test cannot reach p < 0.05 (exact p >= 0.0625 at n = 5)


@dataclass(frozen=True)
class PairStat:
    """One printed number as a function of per-pair weights ``w`` (all ones: the number itself).

    ``kind="ratio"``: ``scale * (sum w*num / sum w*den) ** (1/2 if root else 1)`` (``den`` None: the count);
    ``kind="median"``: ``scale * median`` of ``num`` repeated ``w`` times (numpy's median: the mean of the two
    middle values of an even count).
    """

    kind: str
    num: np.ndarray
    den: np.ndarray | None = None
    scale: float = 1.0
    root: bool = False

    def value(self) -> float:
        """The statistic itself (every weight 1), in float64."""
        if self.num.size == 0 or not np.isfinite(self.num).all():
            return float("nan")
        if self.kind == "median":
            return float(self.scale * np.median(self.num))
        bottom = float(self.num.size if self.den is None else self.den.sum())
        if bottom <= 0:
            return float("nan")
        value = float(self.num.sum()) / bottom
        return float(self.scale * (math.sqrt(value) if self.root else value))

    def replicates(self, weights: np.ndarray) -> np.ndarray:
        """The statistic under each row of ``weights`` (B, n): (B,)."""
        return replicates({"s": self}, Draws(weights))["s"]


class Draws:
    """Bootstrap counts (B, n) kept in the two layouts the statistics need: float32 rows for the weighted sums
    (one matrix product for every ratio of a run), and an (n, B) integer copy whose rows, gathered in the order
    of sorted values and summed down the pairs, give every resample's cumulative weights for the medians."""

    def __init__(self, counts: np.ndarray):
        counts = np.asarray(counts)
        self.counts = counts
        self.rows = counts.astype(np.float32)  # counts are exact in float32; half the memory traffic of float64
        self.columns = np.ascontiguousarray(counts.T.astype(np.int32))
        self.totals = counts.sum(axis=1)

    @property
    def n_resamples(self) -> int:
        return self.counts.shape[0]


def replicates(statistics: dict[str, PairStat], draws: Draws) -> dict[str, np.ndarray]:
    """Every statistic under every resample, computed together: one matrix product gives the ratios'
    numerators and denominators and, for each median, the count of draws below its window (:func:`
    weighted_median`); the medians then search their windows."""
    out: dict[str, np.ndarray] = {}
    vectors: list[np.ndarray] = []
    ratios, medians = {}, {}
    for key, stat in statistics.items():
        if stat.num.size == 0 or not np.isfinite(stat.num).all():
            out[key] = np.full(draws.n_resamples, np.nan)
        elif stat.kind == "ratio":
            ratios[key] = (len(vectors), None if stat.den is None else len(vectors) + 1)
            vectors += [stat.num] if stat.den is None else [stat.num, stat.den]
        else:
            order = np.argsort(stat.num, kind="stable")
            start = _window_start(stat.num.size)
            below = np.zeros(stat.num.size)
            below[order[:start]] = 1.0
            medians[key] = (order, start, len(vectors))
            vectors.append(below)
    # float32 products, summed in float32 by BLAS: a relative error ~1e-6 of an interval's ends, far below the
    # printed precision, for half the time of float64 (counts below a window are whole numbers, exact to 2^24)
    sums = (draws.rows @ np.stack(vectors, axis=1).astype(np.float32)).astype(np.float64) if vectors else None
    for key, (i, j) in ratios.items():
        stat = statistics[key]
        top, bottom = sums[:, i], (draws.totals if j is None else sums[:, j])
        with np.errstate(invalid="ignore", divide="ignore"):
            value = np.where(bottom > 0, top / np.where(bottom > 0, bottom, 1), np.nan)
        out[key] = stat.scale * (np.sqrt(value) if stat.root else value)
    for key, (order, start, i) in medians.items():
        below = np.rint(sums[:, i]).astype(np.int64)  # sums of whole counts
        out[key] = statistics[key].scale * _median(statistics[key].num, order, draws, start, below)
    return out


WINDOW = 256  # sorted values searched around the middle for a resample's median


def _window_start(n: int) -> int:
    return n // 2 - WINDOW // 2 if n > 2 * WINDOW else 0


def weighted_median(values: np.ndarray, weights) -> np.ndarray:
    """numpy's median of ``values`` with each repeated ``weights[b]`` times, for every row b: (B,)."""
    draws = weights if isinstance(weights, Draws) else Draws(weights)
    order = np.argsort(values, kind="stable")
    start = _window_start(values.size)
    below = draws.columns[order[:start]].sum(axis=0, dtype=np.int64)
    return _median(values, order, draws, start, below)


def _median(values: np.ndarray, order: np.ndarray, draws: Draws, start: int, below: np.ndarray) -> np.ndarray:
    """The weighted median from the values' sort ``order``: in the expanded sorted array of N_b items, the middle
    positions (N_b - 1) // 2 and N_b // 2 are found on the cumulative weights. They are looked for first among
    the :data:`WINDOW` sorted values from ``start`` (``below``: each resample's draws before it), where a
    resample's median lies but for a few resamples in a million; the resamples the window misses search all
    values. The same answer as a full search, a quarter of the work on a thousand pairs."""
    x = values[order]
    total = draws.totals
    n = values.size
    end = min(n, start + WINDOW) if start else n
    counts = draws.columns[order[start:end]]
    within = counts.sum(axis=0, dtype=np.int64)
    positions = []
    for k in ((total - 1) // 2, total // 2):
        hit = (below <= k) & (k < below + within)
        pos = np.empty(k.size, dtype=np.int64)
        if hit.any():
            pos[hit] = start + _position(counts[:, hit], (k - below)[hit])
        if not hit.all():
            pos[~hit] = _position(draws.columns[order][:, ~hit], k[~hit])
        positions.append(pos)
    out = (x[positions[0]] + x[positions[1]]) / 2.0
    return np.where(total > 0, out, np.nan)


_BLOCK = 32


def _position(counts: np.ndarray, k: np.ndarray) -> np.ndarray:
    """For each column b of ``counts`` (n, B), the first row j whose cumulative count exceeds ``k[b]``.

    A cumulative sum down all n rows is numpy's slow accumulate; instead the rows are summed in blocks of 32
    (a fast reduction), the block holding position k is found on the blocks' cumulative sums, and only that
    block's 32 counts are accumulated."""
    n, b = counts.shape
    pad = (-n) % _BLOCK
    if pad:
        counts = np.concatenate([counts, np.zeros((pad, b), counts.dtype)])
    blocks = counts.reshape(-1, _BLOCK, b)
    ends = np.cumsum(blocks.sum(axis=1), axis=0)  # (n / 32, B)
    block = np.argmax(ends > k[None, :], axis=0)  # (B,)
    before = np.where(block > 0, ends[np.maximum(block - 1, 0), np.arange(b)], 0)
    inside = np.cumsum(blocks[block, :, np.arange(b)], axis=1) + before[:, None]  # (B, 32)
    return block * _BLOCK + np.argmax(inside > k[:, None], axis=1)


def resample_counts(n: int, n_resamples: int, rng: np.random.Generator,
                    clusters: np.ndarray | None = None) -> np.ndarray:
    """(n_resamples, n) counts of how often each pair is drawn in each bootstrap resample.

    Without ``clusters`` (or with a single one): n pairs drawn with replacement, ``rng.integers(0, n, (B, n))``.
    With ``clusters`` (a label per pair, two or more labels): a two-stage cluster bootstrap. Stage one draws as
    many clusters as there are, with replacement (``rng.integers(0, C, (B, C))``); stage two draws, for every
    time a cluster was drawn, that cluster's own number of pairs with replacement from its pairs (for cluster j
    in label order, ``rng.integers(0, n_j, (B, C * n_j))``, the first ``times * n_j`` of each row used).
    """
    if clusters is None or len(set(clusters.tolist())) < 2:
        idx = rng.integers(0, n, (n_resamples, n))
        offsets = (np.arange(n_resamples) * n)[:, None]
        return np.bincount((idx + offsets).ravel(), minlength=n_resamples * n).reshape(n_resamples, n)
    labels, members = np.unique(np.asarray(clusters), return_inverse=True)
    c = labels.size
    drawn = rng.integers(0, c, (n_resamples, c))
    times = np.stack([(drawn == j).sum(axis=1) for j in range(c)], axis=1)  # (B, C)
    counts = np.zeros((n_resamples, n), dtype=np.int64)
    for j in range(c):
        where = np.flatnonzero(members == j)
        size = where.size
        draws = rng.integers(0, size, (n_resamples, c * size))
        used = np.arange(c * size)[None, :] < (times[:, j] * size)[:, None]
        offsets = (np.arange(n_resamples) * size)[:, None]
        flat = (draws + offsets)[used]
        counts[:, where] = np.bincount(flat, minlength=n_resamples * size).reshape(n_resamples, size)
    return counts


def interval(replicates: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates (NaN replicates, e.g. no success drawn, dropped)."""
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0:
        return float("nan"), float("nan")
    lo, hi = np.percentile(finite, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)


def rng_for(seed: int, *keys: str) -> np.random.Generator:
    """A generator seeded by the report seed and names (a run, a comparison), independent of their order."""
    import zlib

    return np.random.default_rng([seed, *(zlib.crc32(k.encode()) for k in keys)])


# --- paired tests ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TestResult:
    """One paired test: ``p`` is NaN where there were too few pairs (``note`` says so)."""

    test: str  # "wilcoxon" or "mcnemar"
    n: int  # pairs used
    statistic: float
    p: float
    note: str = ""

    @property
    def done(self) -> bool:
        return not math.isnan(self.p)


def too_few(test: str, n: int) -> TestResult:
    return TestResult(test, n, float("nan"), float("nan"), f"n = {n}: too few pairs for a test")


def wilcoxon(a: np.ndarray, b: np.ndarray) -> TestResult:
    """Two-sided Wilcoxon signed-rank test of paired values (``scipy.stats.wilcoxon``, zero differences
    dropped: Wilcoxon's own rule; exact p-values for small samples without ties, as scipy chooses)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    d = a[keep] - b[keep]
    n = int(np.count_nonzero(d))
    if n < MIN_PAIRS:
        return too_few("wilcoxon", n)
    d = d[d != 0]
    if n <= EXACT_LIMIT:
        from scipy import stats  # scipy.stats costs a second to import: only for the exact small-sample test

        result = stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
        return TestResult("wilcoxon", n, float(result.statistic), float(result.pvalue))
    return _signed_rank_normal(d)


EXACT_LIMIT = 50  # scipy's own: exact null distribution up to 50 pairs, the normal approximation above


def _signed_rank_normal(d: np.ndarray) -> TestResult:
    """The signed-rank test's normal approximation (what ``scipy.stats.wilcoxon`` does above 50 non-zero
    differences: no continuity correction, the variance corrected for tied ranks), written out because a
    report makes hundreds of them and scipy's call costs ten times the arithmetic (tested equal)."""
    n = d.size
    ranks, ties = average_ranks_1d(np.abs(d))
    r_plus = float(ranks[d > 0].sum())
    statistic = min(r_plus, n * (n + 1) / 2 - r_plus)
    variance = n * (n + 1) * (2 * n + 1) / 24 - float((ties**3 - ties).sum()) / 48
    z = (statistic - n * (n + 1) / 4) / math.sqrt(variance)
    return TestResult("wilcoxon", n, statistic, min(1.0, math.erfc(abs(z) / math.sqrt(2))))


def average_ranks_1d(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ranks 1..n of ``values``, ties sharing their mean rank (``scipy.stats.rankdata``'s default), and the
    sizes of the groups of tied values."""
    order = np.argsort(values, kind="stable")
    _, inverse, counts = np.unique(values[order], return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)
    mean_rank = ends - (counts - 1) / 2.0
    ranks = np.empty(values.size)
    ranks[order] = mean_rank[inverse]
    return ranks, counts


def mcnemar(success_a: np.ndarray, success_b: np.ndarray) -> TestResult:
    """Exact McNemar test: a two-sided binomial test (p = 1/2) on the discordant pairs. ``statistic`` is the
    count of pairs only ``a`` got right (b in the usual 2x2 table); a test needs at least :data:`MIN_PAIRS`
    pairs in all."""
    a, b = np.asarray(success_a, dtype=bool), np.asarray(success_b, dtype=bool)
    if a.size < MIN_PAIRS:
        return too_few("mcnemar", int(a.size))
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    if only_a + only_b == 0:
        return TestResult("mcnemar", int(a.size), 0.0, 1.0)
    return TestResult("mcnemar", int(a.size), float(only_a), binomial_half_two_sided(only_a, only_a + only_b))


def binomial_half_two_sided(k: int, n: int) -> float:
    """The exact two-sided binomial test of k successes in n trials at p = 1/2 (``scipy.stats.binomtest``'s
    p-value; tested equal): 2 P(X <= min(k, n - k)), at most 1, in exact integer arithmetic."""
    tail = sum(math.comb(n, i) for i in range(min(k, n - k) + 1))
    return min(1.0, float(Fraction(2 * tail, 2**n)))


def holm(p_values: list[float] | np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (NaN entries, tests not made, stay NaN and do not count)."""
    p = np.asarray(p_values, dtype=np.float64)
    out = np.full(p.shape, np.nan)
    index = np.flatnonzero(np.isfinite(p))
    m = index.size
    if m == 0:
        return out
    order = index[np.argsort(p[index], kind="stable")]
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out[order] = adjusted
    return out


# --- across splits: Friedman, then Nemenyi (Demšar 2006) -------------------------------------------------------

def block_ranks(scores: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """(N blocks, k methods) scores -> (N, k) ranks within each block, 1 = best, ties sharing the mean rank."""
    scores = np.asarray(scores, dtype=np.float64)
    return np.stack([average_ranks_1d(-row if higher_is_better else row)[0] for row in scores])


def average_ranks(scores: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """(N blocks, k methods) scores -> (k,) average ranks, 1 = best, ties sharing the mean rank."""
    return block_ranks(scores, higher_is_better).mean(axis=0)


def friedman(scores: np.ndarray) -> tuple[float, float]:
    """Friedman's chi-square and its p-value over (N blocks, k methods) scores, with the tie correction
    (``scipy.stats.friedmanchisquare``'s; tested equal): 12 N / (k (k + 1)) * sum_j (R_j - (k + 1) / 2)^2,
    divided by 1 - sum(t^3 - t) / (N k (k^2 - 1)) over the groups of tied scores of every block."""
    scores = np.asarray(scores, dtype=np.float64)
    n, k = scores.shape
    ranks = block_ranks(scores, higher_is_better=False)
    ties = sum(float((t**3 - t).sum()) for t in (np.unique(row, return_counts=True)[1] for row in scores))
    statistic = 12.0 * n / (k * (k + 1)) * float(((ranks.mean(axis=0) - (k + 1) / 2.0) ** 2).sum())
    statistic /= 1.0 - ties / (n * k * (k * k - 1))
    return statistic, chi2_sf(statistic, k - 1)


def chi2_sf(x: float, dof: int) -> float:
    """The chi-square distribution's survival function for a whole number of degrees of freedom, in closed
    form (no scipy.special, a second of imports): for even dof = 2m, exp(-x/2) sum_{i<m} (x/2)^i / i!; for odd
    dof, erfc(sqrt(x/2)) plus exp(-x/2) sum_{i=1}^{(dof-1)/2} (x/2)^(i-1/2) / Gamma(i + 1/2)."""
    if x <= 0:
        return 1.0
    half = x / 2.0
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= half / i
            total += term
        return min(1.0, math.exp(-half) * total)
    total = math.erfc(math.sqrt(half))
    term = math.sqrt(half) / math.gamma(1.5)  # i = 1: (x/2)^(1/2) / Gamma(3/2)
    for i in range(1, (dof - 1) // 2 + 1):
        if i > 1:
            term *= half / (i - 0.5)
        total += math.exp(-half) * term
    return min(1.0, total)


# Demšar 2006, Table 5(a): q_0.05 for k = 2..10 (the studentized range's quantile over sqrt(2))
_NEMENYI_Q05 = {2: 1.960, 3: 2.343, 4: 2.569, 5: 2.728, 6: 2.850, 7: 2.949, 8: 3.031, 9: 3.102, 10: 3.164}


def nemenyi_q(k: int, alpha: float = ALPHA, table: bool = False) -> float:
    """The Nemenyi critical value q_alpha for k methods: the studentized range's quantile (infinite degrees of
    freedom) over sqrt(2) (Demšar 2006, Table 5: 1.960, 2.343, 2.569, ... at alpha 0.05). ``table``: Demšar's
    three-decimal value where it has one, without scipy."""
    if table and alpha == 0.05 and k in _NEMENYI_Q05:
        return _NEMENYI_Q05[k]
    from scipy.stats import studentized_range

    return float(studentized_range.ppf(1 - alpha, k, np.inf) / math.sqrt(2))


def nemenyi_cd(k: int, n_blocks: int, alpha: float = ALPHA) -> float:
    """Critical difference of average ranks: q_alpha * sqrt(k (k + 1) / (6 N))."""
    return nemenyi_q(k, alpha, table=True) * math.sqrt(k * (k + 1) / (6.0 * n_blocks))
