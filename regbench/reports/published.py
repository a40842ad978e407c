"""Published numbers beside measured ones: tables of a paper, shipped as data in ``published/NAME.toml``.

    regbench report runs/* --published posdiffnet_aaai24                      # every table of the paper
    regbench report runs/* --published posdiffnet_aaai24:kitti_training,ablation_modules

A published value is placed in a report table only where it means the same thing as the measured numbers
there: the same split (a split's ``-paper`` variant, the paper's input setting, counts as the same) and the
same convention (the paper's Euler MAE / RMSE in the paper-convention table; recall numbers only under the
thresholds the paper used). Published rows are never ranked, print as the paper printed them, in italics with
a dagger, and a footnote says where they come from and that they were not measured here.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from functools import cache
from importlib import resources

from ..errors import RegbenchError, UnknownNameError
from ..metrics.pose_error import Thresholds

DAGGER = "†"
# published convention -> (report table name, thresholds name it needs, or None)
CONVENTION_TABLES = {"paper": ("paper", None), "recall-mac": ("recall", "mac"), "3dmatch-rr": ("indoor", None)}


@dataclass(frozen=True)
class PublishedValue:
    """One number of a published table, with everything needed to place it and to say where it comes from."""

    source: str  # "posdiffnet_aaai24"
    table: str  # the table's key
    row: str  # as printed
    column: str  # as named in the data file
    text: str  # as printed: "4.30", "~32", "N/A"
    unit: str
    convention: str
    citation: str
    split: str | None  # the regbench split it was measured on (None: the paper names none)
    metric: str | None  # the regbench summary key it corresponds to
    group: str = ""  # the table's row group, where it has one ("Rain")
    variant: str = ""  # for ablation rows: the regbench method and -o overrides that make it
    asked: bool = False  # its table was named (NAME:TABLE), not only its set (NAME)

    @property
    def value(self) -> float:
        text = self.text.lstrip("~")
        return float("nan") if text == "N/A" else float(text)

    @property
    def approximate(self) -> bool:
        return self.text.startswith("~")


@dataclass(frozen=True)
class PublishedTable:
    key: str
    number: str
    title: str
    trained_on: str
    convention: str
    tag: str
    note: str
    source: str
    citation: str

    def footnote(self) -> str:
        trained = f", trained on {self.trained_on}" if self.trained_on else ""
        note = f"; {self.note}" if self.note else ""
        return (f"{DAGGER} {self.tag}: reported in {self.citation}, {self.number} ({self.title}{trained}); "
                f"not measured here{note}.")


def available() -> list[str]:
    """Names of the shipped published sets (the data files' stems)."""
    folder = resources.files(__package__) / "published"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


@cache
def _load(name: str) -> tuple[dict, tuple[PublishedTable, ...], tuple[PublishedValue, ...]]:
    if name not in available():
        raise UnknownNameError("published set", name, available())
    data = tomllib.loads((resources.files(__package__) / "published" / f"{name}.toml").read_text())
    source = data["source"]
    tables, values = [], []
    for table in data["tables"]:
        tables.append(PublishedTable(table["key"], table["number"], table["title"], table.get("trained_on", ""),
                                     table["convention"], table["tag"], table.get("note", ""), name,
                                     source["citation"]))
        columns = table["columns"]
        for row in table["rows"]:
            if len(row["values"]) != len(columns):
                raise RegbenchError(f"{name}.toml: table {table['key']!r} row {row['row']!r} has "
                                    f"{len(row['values'])} values for {len(columns)} columns")
            for column, text in zip(columns, row["values"]):
                values.append(PublishedValue(name, table["key"], row["row"], column["name"], text, column["unit"],
                                             table["convention"], source["citation"],
                                             row.get("split", column.get("split")), column.get("metric"),
                                             row.get("group", ""), row.get("regbench", "")))
    return source, tuple(tables), tuple(values)


def published_tables(name: str) -> tuple[PublishedTable, ...]:
    return _load(name)[1]


def published_values(spec: str) -> list[PublishedValue]:
    """The values a ``--published`` argument names: ``NAME`` (every table) or ``NAME:KEY[,KEY...]``."""
    name, _, keys = spec.partition(":")
    _, tables, values = _load(name.strip())
    known = [t.key for t in tables]
    wanted = [k.strip() for k in keys.split(",") if k.strip()] if keys else known
    for key in wanted:
        if key not in known:
            raise UnknownNameError(f"table of {name}", key, known)
    return [replace(v, asked=bool(keys)) for v in values if v.table in wanted]


def table_info(value: PublishedValue) -> PublishedTable:
    return next(t for t in published_tables(value.source) if t.key == value.table)


def split_matches(published_split: str | None, report_split: str) -> bool:
    """A published split stands beside a report's column group of that name or of its ``-paper`` variant."""
    return bool(published_split) and report_split in (published_split, f"{published_split}-paper")


def protocol_problems(run) -> str:
    """Why a run does not follow its split's published protocol ("" where it does): split overrides (other
    sequences, fewer frames) or a ``--limit`` (not the full pair set). The input setting is the split's own
    (``kitti-paper`` is the paper's), checked by :func:`split_matches`."""
    from .variants import split_overrides

    problems = []
    overrides = split_overrides(run.meta)
    if overrides:
        problems.append("run with " + " ".join(f"-s {k}={v}" for k, v in overrides.items()))
    limits = [s.get("limit") for s in run.meta.get("sessions") or []] or [run.meta.get("limit")]
    if any(limits):
        problems.append(f"limited to {max(int(x) for x in limits if x)} pairs (--limit), not the full pair set")
    return "; ".join(problems)


@dataclass(frozen=True)
class PublishedRow:
    """A row of published numbers in one report table: ``cells`` maps (split group, summary key) -> text."""

    name: str
    table: PublishedTable
    cells: dict[tuple[str, str], str]


def rows_for(table_name: str, column_keys: list[str], splits: list[str], values: list[PublishedValue],
             thresholds: Thresholds, protocol: dict[str, str] | None = None) -> list[PublishedRow]:
    """The published rows that belong in one report table, in the order of the data file; ``protocol`` (column
    group -> why its runs do not follow the published protocol, "" where they do) keeps them from groups that
    do not (:func:`unplaced_notes` says why)."""
    rows: dict[tuple[str, str, str, str], PublishedRow] = {}
    protocol = protocol or {}
    for value in values:
        target, needs = CONVENTION_TABLES.get(value.convention, (None, None))
        if target != table_name or (needs and thresholds.name != needs) or value.metric not in column_keys:
            continue
        for split in splits:
            if not split_matches(value.split, split) or protocol.get(split):
                continue
            info = table_info(value)
            key = (value.source, value.table, value.group, value.row)
            row = rows.get(key)
            if row is None:
                row = rows[key] = PublishedRow(f"{value.row} {DAGGER} ({info.tag})", info, {})
            if not math.isnan(value.value) or value.text == "N/A":
                row.cells[(split, value.metric)] = value.text.replace("~", "∼")
    return list(rows.values())


def unplaced_notes(values: list[PublishedValue], splits: list[str], thresholds: Thresholds,
                   protocol: dict[str, str] | None = None) -> list[str]:
    """Why asked-for tables put nothing in the report: no matching split, or another convention. The tables of a
    whole set (``--published NAME``) for splits the report does not have are listed in one line per set; a table
    named explicitly (``NAME:TABLE``) gets its own note. Tables kept from a column group whose runs do not follow
    the published protocol (``protocol``: group -> why) are said to be, with the reason."""
    notes = []
    protocol = protocol or {}
    for split in splits:
        if protocol.get(split) and any(split_matches(v.split, split.split(" [")[0]) for v in values):
            notes.append(f"`{split}`: published numbers are not placed beside it: its runs do not follow the "
                         f"published protocol ({protocol[split]})")
    by_table: dict[tuple[str, str], list[PublishedValue]] = {}
    for value in values:
        by_table.setdefault((value.source, value.table), []).append(value)
    elsewhere: dict[str, list[str]] = {}
    for (source, key), members in by_table.items():
        info = table_info(members[0])
        target, needs = CONVENTION_TABLES.get(info.convention, (None, None))
        if not any(split_matches(v.split, s) for v in members for s in splits) and not members[0].asked:
            elsewhere.setdefault(source, []).append(key)
        elif not any(split_matches(v.split, s) for v in members for s in splits):
            wanted = sorted({v.split for v in members if v.split})
            notes.append(f"{source}:{key} ({info.number}) names " + (
                f"split(s) {', '.join(wanted)}, none of which this report has" if wanted else "no split")
                + ": not shown")
        elif target is None:
            notes.append(f"{source}:{key} ({info.number}) has no measured counterpart ({info.convention}): not shown")
        elif needs and thresholds.name != needs:
            notes.append(f"{source}:{key} ({info.number}) uses {needs} recall thresholds; this report uses "
                         f"{thresholds.name}: rerun with --thresholds {needs} to see it")
    for source, keys in elsewhere.items():
        notes.append(f"{source}: {len(keys)} table{'s' if len(keys) > 1 else ''} for splits this report does not "
                     f"have, not shown: {', '.join(keys)}")
    return notes
