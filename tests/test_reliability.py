"""Defects a hostile probe found, one test per class: the process locale, report injection, files the harness
writes over, the identity of what ran, data at the door, perturbation bounds, numbers at the door, resources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _program(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``regbench ARGS`` in a fresh interpreter, with ``env`` over this process's environment."""
    code = f"import sys; sys.argv = ['regbench', *{list(args)!r}]\nfrom regbench.cli import main\nmain()\n"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})})


def _have_locale(name: str) -> bool:
    import locale

    saved = locale.setlocale(locale.LC_CTYPE)
    try:
        locale.setlocale(locale.LC_CTYPE, name)
        return True
    except locale.Error:
        return False
    finally:
        locale.setlocale(locale.LC_CTYPE, saved)


@pytest.mark.parametrize("lang", ["tr_TR.UTF-8", "C.UTF-8"])
def test_a_run_and_its_resume_store_every_pair_whatever_the_locale(tiny_kitti, tmp_path, lang):
    """Python's sqlite3 decided from the case-folded statement text whether a statement changes rows; under the
    Turkish dotless I an INSERT was not one, and every run stopped after its first pair."""
    from regbench.runs.store import read_run

    if not _have_locale(lang):
        from .conftest import missing

        missing("REGBENCH_REQUIRE_LOCALES", f"the locale {lang} is not installed (apt-get install locales; locale-gen)")
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    env = {"LANG": lang, "LC_ALL": lang}
    args = ("run", "--method", "identity", "--split", str(split), "--data-root", str(root), "--out", str(out))
    done = _program(*args, "--limit", "3", env=env)
    assert done.returncode == 0, done.stderr
    done = _program(*args, "--resume", env=env)
    assert done.returncode == 0, done.stderr
    meta, df = read_run(out)
    assert sorted(df["idx"]) == [0, 1, 2, 3, 4] and df["status"].eq("ok").all()
