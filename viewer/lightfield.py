"""The light-field renderer (ALGORITHM.md §5): any arrangement of baked objects, any lights,
any camera, drawn from the bundle alone.

Three passes: the G-buffer pass draws every object's proxy, its k-DOP (a draw per object),
looks each eye ray up (``lf_gbuffer.frag``) and writes each surface's object code into the
stencil (``viewer/stencil.py``, ``_stencil_codes``), which culls the later passes to their
pixels; the occlusion pass draws the shadow volume of every (light, occluder) k-DOP, extruded
on the GPU to the far side of the scene's box (``_far_caps``) or to infinity, depth-tested
against the G-buffer and stencil-tested off the background and the occluder's own pixels, and
looks the segment P -> light up in the occluder's field where a volume begins in front of P
(``lf_occlude.frag``); the lighting pass shades every pixel with a surface once, with self
shadows, a draw per lighting class (``lf_shade.frag``). All dynamic state — transforms,
lights, camera, ambient — lives in uniform blocks, so nothing is re-baked when a scene
changes; the programs are specialised by defines to the scene's features and recompiled only
when those change (``ShaderCache``).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from dataclasses import dataclass
from dataclasses import fields as dc_fields
from typing import Any

import moderngl
import numpy as np

from lightslab.bake.errors import BundleError, LightslabError
from lightslab.bake.fields import ObjectFields
from lightslab.bake.geometry import look_at, perspective, trs_matrices
from lightslab.bake.hull import dop_extents, dop_polytope
from lightslab.bake.scene import Scene
from lightslab.bake.slab import unpadded_half
from lightslab.bake.vq import CompressedFields

from .field_atlas import FieldAtlas
from .gl import bind_default_framebuffer
from .shaders import ShaderCache
from .stencil import stencil_gl
from .vq_atlas import VQAtlas

MAX_OBJECTS = 64
MAX_LIGHTS = 16
_GL_DEPTH_CLAMP = 0x864F  # core since GL 3.2; moderngl has no flag for it

DEBUG_MODES = {
    None: 0,
    "ambient": 1,
    "diffuse": 2,
    "shadow": 3,
    "depth": 4,
    "slab": 5,
    "normal": 6,
    "cost": 7,
}
"""Debug outputs: albedo only, direct light only, one light's shadow mask, distance, slab index, normal."""

_OBJECT_DTYPE = np.dtype(
    [
        ("world_to_obj", "<f4", (16,)),
        ("obj_to_world", "<f4", (16,)),
        ("center_scale", "<f4", (4,)),
        ("half_extent", "<f4", (4,)),
        ("slab_rec03", "<i4", (4,)),
        ("slab_rec45", "<i4", (4,)),
    ]
)
_LIGHT_DTYPE = np.dtype(
    [
        ("position_type", "<f4", (4,)),
        ("radiance_range", "<f4", (4,)),
        ("spot_dir_outer", "<f4", (4,)),
        ("spot_inner", "<f4", (4,)),
    ]
)


@dataclass
class LightFieldOptions:
    """Choices beside the paper's own path (ALGORITHM.md §8); the benchmark picks defaults."""

    depth_correction: bool = True
    """Re-aim camera-plane samples at P (Lumigraph) instead of plain quadrilinear lookup."""
    normal_field: bool = True
    """Diffuse from the normal field at P; False = the paper's diffuse field along the light ray."""
    soft_shadows: bool = True
    """Per-corner depth comparison (percentage-closer); False = one comparison."""
    shadows: int = 2
    """0 none, 1 self shadows only, 2 self shadows and shadows from other objects."""
    bias_scale: float = 1.0
    """Multiplier of the slope-scaled shadow bias (in focal-plane texels)."""
    debug: str | None = None
    """One of DEBUG_MODES' keys."""
    debug_light: int = 0
    """Light whose shadow mask the "shadow" debug output shows."""

    @classmethod
    def paper(cls) -> LightFieldOptions:
        """The paper's own path: plain quadrilinear lookups, the diffuse field looked up along
        the light ray, one depth comparison per shadow test."""
        return cls(depth_correction=False, normal_field=False, soft_shadows=False)

    def key(self) -> tuple:
        return tuple(getattr(self, f.name) for f in dc_fields(self))


_DIRECT_TARGETS = 4
"""Callers' colour textures the lighting pass keeps a framebuffer for (_shade_target)."""

STENCIL_BACKGROUND = 0
"""Stencil of a pixel with no surface after the G-buffer pass. A surface's is its object's
code (``_stencil_codes``), whose top two bits are its lighting class when the lighting is
split in two draws (``_shade_draws``)."""
STENCIL_CLASS_MASK, STENCIL_SKIP, STENCIL_LOOKUP = 0xC0, 0x80, 0x40
"""Lighting classes in the stencil: a surface lit without the self-shadow lookup (its object
cannot shadow itself, ``_no_self_shadow``); any other surface."""


