"""Side by side: regbench's learned baselines against the authors' own code, same weights, same pair.

    python scripts/check_learned_vs_authors.py --geotransformer PATH/GeoTransformer [--ext PATH/ext.so]
                                               --dcp PATH/dcp [--kitti ROOT] [--seed 0]

For each repository given (a checkout of qinzheng93/GeoTransformer, of WangYueFt/dcp; a part whose path is absent
is skipped with a line saying so):

1. build the authors' model from their own code and configuration (GeoTransformer: the KITTI experiment; DCP: v2)
   and fill it with seeded random weights: every parameter and buffer, so that no mis-mapped normalisation or
   bias can hide behind its default initial value;
2. save them in the authors' release format (GeoTransformer: ``{"model": state_dict}`` as ``.pth.tar``; DCP: the
   bare state dict as ``.t7``), load that file into regbench (``-o preset=paper`` / ``-o preset=v2``, read with
   ``weights_only=True`` through the release key mapping);
3. run both on the same pair (GeoTransformer: one KITTI pair from ``--kitti``, else a synthetic street; both
   networks get regbench's voxel pyramid, converted to the authors' stacked layout; DCP: an object in the unit
   ball) and print, per stage, the largest difference: backbone features, transformer features, coarse (superpoint)
   correspondences, fine (point) correspondences, the final transform.

Nothing of the authors' code is copied here: it is imported from the path given. The GeoTransformer CPU
extension must be built there (their ``setup.py`` builds it as a CUDA extension; a plain C++ build of the CPU
sources with ``torch.utils.cpp_extension.load`` works; pass the resulting ``.so`` with ``--ext``). Their code
calls ``.cuda()`` on new tensors: on a machine without CUDA this script makes ``Tensor.cuda`` return the tensor
itself, for this process only. Their Python dependencies ``einops`` and ``easydict`` must be importable.
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import sys
import tempfile
import types
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _cpu_only_cuda() -> None:
    import torch

    if not torch.cuda.is_available():
        torch.Tensor.cuda = lambda self, *args, **kwargs: self  # their code places new tensors with .cuda()


def _stub(name: str, **attrs) -> None:
    """An importable placeholder for a debugging module their code imports but never calls (ipdb)."""
    if importlib.util.find_spec(name) is None:
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        sys.modules[name] = module


class _TorchOnCPU:
    """``torch`` as one module of theirs sees it: ``torch.device('cuda')`` gives the CPU."""

    def __getattr__(self, name):
        import torch

        if name == "device":
            return lambda kind, *a: torch.device("cpu" if kind == "cuda" else kind, *a)
        return getattr(torch, name)


def randomise(model, seed: int) -> None:
    """Seeded random values in every floating parameter and buffer (positive where a scale or variance is)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, tensor in list(model.named_parameters()) + list(model.named_buffers()):
            if not tensor.is_floating_point() or name.endswith(("kernel_points", "div_term", "reflect")):
                continue
            noise = torch.randn(tensor.shape, generator=g)
            if name.endswith(("running_var", "norm.weight", "a_2")) or ".bn" in name and name.endswith("weight"):
                tensor.copy_(0.5 + torch.rand(tensor.shape, generator=g))
            elif tensor.dim() >= 2:
                fan_in = tensor.shape[0] * tensor.shape[1] if name.endswith("weights") else tensor.shape[1]
                tensor.copy_(noise * fan_in ** -0.5)  # KPConv (K, C_in, C_out); Linear / Conv (C_out, C_in, ...)
            else:
                tensor.copy_(0.1 * noise)


def report(rows: list[tuple[str, str, str]]) -> None:
    width = max(len(r[0]) for r in rows)
    for what, value, note in rows:
        print(f"  {what:<{width}}  {value:<14} {note}")


def max_diff(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max()) if a.size else 0.0


# GeoTransformer


