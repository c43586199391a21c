"""Slab math in NumPy: the mirror of ``shaders/slab.glsl`` (docs/METHOD.md §3).

``shaders/slab.glsl`` is the source of truth: the bake and the render shaders include it.
This mirror exists so that tests can check the shader (``tests/core/test_slab.py`` compares both at
1e-5 of the window) and so that the bake can set up windows and samples on the CPU. Keep the
two in step: same names, same formulas, same tie rules.

Parameterization (the lead's decision, recorded here because the design notes are not shipped)
-----------------------------------------------------------------------------------------------
Per object, in object space.

* Box: the mesh bounds grown on every side by 1% of the bounds diagonal, so that a flat mesh
  (a plane) still gets a thickness of 2% of its diagonal on its flat axis. Centre ``c``, half
  extents ``h``.
* Slab k in 0..5 = ``SLAB_NAMES`` ("+x", "-x", "+y", "-y", "+z", "-z"): axis a = k // 2, sign
  σ = +1 for even k, -1 for odd k. A ray (o, d) belongs to the slab of the dominant axis and
  sign of d: a = argmax |d_i| (ties broken x < y < z), σ = sign(d_a). Both transverse slopes are
  then at most 1 in magnitude.
* Local slab frame: transverse axes (b, e) = (y, z) for a = x, (z, x) for a = y, (x, y) for
  a = z. Local coordinates of a point p: A = σ (p_a - c_a) (grows along the direction of
  travel), B = p_b - c_b, E = p_e - c_e. A local direction is (σ d_a, d_b, d_e).
* Two planes, the camera plane at infinity: (u, v) = (d_b / |d_a|, d_e / |d_a|) are slopes in
  [-1, 1]², sampled with endpoints included, u_i = -1 + 2 i / (N_uv - 1). (s, t) = (B, E) where
  the ray crosses the focal plane A = 0 (through the box centre): s = B_o - u A_o,
  t = E_o - v A_o. The ray is p(A) = (A, s + u A, t + v A) in local (A, B, E).
* Windows: each camera-plane sample (u, v) has its own tight window s ∈ [-W_b, W_b] with
  W_b = h_b + |u| h_a, t ∈ [-W_e, W_e] with W_e = h_e + |v| h_a: the box's shadow on the focal
  plane along that direction, so every ray of that slope that meets the box crosses the focal
  plane inside (docs/METHOD.md §8 "tight windows"; the widest, at |u| = |v| = 1, is the face grown
  by the box half length). Sampled at N_st texel centres s_j = -W_b + (j + 0.5) 2 W_b / N_st.
* Continuous indices (what the renderer's lookups use): fractional uv index
  (u + 1) / 2 (N_uv - 1) (0 and N_uv - 1 are the end samples); fractional st texel coordinate
  (s + W) / (2 W) N_st - 0.5 (integer values are texel centres, as in texelFetch).
* Depth field: zn = A_hit / h_a ∈ [-1, 1]; no hit is zn = +1 (the exit face: never occludes).
* Diffuse field: headlight along -d: D = max(0, n · (-d̂)) with n turned toward the viewer.
* Normal field: object-space unit normal turned toward the viewer, octahedral-encoded.

Stored layout per slab (``bake.fields.SlabFields``): index order [iu, iv, js, jt], shape
(N_uv, N_uv, N_st, N_st, 4); ``ambient`` uint16 unorm (sRGB albedo, coverage; uint8 in bundles
from before), ``geometry`` uint16 unorm (depth (zn+1)/2, oct x (o+1)/2, oct y, D): 16 bytes
per ray.

Every function here is vectorised: slab indices, points and directions broadcast (points and
directions have the 3 components in the last axis).
"""

from __future__ import annotations

import numpy as np

from lightslab.core.errors import MeshError

__all__ = [
    "BOX_PAD",
    "box_interval",
    "slab_depth_half",
    "slab_frame_codes",
    "SLAB_AXES",
    "slab_object_point",
    "slab_local_dir",
    "slab_object_dir",
    "oct_decode",
    "oct_encode",
    "padded_box",
    "unpadded_half",
    "ray_to_uvst",
    "slab_axis",
    "slab_of",
    "slab_point",
    "slab_sign",
    "slab_windows",
    "st_samples",
    "st_texel",
    "st_value",
    "texel_footprint",
    "slab_local",
    "uv_index",
    "uv_samples",
    "uv_value",
    "uvst_to_ray",
    "windows",
    "zn_to_unorm16",
    "unorm16_to_zn",
]

BOX_PAD = 0.01
"""Padding of the box on every side, as a fraction of the bounds diagonal."""

SLAB_AXES = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])
"""Row a: object axes (a, b, e) of the local frame (A, B, E) of slabs along axis a."""


