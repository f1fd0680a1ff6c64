"""The stored notebooks as nbval and a reader meet them: figures drawn by the inline backend whatever
``MPLBACKEND`` says, and a stable id on every cell (the figure table of docs/notebooks.md
names cells by id)."""

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_a_notebook_with_figures_selects_the_inline_backend_first(path):
    cells = json.loads(path.read_text())["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    figures = any("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", []))
    if figures:  # with MPLBACKEND=Agg a kernel would draw no figure and nbval would miss every stored one
        assert "".join(code[0]["source"]).startswith("%matplotlib inline\n"), path.name
    assert all(c.get("id") for c in cells), path.name
    assert len({c["id"] for c in cells}) == len(cells), path.name
