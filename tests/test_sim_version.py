"""The simulator's version is part of every sim split's identity, and a learned method says when its weights were
trained on another version of the simulated world than the split it runs on."""

from __future__ import annotations

import pytest

from regbench.datasets.sim import SimDataset
from regbench.datasets.sim.generate import SIM_VERSION
from regbench.recipe import Recipe
from regbench.split import Split

from .conftest import write_kitti


def test_sim_version_is_in_the_split_identity_and_the_fingerprint(monkeypatch) -> None:
    recipe = Recipe(method="icp", split="sim")
    method, split = recipe.build_method(), recipe.build_split(poses_only=True)
    assert split.resolved()["dataset"]["data_version"] == SIM_VERSION
    before = recipe.fingerprint(method, split)[0]
    monkeypatch.setattr(SimDataset, "data_version", SIM_VERSION + 1)
    assert recipe.fingerprint(method, recipe.build_split(poses_only=True))[0] != before  # a new world, a new run


def test_data_read_from_disk_keeps_its_identity(tmp_path) -> None:
    write_kitti(tmp_path, "00", frames=3)
    split = Split("kitti", {"sequences": "00"}, tmp_path)
    assert "data_version" not in split.resolved()["dataset"]


def test_learned_method_warns_about_weights_of_another_world(tmp_path) -> None:
    pytest.importorskip("torch")
    method = Recipe(method="dcp", split="sim").build_method()
    note = method.training_data_note(Recipe(split="sim").build_split(poses_only=True))
    # the shipped weights were trained on sim-train of the first simulator
    assert note and "version 1" in note and f"version {SIM_VERSION}" in note
    write_kitti(tmp_path, "00", frames=3)
    assert method.training_data_note(Split("kitti", {"sequences": "00"}, tmp_path)) is None
    posdiffnet = Recipe(method="posdiffnet", split="sim").build_method()  # a checkpoint format of its own
    assert "version 1" in posdiffnet.training_data_note(Recipe(split="sim").build_split(poses_only=True))
