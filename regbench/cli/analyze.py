"""``regbench analyze``: analyses of a method's internals and of data. ``realism``: a split's scans against real
scans (the computation is :mod:`regbench.analysis.realism`). ``features``: the PosDiffNet paper's feature-distance
figures (kernel density estimates and box plots of the normalised distance between the features of a clean and
a noisy cloud, with and without Beltrami diffusion, and for the transformer with and without the neural ODE).

The features' computation is :mod:`regbench.methods.posdiffnet.analysis`; this module reads the scans, draws and
writes.
"""

from __future__ import annotations

import csv
from pathlib import Path

import click
import numpy as np

from .. import config as cfg
from ..errors import RegbenchError
from .options import data_root_option, method_overrides_option, split_option, split_overrides_option

FIGURES = {"beltrami": "Beltrami diffusion: normalised feature distance, noisy vs clean",
           "transformer": "Transformer with / without neural ODE: normalised feature distance, noisy vs clean"}


@click.group()
def analyze() -> None:
    """Analyses: ``features`` (the PosDiffNet paper's feature-distance figures), ``realism`` (a split's scans
    against real ones)."""


def _sigmas(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise RegbenchError(f"--noise takes comma-separated sigmas in metres (e.g. 0.25,1.5), got {text!r}") from None
    if not values or any(not np.isfinite(v) or v <= 0 for v in values):
        raise RegbenchError(f"--noise sigmas must be positive metres, got {text!r}")
    return values


@analyze.command()
@click.option("--method", default="posdiffnet", show_default=True,
              help="The PosDiffNet variant whose diffusion is analysed (its nodiff twin gives the no-ODE transformer).")
@split_option(help="Split whose clean source scans are used (its perturbations are not).")
@click.option("--noise", "noise", default="0.25,1.5", show_default=True, help="Noise sigmas in metres.")
@click.option("--pairs", type=int, default=4, show_default=True, help="How many of the split's pairs (source scans).")
@method_overrides_option
@split_overrides_option()
@data_root_option()
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the noise.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder.")
def features(method, split, noise, pairs, method_opts, split_opts, data_root, seed, out) -> None:
    """Feature distance clean vs noisy (PNG / SVG figures, CSV numbers) for a PosDiffNet variant."""
    from ..limits import check_seed
    from ..methods.posdiffnet.analysis import feature_distances
    from ..recipe import Recipe

    check_seed(seed)
    sigmas = _sigmas(noise)
    if pairs < 1:
        raise RegbenchError(f"--pairs must be >= 1, got {pairs}")
    if not method.startswith("posdiffnet"):
        raise RegbenchError(f"analyze features works on PosDiffNet variants, got --method {method!r}")
    recipe = Recipe(split=split, split_overrides=cfg.parse_assignments(split_opts, "-s"), seed=seed,
                    method_overrides=cfg.parse_assignments(method_opts, "-o"), data_root=data_root)
    built = {name: recipe.with_(method=name).build_method() for name in dict.fromkeys((method, "posdiffnet-nodiff"))}
    if method != "posdiffnet":
        built["posdiffnet"] = built.pop(method)  # the diffusion series read "posdiffnet": the analysed variant
    resolved = recipe.build_split()
    specs = resolved.pairs(limit=pairs)
    if not specs:
        raise RegbenchError(f"split {resolved.name!r} has no pairs")
    bare = resolved.clean()
    scans = [bare.load_pair(spec, np.random.default_rng(0)).source.points.astype(np.float64) for spec in specs]
    click.echo(f"{len(scans)} scans of {resolved.name}, noise sigma {', '.join(map(str, sigmas))} m", err=True)
    from .ui import side_bar

    with side_bar("feature distances (forward passes)") as step:
        results = feature_distances(built, scans, sigmas, seed, step)
    out.mkdir(parents=True, exist_ok=True)
    written = [*_write_csv(results, out), *_plot(results, sigmas, out)]
    weights = {name: m.model and m._weights for name, m in built.items()}
    click.echo("weights: " + ", ".join(f"{k}: {v}" for k, v in weights.items()))
    for path in written:
        click.echo(str(path))


def _write_csv(results, out: Path) -> list[Path]:
    per_node, summary = out / "feature_distance.csv", out / "feature_distance_summary.csv"
    with per_node.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["figure", "module", "variant", "method", "sigma_m", "distance"])
        for r in results:
            w.writerows([r.figure, r.module, r.variant, r.method, r.sigma, f"{v:.6f}"] for v in r.values)
    with summary.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["figure", "module", "variant", "method", "sigma_m", "nodes", "mean", "median", "q1", "q3",
                    "p95"])
        for r in results:
            q1, med, q3, p95 = np.percentile(r.values, [25, 50, 75, 95])
            w.writerow([r.figure, r.module, r.variant, r.method, r.sigma, len(r.values),
                        *(f"{x:.4f}" for x in (r.values.mean(), med, q1, q3, p95))])
    return [per_node, summary]


