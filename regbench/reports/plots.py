"""ECDF plots of the isotropic errors: per split, one figure for RTE (m) and one for RRE (deg), one curve per method.

matplotlib is imported inside :func:`write_plots` and drawn through the Agg canvas directly, so importing this
module is cheap and the caller's pyplot backend is left alone.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..errors import RegbenchError
from ..metrics import THRESHOLD_PRESETS, Thresholds
from .tables import Run, unique_runs

# (file tag, pairs column, axis label, Thresholds attribute, unit)
ERROR_PLOTS = (
    ("rte", "rte_m", "RTE (m)", "trans_m", "m"),
    ("rre", "rre_deg", "RRE (deg)", "rot_deg", "deg"),
)


def ecdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF of ``values`` (NaNs dropped): the sorted values x (n,) and y = (1, 2, ..., n) / n."""
    x = np.sort(np.asarray(values, dtype=np.float64).reshape(-1))
    x = x[~np.isnan(x)]
    return x, np.arange(1, x.size + 1, dtype=np.float64) / max(x.size, 1)


def _file_stem(split: str, tag: str) -> str:
    return f"ecdf_{re.sub(r'[^A-Za-z0-9._-]+', '_', split)}_{tag}"


def _writing(write, *args, **kwargs) -> None:
    """A file-system call whose failure (a read-only or missing folder) is the user's one-line error."""
    try:
        write(*args, **kwargs)
    except OSError as exc:
        raise RegbenchError(f"cannot write plots: {exc}") from None


def write_plots(runs: Iterable[Run], out_dir: Path | str,
                thresholds: Thresholds | None = THRESHOLD_PRESETS["geotransformer"]) -> list[Path]:
    """Write ``ecdf_<split>_rte.{png,svg}`` and ``ecdf_<split>_rre.{png,svg}`` under ``out_dir``.

    Each figure has one curve per method over all pairs of its run (failed pairs at their initial guess, as in
    the tables), a log error axis (errors span centimetres to metres), and a dashed line at the recall
    threshold (``thresholds=None`` leaves it out). Returns the paths written, PNG before SVG.

    Raises:
        RegbenchError: two different runs of the same (method, split), or a folder that cannot be written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    by_split: dict[str, list[Run]] = {}
    for run in unique_runs(runs):
        by_split.setdefault(run.split, []).append(run)
    _writing(out_dir.mkdir, parents=True, exist_ok=True)
    written = []
    for split, split_runs in by_split.items():
        for tag, column, label, threshold_attr, unit in ERROR_PLOTS:
            fig = Figure(figsize=(6.4, 4.4), layout="constrained")
            FigureCanvasAgg(fig)
            ax = fig.add_subplot()
            for run in split_runs:
                x, y = ecdf(run.pairs[column].to_numpy(dtype=np.float64))
                if x.size:
                    ax.step(np.r_[x[0], x], np.r_[0.0, y], where="post", label=f"{run.method} (n={x.size})")
            if thresholds is not None:
                value = getattr(thresholds, threshold_attr)
                ax.axvline(value, color="grey", linestyle="--", linewidth=1,
                           label=f"recall threshold {value:g} {unit} ({thresholds.name})")
            ax.set_xscale("log", nonpositive="clip")
            ax.set_ylim(0.0, 1.02)
            ax.set_xlabel(label)
            ax.set_ylabel("fraction of pairs with error ≤ x")
            ax.set_title(f"ECDF of {label}, split {split}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(loc="lower right", fontsize="small")
            stem = out_dir / _file_stem(split, tag)
            for suffix, metadata in ((".png", {"Software": None}), (".svg", {"Date": None})):
                path = stem.with_name(stem.name + suffix)  # not with_suffix: split names may hold dots
                _writing(fig.savefig, path, dpi=150, metadata=metadata)
                written.append(path)
    return written
