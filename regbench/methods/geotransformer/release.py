"""The authors' released GeoTransformer checkpoints (qinzheng93/GeoTransformer, ``geotransformer-kitti.pth.tar`` and
``geotransformer-3dmatch.pth.tar``) as regbench checkpoints of the ``paper`` / ``paper-3dmatch`` presets: the key
and layout mapping, written once.

Their file is a dict whose ``model`` entry is the state dict of their ``GeoTransformer`` module (a snapshot also
holds ``epoch``, ``iteration``, ``optimizer``, ...; only ``model`` is read). Their names -> ours:

    backbone.encoder{S}_{B}.                     backbone.encoders.{S-1}.{B-1}.
        (ConvBlock)      KPConv.* / norm.norm.*      conv.* / norm.norm.*
        (ResidualBlock)  unary1.mlp / unary1.norm    reduce.linear / reduce.norm
                         KPConv / norm_conv          conv.conv / conv.norm
                         unary2 / unary_shortcut     expand / shortcut       (mlp -> linear; norm.norm kept)
        KPConv.weights / bias / kernel_points        weights / bias / kernel (their kernel dispositions load)
    backbone.decoder{N}.mlp / norm               backbone.decoders.{N-1}.linear / norm; the last one (LastUnaryBlock)
                                                 is a plain Linear: decoders.{fine}.*
    transformer.embedding.proj_d / proj_a        transformer.embedding.proj_d / proj_a
    transformer.embedding.embedding.div_term     (dropped: the sinusoid's frequencies, checked to be ours)
    transformer.in_proj / out_proj               transformer.in_proj / out_proj
    transformer.transformer.layers.{I}.          transformer.layers.{I}.
        attention.attention.proj_{q,k,v,p}           {q,k,v,p}
        attention.linear / attention.norm            out / norm
        output.expand / output.squeeze / norm        ffn.net.0 / ffn.net.2 / ffn.norm
    optimal_transport.alpha                      sinkhorn.alpha

A state dict saved from ``DistributedDataParallel`` has every key prefixed by ``module.``; the prefix is removed.
"""

from __future__ import annotations

import math
import re
from typing import Any

from ...errors import ConfigError

RELEASE = "qinzheng93/GeoTransformer"
_RESIDUAL = {"unary1.mlp.": "reduce.linear.", "unary1.norm.": "reduce.norm.", "KPConv.": "conv.conv.",
             "norm_conv.": "conv.norm.", "unary2.mlp.": "expand.linear.", "unary2.norm.": "expand.norm.",
             "unary_shortcut.mlp.": "shortcut.linear.", "unary_shortcut.norm.": "shortcut.norm."}
_CONV = {"KPConv.": "conv.", "norm.": "norm."}
_KPCONV = {"weights": "weights", "bias": "bias", "kernel_points": "kernel"}
_ATTENTION = {"attention.attention.proj_q.": "q.", "attention.attention.proj_k.": "k.",
              "attention.attention.proj_v.": "v.", "attention.attention.proj_p.": "p.", "attention.linear.": "out.",
              "attention.norm.": "norm.", "output.expand.": "ffn.net.0.", "output.squeeze.": "ffn.net.2.",
              "output.norm.": "ffn.norm."}


def is_release(data: Any) -> bool:
    """Whether ``data`` (a file's content) is one of the authors' GeoTransformer checkpoints."""
    model = data.get("model") if isinstance(data, dict) else None
    return isinstance(model, dict) and any(isinstance(k, str) and _strip(k).startswith("backbone.encoder1_1.")
                                           for k in model)


def _strip(key: str) -> str:
    return key[len("module."):] if key.startswith("module.") else key


def _replace_prefix(rest: str, table: dict[str, str]) -> str | None:
    for theirs, ours in table.items():
        if rest.startswith(theirs):
            return ours + rest[len(theirs):]
    return None


