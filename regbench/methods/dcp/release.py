"""The authors' released DCP state dicts (WangYueFt/dcp, ``pretrained/dcp_v1.t7`` / ``dcp_v2.t7``) as regbench
checkpoints of the ``v1`` / ``v2`` presets: the key and layout mapping, written once.

Their file is a flat state dict of their ``DCP`` module (``emb_nn`` DGCNN, ``pointer`` transformer in v2 only,
``head`` SVD); ours names the same weights differently:

    emb_nn.conv{1-4}.weight (O, I, 1, 1)         embed.convs.{0-3}.net.0.weight (O, I)   1x1 conv = Linear
    emb_nn.conv5.weight                          embed.out.net.0.weight
    emb_nn.bn{1-4}.* / bn5.*                     embed.convs.{0-3}.net.1.* / embed.out.net.1.*
    pointer.model.{encoder,decoder}.layers.J.    pointer.{encoder,decoder}.J.
        self_attn / src_attn .linears.{0,1,2}        attn.{0,1}.in_proj_{weight,bias} (q, k, v stacked)
        self_attn / src_attn .linears.3              attn.{0,1}.out_proj.*
        feed_forward.w_1 / w_2                       ffn.0 / ffn.2
        sublayer.S.norm.a_2 / b_2                    norms.S.weight / bias
    pointer.model.encoder.norm / decoder.norm    pointer.enc_norm / dec_norm (a_2 / b_2 -> weight / bias)
    head.reflect                                 (dropped: the constant diag(1, 1, -1) of their reflection fix)

A file saved from ``nn.DataParallel`` has every key prefixed by ``module.``; the prefix is removed. The number of
attention heads is not in the weights: it is the preset's (4, the released configuration).
"""

from __future__ import annotations

import re
from typing import Any

from ...errors import ConfigError

RELEASE = "WangYueFt/dcp"
_BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


def is_release(data: Any) -> bool:
    """Whether ``data`` (a file's content) is a state dict of the authors' DCP module."""
    return isinstance(data, dict) and any(isinstance(k, str) and _strip(k).startswith("emb_nn.") for k in data)


def _strip(key: str) -> str:
    return key[len("module."):] if key.startswith("module.") else key


def _map_embedding(state: dict, out: dict) -> None:
    for i in range(1, 6):
        ours = f"embed.convs.{i - 1}" if i < 5 else "embed.out"
        out[f"{ours}.net.0.weight"] = state.pop(f"emb_nn.conv{i}.weight")[:, :, 0, 0]
        for name in _BN:
            out[f"{ours}.net.1.{name}"] = state.pop(f"emb_nn.bn{i}.{name}")


def _map_attention(state: dict, theirs: str, ours: str, out: dict) -> None:
    import torch

    for kind in ("weight", "bias"):
        out[f"{ours}.in_proj_{kind}"] = torch.cat([state.pop(f"{theirs}.linears.{j}.{kind}") for j in range(3)])
        out[f"{ours}.out_proj.{kind}"] = state.pop(f"{theirs}.linears.3.{kind}")


def _map_norm(state: dict, theirs: str, ours: str, out: dict) -> None:
    out[f"{ours}.weight"], out[f"{ours}.bias"] = state.pop(f"{theirs}.a_2"), state.pop(f"{theirs}.b_2")


def _map_pointer(state: dict, blocks: int, out: dict) -> None:
    for part, attns in (("encoder", ("self_attn",)), ("decoder", ("self_attn", "src_attn"))):
        for j in range(blocks):
            theirs, ours = f"pointer.model.{part}.layers.{j}", f"pointer.{part}.{j}"
            for a, name in enumerate(attns):
                _map_attention(state, f"{theirs}.{name}", f"{ours}.attn.{a}", out)
            for s in range(len(attns) + 1):
                _map_norm(state, f"{theirs}.sublayer.{s}.norm", f"{ours}.norms.{s}", out)
            for w, index in (("w_1", 0), ("w_2", 2)):
                for kind in ("weight", "bias"):
                    out[f"{ours}.ffn.{index}.{kind}"] = state.pop(f"{theirs}.feed_forward.{w}.{kind}")
        _map_norm(state, f"pointer.model.{part}.norm", f"pointer.{part[:3]}_norm", out)


def _check_fits(state: dict, config, origin: str) -> None:
    """One line saying why the release file ``origin`` does not fit ``config`` (nothing when it does)."""
    v2 = any(k.startswith("pointer.") for k in state)
    name = "DCP-v2" if v2 else "DCP-v1"
    if config.layers != "released":
        raise ConfigError(f"{origin} is the authors' {name} state dict ({RELEASE}); it loads into "
                          f"-o preset={'v2' if v2 else 'v1'}, not preset {config.preset!r}")
    conv1, conv5 = state.get("emb_nn.conv1.weight"), state.get("emb_nn.conv5.weight")
    if conv1 is None or conv5 is None or conv1.dim() != 4 or any(k.startswith("head.") and k != "head.reflect"
                                                                 for k in state):
        raise ConfigError(f"{origin} is an authors' DCP file of another design (only the DGCNN embedding with "
                          "the SVD head, as released, is supported)")
    if v2 != (config.pointer == "transformer"):
        raise ConfigError(f"{origin} is the authors' {name} state dict "
                          f"({'with' if v2 else 'without'} transformer weights); use -o preset={'v2' if v2 else 'v1'}")
    width = config.emb_dims // 8
    found = {"emb_dims": conv5.shape[0],
             "DGCNN widths": tuple(state[f"emb_nn.conv{i}.weight"].shape[0] for i in range(1, 5) if
                                   f"emb_nn.conv{i}.weight" in state)}
    wanted = {"emb_dims": config.emb_dims, "DGCNN widths": (width, width, 2 * width, 4 * width)}
    if v2:
        layers = {int(m.group(1)) for k in state if (m := re.match(r"pointer\.model\.encoder\.layers\.(\d+)\.", k))}
        found["blocks"] = len(layers)
        found["ff_dims"] = state["pointer.model.encoder.layers.0.feed_forward.w_1.weight"].shape[0]
        wanted["blocks"], wanted["ff_dims"] = config.blocks, config.ff_dims
    diffs = [f"{k}={found[k]} (this run: {wanted[k]})" for k in found if found[k] != wanted[k]]
    if diffs:
        raise ConfigError(f"{origin} ({name} state dict) was made for another configuration: " + ", ".join(diffs))


def state_from_release(data: dict, config, origin: str) -> dict:
    """Our ``DCPNet`` state dict from the authors' state dict ``data``, refused in one line when it does not fit."""
    state = {_strip(k): v for k, v in data.items()}
    _check_fits(state, config, origin)
    out: dict = {}
    try:
        _map_embedding(state, out)
        if config.pointer == "transformer":
            _map_pointer(state, config.blocks, out)
    except KeyError as exc:
        raise ConfigError(f"{origin} lacks the authors' DCP weight {exc.args[0]!r}") from None
    state.pop("head.reflect", None)
    if state:
        raise ConfigError(f"{origin} has weights the authors' released DCP does not: {sorted(state)[:5]}")
    return out


def checkpoint_from_release(data: Any, config, fmt: str, origin: str) -> dict | None:
    """A regbench checkpoint (format ``fmt``) of ``config`` from the file content ``data``; None when ``data`` is
    not the authors' DCP state dict."""
    if not is_release(data):
        return None
    return {"format": fmt, "arch": config.arch(), "preset": config.preset,
            "state_dict": state_from_release(data, config, origin), "extra": {"release": RELEASE}}
