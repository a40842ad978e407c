"""PosDiffNet as a registry method: presets, devices, the point budget, frames, checkpoints and the runner."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

from regbench import config as config_mod  # noqa: E402
from regbench import se3  # noqa: E402
from regbench.engine.runner import RunOptions, run  # noqa: E402
from regbench.errors import ConfigError, UnknownNameError  # noqa: E402
from regbench.registry import methods  # noqa: E402
from regbench.runs.store import matrices, read_run  # noqa: E402

from .conftest import structured_scene  # noqa: E402
from .test_posdiffnet_model import ABLATION_METHODS, TINY  # noqa: E402


def make(name: str = "posdiffnet", threads: int = 1, **overrides: str):
    cls = methods.get(name)
    return cls(config_mod.build(cls.Config, {**TINY, **overrides}), threads=threads)


@pytest.fixture(scope="module")
def scans() -> tuple[np.ndarray, np.ndarray]:
    """A scene on a 1/64 m grid and its moved copy (coordinates and translations exact in float32)."""
    src = np.round(structured_scene(np.random.default_rng(7), 1500) * 64) / 64
    tgt = np.round(se3.apply(se3.make_T(se3.rot_z(0.03), [0.5, 0.25, 0.0]), src) * 64) / 64
    return src.astype(np.float32), tgt.astype(np.float32)


def test_importing_the_methods_loads_no_torch_until_warm_up() -> None:
    code = (
        "import sys\n"
        "import regbench.methods.posdiffnet.method\n"
        "from regbench import config\n"
        "from regbench.registry import methods\n"
        f"for name in {list(ABLATION_METHODS.values())!r}:\n"
        "    config.describe(methods.get(name).Config)\n"
        "heavy = [m for m in ('torch', 'torchdiffeq', 'scipy.spatial') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "method = methods.get('posdiffnet')()\n"
        "method.warm_up()  # what a worker does before its first pair: the imports and the network\n"
        "assert 'torch' in sys.modules and 'torchdiffeq' in sys.modules and method._model is not None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_presets_and_overrides() -> None:
    Config = methods.get("posdiffnet").Config
    assert Config().preset == "mini"
    paper = config_mod.build(Config, {"preset": "paper"})
    assert (paper.patch_dim, paper.knn_k, paper.edge_hidden) == (256, 15, 512)
    assert (paper.heads, paper.transformer_hidden) == (4, 512)
    assert (paper.ode_method, paper.ode_rtol, paper.ode_atol, paper.beltrami_time, paper.transformer_time) == \
        ("dopri5", 0.01, 0.01, 1.0, 2.0)
    ref = config_mod.build(Config, {"preset": "reference", "knn_k": "7"})
    assert (ref.max_points, ref.ode_method, ref.ode_step, ref.transformer_hidden) == (1024, "euler", 1.0, 128)
    assert (ref.patch_topk, ref.patch_points, ref.sinkhorn_iters, ref.lgr_acceptance_radius) == (786, 20, 100, 3.0)
    assert ref.knn_k == 7
    defaults = config_mod.describe(Config)
    assert all(type(v) in (int, float, bool, str) for v in defaults.values()), defaults
    bad_values = (({"preset": "huge"}, "preset"), ({"knn_k": "0"}, "knn_k"), ({"ode_method": "leap"}, "ode_method"),
                  ({"fine_stage": "4"}, "fine_stage"), ({"heads": "3"}, "divisible"), ({"device": "tpu"}, "device"))
    for bad, match in bad_values:
        with pytest.raises(ConfigError, match=match):
            config_mod.build(Config, bad)
    with pytest.raises(UnknownNameError):
        config_mod.build(Config, {"knn": "3"})
    assert config_mod.build(methods.get("posdiffnet-nodiff").Config, {"beltrami": "true"}).beltrami  # user wins


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_cuda_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="CUDA is not available"):
        make(device="cuda")


def test_register_untrained_in_inference_mode(scans, monkeypatch) -> None:
    method = make(threads=2)
    seen = {}
    model = method.model
    real_forward = model.forward

    def spy(batch):
        seen["inference"] = torch.is_inference_mode_enabled()
        return real_forward(batch)

    monkeypatch.setattr(model, "forward", spy)
    est = method.register(*scans)
    assert seen["inference"] and torch.get_num_threads() == 2
    assert est.info["weights"] == "random (untrained)" and est.T.dtype == np.float64
    assert se3.rigidity_error(est.T) < 1e-6
    json.dumps(est.info)  # small and JSON-able, as the store needs
    assert np.array_equal(method.register(*scans).T, est.T) and method._cache.hits == 2  # deterministic, cached


def test_an_oversized_scan_is_subsampled_by_rule(scans) -> None:
    method = make(max_points="300")
    est = method.register(*scans)
    assert est.info["subsampled"] and est.info["source_points"] == est.info["target_points"] == 300
    assert np.array_equal(make(max_points="300").register(*scans).T, est.T)


def test_translating_the_inputs_moves_the_estimate_consistently(scans) -> None:
    """With positions relative to each cloud's centroid the network is translation-invariant, so for translations
    M_s, M_t of the inputs the estimate must be exactly M_t T M_s^-1 (the frame bookkeeping of register())."""
    src, tgt = scans
    method = make(position_origin="centroid")
    T = method.register(src, tgt).T
    Ms, Mt = se3.make_T(t=[40.0, -12.5, 3.25]), se3.make_T(t=[-7.75, 22.0, -1.5])
    moved = method.register(se3.apply(Ms, src), se3.apply(Mt, tgt)).T
    np.testing.assert_allclose(moved, Mt @ T @ se3.inv(Ms), atol=1e-4)


@pytest.mark.parametrize("origin", ["sensor", "centroid"])
def test_training_ground_truth_is_in_the_frame_the_network_sees(scans, monkeypatch, origin) -> None:
    """training_losses() shifts T_gt by the clouds' frame origins exactly as register() shifts the estimate back:
    the ground truth it hands the losses maps the network's source points onto its target points."""
    from scipy.spatial import cKDTree

    from regbench.methods.posdiffnet import model as model_mod

    src, _ = scans
    T = se3.make_T(se3.rot_z(0.2), [30.0, -12.0, 2.0])  # far from the identity, centroids far apart
    tgt = se3.apply(T, src).astype(np.float32)
    method = make(position_origin=origin)
    seen = {}
    monkeypatch.setattr(model_mod.PosDiffNetModel, "losses", lambda self, batch: seen.setdefault("batch", batch))
    method.training_losses(method.build_model(), src, tgt, T)
    batch = seen["batch"]
    T_local = batch.gt.T_gt.double().numpy()
    moved = se3.apply(T_local, batch.src.points[0].numpy())
    assert np.median(cKDTree(batch.tgt.points[0].numpy()).query(moved)[0]) < 0.5 * method.config.voxel_size
    assert batch.gt.patch_overlap.max() > 0.5


