"""regbench.files: whole files or none, and never through a link left where the temporary goes."""

from __future__ import annotations

import os

import pytest

from regbench.files import atomic_path, atomic_write_text, temporary_name


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "summary.json"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed half-way")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    atomic_write_text(path, "new")
    assert path.read_text() == "new" and len(list(tmp_path.iterdir())) == 1


def test_a_link_where_the_temporary_goes_is_replaced_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    path = tmp_path / "pairs.csv"
    os.symlink(victim, temporary_name(path))
    atomic_write_text(path, "rows")
    assert victim.read_text() == "precious" and path.read_text() == "rows"
    assert not os.path.lexists(temporary_name(path))
