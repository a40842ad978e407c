"""The corruption benchmark: its indices against a hand-worked example, and the shipped suite's levels."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from regbench.errors import RegbenchError
from regbench.reports.robustness import corruption_indices, mean_indices, robustness_markdown


def _example():
    """Two methods, two corruptions of two levels (the suite has five; the sums do not care).

    ref: clean RR 0.9; fog RR 0.8, 0.6; noise RR 0.5, 0.5.    A: clean RR 1.0; fog 0.9, 0.9; noise 0.75, 0.25.
    Median RTE (m): ref clean 0.1, fog 0.2, 0.4, noise 0.3, 0.5; A clean 0.05, fog 0.1, 0.1, noise 0.2, 0.6.
    """
    levels = pd.DataFrame([
        ("ref", "fog", 1, 0.8, 0.2), ("ref", "fog", 2, 0.6, 0.4), ("ref", "noise", 1, 0.5, 0.3),
        ("ref", "noise", 2, 0.5, 0.5), ("A", "fog", 1, 0.9, 0.1), ("A", "fog", 2, 0.9, 0.1),
        ("A", "noise", 1, 0.75, 0.2), ("A", "noise", 2, 0.25, 0.6)],
        columns=["method", "corruption", "level", "rr", "rte_median"])
    levels["rre_median"] = levels["rte_median"] * 10
    clean = pd.DataFrame([("ref", 0.9, 0.1), ("A", 1.0, 0.05)], columns=["method", "rr", "rte_median"])
    clean["rre_median"] = clean["rte_median"] * 10
    return levels, clean


def test_the_indices_of_a_hand_worked_example():
    levels, clean = _example()
    per = corruption_indices(levels, clean, "ref").set_index(["method", "corruption"])
    # CE: A's failures over the reference's. fog: (0.1 + 0.1) / (0.2 + 0.4) = 1/3; noise: (0.25 + 0.75) / (0.5 + 0.5) = 1
    assert per.loc[("A", "fog"), "ce"] == pytest.approx(1 / 3)
    assert per.loc[("A", "noise"), "ce"] == pytest.approx(1.0)
    assert per.loc[("ref", "fog"), "ce"] == pytest.approx(1.0)
    # RR_c: mean recall under the corruption over the clean recall. A fog: (0.9 + 0.9) / (2 * 1.0) = 0.9;
    # A noise: (0.75 + 0.25) / 2 = 0.5; ref fog: (0.8 + 0.6) / (2 * 0.9) = 0.7778; ref noise: 1.0 / 1.8 = 0.5556
    assert per.loc[("A", "fog"), "rr_c"] == pytest.approx(0.9)
    assert per.loc[("A", "noise"), "rr_c"] == pytest.approx(0.5)
    assert per.loc[("ref", "fog"), "rr_c"] == pytest.approx(1.4 / 1.8)
    # on the median RTE: CE_rte A fog = (0.1 + 0.1) / (0.2 + 0.4) = 1/3; G_rte A noise = (0.2 + 0.6) / (2 * 0.05) = 8
    assert per.loc[("A", "fog"), "ce_rte"] == pytest.approx(1 / 3)
    assert per.loc[("A", "noise"), "g_rte"] == pytest.approx(8.0)
    assert per.loc[("ref", "noise"), "g_rre"] == pytest.approx((3 + 5) / (2 * 1.0))
    means = mean_indices(per.reset_index()).set_index("method")
    assert means.loc["A", "mce"] == pytest.approx((1 / 3 + 1) / 2)  # mCE = 0.667: fails a third less than ICP
    assert means.loc["A", "mrr"] == pytest.approx((0.9 + 0.5) / 2)
    assert means.loc["ref", "mrr"] == pytest.approx((1.4 / 1.8 + 1.0 / 1.8) / 2)
    assert means.loc["A", "corruptions"] == 2
    text, _ = robustness_markdown(levels, clean, "ref", "example", "RRE < 5 deg and RTE < 2 m")
    assert "| A | 100.0 | 70.0 | 0.67 | 0.70 |" in text


def test_a_reference_that_never_fails_gives_no_ce_and_an_unknown_reference_is_refused():
    levels, clean = _example()
    perfect = levels.assign(rr=np.where(levels["method"] == "ref", 1.0, levels["rr"]))
    per = corruption_indices(perfect, clean, "ref")
    assert per["ce"].isna().all()  # 0 / 0: no failure to compare with, never a division by zero
    with pytest.raises(RegbenchError, match="reference method 'icp'"):
        corruption_indices(levels, clean, "icp")


def test_the_shipped_suite_has_ten_corruptions_of_five_checked_levels():
    from pathlib import Path

    from regbench.sweep.suite import read_suite, suite_sweep

    path = Path(__file__).resolve().parents[1] / "sweeps" / "corruptions.toml"
    suite = read_suite(path)
    assert len(suite.corruptions) >= 10 and all(len(c.levels) == 5 for c in suite.corruptions)
    docs = (Path(__file__).resolve().parents[1] / "docs" / "perturbations.md").read_text()
    for corruption in suite.corruptions:  # every corruption's levels are written down in the docs
        assert f"`{corruption.name}`" in docs, corruption.name
    sweep = suite_sweep(suite, ["icp-p2l", "gicp"], Path("/tmp/never-written"), limit=3)
    assert len(sweep.cells) == 2 * (1 + 5 * len(suite.corruptions))
    assert sweep.cells[1].command().startswith("regbench run --method icp-p2l --split sim --perturb gaussian:")
    assert all(c.opts.limit == 3 for c in sweep.cells)


def test_a_suite_with_a_bad_level_is_one_line(tmp_path):
    from regbench.errors import ConfigError
    from regbench.sweep.suite import read_suite

    bad = tmp_path / "s.toml"
    bad.write_text('[[corruption]]\nname = "n"\nperturbation = "gaussian"\nparameter = "sigma"\n'
                   'levels = [0.1, 0.2, 0.3, 0.4, -1]\n')
    with pytest.raises(ConfigError, match="level 5"):
        read_suite(bad)
    bad.write_text('[[corruption]]\nname = "n"\nperturbation = "gaussian"\nparameter = "sigma"\nlevels = [0.1]\n')
    with pytest.raises(ConfigError, match="exactly 5 levels"):
        read_suite(bad)
