"""Sphinx configuration of gridkit's documentation site (``make docs`` -> build/docs/).

The site is docs/*.md (MyST), the API reference generated from the numpydoc docstrings
(docs/reference/), and the notebooks (docs/notebooks is a link to ../notebooks), executed by
the build so that their interactive plotly figures are the current code's. ``make docs`` runs
``sphinx-build -W --keep-going -n``: any warning, broken cross-reference or notebook cell error
fails the build.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent))

project = "gridkit"
author = "gridkit contributors"
copyright = "gridkit contributors"  # noqa: A001 - Sphinx's name

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "sphinx.ext.mathjax",
    "gridkit_docs",  # plotly figures offline, links to repository files (docs/_ext)
]

root_doc = "index"
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "notebooks/sanitize.cfg"]
suppress_warnings: list[str] = []
nitpicky = True
nitpick_ignore_regex = [
    # third-party and typing names the reference mentions without an inventory to link to
    (r"py:.*", r"(numpy|np|npt|matplotlib|plotly|go|ipywidgets|scipy|shapely|geomdl|OCP)\b.*"),
    (r"py:.*", r"(pandas|pd|dask|distributed|pyarrow|DataFrame|Client)\b.*"),
    (r"py:.*", r"(optional|default.*|array_like|callable|sequence|mapping|iterable)"),
    (r"py:.*", r"(int|float|str|bool|dict|list|tuple|bytes|object|None|Any)\b.*"),
    (r"py:.*", r"(collections\.abc|typing|os|pathlib|json|tomllib|tomli|io)(\..*)?"),
    (r"py:.*", r"(ArrayLike|NDArray|Path|PathLike)"),
]

# --- MyST and the notebooks -----------------------------------------------------------------
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3
# executed by the build: the stored notebooks carry no plotly payload (large, random ids), so
# only a run gives the interactive figures, and what the site shows is the code's own output
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True
# the designer needs a live kernel for its widgets; its page shows the stored outputs (the
# numbers nbval checks and the static pictures of its views) instead of a dead widget
nb_execution_excludepatterns = ["notebooks/06_designer.ipynb"]
nb_merge_streams = True
nb_mime_priority_overrides = [
    # widget views without a kernel are empty boxes: show nothing of them
    ("html", "application/vnd.jupyter.widget-view+json", None),
    ("html", "application/vnd.jupyter.widget-state+json", None),
]

# --- API reference ----------------------------------------------------------------------------
autosummary_generate = False
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_typehints = "none"  # numpydoc sections carry the types, with shapes and units
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# --- HTML -----------------------------------------------------------------------------------
html_theme = "furo"
html_title = "gridkit"
html_static_path: list[str] = []
html_show_sourcelink = False
