"""Write the example HTML report of docs/reports.md from synthetic runs, and its screenshot in headless Chromium.

    .venv/bin/python scripts/report_example.py [--out docs/report-example.png] [--html /tmp/report-example.html]

The runs are the test suite's synthetic ones (tests/report_data.py): PosDiffNet and two labelled ablations, ICP
and ICP under two noise levels on `kitti`, with the paper's KITTI-trained and module-ablation rows beside them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from browser import render  # noqa: E402
from report_data import split_config, synthetic_pairs, synthetic_run  # noqa: E402

from regbench.reports import build_report  # noqa: E402


def example_runs() -> list:
    kitti = split_config("kitti", dataset="kitti")
    runs = [synthetic_run("posdiffnet_kitti_seed0_3f9a1c", "posdiffnet", kitti,
                          synthetic_pairs(120, 0, 0.035, 0.12, ("10",)), label="full model"),
            synthetic_run("posdiffnet_kitti_seed0_8b20d4", "posdiffnet", kitti,
                          synthetic_pairs(120, 1, 0.04, 0.12, ("10",)), label="w/o window",
                          method_config={"use_windows": False}),
            synthetic_run("posdiffnet_kitti_seed0_c41e77", "posdiffnet", kitti,
                          synthetic_pairs(120, 2, 0.05, 0.13, ("10",)), label="w/o Beltrami diffusion",
                          method_config={"beltrami": False}),
            synthetic_run("icp_kitti_seed0_5d0e21", "icp", kitti, synthetic_pairs(120, 3, 0.09, 0.17, ("10",), failed=2))]
    for i, sigma in enumerate((0.25, 0.5)):
        noisy = split_config("kitti", [{"name": "gaussian", "sigma": sigma, "clip": 0.0, "on": "both"}],
                             dataset="kitti")
        runs.append(synthetic_run(f"icp_kitti_seed0_{i}e{i}f{i}a", "icp", noisy,
                                  synthetic_pairs(120, 4 + i, 0.09 * (1 + 2 * sigma), 0.17 * (1 + sigma), ("10",))))
        runs.append(synthetic_run(f"posdiffnet_kitti_seed0_{i}a{i}b{i}c", "posdiffnet", noisy,
                                  synthetic_pairs(120, 6 + i, 0.035 * (1 + sigma), 0.12 * (1 + sigma / 2), ("10",)),
                                  label="full model"))
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "report-example.png")
    parser.add_argument("--html", type=Path, default=None, help="keep the page here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        page = args.html or Path(tmp) / "report.html"
        page.write_text(build_report(example_runs(), "html",
                                     published=["posdiffnet_aaai24:kitti_training,ablation_modules"]),
                        encoding="utf-8")
        facts = render(page, screenshot=args.out, full_page=False, viewport=(1366, 1000))
    if facts.console_errors or len(facts.requests) != 1:
        raise SystemExit(f"the page misbehaved: {facts.console_errors} {facts.requests}")
    print(f"wrote {args.out} ({page.stat().st_size if args.html else 'page discarded'})")


if __name__ == "__main__":
    main()
