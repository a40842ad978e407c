"""Run labels: the name of a run's row in every report table, stored in the run's metadata.

A label is what tells two runs of one method on one split apart (``icp-p2l`` at two voxel sizes, PosDiffNet with
and without its windows, two checkpoints). It is not part of the run's identity: labelling a run, or running it
with ``--label``, never changes its fingerprint or folder name.

    regbench run --method posdiffnet --split kitti -o use_windows=false --label "w/o window"
    regbench label runs/posdiffnet_kitti_seed0_ab12cd "w/o window"     # after the fact

A label is stored under :data:`LABEL_KEY`.
This module imports nothing heavy: the runner and the CLI use it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import RegbenchError
from .summary import write_summary

LABEL_KEY = "label"  # the run-metadata key (results.sqlite table `run`, and summary.json's "meta")
MAX_LABEL_CHARS = 80


def check_label(label: str) -> str:
    """The label, stripped; empty, multi-line or overlong labels are an error (they would break table rows)."""
    text = str(label).strip()
    if not text:
        raise RegbenchError("a label must not be empty")
    if any(not ch.isprintable() for ch in text):
        raise RegbenchError(f"a label must be one line of printable text, got {label!r}")
    if len(text) > MAX_LABEL_CHARS:
        raise RegbenchError(f"a label has at most {MAX_LABEL_CHARS} characters, got {len(text)}")
    return text


def value_text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return ",".join(value_text(v) for v in value)
    return str(value)


#: Run metadata: how many of its pairs a learned method estimated with random (untrained) weights.
UNTRAINED_KEY = "untrained_pairs"


def row_name(meta: Mapping[str, Any]) -> str:
    """A run's row in the tables: its label, or its method when it has none; "(untrained)" follows the name of a
    run whose learned method ran (on some pairs) at its random initialisation."""
    label = meta.get(LABEL_KEY)
    name = str(label) if label else str(meta["method"])
    return f"{name} (untrained)" if meta.get(UNTRAINED_KEY) else name


def set_label(run_dir: Path | str, label: str | None) -> str | None:
    """Label (or with ``None`` unlabel) a finished or running run; returns the label stored.

    The store is the source of truth; ``summary.json`` (when the run wrote one) is updated to say the same.
    """
    from .store import DB_NAME, Store

    run_dir = Path(run_dir)
    if not (run_dir / DB_NAME).is_file():
        raise RegbenchError(f"{run_dir} is not a regbench run folder (no {DB_NAME})")
    text = None if label is None else check_label(label)
    with Store(run_dir) as store:
        if "run_id" not in store.read_meta():
            raise RegbenchError(f"{run_dir} holds no run yet; label it once `regbench run` has listed its pairs")
        if text is None:
            store.delete_meta(LABEL_KEY)
        else:
            store.write_meta({LABEL_KEY: text})
    summary_path = run_dir / "summary.json"
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
            meta = summary.setdefault("meta", {})
            if text is None:
                meta.pop(LABEL_KEY, None)
            else:
                meta[LABEL_KEY] = text
            write_summary(summary_path.parent, summary)
        except (OSError, ValueError) as exc:
            raise RegbenchError(f"labelled the store, but cannot update {summary_path}: {exc}") from None
    return text