def _plot(results, sigmas: list[float], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import gaussian_kde

    written = []
    for figure, title in FIGURES.items():
        series = [r for r in results if r.figure == figure]
        modules = list(dict.fromkeys(r.module for r in series))
        fig, axes = plt.subplots(2, len(sigmas) * len(modules), figsize=(4.2 * len(sigmas) * len(modules), 7),
                                 squeeze=False)
        for col, (sigma, module) in enumerate((s, m) for s in sigmas for m in modules):
            group = [r for r in series if r.sigma == sigma and r.module == module]
            grid = np.linspace(0, 2, 400)
            for r in group:
                if len(r.values) > 1 and np.ptp(r.values) > 0:
                    axes[0, col].plot(grid, gaussian_kde(r.values)(grid), label=r.variant)
            axes[0, col].set(title=f"{module} level, sigma {sigma} m", xlabel="normalised feature distance",
                             ylabel="density", xlim=(0, 2))
            axes[0, col].legend(fontsize=8)
            axes[1, col].boxplot([r.values for r in group], showfliers=False)
            axes[1, col].set_xticks(range(1, len(group) + 1), [r.variant for r in group], fontsize=8)
            axes[1, col].set(ylabel="normalised feature distance")
        fig.suptitle(title)
        fig.tight_layout()
        for ext in ("png", "svg"):
            path = out / f"feature_distance_{figure}.{ext}"
            fig.savefig(path, dpi=130)
            written.append(path)
        plt.close(fig)
    return written


@analyze.command()
@split_option(help="Split whose dataset is compared with the real scans (its first sequence; raw scans).")
@split_overrides_option()
@data_root_option()
@click.option("--against", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Real scans in KITTI layout (sequences/XX/velodyne, calib.txt, poses/XX.txt).")
@click.option("--against-seq", default=None, help="Sequence of --against to read (default: the first with scans).")
@click.option("--scans", type=int, default=6, show_default=True, help="Scans per side for the per-scan statistics.")
@click.option("--pairs", type=int, default=6, show_default=True, help="Pairs 2-4 m apart per side (FPFH statistics).")
@click.option("--icp-pairs", type=int, default=30, show_default=True,
              help="Consecutive pairs per side for the ICP bias (as many as there are, if fewer).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the point samples.")
@click.option("--no-figures", is_flag=True, help="Write the table only.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder.")
def realism(split, split_opts, data_root, against, against_seq, scans, pairs, icp_pairs, seed, no_figures,
            out) -> None:
    """How real is a split's data: per-scan, pair and drive statistics against real scans, with distances
    (Markdown / CSV table, one figure per statistic). Formulas: docs/datasets.md."""
    from ..analysis.realism import battery
    from ..analysis.realism_report import markdown, write
    from ..analysis.sides import real_side, side_of
    from ..recipe import Recipe

    if min(scans, pairs, icp_pairs) < 1:
        raise RegbenchError(f"--scans, --pairs and --icp-pairs must be >= 1, got {scans}, {pairs} and {icp_pairs}")
    resolved = Recipe(split=split, split_overrides=cfg.parse_assignments(split_opts, "-s"),
                      data_root=data_root).build_split()
    say = lambda text: click.echo(text, err=True)  # noqa: E731
    say(f"reading {resolved.name} and {against}")
    sim = side_of(resolved.dataset, resolved.name, None, scans, pairs,
                  refine=resolved.dataset.gt_provenance == "official", icp_pairs=icp_pairs)
    real = real_side(against, against_seq, scans, pairs, icp_pairs)
    stats = battery(sim, real, seed, say)
    written = write(stats, out, sim.name, real.name, figures=not no_figures)
    click.echo(markdown(stats, sim.name, real.name))
    for path in written:
        click.echo(str(path))
