"""The authors' released DCP (WangYueFt/dcp): their ``dcp_v1.t7`` loads into ``dcp -o preset=v1`` and our forward
pass gives their outputs; their files of another design are refused in one line; v2's key mapping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from regbench import config as config_mod  # noqa: E402
from regbench.errors import ConfigError  # noqa: E402
from regbench.registry import methods  # noqa: E402

from .conftest import missing  # noqa: E402

SHARED_DCP_V1 = Path(__file__).resolve().parents[2] / "shared" / "weights" / "dcp" / "dcp_v1.t7"
R_INPUT = np.array([[0.85286853, -0.49240388, -0.17364818],  # scipy Rotation.from_euler("zyx", [30, -10, 20], deg)
                    [0.41841204, 0.84349327, -0.33682409],
                    [0.31232456, 0.21461018, 0.92541658]])
T_INPUT = np.array([0.1, -0.2, 0.05])


def fixed_input(seed: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A table-like object inside the unit ball (the surfaces of three boxes, 1024 points) and its rigidly moved,
    shuffled copy: (source, target) float32 (1024, 3), seeded."""
    rng = np.random.default_rng(seed)
    boxes = [((-0.6, -0.4, 0.1), (0.6, 0.4, 0.2)), ((-0.55, -0.35, -0.5), (-0.45, -0.25, 0.1)),
             ((0.4, 0.2, -0.5), (0.55, 0.35, 0.1))]
    faces = []
    for lo, hi in boxes:
        lo, hi = np.array(lo), np.array(hi)
        p = rng.uniform(lo, hi, (600, 3))
        axis, side = rng.integers(0, 3, 600), rng.integers(0, 2, 600)
        p[np.arange(600), axis] = np.where(side, hi[axis], lo[axis])
        faces.append(p)
    source = np.concatenate(faces)[rng.permutation(1800)[:1024]].astype(np.float32)
    target = (source @ R_INPUT.T + T_INPUT).astype(np.float32)[rng.permutation(1024)]
    return source, target


def dcp(**overrides: str):
    cls = methods.get("dcp")
    return cls(config_mod.build(cls.Config, overrides))


@pytest.fixture(scope="module")
def dcp_v1_file() -> Path:
    if not SHARED_DCP_V1.is_file():
        missing("REGBENCH_REQUIRE_SHARED_DATA", f"the authors' DCP-v1 weights are missing at {SHARED_DCP_V1}")
    return SHARED_DCP_V1


def test_the_released_dcp_v1_gives_the_authors_outputs(dcp_v1_file) -> None:
    """Against the authors' code on CPU, produced from a folder holding their ``model.py`` and ``util.py``
    (WangYueFt/dcp @ bcd7def; ``device = torch.device('cuda')`` in ``get_graph_feature`` replaced by
    ``device = x.device``, the unused ``import h5py`` removed), with REPO this repository::

        python - AUTHORS_DIR REPO ../shared/weights/dcp/dcp_v1.t7 <<'EOF'
        import sys; from types import SimpleNamespace; import numpy as np, torch
        sys.path[:0] = sys.argv[1:3]
        from model import DCP; from tests.test_dcp_release import fixed_input
        net = DCP(SimpleNamespace(emb_dims=512, cycle=False, emb_nn="dgcnn", pointer="identity", head="svd"))
        net.load_state_dict(torch.load(sys.argv[3], map_location="cpu", weights_only=True), strict=False)
        net.eval()
        src, tgt = (torch.from_numpy(a).t()[None] for a in fixed_input())
        with torch.no_grad():
            R, t, _, _ = net(src, tgt); emb = net.emb_nn(src)[0]
        print(R[0].numpy(), t[0].numpy(), emb[:, :8].norm(dim=0).numpy(), float(emb.sum()))
        EOF

    They agree to ~1e-6 (float32 rounding in other summation orders). Their kNN ranks float32 distances from the
    expansion |a|^2 - 2ab + |b|^2, ours exact ones, so on an input where some point's 20th and 21st neighbours are
    that close to a tie (seeds 24, 28 and 29 of ``fixed_input``) one edge differs and the rotation moves by ~3e-5;
    this input (seed 30) has none.
    """
    R_theirs = np.array([[0.8541821, -0.4972723, -0.15196458],
                         [0.4382637, 0.84579355, -0.30423373],
                         [0.2798176, 0.19327025, 0.94039816]])
    t_theirs = np.array([0.10023227, -0.19805099, 0.04347848])
    norms_theirs = np.array([1.3085731, 0.8898949, 1.3637218, 1.118276, 0.7360282, 1.3001139, 1.1986109, 1.2899481])
    method = dcp(preset="v1", checkpoint=str(dcp_v1_file))
    source, target = fixed_input()
    estimate = method.register(source, target)
    assert estimate.info["weights"] == f"checkpoint {dcp_v1_file}"
    with torch.no_grad():
        embedding = method.model.embed(torch.from_numpy(source), torch.from_numpy(source))
    np.testing.assert_allclose(embedding[:8].norm(dim=1).numpy(), norms_theirs, rtol=1e-6)
    assert float(embedding.sum()) == pytest.approx(1865.1363525390625, rel=1e-6)
    np.testing.assert_allclose(estimate.T[:3, :3], R_theirs, atol=5e-6)
    np.testing.assert_allclose(estimate.T[:3, 3], t_theirs, atol=1e-6)
    # and what it computes is a registration: within a few degrees of the truth on this object
    angle = np.degrees(np.arccos(np.clip((np.trace(estimate.T[:3, :3].T @ R_INPUT) - 1) / 2, -1, 1)))
    assert angle < 5


