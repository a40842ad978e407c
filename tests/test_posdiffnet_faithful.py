"""PosDiffNet against the released network: the `reference` layout, the released f_BND, kNN without the node
itself, fixed loss weights, random training patch pairs, the geometric (GeoTransformer) ablation pieces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

from regbench.methods.nn.geometric import GeometricStructureEmbedding  # noqa: E402
from regbench.methods.nn.graph import knn_graph  # noqa: E402
from regbench.methods.nn.losses import BalancedLoss  # noqa: E402
from regbench.methods.posdiffnet import graph_learners  # noqa: E402
from regbench.methods.posdiffnet.checkpoint import arch_differences, checkpoint_dict  # noqa: E402
from regbench.methods.posdiffnet.config import MINI, PAPER, PRESETS, REFERENCE, PosDiffNetConfig  # noqa: E402

from .test_posdiffnet_model import TINY, build, pair_batch, tiny_config  # noqa: E402

# reference's layout at test widths (the released widths are 110 M parameters)
TINY_REFERENCE = {**TINY, "preset": "reference", "num_stages": "4", "voxel_size": "0.5", "patch_radius": "6.0",
                  "max_points": "800", "patch_points": "12"}


def test_presets_are_configurations_derived_from_the_paper_one() -> None:
    assert set(PRESETS) == {"paper", "reference", "mini"}
    assert all(isinstance(p, PosDiffNetConfig) for p in PRESETS.values())
    assert PosDiffNetConfig(preset="reference") == REFERENCE and PosDiffNetConfig() == MINI
    assert dataclasses.replace(PAPER, preset="reference", use_windows=False).use_windows is False
    # the released values (released config: num_points 1024, matching radii 0.1 m, LGR top-1, windows absent)
    assert (REFERENCE.max_points, REFERENCE.point_topk, REFERENCE.overlap_radius, REFERENCE.point_pos_radius) == \
        (1024, 1, 0.1, 0.1)
    assert not REFERENCE.use_windows and REFERENCE.graph_learner == "dgcnn" and not REFERENCE.knn_self
    assert (REFERENCE.diffusion_width, REFERENCE.transformer_width, REFERENCE.loss_balance) == \
        ("backbone", 128, "fixed")
    assert PAPER.max_points == 1024  # the paper's (and the released code's) 1024 points, not GeoTransformer's 30000


def test_knn_without_the_node_itself() -> None:
    pts = torch.randn(40, 3)
    with_self, without = knn_graph(pts, 6), knn_graph(pts, 6, include_self=False)
    assert without.shape == (40, 6)
    assert (with_self[:, 0] == torch.arange(40)).all() and not (without == torch.arange(40)[:, None]).any()
    brute = torch.cdist(pts, pts).fill_diagonal_(float("inf")).topk(6, largest=False).indices
    assert torch.equal(without, brute)
    # duplicated positions: the node is removed by index, its twin stays
    twin = knn_graph(torch.zeros(3, 3), 2, include_self=False)
    assert all(i not in row for i, row in enumerate(twin.tolist()))


def test_released_fbnd_is_one_edgeconv_hop_with_a_non_negative_output() -> None:
    torch.manual_seed(0)
    s, n, k = 6, 25, 5
    learner = graph_learners.DGCNNLearner(s).train()
    z = torch.randn(n, s)
    graph = knn_graph(z[:, s // 2:], k, include_self=False)
    out = learner(z, graph, z[:, s // 2:])
    assert out.shape == (n, s) and (out >= 0).all()
    # explicit: e_ij = [z_j, z_i]; x1 = max_j ReLU(BN(W1 e)), x0 = max_j e, out = ReLU(BN(W2 [x0, x1]))
    edges = torch.cat([z[graph], z[:, None].expand(n, k, s)], dim=2)
    h = edges @ learner.first.weight.t()
    h = (h - h.reshape(-1, s).mean(0)) / torch.sqrt(h.reshape(-1, s).var(0, unbiased=False) + 1e-5)
    x1 = torch.relu(h).max(dim=1).values
    y = torch.cat([edges.max(dim=1).values, x1], dim=1) @ learner.second.weight.t()
    y = (y - y.mean(0)) / torch.sqrt(y.var(0, unbiased=False) + 1e-5)
    assert torch.allclose(out, torch.relu(y), atol=1e-5)
    assert sum(p.numel() for p in graph_learners.DGCNNLearner(512).parameters() if p.dim() == 2) == \
        1024 * 512 + 1536 * 512  # the paper's EdgeConv [1024, 512] and [1536, 512] at s = 2d = 512


def test_reference_layout_trains_every_parameter_and_keeps_the_loss_weights_fixed() -> None:
    config = tiny_config(**TINY_REFERENCE)
    model = build(config)
    assert model.patch_proj is None and model.windows is None
    assert model.patch_diffusion.dim == model.backbone.coarse_dim  # diffusion on the backbone features
    assert model.transformer.in_proj.out_features == 128 and model.transformer.out_proj.out_features == 16
    terms = model.losses(pair_batch(config))
    assert set(terms) == {"patch", "point", "loss"}
    assert torch.allclose(terms["loss"], terms["patch"] + terms["point"])  # fixed weights: a plain sum
    terms["loss"].backward()
    fixed = [n for n, p in model.named_parameters() if not p.requires_grad]
    assert fixed == ["balance.weights.patch", "balance.weights.point"]
    dead = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.abs().sum())]
    assert not dead, dead


def test_identity_position_dynamics_scale_the_embedding() -> None:
    """dE/dt = E with Euler step 1 over [0, 2]: E(2) = 4 E(0) exactly (the released transformer ODE)."""
    config = tiny_config(**TINY_REFERENCE)
    model = build(config).eval()
    fu, eu, fv, ev = (torch.randn(7, model.diffusion_dim) for _ in range(4))
    with torch.no_grad():
        _, eu2, _, _ = model.transformer(fu, eu, fv, ev)
        assert torch.allclose(eu2, 4 * model.transformer.in_proj_pos(eu), atol=1e-5)


def test_random_training_patch_pairs_are_drawn_among_the_overlapping() -> None:
    config = tiny_config(train_patch_sampling="random", train_patch_pairs="5")
    model = build(config)
    overlap = torch.zeros(10, 12)
    overlap[torch.arange(10), torch.arange(10)] = torch.linspace(0.05, 0.9, 10)
    torch.manual_seed(3)
    rows, cols = model._training_pairs(overlap)
    assert rows.numel() == 5 and (overlap[rows, cols] > 0.1).all()
    torch.manual_seed(3)
    assert torch.equal(model._training_pairs(overlap)[0], rows)  # seeded: the trainer re-seeds per step


def test_balanced_loss_learnable_or_fixed() -> None:
    terms = {"a": torch.tensor(2.0), "b": torch.tensor(3.0)}
    assert BalancedLoss(("a", "b"), learnable=False)(terms).item() == pytest.approx(5.0)
    assert all(p.requires_grad for p in BalancedLoss(("a", "b")).parameters())


def test_geometric_embedding_is_invariant_to_rigid_motions() -> None:
    torch.manual_seed(0)
    emb = GeometricStructureEmbedding(16)
    pts = torch.randn(12, 3, dtype=torch.float64) * 5
    emb = emb.double()
    a, b = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64))[0], torch.randn(3, dtype=torch.float64)
    if torch.det(a) < 0:
        a = -a
    r1, r2 = emb(pts), emb(pts @ a.t() + b)
    assert r1.shape == (12, 12, 16) and torch.allclose(r1, r2, atol=1e-8)


def test_older_checkpoints_fit_without_the_newer_fields() -> None:
    model = build(tiny_config())
    data = checkpoint_dict(model, model.config)
    for field in ("knn_self", "diffusion_width", "transformer_width", "position_norm", "position_dynamics",
                  "position_embedding", "transformer_kind"):
        del data["arch"][field]
    assert arch_differences(data, model.config) == []
    assert arch_differences(data, tiny_config(knn_self="false")) != []


def test_random_sampling_keeps_training_deterministic() -> None:
    config = tiny_config(train_patch_sampling="random", train_patch_pairs="4")
    losses = []
    for _ in range(2):
        model = build(config)
        torch.manual_seed(11)
        losses.append(model.losses(pair_batch(config))["point"].item())
    assert losses[0] == losses[1] and np.isfinite(losses[0])


@pytest.mark.parametrize("include_self", [True, False])
def test_kdtree_knn_equals_the_dense_search_on_coordinate_embeddings(include_self: bool) -> None:
    """From 256 nodes a positional half [x, y, z, 0, ...] goes to the KD-tree: the same neighbour sets."""
    from regbench.methods.nn import graph

    torch.manual_seed(2)
    x = torch.cat([torch.randn(700, 3, dtype=torch.float64) * 10, torch.zeros(700, 13, dtype=torch.float64)], 1)
    x[5] = x[6]  # a duplicated node: removed by index, its twin kept
    kd = knn_graph(x, 8, include_self)
    dense = torch.cdist(x, x)
    if not include_self:
        dense.fill_diagonal_(float("inf"))
    ref = dense.topk(8, largest=False).indices
    rows = torch.ones(700, dtype=torch.bool)
    rows[[5, 6]] = False  # the twins' own rows: distance 0 twice, either order
    assert kd.shape == (700, 8) and torch.equal(kd.sort(1).values[rows], ref.sort(1).values[rows])
    assert (5 in kd[6].tolist()) and (6 in kd[5].tolist())
    if not include_self:
        assert not (kd == torch.arange(700)[:, None]).any()
    assert graph.KDTREE_MIN_NODES <= 700


@pytest.mark.parametrize("n,k", [(3000, 10), (1231, 15), (505, 10), (64, 5)])
def test_smallest_k_returns_topks_neighbours(n: int, k: int) -> None:
    """The grouped selection of the dense kNN (a learnt positional half: all channels in use) gives topk's
    neighbours in topk's order; where distances tie exactly (duplicated nodes, a lattice) the same distances."""
    from regbench.methods.nn import graph

    torch.manual_seed(n)
    x = torch.cat([torch.randn(n, 3) * 5, torch.randn(n, 29) * 0.3], 1)
    d = torch.cdist(x, x)
    ref = d.topk(k, dim=1, largest=False)
    new = graph.smallest_k(d, k)
    assert new.shape == (n, k) and torch.equal(new, ref.indices)
    # ties: a lattice (many equal distances) plus a node repeated; the k smallest distances stay topk's
    lattice = torch.stack(torch.meshgrid(*[torch.arange(float(m)) for m in (8, 8, 6)], indexing="ij"), -1)
    lattice = torch.cat([lattice.reshape(-1, 3), lattice.reshape(-1, 3)[:20]])
    d = torch.cdist(lattice, lattice)
    new, ref = graph.smallest_k(d, k), d.topk(k, dim=1, largest=False)
    assert torch.equal(d.gather(1, new), ref.values) and (new.sort(1).values.diff(dim=1) > 0).all()
    # the same through knn_graph, with and without the node itself, against a float64 brute force
    for include_self in (True, False):
        x = torch.cat([torch.randn(n, 3) * 5, torch.randn(n, 29) * 0.3], 1)
        d = torch.cdist(x.double(), x.double())
        if not include_self:
            d.fill_diagonal_(float("inf"))
        brute = d.argsort(dim=1)[:, :min(k, n - (not include_self))]
        assert torch.equal(knn_graph(x, k, include_self).sort(1).values, brute.sort(1).values)


