"""An example metric plugin: the translation error as a percentage of the pair's distance (as KITTI's odometry
benchmark reports drift). Its column lands in pairs.csv, its mean in summary.json (metrics.rpe) and its table
in the report, with no change to the harness:

    regbench run --plugin examples/rpe_metric.py --method icp --split sim --limit 10 --out runs/icp-rpe
    regbench report runs/icp-rpe --plugin examples/rpe_metric.py
"""

import numpy as np

from regbench.plugin import Column, Metric, TableSpec


class RelativeTranslationError(Metric):
    name = "rpe"
    description = "|t_est - t_gt| / |t_gt| in %, mean over the pairs that moved"
    columns = ("rpe_pct",)
    tables = (TableSpec("rpe", "Relative translation error", "Translation error over the pair's distance, in %, "
                        "mean over pairs. Lower is better.", (Column("rpe_mean_pct", "RPE (%)", "mean", 2, "lower"),)),)

    def score(self, pair):
        distance = np.linalg.norm(pair.T_gt[:3, 3])
        error = np.linalg.norm(pair.T_est[:3, 3] - pair.T_gt[:3, 3])
        return {"rpe_pct": 100 * error / distance if distance > 0 else None}

    def summarize(self, run, thresholds):
        values = run.column("rpe_pct")
        values = values[np.isfinite(values)]
        return {"mean_pct": float(values.mean()), "pairs": int(values.size)} if values.size else None

    def report(self, run, thresholds):
        summary = self.summarize(run, thresholds)
        return {"rpe_mean_pct": summary["mean_pct"] if summary else float("nan")}
