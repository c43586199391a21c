"""Shadow volumes of object boxes: where one object can shadow others from one light.

The light-field renderer looks shadows between objects up in the occluder's depth field
(ALGORITHM.md §5 step 6). Doing that for every pixel and every object costs a loop over all
objects per pixel (and on a SIMD rasteriser such as llvmpipe a masked loop costs its whole
body). Instead, each (light, occluder) pair rasterises the convex hull of the occluder's box
and of the box pushed away from the light to the edge of the scene: only pixels inside that
hull's projection can hold a receiver the occluder shadows. The same hull culls pairs on the
CPU: a pair whose volume reaches no other object's box needs no pass at all.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError


def shadow_volume(
    box_corners: np.ndarray,
    light: np.ndarray,
    reach: float,
    camera: np.ndarray,
    view: np.ndarray,
    near: float,
    receivers: list[np.ndarray],
) -> tuple[np.ndarray | None, list[bool]]:
    """(outward-facing triangles (T*3, 3) of the shadow volume, which receiver boxes it reaches).

    The triangles are None when the volume must cover the whole viewport: the light inside
    the box, the camera inside the volume, or the volume crossing the near plane (its front
    faces could be clipped away). A receiver box (its 8 world corners) is reached unless all
    its corners lie outside one face plane of the volume (a separating plane).
    """
    everything = [True] * len(receivers)
    rel = box_corners - light
    dist = np.linalg.norm(rel, axis=1)
    if np.any(dist < 1e-12) or _inside_box(light, box_corners):
        return None, everything
    u = rel / dist[:, None]
    axis = u.mean(axis=0)
    axis /= max(float(np.linalg.norm(axis)), 1e-30)
    cos_min = float(np.min(u @ axis))
    if cos_min < 0.1:  # a box that fills most of the light's view: cover the whole viewport
        return None, everything
    # The far cap is flat: put its corners at reach / cos so the whole cap lies beyond reach.
    far = light + u * (max(reach, float(dist.max()) * 1.01) / cos_min)
    pts = np.concatenate([box_corners, far])
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return None, everything
    eq = hull.equations
    tol = 1e-9 * max(1.0, float(np.abs(pts).max()))
    reached = [not bool(np.any(np.all(eq[:, :3] @ c.T + eq[:, 3:4] > tol, axis=1))) for c in receivers]
    if np.all(eq[:, :3] @ camera + eq[:, 3] <= tol):
        return None, reached
    z_view = pts @ view[2, :3] + view[2, 3]
    if np.any(z_view > -near):
        return None, reached
    tris = pts[hull.simplices]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    flip = np.einsum("ij,ij->i", normal, eq[:, :3]) < 0
    tris[flip] = tris[flip][:, ::-1]
    return tris.reshape(-1, 3), reached


def _inside_box(p: np.ndarray, corners: np.ndarray) -> bool:
    """Whether p lies in the (possibly rotated) box given by its 8 corners (x-major order)."""
    o = corners[0]
    axes = np.stack([corners[4] - o, corners[2] - o, corners[1] - o])  # x, y, z edges
    if abs(np.linalg.det(axes)) <= 0:
        return False
    q = np.linalg.solve(axes.T, p - o)
    return bool(np.all(q >= 0) and np.all(q <= 1))