def test_smallest_k_falls_back_to_topk_on_nan() -> None:
    from regbench.methods.nn import graph

    d = torch.rand(50, 400)
    d[3, 17] = float("nan")
    assert torch.equal(graph.smallest_k(d, 6), d.topk(6, dim=1, largest=False).indices)


@pytest.mark.parametrize("name", ["edgeconv", "dgcnn", "pointpn"])
def test_graph_learners_compute_the_same_without_autograd(name: str) -> None:
    """Under no_grad the learners take amax / index_select / max-then-activation: bit for bit the values of the
    autograd path (which keeps max(dim).values and indexing, so that training gradients are unchanged)."""
    torch.manual_seed(4)
    learner = graph_learners.make_learner(name, 24, 32).eval()
    z = torch.randn(600, 24)
    z[10] = z[11]  # equal rows: ties in the max
    g = knn_graph(z[:, 12:], 9)
    with torch.no_grad():
        fast = learner(z, g, z[:, 12:])
    slow = learner(z.requires_grad_(), g, z[:, 12:])
    assert torch.equal(fast, slow.detach())
    slow.sum().backward()
    assert z.grad is not None and torch.isfinite(z.grad).all()


def test_distance_keys_are_cdists_product_before_its_square_root() -> None:
    """The dense kNN ranks the matrix product inside torch.cdist (before clamp and sqrt): it must be that
    product bit for bit, or the graphs would move at near-ties. Fails if torch computes cdist otherwise."""
    from regbench.methods.nn import graph

    torch.manual_seed(5)
    for n, c in ((3000, 32), (505, 64), (40, 7), (20, 3)):
        x = torch.cat([torch.randn(n, 3) * 5, torch.randn(n, c - 3) * 0.3], 1)[:, :c]
        keys = graph._distance_keys(x[:, :])
        for a, b in ((0, min(n, graph.CHUNK)), (min(n, graph.CHUNK) // 2, n)):
            want = torch.cdist(x[a:b], x)
            got = keys(a, b)
            assert torch.equal(got if n <= 25 else got.clamp_min(0).sqrt(), want)


@pytest.mark.parametrize("include_self", [True, False])
def test_edgeconv_at_some_rows_equals_the_whole_derivative(include_self: bool) -> None:
    """The last Euler evaluation of an inference is made only at the points the matching reads: there the
    derivative must be the whole one, bit for bit (the graph of those rows and of their neighbours)."""
    torch.manual_seed(6)
    learner = graph_learners.make_learner("edgeconv", 24, 32).eval()
    z = torch.cat([torch.randn(700, 12), torch.randn(700, 3) * 4, torch.randn(700, 9) * 0.3], 1)
    positions = z[:, 12:]
    rows = torch.randperm(700)[:150].sort().values
    with torch.no_grad():
        whole = learner(z, knn_graph(positions, 9, include_self), positions)
        part = learner.forward_rows(z, lambda index: knn_graph(positions, 9, include_self, index), rows)
        assert torch.equal(knn_graph(positions, 9, include_self, rows), knn_graph(positions, 9, include_self)[rows])
    assert torch.equal(part[rows], whole[rows])
    others = torch.ones(700, dtype=torch.bool)
    others[rows] = False
    assert part[others].isnan().all()


def test_inference_diffuses_only_the_points_it_matches_with_the_same_result() -> None:
    """forward() runs the point diffusion after the patch matching, restricted to the matched patches' points:
    the transform and every fact are those of the whole diffusion."""
    from regbench.methods.posdiffnet import beltrami as beltrami_mod

    config = tiny_config()
    model, batch = build(config).eval(), pair_batch(config)
    with torch.inference_mode():
        T, info = model(batch)
        calls = []
        real = beltrami_mod.BeltramiDiffusion.forward
        try:  # the same forward with the restriction switched off
            def whole(self, f, p, rows=None):
                calls.append(rows)
                return real(self, f, p)

            beltrami_mod.BeltramiDiffusion.forward = whole
            T_whole, info_whole = model(batch)
        finally:
            beltrami_mod.BeltramiDiffusion.forward = real
    assert any(r is not None for r in calls) and config.ode_method == "euler"
    assert torch.equal(T, T_whole) and info == info_whole
