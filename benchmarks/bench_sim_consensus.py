"""Why max-consensus estimators miss on ``sim-10m``: the simulator's streets agree with the identity far more than
real scans do.

    .venv/bin/python benchmarks/bench_sim_consensus.py [--kitti ../shared/data/kitti] [--pairs 15]

Every figure uses the shared FPFH front end (`fpfh-sc2pcr` / `fpfh-mac`'s, published KITTI settings) and counts a
correspondence as consistent with a transform T when T maps its source point within 0.6 m of its target point (the
estimators' inlier threshold).

1. *Identity consensus*: the matches consistent with the identity, as a share of those consistent with the ground
   truth, on the real KITTI pairs 3->0, 4->0, 5->0 (2-4 m apart; ICP-refined reference of ../shared/data) and on
   simulated pairs of the same separation (``sim-10m -s min_dist_m=2.5``). A max-consensus estimator picks the
   identity over the truth once this share passes 1. Sim pairs are split by the label of each match's source
   point (ground, building, other).
2. *sim-10m without ground matches*: SC2-PCR and MAC on the first ``--pairs`` pairs of ``sim-10m`` (``regbench run
   --seed 0``'s pairs), with every correspondence, then with those whose two points are both ground (< -1.2 m in
   the sensor frame, which sits 1.73 m up) removed. Success: RTE < 2 m and RRE < 5 deg, the 10 m table's recall.
Single-threaded; about 2 minutes per 10 pairs on the 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

GROUND_LABELS = {72, 40, 48, 44, 49}  # terrain, road, sidewalk, parking, curb
BUILDING_LABEL = 50


def consistent(T: np.ndarray, source: np.ndarray, target: np.ndarray, radius: float = 0.6) -> np.ndarray:
    return np.linalg.norm(source @ T[:3, :3].T + T[:3, 3] - target, axis=1) < radius


def errors(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    cos = (np.trace(T[:3, :3].T @ G[:3, :3]) - 1) / 2
    return float(np.linalg.norm(T[:3, 3] - G[:3, 3])), float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def kitti_pairs(root: Path):
    def scan(k):
        return np.fromfile(root / f"sequences/00/velodyne/{k:06d}.bin", np.float32).reshape(-1, 4)[:, :3]

    for line in (root / "reference/00_icp_refined_0-5.txt").read_text().splitlines():
        if line.startswith("#"):
            continue
        i, j, *values = line.split()
        if int(i) == 0 and int(j) in (3, 4, 5):
            G = np.eye(4)
            G[:3] = np.array(values, float).reshape(3, 4)
            yield f"KITTI 00 {int(j)}->0", scan(int(j)), scan(0), G


def sim_labels(split, spec) -> np.ndarray:
    """The raw scan's (points, labels) of the pair's source frame, read beside the simulator's velodyne files."""
    seq = Path(split.dataset.root) / "sequences" / spec.seq
    points = np.fromfile(seq / f"velodyne/{spec.source_frame:06d}.bin", np.float32).reshape(-1, 4)[:, :3]
    return points, np.fromfile(seq / f"labels/{spec.source_frame:06d}.label", np.uint32) & 0xFFFF


def main() -> None:
    from scipy.spatial import cKDTree

    from regbench.methods.fpfh import FpfhFeaturesConfig, fpfh_correspondences
    from regbench.methods.mac import MacConfig, mac
    from regbench.methods.sc2pcr import Sc2PcrConfig, sc2pcr
    from regbench.recipe import Recipe
    from regbench.split import pair_streams

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/kitti")
    ap.add_argument("--pairs", type=int, default=15)
    ap.add_argument("--near-pairs", type=int, default=6)
    args = ap.parse_args()
    front = FpfhFeaturesConfig()

    def load(split, spec):
        return split.load_pair(spec, np.random.default_rng(pair_streams(0, spec.pair_id)[0]))

    print("1. identity consensus / ground-truth consensus (FPFH matches within 0.6 m)")
    print(f"{'pair':24} {'dist m':>6} {'GT':>5} {'I':>5} {'I/GT':>5}   identity matches by source label")
    if args.kitti.is_dir():
        for name, P, Q, G in kitti_pairs(args.kitti):
            m = fpfh_correspondences(P, Q, front)
            a, b = consistent(G, m.source, m.target), consistent(np.eye(4), m.source, m.target)
            ground = (m.source[b, 2] < -1.2).mean() if b.any() else 0.0
            print(f"{name:24} {np.linalg.norm(G[:3, 3]):6.1f} {a.sum():5d} {b.sum():5d} {b.sum() / a.sum():5.2f}"
                  f"   ground (z < -1.2 m) {ground:.0%}", flush=True)
    else:
        print(f"(no real KITTI slice at {args.kitti}: skipped)")
    near = Recipe(split="sim-10m", split_overrides={"min_dist_m": "2.5"}).build_split()
    for spec in near.pairs(limit=args.near_pairs):
        pair = load(near, spec)
        m = fpfh_correspondences(pair.source.points, pair.target.points, front)
        a, b = consistent(pair.T_gt, m.source, m.target), consistent(np.eye(4), m.source, m.target)
        raw, labels = sim_labels(near, spec)
        lab = labels[cKDTree(raw).query(m.source[b])[1]]
        shares = {"ground": np.isin(lab, list(GROUND_LABELS)).mean(), "building": (lab == BUILDING_LABEL).mean()}
        shares["other"] = 1 - shares["ground"] - shares["building"]
        print(f"{'sim ' + spec.pair_id:24} {np.linalg.norm(pair.T_gt[:3, 3]):6.1f} {a.sum():5d} {b.sum():5d} "
              f"{b.sum() / a.sum():5.2f}   " + ", ".join(f"{k} {v:.0%}" for k, v in shares.items()), flush=True)

    print(f"\n2. sim-10m, first {args.pairs} pairs: success (RTE < 2 m, RRE < 5 deg) with all matches / without "
          "ground-ground matches")
    split = Recipe(split="sim-10m").build_split()
    wins = {k: [0, 0] for k in ("sc2pcr", "mac")}
    for spec in split.pairs(limit=args.pairs):
        pair = load(split, spec)
        m = fpfh_correspondences(pair.source.points, pair.target.points, front)
        keep = ~((m.source[:, 2] < -1.2) & (m.target[:, 2] < -1.2))
        row = []
        for name, solve, cfg in (("sc2pcr", sc2pcr, Sc2PcrConfig()), ("mac", mac, MacConfig())):
            for k, mask in enumerate((np.ones(len(keep), bool), keep)):
                label = f"{name}{'' if k == 0 else '-noground'}"
                try:
                    te, re = errors(solve(m.source[mask], m.target[mask], cfg)[0], pair.T_gt)
                except ValueError as e:  # as in a run, an estimator's refusal (e.g. MAC's clique limit) is a miss
                    row.append(f"{label} FAIL ({str(e)[:40]})")
                    continue
                ok = te < 2.0 and re < 5.0
                wins[name][k] += ok
                row.append(f"{label} {'ok ' if ok else 'MISS'} {te:5.2f} m")
        print(f"{spec.pair_id:18} " + "  ".join(row), flush=True)
    n = args.pairs
    for name, (a, b) in wins.items():
        print(f"{name}: recall {a / n:.1%} with every match, {b / n:.1%} without ground-ground matches")


if __name__ == "__main__":
    main()
