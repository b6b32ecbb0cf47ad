"""Render the pictures of docs/ from real runs of the pipeline.

    .venv/bin/python scripts/render_docs.py [--out docs/images] [--only NAME ...]
    .venv/bin/python scripts/render_docs.py --notebooks [notebooks/NAME.ipynb ...]

Every picture is computed here, from the built-in surfaces and the case files in
case_studies/, so the pictures in docs/method.md are the method's actual output. Plotly's
static export needs kaleido and a browser, which are not available offline, so the pictures
are drawn with matplotlib (Agg backend); the interactive plotly views live in the notebooks.

``--notebooks`` re-executes the notebooks in place (nbclient) so that the outputs nbval
compares are the current method's; run it after a deliberate change of the method's results.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gridkit.cases import load_case, run_case  # noqa: E402
from gridkit.flattening import flatten  # noqa: E402
from gridkit.generation import generate  # noqa: E402
from gridkit.guides import advance  # noqa: E402
from gridkit.pictures import (  # noqa: E402 - the drawing, shared with the notebooks
    _equal_3d,
    draw_flat,
    draw_grid_3d,
    draw_history,
    draw_surface,
)

DPI = 130


def save(fig, out, name):
    path = out / f"{name}.png"
    fig.savefig(path, dpi=DPI, bbox_inches="tight", facecolor="white")
    plt.close(fig)
    print(f"  wrote {path}")
    return path


# --------------------------------------------------------------------------- pictures
def _case(path):
    return load_case(ROOT / "case_studies" / path)


def render_method(out):
    """The crescent through every step (Figs 8-18)."""
    case = _case("crescent/crescent.toml")
    trimmed = case.trimmed
    flattening = flatten(trimmed)

    fig = plt.figure(figsize=(7, 4.5))
    ax = fig.add_subplot(projection="3d")
    pts = draw_surface(ax, trimmed, alpha=0.6)
    _equal_3d(ax, pts)
    ax.set_axis_off()
    ax.set_title("trimmed crescent surface (Fig 8)")
    save(fig, out, "method_surface")

    fig, ax = plt.subplots(figsize=(7, 5))
    draw_flat(ax, flattening)
    ax.set_title("equal-area flattening with the mapped trimming loops (Figs 12-13)")
    save(fig, out, "method_flat")

    region = flattening.bounds()
    families = [advance(g.to_flat(flattening), case.rod_length, region)
                for g in case.guides]
    grid = generate(trimmed, case.guides, case.rod_length, flattening=flattening)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    draw_flat(axes[0], flattening, families, lattice=False)
    axes[0].set_title("guide families advanced by l (Figs 15-16)")
    draw_flat(axes[1], flattening, grid=grid, lattice=False)
    axes[1].set_title("trimmed at the boundaries (Fig 17)")
    save(fig, out, "method_families")

    fig = plt.figure(figsize=(8, 5))
    ax = fig.add_subplot(projection="3d")
    mappable = draw_grid_3d(ax, grid, trimmed)
    fig.colorbar(mappable, ax=ax, shrink=0.6, label="l_i - l (% of l)")
    ax.set_title(f"mapped back to the surface (Fig 18): {grid.n_nodes} nodes, "
                 f"{grid.n_edges} members")
    save(fig, out, "method_grid")


def _run(path):
    """run_case into a temporary folder (the case's guide smoothing included)."""
    import tempfile

    case = _case(path)
    with tempfile.TemporaryDirectory() as tmp:
        return case, run_case(case, tmp)


def render_relaxation(out):
    """Figs 20-22: a coarse distorted grid relaxed with the paper's case-study parameters."""
    case, run = _run("relaxation_example/relaxation_example.toml")
    grid, relaxed, history = run["grid_unrelaxed"], run["grid"], run["relax"].history
    before, after = run["metrics"]["before"]["delta"], run["metrics"]["after"]["delta"]
    fig = plt.figure(figsize=(15, 4.6))
    span = max(1.0, float(np.percentile(np.abs(100 * (grid.edge_lengths() - grid.rod_length)
                                                     / grid.rod_length), 98)))
    for k, (g, title) in enumerate(((grid, f"initial grid (Fig 21), delta = {before:.3f} m"),
                                    (relaxed, f"relaxed, delta = {after:.3f} m"))):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        mappable = draw_grid_3d(ax, g, case.trimmed, span=span, lw=1.2)
        ax.set_title(title)
    fig.colorbar(mappable, ax=fig.axes[:2], shrink=0.6, label="l_i - l (% of l)")
    ax = fig.add_subplot(1, 3, 3)
    draw_history(ax, history)
    ax.set_title(f"delta against iteration (Fig 22), l = {case.rod_length:g} m")
    save(fig, out, "relaxation")


def render_british_museum(out):
    """The README picture (case 1, relaxed triangles) and the flat plane (Figs 24-26)."""
    case, run = _run("british_museum/case1_triangle.toml")
    _, quad_run = _run("british_museum/case1_quad.toml")
    relaxed, trimmed = run["grid"], case.trimmed
    m = run["metrics"]["after"]

    fig = plt.figure(figsize=(10, 6.5))
    ax = fig.add_subplot(projection="3d")
    mappable = draw_grid_3d(ax, relaxed, trimmed, z_exaggeration=2.0, lw=0.5)
    ax.view_init(elev=38, azim=-62)
    fig.colorbar(mappable, ax=ax, shrink=0.5, label="l_i - l (% of l)")
    ax.set_title(f"British Museum Great Court, case 1: relaxed triangular grid, "
                 f"l = {case.rod_length:g} m\n{relaxed.n_nodes} nodes, {relaxed.n_edges} "
                 f"members, delta = {m['delta']:.3f} m (heights x2)")
    save(fig, out, "british_museum")

    flattening = quad_run["flattening"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 7))
    draw_flat(axes[0], flattening)
    axes[0].set_title("flattened complete surface and trimming loops (Fig 24)")
    draw_flat(axes[1], flattening, grid=quad_run["grid_unrelaxed"], lattice=False)
    axes[1].set_title("case 1 quadrilateral grid in the flat plane (Figs 25-26)")
    save(fig, out, "british_museum_flat")


