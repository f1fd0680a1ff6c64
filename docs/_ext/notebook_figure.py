"""The ``notebook-figure`` directive: a figure exactly as a notebook stored it, by the cell's id.

``notebook-figure NOTEBOOK CELL_ID`` (``NOTEBOOK`` a name in ``notebooks/`` without ``.ipynb``) shows the one
PNG that the cell's stored outputs hold, with the directive's content as its caption and a link to the
notebook that draws it (to the figure itself where the cell names it, ``mystnb.figure.name``).  Nothing
is executed; a cell id that is gone, or a cell without exactly one figure, is a warning (an error under
``-W``), so a gallery cannot silently show a stale figure.
"""

import base64
from pathlib import Path

import nbformat
from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

logger = logging.getLogger(__name__)

FIGURES = "docs/generated/figures"
"""Where the figures are written, below the source folder (ignored by git, rewritten by each build)."""


class NotebookFigure(SphinxDirective):
    required_arguments = 2
    has_content = True

    def run(self) -> list[nodes.Node]:
        name, cell_id = self.arguments
        path = Path(self.env.srcdir) / "notebooks" / f"{name}.ipynb"
        if not path.is_file():
            logger.warning(f"notebook-figure: no notebook {path}", location=self.get_location())
            return []
        self.env.note_dependency(str(path))
        cells = [(i, c) for i, c in enumerate(nbformat.read(path, as_version=4).cells) if c.get("id") == cell_id]
        if not cells:
            logger.warning(f"notebook-figure: {name} has no cell {cell_id}", location=self.get_location())
            return []
        index, cell = cells[0]
        pngs = [out["data"]["image/png"] for out in cell.get("outputs", []) if "image/png" in out.get("data", {})]
        if len(pngs) != 1:
            logger.warning(
                f"notebook-figure: cell {cell_id} of {name} stores {len(pngs)} figures, not one",
                location=self.get_location(),
            )
            return []
        target = Path(self.env.srcdir) / FIGURES / f"{name}-{cell_id}.png"
        data = base64.b64decode(pngs[0])
        if not target.is_file() or target.read_bytes() != data:
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_suffix(".part")
            partial.write_bytes(data)
            partial.replace(target)
        figure = nodes.figure(classes=["notebook-figure"])
        figure += nodes.image(uri=f"/{FIGURES}/{target.name}", alt=f"{name}, cell {index}")
        caption = nodes.caption()
        # the figure's own caption and anchor on the notebook's page (myst-nb: the cell's mystnb.figure.name)
        label = cell.get("metadata", {}).get("mystnb", {}).get("figure", {}).get("name")
        where = f"{{ref}}`cell {index} <{label}>`" if label else f"cell {index}"
        text = StringList([*self.content, "", f"Drawn in {{doc}}`/notebooks/{name}`, {where} (`{cell_id}`)."])
        body = nodes.Element()
        self.state.nested_parse(text, self.content_offset, body)
        for paragraph in body.children:
            caption.extend(paragraph.children if isinstance(paragraph, nodes.paragraph) else [paragraph])
            caption += nodes.Text(" ")
        figure += caption
        return [figure]


def setup(app):
    app.add_directive("notebook-figure", NotebookFigure)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
