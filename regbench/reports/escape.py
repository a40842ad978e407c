"""Every string that reaches a report, escaped for its format. Names come from outside the harness (a plugin's
method name, a label, a run folder's name, a split's description) and must stay text:

- every format: a string is one line; control characters (newline, carriage return, tab, NUL, escape, Unicode line
  separators...) are written as visible ``\\xNN`` / ``\\uNNNN`` text, so a newline can never end a LaTeX comment or a
  Markdown table row and start a line of its own (``\\input{/etc/passwd}``);
- Markdown: HTML (``<``, ``>``, ``&``) and the Markdown punctuation that would format or link (``|*`\\`` and
  ``](``; an underscore inside a word, as in run ids, formats nothing on GitHub);
- LaTeX: the ten special characters and the few Unicode signs the tables use;
- CSV: a text cell that a spreadsheet would run as a formula (``=``, ``+``, ``-``, ``@``, tab, carriage return first)
  gets a leading apostrophe (OWASP's advice); numbers are left as numbers.
"""

from __future__ import annotations

import re
from typing import Any

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029\u0085]")


def one_line(text: Any) -> str:
    """``text`` as one line: each control character written out as ``\\xNN`` (or ``\\uNNNN``)."""
    def visible(match: re.Match) -> str:
        code = ord(match.group())
        return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"

    return _CONTROL.sub(visible, str(text))


_MARKDOWN = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "\\": "\\\\", "|": "\\|", "*": "\\*", "`": "\\`"}
_MARKDOWN_RE = re.compile("[" + re.escape("".join(_MARKDOWN)) + "]")


def markdown(text: Any) -> str:
    """Text for a Markdown table cell or line: one line, no HTML, no formatting."""
    # brackets stay (split variants print as "sim [sigma=0.5]"); "](" is what would make them a link
    return _MARKDOWN_RE.sub(lambda m: _MARKDOWN[m.group()], one_line(text)).replace("](", "]\\(")


_LATEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
          "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "|": r"\textbar{}", "<": r"$<$",
          ">": r"$>$", "†": r"$^\dagger$", "∼": r"$\sim$", "–": "--", "²": r"$^2$", "≤": r"$\le$"}
_LATEX_RE = re.compile("[" + re.escape("".join(_LATEX)) + "]")


def latex(text: Any) -> str:
    """Text for LaTeX (a cell, a caption): one line, every special character escaped."""
    return _LATEX_RE.sub(lambda m: _LATEX[m.group()], one_line(text))


def latex_comment(text: Any) -> str:
    """Text after ``%`` on a comment line: one line (a newline would end the comment), nothing else changed."""
    return one_line(text)


_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value: Any) -> Any:
    """A CSV cell: text one line and never a spreadsheet formula; anything else (numbers, None) as it is."""
    if not isinstance(value, str):
        return value
    if value.startswith(_FORMULA_START):
        value = "'" + value
    return one_line(value)


def csv_frame(df):
    """A copy of the DataFrame ``df`` whose text cells are :func:`csv_cell`'s (column names too)."""
    from pandas.api.types import is_numeric_dtype

    out = df.copy()
    for column in out.columns:
        if not is_numeric_dtype(out[column]):  # object or string columns: text (numbers stay numbers)
            out[column] = out[column].astype(object).map(csv_cell)
    out.columns = [csv_cell(str(c)) for c in out.columns]
    return out
