"""regbench sweep: the sweep file's validation, the grid, cells as runs (reused, failing alone, resumed), dry-run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.engine.local import LocalEngine
from regbench.engine.runner import RunOptions, plan_run, run
from regbench.errors import ConfigError
from regbench.reports import load_runs
from regbench.runs.store import read_run
from regbench.sweep.driver import dry_run, plan_cells, run_sweep
from regbench.sweep.grid import read_sweep

from .conftest import wait_for_pairs, write_kitti

PLUGINS = Path(__file__).parent / "plugins"
FAULTY = str(PLUGINS / "faulty.py")


def write_sweep(path: Path, root: Path, split: Path, body: str, head: str = "") -> Path:
    path.write_text(f'{head}\ndata_root = "{root}"\nsplits = ["{split}"]\n{body}')
    return path


GRID = """
seeds = [0, 1]
[[methods]]
name = "identity"
[[methods]]
name = "icp-p2l"
variants = [{ label = "p2l-fine", voxel_size = 0.2 }, { label = "p2l-coarse", voxel_size = 0.5 }]
[perturb.gaussian]
sigma = [0, 0.05, 0.1]
on = "source"
[[exclude]]
method = "identity"
"gaussian.sigma" = [0.05, 0.1]
[[exclude]]
method = "p2l-coarse"
seed = 1
"""


def test_the_grid_is_the_product_less_the_excluded_cells(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    sweep = read_sweep(write_sweep(tmp_path / "grid.toml", root, split, GRID))
    # 3 method variants x 3 sigmas x 2 seeds = 18; identity keeps sigma 0 only (-4); p2l-coarse keeps seed 0 (-3)
    assert len(sweep.cells) == 11 and sweep.excluded == 7
    got = {(c.method, dict(c.axes)["gaussian.sigma"], c.seed) for c in sweep.cells}
    want = {("identity", 0, 0), ("identity", 0, 1)} | {("p2l-fine", s, k) for s in (0, 0.05, 0.1) for k in (0, 1)} \
        | {("p2l-coarse", s, 0) for s in (0, 0.05, 0.1)}
    assert got == want
    cell = next(c for c in sweep.cells if c.method == "p2l-coarse" and dict(c.axes)["gaussian.sigma"] == 0.05)
    recipe = cell.opts.recipe
    assert recipe.method == "icp-p2l" and dict(recipe.method_overrides) == {"voxel_size": "0.5"}
    assert recipe.perturb == ("gaussian:on=source,sigma=0.05",) and recipe.label == "p2l-coarse"
    assert sweep.out == tmp_path / "grid-out"


def test_a_cell_is_exactly_the_run_of_the_same_options(tiny_kitti, tmp_path):
    """Same identity, same folder name as `regbench run`; labels are not part of the identity."""
    root, split, _ = tiny_kitti
    sweep = read_sweep(write_sweep(tmp_path / "grid.toml", root, split, GRID))
    for cell, plan in plan_cells(sweep):
        r = cell.opts.recipe
        alone = plan_run(RunOptions.make(r.method, str(split), seed=cell.seed, data_root=str(root),
                                         method_overrides=dict(r.method_overrides), perturb=r.perturb),
                         runs_dir=sweep.out)
        assert (plan.run_dir, plan.fingerprint) == (alone.run_dir, alone.fingerprint)
    assert len({plan.run_dir for _, plan in plan_cells(sweep)}) == len(sweep.cells)


@pytest.mark.parametrize("body, message", [
    ('methods = ["identity"]\ncolour = 1', "unknown key 'colour'"),
    ('methods = ["identity"]\nseed = [1]', "Did you mean 'seeds'"),
    ('[[methods]]\nname = "identity"\nopts = {a = 1}', "methods[0]: unknown key 'opts'"),
    ('methods = ["idnetity"]', "unknown method 'idnetity'. Did you mean 'identity'"),
    ('methods = []', "methods must be a non-empty list"),
    ('methods = ["identity"]\n[perturb.gaussian]\nsigma = []', "perturb.gaussian.sigma is an empty axis"),
    ('methods = ["identity"]\n[perturb.gausian]\nsigma = [1]', "unknown perturbation 'gausian'"),
    ('methods = ["identity"]\n[perturb.gaussian]\nsigma = [0.1, 0.1]', "lists a value twice"),
    ('methods = ["identity"]\nseeds = ["a"]', "seeds: expected int values"),
    ('methods = ["identity"]\nseeds = []', "seeds is empty"),
    ('methods = ["identity"]\nlimit = 0', "limit must be an integer >= 1"),
    ('methods = ["identity"]\ntimeout = -1', "timeout must be a finite number in (0, 604800] seconds"),
    ('methods = ["identity"]\n[[exclude]]\nmethod = "icp"', "exclude rule 1 (method = 'icp') matches no cell"),
    ('methods = ["identity"]\n[[exclude]]\nsigma = 1', "unknown exclude key"),
    ('methods = ["identity"]\n[[exclude]]\nmethod = "identity"', "the exclude rules leave no cell"),
    ('methods = ["identity", "identity"]', "two cells have the same method label"),
    ('methods = ["identity"]\nsplits = ["sim"]', "not valid TOML"),  # splits given twice
])
def test_a_bad_sweep_file_is_one_line_and_exit_2(tiny_kitti, tmp_path, body, message):
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "bad.toml", root, split, body)
    with pytest.raises(ConfigError, match=_escape(message)):
        read_sweep(path)
    result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


@pytest.mark.parametrize("body, message", [
    ('[[methods]]\nname = "icp-p2l"\nconfig = { voxel_sise = 0.3 }', "unknown icp-p2l option 'voxel_sise'"),
    ('methods = ["identity"]\n[perturb.gaussian]\nsigma = [-1]', "sigma must be in [0, 1000]"),
])
def test_bad_values_are_found_before_any_cell_runs(tiny_kitti, tmp_path, body, message):
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "bad.toml", root, split, body)
    result = CliRunner().invoke(main, ["sweep", str(path)])
    assert result.exit_code == 2 and message in result.stderr and ": cell " in result.stderr
    assert not (tmp_path / "bad-out").exists()


def _escape(text: str) -> str:
    import re

    return re.escape(text)


TWO = """
limit = 3
[[methods]]
name = "identity"
[perturb.gaussian]
sigma = [0, 0.1]
"""


def test_finished_cells_are_reused_by_either_command(tiny_kitti, tmp_path, monkeypatch):
    root, split, _ = tiny_kitti
    monkeypatch.chdir(tmp_path)
    path = write_sweep(tmp_path / "two.toml", root, split, TWO, head='out = "runs"')
    # one cell computed by hand, as `regbench run` (into runs/, its default folder)
    by_hand = run(RunOptions.make("identity", str(split), data_root=str(root), limit=3, perturb=["gaussian:sigma=0"]))
    sweep = read_sweep(path)
    listing = dry_run(sweep)
    assert [(c.run_dir, c.stored) for c in listing] == [(tmp_path / by_hand.run_dir, 3), (listing[1].run_dir, 0)]
    sessions = read_run(by_hand.run_dir)[0]["sessions"]
    outcomes = run_sweep(sweep, LocalEngine(1))
    assert [o.state for o in outcomes] == ["reused", "done"]
    assert read_run(by_hand.run_dir)[0]["sessions"] == sessions  # untouched
    assert outcomes[1].new_pairs == 3 and outcomes[1].summary["metrics"]["geotransformer"]["pairs"] == 3
    # and the other way: `regbench run --resume` on a sweep's cell finds nothing left to do
    again = run(RunOptions.make("identity", str(split), data_root=str(root), limit=3, perturb=["gaussian:sigma=0.1"],
                                resume=True))
    assert tmp_path / again.run_dir == outcomes[1].run_dir and again.new_pairs == 0
    assert [o.state for o in run_sweep(read_sweep(path), LocalEngine(1))] == ["reused", "reused"]


def test_a_third_engine_is_one_file(tiny_kitti, tmp_path):
    """An engine from a --plugin file runs a 2-cell sweep, and its cells hold what the local engine's hold."""
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "two.toml", root, split, TWO, head='out = "serial"')
    result = CliRunner().invoke(main, ["sweep", str(path), "--engine", "serial", "--plugin",
                                       str(PLUGINS / "serial_engine.py")])
    assert result.exit_code == 0, result.output
    local = run_sweep(read_sweep(write_sweep(tmp_path / "local.toml", root, split, TWO, head='out = "local"')),
                      LocalEngine(1))
    serial = sorted((tmp_path / "serial").glob("identity_*"))
    assert len(serial) == 2 == len(local)
    for folder, outcome in zip(serial, sorted(local, key=lambda o: o.run_dir.name)):
        assert folder.name == outcome.run_dir.name
        ours, theirs = read_run(folder)[1], read_run(outcome.run_dir)[1]
        assert len(ours) == 3 and ours["pair_id"].tolist() == theirs["pair_id"].tolist()
        for column in ("rte_m", "rre_deg", "est_3", "gt_3", "status"):
            assert ours[column].tolist() == theirs[column].tolist()
    unknown = CliRunner().invoke(main, ["sweep", str(path), "--engine", "serail"])
    assert unknown.exit_code == 2 and "unknown engine 'serail'. Did you mean 'serial'" in unknown.stderr