def render_case(out, name, toml, title, z_exaggeration=1.0):
    case = _case(toml)
    grid = generate(case.trimmed, case.guides, case.rod_length, pattern=case.pattern)
    fig = plt.figure(figsize=(10, 6))
    ax = fig.add_subplot(projection="3d")
    mappable = draw_grid_3d(ax, grid, case.trimmed, z_exaggeration=z_exaggeration, lw=0.7)
    ax.view_init(elev=40, azim=-60)
    fig.colorbar(mappable, ax=ax, shrink=0.5, label="l_i - l (% of l)")
    ax.set_title(f"{title}: {case.pattern} grid, l = {case.rod_length:g} m, "
                 f"{grid.n_nodes} nodes, {grid.n_edges} members")
    save(fig, out, name)


RENDERS = {
    "method": render_method,
    "relaxation": render_relaxation,
    "british_museum": render_british_museum,
    "stadium": lambda out: render_case(out, "stadium", "stadium/stadium.toml",
                                       "stadium roof (Figs 42-46)", z_exaggeration=3.0),
    "round_hole": lambda out: render_case(out, "round_hole", "round_hole/round_hole_triangle.toml",
                                          "roof with a round hole (Figs 47-50)"),
}


# --------------------------------------------------------------------------- notebooks
HEAVY_OUTPUTS = ("application/vnd.plotly.v1+json", "application/vnd.jupyter.widget-view+json")


def execute_notebooks(paths):
    """Run notebooks top to bottom in place, storing their outputs for nbval.

    Plotly figures and widget views are dropped from the stored outputs (they are large, carry
    random ids, and nbval checks only the cells marked ``# NBVAL_CHECK_OUTPUT``, which print
    numbers); text outputs are kept.
    """
    import nbformat
    from nbclient import NotebookClient

    for path in paths:
        path = Path(path)
        start = time.perf_counter()
        book = nbformat.read(path, as_version=4)
        NotebookClient(book, timeout=1200, kernel_name="python3",
                       resources={"metadata": {"path": str(path.parent)}}).execute()
        for cell in book.cells:
            if cell.cell_type != "code":
                continue
            cell.outputs = [o for o in cell.outputs
                            if not (o.get("output_type") in ("display_data", "execute_result")
                                    and any(k in o.get("data", {}) for k in HEAVY_OUTPUTS))]
            cell.metadata.pop("execution", None)
        book.metadata.pop("widgets", None)
        nbformat.write(book, path)
        print(f"{path.name}: executed in {time.perf_counter() - start:.1f} s")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "images"))
    parser.add_argument("--only", nargs="*", choices=sorted(RENDERS), default=None)
    parser.add_argument("--notebooks", nargs="*", default=None, metavar="NOTEBOOK",
                        help="execute these notebooks in place instead (none given: all of "
                             "notebooks/*.ipynb) to refresh the outputs nbval compares")
    args = parser.parse_args(argv)
    if args.notebooks is not None:
        execute_notebooks(args.notebooks or sorted((ROOT / "notebooks").glob("*.ipynb")))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.only or RENDERS:
        start = time.perf_counter()
        print(f"{name}:")
        RENDERS[name](out)
        print(f"  {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