def _antichain(bits: int) -> list[int]:
    """Every ``bits``-bit value with half its bits set: none has its set bits within another's."""
    return [sum(1 << b for b in c) for c in itertools.combinations(range(bits), bits // 2)]


_CODES_ONE_CLASS = _antichain(8)  # 70
_CODES_PER_CLASS = _antichain(6)  # 20 under each class's two bits


def _stencil_codes(no_self: np.ndarray, split: bool) -> tuple[np.ndarray, np.ndarray]:
    """(stencil code, own-surface mask) of each object.

    The G-buffer pass writes each object's code at its pixels. A shadow volume of occluder j
    is then drawn with the stencil test ``(stencil & mask_j) != 0``, mask_j = ~code_j: it fails
    on the background (0) and on j's own pixels, which its occlusion shader would discard,
    and passes on every other object's, because no code's bits lie within another's (an
    antichain: all values with half their bits set). Demo: 45 k of the volumes' 158 k
    fragments were on their own occluder. With the lighting split, the top two bits are the
    class (``STENCIL_SKIP`` / ``STENCIL_LOOKUP``) and 20 codes fit in each; else 70 codes.
    Objects beyond those get the class's all-ones code (a subset of no other code) and the
    mask 0xFF: their volumes only skip the background.
    """
    n = len(no_self)
    codes = np.zeros(n, dtype=np.int64)
    masks = np.full(n, 0xFF, dtype=np.int64)
    if split:  # (class bits, its objects, their codes, the overflow code)
        groups = [
            (STENCIL_SKIP, np.flatnonzero(no_self), _CODES_PER_CLASS, 0x3F),
            (STENCIL_LOOKUP, np.flatnonzero(~no_self), _CODES_PER_CLASS, 0x3F),
        ]
    else:
        groups = [(0, np.arange(n), _CODES_ONE_CLASS, 0xFF)]
    for cls, members, family, overflow in groups:
        for k, j in enumerate(members):
            if k < len(family):
                codes[j] = cls | family[k]
                masks[j] = ~codes[j] & 0xFF
            else:
                codes[j] = cls | overflow
    return codes, masks


VOLUME_UNIT = 14
"""Texture unit of the shadow-volume meshes (the others: 0-1 fields, 2-8 G-buffer and
visibility, 12-13 VQ index and union)."""
CAP_MARGIN = 0.005
"""How far beyond the objects' boxes (a fraction of the scene box's diagonal) a shadow volume
is still kept whole (``_far_caps``)."""
VOLUME_WIDTH = 1024
"""Texels per row of the volume-mesh texture (two per vertex: corner, normal)."""

_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
"""The 8 corners of the unit cube [-1, 1]^3, x-major."""


def _volume_mesh(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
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


def _indexed(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A mesh's distinct rows (corner and face normal, in first-seen order) and each vertex's
    index among them. A volume mesh's edge quads repeat its triangles' rows (708 vertices,
    227 distinct, for the demo's bunny): drawn indexed, llvmpipe shades each distinct vertex
    once per draw, on its one vertex thread."""
    distinct, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return distinct[order], rank[inverse.reshape(-1)].astype(np.int32)


@dataclass
class _Meshes:
    """The scene's bound meshes as drawn (``_volume_texture``): indexed, an object's indices at
    ``j * stride`` in the index buffer."""

    rows: int
    """Texture rows per object (u_volume_verts)."""
    stride: int
    """Indices per object in the index buffer."""
    proxy: list[int]
    """Per object, the indices of its triangles (the G-buffer proxy; they come first)."""
    volume: list[int]
    """Per object, all its indices (triangles and edge quads: the shadow volume)."""


def _hull_polytope(f: ObjectFields) -> tuple[np.ndarray, np.ndarray]:
    """An object's convex bound (object space; vertices, triangles): its k-DOP from the bundle,
    else the mesh bounds inside the padded box; a hair inside (1e-4 of the diagonal), so that
    the occluder's own surface on its bound (a floor's top, a box's faces) lies in front of
    its shadow volume and is culled by the depth test (its fragments would all be discarded)."""
    extents = f.hull
    if extents is None:
        half = unpadded_half(f.box_half)
        extents = dop_extents(np.asarray(f.box_center) + _CORNERS * half)
    return dop_polytope(extents, shrink=1e-4)


def _make_atlas(ctx: moderngl.Context, fields: dict[str, ObjectFields]) -> FieldAtlas | VQAtlas:
    """The uncompressed atlas, or the VQ atlas when the bundle is vector-quantised (one shader
    path per draw: a bundle mixing both is refused)."""
    compressed = [n for n, f in fields.items() if isinstance(f, CompressedFields)]
    if not compressed:
        return FieldAtlas(ctx, fields)
    plain = [n for n in fields if n not in set(compressed)]
    if plain:
        raise BundleError(
            f"the bundle mixes vector-quantised objects ({', '.join(compressed)}) with uncompressed "
            f"ones ({', '.join(plain)}): re-bake all of them with or without --vq"
        )
    return VQAtlas(ctx, fields)  # type: ignore[arg-type]


def _in_object_spaces(point, inverse: list) -> np.ndarray:
    """(n, 3) world point in each object's space (world -> object matrices)."""
    m = np.asarray(inverse, dtype=np.float64)  # (n, 4, 4)
    return m[:, :3, :3] @ np.asarray(point, dtype=np.float64) + m[:, :3, 3]


def _segment_meets_boxes(a, b, inverse: list, centres: list, halves: list) -> np.ndarray:
    """For each object box (world -> object matrix, padded box centre and half extents),
    whether the world segment a -> b meets the box grown by 0.1 % (either end inside counts).

    With a = the camera and b = a light: the camera lies in that occluder's shadow volume,
    whose front faces are then behind it, so the pair is drawn full-screen instead.
    """
    if len(inverse) == 0:
        return np.zeros(0, dtype=bool)
    pa, pb = _in_object_spaces(a, inverse), _in_object_spaces(b, inverse)
    c = np.asarray(centres, dtype=np.float64)
    h = np.asarray(halves, dtype=np.float64) * 1.001 + 1e-9 * np.abs(c).max(initial=1.0)
    d = pb - pa
    d = np.where(d == 0.0, 1e-300, d)  # a segment parallel to a face: slab bounds at +-inf
    with np.errstate(over="ignore"):
        t0 = (c - h - pa) / d
        t1 = (c + h - pa) / d
    lo = np.max(np.minimum(t0, t1), axis=1)
    hi = np.min(np.maximum(t0, t1), axis=1)
    return (lo <= hi) & (hi >= 0.0) & (lo <= 1.0)


def _near_light(
    light, inverse: list, centres: list, halves: list, n_st: list, bias_scale: float
) -> np.ndarray:
    """For each object box, whether the occlusion lookup from P's end (lf_occlude.frag) could
    be taken for this light: False only when it provably cannot, so those pairs are drawn by
    the program without it (REVERSE_LOOKUP 0) and render the same.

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
    q = np.abs(_in_object_spaces(light, inverse) - np.asarray(centres))
    h = np.asarray(halves, dtype=np.float64)
    outside = np.maximum(q - h, 0.0)
    reach = q + h
    near = np.zeros(len(q), dtype=bool)
    for a in range(3):
        b, e = (a + 1) % 3, (a + 2) % 3
        bias = max(bias_scale, 0.0) * 2.0 * (np.maximum(h[:, b], h[:, e]) + h[:, a]) / np.asarray(n_st)
        clear = outside[:, a] > bias * 1.01 + 1e-9 * (q.max(axis=1) + h.max(axis=1))
        dominated = reach[:, a] >= np.maximum(outside[:, b], outside[:, e])
        near |= ~clear & dominated
    return near


NO_SELF_SHADOW = {"box", "sphere", "capsule", "cylinder"}
"""Closed convex primitives: seen from outside, every visible point faces outward, and the
segment from a point that faces the light to the light leaves the solid at once."""


def _no_self_shadow(objects, camera, inverse: list, centres: list, halves: list) -> np.ndarray:
    """For each object, whether it provably casts no shadow on what the camera sees of it: a
    plane, or a closed convex primitive with the camera outside its padded box (from inside,
    two-sided shading lights the inner faces, which the solid does shadow)."""
    if not objects:
        return np.zeros(0, dtype=bool)
    kinds = [ob.primitive.type if ob.primitive is not None else None for ob in objects]
    outside = np.any(
        np.abs(_in_object_spaces(camera, inverse) - np.asarray(centres)) > np.asarray(halves) * 1.001, axis=1
    )
    return np.array(
        [k == "plane" or (k in NO_SELF_SHADOW and bool(o)) for k, o in zip(kinds, outside, strict=True)]
    )


def _far_caps(lights: np.ndarray, centres_w: np.ndarray, halves_w: np.ndarray) -> np.ndarray:
    """(n_lights, n_objects, 4) far-cap plane (n, d) of each (light, occluder) shadow volume,
    world space; n = 0 where the volume has to reach infinity.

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
    caps = np.zeros((n_l, n, 4), dtype=np.float32)
    if n_l == 0 or n == 0:
        return caps
    lo = (centres_w - halves_w).min(axis=0)
    hi = (centres_w + halves_w).max(axis=0)
    grow = CAP_MARGIN * float(np.linalg.norm(hi - lo)) + 1e-9 * float(np.abs(np.concatenate([lo, hi])).max())
    lo, hi = lo - grow, hi + grow
    normals = np.concatenate([np.eye(3), -np.eye(3)])  # (6, 3) outward normals of the box faces
    dist = np.concatenate([hi, -lo])  # n . x <= d inside the box
    corners = centres_w[:, None, :] + _CORNERS[None, :, :] * halves_w[:, None, :]  # (n, 8, 3)
    light = np.asarray(lights, dtype=np.float64)
    ahead = dist[None, :] - np.concatenate([light, -light], axis=1)  # (n_l, 6): n . L before each face
    rays = corners[None] - light[:, None, None, :]  # (n_l, n, 8, 3)
    toward = np.concatenate([rays, -rays], axis=-1)  # (n_l, n, 8, 6): n . ray (the normals are +-axes)
    length = np.sqrt(np.einsum("lnck,lnck->lnc", rays, rays))[..., None]
    ok = (ahead[:, None, :] > 0.0) & np.all(toward > 1e-6 * length, axis=2)  # (n_l, n, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(
            ok, np.max(ahead[:, None, None, :] / np.where(toward > 0, toward, 1.0), axis=2), np.inf
        )
    best = np.argmin(reach, axis=-1)  # (n_l, n)
    found = np.isfinite(np.take_along_axis(reach, best[..., None], axis=-1)[..., 0])
    caps[..., :3] = np.where(found[..., None], normals[best], 0.0)
    caps[..., 3] = np.where(found, dist[best], 0.0)
    return caps


def _model_matrices(objects) -> np.ndarray:
    """(n, 4, 4) object -> world matrices of the scene's objects."""
    return trs_matrices(
        [o.translation for o in objects], [o.rotation for o in objects], [o.scale for o in objects]
    )


@dataclass
class _Placed:
    """The scene's objects where this frame puts them (``_upload_objects``)."""

    table: _ObjectTable
    inverse: np.ndarray
    """(n, 4, 4) world -> object matrices."""
    centres_w: np.ndarray
    """(n, 3) box centres, world space."""
    radii_w: np.ndarray
    """(n,) bounding-sphere radii, world space."""
    halves_w: np.ndarray
    """(n, 3) half extents of the world boxes around the objects' boxes."""


@dataclass
class _ObjectTable:
    """The objects' rows of the GPU tables that do not move (``_object_table``)."""

    objs: np.ndarray
    """ObjectBlock rows with the half extents and slab records filled in."""
    slabs: bytes
    """SlabBlock."""
    centres: np.ndarray
    """(n, 3) padded box centres, object space."""
    halves: np.ndarray
    """(n, 3) padded box half extents."""
    radii: np.ndarray
    """(n,) radius of each box's bounding sphere, object space."""
    n_st: np.ndarray
    """(n,) focal-plane resolution."""


class _PassClock:
    """Wall time of each pass, waited for, when ``stats`` is a dict; nothing otherwise."""

    def __init__(self, ctx: moderngl.Context, stats: dict | None) -> None:
        self.ctx, self.stats = ctx, stats
        if stats is not None:
            ctx.finish()
            self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.stats is not None:
            self.ctx.finish()
            now = time.perf_counter()
            self.stats[name] = (now - self.t) * 1e3
            self.t = now


def _gl_mat(m: np.ndarray) -> np.ndarray:
    return np.asarray(m, dtype=np.float32).T.reshape(16)


class LightFieldRenderer:
    """Renders scenes whose objects are in ``fields`` (a Bundle or a dict name -> ObjectFields)."""

    def __init__(
        self,
        ctx: moderngl.Context,
        fields: Any,
        scene: Scene | None = None,
        options: LightFieldOptions | None = None,
    ) -> None:
        self.ctx = ctx
        self.fields: dict[str, ObjectFields] = dict(getattr(fields, "objects", fields))
        self.options = options or LightFieldOptions()
        self.atlas = _make_atlas(ctx, self.fields)
        self.shaders = ShaderCache(ctx)
        bounds = {name: _hull_polytope(f) for name, f in self.fields.items()}
        # name -> (distinct rows, indices, how many indices are its triangles: they come first)
        self._volumes = {name: (*_indexed(_volume_mesh(*b)), 3 * len(b[1])) for name, b in bounds.items()}
        self._meshes: _Meshes | None = None
        self._volume_tex: moderngl.Texture | None = None
        self._volume_ibo: moderngl.Buffer | None = None
        self._pair_caps: list[tuple[float, ...]] = []
        """Far-cap plane (n, d) of each listed pair (``_pair_rows``), n = 0: none."""
        self._pair_draws: list[tuple[tuple[int, int], tuple[int, int]]] = []
        """Per visibility target: (first, count) in ``_pair_rows`` of its far and of its near pairs."""
        self._volume_key: tuple[str, ...] = ()
        self._ubo_objects = ctx.buffer(reserve=MAX_OBJECTS * _OBJECT_DTYPE.itemsize)
        self._ubo_slabs = ctx.buffer(reserve=MAX_OBJECTS * 6 * 32)
        self._ubo_lights = ctx.buffer(reserve=MAX_LIGHTS * _LIGHT_DTYPE.itemsize)
        self._vaos: dict[int, moderngl.VertexArray] = {}
        self._fbo: moderngl.Framebuffer | None = None
        self._fbo_size = (0, 0)
        self._gbuf: moderngl.Framebuffer | None = None
        self._clear_fbo: moderngl.Framebuffer | None = None
        self._gbuf_size = (0, 0)
        self._vis: list[tuple[moderngl.Framebuffer, moderngl.Texture]] = []
        self._vis_depth = None
        self._shade: moderngl.Framebuffer | None = None
        self._direct: list[tuple[moderngl.Texture, moderngl.Framebuffer]] = []
        """Lighting targets on callers' colour textures (newest first), see _shade_target."""
        self._fullscreen_pairs: list[tuple[int, int]] = []
        self._n_pairs = 0
        self._n_near = 0
        self._no_self = np.zeros(0, dtype=bool)
        self._tables: dict[tuple[str, ...], _ObjectTable] = {}
        self._own_masks = np.zeros(0, dtype=np.int64)
        """Per object, the stencil mask of its shadow volumes' test (``_stencil_codes``)."""
        self._codes_key: tuple[bytes, bool] | None = None
        """What ``_codes`` were made for: the lighting classes (``_no_self``) and the split."""
        self._codes = np.zeros(0, dtype=np.int64)
        self._pair_rows: list[int] = []
        """The listed pairs (light * MAX_OBJECTS + object), in the order they are drawn."""
        self._stencil = stencil_gl()
        self._slab_names: tuple[str, ...] | None = None
        self.last_stats: dict[str, float] = {}
        self.time_passes = False
        """When set, every pass is waited for and its wall time (ms) lands in last_stats
        ("gbuffer_ms", "occlude_ms", "shade_ms"): for profiling, it serialises the GPU."""
        if scene is not None:
            self.check_scene(scene)

    # ------------------------------------------------------------------ scene -> GPU state
    def check_scene(self, scene: Scene) -> None:
        missing = [o.name for o in scene.objects if o.name not in self.fields]
        if missing:
            raise BundleError(
                f"the bundle holds no fields for object(s) {', '.join(missing)}: bake them (lightslab bake --objects {','.join(missing)})"
            )
        if len(scene.objects) > MAX_OBJECTS:
            raise LightslabError(
                f"the light-field renderer draws at most {MAX_OBJECTS} objects; the scene has {len(scene.objects)}"
            )
        if len(scene.lights) > MAX_LIGHTS:
            raise LightslabError(
                f"the light-field renderer supports at most {MAX_LIGHTS} lights; the scene has {len(scene.lights)}"
            )

    def _defines(self, scene: Scene) -> dict[str, object]:
        o = self.options
        if o.debug not in DEBUG_MODES:
            raise LightslabError(
                f"unknown debug output {o.debug!r}; expected one of {[k for k in DEBUG_MODES if k]}"
            )
        return {
            "MAX_OBJECTS": MAX_OBJECTS,
            "MAX_LIGHTS": MAX_LIGHTS,
            "NUM_LIGHTS": len(scene.lights),
            "HAS_SPOT": any(lt.type == "spot" for lt in scene.lights),
            "SHADOWS": int(o.shadows) if len(scene.objects) > 1 else min(int(o.shadows), 1),
            "DEPTH_CORRECTION": o.depth_correction,
            "NORMAL_FIELD": o.normal_field,
            "SOFT_SHADOWS": o.soft_shadows,
            "DEBUG_MODE": DEBUG_MODES[o.debug],
            **getattr(self.atlas, "defines", dict)(),  # COMPRESSED and the VQ layout
        }

    def _object_table(self, names: tuple[str, ...]) -> _ObjectTable:
        """What the GPU tables hold of the objects that does not move: boxes, slab records,
        resolutions (cached by the scene's object names; the atlas never changes)."""
        table = self._tables.get(names)
        if table is not None:
            return table
        n = len(names)
        objs = np.zeros(MAX_OBJECTS, dtype=_OBJECT_DTYPE)
        slabs = np.zeros((MAX_OBJECTS * 6, 8), dtype=np.int32)
        n_rec = 0
        for i, name in enumerate(names):
            f = self.fields[name]
            objs[i]["center_scale"][:3] = f.box_center  # (w, the scale, is the frame's)
            objs[i]["half_extent"] = [*f.box_half, 0.0]
            rec = [-1] * 6
            for k in range(6):
                place = self.atlas.place(name, k)
                if place is not None:
                    slabs[n_rec] = [
                        place.layer,
                        place.x0,
                        place.y0,
                        getattr(place, "geometry_base", 0),  # VQ: first codeword of the object
                        place.union_layer,
                        place.union_x0,
                        place.union_y0,
                        getattr(place, "ambient_base", 0),
                    ]
                    rec[k] = n_rec
                    n_rec += 1
            objs[i]["slab_rec03"] = rec[:4]
            objs[i]["slab_rec45"] = [rec[4], rec[5], f.uv, f.st]
        centres = np.array([self.fields[name].box_center for name in names], dtype=np.float64).reshape(n, 3)
        halves = np.array([self.fields[name].box_half for name in names], dtype=np.float64).reshape(n, 3)
        table = _ObjectTable(
            objs=objs,
            slabs=slabs.tobytes(),
            centres=centres,
            halves=halves,
            radii=np.linalg.norm(halves, axis=1),
            n_st=np.array([self.fields[name].st for name in names]),
        )
        if len(self._tables) >= 8:
            self._tables.clear()
        self._tables[names] = table
        return table

    def _upload_objects(self, scene: Scene) -> _Placed:
        """The object and slab tables (all the G-buffer pass reads of the scene) and the
        objects' lighting classes (``_no_self``)."""
        names = tuple(o.name for o in scene.objects)
        table = self._object_table(names)
        if names != self._slab_names:
            self._ubo_slabs.write(table.slabs)
            self._slab_names = names
        n = len(names)
        model = _model_matrices(scene.objects)
        inverse = np.linalg.inv(model) if n else np.zeros((0, 4, 4))
        objs = table.objs.copy()
        if n:
            scales = np.array([ob.scale for ob in scene.objects], dtype=np.float64)
            objs["world_to_obj"][:n] = inverse.transpose(0, 2, 1).reshape(n, 16)
            objs["obj_to_world"][:n] = model.transpose(0, 2, 1).reshape(n, 16)
            objs["center_scale"][:n, 3] = scales
            centres_w = np.einsum("nij,nj->ni", model[:, :3, :3], table.centres) + model[:, :3, 3]
            radii_w = table.radii * scales
            halves_w = np.einsum("nij,nj->ni", np.abs(model[:, :3, :3]), table.halves)
        else:
            centres_w, radii_w, halves_w = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        self._ubo_objects.write(objs.tobytes())
        self._no_self = _no_self_shadow(
            scene.objects, scene.camera.position, inverse, table.centres, table.halves
        )
        return _Placed(table, inverse, centres_w, radii_w, halves_w)

    def _upload_lights(self, scene: Scene, placed: _Placed) -> None:
        """The light table and the shadow-volume pairs."""
        table, inverse = placed.table, placed.inverse
        centres, halves = table.centres, table.halves
        lights = np.zeros(MAX_LIGHTS, dtype=_LIGHT_DTYPE)
        self._fullscreen_pairs, self._n_pairs, self._n_near = [], 0, 0
        far_pairs: list[list[int]] = [[] for _ in range(-(-len(scene.lights) // 4))]
        near_pairs: list[list[int]] = [[] for _ in far_pairs]
        for i, lt in enumerate(scene.lights):
            d = np.asarray(lt.direction, dtype=np.float64)
            d = d / max(np.linalg.norm(d), 1e-30)
            lights[i] = (
                (*lt.position, 1.0 if lt.type == "spot" else 0.0),
                (*(np.asarray(lt.color) * lt.intensity), lt.range),
                (*d, np.cos(np.radians(lt.outer_cone_deg))),
                (np.cos(np.radians(lt.inner_cone_deg)), 0, 0, 0),
            )
            may = self._occluder_mask(lt, placed.centres_w, placed.radii_w)
            full = _segment_meets_boxes(scene.camera.position, lt.position, inverse, centres, halves)
            fullscreen = full & may
            self._fullscreen_pairs += [(i, int(j)) for j in np.flatnonzero(fullscreen)]
            self._n_pairs += int(may.sum())
            near = _near_light(
                lt.position, inverse, centres, halves, table.n_st, float(self.options.bias_scale)
            )
            # The instanced pairs (not full-screen), by program: with the lookup from P's end
            # (the light near the occluder's box) or without.
            drawn = may & ~fullscreen
            pairs = i * MAX_OBJECTS + np.flatnonzero(drawn)
            far_pairs[i // 4] += pairs[~near[drawn]].tolist()
            near_pairs[i // 4] += pairs[near[drawn]].tolist()
            self._n_near += int((drawn & near).sum())
        positions = np.array([lt.position for lt in scene.lights], dtype=np.float64).reshape(-1, 3)
        caps = _far_caps(positions, placed.centres_w, placed.halves_w)
        self._list_pairs(far_pairs, near_pairs, caps)
        self._ubo_lights.write(lights.tobytes())

    def _list_pairs(self, far_pairs: list[list[int]], near_pairs: list[list[int]], caps: np.ndarray) -> None:
        """The shadow-volume pairs (light * MAX_OBJECTS + object) of every visibility target,
        its far then its near ones, in the order they are drawn: a draw per listed pair, its
        pair and far-cap plane (``_far_caps``, (light, object) -> plane) in uniforms, so no
        vertex is processed for a pair that casts nothing (llvmpipe runs vertex shaders on one
        thread, before rasterising)."""
        rows: list[int] = []
        self._pair_draws = []
        for far, near in zip(far_pairs, near_pairs, strict=True):
            self._pair_draws.append(((len(rows), len(far)), (len(rows) + len(far), len(near))))
            rows += far + near
        self._pair_rows = rows
        light, obj = np.divmod(np.asarray(rows, dtype=np.int64), MAX_OBJECTS)
        self._pair_caps = [tuple(c) for c in caps[light, obj].astype(np.float64).tolist()]

    @staticmethod
    def _occluder_mask(light, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Objects that may shadow something for this light (world bounding spheres): culls
        those out of range or outside the cone."""
        pos = np.asarray(light.position, dtype=np.float64)
        v = np.asarray(centres, dtype=np.float64).reshape(-1, 3) - pos
        dist = np.linalg.norm(v, axis=1)
        may = np.ones(len(v), dtype=bool)
        if light.range > 0:
            may &= ~(dist - radii > light.range)
        if light.type == "spot":
            d = np.asarray(light.direction, dtype=np.float64)
            d = d / max(np.linalg.norm(d), 1e-30)
            outside = dist > radii
            with np.errstate(divide="ignore", invalid="ignore"):
                cos = np.clip((v @ d) / dist, -1, 1)
                ang = np.arccos(cos) - np.arcsin(np.minimum(radii / dist, 1.0))
            may &= ~(outside & (ang > np.radians(light.outer_cone_deg)))
        return may

    def _programs(self, d: dict[str, object]) -> tuple[moderngl.Program, ...]:
        """G-buffer, occlusion (with the lookup from P's end, and without), lighting programs."""
        dv = {**d, "VOLUME_WIDTH": VOLUME_WIDTH}
        gbuf = self.shaders.program(vertex="lightfield.vert", fragment="lf_gbuffer.frag", defines=dv)
        occl = self.shaders.program(vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines=dv)
        occl_far = self.shaders.program(
            vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines={**dv, "REVERSE_LOOKUP": 0}
        )
        shade = self.shaders.program(vertex="fullscreen_triangle.vert", fragment="lf_shade.frag", defines=d)
        return gbuf, occl, occl_far, shade

    def _shade_draws(
        self, d: dict[str, object], full: moderngl.Program
    ) -> list[tuple[moderngl.Program, str, int, int]]:
        """(program, stencil test, reference, mask) of each lighting draw. Where some objects
        cannot shadow themselves (``_no_self_shadow``) and the lighting has self shadows to look
        up, their pixels (class ``STENCIL_SKIP`` in their stencil codes) get a draw without the
        lookup, the others' (``STENCIL_LOOKUP``) one with it; else one draw lights every surface
        (stencil not 0, the background)."""
        skip = self._no_self
        if not (d["NORMAL_FIELD"] and d["SHADOWS"] >= 1 and skip.any()):
            return [(full, "!=", STENCIL_BACKGROUND, 0xFF)]
        without = self.shaders.program(
            vertex="fullscreen_triangle.vert",
            fragment="lf_shade.frag",
            defines={**d, "SELF_SHADOW_LOOKUP": 0},
        )
        if skip.all():
            return [(without, "!=", STENCIL_BACKGROUND, 0xFF)]
        return [
            (without, "==", STENCIL_SKIP, STENCIL_CLASS_MASK),
            (full, "==", STENCIL_LOOKUP, STENCIL_CLASS_MASK),
        ]

    def _bind_blocks(self, prog: moderngl.Program) -> None:
        blocks = (
            ("ObjectBlock", self._ubo_objects),
            ("SlabBlock", self._ubo_slabs),
            ("LightBlock", self._ubo_lights),
        )
        for binding, (name, buf) in enumerate(blocks):
            if name in prog:
                prog[name].binding = binding
            buf.bind_to_uniform_block(binding)

    # ------------------------------------------------------------------ drawing
    def render_to(self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int) -> None:
        """Draw into ``fbo`` (clearing it to the background): G-buffer pass, then lighting pass."""
        try:
            self._render_to(scene, fbo, width, height)
        finally:
            self._stencil.off()  # (after a shader error too: other code draws with the GL default)

    def _render_to(self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int) -> None:
        self.check_scene(scene)
        defines = self._defines(scene)
        gprog, oprog, ofar, sfull = self._programs(defines)
        cam = scene.camera
        view = look_at(cam.position, cam.target, cam.up)
        proj = perspective(cam.fov_y_deg, width / height, cam.near, cam.far)
        view_proj = _gl_mat(proj @ view).tobytes()
        cam_pos = tuple(float(x) for x in cam.position)
        w, h, _ = self.atlas.size

        def common(prog: moderngl.Program) -> None:
            self._bind_blocks(prog)
            self._set(prog, "u_cam_pos", cam_pos)
            self._set(prog, "u_num_objects", len(scene.objects))
            self._set(prog, "u_atlas_inv", (1.0 / w, 1.0 / h))
            self._set(prog, "u_ambient", 0)
            self._set(prog, "u_geometry", 1)
            if isinstance(self.atlas, VQAtlas):
                self.atlas.bind(prog)

        clock = _PassClock(self.ctx, self.last_stats if self.time_passes else None)
        # Pass 1: proxies (each object's k-DOP) -> nearest surface per pixel. It needs the
        # objects alone.
        placed = self._upload_objects(scene)
        shade_draws = self._shade_draws(defines, sfull)
        key = (self._no_self.tobytes(), len(shade_draws) > 1)  # (they change with the classes only)
        if key != self._codes_key:
            self._codes, self._own_masks = _stencil_codes(self._no_self, split=key[1])
            self._codes_key = key
        codes = self._codes
        common(gprog)
        gprog["u_view_proj"].write(view_proj)
        self.atlas.ambient.use(0)
        self.atlas.geometry.use(1)
        if isinstance(self.atlas, VQAtlas):
            self.atlas.use()
        gbuf = self._gbuffer(width, height)
        self._clear_fbo.use()
        self._clear_fbo.clear(depth=1.0)
        self._stencil.clear(STENCIL_BACKGROUND)
        gbuf.use()
        self.ctx.viewport = (0, 0, width, height)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.depth_func = "<="  # (surfaces stay below 1, the cleared depth: lf_gbuffer.frag)
        self.ctx.disable(moderngl.BLEND)
        self.ctx.front_face = "ccw"
        self.ctx.cull_face = "front"  # back faces: one fragment per pixel, even from inside a box
        # the triangles of the shadow volumes' bounds (their edge quads follow, with no area)
        meshes = self._volume_texture(scene)
        for prog in (gprog, oprog, ofar):
            self._set(prog, "u_volumes", VOLUME_UNIT)
            self._set(prog, "u_volume_verts", meshes.rows)
        # Each surface's stencil is its object's code (_stencil_codes): its lighting class, and
        # which occluder's volumes may skip it; the background keeps STENCIL_BACKGROUND. The
        # later passes are culled to their pixels by the stencil test before their shaders run.
        for j, code in enumerate(codes):
            self._stencil.write(int(code))
            self._set(gprog, "u_draw_object", j)
            self._mesh_vao(gprog).render(
                moderngl.TRIANGLES, vertices=meshes.proxy[j], first=j * meshes.stride
            )
        self.ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)

        self._upload_lights(scene, placed)
        sprogs = [p for p, _, _, _ in shade_draws]
        for prog in (oprog, ofar, *sprogs):
            common(prog)
        for prog in (oprog, ofar):
            self._set(prog, "u_view_proj", view_proj, write=True)
            self._set(prog, "u_bias_scale", float(self.options.bias_scale))
            self._set(prog, "u_gposition", 2)
        amb = np.asarray(scene.ambient.color, dtype=np.float64) * scene.ambient.intensity
        for sprog in sprogs:
            self._set(sprog, "u_ambient_light", tuple(float(x) for x in amb))
            self._set(sprog, "u_bias_scale", float(self.options.bias_scale))
            self._set(sprog, "u_debug_light", int(self.options.debug_light))
            self._set(
                sprog, "u_depth_range", float(np.linalg.norm(np.subtract(cam.position, cam.target)) * 2.0)
            )
            self._set(sprog, "u_gposition", 2)
            self._set(sprog, "u_gnormal", 3)
            self._set(sprog, "u_galbedo", 4)
        for unit, tex in zip((2, 3, 4), gbuf.color_attachments, strict=True):
            tex.use(unit)
        clock.lap("gbuffer_ms")

        # Pass 2: shadows between objects, only where a (light, occluder) shadow volume covers.
        if defines["SHADOWS"] == 2 and scene.lights:
            self._occlusion_pass(scene, oprog, ofar, width, height, meshes)
            for i, (vfbo, _) in enumerate(self._vis):
                vfbo.color_attachments[0].use(5 + i)
            # Every sampler gets a unit of its own type: an unset one would share unit 0 with
            # the sampler2DArray of the fields, which the GL refuses at draw time.
            for i in range(4):
                for sprog in sprogs:
                    self._set(sprog, f"u_vis{i}", 5 + min(i, len(self._vis) - 1))
        clock.lap("occlude_ms")

        # Pass 3: lighting of the kept surfaces, once per covered pixel. llvmpipe runs every
        # instruction of a shader for every fragment (branches and discards only mask), so the
        # background is left to the clear, and each draw is culled to its own pixels by the
        # stencil test.
        shaded = self._shade_target(width, height, fbo)
        shaded.use()
        self.ctx.viewport = (0, 0, width, height)
        shaded.clear(*(float(x) for x in scene.background), 1.0)
        for sprog, func, ref, mask in shade_draws:
            self._stencil.test(func, ref, mask)
            self._vao(sprog, []).render(moderngl.TRIANGLES, vertices=3)
        self._stencil.off()
        if shaded is self._shade:
            self.ctx.copy_framebuffer(fbo, shaded)
        clock.lap("shade_ms")

    def _vao(self, prog: moderngl.Program, content: list) -> moderngl.VertexArray:
        vao = self._vaos.get(prog.glo)
        if vao is None:
            vao = self.ctx.vertex_array(prog, content)
            self._vaos[prog.glo] = vao
        return vao

    def _gbuffer(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._gbuf is None or self._gbuf_size != (width, height):
            self._release_visibility()
            self._release_shade()
            self._release_clear_fbo()
            self._release_fbo("_gbuf")
            targets = [
                self.ctx.texture((width, height), 4, dtype="f4"),  # world P, object index
                self.ctx.texture((width, height), 4, dtype="f2"),  # normal, slab
                self.ctx.texture((width, height), 4, dtype="f2"),  # albedo
            ]
            for t in targets:
                t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            depth = self.ctx.depth_texture((width, height))
            self._stencil.make_depth_stencil(depth)  # each pixel's lighting class (render_to)
            self._gbuf = self.ctx.framebuffer(targets, depth)
            self._stencil.attach(self._gbuf, depth)
            # The same depth alone, for the clear: no colour target is read where no proxy
            # drew (the stencil culls every later pass there; render_buffers tells the
            # background by its depth, 1), so none is cleared (the position's took 0.85 ms
            # with the depth against 0.2 for the depth alone, 640x480).
            self._clear_fbo = self.ctx.framebuffer(depth_attachment=depth)
            self._stencil.attach(self._clear_fbo, depth)
            self._gbuf_size = (width, height)
        return self._gbuf

    def _occlusion_pass(self, scene: Scene, prog, far_prog, width, height, meshes: _Meshes) -> None:
        """Shadow volumes of every (light, occluder) pair: the pairs whose light is far outside
        the occluder's box (``_near_light``) by ``far_prog``, the rest, and the pairs drawn
        full-screen, by ``prog``."""
        n_targets = (len(scene.lights) + 3) // 4
        self._visibility_targets(n_targets, width, height, self._gbuf.depth_attachment)
        for vfbo, _ in self._vis:
            vfbo.clear(1.0, 1.0, 1.0, 1.0)  # colour only: their depth mask is off
        self.ctx.enable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self.ctx.enable_direct(_GL_DEPTH_CLAMP)  # volumes reach infinity: no far-plane clipping
        self.ctx.blend_equation = moderngl.MIN
        self.ctx.blend_func = moderngl.ONE, moderngl.ONE
        self.ctx.cull_face = "back"
        self.ctx.depth_func = "<"  # the volume's front face must lie in front of the receiver
        # and a surface there, not the occluder's own (_stencil_codes): set per pair below
        vao = self._vao(prog, [])
        own = self._own_masks
        # (targets kept from a scene with more lights have nothing to draw)
        for t, (vfbo, _) in enumerate(self._vis[: len(self._pair_draws)]):
            vfbo.use()
            self.ctx.viewport = (0, 0, width, height)
            base = 4 * t
            n_lights = min(4, len(scene.lights) - base)
            for p, (first, count) in zip((far_prog, prog), self._pair_draws[t], strict=True):
                self._set(p, "u_fullscreen", 0)
                # a draw per pair: its test culls its occluder's pixels (a draw is no dearer
                # than an instance on llvmpipe: the same vertices are shaded either way)
                for row in range(first, first + count):
                    j = self._pair_rows[row] % MAX_OBJECTS
                    self._stencil.test("!=", STENCIL_BACKGROUND, int(own[j]))
                    self._set(p, "u_pair", self._pair_rows[row])
                    self._set(p, "u_cap", self._pair_caps[row])
                    self._mesh_vao(p).render(
                        moderngl.TRIANGLES, vertices=meshes.volume[j], first=j * meshes.stride
                    )
            for li, j in self._fullscreen_pairs:
                if base <= li < base + n_lights:
                    self._stencil.test("!=", STENCIL_BACKGROUND, int(own[j]))
                    self._set(prog, "u_fullscreen", 1)
                    self._set(prog, "u_pair", li * MAX_OBJECTS + j)
                    vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self._stencil.off()
        self.ctx.disable_direct(_GL_DEPTH_CLAMP)
        self.ctx.blend_equation = moderngl.FUNC_ADD
        self.ctx.depth_func = "<="
        self.last_stats.update(
            shadow_volumes=self._n_pairs - len(self._fullscreen_pairs),
            near_volumes=self._n_near,
            fullscreen_volumes=len(self._fullscreen_pairs),
        )

    def _volume_texture(self, scene: Scene) -> _Meshes:
        """Bind the bound meshes of the scene's objects (``bound_mesh.glsl`` pulls them by
        object and index): their distinct rows in the texture (shorter lists end in repeats of
        their last row), their indices in the index buffer of ``_mesh_vao``; both, and their
        layout, made once per set of objects."""
        key = tuple(o.name for o in scene.objects)
        if self._volume_tex is None or self._meshes is None or key != self._volume_key:
            meshes = [self._volumes[name] for name in key]
            n = max(len(rows) for rows, _, _ in meshes)
            stride = max(len(index) for _, index, _ in meshes)
            rows = np.concatenate(
                [np.concatenate([m, np.repeat(m[-1:], n - len(m), axis=0)]) for m, _, _ in meshes]
            )
            texels = np.zeros((-(-2 * len(rows) // VOLUME_WIDTH) * VOLUME_WIDTH, 4), dtype=np.float32)
            texels[0 : 2 * len(rows) : 2, :3] = rows[:, :3]
            texels[1 : 2 * len(rows) : 2, :3] = rows[:, 3:]
            index = np.concatenate([np.pad(i, (0, stride - len(i)), mode="edge") for _, i, _ in meshes])
            self._release_meshes()
            size = (VOLUME_WIDTH, len(texels) // VOLUME_WIDTH)
            self._volume_tex = self.ctx.texture(size, 4, texels.tobytes(), dtype="f4")
            self._volume_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._volume_ibo = self.ctx.buffer(index.astype(np.int32).tobytes())
            self._volume_key = key
            self._meshes = _Meshes(
                rows=n,
                stride=stride,
                proxy=[proxy for _, _, proxy in meshes],
                volume=[len(index) for _, index, _ in meshes],
            )
        self._volume_tex.use(VOLUME_UNIT)
        return self._meshes

    def _mesh_vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """``prog``'s vertex array on the bound meshes' index buffer (``_volume_texture``)."""
        vao = self._vaos.get(("mesh", prog.glo))
        if vao is None:
            vao = self.ctx.vertex_array(prog, [], index_buffer=self._volume_ibo, index_element_size=4)
            self._vaos[("mesh", prog.glo)] = vao
        return vao

    def _release_meshes(self) -> None:
        for key in [k for k in self._vaos if isinstance(k, tuple) and k[0] == "mesh"]:
            self._vaos.pop(key).release()
        for res in (self._volume_tex, self._volume_ibo):
            if res is not None:
                res.release()
        self._volume_tex = self._volume_ibo = None
        self._meshes = None

    def _release_clear_fbo(self) -> None:
        if self._clear_fbo is not None:
            bind_default_framebuffer(self.ctx)
            self._clear_fbo.release()  # its attachments are the G-buffer's, released with it
            self._clear_fbo = None

    def _shade_target(self, width: int, height: int, out: moderngl.Framebuffer) -> moderngl.Framebuffer:
        """Colour target of the lighting pass, on the G-buffer's depth (read only): ``out``'s
        own colour texture when it has one of this size (no copy afterwards; the copy cost
        0.45 ms alone, 0.9 ms within a frame, at 640x480 on llvmpipe), else the renderer's own
        texture, copied to ``out``."""
        depth = self._gbuf.depth_attachment
        colors = out.color_attachments
        if (
            len(colors) == 1
            and isinstance(colors[0], moderngl.Texture)
            and colors[0].size == (width, height)
            and colors[0].samples == 0
        ):
            for tex, fb in self._direct:
                if tex is colors[0] and fb.depth_attachment is depth:
                    return fb
            fb = self._on_gbuffer_depth(colors[0])
            # Newest first. The viewer alternates two targets; a few more are kept for other
            # callers. One whose texture was released since (the viewer's on a resize) goes:
            # GL keeps a released texture alive while a framebuffer holds it.
            released = [e for e in self._direct if isinstance(e[0].mglo, moderngl.InvalidObject)]
            live = [e for e in self._direct if not isinstance(e[0].mglo, moderngl.InvalidObject)]
            self._drop_direct(released + live[_DIRECT_TARGETS - 1 :])
            self._direct = [(colors[0], fb), *live[: _DIRECT_TARGETS - 1]]
            return fb
        if self._shade is None or self._shade.depth_attachment is not depth:
            self._release_own_shade()
            self._shade = self._on_gbuffer_depth(self.ctx.texture((width, height), 4, dtype="f4"))
        return self._shade

    def _on_gbuffer_depth(self, color: moderngl.Texture) -> moderngl.Framebuffer:
        """A framebuffer of ``color`` on the G-buffer's depth and stencil, both read only: the
        later passes' depth and stencil tests read what the G-buffer pass wrote (with the depth
        mask off, clear() leaves the depth too; clearing it would make the volumes' depth test
        cull nothing; moderngl never clears a stencil)."""
        depth = self._gbuf.depth_attachment
        fb = self.ctx.framebuffer([color], depth)
        fb.depth_mask = False
        self._stencil.attach(fb, depth)
        return fb

    def _release_own_shade(self) -> None:
        if self._shade is not None:
            bind_default_framebuffer(self.ctx)
            self._shade.color_attachments[0].release()
            self._shade.release()
            self._shade = None

    def _drop_direct(self, entries: list[tuple[moderngl.Texture, moderngl.Framebuffer]]) -> None:
        if entries:
            bind_default_framebuffer(self.ctx)
        for _, fb in entries:
            fb.release()  # the colour texture is the caller's

    def _release_shade(self) -> None:
        """The lighting targets: the renderer's own and those on callers' textures."""
        self._release_own_shade()
        self._drop_direct(self._direct)
        self._direct = []

    def _visibility_targets(self, n: int, width: int, height: int, depth) -> None:
        """Visibility targets on the G-buffer's depth and stencil (read only, for the tests)."""
        if len(self._vis) >= n and self._vis_depth is depth:
            return
        self._release_visibility()
        for _ in range(max(n, 1)):
            tex = self.ctx.texture((width, height), 4, dtype="f1")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._vis.append((self._on_gbuffer_depth(tex), tex))
        self._vis_depth = depth

    def _release_visibility(self) -> None:
        if self._vis:
            bind_default_framebuffer(self.ctx)
        for vfbo, tex in self._vis:
            vfbo.release()
            tex.release()
        self._vis = []
        self._vis_depth = None

    @staticmethod
    def _set(prog: moderngl.Program, name: str, value: object, write: bool = False) -> None:
        member = prog.get(name, None)  # (`name in prog` walks every member)
        if member is not None:
            if write:
                member.write(value)
            else:
                member.value = value

    def _target(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._fbo is None or self._fbo_size != (width, height):
            self._release_fbo("_fbo")
            color = self.ctx.texture((width, height), 4, dtype="f4")
            depth = self.ctx.depth_texture((width, height))
            self._fbo = self.ctx.framebuffer([color], depth)
            self._fbo_size = (width, height)
        return self._fbo

    def render(self, scene: Scene, width: int, height: int) -> np.ndarray:
        """Linear float32 (H, W, 3), row 0 at the top."""
        fbo = self._target(width, height)
        self.render_to(scene, fbo, width, height)
        data = np.frombuffer(fbo.read(components=3, dtype="f4"), dtype=np.float32)
        return np.ascontiguousarray(data.reshape(height, width, 3)[::-1])

    def _release_fbo(self, attr: str) -> None:
        fbo = getattr(self, attr)
        if fbo is None:
            return
        # Unbind first: creating a framebuffer later restores the bound one, and a deleted
        # binding would raise GL_INVALID_OPERATION there.
        bind_default_framebuffer(self.ctx)
        for a in (*fbo.color_attachments, fbo.depth_attachment):
            a.release()
        fbo.release()
        setattr(self, attr, None)

    def render_buffers(self, scene: Scene, width: int, height: int) -> dict[str, np.ndarray]:
        """For tests and the benchmark: "color" (H, W, 3), "object" (H, W) int index into
        scene.objects or -1, and "shadow" (L, H, W): each light's visibility mask (1 lit)."""
        out = {"color": self.render(scene, width, height)}
        gpos = np.frombuffer(self._gbuf.color_attachments[0].read(), dtype=np.float32)
        gpos = gpos.reshape(height, width, 4)[::-1]
        depth = np.frombuffer(self._gbuf.depth_attachment.read(), dtype=np.float32)
        background = depth.reshape(height, width)[::-1] >= 1.0  # (colour targets are not cleared)
        out["object"] = np.where(background, -1, np.round(gpos[..., 3])).astype(np.int32)
        saved = dataclasses.replace(self.options)
        masks = []
        try:
            for li in range(len(scene.lights)):
                self.options = dataclasses.replace(saved, debug="shadow", debug_light=li)
                masks.append(self.render(scene, width, height)[..., 0])
        finally:
            self.options = saved
        out["shadow"] = np.stack(masks) if masks else np.zeros((0, height, width), np.float32)
        return out

    def gpu_bytes_per_object(self) -> dict[str, int]:
        return dict(self.atlas.bytes_by_object)

    def release(self) -> None:
        for vao in self._vaos.values():
            vao.release()
        self._vaos.clear()
        self._release_fbo("_fbo")
        self._release_visibility()
        self._release_shade()
        self._release_clear_fbo()
        self._release_fbo("_gbuf")
        self._release_meshes()
        for b in (self._ubo_objects, self._ubo_slabs, self._ubo_lights):
            b.release()
        self.shaders.release()
        self.atlas.release()
