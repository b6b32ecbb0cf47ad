"""Benchmark of gridkit.flattening on a 100 x 100 lattice: both methods, time and distortion.

Run: ``.venv/bin/python benchmarks/flatten.py``

Prints, per surface, the time of ``flatten(surface, (100, 100), method)`` for the paper's
equal-area method and the least-squares conformal map, with their area and length errors side
by side, and the speed-up of the vectorised outward fronts over the paper's one-node-at-a-time
order (the baseline, measured in the same run on the same lattice; both give the same result).
Also the throughput of the maps ``to_flat`` / ``to_uv``. The issue's target: a 100 x 100
lattice in under 2 s. Last, issue 13's uneven parametrisation (a v-span [-1, 0] of [-520, 239]
holding a third of the surface): the lattice that follows the surface (``flatten``) against
the uniform one of the same surface (the baseline, built in the same run), for the time of
``flatten`` and of both maps, and the share of cells the short span gets (issue 14 asks
``to_uv`` to be about as fast as ``to_flat``: the ratio is printed for both lattices).
"""

from __future__ import annotations

import math
import time

import numpy as np

from gridkit.flattening import METHODS, Flattening, flatten
from gridkit.flattening.equal_area import _equal_area, _equal_area_sequential
from gridkit.nurbs import NurbsSurface


def _best(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def _arc(angle: float) -> tuple[np.ndarray, np.ndarray]:
    half = angle / 2
    points = np.array([[math.cos(half), -math.sin(half)], [1.0 / math.cos(half), 0.0],
                       [math.cos(half), math.sin(half)]])
    return points, np.array([1.0, math.cos(half), 1.0])


def sphere_patch(angle: float = math.pi / 3, radius: float = 5.0) -> NurbsSurface:
    profile, wp = _arc(angle)
    ring, wr = _arc(angle)
    net = np.zeros((3, 3, 3))
    net[..., 0] = profile[:, None, 0] * ring[None, :, 0]
    net[..., 1] = profile[:, None, 0] * ring[None, :, 1]
    net[..., 2] = profile[:, None, 1]
    return NurbsSurface(2, 2, [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1], radius * net,
                        wp[:, None] * wr[None, :])


def saddle(size: float = 4.0, depth: float = 1.0) -> NurbsSurface:
    c = np.array([-size / 2, 0.0, size / 2])
    square = np.array([1.0, -1.0, 1.0])
    net = np.zeros((3, 3, 3))
    net[..., 0], net[..., 1] = c[:, None], c[None, :]
    net[..., 2] = depth * (square[:, None] - square[None, :])
    return NurbsSurface(2, 2, [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1], net)


def oblique_cylinder(radius: float = 3.0) -> NurbsSurface:
    a, b = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40), indexing="ij")
    theta, z = 0.9 * a + 0.5 * b, 2.0 * a - 3.0 * b
    points = np.stack([radius * np.cos(theta), radius * np.sin(theta), z], axis=-1)
    return NurbsSurface.fit(points, 12, 12)


def surfaces() -> list[tuple[str, object]]:
    out = [("oblique cylinder (developable)", oblique_cylinder()),
           ("sphere patch 60 x 60 deg", sphere_patch()),
           ("saddle", saddle()),
           ("whole sphere (poles)", NurbsSurface.sphere(radius=5.0))]
    try:
        from gridkit.cases import builtin_surface
        out.append(("british_museum (case)", builtin_surface("british_museum")))
    except Exception as exc:  # the case module may not be there yet
        print(f"(british_museum skipped: {exc})")
    return out


