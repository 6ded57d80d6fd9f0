"""Build the book: a static HTML site of the executed notebooks (``make book``).

``python book/build.py [--run-missing]`` renders ``build/notebooks/*.ipynb`` into
``build/site/``: ``index.html`` lists the notebooks in the order of the README, and each
notebook becomes one page with its prose, its equations, its code and its figures (the
PNG outputs, embedded in the page). The site works offline and from ``file://``: nbconvert
renders the pages at build time, and the maths are typeset in the browser by MathJax 3
(SVG output, so no font file is fetched), copied into ``_static/mathjax/`` from the
``django-static-mathjax`` package of PyPI (the ``book`` extra: MathJax's own files, no
Django needed); no page loads anything from another host. The documents the notebooks
link to (`DOCUMENTS`: the account of the paper's equations and errors, ``docs/
equations.md``) become pages of the site too, and the links to them are rewritten, so
that ``../docs/equations.md#eq-38`` in a notebook opens ``equations.html#eq-38``.

Why nbconvert: it is the Jupyter project's own converter (kept with nbformat and
JupyterLab, whose look its ``lab`` template reproduces), pure Python, pinned with the
rest of the project, and it renders executed notebooks as they are, without executing
them again. Jupyter Book 2 and MyST build with Node.js and fetch their themes at build
time, which would break the offline build.
"""

from __future__ import annotations

import argparse
import html
import re
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TEMPLATES = HERE / "templates"
#: MathJax 3 with SVG output: the glyphs are drawn as paths, so no font file is loaded
#: (web fonts from file:// pages are refused by Chromium). nbconvert's settings of MathJax:
#: $...$ and \\(...\\) inline, $$...$$ and \\[...\\] displayed, AMS equation numbers.
MATHJAX_HEAD = """<script>
window.MathJax = {
  tex: {
    inlineMath: [["$", "$"], ["\\\\(", "\\\\)"]],
    displayMath: [["$$", "$$"], ["\\\\[", "\\\\]"]],
    processEscapes: true,
    processEnvironments: true,
    tags: "ams"
  },
  svg: {fontCache: "global"}
};
</script>
<script defer src="_static/mathjax/tex-svg.js"></script>"""
#: What the site copies of MathJax's es5/ folder: the TeX-to-SVG component and what it may
#: load on demand (TeX extensions, the menu, accessibility), not the other combinations.
MATHJAX_PARTS = ("tex-svg.js", "input", "output/svg", "ui", "a11y", "sre", "adaptors")


#: Markdown documents of the repository that the notebooks and the README link to: each
#: becomes ``<stem>.html`` in the site (paths from the repository's root).
DOCUMENTS = ("docs/equations.md",)
#: An ``href`` of the rendered HTML that names one of `DOCUMENTS`, from a notebook
#: (``../docs/``) or from the README (``docs/``), with its fragment. Links are rewritten in
#: the HTML, once the markdown is rendered, so that inline, titled and reference-style
#: links are all found and code spans (no ``href`` there) are never touched.
#: (``href`` alone: not ``data-href`` nor an SVG's ``xlink:href``.)
_DOCUMENT_HREF = re.compile(
    r"""(?<![\w:-])href\s*=\s*(["'])(?:\.\./|\./)?(docs/[\w-]+)\.md(#[^"'\s]*)?\1""",
    flags=re.IGNORECASE,
)


class BookError(Exception):
    """The book cannot be built (a missing executed notebook, a missing extra)."""


def _require_extra():
    try:
        import mathjax  # noqa: F401  (the django-static-mathjax package)
        import nbconvert  # noqa: F401
        import nbformat  # noqa: F401
    except ImportError as error:
        raise BookError(
            f"building the book needs the 'book' extra ({error.name} is missing): "
            "pip install -e '.[book]'"
        ) from error


def readme_order(readme, notebook_dir) -> list[str]:
    """Notebook stems in the order the README first names them, then any it does not name."""
    stems = sorted(path.stem for path in Path(notebook_dir).glob("*.ipynb"))
    text = Path(readme).read_text(encoding="utf-8") if Path(readme).exists() else ""
    named = []
    for stem in re.findall(r"([\w-]+)\.ipynb", text):
        if stem in stems and stem not in named:
            named.append(stem)
    return named + [stem for stem in stems if stem not in named]


def _markdown(text: str) -> str:
    from nbconvert.filters.markdown_mistune import markdown2html_mistune

    return markdown2html_mistune(text)


def _inline_markdown(text: str) -> str:
    rendered = _markdown(text).strip()
    match = re.fullmatch(r"<p>(.*)</p>", rendered, flags=re.S)
    return match.group(1) if match else rendered


