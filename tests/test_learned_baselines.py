"""The learned baselines ``geotransformer`` and ``dcp``: shapes, gradients reaching every parameter, a loss that
falls on a tiny overfit set, weights-only checkpoints refused for another configuration, the paper presets."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from regbench import config as config_mod  # noqa: E402
from regbench import se3  # noqa: E402
from regbench.errors import ConfigError, DataError  # noqa: E402
from regbench.registry import methods  # noqa: E402

from .conftest import structured_scene  # noqa: E402

# Test-sized networks: every module present, a few thousand parameters each.
TINY = {
    "dcp": {"emb_dims": "32", "ff_dims": "32", "k": "8", "num_points": "256", "heads": "4"},
    "geotransformer": {"init_dim": "8", "fine_dim": "16", "hidden_dim": "16", "output_dim": "16", "blocks": "2",
                       "max_points": "800", "patch_points": "12", "superpoint_matches": "48",
                       "train_patch_pairs": "24"},
}
T_PAIR = se3.make_T(se3.rot_z(0.04), [0.6, -0.3, 0.05])


def make(name: str, **overrides: str):
    cls = methods.get(name)
    return cls(config_mod.build(cls.Config, {**TINY[name], **overrides}))


def scene_pair(seed: int = 0, n: int = 1500):
    rng = np.random.default_rng(seed)
    src = structured_scene(rng, n)
    return src, (se3.apply(T_PAIR, src) + rng.normal(0, 0.01, src.shape)).astype(np.float32)


def is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return T.shape == (4, 4) and np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.isclose(np.linalg.det(R), 1)


@pytest.mark.parametrize("name", ["dcp", "geotransformer"])
def test_register_gives_a_rigid_transform_deterministically(name) -> None:
    src, tgt = scene_pair()
    method = make(name)
    first, second = method.register(src, tgt), method.register(src, tgt)
    assert is_rigid(first.T) and np.array_equal(first.T, second.T)
    assert first.info["weights"] == "random (untrained)" and "weights_note" in first.info


def test_dcp_shapes_and_input_sampling() -> None:
    from regbench.methods.dcp.method import sample_cloud

    method = make("dcp")
    src, tgt = scene_pair()
    x = sample_cloud(src, method.config, np.random.default_rng(0))
    assert x.shape == (256, 3) and x.dtype == np.float32
    # within max_range, in units of scale
    assert np.linalg.norm(x, axis=1).max() <= method.config.max_range / method.config.scale + 1e-6
    model = method.build_model().eval()
    y = torch.as_tensor(sample_cloud(tgt, method.config, np.random.default_rng(1))[:200])
    T, px, py = model(torch.as_tensor(x), y)
    assert T.shape == (4, 4) and T.dtype == torch.float64 and px.shape == (256, 32) and py.shape == (200, 32)
    with pytest.raises(DataError, match="at least k=8 points"):
        sample_cloud(src[:5], method.config, np.random.default_rng(0))


def test_dcp_recovers_a_known_transform_from_exact_soft_matches() -> None:
    """The SVD head alone: with embeddings that single out the true partner, T is the ground truth."""
    from regbench.methods.dcp.model import DCPNet

    net = DCPNet(config_mod.build(methods.get("dcp").Config, TINY["dcp"]))
    x = torch.randn(50, 3, dtype=torch.float64)
    y = x @ torch.as_tensor(T_PAIR[:3, :3]).t() + torch.as_tensor(T_PAIR[:3, 3])
    one_hot = torch.eye(50, dtype=torch.float64) * 100.0  # softmax(100 * 100 / sqrt(50)) ~ the identity map
    T = net.head(one_hot, one_hot, x, y)
    assert np.allclose(T.numpy(), T_PAIR, atol=1e-6)


def test_geotransformer_partition_and_embedding_shapes() -> None:
    from regbench.methods.geotransformer.model import GeometricStructureEmbedding, node_partition
    from regbench.methods.nn.pyramid import build_pyramid

    method = make("geotransformer")
    src, _ = scene_pair()
    pyramid = node_partition(build_pyramid(src, method._params), method.config)
    dense, nodes = pyramid.points[method.config.fine_stage - 1], pyramid.patches
    table = pyramid.patch_points
    assert table.shape == (len(nodes), 12)
    # every listed point's nearest node is the patch's node, nearest first, and no point is listed twice
    real = table < len(dense)
    listed = table[real]
    assert len(np.unique(listed)) == len(listed)
    d = np.linalg.norm(dense[:, None] - nodes[None], axis=2)
    rows = np.nonzero(real)[0]
    assert np.array_equal(d[listed].argmin(1), rows)
    dist_in_row = d[np.minimum(table, len(dense) - 1), np.arange(len(nodes))[:, None]]
    assert np.all(np.diff(dist_in_row, axis=1)[real[:, 1:]] >= 0)
    # nodes with no full patch hold every point they own
    counts = np.bincount(d.argmin(1), minlength=len(nodes))
    assert np.array_equal(real.sum(1), np.minimum(counts, 12))

    emb = GeometricStructureEmbedding(16, sigma_d=4.8, sigma_a=15.0, angle_k=3, reduction="max")
    pts = torch.randn(30, 3) * 10
    d_idx, a_idx = emb.indices(pts)
    assert d_idx.shape == (30, 30) and a_idx.shape == (30, 30, 3)
    p64 = pts.double().numpy()
    assert np.allclose(d_idx.numpy(), np.linalg.norm(p64[:, None] - p64[None], axis=2) / 4.8, atol=1e-5)
    # one angle checked by hand: at p_0, between its nearest neighbour and p_5
    knn = int(np.linalg.norm(p64 - p64[0], axis=1).argsort()[1])
    u, v = (pts[knn] - pts[0]).double(), (pts[5] - pts[0]).double()
    angle = math.degrees(math.acos(float(u @ v / (u.norm() * v.norm()))))
    assert float(a_idx[0, 5, 0]) == pytest.approx(angle / 15.0, rel=1e-4)
    assert emb(pts).shape == (30, 30, 16)
    # invariant to a rigid motion of the superpoints
    R = torch.as_tensor(T_PAIR[:3, :3], dtype=torch.float32)
    assert torch.allclose(emb(pts @ R.t() + 3.0), emb(pts), atol=1e-4)


@pytest.mark.parametrize("name", ["dcp", "geotransformer"])
def test_gradients_reach_every_parameter(name) -> None:
    method = make(name)
    model = method.build_model()
    src, tgt = scene_pair()
    torch.manual_seed(0)
    losses = method.training_losses(model, src, tgt, T_PAIR)
    assert losses["loss"].dim() == 0 and torch.isfinite(losses["loss"])
    losses["loss"].backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or not float(p.grad.abs().sum()) > 0]
    assert not dead, dead


@pytest.mark.parametrize("name, steps", [("dcp", 25), ("geotransformer", 20)])
def test_the_loss_falls_on_a_tiny_overfit_set(name, steps) -> None:
    # every true patch pair enters the point loss (no sampling), so the curve shows learning, not draws
    method = make(name, **({"train_patch_pairs": "1000"} if name == "geotransformer" else {}))
    model = method.build_model()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    pairs = [scene_pair(seed) for seed in (0, 1)]
    history = []
    for step in range(steps):
        src, tgt = pairs[step % 2]
        torch.manual_seed(step)
        optimizer.zero_grad()
        loss = method.training_losses(model, src, tgt, T_PAIR)["loss"]
        loss.backward()
        optimizer.step()
        history.append(float(loss.detach()))
    first, last = np.mean(history[:2]), np.mean(history[-2:])
    assert last < 0.75 * first, history


@pytest.mark.parametrize("name, other", [("dcp", {"emb_dims": "64"}), ("geotransformer", {"hidden_dim": "32"})])
def test_checkpoints_load_weights_only_and_are_refused_for_another_configuration(name, other, tmp_path) -> None:
    method = make(name)
    model = method.build_model()
    path = tmp_path / f"{name}.pt"
    torch.save(method.checkpoint_state(model), path)
    data = torch.load(path, map_location="cpu", weights_only=True)
    assert data["format"] == method.FORMAT and data["preset"] == "mini"
    loaded = make(name, checkpoint=str(path), seed="7")  # another seed: the weights must come from the file
    src, tgt = scene_pair()
    est = loaded.register(src, tgt)
    assert est.info["weights"] == f"checkpoint {path}"
    for key, value in loaded.model.state_dict().items():
        assert torch.equal(value, model.state_dict()[key]), key
    key = next(iter(other))
    with pytest.raises(ConfigError, match=f"another configuration.*{key}="):
        make(name, checkpoint=str(path), **other).register(src, tgt)
    other_format = "dcp" if name == "geotransformer" else "geotransformer"
    with pytest.raises(ConfigError, match=f"not a {other_format} checkpoint"):
        make(other_format, checkpoint=str(path)).register(src, tgt)


def test_paper_presets_are_the_published_configurations() -> None:
    dcp = methods.get("dcp").Config(preset="paper")
    assert (dcp.emb_dims, dcp.ff_dims, dcp.heads, dcp.blocks, dcp.k, dcp.num_points) == (512, 1024, 4, 1, 20, 1024)
    geo = methods.get("geotransformer").Config(preset="paper")
    assert (geo.voxel_size, geo.num_stages, geo.init_dim, geo.fine_dim) == (0.3, 5, 64, 256)
    assert (geo.hidden_dim, geo.output_dim, geo.heads, geo.blocks) == (128, 256, 4, 3)
    assert (geo.sigma_d, geo.sigma_a, geo.angle_k, geo.angle_reduction) == (4.8, 15.0, 3, "max")
    assert (geo.patch_points, geo.superpoint_matches, geo.sinkhorn_iters) == (128, 256, 100)
    assert (geo.point_topk, geo.lgr_acceptance_radius, geo.matching_radius, geo.circle_log_scale) == (2, 0.6, 0.6, 40)


def test_paper_presets_run_forward_with_their_shapes() -> None:
    from regbench.methods.dcp.model import DCPNet
    from regbench.methods.geotransformer.model import GeoTransformerNet

    dcp = DCPNet(methods.get("dcp").Config(preset="paper")).eval()
    with torch.inference_mode():
        T, px, py = dcp(torch.randn(1024, 3), torch.randn(1024, 3))
    assert T.shape == (4, 4) and px.shape == (1024, 512) and py.shape == (1024, 512)

    method = methods.get("geotransformer")(methods.get("geotransformer").Config(preset="paper", max_points=1500))
    net = GeoTransformerNet(method.config).eval()
    assert net.backbone.coarse_dim == 2048 and net.backbone.fine_dim == 256
    src, tgt = scene_pair(n=2000)
    from regbench.methods.geotransformer.model import make_pair

    pair = make_pair(*method.prepare(src, tgt), method.config, "cpu")
    with torch.inference_mode():
        fs, ft, ds, dt = net.encode(pair)
        T, info = net(pair)
    assert fs.shape == (len(pair.src.patches), 256) and ft.shape == (len(pair.tgt.patches), 256)
    assert ds.shape == (len(pair.src.points[1]), 256) and T.shape == (4, 4)


def test_bad_options_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="preset"):
        make("dcp", preset="huge")
    with pytest.raises(ConfigError, match="multiple of 8"):
        make("dcp", emb_dims="36")
    with pytest.raises(ConfigError, match="fine_stage"):
        make("geotransformer", fine_stage="4")
    with pytest.raises(ConfigError, match="CUDA is not available|only"):
        make("dcp", device="cuda:7")


@pytest.mark.parametrize("name", ["dcp", "geotransformer"])
def test_regbench_train_takes_the_method_through_the_protocol(name, tmp_path, monkeypatch) -> None:
    from regbench.train import TrainOptions, train

    monkeypatch.setenv("REGBENCH_CACHE", str(tmp_path / "cache"))
    sim = {"sequences": "1", "frames": "3", "beams": "16", "azimuth_step_deg": "0.6"}
    result = train(TrainOptions(method=name, split="sim-train", epochs=2, out=tmp_path / "run",
                                method_overrides=dict(TINY[name]), split_overrides=sim, limit=2,
                                val_split="sim-train", val_limit=1, lr=3e-3, threads=1))
    assert [r["epoch"] for r in result.history] == [1, 2] and result.history[0]["skipped"] == 0
    data = torch.load(result.out / "weights.pt", map_location="cpu", weights_only=True)
    assert data["format"] == methods.get(name).FORMAT and data["extra"]["trained_by"] == "regbench train"
    est = make(name, checkpoint=str(result.out / "best.pt")).register(*scene_pair())
    assert is_rigid(est.T)


@pytest.mark.parametrize("name", ["dcp", "geotransformer"])
def test_shipped_weights_are_small_trained_here_and_load_by_default(name) -> None:
    cls = methods.get(name)
    path = cls.WEIGHTS_DIR / cls.SHIPPED
    assert path.is_file() and path.stat().st_size <= 20 * 2**20
    data = torch.load(path, map_location="cpu", weights_only=True)
    assert data["format"] == cls.FORMAT and data["preset"] == "mini" and "trainer" not in data
    assert data["extra"]["trained_by"] == "regbench train" and data["extra"]["train_split"] == "sim-train"
    src, tgt = scene_pair(n=3000)
    est = cls().register(src, tgt)
    assert est.info["weights"] == f"shipped {cls.SHIPPED}" and "weights_note" not in est.info
    other = cls(cls.Config(preset="paper"))
    assert other.model is not None and other._weights == "random (untrained)" and "preset 'mini'" in other._note
    changed = cls(config_mod.build(cls.Config, {next(iter(TINY[name])): TINY[name][next(iter(TINY[name]))]}))
    assert changed.model is not None and "another configuration" in changed._note


@pytest.mark.parametrize("name", ["dcp", "geotransformer"])
def test_the_compute_hooks_time_preparation_apart_with_the_same_result(name) -> None:
    method = make(name)
    src, tgt = scene_pair()
    prepared = method.prepare(src, tgt)
    assert np.array_equal(method.register_prepared(src, tgt, prepared).T, method.register(src, tgt).T)
    facts = method.model_facts()
    assert facts["parameters"] == sum(p.numel() for p in method.model.parameters()) and facts["checkpoint_mb"] == 0
