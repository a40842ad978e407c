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
            number of maximal cliques, and the time, grow steeply with it: on a ``sim-10m`` pair, 0.5 k cliques
            from 1000 matches, 108 k from 4000 (3.5 s), 8.5 million from the front end's 8000 (290 s).
        max_cliques: more maximal cliques than this fail the pair. A bound on time, not memory: the cliques stream
            through node-guided selection in chunks (``guided_cliques``).
        refine_iterations: rounds of the final re-weighted refinement (0 scores the best clique's SVD alone, as
            the published KITTI numbers do: the authors' code evaluates before it refines).
    """

    inlier_threshold: float = 0.6
    compatibility_cutoff: float = 0.9
    min_clique_size: int = 4
    max_correspondences: int = 4000
    max_cliques: int = 20_000_000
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


def _clique_file(graph, min_size: int, folder: str):
    """igraph's maximal cliques of at least ``min_size`` nodes, streamed to a text file (one clique a line)."""
    from pathlib import Path

    import igraph

    upper = graph.tocoo()
    keep = upper.row < upper.col
    g = igraph.Graph(n=graph.shape[0], edges=np.c_[upper.row[keep], upper.col[keep]].tolist())
    path = Path(folder) / "cliques.txt"
    g.maximal_cliques(min=min_size, file=str(path))
    return path


def _parse(text: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whole lines of igraph's clique file (uint8 bytes, ending in a newline) as (sizes, members)."""
    digit = (text >= ord("0")) & (text <= ord("9"))
    starts = np.flatnonzero(digit & ~np.r_[False, digit[:-1]])
    ends = np.flatnonzero(digit & ~np.r_[digit[1:], False]) + 1
    members = np.zeros(len(starts), dtype=np.int64)
    for k in range(int((ends - starts).max(initial=0))):  # read each number from its digits, most significant first
        has = ends - starts > k
        members[has] = members[has] * 10 + (text[starts[has] + k] - ord("0"))
    newlines = np.flatnonzero(text == ord("\n"))
    sizes = np.bincount(np.searchsorted(newlines, starts), minlength=len(newlines))
    return sizes, members


def _chunks(path, limit: int, chunk_bytes: int):
    """The clique file as (sizes, members) chunks of whole lines, in igraph's order; more than ``limit`` cliques
    is an error (raised before any chunk: counting first reads the file once more, but never holds it)."""
    lines = 0
    with path.open("rb") as stream:
        while block := stream.read(1 << 24):
            lines += block.count(b"\n")
    if lines > limit:
        raise ValueError(f"MAC: {lines} maximal cliques exceed max_cliques={limit}; lower max_correspondences")
    with path.open("rb") as stream:
        rest = b""
        while block := stream.read(chunk_bytes):
            block = rest + block
            cut = block.rfind(b"\n") + 1
            rest = block[cut:]
            if cut:
                yield _parse(np.frombuffer(block[:cut], dtype=np.uint8))
        if rest.strip():
            yield _parse(np.frombuffer(rest + b"\n", dtype=np.uint8))


def maximal_cliques(graph, min_size: int, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Every maximal clique of at least ``min_size`` nodes, by igraph, as (sizes (C,), members (sum sizes,)).
    More than ``limit`` is an error. (``guided_cliques`` keeps only the selected ones, for large graphs.)"""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="regbench-mac-") as folder:
        parts = list(_chunks(_clique_file(graph, min_size, folder), limit, 1 << 26))
    if not parts:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _dense_weights(graph) -> tuple[np.ndarray, np.ndarray]:
    """The edge weights among the nodes that have an edge, dense, and each node's row in it (-1: no edge)."""
    nodes = np.flatnonzero(graph.getnnz(axis=1))
    local = np.full(graph.shape[0], -1, dtype=np.int64)
    local[nodes] = np.arange(len(nodes))
    return graph[nodes][:, nodes].toarray(), local


def clique_weights(sizes: np.ndarray, members: np.ndarray, graph, dense=None) -> np.ndarray:
    """Each clique's total edge weight (sum over its node pairs), (C,) float64, by size group and chunk."""
    dense, local = dense if dense is not None else _dense_weights(graph)
    local = local[members]
    weights = np.empty(len(sizes))
    offsets = np.r_[0, np.cumsum(sizes)]
    for size in np.unique(sizes):
        which = np.flatnonzero(sizes == size)
        for chunk in row_chunks(len(which), max(1, 4_000_000 // (size * size))):
            ids = which[chunk]
            idx = local[offsets[ids][:, None] + np.arange(size)]
            weights[ids] = 0.5 * dense[idx[:, :, None], idx[:, None, :]].sum(axis=(1, 2))
    return weights


def _node_bests(sizes: np.ndarray, members: np.ndarray, weights: np.ndarray, first_id: int = 0):
    """For each node in some clique: (node, the id of its clique of greatest weight, the earliest among equals,
    that weight), in node order; clique ids count from ``first_id``."""
    owner = np.repeat(np.arange(len(sizes)), sizes)
    # Per node: the highest weight, the earliest clique among equals (the authors update on a strict >).
    order = np.lexsort((owner, -weights[owner], members))
    first = np.ones(len(order), dtype=bool)
    first[1:] = members[order][1:] != members[order][:-1]
    best = owner[order][first]
    return members[order][first], best + first_id, weights[best]


def _in_node_order(winners: np.ndarray) -> np.ndarray:
    """The distinct winners (one per node, in node order), each where it first appears."""
    _, where = np.unique(winners, return_index=True)
    return winners[np.sort(where)]


def node_guided_selection(sizes: np.ndarray, members: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """For each node, the first clique (in igraph's order) of greatest total edge weight that contains it; the
    distinct winners in node order."""
    return _in_node_order(_node_bests(sizes, members, weights)[1])


def guided_cliques(graph, min_size: int, limit: int, chunk_bytes: int = 1 << 26):
    """Maximal cliques and node-guided selection in one pass over igraph's clique file, holding one chunk of
    cliques at a time: the selected cliques as (sizes, members), in ``node_guided_selection``'s order, and the
    number of maximal cliques. The same selection as the three steps over the whole list, in bounded memory (a
    ``sim-10m`` pair's 8000 matches have 8.5 million maximal cliques, a 1.3 GB list)."""
    import tempfile

    n = graph.shape[0]
    dense = _dense_weights(graph)
    best_w = np.full(n, -np.inf)
    best_id = np.full(n, -1, dtype=np.int64)
    kept: dict[int, np.ndarray] = {}  # clique id -> members, for the cliques that lead some node
    count = 0
    with tempfile.TemporaryDirectory(prefix="regbench-mac-") as folder:
        for sizes, members in _chunks(_clique_file(graph, min_size, folder), limit, chunk_bytes):
            weights = clique_weights(sizes, members, graph, dense)
            nodes, ids, w = _node_bests(sizes, members, weights, count)
            better = w > best_w[nodes]  # strict: an earlier chunk's clique wins a tie, as it comes first
            best_w[nodes[better]], best_id[nodes[better]] = w[better], ids[better]
            offsets = np.r_[0, np.cumsum(sizes)]
            for k in np.unique(ids[better]):
                local = k - count
                kept[int(k)] = members[offsets[local]:offsets[local + 1]]
            count += len(sizes)
            leading = set(best_id[best_id >= 0].tolist())
            kept = {k: v for k, v in kept.items() if k in leading}
    selected = _in_node_order(best_id[best_id >= 0])
    chosen = [kept[int(k)] for k in selected]
    sizes = np.array([len(c) for c in chosen], dtype=np.int64)
    members = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
    return sizes, members, count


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
    sizes, members, cliques = guided_cliques(graph, cfg.min_clique_size, cfg.max_cliques)
    if not len(sizes):
        raise ValueError(f"MAC: no maximal clique of {cfg.min_clique_size} or more matches")
    selected = np.arange(len(sizes))
    hypotheses = _hypotheses(sizes, members, selected, source, target)
    scores = score_hypotheses(hypotheses, source, target, cfg.inlier_threshold, "mae")
    best = int(np.argmax(scores))
    T = _refine(hypotheses[best], scores[best], source, target, cfg.inlier_threshold, cfg.refine_iterations)
    inliers = int((residuals(T[None], source, target)[0] < cfg.inlier_threshold).sum())
    info = {
        "graph_edges": int(graph.nnz // 2),
        "graph_reduced": bool(reduced),
        "cliques": cliques,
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
