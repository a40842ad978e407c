"""Render a page in the system's headless Chromium (Debian's ``chromium``) through Playwright, and report what a
reader would see: console errors, every request the page made, the tables' cells, the figures' rendered
sizes; optionally a screenshot and a printed PDF. Playwright is told where the system browser is, so it
downloads nothing."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

try:
    from .conftest import missing
except ImportError:  # imported as a top-level module by scripts/report_example.py
    from conftest import missing


def chromium() -> str:
    """The system Chromium, or a skip (a failure where CI requires the browser: REGBENCH_REQUIRE_BROWSER=1)."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    problem = None if path else "no chromium on PATH (Debian: apt-get install chromium; scripts/bootstrap.sh does)"
    if path:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            problem = "playwright is not installed (pip install -e '.[browser]')"
    if problem:
        missing("REGBENCH_REQUIRE_BROWSER", problem)
    return path


@dataclass
class PageFacts:
    console_errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    tables: dict[str, list[list[str]]] = field(default_factory=dict)  # data-table -> rows of cell texts (body)
    figures: list[tuple[float, float]] = field(default_factory=list)  # rendered width, height of each figure
    title: str = ""


_READ_TABLES = """() => {
  const out = {};
  document.querySelectorAll("table[data-table]").forEach(t => {
    out[t.dataset.table] = Array.from(t.tBodies[0].rows).map(r => Array.from(r.cells).map(c => c.textContent.trim()));
  });
  return out;
}"""

_READ_FIGURES = """() => Array.from(document.querySelectorAll("figure.plot svg, figure.plot img")).map(e => {
  const r = e.getBoundingClientRect(); return [r.width, r.height];
})"""


def render(page_path: Path, screenshot: Path | None = None, pdf: Path | None = None, full_page: bool = True,
           viewport: tuple[int, int] = (1366, 800), actions=None) -> PageFacts:
    """Open ``page_path`` as a file URL; every request other than the page itself is recorded and refused.

    ``actions(page)`` may click around before the tables are read (sorting); ``pdf`` prints the page as
    Chromium's print preview would, on A4.
    """
    from playwright.sync_api import sync_playwright

    url = Path(page_path).resolve().as_uri()
    facts = PageFacts()
    with sync_playwright() as p:
        # --no-sandbox: the suite runs as root in CI, where Chromium's sandbox refuses to start
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        try:
            context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
            page = context.new_page()
            page.on("console", lambda m: facts.console_errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: facts.console_errors.append(f"page error: {e}"))
            page.on("requestfailed", lambda r: facts.console_errors.append(f"request failed: {r.url}")
                    if r.url != url else None)
            page.on("request", lambda r: facts.requests.append(r.url))
            context.route("**/*", lambda route: route.continue_() if route.request.url == url else route.abort())
            page.goto(url, wait_until="load")
            if actions is not None:
                actions(page)
            facts.title = page.title()
            facts.tables = page.evaluate(_READ_TABLES)
            facts.figures = [tuple(size) for size in page.evaluate(_READ_FIGURES)]
            if screenshot is not None:
                page.screenshot(path=str(screenshot), full_page=full_page)
            if pdf is not None:
                page.emulate_media(media="print")
                page.pdf(path=str(pdf), format="A4", landscape=True, print_background=True)
        finally:
            browser.close()
    return facts
