"""The authors' released GeoTransformer (qinzheng93/GeoTransformer): their ``.pth.tar`` layout loads into the
``paper`` / ``paper-3dmatch`` presets through the key mapping, the loaded layers compute what the raw weights
compute, files of another architecture are refused in one line, and the estimate never sees the ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from regbench import config as config_mod  # noqa: E402
from regbench import se3  # noqa: E402
from regbench.errors import ConfigError  # noqa: E402
from regbench.registry import methods  # noqa: E402

from .conftest import structured_scene  # noqa: E402

# The names and shapes of the authors' state dicts, read from their code (their GeoTransformer model built with
# experiments/geotransformer.{kitti,3dmatch}.*/config.py, printed name by name): facts, one per line.
KEYS_DIR = Path(__file__).parent / "release_keys"


def authors_keys(name: str) -> dict[str, tuple[int, ...]]:
    keys = {}
    for line in (KEYS_DIR / f"{name}.txt").read_text().splitlines():
        key, _, shape = line.strip().partition(" ")  # a scalar has no shape
        keys[key] = tuple(int(s) for s in shape.split(",") if s)
    return keys


def authors_state(name: str, seed: int = 0) -> dict:
    """A synthetic authors' state dict: every name and shape of theirs, seeded random values (but the sinusoid's
    frequencies, a constant buffer, as their code computes them)."""
    g = torch.Generator().manual_seed(seed)
    state = {k: 0.1 * torch.randn(shape, generator=g) for k, shape in authors_keys(name).items()}
    d = 2 * len(state["transformer.embedding.embedding.div_term"])
    state["transformer.embedding.embedding.div_term"] = torch.exp(torch.arange(0, d, 2).float() * (-np.log(1e4) / d))
    return state


def save_release(state: dict, path: Path) -> Path:
    """Saved as their trainer saves a snapshot: the state dict under ``model`` beside the training counters."""
    torch.save({"model": state, "epoch": 40, "iteration": 123456}, path)
    return path


def geotransformer(**overrides: str):
    cls = methods.get("geotransformer")
    return cls(config_mod.build(cls.Config, overrides))


def test_every_authors_weight_has_a_place_in_the_paper_preset(tmp_path) -> None:
    """Their KITTI state dict loads into ``paper`` (every weight used, every one of ours filled) and the values
    land where the mapping says: checked on the layers computed from the raw weights below."""
    state = authors_state("geotransformer-kitti")
    method = geotransformer(preset="paper", checkpoint=str(save_release(state, tmp_path / "kitti.pth.tar")))
    net = method.model
    assert not net.training
    ours = net.state_dict()
    assert len(ours) == len(state) - 1  # all but the sinusoid's frequencies, which are checked instead
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        # a geometric self-attention layer and its output block (their RPETransformerLayer), from the raw weights
        x, r = torch.randn(6, 128, generator=g), torch.randn(6, 6, 128, generator=g)

        def lin(name, v):
            return v @ state[f"{name}.weight"].t() + state[f"{name}.bias"]

        def norm(name, v):
            return torch.nn.functional.layer_norm(v, (128,), state[f"{name}.weight"], state[f"{name}.bias"])

        p = "transformer.transformer.layers.0"
        q, k, v = (lin(f"{p}.attention.attention.proj_{c}", x).view(6, 4, 32) for c in "qkv")
        pos = lin(f"{p}.attention.attention.proj_p", r).view(6, 6, 4, 32)
        scores = (torch.einsum("nhc,mhc->hnm", q, k) + torch.einsum("nhc,nmhc->hnm", q, pos)) / 32 ** 0.5
        hidden = torch.einsum("hnm,mhc->nhc", scores.softmax(-1), v).reshape(6, 128)
        h = norm(f"{p}.attention.norm", lin(f"{p}.attention.linear", hidden) + x)
        expected = norm(f"{p}.output.norm", h + lin(f"{p}.output.squeeze", torch.relu(lin(f"{p}.output.expand", h))))
        torch.testing.assert_close(net.transformer.layers[0](x, x, r), expected, atol=1e-5, rtol=1e-5)
        # the first KPConv (their encoder1_1): kernel points, weights and bias from the file, and their neighbour
        # count (neighbours whose features sum to more than zero)
        conv = net.backbone.encoders[0][0].conv
        kp, w, b = (state[f"backbone.encoder1_1.KPConv.{n}"] for n in ("kernel_points", "weights", "bias"))
        supports = torch.randn(5, 3, generator=g) * 0.5
        feats = torch.tensor([[1.0], [-2.0], [0.5], [3.0], [1.0]])
        neighbors = torch.tensor([[0, 1, 2, 5], [3, 4, 5, 5]])  # 5: padding
        queries = supports[[0, 3]]
        out = conv(queries, supports, feats, neighbors)
        for row, query in enumerate(queries):
            real = [int(i) for i in neighbors[row] if i < 5]
            acc = torch.zeros(w.shape[2])
            for i in real:
                infl = torch.clamp(1 - (supports[i] - query - kp).norm(dim=1) / conv.sigma, min=0)
                acc += (infl[:, None] * (feats[i] @ w)).sum(0)
            count = max(sum(float(feats[i].sum()) > 0 for i in real), 1)
            torch.testing.assert_close(out[row], acc / count + b, atol=1e-5, rtol=1e-5)
        assert float(net.sinkhorn.alpha) == float(state["optimal_transport.alpha"])


def test_the_3dmatch_release_loads_into_paper_3dmatch(tmp_path) -> None:
    state = {f"module.{k}": v for k, v in authors_state("geotransformer-3dmatch").items()}  # as saved from DDP
    method = geotransformer(preset="paper-3dmatch", checkpoint=str(save_release(state, tmp_path / "3dm.pth.tar")))
    loaded = method.model.state_dict()
    assert torch.equal(loaded["backbone.decoders.1.weight"], state["module.backbone.decoder2.mlp.weight"])
    assert torch.equal(loaded["backbone.encoders.3.2.conv.conv.kernel"],
                       state["module.backbone.encoder4_3.KPConv.kernel_points"])
    config = method.config
    assert (config.voxel_size, config.num_stages, config.hidden_dim, config.sigma_d, config.patch_points) == \
        (0.025, 4, 256, 0.2, 64)


def test_release_files_of_another_architecture_are_refused_in_one_line(tmp_path) -> None:
    kitti = {"model": authors_state("geotransformer-kitti")}
    threedmatch = {"model": authors_state("geotransformer-3dmatch")}
    odd = {"model": {**kitti["model"], "transformer.overlap_head.weight": torch.zeros(1, 128)}}
    with pytest.raises(ConfigError, match="it loads into -o preset=paper") as info:  # through the file
        _ = geotransformer(preset="mini", checkpoint=str(save_release(kitti["model"], tmp_path / "k.pth.tar"))).model
    assert "\n" not in str(info.value)
    cases = [({"preset": "paper"}, threedmatch, "their 3DMatch model: -o preset=paper-3dmatch"),
             ({"preset": "paper-3dmatch"}, kitti, "their KITTI model: -o preset=paper"),
             ({"preset": "paper", "hidden_dim": "64"}, kitti, "this run has 5 stages and hidden_dim=64"),
             ({"preset": "paper", "init_dim": "128"}, kitti, "shapes differ"),
             ({"preset": "paper"}, odd, "lacks .*transformer.overlap_head.weight")]
    for overrides, data, message in cases:
        with pytest.raises(ConfigError, match=message) as info:
            geotransformer(**overrides).from_release(data, "release.pth.tar")
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="multiple of 64"):
        geotransformer(preset="paper", init_dim="32")
    assert geotransformer(preset="paper").from_release({"model": {"encoder.weight": torch.zeros(1)}}, "x") is None


def test_the_estimate_does_not_depend_on_the_ground_truth() -> None:
    """The authors' demo ran the model in training mode, where ground-truth superpoint pairs replace the predicted
    ones. Ours runs in eval mode, and a pair carrying any ground truth gives the estimate of a pair with none."""
    from regbench.methods.geotransformer.model import make_pair

    rng = np.random.default_rng(0)
    source = structured_scene(rng, 800)
    T = se3.make_T(se3.rot_z(0.05), [0.8, -0.2, 0.0])
    target = (se3.apply(T, source) + rng.normal(0, 0.01, source.shape)).astype(np.float32)
    method = geotransformer(init_dim="8", fine_dim="16", hidden_dim="16", output_dim="16", blocks="1",
                            max_points="800", patch_points="12", superpoint_matches="48", checkpoint="random")
    assert not method.model.training
    src, tgt = method.prepare(source, target)
    device = method.device(method.model)
    with torch.inference_mode():
        plain = method.model(make_pair(src, tgt, method.config, device))[0]
        for T_gt in (T, se3.make_T(se3.rot_z(2.0), [30.0, 5.0, 1.0])):
            with_gt = method.model(make_pair(src, tgt, method.config, device, T_gt=T_gt))[0]
            assert torch.equal(with_gt, plain)


def test_the_side_by_side_script_skips_cleanly_without_the_authors_repositories(tmp_path) -> None:
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "scripts" / "check_learned_vs_authors.py"
    done = subprocess.run([sys.executable, str(script), "--geotransformer", str(tmp_path / "absent")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "geotransformer: skipped, the authors' repository is not there" in done.stdout
    assert "dcp: skipped" in done.stdout
