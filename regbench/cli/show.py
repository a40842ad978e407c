"""``regbench show``: one pair of a split before and after its perturbations, as a bird's-eye view and PLY files;
with a run folder, what its method did on stored pairs (:mod:`.show_run`).

The perturbed pair is exactly the one ``regbench run`` benchmarks with the same split, ``-s``, ``--perturb`` and
``--seed``: the perturbations draw from the pair's own stream, ``pair_seed(seed, pair_id)``, whose first spawned
child feeds the perturbations in the worker as here (regbench.engine.worker.PairEvaluator.evaluate).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
import numpy as np

from .. import config as cfg
from .. import se3
from ..core import Cloud, Pair
from ..errors import RegbenchError
from .options import complete_names, data_root_option, perturb_option, plugin_option, split_overrides_option

SOURCE_COLOUR, TARGET_COLOUR = "#e4572e", "#2e86ab"


@click.command()
@click.argument("targets", nargs=-1, metavar="[RUN_DIR [PAIR_ID|IDX ...]]")
@click.option("--split", "split", default=None, help="Split name or path to a split .toml (without RUN_DIR).",
              shell_complete=complete_names("splits"))
@click.option("--pair", "index", type=int, default=None, help="Pair index K (0-based, the `idx` of a run's rows).")
@perturb_option
@split_overrides_option()
@click.option("--seed", type=int, default=0, show_default=True, help="The run seed whose pair to show.")
@data_root_option()
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Image file (.png); with RUN_DIR, the folder of the images [default: RUN_DIR/show].")
@click.option("--save-clouds", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also write the clean and perturbed source and target as PLY files (and meta.json) here.")
@click.option("--extent", "extent_m", type=float, default=None,
              help="Half-width of the view in metres, around the target sensor [default: fit the clean pair].")
@click.option("--worst", type=int, default=None, metavar="N",
              help="With RUN_DIR: draw its N worst pairs (as the HTML report ranks them).")
@click.option("--clouds", type=click.Choice(["ply", "pcd"]), default=None,
              help="With RUN_DIR: also write target, source x estimate and source x ground truth (target frame).")
@click.option("--view", "open_view", is_flag=True,
              help="With RUN_DIR: also open an interactive Open3D window per pair (needs a display).")
@plugin_option("A Python file defining extra perturbations; repeatable.")
def show(targets, split, index, perturb, split_opts, seed, data_root, out, save_clouds, extent_m, worst, clouds,
         open_view, plugins) -> None:
    """Draw what a method did on pairs of a run (RUN_DIR PAIR_ID..., or RUN_DIR --worst N): the source moved by the
    estimate and by the ground truth over the target, with the pair's errors. Or, with --split and --pair, pair K
    of a split before and after its perturbations (bird's-eye view, ground truth applied).

    \b
    regbench show runs/icp-sim 00/000012-000013 --clouds ply
    regbench show runs/icp-sim --worst 5
    regbench show --split sim-noise --pair 12 --out pair12.png
    """
    from ..limits import EXTENT_M

    EXTENT_M.check(extent_m, "--extent")
    if targets:
        from .show_run import show_run

        if split or index is not None or perturb or split_opts or save_clouds:
            raise RegbenchError("with RUN_DIR the pair is the run's own: --split, --pair, --perturb, -s and "
                                "--save-clouds draw a split's pair instead (without RUN_DIR)")
        show_run(Path(targets[0]), tuple(targets[1:]), worst, out, clouds, extent_m, open_view)
        return
    if worst is not None or clouds or open_view:
        raise RegbenchError("--worst, --clouds and --view draw a run's pairs: give its folder (regbench show RUN_DIR)")
    if split is None or index is None or out is None:
        raise RegbenchError("give RUN_DIR (and pair ids), or --split, --pair and --out")
    from ..limits import check_seed
    from ..recipe import Recipe

    check_seed(seed)  # before any data is read or simulated
    recipe = Recipe(split=split, split_overrides=cfg.parse_assignments(split_opts, "-s"), seed=seed,
                    perturb=tuple(perturb), plugins=tuple(plugins), data_root=data_root)
    recipe.load_plugins()
    resolved = recipe.build_split()
    clean, perturbed = load_views(resolved, index, seed)
    chain = " -> ".join(_spec(p) for p in resolved.perturbations) or "no perturbations"
    title = f"{resolved.name} / {clean.pair_id} (pair {index}, seed {seed})\n{chain}"
    try:
        render(clean, perturbed, title, out, extent_m)
    except OSError as exc:
        raise RegbenchError(f"cannot write {out}: {exc}") from None
    click.echo(f"image written to {out}", err=True)
    for record in perturbed.meta.get("perturbations", []):
        click.echo(json.dumps(record, default=str))
    if save_clouds is not None:
        try:
            written = save_pair_clouds(clean, perturbed, save_clouds, {"split": resolved.name, "pair": index,
                                                                       "seed": seed, "chain": chain})
        except OSError as exc:
            raise RegbenchError(f"cannot write into {save_clouds}: {exc}") from None
        click.echo(f"{len(written)} files written to {save_clouds}/", err=True)


def load_views(split: Any, index: int, seed: int) -> tuple[Pair, Pair]:
    """(clean, perturbed) pair ``index`` of ``split``, perturbed with the runner's stream for ``seed``."""
    from ..split import pair_streams

    if index < 0:
        raise RegbenchError(f"--pair is a 0-based pair index, got {index}")
    specs = split.pairs(limit=index + 1)  # the limit spares refining the ground truth of later pairs
    if index >= len(specs):
        raise RegbenchError(f"--pair {index} is out of range: split {split.name!r} has {len(specs)} pairs"
                            + (f" (0..{len(specs) - 1})" if specs else ""))
    spec = specs[index]
    clean = split.clean().load_pair(spec, np.random.default_rng(0))
    data_stream, _ = pair_streams(seed, spec.pair_id)
    return clean, split.load_pair(spec, np.random.default_rng(data_stream))


def render(clean: Pair, perturbed: Pair, title: str, out: Path, extent_m: float | None = None) -> None:
    """Two bird's-eye panels, clean and perturbed, each with the target and the source moved by its ground truth."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .show_run import fit_extent, save_panels, style_panel

    extent = extent_m or fit_extent(clean)
    fig = Figure(figsize=(14, 7.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, pair, label in zip(axes, (clean, perturbed), ("clean", "perturbed")):
        source = se3.apply(pair.T_gt, pair.source.points)
        size = 0.6 if len(source) + len(pair.target) < 50_000 else 0.15
        ax.scatter(pair.target.points[:, 0], pair.target.points[:, 1], s=size, c=TARGET_COLOUR, alpha=0.6,
                   linewidths=0, rasterized=True, label=f"target ({len(pair.target)} points)")
        ax.scatter(source[:, 0], source[:, 1], s=size, c=SOURCE_COLOUR, alpha=0.6, linewidths=0,
                   rasterized=True, label=f"source x ground truth ({len(source)} points)")
        ax.plot(0, 0, marker="+", color="black", markersize=12, linestyle="none", label="target sensor")
        ax.plot(*pair.T_gt[:2, 3], marker="x", color="black", markersize=9, linestyle="none", label="source sensor")
        ax.set_title(f"{label} ({pair.gt_provenance} ground truth)")
        style_panel(ax)
    save_panels(fig, axes, extent, title, out)


def save_pair_clouds(clean: Pair, perturbed: Pair, folder: Path, about: dict[str, Any]) -> list[Path]:
    """Write {source,target}_{clean,perturbed}.ply (each in its own sensor frame, points in their original order
    where the perturbations kept them, attributes as PLY properties) and meta.json; returns the paths written."""
    import open3d as o3d

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for state, pair in (("clean", clean), ("perturbed", perturbed)):
        for side in ("source", "target"):
            cloud: Cloud = getattr(pair, side)
            path = folder / f"{side}_{state}.ply"
            if len(cloud) == 0:
                click.echo(f"warning: {side} ({state}) is empty; {path.name} not written", err=True)
                continue
            pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(cloud.points))
            for name, values in cloud.attrs.items():
                pcd.point[name] = o3d.core.Tensor(_ply_column(np.asarray(values)))
            if not o3d.t.io.write_point_cloud(str(path), pcd):
                raise RegbenchError(f"could not write {path}")
            written.append(path)
    counts = {f"{side}_{state}": len(getattr(pair, side))
              for state, pair in (("clean", clean), ("perturbed", perturbed)) for side in ("source", "target")}
    meta = {**about, "pair_id": clean.pair_id, "T_gt_clean": clean.T_gt.tolist(),
            "T_gt_perturbed": perturbed.T_gt.tolist(), "gt_provenance": perturbed.gt_provenance, "points": counts,
            "perturbations": perturbed.meta.get("perturbations", [])}
    (folder / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    return [*written, folder / "meta.json"]


def _ply_column(values: np.ndarray) -> np.ndarray:
    """An (N, 1) column in a type PLY stores: int32 for integers that fit, float32 for floats, else float64."""
    if values.dtype.kind in "biu" and (len(values) == 0 or (values.min() >= -2**31 and values.max() < 2**31)):
        return values.astype(np.int32).reshape(-1, 1)
    return values.astype(np.float32 if values.dtype.kind == "f" else np.float64).reshape(-1, 1)


def _spec(perturbation: Any) -> str:
    """``name:key=value,...`` with the parameters that differ from the defaults."""
    defaults = cfg.describe(type(perturbation.params))
    changed = {k: v for k, v in cfg.as_dict(perturbation.params).items() if defaults.get(k) != v}
    return perturbation.name + (":" + ",".join(f"{k}={v}" for k, v in changed.items()) if changed else "")
