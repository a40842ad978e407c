"""Report time and size over many runs.

Writes RUNS synthetic run folders of PAIRS pairs each (stores as `regbench run` writes them: known transforms,
errors from `regbench.metrics.pose_error.pair_errors`, three sequences per split), laid out as a sweep would: 10 rows (5
methods, each also labelled as a variant) on 10 column groups (the clean `sim` and 9 levels of Gaussian noise),
so that every section of the report has work to do (the 8 result tables, a robustness series of 10 lines, a
per-sequence table per group). Then times, each as a fresh `regbench report` command over the sweep folder:

1. Markdown with the plot files (ECDF, robustness; PNG + SVG),
2. Markdown alone (--no-plots),
3. HTML (one self-contained page, figures inline), and reports the page's size.

Every report carries its bootstrap intervals and paired tests (the defaults). Each time is printed as wall and
CPU seconds: the report is single-threaded, so on a busy machine its CPU time is what a quiet one would take.

    python benchmarks/bench_reports.py [--runs 100] [--pairs 1200] [--keep DIR]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic-run helpers the report tests use
sys.path.insert(0, str(ROOT))

from report_data import split_config, synthetic_pairs, synthetic_run, write_run  # noqa: E402

REGBENCH = [sys.executable, "-m", "regbench.cli"]
METHODS = ("icp", "icp-p2l", "small-gicp", "kiss-icp", "posdiffnet")


def make_stores(folder: Path, runs: int, pairs: int) -> None:
    sigmas = [0.0] + [round(0.1 * k, 1) for k in range(1, 10)]
    for i in range(runs):
        method = METHODS[i % len(METHODS)]
        variant = (i // len(METHODS)) % 2
        sigma = sigmas[(i // (2 * len(METHODS))) % len(sigmas)]
        perturb = [{"name": "gaussian", "sigma": sigma, "clip": 0.0, "on": "both"}] if sigma else []
        scale = (1 + i % len(METHODS)) * (1 + 3 * sigma) * (1.2 if variant else 1.0)
        run = synthetic_run(f"run{i:03d}", method, split_config("sim", perturb),
                            synthetic_pairs(pairs, i, 0.02 * scale, 0.05 * scale, ("00", "01", "02"),
                                            failed=pairs // 100),
                            label=f"{method} voxel_size={0.5 if variant else 1.0}", seed=0)
        write_run(folder / run.run_id, run)


def timed(args: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one command: on a shared machine the CPU time is the quiet machine's
    wall time (the report is single-threaded), the wall time is not."""
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(REGBENCH + args, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"regbench {' '.join(args)} failed:\n{done.stderr[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return time.perf_counter() - start, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--pairs", type=int, default=1200)
    parser.add_argument("--keep", type=Path, default=None, help="write the stores and reports here and keep them")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        sweep = base / "sweep"
        start = time.perf_counter()
        make_stores(sweep, args.runs, args.pairs)
        print(f"wrote {args.runs} runs x {args.pairs} pairs in {time.perf_counter() - start:.1f} s")
        md_plots = timed(["report", str(sweep), "--out", str(base / "report.md")])
        md = timed(["report", str(sweep), "--out", str(base / "report-only.md"), "--no-plots"])
        html = timed(["report", str(sweep), "--format", "html", "--out", str(base / "report.html")])
        size = (base / "report.html").stat().st_size
        plots = len(list((base / "report-plots").iterdir()))
        print(f"report, Markdown + {plots} plot files: {md_plots[0]:6.1f} s wall, {md_plots[1]:6.1f} s CPU")
        print(f"report, Markdown only:               {md[0]:6.1f} s wall, {md[1]:6.1f} s CPU")
        print(f"report, HTML:                        {html[0]:6.1f} s wall, {html[1]:6.1f} s CPU, {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
