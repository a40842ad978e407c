"""The training loop of every learned method (the protocol of :mod:`.protocol`).

    out/epoch-NNN.pt   after every epoch: weights + optimiser + scheduler + identity + history (atomic writes)
    out/best.pt        the epoch with the best validation (recall, then RTE RMSE; training loss without one)
    out/weights.pt     best.pt without the optimiser state: the file to ship or pass as -o checkpoint=
    out/history.json, metrics.csv, loss.png, run.json   the report (report.py), rewritten after every epoch

Defaults are the paper's (../shared/PROTOCOLS.md): Adam, lr 1e-4, weight decay 1e-6, StepLR every 4 epochs by
0.95, 50 epochs, batch 1, seed 1234. ``resume`` continues from the last complete epoch; every random draw is a
function of (seed, epoch, pair) (data.py) and every step re-seeds torch from it, so the result is the same as
that of an uninterrupted run.
"""

from __future__ import annotations

import math
import re
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import config as cfg
from ..errors import ConfigError, DataWarning, RegbenchError
from ..files import atomic_path
from ..limits import LEARNING_RATE, LR_GAMMA, WEIGHT_DECAY, check_seed
from ..recipe import Recipe
from ..runs.folder import LOCK_NAME, OwnerLock
from .data import PairSource
from .protocol import require_trainable

TRAINER_FORMAT = "regbench-train/1"
EPOCH_FILE = re.compile(r"^epoch-(\d{3,})\.pt$")


@dataclass
class TrainOptions:
    """One ``regbench train`` invocation (see the command's --help)."""

    method: str
    split: str
    preset: str | None = None
    epochs: int = 50
    device: str | None = None
    out: Path | None = None
    resume: bool = False
    seed: int = 1234
    method_overrides: dict[str, str] = field(default_factory=dict)
    split_overrides: dict[str, str] = field(default_factory=dict)
    limit: int | None = None
    val_split: str | None = None
    val_limit: int | None = None
    augment: tuple[str, ...] = ()
    lr: float = 1e-4
    weight_decay: float = 1e-6
    lr_step_epochs: int = 4
    lr_gamma: float = 0.95
    threads: int = 1
    data_root: str | None = None
    plugins: list[str] = field(default_factory=list)
    command: list[str] = field(default_factory=list)

    @property
    def recipe(self) -> Recipe:
        """What builds the method and the training split (the validation split shares its overrides and root)."""
        return Recipe(self.method, self.method_overrides, self.split, self.split_overrides, self.seed, (),
                      tuple(self.plugins), self.data_root)


@dataclass
class TrainResult:
    out: Path
    history: list[dict[str, Any]]
    best_epoch: int | None
    best: dict[str, Any] | None
    wall_s: float


class TrainProgress:
    """Callbacks the CLI turns into progress bars; the defaults do nothing."""

    def start(self, epochs: int, first_epoch: int, pairs: int, val_pairs: int) -> None: ...
    def epoch_start(self, epoch: int) -> None: ...
    def step(self, epoch: int, done: int, loss: float) -> None: ...
    def validation_step(self, epoch: int, done: int) -> None: ...
    def epoch_end(self, record: dict[str, Any]) -> None: ...
    def note(self, message: str) -> None: ...


def _check_options(opts: TrainOptions) -> None:
    if opts.epochs < 1:
        raise RegbenchError(f"--epochs must be >= 1, got {opts.epochs}")
    LEARNING_RATE.check(opts.lr, "--lr")
    WEIGHT_DECAY.check(opts.weight_decay, "--weight-decay")
    LR_GAMMA.check(opts.lr_gamma, "--lr-gamma")
    if opts.lr_step_epochs < 1:
        raise RegbenchError(f"--lr-step must be >= 1 epoch, got {opts.lr_step_epochs}")
    check_seed(opts.seed)
    if opts.threads < 1:
        raise RegbenchError(f"--threads must be >= 1, got {opts.threads}")


