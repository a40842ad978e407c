"""The report's statistics against independent computations: plain resampling loops with the same draws,
scipy's own bootstrap, hand-worked tests, McNemar's textbook example, Holm by hand, Friedman from its
definition and Demšar's table of Nemenyi critical values."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sps

from regbench.reports import stats
from regbench.reports.paired import ReportOptions, pair_stats, quantities
from regbench.reports.stats import PairStat

from .report_data import split_config, synthetic_pairs, synthetic_run


def _loop_replicates(x: np.ndarray, statistic, n_resamples: int, seed: int) -> np.ndarray:
    """The textbook bootstrap: draw n indices with replacement, recompute, B times (the same draws)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, (n_resamples, x.size))
    return np.array([statistic(x[idx[b]]) for b in range(n_resamples)])


@pytest.mark.parametrize("kind", ["mean", "median", "rmse"])
def test_pair_bootstrap_equals_a_plain_resampling_loop(kind):
    rng = np.random.default_rng(3)
    x = rng.exponential(1.0, 41)
    stat, plain = {"mean": (PairStat("ratio", x), np.mean),
                   "median": (PairStat("median", x), np.median),
                   "rmse": (PairStat("ratio", x**2, root=True), lambda v: np.sqrt(np.mean(v**2)))}[kind]
    counts = stats.resample_counts(x.size, 500, np.random.default_rng(11))
    assert counts.shape == (500, 41) and (counts.sum(axis=1) == 41).all()
    # the resamples' sums are float32 matrix products (1e-6 relative), the medians exact
    np.testing.assert_allclose(stat.replicates(counts), _loop_replicates(x, plain, 500, 11), rtol=2e-6)
    assert stat.value() == pytest.approx(plain(x), rel=1e-12)


@pytest.mark.parametrize("clusters", [None, "lopsided"])
def test_the_windowed_median_equals_numpys_on_every_resample(clusters):
    """Above 512 pairs a resample's median is looked for in the middle 256 sorted values first; lopsided
    clusters (one of 20 pairs, one of 880) push many resamples' medians out of it, onto the full search."""
    rng = np.random.default_rng(8)
    n = 900
    x = np.round(rng.exponential(1.0, n), 2)  # ties
    labels = None if clusters is None else np.array(["a"] * 20 + ["b"] * 880)
    if labels is not None:
        x[:20] += 50.0  # the small cluster holds the large values: drawing it twice moves the median far
    counts = stats.resample_counts(n, 400, np.random.default_rng(3), labels)
    expected = [np.median(np.repeat(x, counts[b])) for b in range(400)]
    np.testing.assert_array_equal(PairStat("median", x).replicates(counts), expected)
    np.testing.assert_array_equal(stats.weighted_median(x, counts), expected)


def test_ratio_over_successes_and_the_weighted_median_of_an_even_count():
    te, ok = np.array([1.0, 2.0, 3.0, 10.0]), np.array([1.0, 1.0, 0.0, 1.0])
    stat = PairStat("ratio", np.where(ok > 0, te, 0.0), ok)
    assert stat.value() == pytest.approx((1 + 2 + 10) / 3)
    w = np.array([[0, 0, 4, 0], [2, 2, 0, 0], [1, 0, 0, 1]])
    out = stat.replicates(w)
    assert np.isnan(out[0]) and out[1] == pytest.approx(1.5) and out[2] == pytest.approx(5.5)
    # numpy's median of (1, 1, 2, 2) is 1.5, of (1, 10) is 5.5: the two middle values of an even count
    np.testing.assert_allclose(stats.weighted_median(te, np.array([[2, 2, 0, 0], [1, 0, 0, 1]])), [1.5, 5.5])


def test_the_interval_agrees_with_scipys_percentile_bootstrap():
    rng = np.random.default_rng(5)
    x = rng.normal(10.0, 2.0, 200)
    ours = stats.interval(PairStat("ratio", x).replicates(stats.resample_counts(200, 4000, rng)), 0.95)
    theirs = sps.bootstrap((x,), np.mean, n_resamples=4000, confidence_level=0.95, method="percentile",
                           random_state=np.random.default_rng(6)).confidence_interval
    se = 2.0 / math.sqrt(200)  # the two draw differently: they agree to a few percent of the standard error
    assert ours[0] == pytest.approx(theirs.low, abs=0.1 * se) and ours[1] == pytest.approx(theirs.high, abs=0.1 * se)
    assert ours[0] == pytest.approx(x.mean() - 1.96 * x.std(ddof=1) / math.sqrt(200), abs=0.15 * se)  # normal theory


