"""Synthetic runs for the report tests and the report benchmark: known transforms, errors from
:func:`regbench.metrics.pose_error.pair_errors`, metadata as the runner writes it, optionally stored in a run folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from regbench.metrics.pose_error import pair_errors
from regbench.reports import Run
from regbench.runs.store import COLUMNS, Store


def split_config(name: str, perturb: list[dict] | None = None, protocol: str = "consecutive",
                 dataset: str = "sim") -> dict:
    """A resolved split as ``Split.resolved()`` records it."""
    return {"name": name, "version": 1, "description": f"{name} test pairs",
            "dataset": {"name": dataset, "frames": 100}, "protocol": {"name": protocol},
            "gt": {"refine": "none"}, "scans": {}, "perturb": list(perturb or [])}


def synthetic_pairs(n: int, seed: int, rte_m: float, rre_deg: float, sequences: tuple[str, ...] = ("00",),
                    distance_m: tuple[float, float] = (0.5, 2.0), failed: int = 0) -> pd.DataFrame:
    """``n`` pairs whose estimates miss the ground truth by about ``rte_m`` / ``rre_deg`` (exponentially
    distributed, so some pairs are far off); ``failed`` pairs are failures scored at the identity."""
    rng = np.random.default_rng(seed)
    T_gt = np.tile(np.eye(4), (n, 1, 1))
    T_gt[:, :3, :3] = Rotation.from_euler("zyx", rng.uniform([0, 0, 0], [15, 2, 2], (n, 3)), degrees=True).as_matrix()
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    T_gt[:, :3, 3] = direction * rng.uniform(*distance_m, (n, 1))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axis * np.radians(rng.exponential(rre_deg, (n, 1)))).as_matrix()
    dt = rng.normal(size=(n, 3))
    dt *= (rng.exponential(rte_m, n) / np.linalg.norm(dt, axis=1))[:, None]
    T_est = T_gt.copy()
    T_est[:, :3, :3] = dR @ T_gt[:, :3, :3]
    T_est[:, :3, 3] += dt
    status = np.array(["ok"] * n, dtype=object)
    status[:failed] = "failed"
    T_est[:failed] = np.eye(4)
    seq = np.array(sequences)[np.arange(n) % len(sequences)]
    frame = pd.DataFrame({"pair_id": [f"{s}/{i + 1:06d}-{i:06d}" for i, s in enumerate(seq)], "idx": np.arange(n),
                          "status": status, "error": [("RuntimeError: boom" if s == "failed" else None) for s in status],
                          "gt_provenance": "simulator"})
    for prefix, T in (("est", T_est), ("gt", T_gt)):
        flat = T[:, :3, :4].reshape(n, 12)
        for k in range(12):
            frame[f"{prefix}_{k}"] = flat[:, k]
    for name, values in pair_errors(T_est, T_gt).items():
        frame[name] = values
    frame["time_s"] = 0.01 + 0.002 * rng.random(n)
    frame["mem_mb"] = 100.0 + rng.random(n)
    frame["indoor_err_m2"] = np.nan
    frame["info"], frame["meta"], frame["finished_at"] = None, None, 0.0
    return frame


def synthetic_run(run_id: str, method: str, config: dict, pairs: pd.DataFrame, label: str | None = None,
                  method_config: dict | None = None, seed: int = 0) -> Run:
    command = ["regbench", "run", "--method", method, "--split", config["name"], "--seed", str(seed)]
    for p in config["perturb"]:
        command += ["--perturb", p["name"] + ":" + ",".join(f"{k}={v}" for k, v in p.items() if k != "name")]
    meta = {"run_id": run_id, "fingerprint": run_id[-6:], "method": method, "method_config": method_config or {},
            "split": config["name"], "split_config": config, "split_description": config["description"],
            "gt_provenance": "simulator", "seed": seed, "created": "2026-01-01T00:00:00+00:00", "command": command,
            "versions": {"python": "3.11", "regbench": "0.1.0"}, "git_revision": "0123abc", "host": "testhost",
            "cpu": "test CPU", "cpu_count": 2, "platform": "Linux", "threads": 1, "workers": 1, "device": "cpu"}
    if label:
        meta["label"] = label
    return Run(meta, pairs)


def write_run(run_dir: Path, run: Run) -> Path:
    """Store a run as ``regbench run`` would (one transaction, not one per pair: this is test data)."""
    with Store(run_dir) as store:
        store.write_meta(run.meta)
        frame = run.pairs.reindex(columns=list(COLUMNS))
        rows = [tuple(None if (isinstance(v, float) and np.isnan(v)) else v for v in row)
                for row in frame.itertuples(index=False, name=None)]
        with store.db:
            store.db.executemany(f"INSERT INTO pairs ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})",
                                 rows)
    return run_dir