def main() -> None:
    resolution = (100, 100)
    print(f"flatten, lattice {resolution[0]} x {resolution[1]} (best of 3)\n")
    header = (f"{'surface':32s} {'method':11s} {'time ms':>8s} {'area err':>9s} "
              f"{'length err':>10s} {'worst A':>8s} {'folds':>5s}")
    print(header)
    print("-" * len(header))
    for name, surface in surfaces():
        for method in ("equal_area", "lscm"):
            seconds, f = _best(lambda s=surface, m=method: flatten(s, resolution, m))
            d = f.distortion()
            print(f"{name:32s} {method:11s} {seconds * 1e3:8.1f} {d['area_error']:9.2e} "
                  f"{d['length_error']:10.2e} {d['worst_area_ratio']:8.4f} {d['foldovers']:5d}")
    surface = saddle()
    f = flatten(surface, resolution)
    xyz = f.xyz
    fronts, flat_fronts = _best(lambda: _equal_area(xyz))
    loop, flat_loop = _best(lambda: _equal_area_sequential(xyz), repeat=1)
    same = float(np.abs(flat_fronts - flat_loop).max())
    print(f"\nequal-area sweep on the saddle lattice: fronts {fronts * 1e3:.1f} ms, one node at a "
          f"time (paper's order, baseline) {loop * 1e3:.0f} ms: {loop / fronts:.0f}x faster, "
          f"max difference {same:.1e} m")
    rng = np.random.default_rng(0)
    uv = rng.random((100_000, 2))
    t_flat, xy = _best(lambda: f.to_flat(uv))
    t_uv, back = _best(lambda: f.to_uv(xy))
    print(f"maps, 100000 points: to_flat {t_flat * 1e3:.1f} ms, to_uv {t_uv * 1e3:.1f} ms "
          f"(to_uv / to_flat = {t_uv / t_flat:.0f}x), round trip max error "
          f"{np.abs(back - uv).max():.1e}")


def uneven_surface() -> NurbsSurface:
    """20 m x 15 m, v in [-520, 239] with a third of the surface (5 m) in [-1, 0]."""
    knots_v = np.r_[[-520.0] * 4, [-1.0] * 3, [0.0] * 3, [239.0] * 4]
    y = np.linspace(0.0, 15.0, 10)
    net = np.zeros((4, 10, 3))
    net[..., 0] = np.linspace(0.0, 20.0, 4)[:, None]
    net[..., 1] = y[None, :]
    net[..., 2] = 2.0 * np.sin(np.pi * y / 15.0)[None, :]
    return NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], knots_v, net)


def uneven() -> None:
    surface, resolution = uneven_surface(), (100, 100)

    def uniform() -> Flattening:  # the lattice before issue 13: uniform in the parameters
        (u0, u1), (v0, v1) = surface.domain
        u = np.linspace(u0, u1, resolution[0] + 1)
        v = np.linspace(v0, v1, resolution[1] + 1)
        xyz = surface.evaluate_grid(u, v)
        return Flattening(surface, None, u, v, xyz, METHODS["equal_area"](xyz), "equal_area")

    t_uniform, f_uniform = _best(uniform)
    t_adapted, f_adapted = _best(lambda: flatten(surface, resolution))
    print(f"\nuneven parametrisation, lattice {resolution[0]} x {resolution[1]} (best of 3): "
          f"flatten {t_adapted * 1e3:.1f} ms following the surface, {t_uniform * 1e3:.1f} ms "
          f"uniform (baseline): {t_adapted / t_uniform:.2f}x")
    rng = np.random.default_rng(1)
    uv = np.column_stack([rng.random(100_000), rng.uniform(-1.0, 0.0, 100_000)])
    for name, f in (("uniform (baseline)", f_uniform), ("following the surface", f_adapted)):
        cells = int(np.count_nonzero((f.v[:-1] >= -1.0) & (f.v[1:] <= 0.0)))
        t_flat, xy = _best(lambda f=f: f.to_flat(uv))
        t_uv, back = _best(lambda f=f, xy=xy: f.to_uv(xy))
        print(f"  {name:22s}: {cells:3d} of {resolution[1]} cells in v [-1, 0]; 100000 points "
              f"in it: to_flat {t_flat * 1e3:.1f} ms, to_uv {t_uv * 1e3:.1f} ms (to_uv / "
              f"to_flat = {t_uv / t_flat:.1f}x), round trip max error "
              f"{np.abs(back - uv).max():.1e}")


if __name__ == "__main__":
    main()
    uneven()
