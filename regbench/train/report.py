"""The report of a training run, rewritten after every epoch (so an interrupted run has one too).

    history.json   every epoch's record (losses, learning rate, validation metrics, times, step losses)
    metrics.csv    the same without the step losses, one row per epoch
    loss.png       training loss per step and per epoch (left), validation recall and RTE RMSE (right)
    run.json       the exact command(s), wall time, machine, options, data fingerprints, best epoch
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

from ..files import atomic_path, atomic_write_text


def _write_text(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def write(out: Path, history: list[dict], sessions: list[dict], facts: dict, best: dict | None) -> None:
    from ..runs.environment import describe_environment

    _write_text(out / "history.json", json.dumps(_clean(history), indent=1))
    rows = [{k: v for k, v in r.items() if k != "step_losses"} for r in history]
    columns = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_path(out / "metrics.csv") as tmp, tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    options = facts.get("options", {})
    machine = describe_environment(options.get("threads", 1), facts.get("device", "cpu"))
    run = {
        "commands": [" ".join(s["command"]) for s in sessions],
        "sessions": sessions,
        "wall_s": sum(s["wall_s"] for s in sessions),
        "epochs_done": history[-1]["epoch"] if history else 0,
        "best_epoch": best["epoch"] if best else None,
        "best": best,
        "machine": machine,
        "python": sys.version.split()[0],
        **facts,
    }
    _write_text(out / "run.json", json.dumps(_clean(run), indent=1, default=str))
    plot(out / "loss.png", history)


def plot(path: Path, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    x, y, ends = [], [], []
    for r in history:
        n = len(r["step_losses"])
        x += [r["epoch"] - 1 + (k + 1) / max(n, 1) for k in range(n)]
        y += r["step_losses"]
        ends.append(r["epoch"])
    if y:
        ax.plot(x, y, color="#bbbbbb", lw=0.6, label="step")
    ax.plot(ends, [r["train_loss"] for r in history], "o-", color="#2e86ab", label="epoch mean")
    for key, colour in (("train_patch", "#e4572e"), ("train_point", "#76b041"), ("train_window", "#9c6ade")):
        if any(key in r for r in history):
            ax.plot(ends, [r.get(key, float("nan")) for r in history], ".--", color=colour, label=key[6:])
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if any("val_recall" in r for r in history):
        bx.plot(ends, [r.get("val_recall", float("nan")) for r in history], "o-", color="#2e86ab")
        bx.set_ylabel("validation recall (5 deg, 2 m)", color="#2e86ab")
        bx.set_ylim(-0.02, 1.02)
        cx = bx.twinx()
        cx.plot(ends, [r.get("val_rte_rmse_m", float("nan")) for r in history], "s--", color="#e4572e")
        cx.set_ylabel("validation RTE RMSE (m)", color="#e4572e")
    else:
        bx.text(0.5, 0.5, "no validation split", ha="center", va="center", transform=bx.transAxes)
    bx.set_xlabel("epoch")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