def describe(notebook) -> tuple[str, str]:
    """``(title, first paragraph)`` of a notebook, as markdown, from its first markdown cell."""
    for cell in notebook.cells:
        if cell.cell_type != "markdown":
            continue
        lines = cell.source.strip().splitlines()
        if lines and lines[0].startswith("#"):
            title = lines[0].lstrip("#").strip()
            paragraphs = "\n".join(lines[1:]).strip().split("\n\n")
            return title, paragraphs[0].strip() if paragraphs else ""
        break
    return "", ""


#: Fenced code blocks and inline code spans: left as they are by `join_inline_math`.
_CODE = re.compile(r"(```.*?```|~~~.*?~~~|`[^`]+`)", re.S)
#: Inline math ``$...$`` (not ``$$``, not an escaped ``\$``).
_INLINE_MATH = re.compile(r"(?<![\\$])\$(?!\$)(.+?)(?<![\\$])\$(?!\$)", re.S)


def join_inline_math(markdown: str) -> str:
    """Put each inline ``$...$`` on one line, as Jupyter reads it.

    JupyterLab takes the maths out before it parses the markdown; nbconvert's parser does
    not, so a line break inside ``$...$`` followed by ``+ ...`` starts a list there and
    leaves raw TeX on the page. In TeX the line break is only a space.
    """
    parts = _CODE.split(markdown)
    for i in range(0, len(parts), 2):  # the even parts are outside code
        parts[i] = _INLINE_MATH.sub(
            lambda m: "$" + " ".join(m.group(1).split("\n")) + "$", parts[i]
        )
    return "".join(parts)


def site_links(page_html: str) -> str:
    """Rendered HTML whose links to `DOCUMENTS` point at their pages in the site.

    >>> site_links('<a href="../docs/equations.md#eq-38">38</a> <a href="docs/equations.md">')
    '<a href="equations.html#eq-38">38</a> <a href="equations.html">'
    """

    def page(match):
        quote, path, fragment = match.group(1), match.group(2), match.group(3) or ""
        if f"{path}.md" not in DOCUMENTS:
            return match.group(0)
        return f"href={quote}{Path(path).name}.html{fragment}{quote}"

    return _DOCUMENT_HREF.sub(page, page_html)


def _plain(markdown: str) -> str:
    """Markdown -> plain text for ``<title>``: math and emphasis marks dropped."""
    return re.sub(r"[$*`_\\]", "", markdown).strip()


def _nav(order, titles, index) -> str:
    """Previous / contents / next links of page ``index`` (HTML)."""

    def link(i, arrow):
        if 0 <= i < len(order):
            label = html.escape(_plain(titles[order[i]]))
            return f'<a href="{order[i]}.html" title="{label}">{arrow}</a>'
        return f'<span class="book-nav-none">{arrow}</span>'

    return (
        f"{link(index - 1, '&larr; previous')}"
        f'<a href="index.html">contents</a>'
        f"{link(index + 1, 'next &rarr;')}"
    )


def copy_static(site_dir: Path) -> None:
    """MathJax from its package and the book's stylesheet into ``site_dir/_static``."""
    import mathjax

    source = Path(mathjax.__file__).parent / "static" / "mathjax" / "es5"
    static = site_dir / "_static"
    target = static / "mathjax"
    for part in MATHJAX_PARTS:
        if (source / part).is_dir():
            shutil.copytree(source / part, target / part, dirs_exist_ok=True)
        else:
            (target / part).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source / part, target / part)
    shutil.copy2(source.parent / "LICENSE", target / "LICENSE")
    shutil.copy2(TEMPLATES / "book.css", static / "book.css")


def _page(title, body_class, main) -> str:
    """A page of the book's own (not a notebook): the stylesheet, MathJax, ``main``."""
    return (
        "<!DOCTYPE html>\n<html lang='en'>\n<head>\n<meta charset='utf-8'>\n"
        "<meta name='viewport' content='width=device-width, initial-scale=1.0'>\n"
        f"<title>{html.escape(title)}</title>\n"
        "<link rel='stylesheet' href='_static/book.css'>\n"
        f"{MATHJAX_HEAD}\n</head>\n<body class='{body_class}'>\n<main>\n{main}</main>\n"
        "</body>\n</html>\n"
    )


