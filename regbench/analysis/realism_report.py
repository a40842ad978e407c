"""The realism battery's outputs: a Markdown table, a CSV, a JSON of the figures' data and one figure per
statistic (the two sides overlaid)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .realism import Statistic


def markdown(stats: list[Statistic], sim_name: str, real_name: str) -> str:
    lines = [f"| statistic | {sim_name} | {real_name} | distance |", "| --- | --- | --- | --- |"]
    for s in stats:
        lines.append(f"| {s.title} | {s.sim} | {s.real} | {s.measure} {s.distance:.3f} |")
    return "\n".join(lines) + "\n"


def write(stats: list[Statistic], out: Path, sim_name: str, real_name: str, figures: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    md, table, data = out / "realism.md", out / "realism.csv", out / "realism.json"
    md.write_text(markdown(stats, sim_name, real_name))
    with table.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["key", "statistic", "measure", "distance", "sim", "real"])
        w.writerows([s.key, s.title, s.measure, f"{s.distance:.6f}", s.sim, s.real] for s in stats)
    data.write_text(json.dumps({"sim": sim_name, "real": real_name, "statistics": [
        {"key": s.key, "title": s.title, "measure": s.measure, "distance": s.distance, "sim": s.sim, "real": s.real}
        for s in stats]}, indent=1) + "\n")
    written = [md, table, data]
    if figures:
        written += _figures(stats, out, sim_name, real_name)
    return written


def _figures(stats: list[Statistic], out: Path, sim_name: str, real_name: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    names = {"sim": sim_name, "real": real_name}
    for s in stats:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        if s.kind == "hist":
            centres = (s.bins[1:] + s.bins[:-1]) / 2
            for side, h in s.series.items():
                ax.step(centres, h, where="mid", label=names[side])
            ax.set_ylabel("share")
        elif s.kind == "bands":
            for label, v in s.series.items():
                if len(v) > 1:
                    ax.hist(v, bins=40, histtype="step", density=True, label=label,
                            linestyle="-" if label.startswith("sim") else "--")
            ax.set_ylabel("density")
        else:
            for side, v in s.series.items():
                v = np.asarray(v, dtype=np.float64)
                v = v[np.isfinite(v)]
                if len(v):
                    ax.hist(v, bins=min(40, max(5, len(v))), histtype="step", density=True, label=names[side])
            ax.set_ylabel("density")
        ax.set(title=f"{s.title}\n{s.measure} {s.distance:.3f}", xlabel=s.xlabel)
        ax.title.set_fontsize(8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"realism_{s.key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