def test_checkpoint_is_loaded_and_reported(scans, tmp_path) -> None:
    from regbench.methods.posdiffnet.checkpoint import save_checkpoint

    trained = make(seed="5")
    path = save_checkpoint(tmp_path / "w.pt", trained.model, trained.config)
    loaded = make(checkpoint=str(path))
    est = loaded.register(*scans)
    assert est.info["weights"] == f"checkpoint {path}"
    assert np.array_equal(est.T, trained.register(*scans).T)
    with pytest.raises(ConfigError, match="another configuration"):
        make("posdiffnet-gat", checkpoint=str(path)).register(*scans)


@pytest.mark.parametrize("name", list(ABLATION_METHODS.values()))
def test_every_ablation_registers(name: str, scans) -> None:
    est = make(name, max_points="400").register(*scans)
    assert se3.rigidity_error(est.T) < 1e-6 and est.info["patch_pairs"] > 0


def test_runs_through_the_runner(tiny_kitti, tmp_path) -> None:
    root, split, _ = tiny_kitti
    opts = RunOptions.make(method="posdiffnet", split=str(split), data_root=str(root), out=tmp_path / "run", threads=1,
                      method_overrides={**TINY, "max_points": "500"})
    result = run(opts)
    meta, df = read_run(result.run_dir)
    assert len(df) == 5 and (df["status"] == "ok").all(), df.get("error")
    assert np.isfinite(matrices(df, "est")).all()
    assert meta["method_config"]["preset"] == "mini" and meta["method_config"]["max_points"] == 500


def test_shipped_weights_with_other_solver_settings_say_so() -> None:
    from regbench.methods.posdiffnet.method import PosDiffNet, shipped_weights

    path, note = shipped_weights(PosDiffNet.Config())
    assert path is not None and note == ""
    path, note = shipped_weights(PosDiffNet.Config(ode_method="dopri5", beltrami_time=3.0))
    assert path is not None
    assert "ode_method='dopri5' (trained with 'euler')" in note and "beltrami_time=3.0" in note