def build_trainable(opts: TrainOptions):
    """The method instance to train, its options from -o, --preset and --device."""
    from ..registry import methods

    opts.recipe.load_plugins()
    cls = methods.get(opts.method)
    require_trainable(opts.method, cls)
    overrides = dict(opts.method_overrides)
    if overrides.get("checkpoint", "").lower() not in ("", "random", "none"):
        # Training starts from the seeded initialisation; silently ignoring a checkpoint would mislead.
        raise ConfigError("regbench train starts from the random initialisation and does not fine-tune from "
                          "-o checkpoint=...; continue a training run with --resume instead")
    fields = {f for f in cfg.as_dict(cls.Config())} if hasattr(cls.Config, "__dataclass_fields__") else set()
    for key, value in (("preset", opts.preset), ("device", opts.device)):
        if value is not None:
            if key not in fields:
                raise ConfigError(f"method {opts.method!r} has no {key!r} option (--{key})")
            overrides[key] = value
    return opts.recipe.build_method(opts.threads, overrides)


def default_out(opts: TrainOptions, method) -> Path:
    preset = getattr(method.config, "preset", None)
    parts = ["train", opts.method, Path(opts.split).stem] + ([str(preset)] if preset else []) + [f"seed{opts.seed}"]
    return Path("runs") / "-".join(parts)


def epoch_files(out: Path) -> dict[int, Path]:
    found = {}
    if out.is_dir():
        for p in out.iterdir():
            m = EPOCH_FILE.match(p.name)
            if m:
                found[int(m.group(1))] = p
    return found


