"""A tight convex bound of each object's mesh: its 26-sided discrete-orientation polytope.

The shadow volumes of the light-field renderer (render/lightfield.py, pass 2) are extruded from
a convex bound of the occluder: whatever can shadow lies inside it. The box around the mesh is
loose for round shapes (a ball's box holds 1.9 times the ball); the k-DOP, the intersection of
the mesh's extents along 13 directions (the 3 axes, the 6 face diagonals and the 4 body
diagonals of a cube), holds about 1.1 times a ball, and it is the box itself for a box. Its
extents are found once at bake time (13 dot products per vertex) and travel in the bundle.
"""

from __future__ import annotations

import numpy as np

from lightslab.core.errors import MeshError

__all__ = ["DOP_DIRECTIONS", "dop_extents", "dop_polytope"]

_S2, _S3 = 1.0 / np.sqrt(2.0), 1.0 / np.sqrt(3.0)
DOP_DIRECTIONS = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    + [[_S2, _S2, 0], [_S2, -_S2, 0], [_S2, 0, _S2], [_S2, 0, -_S2], [0, _S2, _S2], [0, _S2, -_S2]]
    + [[_S3, _S3, _S3], [_S3, _S3, -_S3], [_S3, -_S3, _S3], [_S3, -_S3, -_S3]],
    dtype=np.float64,
)
"""(13, 3) unit directions; the first three are the axes (extents 0..2 are the mesh bounds)."""


def dop_extents(points: np.ndarray) -> np.ndarray:
    """(13, 2) float64: (min, max) of the points along each of DOP_DIRECTIONS."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(p) or not np.all(np.isfinite(p)):
        raise MeshError(f"k-DOP of {len(p)} points: expected finite points, at least one")
    d = p @ DOP_DIRECTIONS.T
    return np.stack([d.min(axis=0), d.max(axis=0)], axis=1)


def dop_polytope(extents: np.ndarray, shrink: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The polytope of k-DOP extents as (vertices (V, 3), triangles (T, 3)), counter-clockwise
    seen from outside.

    ``shrink``: every face moves inward by that fraction of the bounds' diagonal (a slab too
    thin for it keeps a thickness of 1e-6 of the diagonal, so a flat mesh gives a thin
    polytope, never an empty one).
    """
    # scipy loads only when a hull is fitted
    from scipy.optimize import linprog

    # scipy loads only when a hull is fitted
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    e = np.asarray(extents, dtype=np.float64).reshape(len(DOP_DIRECTIONS), 2)
    if not np.all(np.isfinite(e)) or np.any(e[:, 1] < e[:, 0]):
        raise MeshError(f"k-DOP extents {e.tolist()}: expected finite (min, max) pairs")
    diag = float(np.linalg.norm(e[:3, 1] - e[:3, 0]))
    scale = max(diag, float(np.abs(e).max()), 1e-30)
    thin = 1e-6 * scale
    lo, hi = e[:, 0] + shrink * diag, e[:, 1] - shrink * diag
    mid = 0.5 * (e[:, 0] + e[:, 1])
    narrow = hi - lo < thin
    lo = np.where(narrow, mid - 0.5 * thin, lo)
    hi = np.where(narrow, mid + 0.5 * thin, hi)
    # halfspaces A x + b <= 0: d.x - hi <= 0 and -d.x + lo <= 0
    a = np.concatenate([DOP_DIRECTIONS, -DOP_DIRECTIONS])
    b = np.concatenate([-hi, lo])
    # Chebyshev centre: the point deepest inside, as the interior point qhull needs
    norms = np.linalg.norm(a, axis=1, keepdims=True)
    lp = linprog(
        c=[0.0, 0.0, 0.0, -1.0],
        A_ub=np.hstack([a, norms]),
        b_ub=-b,
        bounds=[(None, None)] * 3 + [(0.0, None)],
        method="highs",
    )
    if not lp.success or lp.x[3] <= 0.0:
        raise MeshError(f"k-DOP extents {e.tolist()}: the polytope is empty ({lp.message})")
    hs = HalfspaceIntersection(np.hstack([a, b[:, None]]), lp.x[:3])
    pts = hs.intersections
    # several planes through one corner give the corner several times
    _, first = np.unique(np.round(pts / (1e-9 * scale)), axis=0, return_index=True)
    pts = pts[np.sort(first)]
    hull = ConvexHull(pts)
    tri = hull.simplices.copy()
    v = pts[tri]
    outward = np.einsum("ij,ij->i", np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), hull.equations[:, :3])
    tri[outward < 0] = tri[outward < 0][:, [0, 2, 1]]
    used, tri = np.unique(tri, return_inverse=True)
    return pts[used], tri.reshape(-1, 3)
