"""``regbench show RUN_DIR PAIR_ID``: what a method did on one stored pair. The source moved by the stored estimate
and by the ground truth, each over the target, as a bird's-eye PNG (the pair's errors in the title), the three
clouds as PLY or PCD for any viewer, and optionally an Open3D window.

The pair is rebuilt from the run's recipe (recorded with every run; older runs: their ``regbench run`` command)
and checked to be the run's split before anything is drawn: the scans are read and perturbed exactly as the run
did (the pair's own random stream), so the estimate is drawn on the clouds it was computed from.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import click
import numpy as np

from .. import se3
from ..core import Pair
from ..errors import RegbenchError

EST_COLOUR, GT_COLOUR, TARGET_COLOUR = "#e4572e", "#17a34a", "#2e86ab"


def run_recipe(meta: dict[str, Any]):
    """The recipe a run was made with: recorded in its metadata, else parsed from its ``regbench run`` command."""
    from ..recipe import Recipe

    record = meta.get("recipe")
    if record:
        return Recipe(**record)
    command = [str(w) for w in meta.get("command") or []]
    if command[1:2] != ["run"]:
        raise RegbenchError(f"run {meta.get('run_id')} records no recipe and was not made by `regbench run` "
                            f"({' '.join(command[:3]) or 'no command'}): draw its pairs with "
                            f"`regbench show --split ... --pair K` instead")
    from .run import run as run_command

    params = run_command.make_context("run", command[2:], resilient_parsing=True).params
    overrides = [tuple(o.split("=", 1)) for o in params.get("split_opts") or () if "=" in o]
    if params.get("gt_refine"):
        overrides.append(("gt.refine", params["gt_refine"]))
    return Recipe(meta["method"], (), params["split"], overrides, int(meta.get("seed", 0)),
                  tuple(params.get("perturb") or ()), tuple(params.get("plugins") or ()),
                  meta.get("data_root") or params.get("data_root"))


def rebuild_split(run_dir: Path, meta: dict[str, Any]):
    """The run's split, rebuilt from its recipe and checked against the resolved split the run recorded."""
    recipe = run_recipe(meta)
    split = recipe.build_split()
    recorded = meta.get("split_config")
    if recorded is not None and json.loads(json.dumps(split.resolved(), default=str)) != recorded:
        raise RegbenchError(f"the split rebuilt for {run_dir} differs from the one the run recorded (the split file "
                            f"or the code changed since?): its pairs cannot be drawn as they were evaluated")
    return split


def stored_pairs(df, pair_ids: tuple[str, ...], worst: int | None, thresholds) -> list[dict[str, Any]]:
    """The rows to draw: the named pairs (by pair id, or by idx), else the ``worst`` ranked as the HTML report
    ranks them (furthest past the recall thresholds)."""
    if worst is not None:
        from ..reports.html import worst_pairs
        from ..reports.tables import Run

        return worst_pairs(Run({"run_id": "", "method": "", "split": ""}, df), thresholds, worst).to_dict("records")
    by_id = {str(p): k for k, p in enumerate(df["pair_id"])}
    rows = []
    for wanted in pair_ids:
        k = by_id.get(wanted)
        if k is None and wanted.isdigit() and (df["idx"] == int(wanted)).any():
            k = int(np.flatnonzero(df["idx"].to_numpy() == int(wanted))[0])
        if k is None:
            close = [p for p in by_id if wanted in p][:3] or list(by_id)[:3]
            raise RegbenchError(f"the run has no pair {wanted!r} (pairs are named like {', '.join(close)}; "
                                f"or give its idx)")
        rows.append(df.iloc[k].to_dict())
    return rows


def load_evaluated(split, row: dict[str, Any], seed: int) -> Pair:
    """The pair as the run evaluated it: its scans with the split's perturbations from the pair's own stream
    (the first of :func:`regbench.split.pair_streams`, as the worker draws them)."""
    from ..split import pair_streams

    idx = int(row["idx"])
    specs = split.pairs(limit=idx + 1)  # the limit spares refining the ground truth of later pairs
    if idx >= len(specs) or specs[idx].pair_id != row["pair_id"]:
        raise RegbenchError(f"pair {row['pair_id']} is not pair {idx} of the rebuilt split: the data changed since "
                            f"the run")
    data_stream, _ = pair_streams(seed, specs[idx].pair_id)
    return split.load_pair(specs[idx], np.random.default_rng(data_stream))


def fit_extent(pair: Pair) -> float:
    """A square view around the target sensor holding 98 % of the points (far stragglers left out)."""
    points = np.concatenate([pair.target.points[:, :2], se3.apply(pair.T_gt, pair.source.points)[:, :2]])
    if len(points) == 0:
        return 10.0
    return float(max(np.percentile(np.abs(points), 98), 1.0)) * 1.05


def title_of(meta: dict[str, Any], row: dict[str, Any]) -> str:
    from ..runs.labels import row_name

    rte, rre = row.get("rte_m"), row.get("rre_deg")
    errors = (f"RTE {100 * rte:.2f} cm, RRE {rre:.3f} deg" if rte is not None and rte == rte else "no stored error")
    status = "" if row["status"] == "ok" else f" - failed: {str(row.get('error') or '')[:80]}"
    return f"{row_name(meta)} on {meta['split']} / {row['pair_id']} (idx {row['idx']}): {errors}{status}"


