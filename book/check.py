"""Open the book in headless Chromium and check what a reader would see.

``python book/check.py [build/site]`` (``make book`` runs it when Chromium is installed)
opens ``index.html`` and every page from ``file://``, as a reader would, and reports per
page: images that did not load (natural width 0), equations left as raw TeX (``$`` in
the visible text of the prose) or that MathJax could not typeset, JavaScript errors
(console errors, uncaught exceptions, failed requests), any request to another host
(the site must work offline) and links that lead nowhere or out of the site (a missing
file, or a ``#fragment`` that no element of the target has as its ``id``). It saves a
screenshot of the top of each page and of its first figure into ``<site>/screenshots/``.

Chromium is the system's (Debian: ``apt-get install chromium``), driven by playwright
with ``executable_path``; playwright's own browser download is never used.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import sys
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit
from urllib.request import url2pathname

#: Flags for a headless Chromium in a container, without any network of its own.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1200, "height": 900}

#: Visible text of the prose (markdown cells, the index) without MathJax's own output.
PROSE_TEXT = """() => {
  const prose = '.jp-MarkdownCell .jp-RenderedHTMLCommon, .book-index main';
  const parts = document.querySelectorAll(prose);
  return Array.from(parts).map(part => {
    const copy = part.cloneNode(true);
    copy.querySelectorAll('mjx-container, code, pre').forEach(e => e.remove());
    return copy.textContent;
  }).join('\\n');
}"""


@dataclass
class PageReport:
    """What one page showed."""

    name: str
    images: int = 0
    broken_images: list[str] = field(default_factory=list)
    equations: int = 0
    equation_errors: int = 0
    raw_tex: list[str] = field(default_factory=list)
    js_errors: list[str] = field(default_factory=list)
    external_requests: list[str] = field(default_factory=list)
    screenshots: list[Path] = field(default_factory=list)
    broken_links: list[str] = field(default_factory=list)

    @property
    def problems(self) -> list[str]:
        found = []
        if self.broken_images:
            found.append(f"{len(self.broken_images)} images did not load")
        if self.equation_errors:
            found.append(f"{self.equation_errors} equations MathJax could not typeset")
        if self.raw_tex:
            found.append(f"raw TeX in the text: {self.raw_tex[:3]}")
        if self.js_errors:
            found.append(f"JavaScript errors: {self.js_errors[:3]}")
        if self.external_requests:
            found.append(f"requests to other hosts: {self.external_requests[:3]}")
        if self.broken_links:
            found.append(f"links that lead nowhere: {self.broken_links[:3]}")
        return found


def find_chromium() -> str | None:
    """Path of the system's Chromium, or None."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


def _raw_tex(text: str) -> list[str]:
    snippets = []
    start = 0
    while (index := text.find("$", start)) >= 0:
        snippets.append(" ".join(text[max(0, index - 40) : index + 40].split()))
        start = index + 1
    return snippets


