"""The notebooks are checked by nbval: measure cells are marked, stored, and a changed value fails.

`make test` runs every notebook with ``pytest --nbval-lax``; these tests check that this run can
catch a regression: every notebook has marked cells with stored outputs, and editing one stored
number makes nbval fail.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
MARK = "# NBVAL_CHECK_OUTPUT"
EXPECTED = ("00_quickstart", "01_method", "02_relaxation", "03_british_museum", "04_stadium",
            "05_round_hole", "06_designer", "07_exploration")


def cells(path: Path) -> list[dict]:
    return [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]


def source(cell: dict) -> str:
    return "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]


def test_every_notebook_is_there():
    assert [p.stem for p in NOTEBOOKS] == list(EXPECTED)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_marked_cells_have_stored_numbers(path):
    marked = [c for c in cells(path) if source(c).startswith(MARK)]
    assert marked, f"{path.name} has no {MARK} cell"
    for cell in marked:
        text = "".join("".join(o.get("text", "")) for o in cell["outputs"]
                       if o["output_type"] == "stream")
        assert re.search(r"\d", text), f"{path.name}: a marked cell has no stored number"
        assert not any(o["output_type"] == "error" for o in cell["outputs"])


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_no_plotly_or_widget_payload_is_stored(path):
    for cell in cells(path):
        for out in cell["outputs"]:
            data = out.get("data", {})
            assert "application/vnd.plotly.v1+json" not in data
            assert "application/vnd.jupyter.widget-view+json" not in data


def test_sanitiser_keeps_the_measures():
    """The sanitiser must not blank the numbers nbval compares."""
    cfg = (ROOT / "notebooks" / "sanitize.cfg").read_text()
    patterns = re.findall(r"^regex: (.+)$", cfg, flags=re.M)
    assert patterns
    sample = "1687 nodes, 4788 members\ndelta = 0.294 m, length cv = 0.118"
    for pattern in patterns:
        assert re.sub(pattern, "X", sample) == sample, pattern


def test_editing_a_stored_measure_makes_nbval_fail(tmp_path):
    import nbval  # noqa: F401 - the notebooks' runner must be installed (the dev extra)

    book = json.loads((ROOT / "notebooks" / "00_quickstart.ipynb").read_text())
    target = next(c for c in book["cells"]
                  if c["cell_type"] == "code" and source(c).startswith(MARK))
    stream = next(o for o in target["outputs"] if o["output_type"] == "stream")
    text = "".join(stream["text"])
    edited, count = re.subn(r"\d+ nodes", lambda m: f"{int(m.group()[:-6]) + 1} nodes", text,
                            count=1)
    assert count == 1
    stream["text"] = edited
    path = tmp_path / "edited.ipynb"
    path.write_text(json.dumps(book))
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--nbval-lax",
         "--nbval-sanitize-with", str(ROOT / "notebooks" / "sanitize.cfg"), str(path)],
        capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 1, run.stdout[-2000:]
    assert re.search(r"\b1 failed\b", run.stdout), run.stdout[-2000:]
    assert "nodes" in run.stdout and "reference_output == test_output" in run.stdout


PICTURE = "# the figure above as a static picture, for viewers without a kernel"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_picture_cell_stores_its_png_for_a_viewer_without_a_kernel(path):
    pictures = [c for c in cells(path) if source(c).startswith(PICTURE)]
    assert pictures, f"{path.name} stores no static picture of its figures"
    for cell in pictures:
        images = [o for o in cell["outputs"] if "image/png" in o.get("data", {})]
        assert len(images) == 1, f"{path.name}: a picture cell has {len(images)} PNGs"
        png = images[0]["data"]["image/png"]
        assert "".join(png).startswith("iVBORw0KGgo")   # base64 of the PNG signature
        # the site shows the live figure instead (the designer's page has no live widget)
        tags = cell.get("metadata", {}).get("tags", [])
        assert ("remove-cell" in tags) == (path.stem != "06_designer")