def test_cluster_bootstrap_equals_its_two_stage_loop():
    """Stage one draws C sequences with replacement, stage two each drawn sequence's n_j pairs: the loop builds
    the resampled list explicitly from the same random arrays."""
    clusters = np.array(["00"] * 5 + ["01"] * 3 + ["02"] * 4)
    x = np.arange(12, dtype=float) ** 1.5
    counts = stats.resample_counts(12, 300, np.random.default_rng(2), clusters)
    rng = np.random.default_rng(2)
    labels = ["00", "01", "02"]
    drawn = rng.integers(0, 3, (300, 3))
    inner = {j: rng.integers(0, (clusters == lab).sum(), (300, 3 * (clusters == lab).sum()))
             for j, lab in enumerate(labels)}
    expected = []
    for b in range(300):
        values = []
        for j, lab in enumerate(labels):
            members = x[clusters == lab]
            times = int((drawn[b] == j).sum())
            values += list(members[inner[j][b, :times * members.size]])
        expected.append(np.median(values))
    np.testing.assert_allclose(PairStat("median", x).replicates(counts), expected)
    # a whole sequence is in or out together more often than pairs alone would be
    assert (counts[:, clusters == "01"].sum(axis=1) == 0).mean() > 0.2


def test_the_reported_numbers_equal_the_metrics_own_summary():
    from regbench.metrics.pose_error import THRESHOLD_PRESETS
    from regbench.reports.tables import run_summary

    run = synthetic_run("r", "icp", split_config("sim"), synthetic_pairs(40, 1, 0.5, 2.0, failed=3))
    summary = run_summary(run, THRESHOLD_PRESETS["mac"])
    for key, stat in pair_stats(quantities(run.pairs, THRESHOLD_PRESETS["mac"])).items():
        assert stat.value() == pytest.approx(summary[key], rel=1e-9, nan_ok=True), key


def _signed_rank_exact(d: np.ndarray) -> tuple[float, float]:
    """W+ and the exact two-sided p-value by enumerating all 2^n sign assignments (no ties, no zeros)."""
    ranks = sps.rankdata(np.abs(d))
    w_plus = ranks[d > 0].sum()
    total = ranks.sum()
    all_w = np.array([sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product([0, 1], repeat=d.size)])
    w = min(w_plus, total - w_plus)
    p = min(1.0, 2 * np.mean(all_w <= w))
    return w, p


def test_wilcoxon_against_its_definition():
    a = np.array([1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30])
    b = np.array([0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29])  # Hollander & Wolfe's depression data
    result = stats.wilcoxon(a, b)
    w, p = _signed_rank_exact(a - b)
    assert result.statistic == w == 5.0  # the textbook's T+ = 40 of 45: the smaller sum is 5
    assert result.p == pytest.approx(p) and result.p == pytest.approx(0.0390625)
    assert result.n == 9


@pytest.mark.parametrize("n", [51, 120, 700])
def test_the_large_sample_signed_rank_test_is_scipys(n):
    rng = np.random.default_rng(n)
    a = np.round(rng.exponential(1.0, n), 1)  # rounded: tied ranks and zero differences, as real errors have
    b = np.round(a * rng.uniform(0.7, 1.4, n), 1)
    ours = stats.wilcoxon(a, b)
    d = (a - b)[a != b]
    theirs = sps.wilcoxon(d, method="asymptotic")
    assert ours.n == d.size and ours.statistic == pytest.approx(theirs.statistic)
    assert ours.p == pytest.approx(theirs.pvalue, rel=1e-9)


def test_average_ranks_are_scipys():
    values = np.array([3.0, 1.0, 2.0, 2.0, 5.0, 1.0, 2.0])
    ranks, ties = stats.average_ranks_1d(values)
    np.testing.assert_array_equal(ranks, sps.rankdata(values))
    assert sorted(ties.tolist()) == [1, 1, 2, 3]


def test_too_few_pairs_is_said_not_tested():
    result = stats.wilcoxon(np.array([1.0, 2, 3, 4]), np.array([2.0, 3, 4, 5]))
    assert not result.done and result.note == "n = 4: too few pairs for a test"
    assert stats.mcnemar(np.ones(4, bool), np.zeros(4, bool)).note == "n = 4: too few pairs for a test"


