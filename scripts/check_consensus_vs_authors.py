"""Side by side with the authors' code: same correspondences in, same inliers and transform out.

    python scripts/check_consensus_vs_authors.py [--sc2pcr-repo PATH] [--mac-repo PATH] [--pairs N]

Nothing is downloaded here. PATH is a local copy of the authors' repository, either a checkout or a bare git
directory; by default the mirrors under /work/.mirror that the development machine keeps. A missing one is
skipped with a message (exit 0); the authors' code is read from it at run time and never copied into regbench.

- SC2-PCR (ZhiChen902/SC2-PCR): its ``Matcher.SC2_PCR`` runs on CPU torch with ``config_json/config_KITTI.json``
  against ``regbench.methods.sc2pcr.sc2pcr`` with our defaults, which must equal that file (checked first).
- MAC (zhangxy0517/3D-Registration-with-Maximal-Cliques): its C++ needs PCL (509 Debian packages here) and the
  igraph C library, and its Python demo is the 3DMatch variant, so we check the constants of the KITTI code path
  in its sources, then compare ours with ``mac_reference`` below: a loop-by-loop transcription of that C++ path
  (Graph_construction, the clustering coefficients, OTSU_thresh, find_largest_clique_of_node, evaluation_trans,
  post_refinement), slow but literal.

Inputs: synthetic correspondences with known inliers, and the shared FPFH front end's correspondences on
``sim-10m`` pairs. Reported per pair: inliers (residual < 0.6 m) of each, their symmetric difference, and the
largest difference between the two transforms.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from regbench.methods.consensus import residuals, weighted_rigid_fit  # noqa: E402
from regbench.methods.mac import MacConfig, mac  # noqa: E402
from regbench.methods.sc2pcr import Sc2PcrConfig, sc2pcr  # noqa: E402

MIRRORS = Path("/work/.mirror")
SC2PCR_DEFAULT = MIRRORS / "ZhiChen902+SC2-PCR" / "repo"
MAC_DEFAULT = MIRRORS / "zhangxy0517+3D-Registration-with-Maximal-Cliques" / "repo"


def read_source(repo: Path, path: str) -> str:
    """A file of a checkout or of a bare git directory (HEAD)."""
    if (repo / path).is_file():
        return (repo / path).read_text()
    return subprocess.run(["git", f"--git-dir={repo}", "show", f"HEAD:{path}"], check=True, capture_output=True,
                          text=True).stdout


def synthetic(n: int, inlier_fraction: float, seed: int):
    rng = np.random.default_rng(seed)
    from regbench.se3 import apply, euler_zyx_to_R, make_T

    T = make_T(euler_zyx_to_R(*np.radians([50.0, 2.0, -1.0])), [4.0, -2.0, 0.3])
    src = rng.uniform(-40, 40, (n, 3)) * [1, 1, 0.1]
    tgt = apply(T, src) + rng.normal(0, 0.05, (n, 3))
    out = rng.permutation(n)[int(n * inlier_fraction):]
    tgt[out] = rng.uniform(-40, 40, (len(out), 3)) * [1, 1, 0.1]
    return src.astype(np.float32), tgt.astype(np.float32), T


def sim_pairs(count: int, max_points: int):
    from regbench.methods.fpfh import FpfhFeaturesConfig, fpfh_correspondences
    from regbench.split import Split, pair_seed

    split = Split("sim-10m")
    for spec in split.pairs(limit=count):
        pair = split.load_pair(spec, np.random.default_rng(pair_seed(0, spec.pair_id).spawn(2)[0]))
        m = fpfh_correspondences(pair.source.points, pair.target.points, FpfhFeaturesConfig())
        yield f"sim-10m {spec.pair_id}", m.source[:max_points].astype(np.float32), \
            m.target[:max_points].astype(np.float32), pair.T_gt


def compare(label, T_ours, T_theirs, src, tgt, seconds) -> dict:
    ours = residuals(T_ours[None], src, tgt)[0] < 0.6
    theirs = residuals(T_theirs[None], src, tgt)[0] < 0.6
    row = {"pair": label, "n": len(src), "inliers_ours": int(ours.sum()), "inliers_theirs": int(theirs.sum()),
           "inliers_differing": int((ours ^ theirs).sum()), "max_abs_T_diff": float(np.abs(T_ours - T_theirs).max()),
           "seconds_ours": round(seconds[0], 2), "seconds_theirs": round(seconds[1], 2)}
    print(json.dumps(row), flush=True)
    return row


# ------------------------------------------------------------------------------------------------- SC2-PCR

def check_sc2pcr(repo: Path, inputs) -> list[dict]:
    import torch

    config = json.loads(read_source(repo, "config_json/config_KITTI.json"))
    ours = Sc2PcrConfig()
    for key in ("num_iterations", "ratio", "k1", "k2", "inlier_threshold", "d_thre", "num_node", "max_points",
                "nms_radius"):
        mine = ours.max_keypoints if key == "num_node" else getattr(ours, key)
        assert mine == config[key], f"SC2-PCR default {key}: ours {mine}, config_KITTI.json {config[key]}"
    work = Path(tempfile.mkdtemp(prefix="sc2pcr-authors-"))
    for name in ("SC2_PCR.py", "common.py", "utils/SE3.py"):
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_text(read_source(repo, name))
    (work / "utils" / "__init__.py").write_text("")
    sys.path.insert(0, str(work))
    from SC2_PCR import Matcher

    matcher = Matcher(inlier_threshold=config["inlier_threshold"], num_node=config["num_node"],
                      use_mutual=config["use_mutual"], d_thre=config["d_thre"],
                      num_iterations=config["num_iterations"], ratio=config["ratio"],
                      nms_radius=config["nms_radius"], max_points=config["max_points"], k1=config["k1"],
                      k2=config["k2"])
    rows = []
    for label, src, tgt, _ in inputs:
        start = time.perf_counter()
        T_ours, _ = sc2pcr(src, tgt, ours)
        mid = time.perf_counter()
        with torch.no_grad():
            T_theirs = matcher.SC2_PCR(torch.from_numpy(src)[None], torch.from_numpy(tgt)[None])[0].double().numpy()
        rows.append(compare(label, T_ours, T_theirs, src, tgt, (mid - start, time.perf_counter() - mid)))
    return rows


# ------------------------------------------------------------------------------------------------------ MAC

def check_mac_constants(repo: Path) -> None:
    graph = read_source(repo, "Linux/PCR.cpp")
    registration = read_source(repo, "Linux/registration.cpp")
    expected = [
        (graph, 'float thresh = descriptor == "fpfh" ? 0.9 : 0.999;', "compatibility_cutoff 0.9 for FPFH on KITTI"),
        (graph, "score = 1 - (dis * dis) / (inlier_thresh * inlier_thresh);", "score 1 - d^2 / t^2"),
        (graph, "cmp_score = cmp_score.cwiseProduct(cmp_score * cmp_score);", "second-order graph"),
        (registration, "inlier_thresh = 0.6;", "inlier_threshold 0.6 on KITTI"),
        (registration, "min_clique_size = 4;", "min_clique_size 4 on KITTI"),
        (registration, 'string metric = "MAE";', "the MAE hypothesis score"),
        (registration, "if (cluster_threshold > 3 && correspondence.size() > 50)", "graph reduction rule"),
    ]
    for text, needle, what in expected:
        assert needle in text, f"MAC sources no longer say {needle!r} ({what})"
    cfg = MacConfig()
    assert (cfg.inlier_threshold, cfg.compatibility_cutoff, cfg.min_clique_size) == (0.6, 0.9, 4)
    print("MAC: the KITTI constants of Linux/PCR.cpp and Linux/registration.cpp match our defaults", flush=True)


def mac_reference(src: np.ndarray, tgt: np.ndarray, t: float = 0.6, cutoff: float = 0.9, min_size: int = 4):
    """The C++ KITTI path of MAC, transcribed loop by loop (dense matrices, float32 graph like Eigen::MatrixXf)."""
    import igraph

    n = len(src)
    S = np.zeros((n, n), dtype=np.float32)
    for i in range(n):  # Graph_construction, KITTI branch
        d = np.abs(np.linalg.norm(src[i] - src[i + 1:], axis=1) - np.linalg.norm(tgt[i] - tgt[i + 1:], axis=1))
        score = (1 - d * d / (t * t)).astype(np.float32)
        score[score < cutoff] = 0
        S[i, i + 1:] = score
        S[i + 1:, i] = score
    G = S * (S @ S)
    degree = (G != 0).sum(axis=1)
    factors, num, den = np.zeros(n), 0.0, 0.0
    for i in range(n):  # the clustering coefficients
        nb = np.flatnonzero(G[i])
        w = 0.0
        for j in range(len(nb)):
            for k in range(j + 1, len(nb)):
                a, b = nb[j], nb[k]
                if G[a, b]:
                    w += (float(G[i, a]) * float(G[i, b]) * float(G[a, b])) ** (1.0 / 3)
        if degree[i] > 1:
            pairs = degree[i] * (degree[i] - 1) * 0.5
            factors[i], num, den = w / pairs, num + w, den + pairs
    average, total = factors.mean(), num / den
    otsu = 0.0
    if factors.max() != 0:  # OTSU_thresh
        lo, hi = factors.min(), factors.max()
        step = (hi - lo) / 100
        hist, hsum = np.zeros(100, int), np.zeros(100)
        for v in factors:
            b = min(int(v / step), 99)
            hist[b] += 1
            hsum[b] += v
        fmax, n1, fore, otsu = -1000.0, 0, 0.0, (hi - lo) / 2
        for b in range(100):
            n1 += hist[b]
            if n1 == 0:
                continue
            n2 = n - n1
            if n2 == 0:
                break
            fore += hsum[b]
            sb = n1 * n2 * (fore / n1 - (factors.sum() - fore) / n2) ** 2
            if sb > fmax:
                fmax, otsu = sb, b * (hi - lo) / 100
    keep_graph = G.copy()
    if min(otsu, average, total) > 3 and n > 50:
        ranked = np.sort(factors)[::-1]
        f = np.float32(10)
        while f * max(otsu, total) > ranked[49]:
            f = np.float32(f - np.float32(0.05))
        keep = factors > f * max(otsu, total)
        keep_graph = np.where(keep[:, None] & keep[None, :], G, 0)
    rows, cols = np.nonzero(np.triu(keep_graph, 1))
    cliques = igraph.Graph(n=n, edges=list(zip(rows.tolist(), cols.tolist()))).maximal_cliques(min=min_size)
    best_w, best_c = np.zeros(n), -np.ones(n, int)
    for c, members in enumerate(cliques):  # find_largest_clique_of_node
        w = np.float32(0)
        for j in range(len(members)):
            for k in range(j + 1, len(members)):
                w = np.float32(w + G[members[j], members[k]])
        for v in members:
            if best_w[v] < w:
                best_w[v], best_c[v] = w, c
    selected = list(dict.fromkeys(int(c) for c in best_c if c >= 0))
    best_score, best_T = 0.0, np.eye(4)
    for c in selected:  # evaluation_trans, MAE
        idx = list(cliques[c])
        T = weighted_rigid_fit(src[idx], tgt[idx])
        d = residuals(T[None], src, tgt)[0]
        score = float(((t - d) / t)[d < t].sum())
        if score > best_score:
            best_score, best_T = score, T
    T = best_T
    for _ in range(20):  # post_refinement, MAE (with a proper weighted fit: see docs/baselines.md)
        d = residuals(T[None], src, tgt)[0]
        inl = d < t
        score = float(((t - d) / t)[inl].sum())
        if score < best_score:
            break
        best_score = score
        T = weighted_rigid_fit(src[inl], tgt[inl], 1 / (1 + (d[inl] / t) ** 2))
    return T


def check_mac(inputs) -> list[dict]:
    rows = []
    for label, src, tgt, _ in inputs:
        start = time.perf_counter()
        T_ours, _ = mac(src, tgt, MacConfig(max_correspondences=len(src)))
        mid = time.perf_counter()
        T_theirs = mac_reference(src, tgt)
        rows.append(compare(label, T_ours, T_theirs, src, tgt, (mid - start, time.perf_counter() - mid)))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sc2pcr-repo", type=Path, default=SC2PCR_DEFAULT)
    parser.add_argument("--mac-repo", type=Path, default=MAC_DEFAULT)
    parser.add_argument("--pairs", type=int, default=2, help="sim-10m pairs (each also synthetic sets)")
    args = parser.parse_args()

    synthetic_sets = [(f"synthetic n={n} inliers={p:.0%}", *synthetic(n, p, seed)[:2], None)
                      for seed, (n, p) in enumerate([(1000, 0.1), (2000, 0.05), (3000, 0.1)])]
    if args.sc2pcr_repo.exists():
        print("== SC2-PCR: ours vs the authors' Matcher.SC2_PCR (CPU torch), KITTI config", flush=True)
        check_sc2pcr(args.sc2pcr_repo, synthetic_sets + list(sim_pairs(args.pairs, 8000)))
    else:
        print(f"skip SC2-PCR: no copy of the authors' repository at {args.sc2pcr_repo}")
    if args.mac_repo.exists():
        check_mac_constants(args.mac_repo)
        print("== MAC: ours vs the loop-by-loop transcription of the C++ KITTI path", flush=True)
        check_mac(synthetic_sets[:2] + list(sim_pairs(args.pairs, 1000)))
    else:
        print(f"skip MAC: no copy of the authors' repository at {args.mac_repo}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