# The state dict of the authors' DCP-v2 (their model.py with --emb_nn dgcnn --pointer transformer --head svd and
# the released widths), read from their code: every name with its shape. "E." / "D." stand for
# "pointer.model.encoder.layers.0." / "pointer.model.decoder.layers.0.".
AUTHORS_V2_KEYS = """
emb_nn.conv1.weight 64,6,1,1
emb_nn.conv2.weight 64,64,1,1
emb_nn.conv3.weight 128,64,1,1
emb_nn.conv4.weight 256,128,1,1
emb_nn.conv5.weight 512,512,1,1
emb_nn.bn1.* 64
emb_nn.bn2.* 64
emb_nn.bn3.* 128
emb_nn.bn4.* 256
emb_nn.bn5.* 512
E.self_attn.linears.{0,1,2,3}.weight 512,512
E.self_attn.linears.{0,1,2,3}.bias 512
E.feed_forward.w_1.weight 1024,512
E.feed_forward.w_1.bias 1024
E.feed_forward.w_2.weight 512,1024
E.feed_forward.w_2.bias 512
E.sublayer.{0,1}.norm.{a_2,b_2} 512
pointer.model.encoder.norm.{a_2,b_2} 512
D.self_attn.linears.{0,1,2,3}.weight 512,512
D.self_attn.linears.{0,1,2,3}.bias 512
D.src_attn.linears.{0,1,2,3}.weight 512,512
D.src_attn.linears.{0,1,2,3}.bias 512
D.feed_forward.w_1.weight 1024,512
D.feed_forward.w_1.bias 1024
D.feed_forward.w_2.weight 512,1024
D.feed_forward.w_2.bias 512
D.sublayer.{0,1,2}.norm.{a_2,b_2} 512
pointer.model.decoder.norm.{a_2,b_2} 512
head.reflect 3,3
"""


def authors_v2_state(seed: int = 0) -> dict:
    """A synthetic authors' DCP-v2 state dict: :data:`AUTHORS_V2_KEYS` filled with seeded random values (positive
    running variances, a count in ``num_batches_tracked``)."""
    import itertools
    import re

    g = torch.Generator().manual_seed(seed)
    state = {}
    for line in AUTHORS_V2_KEYS.strip().splitlines():
        pattern, shape = line.split()
        pattern = pattern.replace("E.", "pointer.model.encoder.layers.0.").replace("D.", "pointer.model.decoder"
                                                                                         ".layers.0.")
        pattern = pattern.replace(".*", ".{weight,bias,running_mean,running_var,num_batches_tracked}")
        parts = re.split(r"\{([^}]*)\}", pattern)
        choices = [p.split(",") if i % 2 else [p] for i, p in enumerate(parts)]
        for combo in itertools.product(*choices):
            name = "".join(combo)
            size = tuple(int(s) for s in shape.split(","))
            if name.endswith("num_batches_tracked"):
                state[name] = torch.tensor(1000)
            elif name.endswith("running_var"):
                state[name] = 0.5 + torch.rand(size, generator=g)
            else:
                state[name] = 0.2 * torch.randn(size, generator=g)
    return state


def authors_layer_norm(x, state, name):
    """Their LayerNorm: a_2 * (x - mean) / (std + 1e-6) + b_2 (unbiased std)."""
    return state[f"{name}.a_2"] * (x - x.mean(-1, keepdim=True)) / (x.std(-1, keepdim=True) + 1e-6) + \
        state[f"{name}.b_2"]