def test_exact_mcnemar_against_the_textbook_table():
    """The 2x2 table of Wikipedia's McNemar article (a = 59, b = 6, c = 16, d = 80): the exact test is the
    two-sided binomial test of 6 of 22 discordant pairs, p = 2 * sum_{k<=6} C(22, k) / 2^22 = 0.0525."""
    a, b, c, d = 59, 6, 16, 80
    first = np.array([True] * (a + b) + [False] * (c + d))
    second = np.array([True] * a + [False] * b + [True] * c + [False] * d)
    result = stats.mcnemar(first, second)
    by_hand = 2 * sum(math.comb(22, k) for k in range(7)) / 2**22
    assert result.statistic == 6 and result.p == pytest.approx(by_hand) and round(result.p, 4) == 0.0525
    assert stats.mcnemar(second, first).p == pytest.approx(by_hand)  # symmetric
    assert stats.mcnemar(first, first).p == 1.0  # no discordant pair: no difference
    for k, n in ((0, 7), (3, 10), (5, 10), (40, 100), (300, 700)):
        assert stats.binomial_half_two_sided(k, n) == pytest.approx(sps.binomtest(k, n, 0.5).pvalue, rel=1e-12)


def test_holm_by_hand():
    # sorted 0.005 (x4 = 0.02), 0.01 (x3 = 0.03), 0.03 (x2 = 0.06), 0.04 (x1 = 0.04 -> 0.06, monotone)
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    out = stats.holm([0.5, np.nan, 0.6])
    assert np.isnan(out[1]) and out[0] == out[2] == 1.0  # 0.5 x 2 = 1.0, then max(1.0, 0.6 x 1): monotone


def test_friedman_and_nemenyi_against_demsar():
    scores = np.array([[0.9, 0.8, 0.7, 0.6], [0.85, 0.9, 0.6, 0.5], [0.7, 0.65, 0.8, 0.4],
                       [0.95, 0.7, 0.75, 0.55], [0.8, 0.78, 0.6, 0.62]])
    n, k = scores.shape
    ranks = stats.average_ranks(scores, higher_is_better=True)
    by_hand = np.mean([sps.rankdata(-row) for row in scores], axis=0)
    np.testing.assert_allclose(ranks, by_hand)
    chi2 = 12 * n / (k * (k + 1)) * (np.sum(ranks**2) - k * (k + 1) ** 2 / 4)  # Demšar's eq., no ties here
    statistic, p = stats.friedman(scores)
    assert statistic == pytest.approx(chi2) and p == pytest.approx(sps.chi2.sf(chi2, k - 1))
    # Demšar 2006, Table 5(a): q_0.05 for 2..10 classifiers
    for classifiers, q in zip(range(2, 11), (1.960, 2.343, 2.569, 2.728, 2.850, 2.949, 3.031, 3.102, 3.164)):
        assert stats.nemenyi_q(classifiers) == pytest.approx(q, abs=1e-3)  # the table has 3 decimals
        assert stats.nemenyi_q(classifiers, table=True) == q
    assert stats.nemenyi_cd(4, 5) == pytest.approx(2.569 * math.sqrt(4 * 5 / 30), abs=1e-3)
    tied = np.array([[1, 1, 2, 3], [2, 2, 2, 1], [0.5, 0.7, 0.7, 0.9], [3, 1, 2, 2]], dtype=float)
    ours, theirs = stats.friedman(tied), sps.friedmanchisquare(*tied.T)
    assert ours[0] == pytest.approx(theirs.statistic) and ours[1] == pytest.approx(theirs.pvalue)


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 7, 10])
def test_the_chi_square_tail_is_scipys(dof):
    for x in (0.01, 0.5, 2.0, 6.0, 15.0, 40.0):
        assert stats.chi2_sf(x, dof) == pytest.approx(sps.chi2.sf(x, dof), rel=1e-10, abs=1e-300)


def test_options_refuse_nonsense():
    from regbench.errors import RegbenchError

    for bad in ({"ci": 1.5}, {"pairs": "some"}, {"ci_style": "bars"}, {"resamples": 10}):
        with pytest.raises(RegbenchError):
            ReportOptions(**bad)


def test_custom_thresholds_parse_and_refuse():
    from regbench.errors import RegbenchError
    from regbench.reports.thresholds import parse_thresholds

    t = parse_thresholds("rte=0.3,rre=2")
    assert (t.trans_m, t.rot_deg) == (0.3, 2.0) and "custom" in t.label()
    assert parse_thresholds("mac").trans_m == 0.6 and parse_thresholds("consecutive").rot_deg == 2.0
    for bad in ("rte=0.3", "rte=x,rre=2", "foo", "rte=-1,rre=2", "rte=0.3,rre=2,z=1"):
        with pytest.raises(RegbenchError):
            parse_thresholds(bad)
