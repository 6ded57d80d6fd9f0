"""The book's links and blurbs, from the sources (no browser, no notebook run).

tests/test_book.py opens the built site in Chromium; these check what it is built from:
every link of a notebook or of the README to a document of the repository names one that
the site renders (`book.build.DOCUMENTS`) and an anchor that exists there, and each
notebook's first paragraph, the blurb of the index, reads as a sentence.
"""

import re
from pathlib import Path

import nbformat
import pytest
from book_modules import build, check

REPO_ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO_ROOT / "notebooks").glob("*.ipynb"))


#: A link of the rendered markdown to a markdown file of the repository:
#: ``href="path.md#fragment"`` (inline, titled and reference-style links alike).
MD_HREF = re.compile(
    r"""(?<![\w:-])href\s*=\s*(["'])([^"'\s#:]+\.md)(#[^"'\s]*)?\1""", flags=re.IGNORECASE
)


def document_links(markdown):
    """``(target, fragment)`` of each link of ``markdown`` to a ``.md`` file, read from the
    HTML the book renders it to (so no link syntax is missed, and code spans are skipped)."""
    return [
        (target, fragment) for _, target, fragment in MD_HREF.findall(build._markdown(markdown))
    ]


def anchors(path):
    """The ``<a id=...>`` (or ``name=``) anchors a markdown document writes out."""
    text = path.read_text(encoding="utf-8")
    return set(re.findall(r"""<a\s+(?:id|name)=["']([^"']+)["']""", text))


def markdown_sources():
    """``(label, folder, markdown)`` of every markdown cell and of the README."""
    for path in NOTEBOOKS:
        notebook = nbformat.read(path, as_version=4)
        for index, cell in enumerate(notebook.cells):
            if cell.cell_type == "markdown":
                yield f"{path.name} cell {index}", path.parent, cell.source
    yield "README.md", REPO_ROOT, (REPO_ROOT / "README.md").read_text(encoding="utf-8")


def test_every_link_to_a_document_is_rendered_and_its_anchor_exists():
    rendered = {(REPO_ROOT / document).resolve() for document in build.DOCUMENTS}
    seen = 0
    for label, folder, markdown in markdown_sources():
        for target, fragment in document_links(markdown):
            path = (folder / target).resolve()
            if path == (REPO_ROOT / "README.md").resolve():
                continue
            seen += 1
            assert path in rendered, f"{label}: {target} is not a page of the book (DOCUMENTS)"
            if fragment:
                assert fragment[1:] in anchors(path), f"{label}: no anchor {fragment} in {target}"
            # and the site's copy of the link leads to the document's page
            link = f'<a href="{target}{fragment}">'
            assert build.site_links(link) == f'<a href="{path.stem}.html{fragment}">'

    assert seen > 50, seen  # the notebooks cite the equations throughout


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_the_index_blurb_is_a_whole_paragraph(path):
    """The index shows a notebook's first paragraph: it must not end in the middle of a
    thought ("...would put it:" before a list the index leaves out)."""
    title, blurb = build.describe(nbformat.read(path, as_version=4))
    assert title and blurb, path.name
    assert re.search(r"[.!?)]$", blurb.strip()), f"{path.name}: the blurb ends {blurb[-40:]!r}"


def test_site_links_leave_other_links_alone():
    text = "[a](../docs/equations.md#eq-9) [b](notes.md) [c](https://x.org/docs/y.md) [d](#x)"
    assert build.site_links(build._markdown(text)) == build._markdown(
        "[a](equations.html#eq-9) [b](notes.md) [c](https://x.org/docs/y.md) [d](#x)"
    )


def test_site_links_find_every_link_syntax_and_skip_code():
    """Titled and reference-style links are rewritten too; a link shown as code is not."""
    text = (
        '[t](../docs/equations.md#eq-9 "Eq. (9)") [r][ref] `[c](../docs/equations.md)`\n\n'
        "[ref]: docs/equations.md#errata\n"
    )
    page = build.site_links(build._markdown(text))
    assert 'href="equations.html#eq-9" title="Eq. (9)"' in page
    assert 'href="equations.html#errata"' in page
    assert "<code>[c](../docs/equations.md)</code>" in page
    # raw HTML links too, and only href itself
    raw = '<a HREF = "./docs/equations.md#x">a</a> <p data-href="docs/equations.md">'
    assert (
        build.site_links(raw)
        == '<a href="equations.html#x">a</a> <p data-href="docs/equations.md">'
    )

    assert document_links(text) == [
        ("../docs/equations.md", "#eq-9"),
        ("docs/equations.md", "#errata"),
    ]


def test_broken_links_are_found_as_a_browser_resolves_them(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    page = site / "a.html"
    page.write_text(
        "<meta name='viewport'>"
        '<h2 id="Eq.-(15):-the-Pl%C3%BCcker-like-vector">x</h2><h3 id="Plücker">z</h3>'
        '<p id="it\'s">y</p><a name="old-style"></a>',
        encoding="utf-8",
    )
    (tmp_path / "outside.html").write_text("<p id='x'></p>", encoding="utf-8")
    base = page.as_uri()
    good = [
        base,
        f"{base}#Eq.-(15):-the-Pl%C3%BCcker-like-vector",  # the id as it is written
        f"{base}#Pl%C3%BCcker",  # the id, percent-decoded
        f"{base}#it's",
        f"{base}#old-style",  # the name of an <a>
        f"{base}#top",
        f"{base}?query=1",
        "https://example.org/not/followed",
    ]
    bad = [
        f"{base}#missing",
        f"{base}#viewport",  # the name of a <meta> is no anchor
        (site / "b.html").as_uri(),
        f"{site.as_uri()}/b.html#x",
        f"{(tmp_path / 'outside.html').as_uri()}#x",  # out of the site
    ]
    assert check.broken_links(good + bad, site) == bad
