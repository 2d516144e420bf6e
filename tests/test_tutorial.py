"""docs/tutorial.py (jupytext percent format) runs headless in a Jupyter kernel (issue 24):
its success rate is printed with its interval, and each figure cell (tag "figure") shows an
image; docs/tutorial.ipynb is its rendering (the same cells)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")

DOCS = Path(__file__).resolve().parents[1] / "docs"


#: the basin map's printed success rate and its 95 % Wilson interval
RATE = r"success rate (\S+) % \[(\S+), (\S+)\] of 96 trajectories"


def _printed(nb) -> str:
    return "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )


def test_the_tutorial_runs_and_each_figure_cell_draws(tmp_path):
    nb = jupytext.read(DOCS / "tutorial.py")
    nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    text = _printed(nb)
    m = re.search(RATE, text)
    assert m, text
    rate, lo, hi = map(float, m.groups())
    assert 0 <= lo <= rate <= hi <= 100
    # the rendered notebook shows what the source computes (it is current)
    assert re.search(RATE, _printed(jupytext.read(DOCS / "tutorial.ipynb"))).groups() == m.groups()
    assert len(re.findall(r"i0 = \S+ A: success probability", text)) == 3, text
    figures = [c for c in nb.cells if "figure" in c.metadata.get("tags", [])]
    assert len(figures) == 3
    for c in figures:
        assert any("image/png" in o.get("data", {}) for o in c.outputs), c.source


def test_the_rendered_notebook_has_the_sources_cells():
    src = jupytext.read(DOCS / "tutorial.py")
    rendered = jupytext.read(DOCS / "tutorial.ipynb")
    assert [c.source for c in rendered.cells] == [c.source for c in src.cells]