def our_key(key: str, fine: int) -> str | None:
    """Our name of the authors' weight ``key`` (None: a key we do not map). ``fine``: our fine decoder index."""
    if m := re.fullmatch(r"backbone\.encoder(\d+)_(\d+)\.(.+)", key):
        stage, block, rest = int(m.group(1)) - 1, int(m.group(2)) - 1, m.group(3)
        mapped = _replace_prefix(rest, _CONV if (stage, block) == (0, 0) else _RESIDUAL)
        if mapped is not None and (k := re.fullmatch(r"(.*\.)?(conv\.)(weights|bias|kernel_points)", mapped)):
            mapped = (k.group(1) or "") + k.group(2) + _KPCONV[k.group(3)]
        return None if mapped is None else f"backbone.encoders.{stage}.{block}.{mapped}"
    if m := re.fullmatch(r"backbone\.decoder(\d+)\.(mlp|norm)\.(.+)", key):
        level = int(m.group(1)) - 1
        if level == fine:
            return f"backbone.decoders.{level}.{m.group(3)}" if m.group(2) == "mlp" else None
        return f"backbone.decoders.{level}.{'linear' if m.group(2) == 'mlp' else 'norm'}.{m.group(3)}"
    if m := re.fullmatch(r"transformer\.(embedding\.proj_[da]|in_proj|out_proj)\.(weight|bias)", key):
        return key
    if m := re.fullmatch(r"transformer\.transformer\.layers\.(\d+)\.(.+)", key):
        mapped = _replace_prefix(m.group(2), _ATTENTION)
        return None if mapped is None else f"transformer.layers.{m.group(1)}.{mapped}"
    if key == "optimal_transport.alpha":
        return "sinkhorn.alpha"
    return None


_RELEASES = {(5, 128): "their KITTI model: -o preset=paper", (4, 256): "their 3DMatch model: -o preset=paper-3dmatch"}


def _check_size(state: dict, config, origin: str) -> None:
    """The pyramid depth and transformer width of the file against the run's, named in one line."""
    stages = max((int(m.group(1)) for k in state if (m := re.match(r"backbone\.encoder(\d+)_", k))), default=0)
    in_proj = state.get("transformer.in_proj.weight")
    width = int(in_proj.shape[0]) if in_proj is not None and in_proj.dim() == 2 else 0
    if (stages, width) != (config.num_stages, config.hidden_dim):
        known = _RELEASES.get((stages, width), "not a configuration of theirs that regbench knows")
        raise ConfigError(f"{origin} is an authors' GeoTransformer with {stages} stages and transformer width "
                          f"{width} ({known}); this run has {config.num_stages} stages and hidden_dim="
                          f"{config.hidden_dim}")


def _check_div_term(state: dict, config, origin: str) -> None:
    import torch

    div = state.pop("transformer.embedding.embedding.div_term", None)
    if div is None:
        return
    d = config.hidden_dim
    ours = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    if div.shape != ours.shape or not torch.allclose(div.float(), ours, rtol=1e-5):
        raise ConfigError(f"{origin}: its structure embedding has {2 * div.numel()} channels with other "
                          f"frequencies than hidden_dim={d} gives")


def state_from_release(model_state: dict, config, expected: dict[str, tuple], origin: str) -> dict:
    """Our state dict from the authors' ``model`` state, checked name by name and shape by shape against
    ``expected`` (our model's names -> shapes); a file of another architecture is refused in one line."""
    if config.layers != "released":
        raise ConfigError(f"{origin} is an authors' GeoTransformer checkpoint ({RELEASE}); it loads into "
                          f"-o preset=paper (KITTI) or paper-3dmatch, not preset {config.preset!r}")
    state = {_strip(k): v for k, v in model_state.items()}
    _check_size(state, config, origin)
    _check_div_term(state, config, origin)
    out, unmapped = {}, []
    for key, value in state.items():
        ours = our_key(key, config.fine_stage - 1)
        if ours is None:
            unmapped.append(key)
        else:
            out[ours] = value
    if unmapped:
        raise ConfigError(f"{origin} has weights that the {config.preset!r} preset lacks (another architecture?): "
                          f"{sorted(unmapped)[:3]}")
    missing = [k for k in expected if k not in out]
    extra = [k for k in out if k not in expected]
    wrong = [f"{k} {tuple(out[k].shape)} (this run: {tuple(expected[k])})" for k in expected
             if k in out and tuple(out[k].shape) != tuple(expected[k])]
    if missing or extra or wrong:
        what = wrong[:2] or [f"missing {k}" for k in missing[:2]] or [f"unexpected {k}" for k in extra[:2]]
        raise ConfigError(f"{origin} was made for another configuration than preset {config.preset!r} "
                          f"({len(wrong)} shapes differ, {len(missing)} weights missing, {len(extra)} unexpected): "
                          + "; ".join(what))
    return out


def checkpoint_from_release(data: Any, config, fmt: str, origin: str, network=None) -> dict | None:
    """A regbench checkpoint (format ``fmt``) of ``config`` from the file content ``data``; None when ``data`` is
    not one of the authors' checkpoints. ``network`` builds our model (its names and shapes are the reference)."""
    if not is_release(data):
        return None
    import torch

    if network is None:
        from .model import GeoTransformerNet

        def network():
            return GeoTransformerNet(config)

    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in network().state_dict().items()}
    return {"format": fmt, "arch": config.arch(), "preset": config.preset,
            "state_dict": state_from_release(data["model"], config, expected, origin), "extra": {"release": RELEASE}}
