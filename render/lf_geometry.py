"""The scene's geometry as the light-field frame needs it, on the CPU: the objects' convex
bounds and their shadow-volume meshes, which (light, occluder) pairs cast, where a volume may
end, and which objects cannot shadow themselves. Plain NumPy, no GL."""

from __future__ import annotations

import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.core.geometry import trs_matrices
from lightslab.core.hull import dop_extents, dop_polytope
from lightslab.core.slab import unpadded_half

CAP_MARGIN = 0.005
"""How far beyond the objects' boxes (a fraction of the scene box's diagonal) a shadow volume
is still kept whole (``far_caps``)."""


CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
"""The 8 corners of the unit cube [-1, 1]^3, x-major."""


def volume_mesh(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """A convex polytope for GPU shadow volumes: (N, 6) float32 rows of corner and face normal.

    Its triangles (counter-clockwise seen from outside), then for each edge a degenerate quad
    joining the two triangles' copies of it. When one of the two is pushed away from the light
    the quad becomes a side of the volume; the quad (q_A, p_A, p_B, q_B) of an edge that
    triangle A runs p -> q is outward in either case, so the volume is a closed mesh with
    consistent winding whichever triangles are pushed.
    """
    c = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles)
    normals = np.cross(c[tri[:, 1]] - c[tri[:, 0]], c[tri[:, 2]] - c[tri[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    rows = [(c[i], normals[f]) for f, t in enumerate(tri) for i in t]
    directed = {(int(t[i]), int(t[(i + 1) % 3])): f for f, t in enumerate(tri) for i in range(3)}
    for (p, q), fa in directed.items():
        fb = directed[(q, p)]
        na, nb = normals[fa], normals[fb]
        if fa < fb and np.dot(na, nb) < 1.0 - 1e-9:  # coplanar neighbours are pushed together
            rows += [(c[q], na), (c[p], na), (c[p], nb), (c[q], na), (c[p], nb), (c[q], nb)]
    return np.array([np.concatenate(r) for r in rows], dtype=np.float32)


def indexed(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A mesh's distinct rows (corner and face normal, in first-seen order) and each vertex's
    index among them. A volume mesh's edge quads repeat its triangles' rows (708 vertices,
    227 distinct, for the demo's bunny): drawn indexed, llvmpipe shades each distinct vertex
    once per draw, on its one vertex thread."""
    distinct, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return distinct[order], rank[inverse.reshape(-1)].astype(np.int32)


def hull_polytope(f: ObjectFields) -> tuple[np.ndarray, np.ndarray]:
    """An object's convex bound (object space; vertices, triangles): its k-DOP from the bundle,
    else the mesh bounds inside the padded box; a hair inside (1e-4 of the diagonal), so that
    the occluder's own surface on its bound (a floor's top, a box's faces) lies in front of
    its shadow volume and is culled by the depth test (its fragments would all be discarded)."""
    extents = f.hull
    if extents is None:
        half = unpadded_half(f.box_half)
        extents = dop_extents(np.asarray(f.box_center) + CORNERS * half)
    return dop_polytope(extents, shrink=1e-4)


BOX_TRIANGLES = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
    dtype=np.int64,
)  # fmt: skip
"""The 12 triangles of ``CORNERS`` (x-major), counter-clockwise seen from outside."""


def box_polytope(f: ObjectFields) -> tuple[np.ndarray, np.ndarray]:
    """An object's bounding box as a polytope (object space; 8 vertices, 12 triangles): the
    axis extents of its k-DOP (the mesh bounds), else of the padded box, a hair inside as
    ``hull_polytope``. A looser bound than the k-DOP with a tenth of its vertices: the shadow
    volumes of many small occluders (``LightFieldOptions.volumes``)."""
    if f.hull is not None:
        e = np.asarray(f.hull, dtype=np.float64)[:3]
    else:
        half = unpadded_half(f.box_half)
        c = np.asarray(f.box_center, dtype=np.float64)
        e = np.stack([c - half, c + half], axis=1)
    diag = float(np.linalg.norm(e[:, 1] - e[:, 0]))
    lo, hi = e[:, 0] + 1e-4 * diag, e[:, 1] - 1e-4 * diag
    mid = 0.5 * (e[:, 0] + e[:, 1])
    thin = 1e-6 * max(diag, 1e-30)
    narrow = hi - lo < thin
    lo, hi = np.where(narrow, mid - 0.5 * thin, lo), np.where(narrow, mid + 0.5 * thin, hi)
    corners = np.where(CORNERS > 0, hi, lo)
    return corners, BOX_TRIANGLES.copy()


def _last_max(x: np.ndarray) -> np.ndarray:
    """``x.max(axis=-1)`` as elementwise maxima over the (short) last axis, which NumPy
    reduces row by row, an order of magnitude slower on thousands of rows."""
    out = x[..., 0]
    for i in range(1, x.shape[-1]):
        out = np.maximum(out, x[..., i])
    return out


def _last_min(x: np.ndarray) -> np.ndarray:
    """``x.min(axis=-1)``, as ``_last_max``."""
    return -_last_max(-x)


def in_object_spaces(point, inverse: list, paired: bool = False) -> np.ndarray:
    """(n, 3) world point in each object's space (world -> object matrices); (L, n, 3) for
    (L, 3) points; (n, 3) for (n, 3) points when ``paired``, point i in object i's space."""
    m = np.asarray(inverse, dtype=np.float64)  # (n, 4, 4)
    p = np.asarray(point, dtype=np.float64)
    if p.ndim == 1:  # (one matrix-vector product over all rows: the stacked product is slow)
        return (m[:, :3, :].reshape(-1, 4) @ np.append(p, 1.0)).reshape(-1, 3)
    if paired:
        return np.einsum("nij,nj->ni", m[:, :3, :3], p) + m[:, :3, 3]
    return np.tensordot(p, m[:, :3, :3], axes=([1], [2])) + m[:, :3, 3]  # one product for all


def distances(points, centres) -> np.ndarray:
    """(L, n) distance from each of (L, 3) ``points`` to each of (n, 3) ``centres``: the
    values of ``np.linalg.norm`` of their differences (the same sum order), without its
    (L, n, 3) temporaries."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3).T
    out = c[0][None, :] - p[:, 0:1]
    out *= out
    for a in (1, 2):
        d = c[a][None, :] - p[:, a : a + 1]
        d *= d
        out += d
    return np.sqrt(out, out=out)


def segment_meets_boxes(a, b, inverse: list, centres: list, halves: list, paired: bool = False) -> np.ndarray:
    """For each object box (world -> object matrix, padded box centre and half extents),
    whether the world segment a -> b meets the box grown by 0.1 % (either end inside counts);
    (L, n) for L ends b at once; (n,) for n ends b, end i with box i, when ``paired``.

    With a = the camera and b = a light: the camera lies in that occluder's shadow volume,
    whose front faces are then behind it, so the pair is drawn full-screen instead.
    """
    if len(inverse) == 0:
        return np.zeros(0 if paired else np.shape(b)[:-1] + (0,), dtype=bool)
    pa, pb = in_object_spaces(a, inverse), in_object_spaces(b, inverse, paired)
    return object_segments_meet_boxes(pa, pb, centres, halves)


def object_segments_meet_boxes(pa: np.ndarray, pb: np.ndarray, centres, halves) -> np.ndarray:
    """``segment_meets_boxes`` with the segments' ends given in each box's object space:
    (..., 3) ends against (..., 3) padded box centres and half extents."""
    c = np.asarray(centres, dtype=np.float64)
    h = np.asarray(halves, dtype=np.float64) * 1.001 + 1e-9 * np.abs(c).max(initial=1.0)
    d = pb - pa
    d = np.where(d == 0.0, 1e-300, d)  # a segment parallel to a face: slab bounds at +-inf
    with np.errstate(over="ignore"):
        t0 = (c - h - pa) / d
        t1 = (c + h - pa) / d
    lo = _last_max(np.minimum(t0, t1))
    hi = _last_min(np.maximum(t0, t1))
    return (lo <= hi) & (hi >= 0.0) & (lo <= 1.0)


def near_light(
    light, inverse: list, centres: list, halves: list, n_st: list, bias_scale: float, paired: bool = False
) -> np.ndarray:
    """For each object box, whether the occlusion lookup from P's end (lf_occlude.frag) could
    be taken for this light: False only when it provably cannot, so those pairs are drawn
    without it (their kind 0, ``lf_occlusion.list_pairs``) and render the same. (L, n) for L
    lights at once; (n,) for n lights, light i with box i, when ``paired``.

    The lookup is taken when the nearest surface the light ray's samples see lies before the
    light or within ``bias`` of it, in the slab slab_of picks for the ray: the slab along the
    ray's dominant object axis a. Every sample's depth lies in the padded box (A >= -h_a), and
    a light outside the box along a by o_a sits at A = -(o_a + h_a), so the lookup cannot be
    taken in that slab when o_a exceeds the largest bias (bias_scale x the largest texel,
    2 (max(h_b, h_e) + h_a) / N_st). Otherwise no ray from the light into the box may be
    dominated by a: the box's farthest reach along a, |q_a| + h_a, must fall short of how far
    outside it the light lies along another axis.
    """
    if len(inverse) == 0:
        return np.zeros(0, dtype=bool)
    q = np.abs(in_object_spaces(light, inverse, paired) - np.asarray(centres))
    h = np.asarray(halves, dtype=np.float64)
    outside = np.maximum(q - h, 0.0)
    reach = q + h
    near = np.zeros(q.shape[:-1], dtype=bool)
    scale = 1e-9 * (_last_max(q) + _last_max(h))
    for a in range(3):
        b, e = (a + 1) % 3, (a + 2) % 3
        bias = max(bias_scale, 0.0) * 2.0 * (np.maximum(h[:, b], h[:, e]) + h[:, a]) / np.asarray(n_st)
        clear = outside[..., a] > bias * 1.01 + scale
        dominated = reach[..., a] >= np.maximum(outside[..., b], outside[..., e])
        near |= ~clear & dominated
    return near


def occluder_mask(lights: list, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(L, n): objects that may shadow something for each light (world bounding spheres):
    culls those out of range or outside the cone, all pairs at once."""
    n_l = len(lights)
    may = np.ones((n_l, len(centres)), dtype=bool)
    rng = np.array([lt.range for lt in lights], dtype=np.float64).reshape(n_l, 1)
    spot = np.array([lt.type == "spot" for lt in lights], dtype=bool)
    culls = np.flatnonzero((rng[:, 0] > 0) | spot)
    if not len(culls):  # point lights of unlimited range: every pair may cast
        return may
    if len(culls) < n_l:  # the pairs of the others may all cast
        sub = occluder_mask([lights[i] for i in culls], centres, radii)
        may[culls] = sub
        return may
    pos = np.array([lt.position for lt in lights], dtype=np.float64).reshape(n_l, 3)
    dist = distances(pos, centres)
    may &= ~((rng > 0) & (dist - radii > rng))
    if spot.any():
        v = np.asarray(centres, dtype=np.float64).reshape(1, -1, 3) - pos[:, None, :]  # (L, n, 3)
        d = np.array([lt.direction for lt in lights], dtype=np.float64).reshape(n_l, 3)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
        outer = np.radians([lt.outer_cone_deg for lt in lights]).reshape(n_l, 1)
        outside = dist > radii
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = np.clip(np.einsum("lnk,lk->ln", v, d) / dist, -1, 1)
            ang = np.arccos(cos) - np.arcsin(np.minimum(radii / dist, 1.0))
        may &= ~(spot[:, None] & outside & (ang > outer))
    return may


NO_SELF_SHADOW = {"box", "sphere", "capsule", "cylinder"}
"""Closed convex primitives: seen from outside, every visible point faces outward, and the
segment from a point that faces the light to the light leaves the solid at once."""


def primitive_codes(objects) -> np.ndarray:
    """(n,) int8 per object: 2 a plane, 1 a closed convex primitive (``NO_SELF_SHADOW``), 0
    anything else."""
    kind = {"plane": 2, **dict.fromkeys(NO_SELF_SHADOW, 1)}
    return np.fromiter(
        (0 if ob.primitive is None else kind.get(ob.primitive.type, 0) for ob in objects),
        dtype=np.int8,
        count=len(objects),
    )


def no_self_shadow(objects, camera, inverse: list, centres: list, halves: list,
                   codes: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """For each object, whether it provably casts no shadow on what the camera sees of it: a
    plane, or a closed convex primitive with the camera outside its padded box (from inside,
    two-sided shading lights the inner faces, which the solid does shadow). ``codes``: the
    objects' ``primitive_codes``, when they are kept."""
    if not objects:
        return np.zeros(0, dtype=bool)
    code = primitive_codes(objects) if codes is None else codes
    out = code == 2
    convex = np.flatnonzero(code == 1)  # (the camera's place matters to these alone)
    if len(convex):
        eye = in_object_spaces(camera, np.asarray(inverse)[convex])
        out[convex] = np.any(
            np.abs(eye - np.asarray(centres)[convex]) > np.asarray(halves)[convex] * 1.001, axis=1
        )
    return out


def scene_box(centres_w: np.ndarray, halves_w: np.ndarray) -> np.ndarray:
    """(2, 3) the box every receiver lies in (``far_caps``): the world boxes around the
    objects' boxes, grown by ``CAP_MARGIN`` of its diagonal."""
    lo = (centres_w - halves_w).min(axis=0)
    hi = (centres_w + halves_w).max(axis=0)
    grow = CAP_MARGIN * float(np.linalg.norm(hi - lo)) + 1e-9 * float(np.abs(np.concatenate([lo, hi])).max())
    return np.stack([lo - grow, hi + grow])


def far_caps(lights: np.ndarray, centres_w: np.ndarray, halves_w: np.ndarray,
             pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:  # fmt: skip
    """(n_lights, n_objects, 4) far-cap plane (n, d) of each (light, occluder) shadow volume,
    world space; n = 0 where the volume has to reach infinity. ``pairs``: (lights, occluders)
    index arrays of the pairs to find them for instead, (n_pairs, 4).

    Every receiver lies in the scene box (the world boxes around the objects' boxes, grown by
    ``CAP_MARGIN`` of its diagonal), so a volume may end at a plane that has the whole box on
    the light's side: lf_occlude.vert moves the vertices of faces turned from the light along
    their rays from the light onto that plane instead of to infinity. Inside the box the
    volume is the same, so is every receiver's test; outside it the volume covered screen
    area that only receivers beyond the box could use (demo: 809 k -> 601 k front-face
    fragments, the floor's thickness and what lies under it). The plane is one of the box's
    faces: the light strictly on its inner side and every corner of the occluder's world box
    moving towards it along its ray from the light (then each vertex meets it beyond itself);
    of those, the one reached soonest.
    """
    n_l, n = len(lights), len(centres_w)
    if pairs is None:
        li, oj = (a.reshape(-1) for a in np.meshgrid(np.arange(n_l), np.arange(n), indexing="ij"))
        return far_caps(lights, centres_w, halves_w, (li, oj)).reshape(n_l, n, 4)
    li, oj = (np.asarray(a, dtype=np.int64) for a in pairs)
    caps = np.zeros((len(li), 4), dtype=np.float32)
    if len(li) == 0:
        return caps
    lo, hi = scene_box(centres_w, halves_w)
    normals = np.concatenate([np.eye(3), -np.eye(3)])  # (6, 3) outward normals of the box faces
    dist = np.concatenate([hi, -lo])  # n . x <= d inside the box
    light = np.take(np.asarray(lights, dtype=np.float64).reshape(n_l, 3), li, axis=0)  # (P, 3)
    # Along face normal +-e_a every corner of the occluder's world box runs towards the face
    # when its nearest corner does: the least n . (corner - L) over the corners, and the
    # farthest corner bounds every ray's length. The faces one at a time, over all pairs.
    c, h = np.take(centres_w, oj, axis=0), np.take(halves_w, oj, axis=0)  # (np.take: fast gathers)
    rel_lo = c - h - light  # (P, 3)
    rel_hi = c + h - light
    far = np.maximum(np.abs(rel_lo), np.abs(rel_hi))
    length = np.sqrt(far[:, 0] ** 2 + far[:, 1] ** 2 + far[:, 2] ** 2)
    best, soonest = np.zeros(len(li), dtype=np.int64), np.full(len(li), np.inf)
    for f in range(6):
        a, sign = f % 3, 1.0 if f < 3 else -1.0
        ahead = dist[f] - sign * light[:, a]  # n . L before the face
        toward = rel_lo[:, a] if f < 3 else -rel_hi[:, a]  # least n . ray
        ok = (ahead > 0.0) & (toward > 1e-6 * length)
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = np.where(ok, ahead / np.where(ok, toward, 1.0), np.inf)
        best = np.where(reach < soonest, f, best)
        soonest = np.minimum(soonest, reach)
    caps[:, :3] = np.take(normals, best, axis=0)
    caps[:, 3] = np.take(dist, best)
    caps[~np.isfinite(soonest)] = 0.0
    return caps


RESTS_ON = 0.02
"""A mesh's bounds dipping into a plane by less than this share of their half extent rest on
it (an object standing on a floor: its part below lies inside the floor's solid)."""
WIDE_OBJECTS = 8
"""The widest objects tested for casting nothing onto the others (``casts_nothing``)."""


def casts_nothing(
    lights: np.ndarray, centres: np.ndarray, halves: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """(L, n): objects that cannot shadow another object for a light: one of the faces of the
    world box around the object's mesh bounds (``centres``, ``halves``) has the light and
    every other object's box on its outer side (a floor under lights and objects above it),
    so no segment from another object to the light enters it. Asked of the ``WIDE_OBJECTS``
    widest objects; a box dipping into the face by less than ``RESTS_ON`` of its own half
    extent counts as resting on it."""
    lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    n = len(centres)
    out = np.zeros((len(lights), n), dtype=bool)
    if n < 2:
        return out
    rests = -RESTS_ON * halves
    wide = np.argsort(-np.asarray(radii), kind="stable")[:WIDE_OBJECTS]
    slack = 1e-9 * (float(np.abs(centres).max()) + float(halves.max()) + 1.0)
    for s in (1.0, -1.0):
        planes = centres[wide] + s * halves[wide]  # (W, 3) their faces, outward along s
        # Each other box lies beyond a face when its nearest side, (1 - RESTS_ON) of its half
        # extent in from its centre, does. The nearest sides' extreme over the others decides
        # at once where it clears the face by more than rounding; the test of every box
        # decides the rest.
        side = s * centres - (1.0 - RESTS_ON) * halves  # (n, 3)
        two = np.partition(side, 1, axis=0)[:2]  # the two least per axis
        # (W, 3) the least over the others: the second least where a wide object is the least
        least = np.where(np.argmin(side, axis=0)[None] == wide[:, None], two[1], two[0])
        margin = least - s * planes
        for k, a in zip(*np.nonzero(np.abs(margin) <= slack), strict=True):  # near the face: exactly
            others = np.arange(n) != wide[k]
            near = s * (centres[others, a] - planes[k, a]) - halves[others, a] >= rests[others, a]
            margin[k, a] = 1.0 if near.all() else -1.0
        for k, a in zip(*np.nonzero(margin > 0.0), strict=True):
            out[:, wide[k]] |= s * (lights[:, a] - planes[k, a]) > 0.0
    return out


def mesh_halves_w(model: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(n, 3) half extents of the world boxes around the objects' mesh bounds (their padded
    boxes' ``halves`` unpadded), under the (n, 4, 4) object -> world ``model`` matrices."""
    return np.einsum("nij,nj->ni", np.abs(model[:, :3, :3]), unpadded_half(halves))


def model_matrices(objects) -> np.ndarray:
    """(n, 4, 4) object -> world matrices of the scene's objects."""
    return trs_matrices(
        [o.translation for o in objects], [o.rotation for o in objects], [o.scale for o in objects]
    )
