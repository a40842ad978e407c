"""What every figure of a report shares: one colour per row (label, else method), in the tables' row order, and
when an error axis is drawn on a log scale (errors that span decades)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

# matplotlib's tab10, then the light halves of tab20: distinct, colour-blind-friendlier than the old default cycle
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7",
           "#dbdb8d", "#9edae5")
#: An error axis is logarithmic when its largest value exceeds the median by more than this factor.
LOG_RATIO = 20.0


def row_colours(rows: Iterable[str]) -> dict[str, str]:
    """A colour per row, in order of first appearance (the tables' row order); past 20 rows they repeat."""
    return {row: PALETTE[k % len(PALETTE)] for k, row in enumerate(dict.fromkeys(rows))}


def spans_decades(values, ratio: float = LOG_RATIO) -> bool:
    """Whether positive ``values`` span so many decades that a linear axis would flatten most of them:
    max / median > ``ratio`` (NaN, zero and negative values ignored)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v) & (v > 0)]
    return bool(v.size) and float(v.max()) > ratio * float(np.median(v))
