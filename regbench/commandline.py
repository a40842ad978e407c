"""Command lines that reproduce what regbench did: the words of ``regbench run`` / ``show`` for a recipe's parts,
shell-quoted once, here. :meth:`regbench.recipe.Recipe.to_argv` builds them from a recipe (a sweep's cell
commands); a report, which sees only what a run folder recorded, builds them from the recorded values."""

from __future__ import annotations

import shlex
from collections.abc import Iterable


def recipe_words(*, method: str | None = None, split: str, method_overrides: Iterable[tuple[str, str]] = (),
                 split_overrides: Iterable[tuple[str, str]] = (), perturb: Iterable[str] = (), seed: int | None = None,
                 data_root: str | None = None, plugins: Iterable[str] = ()) -> list[str]:
    """The options that name a recipe, in the order ``regbench run --help`` lists them."""
    words = (["--method", method] if method else []) + ["--split", split]
    for flag, pairs in (("-o", method_overrides), ("-s", split_overrides)):
        for key, value in pairs:
            words += [flag, f"{key}={value}"]
    for spec in perturb:
        words += ["--perturb", spec]
    words += ["--seed", str(seed)] if seed is not None else []
    words += ["--data-root", str(data_root)] if data_root else []
    for plugin in plugins:
        words += ["--plugin", str(plugin)]
    return words


def shell_line(words: Iterable[object]) -> str:
    """One line a POSIX shell reads back as exactly these words."""
    return shlex.join(str(w) for w in words)
