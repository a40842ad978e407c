"""Is a method's translation error a bias along the motion? For each run folder: the mean signed error of the
estimated translation along the true one (negative: the estimate stops short, toward the identity), as cm and as
a share of the motion, and the mean error across it.

    .venv/bin/python benchmarks/bench_translation_bias.py RUN_DIR [RUN_DIR ...]

The control that separates the causes (docs/training.md): the same method on ``sim`` (two scans from two sensor
positions: sensor-fixed structure such as ground rings sits at the same place in both) and on ``sim-synthetic``
(one scan and its moved copy: every pattern moves with the cloud). A bias on the first and none on the second is
the data's, not the network's resolution. Uses the pairs that ran (status ok).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regbench.runs.store import matrices, read_run  # noqa: E402


def translation_bias(df) -> dict:
    """Mean signed error along the motion and mean error across it (m), and their share of the motion."""
    df = df[df["status"] == "ok"]
    t_est, t_gt = matrices(df, "est")[:, :3, 3], matrices(df, "gt")[:, :3, 3]
    motion = np.linalg.norm(t_gt, axis=1)
    keep = motion > 1e-6  # pairs without motion have no direction
    unit = t_gt[keep] / motion[keep, None]
    err = t_est[keep] - t_gt[keep]
    along = (err * unit).sum(axis=1)
    across = np.linalg.norm(err - along[:, None] * unit, axis=1)
    return {"pairs": int(keep.sum()), "motion_m": float(motion[keep].mean()), "along_m": float(along.mean()),
            "along_share": float((along / motion[keep]).mean()), "across_m": float(across.mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    print("| run | pairs | motion | along the motion | across it |")
    print("| --- | --- | --- | --- | --- |")
    for run in args.runs:
        meta, df = read_run(run)
        b = translation_bias(df)
        print(f"| {meta['method']} on {meta['split']} ({run}) | {b['pairs']} | {b['motion_m']:.2f} m | "
              f"{b['along_m'] * 100:+.1f} cm ({b['along_share'] * 100:+.1f} %) | {b['across_m'] * 100:.1f} cm |")


if __name__ == "__main__":
    main()