def atomic_save(obj: Any, path: Path) -> None:
    """torch.save into a temporary file beside ``path``, then rename: a reader never sees half a checkpoint."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _better(record: dict[str, Any], best: dict[str, Any] | None) -> bool:
    """Higher validation recall, then lower RTE RMSE; lower training loss where there is no validation."""
    if best is None:
        return True
    if "val_recall" in record:
        key = lambda r: (-_num(r["val_recall"]), _num(r["val_rte_rmse_m"]))  # noqa: E731
    else:
        key = lambda r: (_num(r["train_loss"]),)  # noqa: E731
    return key(record) < key(best)


def _num(x: Any) -> float:
    x = float(x)
    return math.inf if math.isnan(x) else x


def validate(method, model, val: PairSource, seed: int, progress: TrainProgress, epoch: int) -> dict[str, Any]:
    """Register every validation pair with ``model`` (eval mode): recall (5 deg / 2 m), RTE / RRE RMSE."""
    from ..metrics.pose_error import pair_errors, summarize

    model.eval()
    errors, ok, times = [], [], []
    for k in range(len(val)):
        pair = val.validation_pair(k, seed)
        start = time.perf_counter()
        try:
            T = method.estimate(model, pair.source, pair.target).T
            good = bool(np.all(np.isfinite(T)))
        except Exception:  # noqa: BLE001 - a failed estimate scores as the identity, as in a benchmark run
            T, good = np.eye(4), False
        times.append(time.perf_counter() - start)
        # scored as a benchmark run scores it: the estimate composed with the initial guess, against the split's
        # ground truth (not the moved-frame one: the two differ in translation and Euler angles when T_init != I)
        errors.append(pair_errors((T if good else np.eye(4)) @ pair.T_init, pair.T_gt @ pair.T_init))
        ok.append(good)
        progress.validation_step(epoch, k + 1)
    model.train()
    stacked = {key: np.array([e[key] for e in errors]) for key in errors[0]}
    s = summarize(stacked, np.array(ok), np.array(times))
    return {"val_recall": s["recall"]["rr"], "val_rte_rmse_m": s["paper"]["rte_rmse_m"],
            "val_rre_rmse_deg": s["paper"]["rre_rmse_deg"], "val_rte_median_m": s["isotropic"]["rte_median_m"],
            "val_rre_median_deg": s["isotropic"]["rre_median_deg"], "val_failed": s["failed"],
            "val_time_s": float(np.sum(times))}


def train(opts: TrainOptions, progress: TrainProgress | None = None) -> TrainResult:
    """Train ``opts.method`` on ``opts.split``; see the module docstring for the files."""
    progress = progress or TrainProgress()
    _check_options(opts)
    method = build_trainable(opts)
    data, val = _pair_sources(opts)
    out = Path(opts.out) if opts.out else default_out(opts, method)
    identity = _identity(opts, method, data, val)
    new_folder = not out.exists()
    owner = OwnerLock(out)  # one trainer per folder: a second one at once would lose one of the two models
    try:
        return _train_in(opts, progress, method, data, val, out, identity)
    finally:
        if new_folder and sorted(p.name for p in out.iterdir()) == [LOCK_NAME]:  # it stored nothing: as it was
            shutil.rmtree(out, ignore_errors=True)  # still owned: a waiting trainer sees its lock file go
        owner.release()


def _train_in(opts: TrainOptions, progress: TrainProgress, method, data: PairSource, val: PairSource | None,
              out: Path, identity: dict[str, Any]) -> TrainResult:
    """:func:`train` in the folder ``out``, whose owner lock this process holds."""
    import torch

    from . import report

    existing = epoch_files(out)
    if existing and not opts.resume:
        raise RegbenchError(f"{out} already holds a training run (epochs 1..{max(existing)}); "
                            f"pass --resume to continue it or choose another --out")
    torch.set_num_threads(opts.threads)
    device = torch.device(getattr(method.config, "device", "cpu"))
    model, optimizer, scheduler = _model_and_optimiser(method, opts, device)
    state = _resume(opts, out, existing, identity, method, model, optimizer, scheduler, progress)
    out.mkdir(parents=True, exist_ok=True)

    session = {"command": list(opts.command), "started": time.time(), "first_epoch": state.first_epoch,
               "wall_s": 0.0}
    state.sessions.append(session)
    start = time.perf_counter()
    facts = {"options": _options_dict(opts), "identity": identity, "train_data": data.describe(),
             "val_data": val.describe() if val else None, "device": str(device)}
    progress.start(opts.epochs, state.first_epoch, len(data), len(val) if val else 0)
    for epoch in range(state.first_epoch, opts.epochs + 1):
        progress.epoch_start(epoch)
        epoch_start = time.perf_counter()
        record = _train_epoch(method, model, optimizer, scheduler, data, opts.seed, epoch, progress)
        if val is not None:
            record.update(validate(method, model, val, opts.seed, progress, epoch))
        record["epoch_time_s"] = time.perf_counter() - epoch_start
        state.history.append(record)
        improved = _better(record, state.best)
        if improved:
            state.best = {k: v for k, v in record.items() if k != "step_losses"}
        session["wall_s"] = time.perf_counter() - start
        session["last_epoch"] = epoch
        _save_epoch(out, epoch, improved, method, model, optimizer, scheduler, identity, state, opts, data, val)
        report.write(out, state.history, state.sessions, facts, state.best)
        progress.epoch_end(record)
    wall = sum(s["wall_s"] for s in state.sessions)
    return TrainResult(out, state.history, state.best["epoch"] if state.best else None, state.best, wall)


@dataclass
class _State:
    """What a training run carries from epoch to epoch (and from its checkpoint into a resumed session)."""

    history: list[dict[str, Any]] = field(default_factory=list)
    best: dict[str, Any] | None = None
    sessions: list[dict[str, Any]] = field(default_factory=list)
    first_epoch: int = 1


def _pair_sources(opts: TrainOptions) -> tuple[PairSource, PairSource | None]:
    data = PairSource(opts.split, opts.split_overrides, opts.limit, tuple(opts.augment), opts.data_root)
    val = (PairSource(opts.val_split, opts.split_overrides, opts.val_limit, (), opts.data_root, "validation")
           if opts.val_split else None)
    return data, val


def _identity(opts: TrainOptions, method, data: PairSource, val: PairSource | None) -> dict[str, Any]:
    """What a resumed run must share with the checkpoint it continues (the device may change)."""
    identity = {
        "method": opts.method, "method_config": cfg.as_dict(method.config), "seed": opts.seed,
        "train_data": data.content_fingerprint(opts.seed),
        "val_data": val.content_fingerprint(opts.seed) if val else None,
        "train_description": data.fingerprint(), "val_description": val.fingerprint() if val else None,
        "optimizer": {"name": "adam", "lr": opts.lr, "weight_decay": opts.weight_decay},
        "scheduler": {"name": "step", "step_epochs": opts.lr_step_epochs, "gamma": opts.lr_gamma},
    }
    identity["method_config"] = {k: v for k, v in identity["method_config"].items() if k != "device"}
    return identity


def _model_and_optimiser(method, opts: TrainOptions, device):
    import torch

    model = method.build_model().to(device)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=opts.lr, weight_decay=opts.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=opts.lr_step_epochs, gamma=opts.lr_gamma)
    return model, optimizer, scheduler


# What only describes the data: a change there alone (the same pairs, loaded to the same arrays) is noted, not refused.
DESCRIPTIONS = ("train_description", "val_description")


def _check_same_run(out: Path, old: dict[str, Any], new: dict[str, Any], progress: TrainProgress) -> None:
    """Refuses a resume whose method options, data, seed or optimiser differ from the checkpoint's."""
    if "train_description" not in old:
        # A checkpoint from before content fingerprints: its "train_data" was the description's hash.
        old = {**old, "train_description": old.get("train_data"), "val_description": old.get("val_data"),
               "train_data": new["train_data"] if old.get("train_data") == new["train_description"] else None,
               "val_data": new["val_data"] if old.get("val_data") == new["val_description"] else None}
    diffs = [k for k in new if k not in DESCRIPTIONS and old.get(k) != new[k]]
    if diffs:
        raise RegbenchError(f"cannot resume {out}: it was trained with other {', '.join(diffs)} "
                            f"(same method options, split, augmentation, seed and optimiser needed)")
    changed = [role for k, role in zip(DESCRIPTIONS, ("training", "validation")) if old.get(k) != new[k]]
    if changed:
        progress.note(f"the {' and '.join(changed)} split's description changed since the checkpoint, but its pairs "
                      f"load to the same data (pair ids and a content probe match): resuming")


