"""The documentation site in a real browser: every page of the built site, opened in headless
Chromium with no network, loads without a failed request or a console error, shows every image,
typesets every formula and links only to pages and anchors that exist.

The test command installs Chromium (`scripts/_browser.sh`), Playwright (the ``docs`` extra) and
the site's own MathJax (`scripts/_docs_assets.sh`). With ``DOCS_SCREENSHOTS=DIR`` a full-page
screenshot of every page is written there, to look at.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urldefrag, urlparse

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MATHJAX = ROOT / "docs" / "javascripts" / "mathjax" / "tex-mml-chtml.js"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (scripts/_browser.sh installs it)"),
    pytest.mark.skipif(
        not MATHJAX.exists(), reason="no MathJax copy (scripts/_docs_assets.sh fetches it)"
    ),
]
playwright = pytest.importorskip("playwright.sync_api", reason="playwright (the docs extra)")
pytest.importorskip("mkdocs", reason="mkdocs (the docs extra)")


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """The built site, served on localhost: ``(base url, folder)``."""
    folder = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(folder)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
    )
    server, base = _serve(folder)
    yield base, folder
    server.shutdown()


def _pages(folder: Path) -> list[str]:
    """Every page of the site, as paths relative to its root."""
    pages = sorted(path.relative_to(folder).as_posix() for path in folder.rglob("*.html"))
    return [page for page in pages if page != "404.html"]


def _serve(folder: Path) -> tuple[ThreadingHTTPServer, str]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=folder))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


# the text (its start) of every formula of the page that MathJax has not typeset
UNTYPESET = """() => [...document.querySelectorAll('.arithmatex')]
    .filter(e => !e.querySelector('mjx-container'))
    .map(e => e.textContent.slice(0, 60))"""


def site_problems(
    base: str, folder: Path, screenshots: str | None = None, *, typeset_timeout_s: float = 120.0
) -> list[str]:
    """Everything wrong with the site served at ``base`` from ``folder`` (see the module
    docstring), one line each; every page is opened, and a formula counts as not typeset once
    ``typeset_timeout_s`` have passed without it."""
    problems: list[str] = []
    anchors: dict[str, set[str]] = {}
    links: list[tuple[str, str]] = []  # (page, target url)
    with playwright.sync_playwright() as driver:
        browser = driver.chromium.launch(
            executable_path=CHROMIUM,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
            ],
        )
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        # nothing outside the site may be fetched: the docs must work offline
        page.route(
            "**/*",
            lambda route: (
                route.continue_() if route.request.url.startswith(base) else route.abort()
            ),
        )
        current = {"name": ""}
        page.on(
            "requestfailed",
            lambda request: problems.append(
                f"{current['name']}: failed request {request.url} ({request.failure})"
            ),
        )
        page.on(
            "response",
            lambda response: (
                problems.append(f"{current['name']}: HTTP {response.status} for {response.url}")
                if response.status >= 400
                else None
            ),
        )
        page.on(
            "console",
            lambda message: (
                problems.append(f"{current['name']}: console {message.text}")
                if message.type == "error"
                else None
            ),
        )
        page.on("pageerror", lambda error: problems.append(f"{current['name']}: {error}"))
        for name in _pages(folder):
            current["name"] = name
            page.goto(base + name, wait_until="networkidle")
            page.evaluate(
                "() => window.MathJax && window.MathJax.startup"
                " ? window.MathJax.startup.promise : null"
            )
            # the fonts the typeset formulas ask for load after "networkidle": wait for them,
            # or leaving the page aborts them and the next page is blamed for a failed request
            page.evaluate("() => document.fonts.ready.then(() => null)")
            page.wait_for_load_state("networkidle")
            # MathJax typesets at start-up, then clears and typesets again on mkdocs-material's
            # document$: on the longest page of a loaded machine that pass may still be running
            with contextlib.suppress(playwright.TimeoutError):  # those left are reported
                page.wait_for_function(
                    f"() => ({UNTYPESET})().length === 0", timeout=1000 * typeset_timeout_s
                )
            untypeset = page.evaluate(UNTYPESET)
            problems += [f"{name}: formula not typeset: {text!r}" for text in untypeset]
            broken = page.evaluate(
                """() => [...document.images]
                    .filter(i => !i.complete || i.naturalWidth === 0).map(i => i.src)"""
            )
            problems += [f"{name}: image does not load: {src}" for src in broken]
            anchors[name] = set(
                page.evaluate("() => [...document.querySelectorAll('[id]')].map(e => e.id)")
            )
            hrefs = page.evaluate(
                "() => [...document.querySelectorAll('a[href]')].map(a => a.href)"
            )
            links += [(name, href) for href in hrefs if href.startswith(base)]
            if screenshots:
                target = Path(screenshots) / (name.replace("/", "__") + ".png")
                target.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(target), full_page=True)
        browser.close()
    for name, href in links:
        target, fragment = urldefrag(href)
        path = urlparse(target).path.lstrip("/")
        if path == "" or path.endswith("/"):
            path += "index.html"
        if not (folder / path).exists():
            problems.append(f"{name}: link to a missing page {href}")
        elif fragment and path in anchors and fragment not in anchors[path]:
            problems.append(f"{name}: link to a missing anchor {href}")
    assert len(anchors) == len(_pages(folder))  # every page was opened
    return sorted(set(problems))


def test_every_page_loads_typesets_and_links_within_the_site(site: tuple[str, Path]) -> None:
    base, folder = site
    problems = site_problems(base, folder, os.environ.get("DOCS_SCREENSHOTS"))
    assert not problems, "\n".join(problems)
    assert len(_pages(folder)) >= 20


def test_a_broken_copy_of_the_site_is_caught(site: tuple[str, Path], tmp_path: Path) -> None:
    """The checks fail where a page loses MathJax, an image or an anchor it links to."""
    broken = tmp_path / "broken"
    shutil.copytree(site[1], broken)
    amcl = broken / "components" / "amcl" / "index.html"
    amcl.write_text(amcl.read_text().replace("mathjax/tex-mml-chtml.js", "mathjax/missing.js"))
    report = broken / "examples" / "report" / "index.html"
    report.write_text(report.read_text().replace("error_vs_tail.png", "no_such_plot.png"))
    home = broken / "index.html"
    home.write_text(
        home.read_text().replace("</article>", '<a href="#no-such-anchor">x</a></article>')
    )
    server, base = _serve(broken)
    try:
        problems = "\n".join(site_problems(base, broken, typeset_timeout_s=5.0))
    finally:
        server.shutdown()
    assert "components/amcl/index.html: formula not typeset" in problems
    assert "components/amcl/index.html: HTTP 404" in problems
    assert "examples/report/index.html: image does not load" in problems
    assert "index.html: link to a missing anchor" in problems