def authors_attention(q_in, kv_in, state, name, heads=4):
    """Their MultiHeadedAttention from the raw weights: four Linears, heads split from the channel dimension."""
    def proj(x, j):
        return x @ state[f"{name}.linears.{j}.weight"].t() + state[f"{name}.linears.{j}.bias"]

    n, d = q_in.shape
    q, k, v = (proj(x, j).view(len(x), heads, d // heads).transpose(0, 1) for j, x in enumerate((q_in, kv_in, kv_in)))
    attended = torch.softmax(q @ k.transpose(1, 2) / (d // heads) ** 0.5, dim=-1) @ v
    return proj(attended.transpose(0, 1).reshape(n, d), 3)


def authors_phi(a, b, state):
    """Their pointer's phi(a, b) = Decoder(a, Encoder(b)) written out from the raw weights, one block each."""
    def ffn(x, layer):
        hidden = torch.relu(x @ state[f"{layer}.feed_forward.w_1.weight"].t() + state[f"{layer}.feed_forward.w_1.bias"])
        return hidden @ state[f"{layer}.feed_forward.w_2.weight"].t() + state[f"{layer}.feed_forward.w_2.bias"]

    enc, dec = "pointer.model.encoder.layers.0", "pointer.model.decoder.layers.0"
    h = authors_layer_norm(b, state, f"{enc}.sublayer.0.norm")
    m = b + authors_attention(h, h, state, f"{enc}.self_attn")
    m = m + ffn(authors_layer_norm(m, state, f"{enc}.sublayer.1.norm"), enc)
    m = authors_layer_norm(m, state, "pointer.model.encoder.norm")
    h = authors_layer_norm(a, state, f"{dec}.sublayer.0.norm")
    x = a + authors_attention(h, h, state, f"{dec}.self_attn")
    x = x + authors_attention(authors_layer_norm(x, state, f"{dec}.sublayer.1.norm"), m, state, f"{dec}.src_attn")
    x = x + ffn(authors_layer_norm(x, state, f"{dec}.sublayer.2.norm"), dec)
    return authors_layer_norm(x, state, "pointer.model.decoder.norm")


def test_the_v2_key_mapping_gives_the_authors_pointer_and_embedding(tmp_path) -> None:
    """A synthetic state dict with the authors' v2 names and shapes, saved as they save it, loads into preset v2;
    the pointer and the BatchNorm DGCNN then compute what the raw weights compute (written out above)."""
    state = authors_v2_state()
    path = tmp_path / "dcp_v2.t7"
    torch.save({f"module.{k}": v for k, v in state.items()}, path)  # as saved from nn.DataParallel
    method = dcp(preset="v2", checkpoint=str(path))
    net = method.model
    g = torch.Generator().manual_seed(1)
    fx, fy = torch.randn(40, 512, generator=g), torch.randn(30, 512, generator=g)
    with torch.no_grad():
        px, py = net.pointer(fx, fy)
        np.testing.assert_allclose(px.numpy(), (fx + authors_phi(fx, fy, state)).numpy(), atol=2e-5)
        np.testing.assert_allclose(py.numpy(), (fy + authors_phi(fy, fx, state)).numpy(), atol=2e-5)
        # the first edge convolution: 1x1 conv on cat(neighbour, centre), BatchNorm with running statistics, ReLU
        points = torch.randn(64, 3, generator=g)
        layer = net.embed.convs[0]
        edge = torch.cat([points[:5], points[:1].expand(5, 3)], dim=1)
        bn = {k: state[f"emb_nn.bn1.{k}"] for k in ("weight", "bias", "running_mean", "running_var")}
        expected = torch.relu((edge @ state["emb_nn.conv1.weight"][:, :, 0, 0].t() - bn["running_mean"]) /
                              torch.sqrt(bn["running_var"] + 1e-5) * bn["weight"] + bn["bias"])
        np.testing.assert_allclose(layer(edge).numpy(), expected.numpy(), atol=1e-5)
    source, target = fixed_input()
    assert np.isfinite(method.register(source, target).T).all()


def test_release_files_of_another_architecture_are_refused_in_one_line(tmp_path) -> None:
    state = authors_v2_state()
    v2 = tmp_path / "dcp_v2.t7"
    torch.save(state, v2)
    v1 = tmp_path / "dcp_v1.t7"
    torch.save({k: v for k, v in state.items() if not k.startswith("pointer.")}, v1)
    cases = [({"preset": "v1", "checkpoint": str(v2)}, "DCP-v2 state dict (with transformer weights); use -o preset=v2"),
             ({"preset": "v2", "checkpoint": str(v1)}, "use -o preset=v1"),
             ({"preset": "mini", "checkpoint": str(v1)}, "it loads into -o preset=v1, not preset 'mini'"),
             ({"preset": "v2", "ff_dims": "512", "checkpoint": str(v2)}, "ff_dims=1024 (this run: 512)"),
             ({"preset": "v2", "blocks": "2", "checkpoint": str(v2)}, "blocks=1 (this run: 2)")]
    for overrides, message in cases:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
            _ = dcp(**overrides).model
        assert "\n" not in str(info.value)
    pointnet = tmp_path / "dcp_pointnet.t7"
    torch.save({"emb_nn.conv1.weight": torch.zeros(64, 3, 1), "head.reflect": torch.eye(3)}, pointnet)
    with pytest.raises(ConfigError, match="another design"):
        _ = dcp(preset="v1", checkpoint=str(pointnet)).model


def test_the_released_presets_take_the_clouds_as_given() -> None:
    config = dcp(preset="v1").config
    assert (config.scale, config.max_range, config.voxel_size, config.num_points) == (1.0, 0.0, 0.0, 1024)
    assert (config.pointer, config.layers, dcp(preset="v2").config.pointer) == ("identity", "released", "transformer")
    from regbench.methods.dcp.method import sample_cloud

    source, _ = fixed_input()
    np.testing.assert_array_equal(sample_cloud(source, config, np.random.default_rng(0)), source)