def render_estimate(pair: Pair, T_est: np.ndarray, title: str, out: Path, extent_m: float | None = None) -> None:
    """Two bird's-eye panels over the target: the source moved by the estimate, and by the ground truth."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    extent = extent_m or fit_extent(pair)
    fig = Figure(figsize=(14, 7.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    target = pair.target.points
    for ax, T, label, colour in ((axes[0], T_est, "estimate", EST_COLOUR),
                                 (axes[1], pair.T_gt, "ground truth", GT_COLOUR)):
        source = se3.apply(T, pair.source.points)
        size = 0.6 if len(source) + len(target) < 50_000 else 0.15
        ax.scatter(target[:, 0], target[:, 1], s=size, c=TARGET_COLOUR, alpha=0.6, linewidths=0, rasterized=True,
                   label=f"target ({len(target)} points)")
        ax.scatter(source[:, 0], source[:, 1], s=size, c=colour, alpha=0.6, linewidths=0, rasterized=True,
                   label=f"source x {label} ({len(source)} points)")
        ax.plot(0, 0, marker="+", color="black", markersize=12, linestyle="none", label="target sensor")
        ax.plot(*T[:2, 3], marker="x", color="black", markersize=9, linestyle="none", label=f"source sensor ({label})")
        ax.set_title(f"source moved by the {label}")
        style_panel(ax)
    save_panels(fig, axes, extent, title, out)


def style_panel(ax) -> None:
    """A bird's-eye panel's axis, grid and legend (its first two entries, the clouds, drawn large)."""
    ax.set_xlabel("x (m)")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.25)
    legend = ax.legend(loc="upper right", fontsize="small")
    for handle in legend.legend_handles[:2]:
        handle.set_sizes([30.0])
        handle.set_alpha(1.0)


def save_panels(fig, axes, extent: float, title: str, out: Path) -> None:
    """Square panels of +-``extent`` metres, the title, and the figure written to ``out`` (PNG without a
    software stamp, so the same pair draws the same bytes)."""
    axes[0].set_ylabel("y (m)")
    axes[0].set_xlim(-extent, extent)
    axes[0].set_ylim(-extent, extent)
    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight", pad_inches=0.2,
                metadata={"Software": None} if out.suffix.lower() == ".png" else None)


def save_estimate_clouds(pair: Pair, T_est: np.ndarray, folder: Path, fmt: str) -> list[Path]:
    """target, source_est (source x estimate) and source_gt (source x ground truth), all in the target's frame,
    as ``fmt`` (ply or pcd) files, each with its own colour."""
    import open3d as o3d

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, points, colour in (("target", pair.target.points, TARGET_COLOUR),
                                 ("source_est", se3.apply(T_est, pair.source.points), EST_COLOUR),
                                 ("source_gt", se3.apply(pair.T_gt, pair.source.points), GT_COLOUR)):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        pcd.paint_uniform_color(_rgb(colour))
        path = folder / f"{name}.{fmt}"
        if not o3d.io.write_point_cloud(str(path), pcd):
            raise RegbenchError(f"could not write {path}")
        written.append(path)
    return written


def view(pair: Pair, T_est: np.ndarray, title: str) -> None:
    """An interactive Open3D window (as KISS-ICP's visualiser): target, source x estimate, source x ground truth."""
    check_display()
    import open3d as o3d

    clouds = []
    for points, colour in ((pair.target.points, TARGET_COLOUR), (se3.apply(T_est, pair.source.points), EST_COLOUR),
                           (se3.apply(pair.T_gt, pair.source.points), GT_COLOUR)):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        pcd.paint_uniform_color(_rgb(colour))
        clouds.append(pcd)
    o3d.visualization.draw_geometries(clouds, window_name=title)


def check_display() -> None:
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RegbenchError("--view needs a display (no $DISPLAY or $WAYLAND_DISPLAY here); the PNG and --clouds "
                            "files work without one")


def _rgb(colour: str) -> list[float]:
    return [int(colour[k:k + 2], 16) / 255 for k in (1, 3, 5)]


def file_stem(pair_id: str) -> str:
    return re.sub(r"[^\w.-]", "_", pair_id)


def show_run(run_dir: Path, pair_ids: tuple[str, ...], worst: int | None, out: Path | None, clouds: str | None,
             extent_m: float | None, open_view: bool) -> None:
    from ..metrics.pose_error import DEFAULT_THRESHOLDS
    from ..runs.store import PairResult, read_run

    if worst is None and not pair_ids:
        raise RegbenchError("name the pairs to draw (PAIR_ID or idx, after RUN_DIR) or give --worst N")
    if worst is not None and worst < 1:
        raise RegbenchError(f"--worst must be >= 1, got {worst}")
    if open_view:
        check_display()
    meta, df = read_run(run_dir)
    rows = stored_pairs(df, pair_ids, worst, DEFAULT_THRESHOLDS)
    split = rebuild_split(run_dir, meta)
    out = out or run_dir / "show"
    for rank, row in enumerate(rows, start=1):
        T_est = PairResult.from_values(row).T_est
        pair = load_evaluated(split, row, int(meta.get("seed", 0)))
        title = title_of(meta, row)
        stem = (f"worst{rank:02d}_" if worst is not None else "") + file_stem(str(row["pair_id"]))
        image = out / f"{stem}.png"
        try:
            render_estimate(pair, T_est, title, image, extent_m)
            written = save_estimate_clouds(pair, T_est, out / stem, clouds) if clouds else []
        except OSError as exc:
            raise RegbenchError(f"cannot write into {out}: {exc.strerror or exc}") from None
        click.echo(title)
        click.echo(f"  image: {image}" + (f"; clouds: {', '.join(str(p) for p in written)}" if written else ""))
        if open_view:
            view(pair, T_est, title)
