"""Particle-spring relaxation of a grid on its trimmed surface (paper eqs 12-19).

Every node is a particle of mass ``m`` and every member a linear spring of slack length
``l = grid.rod_length`` (the paper; opt-in, diagonals and cut pieces at the boundary may keep
their input lengths instead, see ``RelaxParams.diagonal_rest`` / ``cut_rest``).
Boundary particles are pulled to the closest point of their own
boundary curve in 3D, all other particles to the closest point of the surface; the motion is
integrated with viscous damping. See :func:`relax`.

Closest points are tracked without global searches: every particle keeps its surface
parameters (u, v) (boundary particles their loop parameter t) and refreshes them with one
warm-started Gauss-Newton step per iteration. For speed the surface and the loops are
converted once to piecewise polynomials in power form (one polynomial per knot-span patch);
each particle caches the coefficients of the patch it sits on, so an iteration is a few
Horner passes over contiguous arrays plus the spring assembly with ``np.bincount``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from gridkit.errors import RelaxError

__all__ = [
    "RelaxParams",
    "RelaxResult",
    "relax",
    "spring_schedule",
    "stability_limit",
    "pull_stable_distance",
    "project_to_surface",
    "project_to_loop",
]

_NODE_INTERIOR = 0  # gridkit.grid.NODE_INTERIOR (roles are part of the Grid contract)
_EDGE_BOUNDARY = 2  # gridkit.grid.EDGE_BOUNDARY
_EDGE_DIAGONAL = 3  # gridkit.grid.EDGE_DIAGONAL
_REST_MODES = ("rod", "initial")  # RelaxParams.diagonal_rest / cut_rest


# --------------------------------------------------------------------------------------
# Piecewise power-basis forms of B-spline curves and surfaces
# --------------------------------------------------------------------------------------
def _basis_functions(knots: np.ndarray, degree: int, span: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Non-zero B-spline basis functions, vectorised over points.

    Cox-de Boor triangle (Piegl & Tiller, algorithm A2.2).

    Parameters
    ----------
    knots : (n + degree + 1,) float
    degree : int
    span : (k,) int, knot span index ``i`` with ``knots[i] <= t < knots[i + 1]``.
    t : (k,) float

    Returns
    -------
    (k, degree + 1) float, ``N[:, r]`` is basis function ``span - degree + r``.
    """
    k = t.shape[0]
    out = np.zeros((k, degree + 1))
    out[:, 0] = 1.0
    left = np.empty((k, degree + 1))
    right = np.empty((k, degree + 1))
    for j in range(1, degree + 1):
        left[:, j] = t - knots[span + 1 - j]
        right[:, j] = knots[span + j] - t
        saved = np.zeros(k)
        for r in range(j):
            denom = right[:, r + 1] + left[:, j - r]
            temp = np.divide(out[:, r], denom, out=np.zeros(k), where=denom != 0)
            out[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        out[:, j] = saved
    return out


def _find_span(knots: np.ndarray, degree: int, n_ctrl: int, t: np.ndarray) -> np.ndarray:
    span = np.searchsorted(knots, t, side="right") - 1
    return np.clip(span, degree, n_ctrl - 1)


def _power_from_samples(degree: int) -> np.ndarray:
    """Inverse Vandermonde matrix mapping samples at s = 0, 1/p, ..., 1 to power coefficients."""
    if degree == 0:
        return np.ones((1, 1))
    s = np.linspace(0.0, 1.0, degree + 1)
    return np.linalg.inv(np.vander(s, degree + 1, increasing=True))


def _breaks(knots: np.ndarray, degree: int) -> np.ndarray:
    inner = knots[degree : knots.shape[0] - degree]
    return np.unique(inner)


def _horner(coef: np.ndarray, s: np.ndarray, order: int) -> list[np.ndarray]:
    """Value and derivatives of polynomials in power form by Horner's scheme.

    Parameters
    ----------
    coef : (..., p + 1, k) float; axis -2 holds the power of ``s`` (0 .. p), axis -1 points.
    s : (k,) float
    order : int, 0, 1 or 2.

    Returns
    -------
    list of ``order + 1`` arrays of shape (..., k): value, d/ds, d2/ds2.
    """
    p = coef.shape[-2] - 1
    val = coef[..., p, :].copy()
    d1 = d2 = None
    for a in range(p - 1, -1, -1):
        if order >= 2 and d1 is not None:
            if d2 is None:
                d2 = 2.0 * d1
            else:
                d2 *= s
                d2 += 2.0 * d1
        if order >= 1:
            if d1 is None:
                d1 = val.copy()
            else:
                d1 *= s
                d1 += val
        val *= s
        val += coef[..., a, :]
    if order >= 1 and d1 is None:
        d1 = np.zeros_like(val)
    if order >= 2 and d2 is None:
        d2 = np.zeros_like(val)
    return [val, d1, d2][: order + 1]


class _PatchSurface:
    """A NURBS surface as a grid of polynomial patches in homogeneous power form.

    ``coef[i, j]`` is a ``(p + 1, q + 1, dim)`` array ``c`` with
    ``H(s, t) = sum_ab c[a, b] s^a t^b`` on patch ``(i, j)``, ``s, t`` in [0, 1] the local
    parameters, ``H = (w x, w y, w z, w)`` (rational, ``dim = 4``) or ``(x, y, z)``.
    """

    def __init__(self, surface: Any) -> None:
        try:
            p = int(surface.degree_u)
            q = int(surface.degree_v)
            ku = np.asarray(surface.knots_u, float)
            kv = np.asarray(surface.knots_v, float)
            ctrl = np.asarray(surface.control_points, float)
            weights = getattr(surface, "weights", None)
        except (AttributeError, TypeError, ValueError) as exc:
            raise RelaxError(
                f"surface must be a gridkit NurbsSurface, got {type(surface).__name__}"
            ) from exc
        if ctrl.ndim != 3 or ctrl.shape[2] != 3:
            raise RelaxError(f"surface control points must be (nu, nv, 3), got {ctrl.shape}")
        nu, nv = ctrl.shape[:2]
        self.rational = weights is not None and not np.allclose(weights, 1.0)
        if self.rational:
            w = np.asarray(weights, float)
            pw = np.concatenate([ctrl * w[..., None], w[..., None]], axis=2)
        else:
            pw = ctrl
        self.dim = pw.shape[2]
        self.degree = (p, q)
        self.bu = _breaks(ku, p)
        self.bv = _breaks(kv, q)
        self.hu = np.diff(self.bu)
        self.hv = np.diff(self.bv)
        self.domain = ((float(ku[p]), float(ku[-p - 1])), (float(kv[q]), float(kv[-q - 1])))
        # samples s = 0, 1/p, .., 1 on every span, evaluated exactly with B-spline bases
        su = (self.bu[:-1, None] + self.hu[:, None] * np.linspace(0, 1, p + 1)).ravel()
        sv = (self.bv[:-1, None] + self.hv[:, None] * np.linspace(0, 1, q + 1)).ravel()
        # evaluate at the sample just inside each span (the right end belongs to the span)
        span_u = np.repeat(np.searchsorted(ku, self.bu[:-1], side="right") - 1, p + 1)
        span_v = np.repeat(np.searchsorted(kv, self.bv[:-1], side="right") - 1, q + 1)
        span_u = np.clip(span_u, p, nu - 1)
        span_v = np.clip(span_v, q, nv - 1)
        bu_mat = np.zeros((su.size, nu))
        bv_mat = np.zeros((sv.size, nv))
        rows_u = np.arange(su.size)[:, None]
        rows_v = np.arange(sv.size)[:, None]
        bu_mat[rows_u, span_u[:, None] - p + np.arange(p + 1)] = _basis_functions(ku, p, span_u, su)
        bv_mat[rows_v, span_v[:, None] - q + np.arange(q + 1)] = _basis_functions(kv, q, span_v, sv)
        samples = np.tensordot(bu_mat, pw, axes=(1, 0))  # (su, nv, dim)
        samples = np.einsum("bj,ajk->abk", bv_mat, samples, optimize=True)
        npu, npv = self.hu.size, self.hv.size
        samples = samples.reshape(npu, p + 1, npv, q + 1, self.dim)
        mu = _power_from_samples(p)
        mv = _power_from_samples(q)
        # coef[i, j, a, b, k] = sum_{r, s} mu[a, r] samples[i, r, j, s, k] mv[b, s]
        self.coef = np.ascontiguousarray(
            np.einsum("ar,irjsk,bs->ijabk", mu, samples, mv, optimize=True)
        )

    # ---------------------------------------------------------------- patch location
    def locate(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Patch indices and local parameters of ``uv (k, 2)`` (clamped into the domain)."""
        iu = np.clip(np.searchsorted(self.bu, uv[:, 0], side="right") - 1, 0, self.hu.size - 1)
        iv = np.clip(np.searchsorted(self.bv, uv[:, 1], side="right") - 1, 0, self.hv.size - 1)
        s = (uv[:, 0] - self.bu[iu]) / self.hu[iu]
        t = (uv[:, 1] - self.bv[iv]) / self.hv[iv]
        return iu, iv, s, t

    def clamp(self, uv: np.ndarray) -> np.ndarray:
        (u0, u1), (v0, v1) = self.domain
        np.clip(uv[:, 0], u0, u1, out=uv[:, 0])
        np.clip(uv[:, 1], v0, v1, out=uv[:, 1])
        return uv

    def gather(self, iu: np.ndarray, iv: np.ndarray) -> np.ndarray:
        """Patch coefficients in node-last layout ``(dim, p + 1, q + 1, k)``."""
        return np.ascontiguousarray(np.moveaxis(self.coef[iu, iv], 0, -1).transpose(2, 0, 1, 3))

    # ---------------------------------------------------------------- evaluation
    def eval_local(
        self, block: np.ndarray, iu: np.ndarray, iv: np.ndarray, s: np.ndarray, t: np.ndarray,
        order: int = 1, inv_h: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        """Point and derivatives from cached patch coefficients.

        Parameters
        ----------
        block : (dim, p + 1, q + 1, k) float, from :meth:`gather`.
        iu, iv : (k,) int patch indices; s, t : (k,) local parameters in [0, 1].
        order : 1 (S, Su, Sv) or 2 (also Suu, Suv, Svv).

        Returns
        -------
        dict of (3, k) arrays: ``S``, ``Su``, ``Sv`` (and ``Suu``, ``Suv``, ``Svv``), per
        unit of u and v.
        """
        # Horner in t (axis -2 of each (dim, p+1, q+1, k) slice after moving b last-but-one)
        tv = _horner(block, t, order)  # each (dim, p+1, k): d^j/dt^j
        su = [_horner(tv[j], s, order - j) for j in range(order + 1)]
        # su[j][i] = d^(i+j) H / ds^i dt^j, shape (dim, k)
        if inv_h is None:
            inv_hu, inv_hv = 1.0 / self.hu[iu], 1.0 / self.hv[iv]
        else:
            inv_hu, inv_hv = inv_h
        h = {"S": su[0][0], "Su": su[0][1] * inv_hu, "Sv": su[1][0] * inv_hv}
        if order >= 2:
            h["Suu"] = su[0][2] * inv_hu**2
            h["Suv"] = su[1][1] * (inv_hu * inv_hv)
            h["Svv"] = su[2][0] * inv_hv**2
        if not self.rational:
            return h
        w = {key: val[3] for key, val in h.items()}
        a = {key: val[:3] for key, val in h.items()}
        inv_w = 1.0 / w["S"]
        out = {"S": a["S"] * inv_w}
        out["Su"] = (a["Su"] - w["Su"] * out["S"]) * inv_w
        out["Sv"] = (a["Sv"] - w["Sv"] * out["S"]) * inv_w
        if order >= 2:
            out["Suu"] = (a["Suu"] - 2 * w["Su"] * out["Su"] - w["Suu"] * out["S"]) * inv_w
            out["Svv"] = (a["Svv"] - 2 * w["Sv"] * out["Sv"] - w["Svv"] * out["S"]) * inv_w
            out["Suv"] = (
                a["Suv"] - w["Su"] * out["Sv"] - w["Sv"] * out["Su"] - w["Suv"] * out["S"]
            ) * inv_w
        return out

    def evaluate(self, uv: np.ndarray, order: int = 1) -> dict[str, np.ndarray]:
        """Point and derivatives at ``uv (k, 2)``; dict of (3, k) arrays (see eval_local)."""
        iu, iv, s, t = self.locate(uv)
        return self.eval_local(self.gather(iu, iv), iu, iv, s, t, order)


class _PatchCurve:
    """A NURBS curve as polynomial pieces in homogeneous power form (``coef (n, p + 1, dim)``)."""

    def __init__(self, curve: Any) -> None:
        try:
            p = int(curve.degree)
            knots = np.asarray(curve.knots, float)
            ctrl = np.asarray(curve.control_points, float)
            weights = getattr(curve, "weights", None)
        except (AttributeError, TypeError, ValueError) as exc:
            raise RelaxError(
                f"boundary loop must be a gridkit NurbsCurve, got {type(curve).__name__}"
            ) from exc
        if ctrl.ndim != 2:
            raise RelaxError(f"loop control points must be (n, d), got shape {ctrl.shape}")
        n = ctrl.shape[0]
        self.rational = weights is not None and not np.allclose(weights, 1.0)
        if self.rational:
            w = np.asarray(weights, float)
            pw = np.concatenate([ctrl * w[:, None], w[:, None]], axis=1)
        else:
            pw = ctrl
        self.space_dim = ctrl.shape[1]
        self.degree = p
        self.b = _breaks(knots, p)
        self.h = np.diff(self.b)
        self.domain = (float(knots[p]), float(knots[-p - 1]))
        ts = (self.b[:-1, None] + self.h[:, None] * np.linspace(0, 1, p + 1)).ravel()
        span = np.repeat(np.searchsorted(knots, self.b[:-1], side="right") - 1, p + 1)
        span = np.clip(span, p, n - 1)
        basis = _basis_functions(knots, p, span, ts)  # (k, p+1)
        idx = span[:, None] - p + np.arange(p + 1)
        samples = np.einsum("kr,krd->kd", basis, pw[idx]).reshape(self.h.size, p + 1, -1)
        self.coef = np.ascontiguousarray(
            np.einsum("ar,ird->iad", _power_from_samples(p), samples)
        )

    def wrap(self, t: np.ndarray) -> np.ndarray:
        t0, t1 = self.domain
        return t0 + np.mod(t - t0, t1 - t0)

    def evaluate(self, t: np.ndarray, order: int = 1) -> list[np.ndarray]:
        """Point and derivatives at ``t (k,)``: list of ``order + 1`` arrays ``(space_dim, k)``."""
        i = np.clip(np.searchsorted(self.b, t, side="right") - 1, 0, self.h.size - 1)
        s = (t - self.b[i]) / self.h[i]
        block = np.moveaxis(self.coef[i], 0, -1).transpose(1, 0, 2)  # (dim, p+1, k)
        vals = _horner(block, s, order)
        inv_h = 1.0 / self.h[i]
        for j in range(1, order + 1):
            vals[j] = vals[j] * inv_h**j
        if not self.rational:
            return vals
        d = self.space_dim
        w = [v[d] for v in vals]
        a = [v[:d] for v in vals]
        inv_w = 1.0 / w[0]
        out = [a[0] * inv_w]
        if order >= 1:
            out.append((a[1] - w[1] * out[0]) * inv_w)
        if order >= 2:
            out.append((a[2] - 2 * w[1] * out[1] - w[2] * out[0]) * inv_w)
        return out


# --------------------------------------------------------------------------------------
# Exact closest points (warm-started full Newton), used for the final projection
# --------------------------------------------------------------------------------------
def _newton_surface(
    ps: _PatchSurface, xyz: np.ndarray, uv: np.ndarray, max_iter: int = 60, tol: float = 1e-14
) -> np.ndarray:
    """Full Newton iterations of the closest-point problem from ``uv``; returns (k, 2) uv.

    Minimises ``|S(u, v) - x|^2``; the Hessian ``J^T J + (S - x) . d2S`` falls back to the
    Gauss-Newton matrix ``J^T J`` where it is not positive definite. Steps are clamped to
    the domain. ``xyz``: (3, k).
    """
    uv = ps.clamp(np.array(uv, float))
    (u0, u1), (v0, v1) = ps.domain
    scale = max(u1 - u0, v1 - v0)
    active = np.arange(uv.shape[0])
    for _ in range(max_iter):
        if active.size == 0:
            break
        d = ps.evaluate(uv[active], order=2)
        r = d["S"] - xyz[:, active]  # (3, k)
        su, sv = d["Su"], d["Sv"]
        g_u = np.einsum("ik,ik->k", r, su)
        g_v = np.einsum("ik,ik->k", r, sv)
        a = np.einsum("ik,ik->k", su, su)
        b = np.einsum("ik,ik->k", su, sv)
        c = np.einsum("ik,ik->k", sv, sv)
        ha = a + np.einsum("ik,ik->k", r, d["Suu"])
        hb = b + np.einsum("ik,ik->k", r, d["Suv"])
        hc = c + np.einsum("ik,ik->k", r, d["Svv"])
        det_h = ha * hc - hb * hb
        good = (ha > 0) & (det_h > 1e-30 * (a * c + 1e-300))
        ha = np.where(good, ha, a)
        hb = np.where(good, hb, b)
        hc = np.where(good, hc, c)
        det = ha * hc - hb * hb
        det = np.where(np.abs(det) > 0, det, 1.0)
        du = -(hc * g_u - hb * g_v) / det
        dv = -(ha * g_v - hb * g_u) / det
        new = uv[active] + np.stack([du, dv], axis=1)
        ps.clamp(new)
        step = np.abs(new - uv[active]).max(axis=1)
        uv[active] = new
        active = active[step > tol * scale]
    return uv


def _newton_loop(
    ps: _PatchSurface, pc: _PatchCurve, xyz: np.ndarray, t: np.ndarray, max_iter: int = 60,
    tol: float = 1e-14,
) -> np.ndarray:
    """Full Newton on the loop parameter of the 3D boundary curve ``S(C(t))``; ``xyz`` (3, k)."""
    t = pc.wrap(np.array(t, float))
    t0, t1 = pc.domain
    period = t1 - t0
    active = np.arange(t.shape[0])
    for _ in range(max_iter):
        if active.size == 0:
            break
        tt, d1, d2 = _loop_derivatives(ps, pc, t[active])
        r = tt - xyz[:, active]
        g = np.einsum("ik,ik->k", r, d1)
        gn = np.einsum("ik,ik->k", d1, d1)
        hess = gn + np.einsum("ik,ik->k", r, d2)
        hess = np.where(hess > 1e-12 * gn, hess, gn)
        step = -g / np.where(hess > 0, hess, 1.0)
        step = np.clip(step, -period / 8, period / 8)
        t[active] = pc.wrap(t[active] + step)
        active = active[np.abs(step) > tol * period]
    return t


def _loop_derivatives(
    ps: _PatchSurface, pc: _PatchCurve, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point, first and second derivative of the 3D boundary curve ``S(C(t))``; each (3, k)."""
    c, c1, c2 = pc.evaluate(t, order=2)
    d = ps.evaluate(np.ascontiguousarray(c.T), order=2)
    du, dv = c1[0], c1[1]
    first = d["Su"] * du + d["Sv"] * dv
    second = (
        d["Suu"] * du * du + 2.0 * d["Suv"] * du * dv + d["Svv"] * dv * dv
        + d["Su"] * c2[0] + d["Sv"] * c2[1]
    )
    return d["S"], first, second


def _surface_of(obj: Any) -> Any:
    return getattr(obj, "surface", obj)


def project_to_surface(
    surface: Any, xyz: np.ndarray, uv0: np.ndarray | None = None, samples: int = 8
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on a surface: full Newton from a global seed and from a warm start.

    The global seed of each point is the nearest of a dense sample of the surface
    (``samples`` parameters per knot span and direction, at least 64 per direction, KD-tree);
    with ``uv0`` Newton also runs from the warm start and the nearer result is kept.

    Parameters
    ----------
    surface : NurbsSurface (or a TrimmedSurface, whose surface is used).
    xyz : (k, 3) float, points (m).
    uv0 : (k, 2) float or None, warm-start parameters (for example the nodes' own uv).

    Returns
    -------
    uv : (k, 2), points : (k, 3), distance : (k,) in metres.
    """
    from scipy.spatial import cKDTree

    ps = _PatchSurface(_surface_of(surface))
    xyz = _as_points(xyz, 3, "xyz")
    target = np.ascontiguousarray(xyz.T)
    per_u = max(samples, -(-64 // ps.hu.size))
    per_v = max(samples, -(-64 // ps.hv.size))
    su = (ps.bu[:-1, None] + ps.hu[:, None] * (np.arange(per_u) + 0.5) / per_u).ravel()
    sv = (ps.bv[:-1, None] + ps.hv[:, None] * (np.arange(per_v) + 0.5) / per_v).ravel()
    grid_uv = np.stack(np.meshgrid(su, sv, indexing="ij"), axis=-1).reshape(-1, 2)
    grid_xyz = ps.evaluate(grid_uv, order=1)["S"].T
    _, nearest = cKDTree(grid_xyz).query(xyz)
    starts = [grid_uv[nearest]]
    if uv0 is not None:
        uv0 = _as_points(uv0, 2, "uv0")
        if uv0.shape[0] != xyz.shape[0]:
            raise RelaxError(
                f"uv0 has {uv0.shape[0]} rows, xyz has {xyz.shape[0]}; they must match"
            )
        starts.append(uv0)
    best_uv = best_pts = best_d = None
    for start in starts:
        uv = _newton_surface(ps, target, start)
        pts = ps.evaluate(uv, order=1)["S"].T
        dist = np.linalg.norm(pts - xyz, axis=1)
        if best_d is None:
            best_uv, best_pts, best_d = uv, pts, dist
        else:
            take = dist < best_d
            best_uv = np.where(take[:, None], uv, best_uv)
            best_pts = np.where(take[:, None], pts, best_pts)
            best_d = np.where(take, dist, best_d)
    return best_uv, best_pts, best_d


def project_to_loop(
    trimmed: Any, loop: int, xyz: np.ndarray, t0: np.ndarray | None = None, samples: int = 64
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on a trimming loop in 3D (the curve ``surface(loop(t))``).

    Seeds are the better of the warm start ``t0`` (if given) and the nearest of a dense
    sample (``samples`` points per knot span of the loop); then full Newton on t.

    Parameters
    ----------
    trimmed : TrimmedSurface.
    loop : int, loop index (0 outer, 1.. holes).
    xyz : (k, 3) float points (m).
    t0 : (k,) float or None, warm-start loop parameters.

    Returns
    -------
    t : (k,), points : (k, 3), distance : (k,) in metres.
    """
    loops = trimmed.loops
    if not 0 <= loop < len(loops):
        raise RelaxError(f"loop index {loop} out of range; the surface has {len(loops)} loops")
    ps = _PatchSurface(trimmed.surface)
    pc = _PatchCurve(loops[loop])
    xyz = _as_points(xyz, 3, "xyz")
    t_seed = _loop_seeds(ps, pc, xyz, samples)
    if t0 is not None:
        t0 = np.asarray(t0, float).reshape(-1)
        ok = np.isfinite(t0)
        warm = np.where(ok, t0, t_seed)
        cand = np.stack([t_seed, warm])
    else:
        cand = t_seed[None]
    best_t = None
    best_d = None
    for row in cand:
        t = _newton_loop(ps, pc, np.ascontiguousarray(xyz.T), row)
        pts = _loop_points(ps, pc, t)
        dist = np.linalg.norm(pts - xyz, axis=1)
        if best_t is None:
            best_t, best_d = t, dist
        else:
            take = dist < best_d
            best_t = np.where(take, t, best_t)
            best_d = np.where(take, dist, best_d)
    pts = _loop_points(ps, pc, best_t)
    return best_t, pts, np.linalg.norm(pts - xyz, axis=1)


def _loop_points(ps: _PatchSurface, pc: _PatchCurve, t: np.ndarray) -> np.ndarray:
    c = pc.evaluate(t, order=0)[0]
    return ps.evaluate(np.ascontiguousarray(c.T), order=1)["S"].T


def _loop_seeds(ps: _PatchSurface, pc: _PatchCurve, xyz: np.ndarray, samples: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    ts = (pc.b[:-1, None] + pc.h[:, None] * np.linspace(0, 1, samples, endpoint=False)).ravel()
    pts = _loop_points(ps, pc, ts)
    _, nearest = cKDTree(pts).query(xyz)
    return ts[nearest]


def _as_points(a: Any, dim: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(a, float)
    except (TypeError, ValueError) as exc:
        raise RelaxError(f"{name} must be a ({dim})-column float array") from exc
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise RelaxError(f"{name} must have shape (k, {dim}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise RelaxError(f"{name} contains NaN or inf; all coordinates must be finite")
    return arr


# --------------------------------------------------------------------------------------
# Parameters and result
# --------------------------------------------------------------------------------------
#: Upper bound of ``RelaxParams.iterations`` and ``initial_iterations``: the history arrays
#: are allocated up front, one value per iteration.
MAX_ITERATIONS = 10_000_000


@dataclass(frozen=True)
class RelaxParams:
    """Parameters of the particle-spring relaxation (defaults: the paper's case studies).

    Parameters
    ----------
    k_spring : float >= 0
        Axial stiffness of every member (eq 12), force per metre of stretch.
    k_spring_initial : float >= 0 or None
        The paper's schedule: a larger stiffness for the first ``initial_iterations``
        iterations, then reduced geometrically to ``k_spring`` over as many iterations
        again (see :func:`spring_schedule`). ``None`` means no schedule.
    initial_iterations : int >= 0
    k_curve, k_surface : float >= 0
        Coefficients of the pull to the boundary curve (eq 14) and to the surface (eq 15).
    e1, e2 : float >= 1
        Distance exponents of eqs 14 and 15 (>= 1 keeps the pull continuous at d = 0).
    damping : float >= 0
        Viscous damping c (eq 17).
    dt : float > 0
        Time step (eqs 18-19).
    mass : float > 0
        Lumped mass of every particle (eq 17).
    iterations : int, 0 <= iterations <= 10 million
        Iteration limit (``MAX_ITERATIONS``; the history arrays are allocated up front).
    tolerance : float >= 0
        Stop when the largest residual force on a free node is below
        ``tolerance * k_spring * rod_length`` (a relative equilibrium test).
    fix_corners : bool
        Keep corner nodes fixed. ``False`` frees corner nodes even if ``grid.fixed`` marks
        them; other nodes marked in ``grid.fixed`` always stay fixed.
    project : bool
        At the end, put interior nodes exactly on the surface and boundary nodes exactly on
        their boundary curves (full Newton from the tracked parameters).
    diagonal_rest : {"rod", "initial"}
        Slack length of the diagonals (``EDGE_DIAGONAL``) of a triangular grid. ``"rod"``
        (the paper: every member has the one slack length ``l = grid.rod_length``) or
        ``"initial"``: each diagonal keeps its length in the input grid, so diagonals of about
        sqrt(2) l do not shear the cells towards equilateral triangles.
    cut_rest : {"rod", "initial"}
        Slack length of the cut pieces: the non-boundary members (A, B, diagonals) with a
        boundary or corner node at an end, where a grid line meets a loop. ``"rod"`` (the
        paper) or ``"initial"``: they keep their input length. Cut pieces are often much
        shorter than l; pulled to l they push their inner node inwards and slide their
        boundary node along the loop, which kinks the member at its last interior node (the
        largest turning angles of relaxed case-study grids sit there). Boundary members keep
        the slack length l in both modes.
    pull_cap : bool
        Cap the pulls of eqs 14-15 where the explicit update of eqs 17-19 would overshoot.
        The pull ``k d^e`` has stiffness ``e k d^(e-1)``; beyond the distance of
        :func:`pull_stable_distance` it exceeds what the damped update can integrate
        (``k_eff dt < 2c``), and a particle pushed that far off (strong early springs, coarse
        triangulated cells) oscillates with growing amplitude. With the cap the pull grows
        only linearly beyond that point, as ``2c / (max(e, 2) dt) * d``, so it still pulls
        back but cannot blow up. Inside that distance (where every settled state lies) the
        force is exactly the paper's. ``False`` gives the uncapped forces of eqs 14-15.
    prevent_folds : bool
        Keep the grid a valid tiling of the trimmed domain. The paper's system has nothing
        that stops a member from crossing another or an interior node from being pushed across
        the boundary members into a hole or out of the outline (seen on coarse triangulated
        and quad grids near corners and small holes). With this guard, every 5 iterations and
        at the end, each face corner (``prev, node, next`` in uv) that turned the face's way in
        the input grid must still do so; the nodes of a corner that flipped go back to their
        position at the previous check with zero velocity (repeated until no corner is
        flipped). A node that stays inside the kernel of the polygon of its faces cannot fold
        a face nor leave the domain, so this keeps both. The history's ``guarded_nodes``
        counts the nodes sent back. ``False`` gives the unconstrained motion of eqs 17-19.
    """

    k_spring: float = 64.0
    k_spring_initial: float | None = None
    initial_iterations: int = 0
    k_curve: float = 15000.0
    k_surface: float = 15000.0
    e1: float = 2.0
    e2: float = 2.0
    damping: float = 16.0
    dt: float = 0.01
    mass: float = 1.0
    iterations: int = 500
    tolerance: float = 1e-6
    fix_corners: bool = True
    project: bool = True
    diagonal_rest: str = "rod"
    cut_rest: str = "rod"
    pull_cap: bool = True
    prevent_folds: bool = True

    def __post_init__(self) -> None:
        def number(name: str, low: float, strict: bool = False) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise RelaxError(f"RelaxParams.{name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value) or value < low or (strict and value == low):
                bound = f"> {low:g}" if strict else f">= {low:g}"
                raise RelaxError(f"RelaxParams.{name} must be finite and {bound}, got {value!r}")
            object.__setattr__(self, name, value)

        def integer(name: str) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise RelaxError(f"RelaxParams.{name} must be an integer >= 0, got {value!r}")
            if value > MAX_ITERATIONS:
                # the history arrays are allocated up front, one float per iteration
                raise RelaxError(f"RelaxParams.{name} must be at most 10 million "
                                 f"({MAX_ITERATIONS}), got {value!r}")
            object.__setattr__(self, name, int(value))

        for name in ("k_spring", "k_curve", "k_surface", "damping", "tolerance"):
            number(name, 0.0)
        for name in ("dt", "mass"):
            number(name, 0.0, strict=True)
        for name in ("e1", "e2"):
            number(name, 1.0)
        if self.k_spring_initial is not None:
            number("k_spring_initial", 0.0)
        integer("initial_iterations")
        integer("iterations")
        for name in ("fix_corners", "project", "pull_cap", "prevent_folds"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise RelaxError(
                    f"RelaxParams.{name} must be True or False, got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("diagonal_rest", "cut_rest"):
            if getattr(self, name) not in _REST_MODES:
                raise RelaxError(
                    f"RelaxParams.{name} must be one of {', '.join(map(repr, _REST_MODES))}, "
                    f"got {getattr(self, name)!r}"
                )

    def replace(self, **overrides: Any) -> RelaxParams:
        """A copy with some parameters changed (unknown names raise RelaxError)."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise RelaxError(
                f"unknown relaxation parameter(s) {', '.join(unknown)}; "
                f"valid: {', '.join(sorted(names))}"
            )
        return replace(self, **overrides)


@dataclass(frozen=True)
class RelaxResult:
    """Outcome of :func:`relax`.

    Attributes
    ----------
    grid : Grid, the relaxed grid (the last stable state if the run diverged).
    history : dict of (iterations,) float arrays, one value per iteration describing the
        state after that iteration: ``delta`` (eq 20, m), ``max_force`` (largest residual
        force on a free node), ``kinetic_energy`` (sum of m v^2 / 2 over free nodes),
        ``max_step`` (largest node displacement in the iteration, m), ``k_spring`` (the
        stiffness used), ``surface_distance_max`` / ``curve_distance_max`` (largest tracked
        distance to the surface / boundary curves, m). Converged and diverged runs are cut
        at the last iteration performed; after a divergence the last entry may be NaN (the
        blown-up state is not evaluated).
    iterations : int, iterations performed.
    converged : bool, the force tolerance was reached.
    diverged : bool, the run blew up (see ``message``).
    message : str, a one-line account of how the run ended.
    params : RelaxParams used.
    """

    grid: Any
    history: dict[str, np.ndarray] = field(repr=False)
    iterations: int
    converged: bool
    diverged: bool
    message: str
    params: RelaxParams

    def __post_init__(self) -> None:
        for value in self.history.values():
            value.setflags(write=False)


def spring_schedule(params: RelaxParams, iterations: int | None = None) -> np.ndarray:
    """Spring stiffness used at each iteration, ``(iterations,)``.

    The paper sets k_spring "to a larger value during the first few iterations to accelerate
    convergence and then gradually reduced". Our reading: ``k_spring_initial`` for the first
    ``initial_iterations`` iterations, then a geometric decrease to ``k_spring`` over the
    next ``initial_iterations`` iterations, then ``k_spring``.
    """
    if iterations is not None and (
            isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer))
            or not 0 <= iterations <= MAX_ITERATIONS + 1):  # relax asks for one extra
        raise RelaxError(f"iterations must be an integer in [0, {MAX_ITERATIONS + 1}], got "
                         f"{iterations!r}")
    n = params.iterations if iterations is None else int(iterations)
    k = np.full(n, params.k_spring)
    n0 = params.initial_iterations
    if params.k_spring_initial is None or n0 == 0:
        return k
    k_hi = params.k_spring_initial
    k[: min(n0, n)] = k_hi
    ramp = np.arange(n0, min(2 * n0, n))
    if ramp.size:
        frac = (ramp - n0 + 1) / n0
        if k_hi > 0 and params.k_spring > 0:
            k[ramp] = k_hi * (params.k_spring / k_hi) ** frac
        else:
            k[ramp] = k_hi + (params.k_spring - k_hi) * frac
    return k


def stability_limit(params: RelaxParams, max_valence: int) -> float:
    """Largest stable time step of the damped update (eqs 17-19) for the springs.

    With mass m, damping c and a stiffness k, one step of eqs 17-19 maps (x, v) linearly with
    characteristic polynomial ``z^2 - (2 - c dt/m - k dt^2/(2m)) z + (1 - c dt/m + k dt^2/(2m))``.
    Its roots lie in the unit circle exactly when ``dt < 2 c / k`` and ``dt < 2 m / c``
    (Jury's test; the scheme is unstable without damping). The largest spring stiffness a
    node sees is at most ``2 * valence * k_spring`` (Gershgorin bound on the spring
    Laplacian). The pulls of eqs 14-15 with e > 1 have zero stiffness on the surface and
    are not included.

    Returns
    -------
    float, the time-step bound (inf if nothing limits it).
    """
    k_max = 2.0 * max(max_valence, 1) * max(params.k_spring, params.k_spring_initial or 0.0)
    limits = [math.inf]
    if k_max > 0:
        limits.append(2.0 * params.damping / k_max if params.damping > 0 else 0.0)
    if params.damping > 0:
        limits.append(2.0 * params.mass / params.damping)
    return min(limits)


def pull_stable_distance(params: RelaxParams) -> tuple[float, float]:
    """Distances (m) from the surface and from the boundary curves within which the pulls of
    eqs 15 and 14 keep the damped update stable.

    The pull ``k d^e`` has stiffness ``e k d^(e - 1)`` at distance d; with the bound of
    :func:`stability_limit` (``k_eff dt < 2 c``) the update is stable while
    ``d < (2 c / (e k dt))^(1 / (e - 1))``. A particle driven farther off (by strong spring
    forces, e.g. a large initial k_spring) starts to oscillate with growing amplitude.

    Returns
    -------
    (surface distance, curve distance), inf where the pull is linear-free (e = 1) or zero.
    """

    def bound(k: float, e: float) -> float:
        if k == 0 or e == 1.0:
            return math.inf
        return (2.0 * params.damping / (e * k * params.dt)) ** (1.0 / (e - 1.0))

    return bound(params.k_surface, params.e2), bound(params.k_curve, params.e1)


# --------------------------------------------------------------------------------------
# The relaxation
# --------------------------------------------------------------------------------------
def _pull_factor(k: float, e: float, d: np.ndarray, cap: float = math.inf) -> np.ndarray:
    """``k d^(e - 1)``: the pull ``k d^e`` along the unit vector ``dvec / d`` is this times dvec.

    ``cap`` bounds the factor (``RelaxParams.pull_cap``): beyond it the pull is linear in d.
    """
    if e == 2.0:
        factor = k * d
    elif e == 1.0:
        factor = np.divide(k, d, out=np.zeros_like(d), where=d > 0)
    else:
        factor = k * d ** (e - 1.0)
    if cap < math.inf:
        np.minimum(factor, cap, out=factor)
    return factor


def _pull_cap(params: RelaxParams, e: float) -> float:
    """Largest pull factor the damped explicit update integrates stably (see ``pull_cap``)."""
    if not params.pull_cap:
        return math.inf
    return 2.0 * params.damping / (max(e, 2.0) * params.dt)


class _Tracker:
    """Closest-point tracking of the interior particles on the surface (cached patches)."""

    def __init__(self, ps: _PatchSurface, uv: np.ndarray) -> None:
        self.ps = ps
        self.u = np.ascontiguousarray(uv[:, 0], dtype=float)
        self.v = np.ascontiguousarray(uv[:, 1], dtype=float)
        self.relocate(np.ones(self.u.size, bool))

    def relocate(self, mask: np.ndarray) -> None:
        """Refresh the cached patch (indices, bounds, coefficients) of the nodes in ``mask``."""
        ps = self.ps
        if not hasattr(self, "iu"):
            n = self.u.size
            p, q = ps.degree
            self.iu = np.zeros(n, np.intp)
            self.iv = np.zeros(n, np.intp)
            self.block = np.empty((ps.dim, p + 1, q + 1, n))
            self.lo_u, self.hi_u, self.inv_hu = np.zeros(n), np.zeros(n), np.zeros(n)
            self.lo_v, self.hi_v, self.inv_hv = np.zeros(n), np.zeros(n), np.zeros(n)
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        iu, iv, _, _ = ps.locate(np.stack([self.u[idx], self.v[idx]], axis=1))
        self.iu[idx] = iu
        self.iv[idx] = iv
        self.block[..., idx] = ps.gather(iu, iv)
        self.lo_u[idx] = ps.bu[iu]
        self.hi_u[idx] = ps.bu[iu + 1]
        self.inv_hu[idx] = 1.0 / ps.hu[iu]
        self.lo_v[idx] = ps.bv[iv]
        self.hi_v[idx] = ps.bv[iv + 1]
        self.inv_hv[idx] = 1.0 / ps.hv[iv]

    def step(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One warm-started Gauss-Newton step towards the closest points of ``x (3, k)``.

        Returns the foot points ``p (3, k)`` (the projection of x on the tangent plane at the
        tracked parameter, i.e. the closest point to first order in the step) and updates
        the tracked (u, v).
        """
        u, v = self.u, self.v
        out = (u < self.lo_u) | (u > self.hi_u) | (v < self.lo_v) | (v > self.hi_v)
        if out.any():
            self.relocate(out)
        s = (u - self.lo_u) * self.inv_hu
        t = (v - self.lo_v) * self.inv_hv
        d = self.ps.eval_local(self.block, self.iu, self.iv, s, t, order=1,
                               inv_h=(self.inv_hu, self.inv_hv))
        surf, su, sv = d["S"], d["Su"], d["Sv"]
        r = x - surf
        g_u = np.einsum("ik,ik->k", r, su)
        g_v = np.einsum("ik,ik->k", r, sv)
        a = np.einsum("ik,ik->k", su, su)
        b = np.einsum("ik,ik->k", su, sv)
        c = np.einsum("ik,ik->k", sv, sv)
        det = a * c - b * b
        det[det <= 0] = np.inf  # degenerate parametrisation: no step there
        du = (c * g_u - b * g_v) / det
        dv = (a * g_v - b * g_u) / det
        (u0, u1), (v0, v1) = self.ps.domain
        new_u = np.clip(u + du, u0, u1)
        new_v = np.clip(v + dv, v0, v1)
        du = new_u - u
        dv = new_v - v
        self.u = new_u
        self.v = new_v
        foot = surf + su * du + sv * dv
        return foot, np.stack([new_u, new_v], axis=1)


def _loop_track_step(
    ps: _PatchSurface, pc: _PatchCurve, x: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One warm-started Gauss-Newton step on the loop parameter; returns (foot (3, k), t)."""
    c, c1 = pc.evaluate(t, order=1)
    d = ps.evaluate(np.ascontiguousarray(c.T), order=1)
    tangent = d["Su"] * c1[0] + d["Sv"] * c1[1]
    r = x - d["S"]
    tt = np.einsum("ik,ik->k", tangent, tangent)
    step = np.einsum("ik,ik->k", r, tangent) / np.where(tt > 0, tt, np.inf)
    t0, t1 = pc.domain
    step = np.clip(step, -(t1 - t0) / 8, (t1 - t0) / 8)
    foot = d["S"] + tangent * step
    return foot, pc.wrap(t + step)


def relax(
    grid: Any,
    trimmed: Any,
    params: RelaxParams | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
    **overrides: Any,
) -> RelaxResult:
    """Relax a grid on its trimmed surface with the particle-spring method (eqs 12-19).

    Parameters
    ----------
    grid : Grid
        Nodes ``xyz (n, 3)`` on the surface with their ``uv (n, 2)``; boundary and corner
        nodes carry ``node_loops`` and ``boundary_t`` (their loop and parameter on it).
        Quadrilateral and triangular grids alike (every edge is a spring).
    trimmed : TrimmedSurface
        The surface and its loops (``trimmed.loops[i]`` is the uv curve of loop i).
    params : RelaxParams, optional
        Defaults to the paper's case-study values; ``overrides`` replace single fields.
    progress : callable ``(iteration, total) -> None``, optional

    Returns
    -------
    RelaxResult
        The relaxed grid (nodes exactly on the surface and boundary nodes exactly on their
        curves when ``params.project``), per-iteration history, and how the run ended. A
        run that blows up (non-finite values, a node jumping more than one rod length in
        one step or leaving the surface by more than one rod length) returns the last
        stable state with ``diverged=True`` and an explanatory ``message``.

    Notes
    -----
    Forces, per particle i (metres, mass ``m``):

    * springs, eqs 12-13: ``f = k_spring (l_d - l)`` along each member, summed per node
      (``l`` the member's slack length: ``grid.rod_length``, or its input length for the
      members that ``params.diagonal_rest`` / ``params.cut_rest`` set to ``"initial"``;
      ``history["delta"]`` is eq 20 against ``grid.rod_length`` either way);
    * boundary particles, eq 14: ``k_curve d^e1`` towards the closest point of their own
      boundary curve ``S(C(t))`` in 3D;
    * other particles, eq 15: ``k_surface d^e2`` towards the closest point of the surface;
    * eq 16 adds them; eqs 17-19 integrate with damping c and step dt.

    The closest points are tracked: each iteration takes one Gauss-Newton step from the
    particle's previous (u, v) (or t) and uses the foot of that step (the projection on the
    tangent plane / tangent line), which equals the closest point up to the square of the
    step. Fixed nodes do not move and feel no force.
    """
    if params is None:
        params = RelaxParams()
    elif not isinstance(params, RelaxParams):
        raise RelaxError(f"params must be a RelaxParams, got {type(params).__name__}")
    if overrides:
        params = params.replace(**overrides)
    if progress is not None and not callable(progress):
        raise RelaxError("progress must be a callable (iteration, total) -> None or None")

    setup = _setup(grid, trimmed, params)
    # A blow-up (absurd dt or stiffness) is detected from non-finite values and reported in
    # the result; numpy's overflow warnings on the way there would only be noise.
    with np.errstate(over="ignore", invalid="ignore"):
        return _run(grid, setup, params, progress)


@dataclass
class _Setup:
    ps: _PatchSurface
    curves: list[_PatchCurve]
    order: np.ndarray  # permuted position -> original node index
    n_int: int  # free interior nodes: positions [0, n_int)
    loop_slices: list[tuple[int, int, int]]  # (loop, start, stop) of free boundary nodes
    n_free: int
    x: np.ndarray  # (3, n) permuted positions
    uv: np.ndarray  # (n, 2) permuted uv
    t: np.ndarray  # (n,) permuted boundary t
    i: np.ndarray  # (m,) permuted edge ends
    j: np.ndarray
    rod_length: float
    rest: np.ndarray  # (m,) slack length of every member (m)
    max_valence: int
    corners: np.ndarray  # (3, k) permuted (prev, node, next) of the guarded face corners
    corner_sign: np.ndarray  # (k,) +1 / -1: the turn each guarded corner must keep in uv


def _rest_lengths(
    xyz: np.ndarray, edges: np.ndarray, edge_roles: np.ndarray, node_roles: np.ndarray,
    rod_length: float, params: RelaxParams,
) -> np.ndarray:
    """Slack length of every member ``(m,)``: ``rod_length`` (eq 12's l), or the input length
    for diagonals / members ending on the boundary when the params ask for ``"initial"``."""
    rest = np.full(edges.shape[0], rod_length)
    if edges.shape[0] == 0:
        return rest
    keep = np.zeros(edges.shape[0], bool)
    if params.diagonal_rest == "initial":
        keep |= edge_roles == _EDGE_DIAGONAL
    if params.cut_rest == "initial":
        on_boundary = node_roles != _NODE_INTERIOR
        keep |= (on_boundary[edges[:, 0]] | on_boundary[edges[:, 1]]) & (
            edge_roles != _EDGE_BOUNDARY)
    if keep.any():
        d = xyz[edges[keep, 1]] - xyz[edges[keep, 0]]
        rest[keep] = np.sqrt(np.einsum("ij,ij->i", d, d))
    return rest


def _setup(grid: Any, trimmed: Any, params: RelaxParams) -> _Setup:
    try:
        xyz = np.asarray(grid.xyz, float)
        uv = np.asarray(grid.uv, float)
        edges = np.asarray(grid.edges, np.intp)
        roles = np.asarray(grid.node_roles)
        loops_of = np.asarray(grid.node_loops, np.intp)
        bt = np.asarray(grid.boundary_t, float)
        fixed = np.asarray(grid.fixed, bool).copy()
        rod_length = float(grid.rod_length)
        edge_roles = np.asarray(grid.edge_roles)
    except AttributeError as exc:
        raise RelaxError(f"grid must be a gridkit Grid, got {type(grid).__name__}") from exc
    try:
        surface = trimmed.surface
        loops = tuple(trimmed.loops)
    except AttributeError as exc:
        raise RelaxError(
            f"trimmed must be a gridkit TrimmedSurface, got {type(trimmed).__name__}"
        ) from exc
    n = xyz.shape[0]
    if xyz.shape != (n, 3) or uv.shape != (n, 2) or not np.isfinite(xyz).all():
        raise RelaxError("grid nodes must be finite (n, 3) xyz with matching (n, 2) uv")
    if not (rod_length > 0 and math.isfinite(rod_length)):
        raise RelaxError(f"grid.rod_length must be a positive length in metres, got {rod_length}")
    corner = roles == 2
    if params.fix_corners:
        fixed |= corner
    else:
        fixed &= ~corner
    boundary = roles != _NODE_INTERIOR
    free_b = boundary & ~fixed
    bad = free_b & ((loops_of < 0) | (loops_of >= len(loops)))
    if bad.any():
        raise RelaxError(
            f"boundary node {int(np.flatnonzero(bad)[0])} has loop {int(loops_of[bad][0])}; "
            f"valid loops are 0..{len(loops) - 1}"
        )
    ps = _PatchSurface(surface)
    curves = [_PatchCurve(loop) for loop in loops]

    interior_free = np.flatnonzero(~boundary & ~fixed)
    parts = [interior_free]
    loop_slices = []
    start = interior_free.size
    for index in range(len(loops)):
        nodes = np.flatnonzero(free_b & (loops_of == index))
        if nodes.size:
            parts.append(nodes)
            loop_slices.append((index, start, start + nodes.size))
            start += nodes.size
    parts.append(np.flatnonzero(fixed))
    order = np.concatenate(parts)
    position = np.empty(n, np.intp)
    position[order] = np.arange(n)
    t = bt[order].copy()
    x = np.ascontiguousarray(xyz[order].T)
    for index, a, b in loop_slices:
        missing = ~np.isfinite(t[a:b])
        if missing.any():  # no parameter given: seed from a dense sample of the loop
            t[a:b][missing] = _loop_seeds(ps, curves[index], x[:, a:b][:, missing].T, 64)
        t[a:b] = curves[index].wrap(t[a:b])
    valence = np.bincount(edges.ravel(), minlength=n) if edges.size else np.zeros(n, int)
    return _Setup(
        ps=ps, curves=curves, order=order, n_int=interior_free.size, loop_slices=loop_slices,
        n_free=start, x=x, uv=uv[order].copy(), t=t,
        i=position[edges[:, 0]] if edges.size else np.zeros(0, np.intp),
        j=position[edges[:, 1]] if edges.size else np.zeros(0, np.intp),
        rod_length=rod_length,
        rest=_rest_lengths(xyz, edges.reshape(-1, 2), edge_roles.reshape(-1), roles,
                           rod_length, params),
        max_valence=int(valence.max()) if n else 0,
        **_face_corners(getattr(grid, "faces", ()), position, uv[order]),
    )


# prevent_folds checks the face corners every this many iterations (and at the end), and
# sends the nodes of flipped corners back to the state of the previous check.
_FOLD_CHECK_EVERY = 5
# corners turning less than this (sine of the turn) in the input grid are not guarded
_FOLD_MIN_SINE = 1e-6


def _face_corners(faces: Any, position: np.ndarray, uv: np.ndarray) -> dict[str, np.ndarray]:
    """The face corners guarded by ``RelaxParams.prevent_folds`` (permuted node positions).

    Every corner ``(prev, node, next)`` of every face, one corner per triangle (its turn is
    the triangle's orientation), kept when it turns the face's own way in the input uv (a
    reflex corner of a non-convex boundary face, or a straight one, is not guarded).
    """
    empty = {"corners": np.zeros((3, 0), np.intp), "corner_sign": np.zeros(0)}
    faces = [f for f in faces if len(f) >= 3]
    if not faces:
        return empty
    lengths = np.fromiter((len(f) for f in faces), np.intp, len(faces))
    flat = position[np.concatenate([np.asarray(f, np.intp) for f in faces])]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    face_of = np.repeat(np.arange(lengths.size), lengths)
    local = np.arange(flat.size) - starts[face_of]
    size = lengths[face_of]
    prev = flat[starts[face_of] + (local - 1) % size]
    nxt = flat[starts[face_of] + (local + 1) % size]
    a, b, c = uv[prev], uv[flat], uv[nxt]
    # the face's orientation: its shoelace area, summed over its corners
    shoelace = np.bincount(face_of, b[:, 0] * c[:, 1] - c[:, 0] * b[:, 1], minlength=lengths.size)
    orient = np.sign(shoelace)[face_of]
    turn = _corner_turn(a, b, c)
    # only corners that really turn: nodes in a row along a straight loop (turn ~ 0) may
    # slide past the line by round-off without folding anything
    scale = np.hypot(*(b - a).T) * np.hypot(*(c - b).T)
    keep = (turn * orient > _FOLD_MIN_SINE * scale) & ((size > 3) | (local == 0))
    return {"corners": np.stack([prev[keep], flat[keep], nxt[keep]]),
            "corner_sign": orient[keep]}


def _corner_turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed turn ``(b - a) x (c - b)`` of corners ``a -> b -> c`` (each ``(k, 2)``)."""
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0])


def _run(
    grid: Any, st: _Setup, params: RelaxParams, progress: Callable[[int, int], None] | None
) -> RelaxResult:
    n = st.x.shape[1]
    nf, ni = st.n_free, st.n_int
    total = params.iterations
    l_rest = st.rod_length  # l of eq (20) and the scale of the divergence tests
    slack = st.rest  # (m,) slack length of each spring (l, or the input length if asked)
    ks = spring_schedule(params, total + 1)
    dt, c, m = params.dt, params.damping, params.mass
    limit = stability_limit(params, st.max_valence)
    if dt >= limit:
        warnings.warn(
            f"relax: dt={dt:g} is not below the stability bound {limit:.3g} of the damped "
            f"update for this stiffness and damping (dt < 2c/k_max and dt < 2m/c); "
            "expect divergence",
            RuntimeWarning,
            stacklevel=3,
        )
    x = st.x
    vel = np.zeros((3, nf))
    tracker = _Tracker(st.ps, st.uv[:ni])
    t = st.t
    ei, ej = st.i, st.j

    hist = {
        key: np.full(total, np.nan)
        for key in ("delta", "max_force", "kinetic_energy", "max_step", "k_spring",
                    "surface_distance_max", "curve_distance_max", "guarded_nodes")
    }

    cap_surface, cap_curve = _pull_cap(params, params.e2), _pull_cap(params, params.e1)

    def forces(k_spring: float) -> tuple[np.ndarray, float, float, float, float]:
        """Resultant forces on the free nodes (3, nf), delta, max |F|, pull distances."""
        force = np.zeros((3, nf))
        if ei.size:
            d = np.take(x, ej, axis=1)
            d -= np.take(x, ei, axis=1)
            length = np.sqrt(np.einsum("ik,ik->k", d, d))
            dev = length - l_rest
            delta = float(np.sqrt(np.mean(dev * dev)))  # eq (20), always against l
            stretch = length - slack
            # eq (12): f = (l_d - l) k_spring, along the member (unit vector d / l_d)
            scale = np.divide(k_spring * stretch, length, out=np.zeros_like(length),
                              where=length > 0)
            d *= scale
            for axis in range(3):  # eq (13): sum over the springs at each particle
                force[axis] = (np.bincount(ei, d[axis], minlength=n)[:nf]
                               - np.bincount(ej, d[axis], minlength=n)[:nf])
        else:
            delta = 0.0
        surf_max = 0.0
        if ni:
            xi = x[:, :ni]
            foot, _ = tracker.step(xi)
            foot -= xi
            dist = np.sqrt(np.einsum("ik,ik->k", foot, foot))
            foot *= _pull_factor(params.k_surface, params.e2, dist, cap_surface)  # eq (15)
            force[:, :ni] += foot
            surf_max = float(dist.max())
        curve_max = 0.0
        for index, a, b in st.loop_slices:
            xb = x[:, a:b]
            foot, t[a:b] = _loop_track_step(st.ps, st.curves[index], xb, t[a:b])
            foot -= xb
            dist = np.sqrt(np.einsum("ik,ik->k", foot, foot))
            foot *= _pull_factor(params.k_curve, params.e1, dist, cap_curve)  # eq (14)
            force[:, a:b] += foot  # eq (16): curve pull for boundary particles
            curve_max = max(curve_max, float(dist.max()))
        fmax = float(np.sqrt(np.einsum("ik,ik->k", force, force).max())) if nf else 0.0
        return force, delta, fmax, surf_max, curve_max

    def snapshot() -> tuple[np.ndarray, ...]:
        return x[:, :nf].copy(), tracker.u.copy(), tracker.v.copy(), t.copy()

    corners, corner_sign = st.corners, st.corner_sign
    guard = params.prevent_folds and corners.shape[1] > 0
    check_every = _FOLD_CHECK_EVERY

    def current_uv() -> np.ndarray:
        """uv (n, 2) of every permuted node in the current state."""
        uv_now = st.uv.copy()  # fixed nodes keep theirs
        uv_now[:ni, 0], uv_now[:ni, 1] = tracker.u, tracker.v
        for index, a, b in st.loop_slices:
            uv_now[a:b] = st.curves[index].evaluate(t[a:b], order=0)[0].T
        return uv_now

    def flipped_corners(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        a, b, cc = corners
        ua, ub, uc = u[a], u[b], u[cc]
        va, vb, vc = v[a], v[b], v[cc]
        turn = (ub - ua) * (vc - vb) - (vb - va) * (uc - ub)
        return turn * corner_sign <= 0

    def undo_folds(uv_now: np.ndarray) -> int:
        """Send the nodes of flipped corners back to the checkpoint (prevent_folds)."""
        u, v = uv_now[:, 0].copy(), uv_now[:, 1].copy()
        reverted = np.zeros(n, bool)
        for _ in range(32):
            flipped = flipped_corners(u, v)
            if not flipped.any():
                break
            back = np.zeros(n, bool)
            back[corners[:, flipped].ravel()] = True
            back[nf:] = False
            if not (back & ~reverted).any():  # only reverted nodes left: undo the whole step
                back[:nf] = True
            idx = np.flatnonzero(back & ~reverted)
            x[:, idx] = chk["x"][:, idx]
            vel[:, idx] = 0.0
            inner = idx[idx < ni]
            tracker.u[inner], tracker.v[inner] = chk["u"][inner], chk["v"][inner]
            t[idx] = chk["t"][idx]
            u[idx], v[idx] = chk["uv"][idx, 0], chk["uv"][idx, 1]
            reverted |= back
            if back[:nf].all():
                break
        return int(np.count_nonzero(reverted))

    def checkpoint() -> dict[str, np.ndarray]:
        return {"x": x[:, :nf].copy(), "u": tracker.u.copy(), "v": tracker.v.copy(),
                "t": t.copy(), "uv": current_uv()}

    chk = checkpoint() if guard else {}
    stable = snapshot()
    stable_iteration = 0
    converged = diverged = False
    reason = ""
    done = 0
    last_fmax = math.nan
    for it in range(total + 1):
        k_now = float(ks[min(it, total)])
        force, delta, fmax, surf_max, curve_max = forces(k_now)
        if guard and it > 0 and (it % check_every == 0 or it == total):
            guarded = undo_folds(current_uv())
            if guarded:
                force, delta, fmax, surf_max, curve_max = forces(k_now)
            hist["guarded_nodes"][it - 1] = guarded
            chk = checkpoint()
        if it > 0:
            hist["delta"][it - 1] = delta
            hist["max_force"][it - 1] = fmax
            hist["surface_distance_max"][it - 1] = surf_max
            hist["curve_distance_max"][it - 1] = curve_max
        if not (math.isfinite(fmax) and math.isfinite(delta)):
            diverged, reason = True, "non-finite forces"
        elif max(surf_max, curve_max) > l_rest:
            diverged, reason = True, "a node left the surface by more than one rod length"
        if diverged:
            break
        last_fmax = fmax
        if it >= 2 * params.initial_iterations and fmax <= params.tolerance * max(
            params.k_spring, 1e-300
        ) * l_rest:
            converged = True
            break
        if it == total:
            break
        # eqs (17)-(19): a = (F - c v) / m; v' = v + a dt; d' = d + (v' + v) dt / 2
        acc = force
        acc -= c * vel
        acc /= m  # eq (17)
        new_vel = vel + acc * dt  # eq (18)
        move = new_vel + vel
        move *= 0.5 * dt
        x[:, :nf] += move  # eq (19)
        vel = new_vel
        step = float(np.sqrt(np.einsum("ik,ik->k", move, move).max())) if nf else 0.0
        kinetic = 0.5 * m * float(np.einsum("ik,ik->", vel, vel))
        hist["kinetic_energy"][it] = kinetic
        hist["max_step"][it] = step
        hist["k_spring"][it] = k_now
        done = it + 1
        if not math.isfinite(kinetic) or not math.isfinite(step):
            diverged, reason = True, "non-finite velocities"
            break
        if step > l_rest:
            diverged, reason = True, "a node moved more than one rod length in one step"
            break
        if done % 25 == 0 and step < 0.1 * l_rest:
            stable = snapshot()
            stable_iteration = done
        if progress is not None:
            progress(done, total)

    if guard and not diverged:  # the final state is checked too (e.g. after convergence)
        undo_folds(current_uv())
    if diverged:
        x[:, :nf], tracker.u, tracker.v, t[:] = stable
        d_surface, d_curve = pull_stable_distance(params)
        message = (
            f"diverged at iteration {done} ({reason}); returned the last stable state "
            f"(iteration {stable_iteration}); the damped update is stable for dt < {limit:.3g} "
            f"for these springs, and the pulls only for nodes within {d_surface:.3g} m of the "
            f"surface and {d_curve:.3g} m of the boundary curves: reduce dt or the "
            "stiffnesses, or raise damping"
        )
        hist = {key: val[:done] for key, val in hist.items()}
    elif converged:
        message = (f"converged after {done} iterations: largest residual force "
                   f"{last_fmax:.3g} <= tolerance")
        hist = {key: val[:done] for key, val in hist.items()}
    else:
        message = (f"stopped at the iteration limit ({done}); largest residual force "
                   f"{last_fmax:.3g} above the tolerance")

    xyz_p, uv_p, t_p = _finish(st, x, tracker, t, params.project)
    xyz = np.empty_like(xyz_p)
    uv = np.empty_like(uv_p)
    bt = np.empty_like(t_p)
    xyz[st.order] = xyz_p
    uv[st.order] = uv_p
    bt[st.order] = t_p
    relaxed = grid.with_positions(xyz, uv, boundary_t=bt)
    return RelaxResult(
        grid=relaxed, history=hist, iterations=done, converged=converged,
        diverged=diverged, message=message, params=params,
    )


def _finish(
    st: _Setup, x: np.ndarray, tracker: _Tracker, t: np.ndarray, project: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Permuted (xyz (n, 3), uv (n, 2), boundary_t (n,)) of the final state."""
    xyz = np.ascontiguousarray(x.T).copy()
    uv = st.uv.copy()
    ni = st.n_int
    if ni:
        uv_int = np.stack([tracker.u, tracker.v], axis=1)
        if project:
            uv_int = _newton_surface(st.ps, x[:, :ni], uv_int)
            xyz[:ni] = st.ps.evaluate(uv_int, order=1)["S"].T
        uv[:ni] = uv_int
    for index, a, b in st.loop_slices:
        pc = st.curves[index]
        if project:
            t[a:b] = _newton_loop(st.ps, pc, x[:, a:b], t[a:b])
        c = pc.evaluate(t[a:b], order=0)[0]
        uv[a:b] = c.T
        if project:
            xyz[a:b] = st.ps.evaluate(np.ascontiguousarray(c.T), order=1)["S"].T
    return xyz, uv, t.copy()
