"""A small reader of the tables of the PosDiffNet paper's LaTeX source, written for the transcription test.

It knows only what those tables use: ``\\hline``, ``&`` and ``\\\\`` at brace depth 0, ``\\multirow``,
``\\tabincell``, ``\\textbf`` / ``\\underline`` marks, ``$\\sim$`` and unit suffixes (``0.13s``, ``2.71GB``).
"""

from __future__ import annotations

import re
from pathlib import Path

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "posdiffnet_aaai24.tex"


def _split_top(text: str, sep: str) -> list[str]:
    """Split at ``sep`` where it is not inside braces."""
    parts, depth, start, i = [], 0, 0, 0
    while i < len(text):
        ch = text[i]
        if ch == "\\" and text.startswith(sep, i) and depth == 0:
            parts.append(text[start:i])
            i += len(sep)
            start = i
            continue
        if ch == "\\":  # an escaped character (\&, \{, \%) or a command: skip the next character
            if text.startswith(sep, i) and depth == 0:
                pass
            i += 2
            continue
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append(text[start:i])
            start = i + 1
        i += 1
    parts.append(text[start:])
    return parts


def _unwrap(text: str, command: str, skip_args: int = 0) -> str:
    """``\\command{a}{b}...{x}`` -> ``x`` (the last argument kept; ``skip_args`` arguments before it dropped)."""
    while True:
        at = text.find("\\" + command)
        if at < 0:
            return text
        i = at + len(command) + 1
        args = []
        while len(args) <= skip_args:
            while i < len(text) and text[i] in " \t\n":
                i += 1
            if i >= len(text) or text[i] != "{":
                break
            depth, j = 0, i
            while True:
                depth += {"{": 1, "}": -1}.get(text[j], 0)
                if depth == 0:
                    break
                j += 1
            args.append(text[i + 1:j])
            i = j + 1
        text = text[:at] + (args[-1] if args else "") + text[i:]


def clean(cell: str) -> str:
    """A cell's text as a reader sees it: marks, \\cite and LaTeX spacing removed, whitespace collapsed."""
    text = re.sub(r"\\hline|\\cline\{[^}]*\}", "", cell)
    text = re.sub(r"\\cite\{[^}]*\}", "", text)
    text = _unwrap(text, "multirow", 2)
    text = _unwrap(text, "multicolumn", 2)
    text = _unwrap(text, "tabincell", 1)
    for command in ("textbf", "underline", "textit"):
        text = _unwrap(text, command)
    text = text.replace("$\\sim$", "~").replace("$^2$", "²").replace("($^\\circ$)", "(deg)")
    text = text.replace("\\&", "&").replace("\\%", "%").replace("\\\\", " ")
    text = text.replace("{", "").replace("}", "")
    return " ".join(text.split())


NUMBER = re.compile(r"^~?\d+(\.\d+)?(s|GB)?$|^N/A$")


def value_text(cell: str) -> str:
    """A numeric cell as transcribed: the digits as printed, ``~`` kept, unit suffixes dropped."""
    return re.sub(r"(s|GB)$", "", clean(cell))


def table_rows(label: str, tex: str | None = None) -> list[tuple[str, list[str]]]:
    """(first cells, numeric cells) of each data row of the table with ``\\label{label}``.

    The first cells are the non-numeric leading cells joined by " | " (a row group such as the weather carries
    down to the rows below it, as \\multirow shows it).
    """
    tex = PAPER_TEX.read_text() if tex is None else tex
    at = tex.index(f"\\label{{{label}}}")
    start = tex.rfind("\\begin{table", 0, at)
    end = tex.index("\\end{table", at)
    body = "\n".join(line for line in tex[start:end].splitlines() if "\\newcommand" not in line)
    body = body[body.index("\\begin{tabular}"):body.index("\\end{tabular}")]
    body = body[body.index("}", body.index("}{") + 2) + 1:]  # drop \begin{tabular}{spec}
    rows, group = [], ""
    for raw in _split_top(body, "\\\\"):
        cells = [c for c in _split_top(raw, "&")]
        texts = [clean(c) for c in cells]
        numeric = [i for i, t in enumerate(texts) if NUMBER.match(t)]
        if not numeric or numeric[0] == 0:
            continue
        first = numeric[0]
        if not all(NUMBER.match(t) for t in texts[first:]):
            continue
        leading = texts[:first]
        if len(leading) > 1:
            group = leading[0] or group
            leading = [group, *leading[1:]]
        rows.append((" | ".join(leading), [value_text(c) for c in cells[first:]]))
    return rows
