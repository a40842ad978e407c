"""The assembled PosDiffNet network: gradients everywhere, a training loss that falls, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

from regbench import config as config_mod  # noqa: E402
from regbench import se3  # noqa: E402
from regbench.errors import ConfigError  # noqa: E402
from regbench.methods.nn.batch import make_batch  # noqa: E402
from regbench.methods.nn.pyramid import PyramidParams, build_pyramid  # noqa: E402
from regbench.methods.posdiffnet.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from regbench.methods.posdiffnet.config import ABLATIONS, PosDiffNetConfig  # noqa: E402
from regbench.methods.posdiffnet.model import PosDiffNetModel  # noqa: E402
from regbench.registry import methods  # noqa: E402

from .conftest import structured_scene  # noqa: E402

# The mini preset with test-only widths: every module is there, each a few thousand parameters.
TINY = {"init_dim": "8", "fine_dim": "16", "patch_dim": "16", "window_width": "8", "edge_hidden": "16",
        "transformer_hidden": "16", "ffn_hidden": "32", "max_points": "800", "knn_k": "6", "patch_topk": "64",
        "patch_points": "12"}
ABLATION_METHODS = {key: "posdiffnet" if key == "full" else f"posdiffnet-{key}" for key in ABLATIONS}
T_PAIR = se3.make_T(se3.rot_z(0.04), [0.6, -0.3, 0.05])


def tiny_config(method: str = "posdiffnet", **overrides: str) -> PosDiffNetConfig:
    return config_mod.build(methods.get(method).Config, {**TINY, **overrides})


def pair_batch(config: PosDiffNetConfig, seed: int = 0):
    """A scene and its moved copy (target = T_PAIR @ source), prepared, with ground truth."""
    rng = np.random.default_rng(seed)
    src = structured_scene(rng, 1500)
    tgt = se3.apply(T_PAIR, src) + rng.normal(0, 0.01, src.shape).astype(np.float32)
    params = PyramidParams.from_config(config)
    return make_batch(build_pyramid(src, params), build_pyramid(tgt, params), config, T_gt=T_PAIR)


def build(config: PosDiffNetConfig, seed: int = 0) -> PosDiffNetModel:
    torch.manual_seed(seed)
    return PosDiffNetModel(config)


def test_ablation_table_matches_the_registry() -> None:
    assert {n for n in methods.names() if n.startswith("posdiffnet")} == set(ABLATION_METHODS.values())
    for key, name in ABLATION_METHODS.items():
        cls = methods.get(name)
        assert cls.Config.ablation == key and cls.Config().ablation == key
        for field, value in ABLATIONS[key].items():
            assert getattr(cls.Config(), field) == value


@pytest.mark.parametrize("ablation", list(ABLATION_METHODS))
def test_every_parameter_gets_a_gradient(ablation: str) -> None:
    """A backward pass of the full training loss reaches every trainable parameter: nothing is dead (a discarded
    cross-attention output would leave its weights without gradient)."""
    config = tiny_config(ABLATION_METHODS[ablation])
    model = build(config)
    batch = pair_batch(config)
    terms = model.losses(batch)
    expected = {"patch", "point", "loss"} | ({"window"} if config.use_windows else set())
    assert set(terms) == expected and all(torch.isfinite(v) for v in terms.values())
    terms["loss"].backward()
    dead = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.abs().sum())]
    assert not dead, dead
    model.eval()
    with torch.inference_mode():
        T, info = model(batch)
    assert T.shape == (4, 4) and T.dtype == torch.float64 and se3.rigidity_error(T.numpy()) < 1e-6
    assert info["patch_pairs"] > 0 and info["correspondences"] >= 0


def test_the_modules_of_each_ablation() -> None:
    nodiff = build(tiny_config("posdiffnet-nodiff"))
    assert nodiff.patch_diffusion is None and nodiff.point_diffusion is None and not nodiff.transformer.ode
    assert len(nodiff.transformer.funcs) == 2
    learners = {a: type(build(tiny_config(ABLATION_METHODS[a])).patch_diffusion.func.learner).__name__
                for a in ("full", "gat", "attnknn", "pointpn")}
    assert learners == {"full": "EdgeConvLearner", "gat": "GATLearner", "attnknn": "AttnKNNLearner",
                        "pointpn": "PointPNLearner"}
    assert build(tiny_config("posdiffnet-featrewire")).patch_diffusion.position_encoder is not None


def test_the_papers_adaptive_solver_runs_forward_and_backward() -> None:
    """dopri5 with rtol = atol = 0.01 over [0, 1] and [0, 2], as the paper states, on test-sized widths."""
    config = tiny_config(ode_method="dopri5", ode_rtol="0.01", ode_atol="0.01")
    model = build(config)
    batch = pair_batch(config)
    model.losses(batch)["loss"].backward()
    model.eval()
    with torch.inference_mode():
        T, info = model(batch)
    assert se3.rigidity_error(T.numpy()) < 1e-6
    assert info["beltrami_evaluations"] >= 4 * 6 and info["transformer_evaluations"] >= 6  # >= one RK step each


def test_the_point_level_loss_carries_gradient() -> None:
    """The point-level NLL trains the point features, the backbone and the Sinkhorn (as in the released code)."""
    config = tiny_config()
    model = build(config)
    terms = model.losses(pair_batch(config))
    assert terms["point"] > 0
    terms["point"].backward()
    for module in (model.point_diffusion, model.backbone, model.sinkhorn):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    assert all(p.grad is None for p in model.transformer.parameters())  # the patch path is not involved


def test_cross_attention_output_reaches_the_matching() -> None:
    """Changing the target moves the source's patch embeddings: the two clouds interact in the model."""
    config = tiny_config()
    model = build(config).eval()
    batch = pair_batch(config)
    other = pair_batch(config, seed=1)
    with torch.inference_mode():
        a = model.encode(batch).patch_src
        b = model.encode(type(batch)(batch.src, other.tgt)).patch_src
    assert a.shape == b.shape and (a - b).abs().max() > 1e-4


