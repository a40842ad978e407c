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


def _cli(*args: str):
    from click.testing import CliRunner

    from regbench.cli import main

    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output


def _assert_one_line_error(code: int, out: str, *needles: str) -> None:
    assert code == 2 and "Traceback" not in out, out
    assert any(line.startswith("error:") for line in out.splitlines()), out
    for needle in needles:
        assert needle in out, out


@pytest.fixture
def tiny_run(tiny_kitti, tmp_path) -> tuple[Path, tuple[str, ...]]:
    """A finished identity run of the tiny KITTI split (3 pairs) and the arguments that made it."""
    root, split, _ = tiny_kitti
    args = ("--method", "identity", "--split", str(split), "--data-root", str(root), "--limit", "3")
    out = tmp_path / "run"
    code, text = _cli("run", *args, "--out", str(out))
    assert code == 0, text
    return out, args


def test_the_run_lock_never_writes_through_a_link(tiny_kitti, tmp_path):
    """The owner lock followed a symlink at RUN/.lock and truncated its target (and wrote its PID into it)."""
    root, split, _ = tiny_kitti
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    for kind in ("symlink", "hardlink"):
        out = tmp_path / f"run-{kind}"
        out.mkdir()
        (out / ".lock").symlink_to(victim) if kind == "symlink" else os.link(victim, out / ".lock")
        code, text = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                          "--limit", "2", "--out", str(out))
        _assert_one_line_error(code, text, ".lock")
        assert victim.read_text() == "precious\n"


def test_a_report_never_replaces_a_store_or_a_run_folders_files(tiny_run, tmp_path):
    run, _ = tiny_run
    store = run / "results.sqlite"
    before = store.read_bytes()
    link = tmp_path / "innocent.md"
    link.symlink_to(store)
    for out in (store, run / "pairs.csv", run / "summary.json", link, run / ".." / run.name / "results.sqlite"):
        code, text = _cli("report", str(run), "--out", str(out), "--no-plots")
        _assert_one_line_error(code, text, "--out")
    assert store.read_bytes() == before and link.is_symlink()
    code, text = _cli("report", str(run), "--out", str(tmp_path / "fine.md"), "--no-plots")
    assert code == 0 and (tmp_path / "fine.md").read_text().startswith("#"), text


def test_a_run_inside_a_sweep_folder_must_be_one_of_its_cells(tiny_run, tmp_path):
    from regbench.runs.order import write_order

    run, args = tiny_run
    sweep = tmp_path / "sweep"
    write_order(sweep, [sweep / "cell-a"], "grid.toml")
    for out in (sweep / "stranger", sweep):
        code, text = _cli("run", *args, "--out", str(out))
        _assert_one_line_error(code, text, "sweep")
        assert not (out / "results.sqlite").exists()
    code, text = _cli("run", *args, "--out", str(sweep / "cell-a"))  # the sweep's own cell: allowed
    assert code == 0, text


def test_other_weights_behind_the_same_checkpoint_path_are_another_run(tiny_kitti, tmp_path):
    """Only the checkpoint's path was in the run identity: new weights behind it, resumed, mixed two models."""
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    weights = tmp_path / "model.txt"
    weights.write_text("0.5")
    plugin = str(REPO / "tests" / "plugins" / "weighted.py")
    args = ("run", "--plugin", plugin, "--method", "test-weighted", "-o", f"checkpoint={weights}", "--split",
            str(split), "--data-root", str(root), "--out", str(tmp_path / "run"))
    code, text = _cli(*args, "--limit", "2")
    assert code == 0, text
    weights.write_text("0.7")
    code, text = _cli(*args, "--resume")
    _assert_one_line_error(code, text, "weights")
    assert len(read_run(tmp_path / "run")[1]) == 2
    weights.write_text("0.5")  # the same content again: the same run, resumed
    code, text = _cli(*args, "--resume")
    assert code == 0, text
    assert read_run(tmp_path / "run")[1]["est_3"].eq(0.5).all()
