"""MAC (Zhang et al., CVPR 2023): maximal cliques of the compatibility graph over FPFH correspondences.

The steps, as in the authors' C++ (``Linux/registration.cpp`` and ``PCR.cpp``, KITTI code path):

1. compatibility graph: ``s = 1 - d^2 / t^2`` for the length inconsistency d of two matches (t the inlier
   threshold), kept where s >= ``compatibility_cutoff``; second-order weights ``W = S * (S @ S)`` (element-wise);
2. each node's weighted clustering coefficient; when their threshold (the least of Otsu's, the mean and the
   graph-wide value) exceeds 3, the graph is reduced to the nodes with the highest coefficients;
3. every maximal clique of at least ``min_clique_size`` nodes (igraph, as the authors use);
4. node-guided selection: each node keeps the clique of greatest total edge weight that contains it;
5. one rigid hypothesis (SVD) per selected clique, scored by MAC's "MAE" metric over all matches, the best
   refined by re-weighted fits to its inliers while the score does not fall.

Why igraph: it is the library the authors' code calls (``igraph_maximal_cliques``), so the clique enumeration
is the same algorithm (Eppstein-Löffler-Strash) with the same output; it is maintained, ships wheels for every
platform and runs in C. networkx's ``find_cliques`` is pure Python, tens of times slower on graphs of thousands of
nodes. Where this differs from the authors' code: ``docs/baselines.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import Estimate
from ..errors import ConfigError
from ._common import check_fraction, check_non_negative, check_positive
from .base import Method
from .consensus import pairwise_distances, residuals, row_chunks, score_hypotheses, weighted_rigid_fit
from .fpfh import FpfhFeaturesConfig, fpfh_correspondences


@dataclass(frozen=True)
class MacConfig(FpfhFeaturesConfig):
    """MAC's options (after the shared FPFH front end's); defaults are its KITTI + FPFH code path.

    Attributes:
        inlier_threshold: t (m): the compatibility scale, the hypothesis score's and the refinement's inlier bound.
        compatibility_cutoff: first-order scores below this are no edge (0.9 for FPFH on KITTI, so two matches are
            compatible when their lengths differ by less than t * sqrt(0.1) = 0.19 m).
        min_clique_size: smallest maximal clique searched (4 on KITTI, 3 elsewhere).
        max_correspondences: use a random subset (seeded by ``seed``) of at most this many correspondences. The
            number of maximal cliques grows steeply with it: on a ``sim-10m`` pair, 0.5 k cliques from 1000
            matches, 63 k from 4000, 8.5 million (1.3 GB) from the front end's 8000.
        max_cliques: more maximal cliques than this fail the pair (their list is read into memory: ~16 bytes a
            member; a 2500-match street scene of the tests already holds 1.5 million).
        refine_iterations: rounds of the final re-weighted refinement (0 scores the best clique's SVD alone, as
            the published KITTI numbers do: the authors' code evaluates before it refines).
    """

    inlier_threshold: float = 0.6
    compatibility_cutoff: float = 0.9
    min_clique_size: int = 4
    max_correspondences: int = 4000
    max_cliques: int = 2_000_000
    refine_iterations: int = 20

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "inlier_threshold", "max_correspondences", "max_cliques")
        check_fraction(self, "compatibility_cutoff")
        check_non_negative(self, "refine_iterations")
        if self.min_clique_size < 3:
            raise ConfigError(f"MacConfig.min_clique_size must be >= 3 (a rigid fit needs 3), got {self.min_clique_size}")


def compatibility_graph(source: np.ndarray, target: np.ndarray, threshold: float, cutoff: float):
    """MAC's second-order compatibility graph: sparse symmetric (N, N) float64, zero diagonal."""
    from scipy import sparse

    parts = []
    for rows in row_chunks(len(source)):
        d = np.abs(pairwise_distances(source, rows) - pairwise_distances(target, rows))
        s = 1.0 - d.astype(np.float64) ** 2 / threshold**2
        s[s < cutoff] = 0.0
        s[np.arange(rows.stop - rows.start), np.arange(rows.start, rows.stop)] = 0.0
        parts.append(sparse.csr_matrix(s))
    first = sparse.vstack(parts).tocsr()
    graph = first.multiply(first @ first).tocsr()
    graph.eliminate_zeros()
    return graph


def otsu_threshold(values: np.ndarray, bins: int = 100) -> float:
    """MAC's Otsu threshold over 100 bins (bin = value / step, as the authors compute it)."""
    lo, hi = float(values.min()), float(values.max())
    step = (hi - lo) / bins
    ids = np.minimum((values / step).astype(np.int64), bins - 1)
    counts = np.bincount(ids, minlength=bins)
    sums = np.bincount(ids, weights=values, minlength=bins)
    best, threshold = -1000.0, (hi - lo) / 2
    n1, fore, total = 0, 0.0, float(values.sum())
    for i in range(bins):
        n1 += counts[i]
        if n1 == 0:
            continue
        n2 = len(values) - n1
        if n2 == 0:
            break
        fore += sums[i]
        between = n1 * n2 * (fore / n1 - (total - fore) / n2) ** 2
        if between > best:
            best, threshold = between, i * (hi - lo) / bins
    return threshold


def clustering_factors(graph) -> tuple[np.ndarray, float, float]:
    """Each node's weighted clustering coefficient (sum over its triangles of the cube root of the three weights,
    over deg (deg - 1) / 2), their mean, and the graph-wide ratio."""
    degree = np.diff(graph.indptr)
    root = graph.power(1.0 / 3.0)
    triangles = 0.5 * np.asarray(root.multiply(root @ root).sum(axis=1)).ravel()
    pairs = degree * (degree - 1) / 2.0
    has = degree > 1
    factors = np.zeros(len(degree))
    factors[has] = triangles[has] / pairs[has]
    total = triangles[has].sum() / pairs[has].sum() if has.any() else 0.0
    return factors, float(factors.mean()), float(total)


def reduce_graph(graph, factors: np.ndarray, otsu: float, total: float):
    """The authors' reduction when the coefficients are high: keep the nodes whose coefficient exceeds f * max(otsu,
    total), f lowered from 10 in float32 steps of 0.05 until at least the 50th best node passes."""
    base = np.float32(max(otsu, total))
    fiftieth = np.float32(np.sort(factors)[::-1][49])
    f = np.float32(10.0)
    while f * base > fiftieth:
        f = np.float32(f - np.float32(0.05))
    keep = factors > f * base
    mask = keep[graph.nonzero()[0]] & keep[graph.nonzero()[1]]
    rows, cols = graph.nonzero()
    from scipy import sparse

    return sparse.csr_matrix((np.asarray(graph[rows[mask], cols[mask]]).ravel(), (rows[mask], cols[mask])),
                             shape=graph.shape)


def maximal_cliques(graph, min_size: int, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Every maximal clique of at least ``min_size`` nodes, by igraph, as (sizes (C,), members (sum sizes,)).

    igraph streams them to a file, read back into two integer arrays: a Python list of tuples takes ~100 bytes a
    member, and a graph of a few thousand matches can hold millions of cliques. More than ``limit`` is an error.
    """
    import tempfile
    from pathlib import Path

    import igraph

    upper = graph.tocoo()
    keep = upper.row < upper.col
    g = igraph.Graph(n=graph.shape[0], edges=np.c_[upper.row[keep], upper.col[keep]].tolist())
    with tempfile.TemporaryDirectory(prefix="regbench-mac-") as folder:
        path = Path(folder) / "cliques.txt"
        g.maximal_cliques(min=min_size, file=str(path))
        lines = 0
        with path.open("rb") as stream:  # count before loading: the file can be gigabytes
            while block := stream.read(1 << 24):
                lines += block.count(b"\n")
        if lines > limit:
            raise ValueError(f"MAC: {lines} maximal cliques exceed max_cliques={limit}; lower max_correspondences")
        text = np.fromfile(path, dtype=np.uint8)
    digit = (text >= ord("0")) & (text <= ord("9"))
    starts = np.flatnonzero(digit & ~np.r_[False, digit[:-1]])
    ends = np.flatnonzero(digit & ~np.r_[digit[1:], False]) + 1
    members = np.zeros(len(starts), dtype=np.int64)
    for k in range(int((ends - starts).max(initial=0))):  # read each number from its digits, most significant first
        has = ends - starts > k
        members[has] = members[has] * 10 + (text[starts[has] + k] - ord("0"))
    sizes = np.bincount(np.searchsorted(np.flatnonzero(text == ord("\n")), starts), minlength=lines)
    return sizes, members


def clique_weights(sizes: np.ndarray, members: np.ndarray, graph) -> np.ndarray:
    """Each clique's total edge weight (sum over its node pairs), (C,) float64, by size group and chunk."""
    nodes = np.unique(members)
    local = np.searchsorted(nodes, members)
    dense = graph[nodes][:, nodes].toarray()  # only the nodes in some clique
    weights = np.empty(len(sizes))
    offsets = np.r_[0, np.cumsum(sizes)]
    for size in np.unique(sizes):
        which = np.flatnonzero(sizes == size)
        for chunk in row_chunks(len(which), max(1, 4_000_000 // (size * size))):
            ids = which[chunk]
            idx = local[offsets[ids][:, None] + np.arange(size)]
            weights[ids] = 0.5 * dense[idx[:, :, None], idx[:, None, :]].sum(axis=(1, 2))
    return weights


def node_guided_selection(sizes: np.ndarray, members: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """For each node, the first clique (in igraph's order) of greatest total edge weight that contains it; the
    distinct winners in node order."""
    owner = np.repeat(np.arange(len(sizes)), sizes)
    # Per node: the highest weight, the earliest clique among equals (the authors update on a strict >).
    order = np.lexsort((owner, -weights[owner], members))
    first = np.ones(len(order), dtype=bool)
    first[1:] = members[order][1:] != members[order][:-1]
    winners = owner[order][first]  # one per node that is in any clique, in node order
    _, where = np.unique(winners, return_index=True)
    return winners[np.sort(where)]


def _hypotheses(sizes, members, selected, source, target) -> np.ndarray:
    """One unweighted SVD fit per selected clique, batched by size: (H, 4, 4) in ``selected`` order."""
    T = np.empty((len(selected), 4, 4))
    offsets = np.r_[0, np.cumsum(sizes)]
    for size in np.unique(sizes[selected]):
        slots = np.flatnonzero(sizes[selected] == size)
        idx = members[offsets[selected[slots]][:, None] + np.arange(size)]
        T[slots] = weighted_rigid_fit(source[idx], target[idx])
    return T


def _refine(T, score, source, target, threshold: float, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        d = residuals(T[None], source, target)[0]
        inliers = d < threshold
        now = float(((threshold - d) / threshold)[inliers].sum())
        if now < score or inliers.sum() < 3:
            break
        score = now
        T = weighted_rigid_fit(source[inliers], target[inliers], 1.0 / (1.0 + (d[inliers] / threshold) ** 2))
    return T


def mac(source: np.ndarray, target: np.ndarray, cfg: MacConfig) -> tuple[np.ndarray, dict]:
    """MAC on correspondences ``source[i] <-> target[i]`` ((N, 3) each): the transform and its facts."""
    source = np.asarray(source, dtype=np.float32)
    target = np.asarray(target, dtype=np.float32)
    if len(source) > cfg.max_correspondences:
        keep = np.sort(np.random.default_rng(cfg.seed).choice(len(source), cfg.max_correspondences, replace=False))
        source, target = source[keep], target[keep]
    n = len(source)
    graph = compatibility_graph(source, target, cfg.inlier_threshold, cfg.compatibility_cutoff)
    if graph.nnz == 0:
        raise ValueError("MAC: the compatibility graph has no edge (no two matches agree)")
    factors, mean, total = clustering_factors(graph)
    otsu = otsu_threshold(factors) if factors.max() != 0 else 0.0
    reduced = min(otsu, mean, total) > 3 and n > 50
    if reduced:
        graph = reduce_graph(graph, factors, otsu, total)
    sizes, members = maximal_cliques(graph, cfg.min_clique_size, cfg.max_cliques)
    if not len(sizes):
        raise ValueError(f"MAC: no maximal clique of {cfg.min_clique_size} or more matches")
    selected = node_guided_selection(sizes, members, clique_weights(sizes, members, graph))
    hypotheses = _hypotheses(sizes, members, selected, source, target)
    scores = score_hypotheses(hypotheses, source, target, cfg.inlier_threshold, "mae")
    best = int(np.argmax(scores))
    T = _refine(hypotheses[best], scores[best], source, target, cfg.inlier_threshold, cfg.refine_iterations)
    inliers = int((residuals(T[None], source, target)[0] < cfg.inlier_threshold).sum())
    info = {
        "graph_edges": int(graph.nnz // 2),
        "graph_reduced": bool(reduced),
        "cliques": len(sizes),
        "selected_cliques": len(selected),
        "best_clique_size": int(sizes[selected[best]]),
        "inliers": inliers,
    }
    return T, info


class FpfhMAC(Method):
    name = "fpfh-mac"
    libraries = ("open3d", "igraph", "scipy.sparse")
    description = "MAC (CVPR 2023): maximal cliques of the compatibility graph over the shared FPFH matches (global)."
    Config = MacConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        matches = fpfh_correspondences(source, target, self.config, self.threads)
        T, info = mac(matches.source, matches.target, self.config)
        return Estimate(T, {**matches.info, **info})
