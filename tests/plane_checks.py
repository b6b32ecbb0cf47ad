"""Independent plane-geometry checks shared by the guide and generation tests."""

from __future__ import annotations

import numpy as np


def polyline_distance(points: np.ndarray, line: np.ndarray, k: int = 8) -> np.ndarray:
    """Distance from each point to a dense polyline: exact over the segments at the ``k``
    vertices nearest to the point (the nearest segment is among them for dense samples)."""
    from scipy.spatial import cKDTree

    _, near = cKDTree(line).query(points, k=k)
    seg = np.concatenate([near, near - 1], axis=1).clip(0, line.shape[0] - 2)   # (n, 2k)
    a, b = line[seg], line[seg + 1]
    ab = b - a
    t = np.clip(np.einsum("nkd,nkd->nk", points[:, None] - a, ab)
                / np.maximum(np.einsum("nkd,nkd->nk", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - points[:, None], axis=2).min(axis=1)
