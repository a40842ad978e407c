"""The paper's input setting (``[input]``): the same N points per cloud for every method, in every report."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.core import Cloud
from regbench.datasets import method_input
from regbench.datasets.method_input import PAPER_POINTS, InputParams, sample_cloud
from regbench.errors import ConfigError
from regbench.split import Split, builtin_splits, pair_seed

from .conftest import write_split


def _cloud(n: int) -> Cloud:
    return Cloud(np.arange(3 * n, dtype=np.float32).reshape(n, 3), {"intensity": np.arange(n, dtype=np.float32)})


def test_sampling_rules():
    rng = np.random.default_rng(0)
    cloud = _cloud(5000)
    random = sample_cloud(cloud, InputParams(points=1024), rng)
    rows = random.points[:, 0] / 3
    assert len(random) == 1024 and len(np.unique(rows)) == 1024  # distinct original points
    np.testing.assert_array_equal(random.attrs["intensity"], rows)  # attributes stay in step
    first = sample_cloud(cloud, InputParams(points=1024, sampling="first"), rng)
    np.testing.assert_array_equal(first.points, cloud.points[:1024])
    short = sample_cloud(_cloud(600), InputParams(points=1024), rng)
    assert len(short) == 1024
    np.testing.assert_array_equal(short.points[600:], np.repeat(_cloud(600).points[[100]], 424, axis=0))  # n // 6
    assert len(sample_cloud(_cloud(600), InputParams(points=1024, pad=False), rng)) == 600
    with pytest.raises(ConfigError, match="sampling"):
        InputParams(points=1024, sampling="fps")


def test_the_paper_setting_is_the_released_codes(tmp_path):
    assert PAPER_POINTS == 1024 and InputParams().points == 0  # default: the full scan
    p = InputParams(points=PAPER_POINTS)
    assert (p.sampling, p.pad) == ("random", True)
    paper = [name for name in builtin_splits() if name.endswith("-paper")]
    assert {"kitti-paper", "kitti-noise-paper", "sim-paper", "sim-noise-paper", "boreas-sunny-paper",
            "boreas-night-paper", "boreas-rain-paper", "boreas-snow-paper"} <= set(paper)
    for name in paper:
        root = None if name.startswith("sim") else tmp_path  # the recipe is read; no scan is
        (tmp_path / "sequences").mkdir(exist_ok=True)
        split, base = Split(name, data_root=root), Split(name.removesuffix("-paper"), data_root=root)
        assert split.input == InputParams(points=1024, sampling="random", pad=True), name
        assert split.resolved()["input"] == {"points": 1024, "sampling": "random", "pad": True}
        # the same recipe as the full-scan split, but for [input]
        # (the Boreas ones also thin the pairs to about 1500 per sequence, as the paper has them)
        skip = ("name", "description", "input") + (("protocol",) if name.startswith("boreas") else ())
        strip = {k: v for k, v in split.resolved().items() if k not in skip}
        assert strip == {k: v for k, v in base.resolved().items() if k not in skip}, name
        if name.startswith("boreas"):
            assert split.protocol.about == 1500 and base.protocol.about == 0
        assert "input" not in base.resolved()


SIM = {"frames": "3", "beams": "8", "azimuth_step_deg": "1.0"}


def test_every_side_gets_n_points_and_point_perturbations_come_after(tmp_path):
    spec = Split("sim-paper", SIM).pairs()[0]
    split = Split("sim-paper", SIM)
    pair = split.load_pair(spec, np.random.default_rng(pair_seed(0, spec.pair_id)))
    assert (len(pair.source), len(pair.target)) == (1024, 1024)
    assert pair.meta["input"][0]["source_points_in"] > 1024
    again = Split("sim-paper", SIM).load_pair(spec, np.random.default_rng(pair_seed(0, spec.pair_id)))
    np.testing.assert_array_equal(pair.source.points, again.source.points)  # one stream per pair, not per method
    # se3 (same-scan) forms the pair first, so both of its sides are sampled to N ...
    synthetic = Split("sim-synthetic-paper", SIM)
    pair = synthetic.load_pair(spec, np.random.default_rng(1))
    assert (len(pair.source), len(pair.target)) == (1024, 1024) and pair.gt_provenance == "synthetic"
    # ... and a point perturbation (noise, dropout) acts on the sampled points, as the released loader adds noise
    dropped = Split("sim-paper", SIM, extra_perturb=["dropout:fraction=0.5"]).load_pair(spec, np.random.default_rng(1))
    assert 400 < len(dropped.source) < 624 and 400 < len(dropped.target) < 624
    noisy = Split("sim-noise-paper", SIM)
    assert method_input.position(noisy.perturbations) == 0 and method_input.position(synthetic.perturbations) == 1


def test_input_setting_is_in_the_run_identity_and_every_report(tiny_kitti, tmp_path):
    from regbench.runs.store import read_run

    root, _, _ = tiny_kitti
    split = write_split(tmp_path / "paper.toml", perturb="[input]\npoints = 1000\n")
    full = write_split(tmp_path / "full.toml")

    def run(split_file, out):
        result = CliRunner().invoke(main, ["run", "--method", "identity", "--split", str(split_file),
                                           "--data-root", str(root), "--limit", "2", "--out", str(out)])
        assert result.exit_code == 0, result.output
        return read_run(out)[0]

    paper_meta, full_meta = run(split, tmp_path / "a"), run(full, tmp_path / "b")
    assert paper_meta["split_config"]["input"] == {"points": 1000, "sampling": "random", "pad": True}
    assert paper_meta["fingerprint"] != full_meta["fingerprint"]
    assert "input" not in full_meta["split_config"]
    for fmt, needle in (("md", "input: 1000 points per cloud (random subset, padded)"),
                        ("latex", "input: 1000 points per cloud (random subset, padded)")):
        result = CliRunner().invoke(main, ["report", str(tmp_path / "a"), str(tmp_path / "b"), "--no-plots",
                                           "--format", fmt])
        assert result.exit_code == 0, result.output
        assert needle in result.output and "input: full scans" in result.output
