"""The documentation site's sources stay in step with the README, the notebooks and the package (the
build itself is `make docs`, in CI): the README shows the claims table of the claims page and links to
every page of the site."""

import json
import re
from pathlib import Path

from test_readme import README

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
NOTEBOOKS_PAGE = (DOCS / "notebooks.md").read_text()
FIGURE_ROW = re.compile(r"^\| ([^|]+) \| `(\d\d_\w+\.ipynb)`, cell (\d+) \(`(\w+)`\) \| `([\w.]+)`[^|]*\|$", re.M)


def test_the_figure_table_points_at_real_cells_and_files():
    from pbsm.faces import plots

    rows = FIGURE_ROW.findall(NOTEBOOKS_PAGE)
    papers = {r[0] for r in rows}
    assert {f"Fig. {n}" for n in range(2, 17)} <= papers and "Table I" in papers
    written = {f"{name}.png" for name in plots.MODEL_FIGURES} | {"summary.md"}
    written |= {"comparison_all_controllers.png", "comparison_metrics.png", "comparison_push_filmstrip.png"}
    for paper, notebook, index, cell_id, result in rows:
        cells = json.loads((ROOT / "notebooks" / notebook).read_text())["cells"]
        assert cells[int(index)]["id"] == cell_id, (paper, notebook, index)
        assert cells[int(index)]["cell_type"] == "code" and cells[int(index)]["outputs"], (paper, cell_id)
        number = re.fullmatch(r"Fig\. (\d+)", paper)
        if number:  # a paper figure: the file of reproduce named after it
            assert result.startswith(f"fig{int(number.group(1)):02d}_"), (paper, result)
        assert result in written or re.fullmatch(r"fig(0[5-9]|1[0-6])_\w+\.png", result), (paper, result)


def test_the_gallery_shows_the_cells_of_the_figure_table():
    gallery = (DOCS / "gallery.md").read_text()
    shown = re.findall(r"^## (Fig\. \d+)\n\n:::\{notebook-figure\} (\d\d_\w+) (\w+)$", gallery, flags=re.M)
    table = [
        (paper, notebook.removesuffix(".ipynb"), cell_id)
        for paper, notebook, _, cell_id, _ in FIGURE_ROW.findall(NOTEBOOKS_PAGE)
    ]
    assert shown == [row for row in table if row[0].startswith("Fig. ")]
    assert [row[0] for row in shown] == [f"Fig. {n}" for n in range(2, 17)]


def _claims_table(text):
    (table,) = re.findall(r"^\| claim \| the paper \|.*?\n(?!\|)", text, flags=re.S | re.M)
    return table


def test_the_readme_shows_the_claims_table_of_the_claims_page():
    table = _claims_table(README)
    assert [f"C{n}" for n in range(1, 11)] == re.findall(r"^\| (C\d+) \|", table, flags=re.M)
    assert table == _claims_table((DOCS / "topics" / "claims.md").read_text())


def test_the_readmes_links_resolve_and_reach_every_page_of_the_site():
    links = re.findall(r"\]\(([^)#\s]+)\)", README)
    assert links and all((ROOT / link).is_file() for link in links), links
    pages = {p.relative_to(ROOT).as_posix() for p in [*DOCS.glob("*.md"), *DOCS.glob("topics/*.md"), DOCS / "api.rst"]}
    # the site's own front pages list the others; every page of reference text is linked from the README
    assert pages - {"docs/index.md", "docs/topics.md"} <= set(links)


def test_no_page_includes_text_of_the_readme():
    """The reference text lives in the pages; the README is not read by the build, section by heading."""
    for page in [*DOCS.glob("*.md"), *DOCS.glob("topics/*.md")]:
        assert "README" not in "".join(re.findall(r"^```\{include\}.*$", page.read_text(), flags=re.M)), page


