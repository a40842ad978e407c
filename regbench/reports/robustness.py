"""Corruption indices for registration: CE / mCE and RR_c / mRR, as Robo3D (Kong et al. 2023) and ImageNet-C
(Hendrycks & Dietterich 2019) define them for detection and classification, with the failure rate 1 - RR in place
of the error rate, plus the same two indices on the median RTE and RRE.

For method m, corruption c with levels l = 1..L, recall RR (a share in [0, 1]) and the clean recall RR_clean:

- CE_c(m) = sum_l (1 - RR_{m,c,l}) / sum_l (1 - RR_{ref,c,l}): the failures under c relative to a reference
  method's (``icp-p2l`` by default); mCE(m) = mean_c CE_c(m). Below 1: fails less than the reference.
- RR_c(m) = sum_l RR_{m,c,l} / (L * RR_{m,clean}): the recall kept under c; mRR(m) = mean_c RR_c(m).
- On a median error e (RTE, RRE): CE^e_c(m) = sum_l e_{m,c,l} / sum_l e_{ref,c,l}, and the growth
  G^e_c(m) = sum_l e_{m,c,l} / (L * e_{m,clean}); mCE^e and mG^e their means over corruptions.

A ratio whose denominator is 0 (a reference that never fails, a method with no clean success) is NaN and
left out of the mean, which says how many corruptions it averages.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

NUMBERS = ("rr", "rte_median", "rre_median")


def _ratio(top: float, bottom: float) -> float:
    return float(top / bottom) if bottom > 0 and np.isfinite(top) and np.isfinite(bottom) else float("nan")


def corruption_indices(levels: pd.DataFrame, clean: pd.DataFrame, reference: str) -> pd.DataFrame:
    """Per (method, corruption): CE, RR_c, CE_rte, G_rte, CE_rre, G_rre and the mean RR over the levels.

    Args:
        levels: one row per (method, corruption, level) with ``rr`` (share), ``rte_median``, ``rre_median``.
        clean: one row per method with the same numbers on the clean split.
        reference: the method the CE indices are relative to (must be among ``levels``' methods).
    """
    from ..errors import RegbenchError

    methods = list(dict.fromkeys(levels["method"]))
    if reference not in methods:
        raise RegbenchError(f"reference method {reference!r} has no corrupted runs here; methods: "
                            f"{', '.join(methods)} (choose one with --reference)")
    clean = clean.set_index("method")
    rows = []
    for corruption, block in levels.groupby("corruption", sort=False):
        ref = block[block["method"] == reference]
        for method, own in block.groupby("method", sort=False):
            n = len(own)
            out = {"method": method, "corruption": corruption, "levels": n, "mean_rr": float(own["rr"].mean()),
                   "ce": _ratio((1 - own["rr"]).sum(), (1 - ref["rr"]).sum()),
                   "rr_c": _ratio(own["rr"].sum(), n * clean.loc[method, "rr"]) if method in clean.index
                   else float("nan")}
            for e in ("rte", "rre"):
                key = f"{e}_median"
                out[f"ce_{e}"] = _ratio(own[key].sum(), ref[key].sum())
                out[f"g_{e}"] = (_ratio(own[key].sum(), n * clean.loc[method, key]) if method in clean.index
                                 else float("nan"))
            rows.append(out)
    return pd.DataFrame(rows)


def mean_indices(per_corruption: pd.DataFrame) -> pd.DataFrame:
    """Per method: mCE, mRR, mCE_rte, mG_rte, mCE_rre, mG_rre (NaN entries left out) and how many corruptions."""
    keys = {"ce": "mce", "rr_c": "mrr", "ce_rte": "mce_rte", "g_rte": "mg_rte", "ce_rre": "mce_rre",
            "g_rre": "mg_rre", "mean_rr": "mean_rr"}
    grouped = per_corruption.groupby("method", sort=False)
    out = grouped[list(keys)].mean().rename(columns=keys)
    out["corruptions"] = grouped.size()
    return out.reset_index()


def heatmap_figure(per_corruption: pd.DataFrame, value: str = "mean_rr", title: str | None = None):
    """A method x corruption heatmap of one index (default: RR averaged over the levels, in %), annotated."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    table = per_corruption.pivot_table(index="method", columns="corruption", values=value, sort=False)
    data = table.to_numpy(np.float64) * (100.0 if value == "mean_rr" else 1.0)
    fig = Figure(figsize=(1.2 + 0.9 * data.shape[1], 1.4 + 0.45 * data.shape[0]))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = ax.imshow(data, cmap="viridis" if value == "mean_rr" else "magma_r", aspect="auto")
    ax.set_xticks(range(data.shape[1]), table.columns, rotation=40, ha="right", fontsize=8)
    ax.set_yticks(range(data.shape[0]), table.index, fontsize=8)
    for (i, j), v in np.ndenumerate(data):
        if np.isfinite(v):
            ax.text(j, i, f"{v:.0f}" if value == "mean_rr" else f"{v:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if (v < np.nanmean(data)) == (value == "mean_rr") else "black")
    fig.colorbar(image, ax=ax, shrink=0.8)
    ax.set_title(title or ("RR (%) averaged over the levels" if value == "mean_rr" else value), fontsize=9)
    fig.tight_layout()
    return fig


def _f(value: float, decimals: int = 2) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{decimals}f}"


def robustness_markdown(levels: pd.DataFrame, clean: pd.DataFrame, reference: str, title: str,
                        thresholds_label: str) -> tuple[str, pd.DataFrame]:
    """The benchmark's report (Markdown) and its per-corruption indices: the mean indices per method, CE and
    RR_c per corruption, then every level's numbers."""
    per = corruption_indices(levels, clean, reference)
    means = mean_indices(per)
    lines = [f"# {title}", "",
             f"Success: {thresholds_label}. CE = sum over levels of the failure rate 1 - RR, over the reference "
             f"`{reference}`'s; RR_c = mean recall over the levels / clean recall; CE_rte / CE_rre the same sums of "
             f"median errors over the reference's, G_rte / G_rre the mean median error over the levels / the clean "
             f"one (definitions: docs/reports.md). m-: the mean over corruptions.", "",
             "## Indices per method", "",
             "| method | clean RR (%) | mean RR (%) | mCE | mRR | mCE_rte | mG_rte | mCE_rre | mG_rre | corruptions |",
             "|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    clean_rr = clean.set_index("method")["rr"]
    for r in means.to_dict("records"):
        lines.append(f"| {r['method']} | {_f(100 * clean_rr.get(r['method'], np.nan), 1)} | "
                     f"{_f(100 * r['mean_rr'], 1)} | {_f(r['mce'])} | {_f(r['mrr'])} | {_f(r['mce_rte'])} | "
                     f"{_f(r['mg_rte'])} | {_f(r['mce_rre'])} | {_f(r['mg_rre'])} | {r['corruptions']} |")
    corruptions = list(dict.fromkeys(per["corruption"]))
    for value, name in (("ce", "CE (failures relative to the reference; below 1 is better)"),
                        ("rr_c", "RR_c (recall kept under the corruption; 1 = none lost)")):
        table = per.pivot_table(index="method", columns="corruption", values=value, sort=False)
        lines += ["", f"## {name}", "", "| method | " + " | ".join(corruptions) + " |",
                  "|:--|" + "--:|" * len(corruptions)]
        for method, row in table.iterrows():
            lines.append(f"| {method} | " + " | ".join(_f(row.get(c, np.nan)) for c in corruptions) + " |")
    lines += ["", "## Every level", "", "| method | corruption | level | RR (%) | median RTE (cm) | median RRE (deg) | "
              "pairs |", "|:--|:--|--:|--:|--:|--:|--:|"]
    for r in clean.to_dict("records"):
        lines.append(f"| {r['method']} | clean | 0 | {_f(100 * r['rr'], 1)} | {_f(100 * r['rte_median'])} | "
                     f"{_f(r['rre_median'])} | {r.get('pairs', '')} |")
    for r in levels.to_dict("records"):
        lines.append(f"| {r['method']} | {r['corruption']} | {r['level']} | {_f(100 * r['rr'], 1)} | "
                     f"{_f(100 * r['rte_median'])} | {_f(r['rre_median'])} | {r.get('pairs', '')} |")
    return "\n".join(lines) + "\n", per
