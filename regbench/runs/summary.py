"""A run folder's ``summary.json``: its metadata and its metrics' summaries, rewritten whole from the store."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..files import atomic_write_text

SUMMARY_NAME = "summary.json"


def write_summary(run_dir: Path | str, summary: dict[str, Any]) -> None:
    """``run_dir/summary.json``, whole (its writers: the run's end, and ``regbench label``)."""
    atomic_write_text(Path(run_dir) / SUMMARY_NAME, json.dumps(summary, indent=2, default=str, allow_nan=True))