def _notebook_markdown():
    """(notebook, cell id, source) of every Markdown cell of the stored notebooks."""
    return [
        (path.name, cell["id"], "".join(cell["source"]))
        for path in sorted((ROOT / "notebooks").glob("*.ipynb"))
        for cell in json.loads(path.read_text())["cells"]
        if cell["cell_type"] == "markdown"
    ]


def test_the_notebooks_link_to_pages_that_exist_and_not_to_the_readme():
    """A notebook names a page of the site by a relative link (it works in the site and on GitHub), and the
    README, an entry point, holds no reference text a notebook could point at."""
    links = []
    for notebook, cell_id, text in _notebook_markdown():
        assert "README" not in text, (notebook, cell_id)
        for link in re.findall(r"\]\(([^)\s]+)\)", text):
            if not re.match(r"[a-z]+://|#", link):
                links.append(link)
                path = (ROOT / "notebooks" / link.split("#")[0]).resolve()
                assert path.is_file() and path.is_relative_to(ROOT), (notebook, cell_id, link)
                anchor = link.partition("#")[2]
                if anchor.startswith("fig-"):  # a figure of that notebook, by the name its cell gives it
                    assert anchor in _figure_names(path), (notebook, cell_id, link)
    assert links


def _figure_cells(path):
    """The code cells of a notebook that store exactly one figure (a PNG output)."""
    cells = json.loads(path.read_text())["cells"]
    return [c for c in cells if sum("image/png" in o.get("data", {}) for o in c.get("outputs", [])) == 1]


def _figure_names(path):
    return {c["metadata"].get("mystnb", {}).get("figure", {}).get("name") for c in _figure_cells(path)}


def test_every_figure_of_a_notebook_has_a_caption_and_a_name_for_the_site():
    """myst-nb shows a cell's ``mystnb.figure`` caption under its figure and makes its name an anchor that
    the notebooks and the gallery link to; the names are unique over the site."""
    names = []
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        for cell in _figure_cells(path):
            figure = cell["metadata"].get("mystnb", {}).get("figure", {})
            assert len(figure.get("caption", "")) > 40 and figure["caption"].endswith("."), (path.name, cell["id"])
            assert re.fullmatch(rf"fig-{path.name[:2]}-[a-z0-9-]+", figure.get("name", "")), (path.name, cell["id"])
            names.append(figure["name"])
    assert names and len(names) == len(set(names))


def test_the_cells_hidden_in_the_site_are_checks():
    """``hide-input`` folds a cell's code on its page (nbval still runs and compares it): only for a cell
    that checks, asserting, and draws nothing."""
    hidden = 0
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        for cell in json.loads(path.read_text())["cells"]:
            if "hide-input" in cell["metadata"].get("tags", []):
                hidden += 1
                assert "assert " in "".join(cell["source"]), (path.name, cell["id"])
                drawn = any("image/png" in o.get("data", {}) for o in cell.get("outputs", []))
                assert not drawn, (path.name, cell["id"])
    assert hidden


def test_an_address_of_another_scheme_is_shown_as_code_not_as_a_link():
    """docutils links any scheme://...; the site's build (docs/conf.py) keeps links a browser can follow and
    shows the rest, the command line's tcp://HOST:PORT, as code."""
    import importlib.util

    from docutils import nodes

    spec = importlib.util.spec_from_file_location("docs_conf", DOCS / "conf.py")
    conf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(conf)
    para = nodes.paragraph()
    for uri in ("tcp://HOST:PORT", "https://doi.org/10.1109/x", "mailto:a@b.c"):
        para += nodes.reference(uri, uri, refuri=uri)
    doctree = nodes.document(None, None)
    doctree += para
    conf._unlink_other_schemes(None, doctree)
    assert [n.astext() for n in para.findall(nodes.literal)] == ["tcp://HOST:PORT"]
    assert [n["refuri"] for n in para.findall(nodes.reference)] == ["https://doi.org/10.1109/x", "mailto:a@b.c"]