def overfit(model: PosDiffNetModel, batch, steps: int, lr: float = 3e-3) -> list[float]:
    """The smallest training loop: Adam on one pair (a preview of the next issue's train_step)."""
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    history = []
    for _ in range(steps):
        optimiser.zero_grad()
        loss = model.losses(batch)["loss"]
        loss.backward()
        optimiser.step()
        history.append(float(loss.detach()))
    return history


def registration_error(model: PosDiffNetModel, batch, T_gt: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg) of the model's estimate for ``batch``."""
    model.eval()
    with torch.inference_mode():
        T = model(batch)[0].numpy()
    model.train()
    cos = (np.trace(T[:3, :3].T @ T_gt[:3, :3]) - 1) / 2
    return float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3])), float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def test_a_few_steps_on_one_pair_make_the_loss_fall_and_the_pair_register() -> None:
    """The losses train what inference uses: after 20 steps on one pair (25 deg, 3.6 m apart) the random
    initialisation's wrong estimate becomes a right one."""
    T_big = se3.make_T(se3.rot_z(np.radians(25)), [3.0, -2.0, 0.1])
    config = tiny_config(max_points="1500")
    rng = np.random.default_rng(0)
    src = structured_scene(rng, 3000)
    tgt = se3.apply(T_big, src) + rng.normal(0, 0.01, src.shape).astype(np.float32)
    params = PyramidParams.from_config(config)
    batch = make_batch(build_pyramid(src, params), build_pyramid(tgt, params), config, T_gt=T_big)
    model = build(config)
    before = registration_error(model, batch, T_big)
    history = overfit(model, batch, steps=20)
    after = registration_error(model, batch, T_big)
    assert history[-1] < 0.6 * history[0], history
    assert before[0] > 0.5 and after[0] < 0.2 and after[1] < 1.0, (before, after)


def test_checkpoint_round_trip_and_mismatch(tmp_path) -> None:
    config = tiny_config()
    batch = pair_batch(config)
    model = build(config, seed=1).eval()
    path = save_checkpoint(tmp_path / "w.pt", model, config, extra={"epoch": 3})
    raw = torch.load(path, weights_only=True)  # a plain dict: the safe unpickler reads it
    assert raw["arch"] == config.arch() and raw["extra"] == {"epoch": 3}
    fresh = build(config, seed=2).eval()
    meta = load_checkpoint(path, fresh, config)
    assert meta["preset"] == "mini" and meta["ablation"] == "full"
    with torch.inference_mode():
        T_a, info_a = model(batch)
        T_b, info_b = fresh(batch)
    assert torch.equal(T_a, T_b) and info_a == info_b
    with pytest.raises(ConfigError, match=r"knn_k=6 \(this run: 9\)"):
        load_checkpoint(path, build(tiny_config(knn_k="9")), tiny_config(knn_k="9"))
    with pytest.raises(ConfigError, match="graph_learner='edgeconv'"):
        gat = tiny_config("posdiffnet-gat")
        load_checkpoint(path, build(gat), gat)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="cannot read"):
        load_checkpoint(tmp_path / "junk.pt", fresh, config)
    with pytest.raises(ConfigError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt", fresh, config)


def test_a_checkpoint_fits_a_run_that_only_changes_the_loss_terms(tmp_path) -> None:
    """window_loss is a training option: it adds a loss-balancing weight that forward() never reads. Weights trained
    with it (the shipped ones) must still load without it, and register exactly the same; other keys stay strict."""
    from regbench.methods.posdiffnet.method import SHIPPED_WEIGHTS, WEIGHTS_DIR

    config, no_window = tiny_config(), tiny_config(window_loss="false")
    batch = pair_batch(config)
    model = build(config, seed=1).eval()
    path = save_checkpoint(tmp_path / "w.pt", model, config)
    fresh = build(no_window, seed=2).eval()
    load_checkpoint(path, fresh, no_window)
    with torch.inference_mode():
        assert torch.equal(model(batch)[0], fresh(batch)[0])
    data = torch.load(path, weights_only=True)
    del data["state_dict"]["patch_proj.bias"]
    torch.save(data, tmp_path / "broken.pt")
    with pytest.raises(ConfigError, match="patch_proj.bias"):
        load_checkpoint(tmp_path / "broken.pt", build(config), config)
    cls = methods.get("posdiffnet")
    shipped = cls(config_mod.build(cls.Config, {"window_loss": "false"}))
    assert shipped.model is not None and shipped._weights == f"shipped {SHIPPED_WEIGHTS['full']}"
    assert (WEIGHTS_DIR / SHIPPED_WEIGHTS["full"]).is_file()
