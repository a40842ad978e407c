"""The paper's input setting against full scans: icp, icp-p2l and small-gicp on the shared KITTI pairs.

    .venv/bin/python benchmarks/bench_paper_input.py [--kitti ../shared/data/kitti] [--seeds 3]

The 15 pairs (i, j), i < j, of KITTI 00 frames 0-5 (the only real scans at hand), with the shared ICP-refined
reference as ground truth (frozen as a pair list), run through ``regbench`` twice per method: split ``kitti``
(full scans) and ``kitti-paper`` (1024 points per cloud, every method the same points), each method with its
default options. Prints the isotropic RTE / RRE (mean and median) and the paper convention's RRE MAE, and the
ratio paper / full of the mean RRE; the 1024-point rows are averaged over ``--seeds`` run seeds (the sampling
is random).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from regbench import se3  # noqa: E402
from regbench.datasets import pairlist  # noqa: E402
from regbench.engine.runner import RunOptions, run  # noqa: E402
from regbench.errors import DataWarning  # noqa: E402
from regbench.reports.tables import load_runs, run_summary  # noqa: E402

METHODS = ("icp", "icp-p2l", "small-gicp")


def reference_pairs(kitti: Path, path: Path) -> int:
    entries = []
    for line in (kitti / "reference" / "00_icp_refined_0-5.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            f = line.split()
            entries.append(pairlist.PairEntry("00", int(f[0]), int(f[1]),
                                              se3.from_3x4_row([float(v) for v in f[2:14]]), "shared reference"))
    return pairlist.write(path, entries, ["the shared ICP-refined reference, KITTI 00 frames 0-5"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    warnings.simplefilter("ignore", DataWarning)
    with tempfile.TemporaryDirectory() as tmp:
        pairs = Path(tmp) / "reference.pairs"
        n = reference_pairs(args.kitti, pairs)
        overrides = {"sequences": "00", "protocol": "pair-list", "path": str(pairs)}
        print(f"{n} pairs of KITTI 00 frames 0-5, ground truth: the shared reference")
        print(f"  {'method':<11} {'input':<12} {'RTE mean':>9} {'RTE med':>8} {'RRE mean':>9} {'RRE med':>8} "
              f"{'paper RRE MAE':>14} {'forward':>8}")
        for method in METHODS:
            means = {}
            for split, seeds in (("kitti", [0]), ("kitti-paper", list(range(args.seeds)))):
                rows = []
                for seed in seeds:
                    out = Path(tmp) / f"{method}-{split}-{seed}"
                    run(RunOptions.make(method, split, seed=seed, split_overrides=overrides, data_root=str(args.kitti),
                                        out=out))
                    rows.append(run_summary(load_runs([out])[0]))
                avg = {k: float(np.mean([r[k] for r in rows])) for k in
                       ("iso_rte_mae_cm", "iso_rte_median_cm", "iso_rre_mae_deg", "iso_rre_median_deg",
                        "paper_rre_mae_deg", "time_mean_s")}
                means[split] = avg["iso_rre_mae_deg"]
                label = "full scans" if split == "kitti" else f"1024 ({len(seeds)} seeds)"
                print(f"  {method:<11} {label:<12} {avg['iso_rte_mae_cm']:6.2f} cm {avg['iso_rte_median_cm']:5.2f} cm "
                      f"{avg['iso_rre_mae_deg']:5.3f} deg {avg['iso_rre_median_deg']:4.3f} deg "
                      f"{avg['paper_rre_mae_deg']:10.3f} deg {avg['time_mean_s']:7.3f} s", flush=True)
            print(f"  {method:<11} RRE ratio 1024 / full: {means['kitti-paper'] / means['kitti']:.2f}")


if __name__ == "__main__":
    main()
