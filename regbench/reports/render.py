"""One report over runs, in the format asked for: the text formats are :mod:`.export`'s, the page :mod:`.html`'s
(which reuses export's cells, so the dispatch lives here, above both)."""

from __future__ import annotations

from collections.abc import Iterable

from ..metrics.pose_error import DEFAULT_THRESHOLDS, Thresholds
from .export import build_text_report, report_inputs
from .tables import Run


def build_report(runs: Iterable[Run], fmt: str = "md",
                 thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 published: Iterable[str] = (), options=None) -> str:
    """The whole report over ``runs`` as text: a header, then the accuracy (paper and isotropic), recall and
    compute tables, with one row per label (or method) and one column group per split, then the robustness,
    distance and per-sequence tables where the runs make them.

    Args:
        runs: the order of first appearance orders the rows and the split groups.
        fmt: ``"md"`` (GitHub Markdown), ``"latex"`` (booktabs tables, the header as ``%`` comments), ``"html"``
            (one self-contained page, :mod:`regbench.reports.html`) or ``"csv"`` (one row per (row, split) with
            every number in report units, no markup; the conventions are in the column names: ``paper_*`` /
            ``iso_*``, units ``_cm`` / ``_deg`` / ``_pct`` / ``_ms`` / ``_mb``, the recall thresholds in
            ``rr_thresholds``; published numbers are not part of it).
        thresholds: registration-recall thresholds.
        published: ``--published`` arguments (``posdiffnet_aaai24``, ``posdiffnet_aaai24:kitti_training``):
            published rows beside the measured ones of the same split, convention and protocol.
        options: on which pairs rows are compared, the intervals and the tests
            (:class:`~regbench.reports.paired.ReportOptions`).

    Raises:
        RegbenchError: no runs, an unknown format or published set, or two different runs that would share a
            row (same label, or same method unlabelled, on one split).
    """
    if fmt == "html":
        from .html import build_html

        runs, values = report_inputs(runs, fmt, published)
        return build_html(runs, thresholds, values, options)
    return build_text_report(runs, fmt, thresholds, published, options)
