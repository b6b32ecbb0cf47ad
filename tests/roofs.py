"""Random trimmed roofs for the validity property tests and the validity campaign.

:func:`random_roof` builds, from one seed and a few knobs, a trimmed NURBS roof of the kinds a
designer draws and of the kinds that broke grids before (issue 13): domes, saddles, waves,
barrel vaults and bumpy roofs, polynomial or rational, with even or uneven parametrisations
(uniform or clustered knots, uv in [0, 1] or in plan metres); star-shaped, non-convex, smooth
or whole-domain outlines; zero to four holes, some near each other, some near the outline and
some smaller than a grid cell; one or two guides, straight or curved, in uv or sketched on
the surface; a rod length for about 60-300 cells; quad or triangle pattern.

Everything is seeded (``numpy.random.default_rng(seed)``): the same seed gives the same roof.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gridkit.guides import Guide
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import TrimmedSurface

__all__ = ["HOLE_MODES", "OUTLINES", "SHAPES", "Roof", "random_roof"]

SHAPES = ("dome", "saddle", "wave", "barrel", "bumpy")
OUTLINES = ("domain", "star", "blob", "ellipse", "ell", "u")
#: where a hole goes: anywhere, next to another hole, next to the outline, or inside one cell
HOLE_MODES = ("free", "near_hole", "near_outline", "tiny")


@dataclass(frozen=True)
class Roof:
    """One random roof: the trimmed surface, the guides, the rod length, the pattern."""

    trimmed: TrimmedSurface
    guides: tuple[Any, ...]
    rod_length: float
    pattern: str
    description: str
    knobs: dict[str, Any] = field(default_factory=dict)


def _surface(rng: np.random.Generator, shape: str, rational: str, uneven: bool,
             plan_uv: bool) -> tuple[NurbsSurface, float, float]:
    """The roof surface. ``rational``: "" (polynomial), "weights" (mild random weights,
    0.8-1.25, as CAD surfaces carry them: the shape changes a little) or "reparam" (a
    Bezier patch whose weights r^i s^j reparametrise it exactly: the polynomial patch's own
    shape, with a very uneven parametrisation)."""
    width, depth = rng.uniform(20, 60), rng.uniform(20, 60)
    if rational == "reparam":  # one Bezier span each way
        degree_u, degree_v = int(rng.integers(3, 6)), int(rng.integers(3, 6))
        nu, nv = degree_u + 1, degree_v + 1
    else:
        nu, nv = int(rng.integers(5, 9)), int(rng.integers(5, 9))
        degree_u = int(rng.integers(2, 4))
        degree_v = int(rng.integers(2, 4))
    x = np.linspace(-width / 2, width / 2, nu)
    y = np.linspace(-depth / 2, depth / 2, nv)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    su, sv = 2 * xx / width, 2 * yy / depth
    rise = rng.uniform(0.1, 0.35) * min(width, depth)
    if shape == "dome":
        zz = rise * (1 - 0.5 * su**2 - 0.5 * sv**2)
    elif shape == "saddle":
        zz = 0.5 * rise * (su**2 - sv**2)
    elif shape == "wave":
        zz = 0.3 * rise * np.sin(np.pi * su * rng.uniform(0.7, 1.6)) * np.cos(0.5 * np.pi * sv)
    elif shape == "barrel":
        zz = rise * np.cos(0.45 * np.pi * su)
    else:
        zz = rise * (0.4 + 0.25 * rng.standard_normal((nu, nv)))
    net = np.stack([xx, yy, zz], axis=-1)
    if plan_uv:
        (a0, a1), (b0, b1) = (-width / 2, width / 2), (-depth / 2, depth / 2)
    else:
        a0, a1 = 0.0, 1.0
        b0, b1 = 0.0, 1.0

    def knots(count: int, degree: int, lo: float, hi: float) -> np.ndarray:
        inner = count - degree - 1
        if uneven and inner > 0:
            steps = rng.uniform(0.1, 1.0, inner + 1) ** 2
            cuts = np.cumsum(steps)[:-1] / steps.sum()
        else:
            cuts = np.linspace(0, 1, inner + 2)[1:-1]
        return np.concatenate([[lo] * (degree + 1), lo + (hi - lo) * cuts, [hi] * (degree + 1)])

    if rational == "weights":
        weights = np.exp(rng.uniform(np.log(0.8), np.log(1.25), (nu, nv)))
    elif rational == "reparam":
        r, q = np.exp(rng.uniform(-1.2, 1.2, 2))
        weights = r ** np.arange(nu)[:, None] * q ** np.arange(nv)[None, :]
    else:
        weights = None
    surface = NurbsSurface(degree_u, degree_v, knots(nu, degree_u, a0, a1),
                           knots(nv, degree_v, b0, b1), net, weights)
    return surface, width, depth


def _ring(rng: np.random.Generator, kind: str) -> np.ndarray | NurbsCurve | None:
    """An outline in the unit square (normalised uv), or None for the whole domain."""
    if kind == "domain":
        return None
    if kind in ("star", "blob"):
        n = int(rng.integers(5, 10)) if kind == "star" else 24
        angle = np.linspace(0, 2 * np.pi, 2 * n if kind == "star" else n, endpoint=False)
        angle += rng.uniform(0, np.pi)
        if kind == "star":
            radius = np.where(np.arange(angle.size) % 2 == 0, rng.uniform(0.38, 0.47),
                              rng.uniform(0.2, 0.36))
        else:
            radius = 0.42 * (1 + rng.uniform(-0.15, 0.15, n))
            radius = np.convolve(np.r_[radius[-2:], radius, radius[:2]], np.ones(5) / 5,
                                 "valid")
        return 0.5 + np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    if kind == "ellipse":
        circle = NurbsCurve.circle([0.0, 0.0], 1.0)
        scale = np.array([rng.uniform(0.3, 0.48), rng.uniform(0.3, 0.48)])
        points = 0.5 + np.asarray(circle.control_points) * scale
        return NurbsCurve(circle.degree, circle.knots, points, circle.weights)
    a, b = rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.6)
    if kind == "ell":
        ring = [[0.05, 0.05], [0.95, 0.05], [0.95, a], [b, a], [b, 0.95], [0.05, 0.95]]
    else:  # "u"
        ring = [[0.05, 0.05], [0.95, 0.05], [0.95, 0.95], [0.95 - 0.5 * b, 0.95],
                [0.95 - 0.5 * b, a], [0.05 + 0.5 * b, a], [0.05 + 0.5 * b, 0.95],
                [0.05, 0.95]]
    return np.array(ring, float)


def _to_uv(points: np.ndarray, domain: tuple[tuple[float, float], tuple[float, float]]
           ) -> np.ndarray:
    (u0, u1), (v0, v1) = domain
    return np.column_stack([u0 + points[:, 0] * (u1 - u0), v0 + points[:, 1] * (v1 - v0)])


def _curve_to_uv(curve: NurbsCurve, domain: Any) -> NurbsCurve:
    return NurbsCurve(curve.degree, curve.knots, _to_uv(np.asarray(curve.control_points),
                                                        domain), curve.weights)


def random_roof(seed: int, *, shape: str | None = None, rational: str | None = None,
                outline: str | None = None, holes: tuple[str, ...] | None = None,
                guides: int | None = None, pattern: str | None = None,
                curved: bool | None = None, sketched: bool | None = None,
                cells: float | None = None) -> Roof:
    """A random trimmed roof from ``seed``; any knob left None is drawn from the seed.

    Parameters
    ----------
    seed : int
    shape : one of :data:`SHAPES`
    rational : "", "weights" or "reparam"
        Polynomial; mild random weights (0.8-1.25) on the net; or a Bezier patch rationally
        reparametrised (its own shape, a very uneven parametrisation).
    outline : one of :data:`OUTLINES`
    holes : tuple of :data:`HOLE_MODES`
        One entry per hole (0-4 holes).
    guides : 1 or 2
    pattern : "quad" or "triangle"
    curved : bool
        Curved guides (three-point arcs) instead of straight ones.
    sketched : bool
        Guides as points sketched on the surface (``Guide(space="xyz")``) instead of in uv.
    cells : float
        About how many grid cells the trimmed area holds (rod length from the area).
    """
    import shapely

    rng = np.random.default_rng(seed)
    shape = shape or str(rng.choice(SHAPES))
    if rational is None:
        rational = str(rng.choice(["", "", "weights", "reparam"]))
    uneven = bool(rng.random() < 0.4)
    plan_uv = bool(rng.random() < 0.5)
    outline = outline or str(rng.choice(OUTLINES))
    if holes is None:
        holes = tuple(str(x) for x in rng.choice(HOLE_MODES, int(rng.integers(0, 5))))
    guides = int(rng.integers(1, 3) if rng.random() < 0.25 else 2) if guides is None else guides
    pattern = pattern or str(rng.choice(["quad", "triangle"]))
    curved = bool(rng.random() < 0.35) if curved is None else curved
    sketched = bool(rng.random() < 0.25) if sketched is None else sketched
    cells = float(rng.uniform(60, 300)) if cells is None else cells

    surface, width, depth = _surface(rng, shape, rational, uneven, plan_uv)
    domain = surface.domain
    ring = _ring(rng, outline)
    if ring is None:
        outer_uv: Any = None
        outer_poly = shapely.box(0, 0, 1, 1)
    elif isinstance(ring, NurbsCurve):
        outer_uv = _curve_to_uv(ring, domain)
        outer_poly = shapely.Polygon(ring.evaluate(np.linspace(0, 1, 200)))
    else:
        outer_uv = _to_uv(ring, domain)
        outer_poly = shapely.Polygon(ring)
    # the rod length: about `cells` cells in the trimmed area (from the untrimmed area)
    probe = TrimmedSurface.from_uv(surface, outer_uv)
    rod = math.sqrt(probe.area() / cells)
    # holes, in the unit square; l in unit-square units from the plan size
    unit_l = rod / math.sqrt(width * depth)
    placed: list[Any] = []
    hole_curves: list[Any] = []
    for mode in holes:
        for _attempt in range(40):
            if mode == "tiny":
                radius = rng.uniform(0.15, 0.45) * unit_l
            else:
                radius = rng.uniform(0.6, 2.0) * unit_l
            if mode == "near_hole" and placed:
                other = placed[int(rng.integers(len(placed)))]
                gap = rng.uniform(0.05, 0.8) * unit_l
                direction = rng.uniform(0, 2 * np.pi)
                reach = other.centroid.distance(other.exterior) if other.geom_type == \
                    "Polygon" else 0.0
                centre = np.array([other.centroid.x, other.centroid.y]) + (
                    reach + radius + gap) * np.array([np.cos(direction), np.sin(direction)])
            elif mode == "near_outline":
                gap = rng.uniform(0.05, 0.8) * unit_l
                edge = outer_poly.exterior
                spot = edge.interpolate(rng.uniform(0, edge.length))
                inward = shapely.Point(outer_poly.centroid)
                d = np.array([inward.x - spot.x, inward.y - spot.y])
                d /= max(np.linalg.norm(d), 1e-12)
                centre = np.array([spot.x, spot.y]) + (radius + gap) * d
            else:
                centre = np.array(outer_poly.representative_point().coords[0]) + \
                    rng.uniform(-0.3, 0.3, 2)
            square = bool(rng.random() < 0.3)
            if square:
                a = rng.uniform(0, np.pi / 2)
                k = np.arange(4) * np.pi / 2 + a
                pts = centre + radius * np.stack([np.cos(k), np.sin(k)], axis=1)
                geom = shapely.Polygon(pts)
            else:
                geom = shapely.Point(*centre).buffer(radius, 64)
            if not outer_poly.buffer(-1e-3).contains(geom):
                continue
            if any(geom.distance(p) < 1e-3 for p in placed):
                continue
            placed.append(geom)
            if square:
                hole_curves.append(_to_uv(pts, domain))
            else:
                c = NurbsCurve.circle(centre, radius)
                hole_curves.append(_curve_to_uv(c, domain))
            break
    trimmed = TrimmedSurface.from_uv(surface, outer_uv, hole_curves)
    # guides through a point inside the outline
    centre = np.array(outer_poly.representative_point().coords[0])
    a0 = rng.uniform(0, np.pi)
    # the crossing angle in plan (about the angle on the surface); now and then a shallow one
    crossing = math.radians(rng.uniform(12, 35) if rng.random() < 0.1 else rng.uniform(35, 90))
    span = 0.45 * math.sqrt(outer_poly.area)
    made: list[Any] = []
    for a in (a0, a0 + crossing)[:guides]:
        d = np.array([math.cos(a) / width, math.sin(a) / depth])  # plan direction, unit square
        d /= np.linalg.norm(d)
        if curved:
            normal = np.array([-d[1], d[0]])
            bend = rng.uniform(-0.12, 0.12) * span
            pts = np.array([centre - span * d, centre + bend * normal, centre + span * d])
            t = np.linspace(0, 1, 9)
            pts = ((1 - t)[:, None] ** 2 * pts[0] + 2 * ((1 - t) * t)[:, None] * pts[1]
                   + (t**2)[:, None] * pts[2])
        else:
            pts = np.array([centre - span * d, centre + span * d])
        # shrink the guide about the centre until it lies in the domain (no clipped kinks)
        reach = np.max(np.abs(pts - centre) / np.maximum(
            np.where(pts > centre, 0.99 - centre, centre - 0.01), 1e-9))
        if reach > 1.0:
            pts = centre + (pts - centre) / reach
        uv = _to_uv(pts, domain)
        if sketched:
            dense = _to_uv(np.column_stack([np.interp(np.linspace(0, 1, 12), np.linspace(
                0, 1, len(pts)), pts[:, 0]), np.interp(np.linspace(0, 1, 12), np.linspace(
                0, 1, len(pts)), pts[:, 1])]), domain)
            made.append(Guide(surface.evaluate(dense), space="xyz"))
        else:
            made.append(uv)
    knobs = {"shape": shape, "rational": rational, "uneven": uneven, "plan_uv": plan_uv,
             "outline": outline, "holes": tuple(holes), "guides": guides, "pattern": pattern,
             "curved": curved, "sketched": sketched, "cells": round(cells)}
    description = ", ".join(f"{k}={v}" for k, v in knobs.items())
    return Roof(trimmed=trimmed, guides=tuple(made), rod_length=rod, pattern=pattern,
                description=f"seed {seed}: {description}", knobs=knobs)
