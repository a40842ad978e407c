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

import numpy as np

N_RESAMPLES = 2000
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
        return float(self.replicates(np.ones((1, self.num.size), dtype=np.int64))[0])

    def replicates(self, weights: np.ndarray) -> np.ndarray:
        """The statistic under each row of ``weights`` (B, n): (B,)."""
        weights = np.asarray(weights)
        if self.num.size == 0 or not np.isfinite(self.num).all():
            return np.full(weights.shape[0], np.nan)
        if self.kind == "median":
            return self.scale * weighted_median(self.num, weights)
        top = weights @ self.num
        bottom = weights.sum(axis=1) if self.den is None else weights @ self.den
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(bottom > 0, top / np.where(bottom > 0, bottom, 1), np.nan)
        return self.scale * (np.sqrt(out) if self.root else out)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """numpy's median of ``values`` with each repeated ``weights[b]`` times, for every row b: (B,).

    The values are sorted once; in the expanded sorted array of N_b items the middle positions (N_b - 1) // 2
    and N_b // 2 are found on the cumulative weights."""
    order = np.argsort(values, kind="stable")
    x = values[order]
    cum = np.cumsum(weights[:, order], axis=1)
    total = cum[:, -1]
    lo = np.argmax(cum > ((total - 1) // 2)[:, None], axis=1)
    hi = np.argmax(cum > (total // 2)[:, None], axis=1)
    out = (x[lo] + x[hi]) / 2.0
    return np.where(total > 0, out, np.nan)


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
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    d = a[keep] - b[keep]
    n = int(np.count_nonzero(d))
    if n < MIN_PAIRS:
        return too_few("wilcoxon", n)
    result = stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    return TestResult("wilcoxon", n, float(result.statistic), float(result.pvalue))


def mcnemar(success_a: np.ndarray, success_b: np.ndarray) -> TestResult:
    """Exact McNemar test: a two-sided binomial test (p = 1/2) on the discordant pairs. ``statistic`` is the
    count of pairs only ``a`` got right (b in the usual 2x2 table); a test needs at least :data:`MIN_PAIRS`
    pairs in all."""
    from scipy import stats

    a, b = np.asarray(success_a, dtype=bool), np.asarray(success_b, dtype=bool)
    if a.size < MIN_PAIRS:
        return too_few("mcnemar", int(a.size))
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    if only_a + only_b == 0:
        return TestResult("mcnemar", int(a.size), 0.0, 1.0)
    p = stats.binomtest(only_a, only_a + only_b, 0.5, alternative="two-sided").pvalue
    return TestResult("mcnemar", int(a.size), float(only_a), float(p))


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

def average_ranks(scores: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """(N blocks, k methods) scores -> (k,) average ranks, 1 = best, ties sharing the mean rank."""
    from scipy.stats import rankdata

    scores = np.asarray(scores, dtype=np.float64)
    ranks = rankdata(-scores if higher_is_better else scores, axis=1)
    return ranks.mean(axis=0)


def friedman(scores: np.ndarray) -> tuple[float, float]:
    """Friedman's chi-square and its p-value over (N blocks, k methods) scores (``scipy.stats.
    friedmanchisquare``, with its tie correction)."""
    from scipy import stats

    scores = np.asarray(scores, dtype=np.float64)
    result = stats.friedmanchisquare(*scores.T)
    return float(result.statistic), float(result.pvalue)


def nemenyi_q(k: int, alpha: float = ALPHA) -> float:
    """The Nemenyi critical value q_alpha for k methods: the studentized range's quantile over sqrt(2)
    (Demšar 2006, Table 5: 1.960, 2.343, 2.569, ... at alpha 0.05)."""
    from scipy.stats import studentized_range

    return float(studentized_range.ppf(1 - alpha, k, np.inf) / math.sqrt(2))


def nemenyi_cd(k: int, n_blocks: int, alpha: float = ALPHA) -> float:
    """Critical difference of average ranks: q_alpha * sqrt(k (k + 1) / (6 N))."""
    return nemenyi_q(k, alpha) * math.sqrt(k * (k + 1) / (6.0 * n_blocks))
