"""``regbench analyze features``: the feature-distance figures, their numbers, and clean errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main

pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

SMALL_SIM = ["-s", "frames=2", "-s", "beams=16", "-s", "azimuth_step_deg=0.6"]


def test_normalised_distance_against_a_direct_computation() -> None:
    from regbench.methods.posdiffnet.analysis import normalised_distance

    rng = np.random.default_rng(0)
    clean_xyz, clean = rng.normal(size=(30, 3)), rng.normal(size=(30, 8))
    noisy_xyz = clean_xyz[[4, 9, 17]] + 1e-3  # each noisy node sits on clean node 4, 9, 17
    noisy = rng.normal(size=(3, 8))
    got = normalised_distance(clean, clean_xyz, noisy, noisy_xyz)
    for g, i, f in zip(got, (4, 9, 17), noisy):
        assert g == pytest.approx(np.linalg.norm(clean[i] / np.linalg.norm(clean[i]) - f / np.linalg.norm(f)))
    assert np.allclose(normalised_distance(clean, clean_xyz, clean, clean_xyz), 0)  # no noise: no distance


@pytest.mark.parametrize("args,needle", [
    (["--noise", "0,x"], "--noise takes comma-separated sigmas"),
    (["--noise", "-1"], "--noise sigmas must be positive"),
    (["--pairs", "0"], "--pairs must be >= 1"),
    (["--method", "icp"], "works on PosDiffNet variants"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, needle) -> None:
    result = CliRunner().invoke(main, ["analyze", "features", "--split", "sim", "--out", str(tmp_path), *args])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert any(line.startswith("error:") and needle in line for line in result.output.splitlines()), result.output


def test_features_writes_figures_and_numbers(tmp_path) -> None:
    out = tmp_path / "features"
    result = CliRunner().invoke(main, ["analyze", "features", "--split", "sim", *SMALL_SIM, "--pairs", "1",
                                       "--noise", "0.25,1.5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    for name in ("beltrami", "transformer"):
        for ext in ("png", "svg"):
            assert (out / f"feature_distance_{name}.{ext}").stat().st_size > 1000
    with (out / "feature_distance_summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {(r["figure"], r["module"], r["variant"]) for r in rows} == {
        ("beltrami", "patch", "without diffusion"), ("beltrami", "patch", "with diffusion"),
        ("beltrami", "point", "without diffusion"), ("beltrami", "point", "with diffusion"),
        ("transformer", "patch", "without ODE"), ("transformer", "patch", "with ODE")}
    assert {r["sigma_m"] for r in rows} == {"0.25", "1.5"}
    assert all(0 <= float(r["median"]) <= 2 and int(r["nodes"]) > 0 for r in rows)
    # more noise moves the backbone's point features further (the input side, before any diffusion)
    med = {(r["variant"], r["module"], r["sigma_m"]): float(r["median"]) for r in rows}
    assert med[("without diffusion", "point", "1.5")] > med[("without diffusion", "point", "0.25")]
    with (out / "feature_distance.csv").open() as f:
        assert sum(1 for _ in f) - 1 == sum(int(r["nodes"]) for r in rows)
    assert "shipped posdiffnet-mini.pt" in result.output
