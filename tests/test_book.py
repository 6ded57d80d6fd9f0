"""The book (``make book``) in a real browser: headless Chromium, driven by playwright.

The site is built once per module from the CI-size runs of the notebooks (shared with
tests/test_notebooks.py) and every page is opened from ``file://``, as a reader would:
each ``<img>`` loaded, the equations were typeset by MathJax (no raw TeX left in the
prose), no JavaScript error was logged, nothing was fetched from another host.
Screenshots go to ``<site>/screenshots/``.

Runs where Chromium is installed (``apt-get install chromium``; .ci/run does it) and is
skipped elsewhere, except in CI (``CI=true``), where a missing Chromium fails.
"""

import os
import re
from pathlib import Path

import pytest
from book_modules import build, check
from notebook_runs import REPO_ROOT, ci_runs, output_base

pytestmark = [pytest.mark.browser, pytest.mark.notebook]

IN_CI = os.environ.get("CI") == "true"


def require_browser():
    """The system's Chromium, or skip (fail in CI) with the reason."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        chromium, reason = None, "playwright is not installed (the test extra)"
    else:
        chromium, reason = check.find_chromium(), "no Chromium (apt-get install chromium)"
    if chromium is None:
        if IN_CI:
            pytest.fail(f"CI must run the browser test: {reason}")
        pytest.skip(reason)
    return chromium


@pytest.fixture(scope="module")
def site(request, tmp_path_factory):
    chromium = require_browser()
    base = output_base(tmp_path_factory)
    order = build.readme_order(REPO_ROOT / "README.md", REPO_ROOT / "notebooks")
    runs = ci_runs(base, order)
    failed = {stem: record.error for stem, record in runs.items() if not record.ok}
    if failed:
        pytest.fail(f"notebooks failed, no book: {failed}")
    pages = build.build_site(
        base / "notebooks", base / "site", order, readme=REPO_ROOT / "README.md"
    )
    reports = check.check_site(base / "site", chromium=chromium)
    return {"order": order, "pages": pages, "reports": {r.name: r for r in reports}}


def test_index_lists_the_notebooks_in_readme_order(site):
    index = (site["pages"][0]).read_text(encoding="utf-8")
    contents = index.split("<ol class='book-toc'>", 1)[1].split("</ol>", 1)[0]
    links = re.findall(r'href="([\w-]+)\.html"', contents)
    assert links == site["order"]
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    positions = [readme.index(f"{stem}.ipynb") for stem in site["order"]]
    assert positions == sorted(positions)
    documents = {f"{Path(d).stem}.html" for d in build.DOCUMENTS}
    assert set(site["reports"]) == {"index.html", *(f"{s}.html" for s in site["order"]), *documents}
    for document in documents:  # the index links to the equations too
        assert f'href="{document}"' in index


def test_every_image_loaded(site):
    broken = {name: r.broken_images for name, r in site["reports"].items() if r.broken_images}
    assert not broken, f"images that did not load: {broken}"
    for stem in site["order"]:
        assert site["reports"][f"{stem}.html"].images > 0, f"{stem}: no figure on the page"


def test_equations_typeset(site):
    for name, report in site["reports"].items():
        assert report.equations > 0, f"{name}: no equation typeset (did MathJax load?)"
        assert report.equation_errors == 0, f"{name}: {report.equation_errors} TeX errors"
    raw = {name: r.raw_tex for name, r in site["reports"].items() if r.raw_tex}
    assert not raw, f"raw TeX left in the text: {raw}"


def test_no_javascript_error_and_nothing_from_other_hosts(site):
    errors = {name: r.js_errors for name, r in site["reports"].items() if r.js_errors}
    assert not errors, f"JavaScript errors: {errors}"
    external = {n: r.external_requests for n, r in site["reports"].items() if r.external_requests}
    assert not external, f"the site fetched from other hosts: {external}"
    for page in site["pages"]:
        html = page.read_text(encoding="utf-8")
        assert not re.search(r"<(script|link)[^>]+(src|href)=[\"']?(https?:)?//", html), page


def test_every_link_within_the_site_leads_somewhere(site):
    """Links to the equations (``equations.html#eq-38``, rewritten from the notebooks'
    ``../docs/equations.md#eq-38``), heading anchors and the page navigation."""
    broken = {name: r.broken_links for name, r in site["reports"].items() if r.broken_links}
    assert not broken, f"links that lead nowhere: {broken}"
    equations = (site["pages"][0].parent / "01_one_point.html").read_text(encoding="utf-8")
    assert 'href="equations.html#eq-38"' in equations and 'href="../docs/' not in equations


def test_screenshots_saved(site):
    for name, report in site["reports"].items():
        assert report.screenshots, f"{name}: no screenshot"
        for path in report.screenshots:
            assert path.stat().st_size > 10_000, f"{path} looks empty"
