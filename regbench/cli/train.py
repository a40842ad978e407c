"""``regbench train``: train a learned method on a split, checkpoint every epoch, keep the best, resume.

The loop, the files and the determinism are regbench.train's (docs/training.md).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import click

from ..errors import RegbenchError
from .options import (
    complete_names,
    data_root_option,
    method_overrides_option,
    plugin_option,
    split_option,
    split_overrides_option,
)


@click.command()
@click.option("--method", "-m", required=True, help="A learned method (see `regbench list methods`).",
              shell_complete=complete_names("methods"))
@split_option("Training split name or .toml path (e.g. sim-train).")
@click.option("--preset", default=None, help="The method's preset (posdiffnet: mini, reference, paper).")
@click.option("--epochs", type=int, default=50, show_default=True, help="Epochs in all (a resumed run included).")
@click.option("--device", default=None, help="cpu or cuda[:N] [default: the method's].")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run folder [default: runs/train-METHOD-SPLIT-PRESET-seedS].")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last complete epoch.")
@click.option("--seed", type=int, default=1234, show_default=True, help="Seed of data order, augmentation, torch.")
@method_overrides_option
@split_overrides_option("Override a split parameter (training and validation split).")
@click.option("--limit", type=int, default=None, help="Train on the first N pairs of the split.")
@click.option("--val-split", default=None, help="Validation split (e.g. sim-val); best.pt follows its recall.")
@click.option("--val-limit", type=int, default=None, help="Validate on the first N pairs of --val-split.")
@click.option("--augment", is_flag=True,
              help="Augment the training pairs: Gaussian noise sigma 0.25 m on both clouds (see --augment-with).")
@click.option("--augment-with", multiple=True, metavar="NAME:K=V,...",
              help="Augmentation perturbations instead of the default (repeatable; implies --augment).")
@click.option("--lr", type=float, default=1e-4, show_default=True, help="Adam learning rate.")
@click.option("--weight-decay", type=float, default=1e-6, show_default=True, help="Adam weight decay.")
@click.option("--lr-step", "lr_step_epochs", type=int, default=4, show_default=True,
              help="StepLR: epochs between learning-rate decays.")
@click.option("--lr-gamma", type=float, default=0.95, show_default=True, help="StepLR decay factor.")
@click.option("--threads", type=int, default=None, help="CPU threads [default: all cores].")
@data_root_option()
@plugin_option("A Python file defining extra methods; repeatable.")
def train(method, split, preset, epochs, device, out, resume, seed, method_opts, split_opts, limit, val_split,
          val_limit, augment, augment_with, lr, weight_decay, lr_step_epochs, lr_gamma, threads, data_root,
          plugins) -> None:
    """Train METHOD on SPLIT (the paper's Adam + StepLR by default) and write checkpoints and a report."""
    from ..config import parse_assignments
    from ..limits import check_seed
    from ..train import TrainOptions
    from ..train import train as run_training
    from ..train.data import DEFAULT_AUGMENT

    check_seed(seed)  # 32-bit, as in every stream the data order and augmentation draw from
    threads = threads or (os.cpu_count() or 1)
    specs = tuple(augment_with) or (DEFAULT_AUGMENT if augment else ())
    opts = TrainOptions(method=method, split=split, preset=preset, epochs=epochs, device=device, out=out,
                        resume=resume, seed=seed, method_overrides=parse_assignments(method_opts, "-o"),
                        split_overrides=parse_assignments(split_opts, "-s"), limit=limit, val_split=val_split,
                        val_limit=val_limit, augment=specs, lr=lr, weight_decay=weight_decay,
                        lr_step_epochs=lr_step_epochs, lr_gamma=lr_gamma, threads=threads, data_root=data_root,
                        plugins=list(plugins), command=["regbench", "train", *sys.argv[2:]]
                        if len(sys.argv) > 1 and sys.argv[1] == "train" else ["regbench", *sys.argv[1:]])
    progress = RichTrainProgress()
    try:
        with progress:
            result = run_training(opts, progress)
    except KeyboardInterrupt:
        click.echo("interrupted: every finished epoch is checkpointed; rerun the same command with --resume",
                   err=True)
        sys.exit(130)
    best = result.best or {}
    line = f"trained {method}: {len(result.history)} epochs in {result.out} ({result.wall_s / 60:.1f} min)"
    if best:
        line += f"; best epoch {best['epoch']}"
        if "val_recall" in best:
            line += f" (val recall {best['val_recall']:.3f}, RTE RMSE {best['val_rte_rmse_m']:.3f} m)"
    click.echo(line, err=True)
    if not result.history:
        raise RegbenchError(f"nothing to do: {out or result.out} already has {epochs} epochs (raise --epochs)")


class RichTrainProgress:
    """Bars for epochs and for the pairs of the current epoch (mean loss so far), one printed line per epoch."""

    def __init__(self):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from .ui import console

        self.console = console
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("ETA"),
                            TimeRemainingColumn(), console=console, transient=False)
        self.epoch_task = self.pair_task = self.val_task = None
        self.last_val = ""
        self.started = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.started:
            self.bar.stop()

    def note(self, message: str) -> None:
        self.console.print(f"note: {message}")

    def start(self, epochs: int, first_epoch: int, pairs: int, val_pairs: int) -> None:
        self.bar.start()  # only now: an error before training is one line, without an empty bar above it
        self.started = True
        if first_epoch > 1:
            self.console.print(f"resuming after epoch {first_epoch - 1}")
        self.pairs, self.val_pairs = pairs, val_pairs
        self.epoch_task = self.bar.add_task("epochs", total=epochs, completed=first_epoch - 1, info="")
        self.pair_task = self.bar.add_task("train", total=pairs, info="")
        if val_pairs:
            self.val_task = self.bar.add_task("validate", total=val_pairs, info="")

    def epoch_start(self, epoch: int) -> None:
        self.bar.reset(self.pair_task, total=self.pairs, description=f"epoch {epoch}", info="")
        if self.val_task is not None:
            self.bar.reset(self.val_task, total=self.val_pairs, info=self.last_val)

    def step(self, epoch: int, done: int, loss: float) -> None:
        self.bar.update(self.pair_task, completed=done, info=f"loss {loss:.3f}")

    def validation_step(self, epoch: int, done: int) -> None:
        self.bar.update(self.val_task, completed=done)

    def epoch_end(self, record: dict[str, Any]) -> None:
        text = f"epoch {record['epoch']}: loss {record['train_loss']:.4f}, lr {record['lr']:.2e}"
        if "val_recall" in record:
            self.last_val = f"recall {record['val_recall']:.3f}"
            text += (f", val recall {record['val_recall']:.3f}, RTE RMSE {record['val_rte_rmse_m']:.3f} m, "
                     f"RRE RMSE {record['val_rre_rmse_deg']:.3f} deg")
            self.bar.update(self.val_task, info=self.last_val)
        text += f" ({record['epoch_time_s']:.0f} s)"
        self.bar.update(self.epoch_task, completed=record["epoch"], info=self.last_val)
        self.console.print(text)