def box_interval(lo: np.ndarray, hi: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(..., 2) parametric [t0, t1] of the points o + t d inside the box [lo, hi] (t0 >= t1:
    none), as slab.glsl ``box_interval``: a component of d under 1e-20 is parallel to that
    pair of faces (no bound when o lies between them, an empty interval when it does not)."""
    o, d = np.asarray(o, dtype=np.float64), np.asarray(d, dtype=np.float64)
    parallel = np.abs(d) < 1e-20
    inv = 1.0 / np.where(parallel, 1.0, d)
    a, b = (lo - o) * inv, (hi - o) * inv
    tmin = np.where(parallel, -1e30, np.minimum(a, b))
    tmax = np.where(parallel, 1e30, np.maximum(a, b))
    miss = np.any(parallel & ((o < lo) | (o > hi)), axis=-1)
    out = np.stack([tmin.max(axis=-1), tmax.min(axis=-1)], axis=-1)
    out[miss] = (1e30, -1e30)
    return out


def padded_box(bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half extents (3,)) of the padded box around ``bounds`` = (min, max).

    Padding by 1% of the diagonal on each side keeps first hits strictly inside (|zn| < 1, so
    +1 is free for "no hit") and gives flat meshes a thickness. A box of zero diagonal (all
    vertices at one point) has no surface to bake and is refused.
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    if not np.all(np.isfinite(b)) or np.any(b[1] < b[0]):
        raise MeshError(f"bounds {b.tolist()}: expected finite (min, max) corners")
    diag = float(np.linalg.norm(b[1] - b[0]))
    if not diag > 0.0:
        raise MeshError(f"bounds {b.tolist()}: every vertex is at one point; nothing to bake")
    center = (b[0] + b[1]) / 2
    half = (b[1] - b[0]) / 2 + BOX_PAD * diag
    return center, half


def unpadded_half(half: np.ndarray) -> np.ndarray:
    """Half extents of the mesh bounds inside a padded box (the inverse of ``padded_box``).

    With D the bounds' diagonal, half = h + BOX_PAD D and D = 2 |h|: D solves
    (1 - 12 p²) D² + 8 p (Σ half) D - 4 Σ half² = 0.
    """
    h = np.asarray(half, dtype=np.float64)
    p = BOX_PAD
    a, b, c = 1.0 - 12.0 * p * p, 8.0 * p * h.sum(axis=-1), -4.0 * (h * h).sum(axis=-1)
    diag = (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return np.maximum(h - p * np.asarray(diag)[..., None], 0.0)


def slab_axis(slab) -> np.ndarray:
    """Axis a (0 x, 1 y, 2 z) of slab k."""
    return np.asarray(slab) // 2


def slab_sign(slab) -> np.ndarray:
    """σ = +1 for even (positive) slabs, -1 for odd ones."""
    return np.where(np.asarray(slab) % 2 == 0, 1.0, -1.0)


def slab_of(d: np.ndarray) -> np.ndarray:
    """Slab index of direction(s) d (..., 3): dominant axis (ties x < y < z) and its sign."""
    d = np.asarray(d, dtype=np.float64)
    a = np.argmax(np.abs(d), axis=-1)  # first maximum: ties go to the lower axis
    da = np.take_along_axis(d, a[..., None], axis=-1)[..., 0]
    return (2 * a + (da < 0)).astype(np.int64)


def _axes(slab) -> np.ndarray:
    """(..., 3) object axes (a, b, e) per slab."""
    return SLAB_AXES[slab_axis(slab)]


def slab_local(slab, p: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Local (A, B, E) of object-space point(s) p in the frame of slab(s)."""
    q = np.asarray(p, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    ax = _axes(slab)
    q, ax = np.broadcast_arrays(q, ax)
    loc = np.take_along_axis(q, ax, axis=-1).copy()
    loc[..., 0] *= slab_sign(slab)
    return loc


def slab_local_dir(slab, d: np.ndarray) -> np.ndarray:
    """Local direction (σ d_a, d_b, d_e) of object-space direction(s) d."""
    return slab_local(slab, d, np.zeros(3))


def slab_object_point(slab, loc: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Object-space point(s) of local (A, B, E): the inverse of ``slab_local``."""
    loc = np.asarray(loc, dtype=np.float64).copy()
    loc[..., 0] *= slab_sign(slab)
    ax = _axes(slab)
    loc, ax = np.broadcast_arrays(loc, ax)
    out = np.empty(loc.shape, dtype=np.float64)
    np.put_along_axis(out, ax, loc, axis=-1)
    return out + np.asarray(center, dtype=np.float64)


def slab_object_dir(slab, ldir: np.ndarray) -> np.ndarray:
    """Object-space direction(s) of local direction(s) (the inverse of ``slab_local_dir``)."""
    return slab_object_point(slab, ldir, np.zeros(3))


def windows(half: np.ndarray, slab, u=None, v=None) -> tuple[np.ndarray, np.ndarray]:
    """Focal-plane half windows (W_b, W_e) of slab(s).

    Without slopes: the widest windows (h_b + h_a, h_e + h_a), which hold every ray of slope at
    most 1 that meets the box. With slopes (u, v): the tight windows of that direction,
    (h_b + |u| h_a, h_e + |v| h_a) — exactly the box's shadow on the focal plane along it. Each
    camera-plane sample is baked over its own tight window (docs/METHOD.md §8 "tight windows"):
    the same texels cover a smaller area, most of all for thin objects seen edge-on.
    """
    h = np.asarray(half, dtype=np.float64)
    ax = _axes(slab)
    h, ax = np.broadcast_arrays(h, ax)
    hl = np.take_along_axis(h, ax, axis=-1)
    au = 1.0 if u is None else np.abs(np.asarray(u, dtype=np.float64))
    av = 1.0 if v is None else np.abs(np.asarray(v, dtype=np.float64))
    return hl[..., 1] + au * hl[..., 0], hl[..., 2] + av * hl[..., 0]


def slab_windows(slab, half: np.ndarray) -> np.ndarray:
    """(..., 2) = (W_b, W_e): ``windows`` stacked, with the argument order of the GLSL."""
    return np.stack(windows(half, slab), axis=-1)


def slab_depth_half(slab, half: np.ndarray) -> np.ndarray:
    """h_a: the padded half length along the slab axis (zn = A / h_a)."""
    h = np.asarray(half, dtype=np.float64)
    a = np.asarray(slab_axis(slab))[..., None]
    shape = np.broadcast_shapes(h.shape[:-1], a.shape[:-1])
    h = np.broadcast_to(h, shape + (3,))
    return np.take_along_axis(h, np.broadcast_to(a, shape + (1,)), axis=-1)[..., 0]


def ray_to_uvst(slab, o: np.ndarray, d: np.ndarray, center: np.ndarray, half=None) -> np.ndarray:
    """(..., 4) = (u, v, s, t) of rays (o, d) in slab(s); ``half`` is unused (as in the GLSL).

    The ray must travel along the slab's direction (σ d_a > 0); use ``slab_of(d)`` to pick it.
    """
    lo = slab_local(slab, o, center)
    ld = slab_local_dir(slab, d)
    u = ld[..., 1] / ld[..., 0]
    v = ld[..., 2] / ld[..., 0]
    s = lo[..., 1] - u * lo[..., 0]
    t = lo[..., 2] - v * lo[..., 0]
    return np.stack([u, v, s, t], axis=-1)


def uvst_to_ray(slab, u, v, s, t, center: np.ndarray, half=None) -> tuple[np.ndarray, np.ndarray]:
    """(point on the focal plane (..., 3), unit direction (..., 3)), both in object space."""
    u, v, s, t = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (u, v, s, t)))
    p = slab_object_point(slab, np.stack([np.zeros_like(s), s, t], axis=-1), center)
    ld = np.stack([np.ones_like(u), u, v], axis=-1)
    ld /= np.linalg.norm(ld, axis=-1, keepdims=True)
    return p, slab_object_dir(slab, ld)


def slab_point(slab, uvst: np.ndarray, a: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Object-space point at local depth A on the ray (u, v, s, t): (A, s + u A, t + v A)."""
    uvst = np.asarray(uvst, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    loc = np.stack([a, uvst[..., 2] + uvst[..., 0] * a, uvst[..., 3] + uvst[..., 1] * a], axis=-1)
    return slab_object_point(slab, loc, center)


def uv_samples(n: int) -> np.ndarray:
    """The N_uv camera-plane slopes, endpoints included: -1 + 2 i / (n - 1)."""
    if int(n) < 2:
        raise ValueError(f"uv samples: expected at least 2, got {n}")
    return -1.0 + 2.0 * np.arange(int(n)) / (int(n) - 1)


def st_samples(n: int, w: float) -> np.ndarray:
    """The N_st focal-plane texel centres over [-w, w]: -w + (j + 0.5) 2 w / n."""
    if int(n) < 1:
        raise ValueError(f"st samples: expected at least 1, got {n}")
    return -w + (np.arange(int(n)) + 0.5) * 2.0 * w / int(n)


def uv_index(u, n: int) -> np.ndarray:
    """Fractional camera-plane index of slope u: (u + 1) / 2 (N_uv - 1)."""
    return (np.asarray(u, dtype=np.float64) + 1.0) * 0.5 * (n - 1)


def uv_value(index, n: int) -> np.ndarray:
    """Slope of (fractional) camera-plane index: inverse of ``uv_index``."""
    return np.asarray(index, dtype=np.float64) * 2.0 / (n - 1) - 1.0


def st_texel(s, w, n: int) -> np.ndarray:
    """Fractional focal-plane texel coordinate of s: (s + W) / (2 W) N_st - 0.5."""
    return (np.asarray(s, dtype=np.float64) + w) / (2.0 * np.asarray(w)) * n - 0.5


def st_value(texel, w, n: int) -> np.ndarray:
    """Focal-plane coordinate of (fractional) texel coordinate: inverse of ``st_texel``."""
    return (np.asarray(texel, dtype=np.float64) + 0.5) * 2.0 * np.asarray(w) / n - w


def texel_footprint(half: np.ndarray, slab, n_st: int) -> np.ndarray:
    """Larger side of a focal-plane texel, 2 max(W_b, W_e) / N_st (object units)."""
    wb, we = windows(half, slab)
    return 2.0 * np.maximum(wb, we) / n_st


def _sign_not_zero(x: np.ndarray) -> np.ndarray:
    return np.where(x >= 0.0, 1.0, -1.0)


def oct_encode(n: np.ndarray) -> np.ndarray:
    """(..., 2) octahedral coordinates in [-1, 1]² of unit vector(s) n (..., 3)."""
    n = np.asarray(n, dtype=np.float64)
    n = n / np.sum(np.abs(n), axis=-1, keepdims=True)
    p = n[..., :2]
    folded = (1.0 - np.abs(p[..., ::-1])) * _sign_not_zero(p)
    return np.where(n[..., 2:3] >= 0.0, p, folded)


def oct_decode(p: np.ndarray) -> np.ndarray:
    """Unit vector(s) (..., 3) of octahedral coordinates p (..., 2): inverse of ``oct_encode``."""
    p = np.asarray(p, dtype=np.float64)
    x, y = p[..., 0], p[..., 1]
    z = 1.0 - np.abs(x) - np.abs(y)
    f = np.maximum(-z, 0.0)
    x = x - f * _sign_not_zero(x)
    y = y - f * _sign_not_zero(y)
    n = np.stack([x, y, z], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def slab_frame_codes(codes: np.ndarray, slab: int) -> tuple[np.ndarray, np.ndarray]:
    """Octahedral code (x, y) in [-1, 1], float32, of bundle normals in the frame of ``slab``.

    ``codes`` (..., 2) are the bundle's uint16 object-space codes (``oct_encode`` scaled to
    [0, 65535]); the result encodes the local normal (B, E, -A), so the pole sits at -A, the
    bake's viewing direction (the GPU layout of ``render/field_atlas.py``). It equals
    ``oct_encode`` of ``slab_local_dir`` of ``oct_decode`` to float32 precision, component by
    component and without the float64 temporaries: the demo's fields convert in 0.8 s
    instead of 6.4 s (profiled) at every renderer start. Slab frames permute and flip object axes, so no
    normalisation is needed between decode and encode (the encode divides by the L1 norm).
    """
    one = np.float32(1.0)
    x = codes[..., 0].astype(np.float32) * np.float32(2.0 / 65535.0) - one
    y = codes[..., 1].astype(np.float32) * np.float32(2.0 / 65535.0) - one
    z = one - np.abs(x) - np.abs(y)
    fold = np.maximum(-z, np.float32(0.0))
    x -= np.where(x >= 0.0, fold, -fold)
    y -= np.where(y >= 0.0, fold, -fold)
    n = (x, y, z)
    a, b, e = SLAB_AXES[int(slab_axis(slab))]
    px, py, pz = n[b], n[e], n[a] * np.float32(-slab_sign(slab))
    l1 = np.abs(px) + np.abs(py) + np.abs(pz)
    px /= l1
    py = py / l1
    neg = pz < 0.0
    cx = np.where(neg, (one - np.abs(py)) * np.where(px >= 0.0, one, -one), px)
    cy = np.where(neg, (one - np.abs(px)) * np.where(py >= 0.0, one, -one), py)
    return cx, cy


def zn_to_unorm16(zn: np.ndarray) -> np.ndarray:
    """Stored depth of normalised depth zn ∈ [-1, 1]: round((zn + 1) / 2 · 65535)."""
    return np.round((np.clip(zn, -1.0, 1.0) + 1.0) * 0.5 * 65535.0).astype(np.uint16)


def unorm16_to_zn(q: np.ndarray) -> np.ndarray:
    """Normalised depth zn of a stored uint16 depth (65535 → +1 = no hit)."""
    return np.asarray(q, dtype=np.float64) / 65535.0 * 2.0 - 1.0