def _resume(opts: TrainOptions, out: Path, existing: dict[int, Path], identity: dict[str, Any], method, model,
            optimizer, scheduler, progress: TrainProgress) -> _State:
    """A fresh state, or the last epoch checkpoint's (weights, optimiser and scheduler loaded) with --resume."""
    import torch

    if not opts.resume:
        return _State()
    if not existing:
        raise RegbenchError(f"nothing to resume: {out} holds no epoch-NNN.pt checkpoint")
    refusal, passed = None, []
    for epoch in sorted(existing, reverse=True):  # the last good epoch: a truncated or foreign file is passed over
        path = existing[epoch]
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            trainer = state.get("trainer", {}) if isinstance(state, dict) else {}
            if trainer.get("format") != TRAINER_FORMAT or int(trainer.get("epoch", -1)) != epoch:
                raise ValueError("not this run's regbench training checkpoint of that epoch")
            try:
                _check_same_run(out, trainer["identity"], identity, progress)
            except RegbenchError as exc:
                refusal = refusal or exc
                raise ValueError(f"another run's checkpoint ({exc})") from None
            method.load_state(model, state, str(path))
            optimizer.load_state_dict(trainer["optimizer"])
            scheduler.load_state_dict(trainer["scheduler"])
            resumed = _State(list(trainer["history"]), trainer.get("best"), list(trainer.get("sessions", [])),
                             epoch + 1)
        except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint: the one before it is tried
            passed.append(f"{path} cannot be resumed from ({type(exc).__name__}: {str(exc)[:200]})")
            continue
        for why in passed:  # said only where an earlier epoch is resumed (a run of other options is refused)
            warnings.warn(f"{why}; passed over", DataWarning, stacklevel=2)
        if epoch != max(existing):
            progress.note(f"resuming from epoch {epoch}, the last good checkpoint in {out}; the later epochs are "
                          f"trained again")
        return resumed
    if refusal is not None:
        raise refusal
    raise RegbenchError(f"nothing to resume: no epoch checkpoint in {out} can be read (truncated or not "
                        f"regbench's); move them away to train afresh")


