"""PosDiffNet, module by module: shapes, the equations they implement, and the defects a faithful model avoids."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

from regbench import config as config_mod  # noqa: E402
from regbench import se3  # noqa: E402
from regbench.methods.nn import lgr as registration  # noqa: E402
from regbench.methods.nn import matching  # noqa: E402
from regbench.methods.nn import pyramid as preprocess  # noqa: E402
from regbench.methods.nn.graph import knn_graph  # noqa: E402
from regbench.methods.nn.kpconv import KPConv  # noqa: E402
from regbench.methods.nn.losses import circle_loss, sinkhorn_nll  # noqa: E402
from regbench.methods.nn.supervision import group_overlap, membership  # noqa: E402
from regbench.methods.posdiffnet import beltrami as beltrami_mod  # noqa: E402
from regbench.methods.posdiffnet import graph_learners  # noqa: E402
from regbench.methods.posdiffnet.config import PosDiffNetConfig  # noqa: E402
from regbench.methods.posdiffnet.ode import ODESettings, integrate  # noqa: E402
from regbench.methods.posdiffnet.transformer import FeaturePositionTransformer  # noqa: E402
from regbench.methods.posdiffnet.window import WindowEncoder  # noqa: E402

from .conftest import structured_scene  # noqa: E402


def cfg(**overrides) -> PosDiffNetConfig:
    return config_mod.build(PosDiffNetConfig, {k: str(v) for k, v in overrides.items()})


def random_T(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return se3.make_T(Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix(),
                      rng.normal(0, 5 * scale, 3))


@pytest.fixture(scope="module")
def pyramid() -> preprocess.Pyramid:
    points = structured_scene(np.random.default_rng(1), 2000)
    return preprocess.build_pyramid(points, preprocess.PyramidParams.from_config(cfg()))


# ---------------------------------------------------------------- preprocessing


def test_voxel_downsample_gives_centroids_in_key_order() -> None:
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.2, 0.1, 0.1], [-0.4, 0, 0]])
    centroids, inverse = preprocess.voxel_downsample(pts, 1.0)
    np.testing.assert_allclose(centroids, [[-0.4, 0, 0], [0.2, 0.2, 0.2], [1.2, 0.1, 0.1]])
    np.testing.assert_array_equal(inverse, [1, 1, 2, 0])


def test_pyramid_levels_and_neighbour_tables(pyramid: preprocess.Pyramid) -> None:
    c = cfg()
    sizes = [len(p) for p in pyramid.points]
    assert len(sizes) == c.num_stages and all(a > b for a, b in zip(sizes, sizes[1:]))
    for s, (pts, nb) in enumerate(zip(pyramid.points, pyramid.neighbors)):
        assert nb.shape == (len(pts), c.max_neighbors) and nb.min() >= 0 and nb.max() <= len(pts)
        assert (nb[:, 0] == np.arange(len(pts))).all()  # itself first
        real = nb < len(pts)
        d = np.linalg.norm(np.r_[pts, [[0, 0, 0]]][nb] - pts[:, None], axis=-1)
        assert (d[real] <= c.kpconv_radius * c.voxel_size * 2**s + 1e-4).all()
    for s, (sub, up) in enumerate(zip(pyramid.subsampling, pyramid.upsampling)):
        assert sub.shape == (sizes[s + 1], c.max_neighbors) and sub.max() <= sizes[s]
        assert up.shape == (sizes[s], 1) and up.max() < sizes[s + 1]
    fine = pyramid.points[c.fine_stage - 1]
    assert pyramid.patch_points.shape == (sizes[-1], c.patch_points)
    real = pyramid.patch_points < len(fine)
    gap = np.linalg.norm(np.r_[fine, [[0, 0, 0]]][pyramid.patch_points] - pyramid.patches[:, None], axis=-1)
    assert real[:, 0].all() and (gap[real] < c.patch_radius).all()
    assert pyramid.window_of_patch.shape == (sizes[-1],) and pyramid.window_of_patch.max() == len(pyramid.windows) - 1
    window_key = np.floor(pyramid.windows[pyramid.window_of_patch] / c.window_voxel)
    inside = np.floor(pyramid.patches / c.window_voxel) == window_key
    assert inside.mean() > 0.95  # the centroid of a window's patch centres lies in its voxel (up to rounding)


def test_point_budget_is_a_deterministic_stride_and_the_cache_reuses_scans() -> None:
    pts = structured_scene(np.random.default_rng(2), 3000)
    params = preprocess.PyramidParams.from_config(cfg(max_points=500))
    cache = preprocess.PyramidCache(size=2)
    a = cache.get(pts, params)
    assert len(a.points[0]) == 500 and a.subsampled and a.input_points > 500
    b = cache.get(pts.copy(), params)
    assert b is a and cache.hits == 1
    fresh = preprocess.build_pyramid(pts, params)
    np.testing.assert_array_equal(fresh.points[0], a.points[0])
    kept = preprocess.budget_subsample(np.arange(30.0).reshape(10, 3), 4)
    np.testing.assert_array_equal(kept[:, 0], [0, 9, 18, 27])  # first and last row, evenly between


def test_ground_truth_overlaps_follow_the_transform(pyramid: preprocess.Pyramid) -> None:
    fine = pyramid.points[1]
    groups = membership(pyramid.patch_points, len(fine))
    same = group_overlap(fine, groups, fine, groups, np.eye(4), 0.1)
    assert same.shape == (len(pyramid.patches),) * 2
    assert np.allclose(np.diag(same)[np.asarray(groups.sum(1)).ravel() > 0], 1.0)
    far = group_overlap(fine, groups, fine, groups, se3.make_T(t=[1000, 0, 0]), 0.1)
    assert far.max() == 0


def test_ground_truth_overlaps_and_point_positives_use_source_to_target(pyramid: preprocess.Pyramid) -> None:
    """target = T @ source: the ground truth moves the source by T (the identity above cannot tell T from its
    inverse)."""
    from regbench.methods.nn.losses import point_ground_truth

    T = se3.make_T(se3.rot_z(0.5), [6.0, -4.0, 1.0])
    fine = pyramid.points[1]
    groups = membership(pyramid.patch_points, len(fine))
    moved = se3.apply(T, fine)
    real = np.asarray(groups.sum(1)).ravel() > 0
    right = group_overlap(fine, groups, moved, groups, T, 0.1)
    wrong = group_overlap(fine, groups, moved, groups, se3.inv(T), 0.1)
    assert np.allclose(np.diag(right)[real], 1.0) and np.diag(wrong)[real].mean() < 0.5
    src = torch.as_tensor(fine[None, :40], dtype=torch.float32)
    perm = torch.randperm(40, generator=torch.Generator().manual_seed(0))
    tgt = torch.as_tensor(moved[None, :40], dtype=torch.float32)[:, perm]
    mask = torch.ones(1, 40, dtype=torch.bool)
    expected = torch.zeros(1, 40, 40, dtype=torch.bool)
    expected[0, perm, torch.arange(40)] = True  # source point perm[j] became target point j
    T_t = torch.as_tensor(T, dtype=torch.float32)
    assert torch.equal(point_ground_truth(src, tgt, mask, mask, T_t, 0.05), expected)
    assert not point_ground_truth(src, tgt, mask, mask, torch.linalg.inv(T_t), 0.05).any()


# ---------------------------------------------------------------- graphs, backbone, windows


def test_knn_graph_matches_brute_force_and_chunks() -> None:
    from regbench.methods.nn import graph

    x = torch.randn(300, 5)
    brute = torch.cdist(x, x).argsort(dim=1)[:, :7]
    old, graph.CHUNK = graph.CHUNK, 64
    try:
        idx = knn_graph(x, 7)
    finally:
        graph.CHUNK = old
    assert torch.equal(idx, brute) and (idx[:, 0] == torch.arange(300)).all()
    with pytest.raises(ValueError, match="positions"):
        knn_graph(torch.randn(5), 3)


def test_kpconv_shapes_and_padding() -> None:
    conv = KPConv(4, 6, num_kernel=15, radius=1.0, sigma=0.5)
    q, s = torch.randn(10, 3), torch.randn(20, 3)
    nb = torch.randint(0, 21, (10, 8))
    out = conv(q, s, torch.randn(20, 4), nb)
    assert out.shape == (10, 6) and torch.isfinite(out).all()
    assert conv(q, s, torch.randn(20, 4), torch.full((10, 8), 20)).abs().max() == 0  # only shadow neighbours
    with pytest.raises(ValueError, match="features"):
        conv(q, s, torch.randn(19, 4), nb)


def test_backbone_and_window_encoder_shapes(pyramid: preprocess.Pyramid) -> None:
    from regbench.methods.nn.batch import CloudTensors
    from regbench.methods.nn.kpconv import KPConvFPN

    c = cfg(init_dim=8, fine_dim=16, patch_dim=16, window_width=8)
    cloud = CloudTensors.from_pyramid(pyramid)
    coarse, fine = KPConvFPN(c)(cloud)
    assert coarse.shape == (len(pyramid.patches), 8 * 2**c.num_stages)
    assert fine.shape == (len(pyramid.points[c.fine_stage - 1]), 16)
    windows = WindowEncoder(16, 8, 20, 4, c.window_voxel)
    ws, wt = windows(cloud, cloud, torch.randn(len(pyramid.patches), 16), torch.randn(len(pyramid.patches), 16))
    assert ws.shape == wt.shape == (len(pyramid.windows), 64)


@pytest.mark.parametrize("name", ["edgeconv", "gat", "attnknn", "pointpn"])
def test_graph_learners_map_the_state_to_its_derivative(name: str) -> None:
    learner = graph_learners.make_learner(name, 12, 16)
    z = torch.randn(40, 12)
    out = learner(z, knn_graph(z[:, 6:], 5), z[:, 6:])
    assert out.shape == (40, 12) and torch.isfinite(out).all()


def test_edge_linear_equals_the_explicit_edge_concatenation() -> None:
    lin = torch.nn.Linear(2 * 6 + 3, 5)
    x, extra = torch.randn(30, 6), torch.randn(30, 3)
    g = knn_graph(x, 4)
    explicit = lin(torch.cat([x[g] - x[:, None], x[:, None].expand(-1, 4, -1), extra[:, None].expand(-1, 4, -1)], -1))
    torch.testing.assert_close(graph_learners.edge_linear(lin, x, g, extra), explicit, rtol=1e-5, atol=1e-5)


def test_paper_edgeconv_dimensions() -> None:
    """The paper's EdgeConv [1024, 512] and [1536, 512]: the released f_BND (``dgcnn``, the paper preset's) reads
    1536 = 2s + s (max-pooled edge features beside the first layer's output); ours (``edgeconv``, mini) reads it as
    2h + s; both have these weight shapes at s = 2d = 512, h = 512."""
    paper = cfg(preset="paper")
    assert paper.graph_learner == "dgcnn"
    for name in ("dgcnn", "edgeconv"):
        learner = graph_learners.make_learner(name, 2 * paper.patch_dim, paper.edge_hidden)
        assert learner.first.weight.shape == (512, 1024) and learner.second.weight.shape == (512, 1536)
    assert (paper.knn_k, paper.heads, paper.transformer_hidden // paper.heads) == (15, 4, 128)


# ---------------------------------------------------------------- the ODEs


@pytest.mark.parametrize("method,tol", [("dopri5", 1e-5), ("rk4", 1e-5), ("euler", 0.2)])
def test_ode_wrapper_solves_a_linear_system(method: str, tol: float) -> None:
    from scipy.linalg import expm

    A = torch.tensor([[-0.5, 2.0, 0.0], [-2.0, -0.5, 0.0], [0.0, 0.0, 0.3]], dtype=torch.float64)
    x0 = torch.tensor([[1.0, 0.0, 2.0], [0.5, -1.0, 1.0]], dtype=torch.float64)
    settings = ODESettings(method, step=0.01, rtol=1e-9, atol=1e-10, max_steps=10_000)
    (x1,) = integrate(lambda t, s: (s[0] @ A.t(),), (x0,), 1.5, settings)
    exact = x0 @ torch.as_tensor(expm(1.5 * A.numpy())).t()
    assert (x1 - exact).abs().max() < tol


def test_ode_wrapper_reports_an_exhausted_adaptive_solver() -> None:
    stiff = ODESettings("dopri5", rtol=1e-12, atol=1e-12, max_steps=3)
    with pytest.raises(RuntimeError, match="gave up after 3 steps"):
        integrate(lambda t, s: (-50 * s[0],), (torch.ones(4, dtype=torch.float64),), 1.0, stiff)


def test_beltrami_rewires_on_the_position_half_at_every_evaluation(monkeypatch) -> None:
    c = cfg(patch_dim=8, edge_hidden=16, knn_k=4, ode_method="euler", ode_step=0.25)
    diffusion = beltrami_mod.BeltramiDiffusion(8, c)
    seen: list[torch.Tensor] = []
    real_knn = beltrami_mod.knn_graph
    monkeypatch.setattr(beltrami_mod, "knn_graph",
                        lambda pos, k, include_self=True: seen.append(pos.detach().clone()) or real_knn(pos, k, include_self))
    points = torch.randn(30, 3) * 5
    f, e = diffusion(torch.randn(30, 8), points)
    assert f.shape == e.shape == (30, 8)
    assert diffusion.func.evaluations == diffusion.func.graph_builds == len(seen) == 4  # [0, 1] in steps of 0.25
    torch.testing.assert_close(seen[0], beltrami_mod.seed_positions(points, 8, c.position_scale))
    assert all(s.shape == (30, 8) for s in seen) and not torch.equal(seen[0], seen[-1])  # the positions moved
    assert not torch.equal(e, seen[0])


def test_feature_rewiring_seeds_positions_from_features() -> None:
    diffusion = beltrami_mod.BeltramiDiffusion(8, cfg(patch_dim=8, rewiring="feature"))
    h, points = torch.randn(10, 8), torch.randn(10, 3)
    i0 = diffusion.initial_positions(h, points)
    torch.testing.assert_close(i0, diffusion.scale * diffusion.position_encoder(h))
    assert beltrami_mod.BeltramiDiffusion(8, cfg(patch_dim=8)).position_encoder is None


# ---------------------------------------------------------------- the transformer


@pytest.mark.parametrize("ode", [True, False])
def test_cross_attention_makes_the_clouds_interact(ode: bool) -> None:
    torch.manual_seed(0)
    tr = FeaturePositionTransformer(16, cfg(patch_dim=16, transformer_hidden=16, ffn_hidden=32, transformer_ode=ode))
    fu, eu, fv, ev = torch.randn(12, 16), torch.randn(12, 16), torch.randn(9, 16), torch.randn(9, 16)
    out = tr(fu, eu, fv, ev)
    assert [o.shape for o in out] == [(12, 16), (12, 16), (9, 16), (9, 16)]
    moved_v = tr(fu, eu, fv + torch.randn(9, 16), ev)[0]
    moved_ev = tr(fu, eu, fv, ev + torch.randn(9, 16))[0]
    assert (moved_v - out[0]).abs().max() > 1e-3  # U's features depend on V's features ...
    assert (moved_ev - out[0]).abs().max() > 1e-3  # ... and on V's positions (the cross position term)
    torch.testing.assert_close(tr(fu, eu, fv, ev)[0], out[0])  # deterministic


def test_attention_position_terms_follow_the_paper() -> None:
    """softmax(q k^T / sqrt(dh) + p_q p_k^T / sqrt(dh)) v for one head, against a direct evaluation."""
    from regbench.methods.posdiffnet.transformer import FPAttention

    att = FPAttention(8, 4, heads=1)
    q, k, pq, pk = torch.randn(5, 8), torch.randn(7, 8), torch.randn(5, 8), torch.randn(7, 8)
    logits = (att.q(q) @ att.k(k).t() + att.pos_q(pq) @ att.pos_k(pk).t()) / 2.0
    torch.testing.assert_close(att(q, k, pq, pk), att.out(torch.softmax(logits, -1) @ att.v(k)))


# ---------------------------------------------------------------- matching


def test_dual_normalised_scores_follow_the_paper() -> None:
    fa, fb = torch.randn(6, 4), torch.randn(5, 4)
    a, b = torch.nn.functional.normalize(fa, dim=1), torch.nn.functional.normalize(fb, dim=1)
    d2 = torch.cdist(a, b) ** 2
    expected = torch.exp(-2 * d2) / (torch.exp(-d2).sum(1, keepdim=True) * torch.exp(-d2).sum(0, keepdim=True))
    torch.testing.assert_close(matching.dual_normalized_scores(fa, fb), expected, rtol=1e-4, atol=1e-6)


def test_topk_respects_the_mask_and_outlier_windows_are_dropped() -> None:
    scores = torch.arange(12.0).reshape(3, 4)
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[2] = False
    rows, cols, values = matching.topk_pairs(scores, 3, mask)
    assert rows.tolist() == [1, 1, 1] and cols.tolist() == [3, 2, 1] and values.tolist() == [7, 6, 5]
    assert matching.topk_pairs(scores, 99, mask)[0].numel() == 8
    src = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [50, 50, 0]])
    keep = matching.radius_outlier_filter(src, src + 0.1, radius=3.0, min_neighbors=1)
    assert keep.tolist() == [True, True, True, False]
    assert matching.radius_outlier_filter(src[[0, 3]], src[[0, 3]], 3.0, 1).all()  # never leaves nothing


def test_sinkhorn_marginals_and_masks() -> None:
    sink = matching.Sinkhorn(iterations=200)
    scores = torch.randn(2, 5, 4) * 3
    rows = torch.tensor([[True] * 5, [True, True, True, False, False]])
    cols = torch.tensor([[True] * 4, [True, True, False, False]])
    p = sink(scores, rows, cols).exp()
    assert p.shape == (2, 6, 5) and torch.isfinite(p).all()
    torch.testing.assert_close(p[0, :5].sum(1), torch.ones(5), rtol=1e-3, atol=1e-3)  # each real row sums to 1
    torch.testing.assert_close(p[0, :, :4].sum(0), torch.ones(4), rtol=1e-3, atol=1e-3)
    assert p[1, 3:5].max() < 1e-6 and p[1, :, 2:4].max() < 1e-6  # padded rows / columns carry nothing
    corr, probs = matching.mutual_topk(sink(scores, rows, cols), rows, cols, k=1, threshold=0.0)
    assert corr.shape == (2, 5, 4) and not corr[1, 3:].any() and (corr.sum(2) <= 1).all()


# ---------------------------------------------------------------- registration


def test_weighted_svd_recovers_random_transforms_exactly() -> None:
    rng = np.random.default_rng(3)
    Ts = np.stack([random_T(rng) for _ in range(8)])
    src = torch.as_tensor(rng.normal(0, 10, (8, 50, 3)))
    tgt = registration.transform(torch.as_tensor(Ts), src)
    T, ok = registration.weighted_svd(src, tgt, torch.as_tensor(rng.uniform(0.1, 1, (8, 50))))
    assert ok.all() and np.abs(T.numpy() - Ts).max() < 1e-9
    planar = src.clone()
    planar[..., 2] = 0
    T, ok = registration.weighted_svd(planar, registration.transform(torch.as_tensor(Ts), planar), torch.ones(8, 50))
    assert ok.all() and np.abs(T.numpy() - Ts).max() < 1e-9  # coplanar points still fix the rotation


def test_weighted_svd_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(4)
    src = torch.as_tensor(rng.normal(0, 1, (100, 3)))
    mirrored = src * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)  # the least-squares optimum is a reflection
    T, ok = registration.weighted_svd(src, mirrored, torch.ones(100))
    assert ok and abs(np.linalg.det(T[:3, :3].numpy()) - 1) < 1e-9 and se3.rigidity_error(T.numpy()) < 1e-9


def test_weighted_svd_degenerate_weights_fall_back_without_nan() -> None:
    src = torch.randn(20, 3, dtype=torch.float64)
    T, ok = registration.weighted_svd(src, src + 1, torch.zeros(20))
    assert not ok and torch.equal(T, torch.eye(4, dtype=torch.float64))
    line = torch.linspace(0, 1, 20, dtype=torch.float64)[:, None] * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    T, ok = registration.weighted_svd(line, line + torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.ones(20))
    assert not ok and torch.isfinite(T).all() and torch.allclose(T[:3, :3], torch.eye(3, dtype=torch.float64))
    assert torch.allclose(T[:3, 3], torch.tensor([1.0, 0, 0], dtype=torch.float64))  # translation of the centroids
    one_point = torch.zeros(20)
    one_point[3] = 1
    T, ok = registration.weighted_svd(src, src + 2, one_point)
    assert not ok and torch.isfinite(T).all() and torch.allclose(T[:3, 3], torch.full((3,), 2.0, dtype=torch.float64))


def _lgr_problem(rng: np.random.Generator, T: np.ndarray, patches: int = 6, per_patch: int = 12, outliers: float = 0.3):
    src = torch.as_tensor(rng.uniform(-20, 20, (patches, per_patch, 3)))
    tgt = registration.transform(torch.as_tensor(T), src)
    bad = torch.as_tensor(rng.uniform(size=(patches, per_patch)) < outliers)
    bad[0] = False  # one clean patch pair
    tgt = torch.where(bad[..., None], tgt + torch.as_tensor(rng.normal(0, 8, tgt.shape)), tgt)
    return src, tgt, torch.as_tensor(rng.uniform(0.5, 1.0, (patches, per_patch)))


def _lgr_with_cumulative_retransformation(src, tgt, weights, radius: float, steps: int) -> torch.Tensor:
    """A defective refinement loop, for contrast: the source is re-transformed inside the loop and the estimate is
    that of the moved points. (The released LGR does not do this to its estimate; only the input of its extra,
    gradient-free MSE loss is re-transformed cumulatively: see docs/posdiffnet.md.)"""
    s, t, w = src.reshape(-1, 3), tgt.reshape(-1, 3), weights.reshape(-1)
    T, _ = registration.weighted_svd(src[0], tgt[0], weights[0])
    for _ in range(steps):
        s = registration.transform(T, s)
        inl = (s - t).norm(dim=-1) < radius
        T, _ = registration.weighted_svd(s, t, w * inl)
    return T


def test_lgr_recovers_the_transform_without_cumulative_retransformation() -> None:
    rng = np.random.default_rng(5)
    T_true = random_T(rng)
    src, tgt, w = _lgr_problem(rng, T_true)
    for steps in (0, 1, 5):
        result = registration.local_to_global(src, tgt, w, acceptance_radius=0.5, refine_steps=steps)
        assert np.abs(result.T.numpy() - T_true).max() < 1e-8, steps
        assert result.candidates >= 1 and not result.fallback
    # the defective loop returns a correction of already-moved points, not the transform: it fails this test
    defective = _lgr_with_cumulative_retransformation(src, tgt, w, radius=0.5, steps=5)
    assert np.abs(defective.numpy() - T_true).max() > 0.1


def test_lgr_is_equivariant_to_rigid_motions_of_its_inputs() -> None:
    rng = np.random.default_rng(6)
    src, tgt, w = _lgr_problem(rng, random_T(rng))
    base = registration.local_to_global(src, tgt, w, 0.5, 5).T.numpy()
    Ms, Mt = random_T(rng), random_T(rng)
    moved = registration.local_to_global(registration.transform(torch.as_tensor(Ms), src),
                                         registration.transform(torch.as_tensor(Mt), tgt), w, 0.5, 5).T.numpy()
    assert np.abs(moved - Mt @ base @ se3.inv(Ms)).max() < 1e-8


def test_lgr_fallbacks() -> None:
    src = torch.randn(3, 2, 3, dtype=torch.float64)
    few = registration.local_to_global(src, src, torch.zeros(3, 2), 1.0, 5)
    assert few.fallback.startswith("identity") and torch.equal(few.T, torch.eye(4, dtype=torch.float64))
    sparse = registration.local_to_global(src, src + 1, torch.ones(3, 2), 1.0, 5)  # 2 per patch: no local fit
    assert "global" in sparse.fallback and torch.allclose(sparse.T[:3, 3], torch.ones(3, dtype=torch.float64))


# ---------------------------------------------------------------- losses


def test_circle_loss_rewards_matching_features_and_has_gradient() -> None:
    torch.manual_seed(1)
    overlaps = torch.eye(6) * 0.8
    aligned = torch.randn(6, 16)
    kw = dict(pos_margin=0.1, neg_margin=1.4, log_scale=24.0, pos_overlap=0.1)
    good = circle_loss(aligned, aligned + 0.01 * torch.randn(6, 16), overlaps, **kw)
    noise = torch.randn(6, 16, requires_grad=True)
    bad = circle_loss(aligned, noise, overlaps, **kw)
    bad.backward()
    assert good < bad and noise.grad.abs().sum() > 0
    assert circle_loss(aligned, aligned, torch.zeros(6, 6), **kw) == 0  # no positives: nothing to learn


def test_sinkhorn_nll_carries_gradient_to_the_scores() -> None:
    scores = torch.randn(3, 4, 5, requires_grad=True)
    mask_r, mask_c = torch.ones(3, 4, dtype=torch.bool), torch.ones(3, 5, dtype=torch.bool)
    log_assign = matching.Sinkhorn(10)(scores, mask_r, mask_c)
    positives = torch.zeros(3, 4, 5, dtype=torch.bool)
    positives[:, 0, 0] = positives[:, 1, 2] = True
    loss = sinkhorn_nll(log_assign, positives, mask_r, mask_c)
    loss.backward()
    assert loss > 0 and scores.grad.abs().sum() > 0