def kitti_pair(root: Path | None, seed: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(source, target, what): scans 5 and 0 of the first KITTI sequence under ``root``, else a synthetic street
    (a scan and a moved, noisy copy)."""
    sequences = sorted(glob.glob(str(root / "sequences" / "*" / "velodyne"))) if root is not None else []
    scans = sorted(glob.glob(str(Path(sequences[0]) / "*.bin"))) if sequences else []
    if len(scans) > 5:
        read = [np.fromfile(p, dtype=np.float32).reshape(-1, 4)[:, :3] for p in (scans[5], scans[0])]
        return read[0], read[1], f"KITTI {Path(scans[5]).parts[-3]} scans {Path(scans[5]).stem} -> {Path(scans[0]).stem}"
    from regbench import se3

    rng = np.random.default_rng(seed)
    ground = np.c_[rng.uniform(-40, 40, (20000, 2)), np.full(20000, -1.7)]
    walls = np.c_[rng.uniform(-40, 40, 8000), np.repeat([-8.0, 9.0], 4000), rng.uniform(-1.7, 4, 8000)]
    boxes = np.concatenate([c + rng.uniform(-1, 1, (600, 3)) for c in rng.uniform([-30, -6, -1], [30, 6, 1], (12, 3))])
    source = np.concatenate([ground, walls[:, [0, 1, 2]], boxes]).astype(np.float32)
    T = se3.make_T(se3.rot_z(0.03), [1.2, 0.1, 0.0])
    return source, (se3.apply(T, source) + rng.normal(0, 0.02, source.shape)).astype(np.float32), "synthetic street"


def stacked(target, source, device="cpu") -> dict:
    """The authors' stacked data_dict (reference = our target first, then the source) from our two pyramids."""
    import torch

    def stack_points(level):
        return torch.as_tensor(np.concatenate([target.points[level], source.points[level]]), device=device)

    def stack_index(tables_t, tables_s, level_t, level_s):
        nt, ns = len(level_t), len(level_s)
        t = np.where(tables_t >= nt, nt + ns, tables_t)
        s = np.where(tables_s >= ns, nt + ns, tables_s + nt)
        return torch.as_tensor(np.concatenate([t, s]), device=device)

    levels = len(target.points)
    points = [stack_points(i) for i in range(levels)]
    lengths = [torch.tensor([len(target.points[i]), len(source.points[i])]) for i in range(levels)]
    neighbors = [stack_index(target.neighbors[i], source.neighbors[i], target.points[i], source.points[i])
                 for i in range(levels)]
    subsampling = [stack_index(target.subsampling[i], source.subsampling[i], target.points[i], source.points[i])
                   for i in range(levels - 1)]
    upsampling = [stack_index(target.upsampling[i], source.upsampling[i], target.points[i + 1],
                              source.points[i + 1]) for i in range(levels - 1)]
    return {"points": points, "lengths": lengths, "neighbors": neighbors, "subsampling": subsampling,
            "upsampling": upsampling, "features": torch.ones(len(points[0]), 1, device=device),
            "transform": torch.eye(4, device=device)}


def check_geotransformer(repo: Path, ext: Path | None, kitti: Path | None, seed: int, max_points: int) -> None:
    import torch

    from regbench import config as config_mod
    from regbench.methods.geotransformer.model import make_pair
    from regbench.methods.nn import matching
    from regbench.methods.nn.lgr import local_to_global
    from regbench.registry import methods

    sys.path.insert(0, str(repo))
    if ext is not None:
        spec = importlib.util.spec_from_file_location(ext.name.split(".")[0], ext)  # the name it was built with
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules["geotransformer.ext"] = module
    _stub("ipdb", set_trace=lambda *a, **k: None)
    _cpu_only_cuda()
    experiment = next(iter(sorted((repo / "experiments").glob("geotransformer.kitti.*"))))
    sys.path.insert(0, str(experiment))
    from config import make_cfg  # their experiment's config.py
    from model import create_model  # their experiment's model.py

    cfg = make_cfg()
    torch.manual_seed(seed)
    theirs = create_model(cfg)
    randomise(theirs, seed)
    theirs.eval()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "geotransformer-kitti-random.pth.tar"
        torch.save({"model": theirs.state_dict()}, path)
        cls = methods.get("geotransformer")
        options = {"preset": "paper", "checkpoint": str(path)}
        ours_method = cls(config_mod.build(cls.Config, {**options, **({"max_points": str(max_points)} if max_points
                                                                       else {})}))
        ours = ours_method.model
    source, target, what = kitti_pair(kitti, seed)
    src, tgt = ours_method.prepare(source, target)
    print(f"geotransformer (KITTI configuration, seeded random weights, seed {seed}) on {what}: "
          f"{len(src.points[0])} / {len(tgt.points[0])} points, {len(src.patches)} / {len(tgt.patches)} superpoints")

    captured: dict = {}
    theirs.backbone.register_forward_hook(lambda m, i, o: captured.__setitem__("backbone", o))
    theirs.transformer.register_forward_hook(lambda m, i, o: captured.__setitem__("transformer", o))
    theirs.fine_matching.register_forward_pre_hook(lambda m, i: captured.__setitem__("fine_inputs", i))
    with torch.no_grad():
        out = theirs(stacked(tgt, src))
        pair = make_pair(src, tgt, ours_method.config, "cpu")
        fs, ft, ds, dt = ours.encode(pair)
        cs, _, ct, _ = ours.features(pair)
        rows, cols = ours._match_superpoints(pair, fs, ft)
        sp, tp, sm, tm, log_assign = ours._match_points(pair, ds, dt, rows, cols)
        corr, probs = matching.mutual_topk(log_assign, sm, tm, ours_method.config.point_topk,
                                           ours_method.config.point_threshold)
        b, m, n = corr.shape
        result = local_to_global(sp[:, :, None].expand(b, m, n, 3).reshape(b, m * n, 3),
                                 tp[:, None].expand(b, m, n, 3).reshape(b, m * n, 3),
                                 (probs * corr).reshape(b, m * n), ours_method.config.lgr_acceptance_radius,
                                 ours_method.config.lgr_refine_steps, ours_method.config.lgr_min_correspondences)
    nt_c, nt_f = len(tgt.points[-1]), len(tgt.points[1])
    feats = captured["backbone"]
    coarse_t, coarse_s = feats[-1][:nt_c], feats[-1][nt_c:]
    fine_t, fine_s = feats[0][:nt_f], feats[0][nt_f:]
    tr_t, tr_s = (x[0] for x in captured["transformer"])
    scale = float(np.abs(coarse_t.numpy()).max())
    rows_out = [("backbone, superpoint features", f"{max(max_diff(cs, coarse_s), max_diff(ct, coarse_t)):.2e}",
                 f"(largest |value| {scale:.2e})"),
                ("backbone, point features", f"{max(max_diff(ds, fine_s), max_diff(dt, fine_t)):.2e}", ""),
                ("transformer features", f"{max(max_diff(fs, tr_s), max_diff(ft, tr_t)):.2e}", "")]
    theirs_pairs = set(zip(out["src_node_corr_indices"].tolist(), out["ref_node_corr_indices"].tolist()))
    ours_pairs = set(zip(rows.tolist(), cols.tolist()))
    rows_out.append(("coarse correspondences", f"{len(ours_pairs & theirs_pairs)}/{len(theirs_pairs)} shared",
                     f"(ours {len(ours_pairs)})"))
    bi, ri, ci = torch.nonzero(corr, as_tuple=True)
    ours_fine = {tuple(np.round(np.r_[sp[bi, ri].numpy()[k], tp[bi, ci].numpy()[k]], 4)) for k in range(len(bi))}
    theirs_fine = {tuple(np.round(np.r_[s, r], 4)) for s, r in zip(out["src_corr_points"].numpy(),
                                                                   out["ref_corr_points"].numpy())}
    rows_out.append(("fine correspondences", f"{len(ours_fine & theirs_fine)}/{len(theirs_fine)} shared",
                     f"(ours {len(ours_fine)})"))
    T_theirs = out["estimated_transform"].double().numpy()
    T_ours = result.T.numpy()
    rows_out.append(("final transform, rotation", f"{max_diff(T_ours[:3, :3], T_theirs[:3, :3]):.2e}", ""))
    rows_out.append(("final transform, translation", f"{max_diff(T_ours[:3, 3], T_theirs[:3, 3]):.2e}", "m"))
    theirs.fine_matching.procrustes.eps = 0.0  # their Procrustes divides the weights by (sum + 1e-5)
    with torch.no_grad():
        T_no_eps = theirs.fine_matching(*captured["fine_inputs"])[3].double().numpy()
    rows_out.append(("  the same, their Procrustes eps 0", f"{max_diff(T_ours[:3, 3], T_no_eps[:3, 3]):.2e}",
                     f"m (rotation {max_diff(T_ours[:3, :3], T_no_eps[:3, :3]):.2e})"))
    report(rows_out)


# DCP


def check_dcp(repo: Path, seed: int) -> None:
    import torch

    from regbench import config as config_mod
    from regbench.registry import methods

    _stub("h5py")  # their model.py imports it for the data loader only
    sys.path.insert(0, str(repo))  # for their util.py
    spec = importlib.util.spec_from_file_location("authors_dcp_model", repo / "model.py")
    dcp_model = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dcp_model)
    if not torch.cuda.is_available():  # their get_graph_feature builds an index on torch.device('cuda')
        dcp_model.torch = _TorchOnCPU()
    args = types.SimpleNamespace(emb_dims=512, cycle=False, emb_nn="dgcnn", pointer="transformer", head="svd",
                                 n_blocks=1, dropout=0.0, ff_dims=1024, n_heads=4)
    torch.manual_seed(seed)
    theirs = dcp_model.DCP(args)
    randomise(theirs, seed)
    theirs.eval()
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(1024, 3))
    x = (x / np.linalg.norm(x, axis=1, keepdims=True) * rng.uniform(0.6, 1.0, (1024, 1))).astype(np.float32)
    from regbench import se3

    T = se3.make_T(se3.rot_z(0.5), [0.1, -0.2, 0.1])
    y = se3.apply(T, x).astype(np.float32)[rng.permutation(1024)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "dcp_v2-random.t7"
        torch.save(theirs.state_dict(), path)
        cls = methods.get("dcp")
        ours_method = cls(config_mod.build(cls.Config, {"preset": "v2", "checkpoint": str(path)}))
        ours = ours_method.model
    with torch.no_grad():
        src, tgt = torch.from_numpy(x).t()[None], torch.from_numpy(y).t()[None]
        R, t, _, _ = theirs(src, tgt)
        e_s, e_t = theirs.emb_nn(src), theirs.emb_nn(tgt)
        p_s, p_t = theirs.pointer(e_s, e_t)
        px, py = ours.embeddings(torch.from_numpy(x), torch.from_numpy(y))
    estimate = ours_method.register(x, y)
    print(f"dcp v2 (released configuration, seeded random weights, seed {seed}) on an object of 1024 points")
    report([("embedding + pointer, source", f"{max_diff(px, (e_s + p_s)[0].t()):.2e}", ""),
            ("embedding + pointer, target", f"{max_diff(py, (e_t + p_t)[0].t()):.2e}", ""),
            ("final transform, rotation", f"{max_diff(estimate.T[:3, :3], R[0]):.2e}", ""),
            ("final transform, translation", f"{max_diff(estimate.T[:3, 3], t[0]):.2e}", "")])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--geotransformer", type=Path, help="checkout of qinzheng93/GeoTransformer")
    parser.add_argument("--ext", type=Path, help="their CPU extension built as a plain C++ extension (.so)")
    parser.add_argument("--dcp", type=Path, help="checkout of WangYueFt/dcp")
    parser.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti",
                        help="a KITTI odometry root for the GeoTransformer pair (default: ../shared/data/kitti)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-points", type=int, default=0,
                        help="GeoTransformer: fewer points per cloud than the paper preset's 30000 (faster)")
    args = parser.parse_args()
    for name, path, check in (("geotransformer", args.geotransformer,
                               lambda p: check_geotransformer(p, args.ext, args.kitti, args.seed, args.max_points)),
                              ("dcp", args.dcp, lambda p: check_dcp(p, args.seed))):
        if path is None or not path.is_dir():
            print(f"{name}: skipped, the authors' repository is not there ({path})")
            continue
        check(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