def _train_epoch(method, model, optimizer, scheduler, data: PairSource, seed: int, epoch: int,
                 progress: TrainProgress) -> dict[str, Any]:
    """One pass over the training pairs in the epoch's seeded order; the epoch's record (before validation)."""
    import torch

    epoch_start = time.perf_counter()
    terms: dict[str, list[float]] = {}
    step_losses, skipped, errors = [], 0, []
    for done, index in enumerate(data.epoch_order(seed, epoch), 1):
        pair, torch_seed = data.training_pair(index, seed, epoch)
        torch.manual_seed(torch_seed)
        optimizer.zero_grad(set_to_none=True)
        try:
            losses = method.training_losses(model, pair.source, pair.target, pair.T_gt)
        except RegbenchError as exc:  # e.g. a degenerate pair: reported, the epoch goes on
            skipped += 1
            errors.append(f"{pair.pair_id}: {exc}")
            continue
        loss = losses["loss"]
        if not torch.isfinite(loss):
            skipped += 1
            errors.append(f"{pair.pair_id}: non-finite loss")
            continue
        loss.backward()
        optimizer.step()
        value = float(loss.detach())
        step_losses.append(value)
        for key, term in losses.items():
            terms.setdefault(key, []).append(float(term.detach()))
        progress.step(epoch, done, float(np.mean(step_losses)))
    if skipped > len(data) // 2:
        raise RegbenchError(f"epoch {epoch}: {skipped} of {len(data)} training pairs failed, e.g. {errors[0]}")
    lr = optimizer.param_groups[0]["lr"]
    scheduler.step()
    return {
        "epoch": epoch, "lr": lr, "train_loss": float(np.mean(step_losses)) if step_losses else float("nan"),
        **{f"train_{k}": float(np.mean(v)) for k, v in terms.items() if k != "loss"},
        "skipped": skipped, "train_time_s": time.perf_counter() - epoch_start, "step_losses": step_losses,
    }


def _save_epoch(out: Path, epoch: int, improved: bool, method, model, optimizer, scheduler,
                identity: dict[str, Any], state: _State, opts: TrainOptions, data: PairSource,
                val: PairSource | None) -> None:
    """best.pt / weights.pt (when the epoch improved), then epoch-NNN.pt."""
    trainer_state = {"format": TRAINER_FORMAT, "epoch": epoch, "identity": identity,
                     "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                     "history": state.history, "best": state.best, "sessions": state.sessions}
    weights = method.checkpoint_state(model)
    # best.pt / weights.pt before the epoch's checkpoint: a resume starts from the last epoch-NNN.pt, whose
    # record of the best must never name an epoch whose best.pt a crash kept from being written.
    if improved:
        atomic_save({**weights, "trainer": {**trainer_state, "optimizer": {}, "scheduler": {}}}, out / "best.pt")
        extra = dict(weights.get("extra", {}))
        extra.update({"trained_by": "regbench train", "epoch": epoch, "seed": opts.seed,
                      "train_data": data.fingerprint(), "train_split": data.split.name,
                      "train_data_version": getattr(data.split.dataset, "data_version", None),
                      "val_split": val.split.name if val else None, "augment": list(opts.augment),
                      "validation": {k: v for k, v in state.best.items() if k.startswith("val_")}})
        atomic_save({**weights, "extra": extra}, out / "weights.pt")
    atomic_save({**weights, "trainer": trainer_state}, out / f"epoch-{epoch:03d}.pt")


def _options_dict(opts: TrainOptions) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(opts).items()}