def test_a_failing_cell_fails_alone_and_is_listed(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    write_kitti(root, seq="01")
    (root / "sequences" / "01" / "velodyne" / "000002.bin").write_bytes(b"12345")  # not a whole point
    body = """
limit = 4
methods = ["identity"]
splits = ["SPLIT", { name = "SPLIT", label = "broken", set = { sequences = ["01"] } }, { name = "SPLIT", label = "none", set = { sequences = ["07"] } }]
""".replace("SPLIT", str(split))
    path = tmp_path / "fail.toml"
    path.write_text(f'data_root = "{root}"\n{body}')
    result = CliRunner().invoke(main, ["sweep", str(path), "--workers", "2"])
    assert result.exit_code == 1, result.output
    # Again, with resume: the broken cell may have stored its first pair before the corrupt scan's pair failed (two
    # workers race), and a folder with some pairs is continued only with --resume; it then fails again, alone.
    outcomes = run_sweep(read_sweep(path), LocalEngine(2), resume=True)
    assert [o.state for o in outcomes] == ["reused", "failed", "failed"]
    assert "000002.bin" in outcomes[1].error and "07" in outcomes[2].error
    assert "failed" in result.stderr and "broken" in result.stderr
    assert len(read_run(outcomes[0].run_dir)[1]) == 4  # the good cell is whole


def test_resume_after_killing_the_sweep(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    body = f"""
methods = [{{ name = "test-segfault", config = {{ sleep_s = 0.3, on_points = 0 }} }}]
plugins = ["{FAULTY}"]
[perturb.gaussian]
sigma = [0, 0.1]
"""
    path = write_sweep(tmp_path / "slow.toml", root, split, body)
    cmd = [sys.executable, "-m", "regbench.cli", "sweep", str(path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    done = wait_for_pairs(plan_cells(read_sweep(path))[0][1].run_dir / "results.sqlite", 2, timeout_s=90)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 2 <= done < 5, "the sweep finished its first cell before it could be killed; make pairs slower"
    listing = dry_run(read_sweep(path))
    assert listing[0].stored == done and listing[0].total == 5 and listing[1].stored == 0
    refused = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "1 cells were interrupted" in refused.stderr and "--resume" in refused.stderr
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    for cell in dry_run(read_sweep(path)):
        meta, df = read_run(cell.run_dir)
        assert sorted(df["pair_id"]) == [f"00/{i:06d}-{i + 1:06d}" for i in range(5)] and (df["status"] == "ok").all()
    assert len(read_run(listing[0].run_dir)[0]["sessions"]) == 2


def test_dry_run_lists_cells_folders_and_what_is_done(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "two.toml", root, split, TWO)
    result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run", "--out", str(tmp_path / "cells")])
    assert result.exit_code == 0, result.output
    assert "0 done (reused), 0 partial (continued with --resume), 2 new" in result.stderr
    assert not (tmp_path / "cells").exists()  # a dry run writes nothing
    plans = plan_cells(read_sweep(path, out=tmp_path / "cells"))
    for _, plan in plans:
        assert plan.run_dir.parent == tmp_path / "cells" and plan.run_dir.name in result.output
    run(RunOptions.make("identity", str(split), data_root=str(root), limit=2, perturb=["gaussian:sigma=0"],
                        out=plans[0][1].run_dir))
    result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run", "--out", str(tmp_path / "cells"),
                                       "--limit", "2"])
    assert "1 done (reused), 0 partial (continued with --resume), 1 new" in result.stderr
    result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run", "--out", str(tmp_path / "cells")])
    assert "partial (2 of 3 pairs)" in result.output and "limit 3" in result.output


def test_the_report_of_a_sweeps_folder_follows_the_sweep_file(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    first = write_sweep(tmp_path / "a.toml", root, split, 'limit = 2\n[[methods]]\nname = "identity"\n'
                        '[[methods]]\nname = "icp-p2l"\n')
    sweep = read_sweep(first)
    run_sweep(sweep, LocalEngine(1))
    by_name = sorted(p.name.split("_")[0] for p in sweep.out.iterdir() if (p / "results.sqlite").is_file())
    assert by_name == ["icp-p2l", "identity"]  # the folders' own order is the other one
    assert [r.method for r in load_runs([sweep.out])] == ["identity", "icp-p2l"]
    # another sweep into the folder, with one cell of its own: its order first, then the earlier sweep's others
    second = write_sweep(tmp_path / "b.toml", root, split, 'limit = 2\n[[methods]]\nname = "icp"\n'
                         '[[methods]]\nname = "icp-p2l"\n')
    assert [o.state for o in run_sweep(read_sweep(second, out=sweep.out), LocalEngine(1))] == ["done", "reused"]
    assert [r.method for r in load_runs([sweep.out])] == ["icp", "icp-p2l", "identity"]
    result = CliRunner().invoke(main, ["report", str(sweep.out), "--out", str(tmp_path / "r.md"), "--no-plots"])
    assert result.exit_code == 0, result.output
    table = (tmp_path / "r.md").read_text().split("## Accuracy, paper convention")[1].split("\n## ")[0]
    rows = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ") and "Method" not in line]
    assert rows == ["icp", "icp-p2l", "identity"]
    # a damaged order file costs the order, not the report
    (sweep.out / "sweep.json").write_text("{not json")
    with pytest.warns(UserWarning, match="unreadable"):
        runs = load_runs([sweep.out])
    assert [r.method for r in runs] == ["icp-p2l", "icp", "identity"]  # name order: '-' sorts before '_'


def test_an_output_folder_that_cannot_be_made_is_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    (tmp_path / "file").write_text("")
    path = write_sweep(tmp_path / "two.toml", root, split, TWO)
    result = CliRunner().invoke(main, ["sweep", str(path), "--out", str(tmp_path / "file" / "cells")])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: cannot write the sweep's cells")


def test_local_engine_options_are_checked(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "two.toml", root, split, TWO)
    for args, message in ((["--address", "auto"], "--address needs --engine ray"),
                          (["--ship-data"], "--ship-data needs --engine ray"),
                          (["--workers", "0"], "--workers must be >= 1"),
                          (["--limit", "0"], "--limit must be >= 1")):
        result = CliRunner().invoke(main, ["sweep", str(path), *args])
        assert result.exit_code == 2 and message in result.stderr, result.output
    result = CliRunner().invoke(main, ["sweep", str(tmp_path / "missing.toml")])
    assert result.exit_code == 2 and "no sweep file" in result.stderr


SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


@pytest.mark.parametrize("name, cells", [("robustness.toml", 25), ("weather.toml", 16), ("paper-kitti.toml", 41)])
def test_the_shipped_sweeps_plan_their_cells(name, cells, shared_kitti):
    sweep = read_sweep(SWEEPS / name, data_root_arg=str(shared_kitti) if "kitti" in name else None)
    planned = plan_cells(sweep)  # every method option, split and perturbation value is valid
    assert len(planned) == cells and sweep.out == SWEEPS / name.replace(".toml", "-out")


def test_a_cells_command_is_the_recipe_shell_quoted(tiny_kitti, tmp_path):
    """What the dry run prints for a cell is a command a shell reads back as the cell's recipe."""
    import shlex

    root, split, _ = tiny_kitti
    sweep = read_sweep(write_sweep(tmp_path / "grid.toml", root, split, GRID))
    cell = next(c for c in sweep.cells if c.method == "p2l-fine" and dict(c.axes).get("gaussian.sigma") == 0.05)
    words = shlex.split(cell.command())
    r = cell.opts.recipe
    assert words[:6] == ["regbench", "run", "--method", "icp-p2l", "--split", str(split)]
    assert words[words.index("-o") + 1] == "voxel_size=0.2"
    assert words[words.index("--perturb") + 1] == r.perturb[0] and words[words.index("--seed") + 1] == str(r.seed)
    assert words[words.index("--data-root") + 1] == str(root)
    assert r.to_argv("run") == words[:len(r.to_argv("run"))]


def test_only_subsets_the_grid_from_the_command_line(tiny_kitti, tmp_path):
    from regbench.sweep.only import parse_only, select

    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "grid.toml", root, split, GRID)
    sweep = read_sweep(path)
    chosen = select(sweep, parse_only(["method=identity,p2l-coarse", "gaussian.sigma=0,0.1"]))
    want = {(c.method, dict(c.axes)["gaussian.sigma"], c.seed) for c in sweep.cells
            if c.method in ("identity", "p2l-coarse") and dict(c.axes)["gaussian.sigma"] in (0, 0.1)}
    assert {(c.method, dict(c.axes)["gaussian.sigma"], c.seed) for c in chosen.cells} == want and len(want) == 4
    by_name = select(sweep, parse_only(["method=icp-p2l", "seed=1"]))  # a method's name keeps all its variants
    assert {c.method for c in by_name.cells} == {"p2l-fine"} and len(by_name.cells) == 3
    # on the command line: the dry run lists only those cells, and the run makes only their folders
    result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run", "--only", "method=identity",
                                       "--only", "seed=0"])
    assert result.exit_code == 0 and "1 cells" in result.output, result.output
    result = CliRunner().invoke(main, ["sweep", str(path), "--only", "method=identity", "--only", "seed=1",
                                       "--limit", "1", "--out", str(tmp_path / "cells")])
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "cells").glob("*/results.sqlite"))) == 1
    for only, needle in [("gaussian.sigma=0.3", "no cell of"), ("colour=red", "has no 'colour'"),
                         ("method", "expects key=value")]:
        result = CliRunner().invoke(main, ["sweep", str(path), "--dry-run", "--only", only])
        assert result.exit_code == 2 and "Traceback" not in result.output and needle in result.output, result.output