class _Ids(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids = set()

    def handle_starttag(self, tag, attrs):
        # any element's id; the old-style name only on <a>, as browsers take it
        wanted = ("id", "name") if tag == "a" else ("id",)
        self.ids.update(value for name, value in attrs if name in wanted and value)


@functools.cache
def _element_ids(path: Path) -> frozenset[str]:
    """The ``id`` attributes of the HTML file ``path`` (and ``name`` of its ``<a>``), read
    once per file (`check_site` forgets them when it starts)."""
    parser = _Ids()
    parser.feed(path.read_text(encoding="utf-8", errors="replace"))
    return frozenset(parser.ids)


def broken_links(hrefs, site_dir) -> list[str]:
    """Those of the absolute ``hrefs`` (``file:`` URLs; other schemes are not followed)
    that leave ``site_dir``, whose file does not exist, or whose fragment is no ``id`` in
    it (``#top`` is the top of any page)."""
    site_dir = Path(site_dir).resolve()
    broken = []
    for href in hrefs:
        parts = urlsplit(href)
        if parts.scheme != "file":
            continue
        target = Path(url2pathname(parts.path)).resolve()
        if site_dir not in target.parents or not target.is_file():
            broken.append(href)
        elif parts.fragment and parts.fragment.lower() != "top":
            # as a browser does: the fragment as it is, then percent-decoded
            ids = _element_ids(target)
            if parts.fragment not in ids and unquote(parts.fragment) not in ids:
                broken.append(href)
    return broken


def check_page(browser, path: Path, screenshots: Path | None) -> PageReport:
    report = PageReport(name=path.name)
    page = browser.new_page(viewport=VIEWPORT)
    page.on("console", lambda m: m.type == "error" and report.js_errors.append(m.text))
    page.on("pageerror", lambda e: report.js_errors.append(f"uncaught: {e}"))
    page.on("requestfailed", lambda r: report.js_errors.append(f"failed request {r.url[:120]}"))
    page.on(
        "request",
        lambda r: r.url.startswith(("file:", "data:")) or report.external_requests.append(r.url),
    )
    try:
        page.goto(path.resolve().as_uri(), wait_until="load")
        if page.evaluate("() => !!(window.MathJax && MathJax.startup)"):
            page.evaluate("() => MathJax.startup.promise")
        else:
            report.js_errors.append("MathJax did not load")
        report.equations = page.evaluate("() => document.querySelectorAll('mjx-container').length")
        report.equation_errors = page.evaluate(
            "() => document.querySelectorAll('mjx-merror, [data-mjx-error]').length"
        )
        images = page.evaluate(
            "() => Array.from(document.images).map(i => [i.complete && i.naturalWidth, i.alt || "
            "i.src.slice(0, 60)])"
        )
        report.images = len(images)
        report.broken_images = [label for width, label in images if not width]
        report.raw_tex = _raw_tex(page.evaluate(PROSE_TEXT))
        hrefs = page.evaluate("() => Array.from(document.querySelectorAll('a[href]'), a => a.href)")
        report.broken_links = broken_links(hrefs, path.parent)
        if screenshots is not None:
            screenshots.mkdir(parents=True, exist_ok=True)
            top = screenshots / f"{path.stem}.png"
            page.screenshot(path=str(top))
            report.screenshots.append(top)
            first = page.locator(".jp-OutputArea-output img").first
            if first.count():
                first.scroll_into_view_if_needed()
                figure = screenshots / f"{path.stem}-figure.png"
                page.screenshot(path=str(figure))
                report.screenshots.append(figure)
    finally:
        page.close()
    return report


def check_site(site_dir, screenshots_dir=None, chromium=None) -> list[PageReport]:
    """Check ``index.html`` and every other page of ``site_dir``; one report per page."""
    from playwright.sync_api import sync_playwright

    site_dir = Path(site_dir)
    _element_ids.cache_clear()  # pages of an earlier build in this process may have changed
    chromium = chromium or find_chromium()
    if chromium is None:
        raise RuntimeError("no Chromium: apt-get install chromium")
    pages = [
        site_dir / "index.html",
        *sorted(p for p in site_dir.glob("*.html") if p.name != "index.html"),
    ]
    screenshots = Path(screenshots_dir) if screenshots_dir else site_dir / "screenshots"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            return [check_page(browser, page, screenshots) for page in pages]
        finally:
            browser.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", nargs="?", default="build/site")
    parser.add_argument(
        "--if-available",
        action="store_true",
        help="skip (exit 0) when Chromium or playwright is missing",
    )
    args = parser.parse_args(argv)
    try:
        import playwright  # noqa: F401
    except ImportError:
        playwright = None
    if find_chromium() is None or playwright is None:
        missing = "Chromium (apt-get install chromium)" if playwright else "playwright"
        print(f"book check: skipped, no {missing}", file=sys.stderr)
        return 0 if args.if_available else 2
    reports = check_site(args.site)
    bad = 0
    for report in reports:
        problems = report.problems
        bad += bool(problems)
        status = "; ".join(problems) if problems else "ok"
        print(
            f"{report.name:24s} {report.images:3d} images, {report.equations:4d} equations: "
            f"{status}"
        )
    print(f"screenshots in {Path(args.site) / 'screenshots'}/")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