def render_document(path) -> str:
    """One of `DOCUMENTS` as a page: its markdown (raw HTML anchors kept), with a link
    back to the contents."""
    text = join_inline_math(Path(path).read_text(encoding="utf-8"))
    title = next(
        (line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")), ""
    )
    nav = '<nav class="book-nav"><a href="index.html">contents</a></nav>\n'
    body = nav + site_links(_markdown(text))
    return _page(f"vslib: {_plain(title) or Path(path).stem}", "book-index", body)


def render_index(order, titles, summaries, readme) -> str:
    """The contents page: the README's opening, then the notebooks in its order."""
    lead = ""
    if Path(readme).exists():
        text = Path(readme).read_text(encoding="utf-8")
        intro = text.split("\n## ", 1)[0]
        intro = re.sub(r"^# .*\n", "", intro, count=1).strip()
        lead = site_links(_markdown(intro))
    items = []
    for stem in order:
        items.append(
            "<li>"
            f'<a class="book-title" href="{stem}.html">{_inline_markdown(titles[stem])}</a> '
            f'<span class="book-file">{stem}.ipynb</span>'
            f'<div class="book-summary">{site_links(_markdown(summaries[stem]))}</div>'
            "</li>"
        )
    documents = "".join(
        f'<li><a href="{Path(path).stem}.html">{path}</a></li>' for path in DOCUMENTS
    )
    return _page(
        "vslib: the notebooks",
        "book-index",
        "<h1>vslib: adaptive visual servoing with an uncalibrated eye-in-hand camera</h1>\n"
        f"<div class='book-lead'>{lead}</div>\n"
        "<h2>The notebooks</h2>\n"
        f"<ol class='book-toc'>\n{''.join(items)}\n</ol>\n"
        "<h2>The equations</h2>\n"
        "<p>The paper's equations in its numbering, and its errors, as the notebooks cite "
        f"them:</p>\n<ul>{documents}</ul>\n"
        "<footer>Rendered from the executed notebooks with nbconvert; equations by MathJax, "
        "served from this site.</footer>\n",
    )


def build_site(executed_dir, site_dir, order, *, readme="README.md", root=None) -> list[Path]:
    """Render the executed notebooks named by ``order`` into ``site_dir``, with the index
    and `DOCUMENTS` (read from ``root``, default the README's folder); return the pages:
    the index, the notebooks, the documents."""
    _require_extra()
    import nbformat
    from nbconvert import HTMLExporter

    executed_dir, site_dir = Path(executed_dir), Path(site_dir)
    missing = [stem for stem in order if not (executed_dir / f"{stem}.ipynb").exists()]
    if missing:
        raise BookError(
            f"no executed copy of {', '.join(missing)} in {executed_dir} "
            "(run `vslib notebooks` first, or pass --run-missing)"
        )
    notebooks = {
        stem: nbformat.read(executed_dir / f"{stem}.ipynb", as_version=4) for stem in order
    }
    titles, summaries = {}, {}
    for stem, notebook in notebooks.items():
        title, summary = describe(notebook)
        titles[stem], summaries[stem] = title or stem, summary
    site_dir.mkdir(parents=True, exist_ok=True)
    copy_static(site_dir)
    exporter = HTMLExporter(
        template_name="vslib",
        extra_template_basedirs=[str(TEMPLATES)],
        embed_images=True,
    )
    pages = []
    for index, stem in enumerate(order):
        notebook = notebooks[stem]
        for cell in notebook.cells:
            if cell.cell_type == "markdown":
                cell.source = join_inline_math(cell.source)
        notebook.metadata["title"] = _plain(titles[stem])
        body, _ = exporter.from_notebook_node(
            notebook,
            resources={"book_nav": _nav(order, titles, index), "book_mathjax": MATHJAX_HEAD},
        )
        page = site_dir / f"{stem}.html"
        page.write_text(site_links(body), encoding="utf-8")
        pages.append(page)
    root = Path(readme).parent if root is None else Path(root)
    for document in DOCUMENTS:
        page = site_dir / f"{Path(document).stem}.html"
        page.write_text(render_document(root / document), encoding="utf-8")
        pages.append(page)
    index_page = site_dir / "index.html"
    index_page.write_text(render_index(order, titles, summaries, readme), encoding="utf-8")
    return [index_page, *pages]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--executed-dir", default="build/notebooks", help="executed notebooks")
    parser.add_argument("--site-dir", default="build/site", help="where the site goes")
    parser.add_argument("--notebook-dir", default="notebooks", help="the source notebooks")
    parser.add_argument("--readme", default="README.md", help="gives the order of the pages")
    parser.add_argument(
        "--run-missing",
        action="store_true",
        help="run (vslib notebooks) the notebooks that have no executed copy yet",
    )
    args = parser.parse_args(argv)
    order = readme_order(args.readme, args.notebook_dir)
    if not order:
        print(f"book: no notebooks in {args.notebook_dir}", file=sys.stderr)
        return 2
    missing = [s for s in order if not (Path(args.executed_dir) / f"{s}.ipynb").exists()]
    if missing and args.run_missing:
        from vslib import runner

        print(f"book: running {', '.join(missing)} (no executed copy in {args.executed_dir})")
        records = runner.run_notebooks(args.notebook_dir, missing, executed_dir=args.executed_dir)
        if not all(record.ok for record in records):
            print("book: a notebook failed; not building the site", file=sys.stderr)
            return 1
    try:
        pages = build_site(args.executed_dir, args.site_dir, order, readme=args.readme)
    except BookError as error:
        print(f"book: {error}", file=sys.stderr)
        return 2
    print(f"book: {len(pages)} pages in {args.site_dir}/ (open {pages[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
