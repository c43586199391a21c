"""The offline half of the method: bake each object's ambient, diffuse, depth and normal fields.

docs/METHOD.md §4, with the slab parameterization of ``bake.slab`` (camera plane at infinity).
For every baked slab and every camera-plane sample (slope (u, v)) the object is rendered alone,
in object space, through an orthographic projection sheared along that slope onto the
focal-plane window (``shaders/bake.vert``). One pass with two float colour targets writes
albedo + hit flag and (zn, D, octahedral normal) (``shaders/bake.frag``).

Batching: one instanced draw per mesh part renders many camera-plane samples at once, each
instance (``gl_InstanceID`` → uv sample) into its own tile of a 2D atlas of
(N_st · supersample)² texel tiles, clipped to its tile with ``gl_ClipDistance``. A slab is
split into several batches only when its atlas would exceed the GL size limits or
``memory_budget``; each batch is read back once.

Supersampling (prefiltering) renders ss × ss samples per focal-plane texel; a second pass
(``shaders/bake_resolve.frag``, mirrored by ``resolve_supersamples``) box-filters them on the
GPU, so only focal-resolution texels are read back: coverage = fraction of samples that hit; albedo, normal and D = means over the
hits only (a miss has no colour; averaging it in would darken silhouettes twice, once through
coverage and once through the colour). Depth = mean over the *front cluster*: the hits within
``DEPTH_CLUSTER_TEXELS`` focal-plane texels (in A) of the nearest hit. The plain mean of all
hits would put a point in mid-air where a texel straddles a depth jump (an ear in front of the
head: the mean lies between them and casts shadows where nothing is); the plain nearest hit
is on a surface but biased toward the viewer on every slanted surface (it is the texel's near
corner, not its centre). The front-cluster mean is on the front surface and unbiased on smooth
surfaces. With supersample = 1 every value is the exact sample at the texel centre.

Misses keep coverage 0 and get the albedo of their hit neighbours in (s, t), ``DILATE_RINGS``
rings deep, so that bilinear lookups near silhouettes do not pull in black (docs/SLAB.md); then
``quantize_fields`` packs the uint16 layout of ``bake.fields.SlabFields`` in NumPy.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.bake.bake_progress import NOTE_EACH_SHARED, ProgressBar, summary
from lightslab.bake.fields import BYTES_PER_RAY, ObjectFields, SlabFields
from lightslab.bake.sharing import object_identity, share_equal_geometry
from lightslab.core import slab as S
from lightslab.core.color import srgb_encode
from lightslab.core.errors import GLLimitError, LightslabError, SceneError
from lightslab.core.hull import dop_extents
from lightslab.core.mesh import MeshPart, ObjectMesh
from lightslab.core.scene import SLAB_NAMES, ObjectDesc, Scene
from lightslab.gl.context import gl_limits, headless_context
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache

__all__ = [
    "BAKE_MEMORY_BUDGET",
    "DEFAULT_SUPERSAMPLE",
    "DEPTH_CLUSTER_TEXELS",
    "DILATE_RINGS",
    "ProgressFn",
    "bake_object",
    "bake_scene",
    "dilate_albedo",
    "quantize_fields",
    "resolve_supersamples",
]

BAKE_MEMORY_BUDGET = 256 * 2**20
"""Bytes of render targets (two RGBA32F colour + depth, 36 B/texel) one batch may use."""

DEFAULT_SUPERSAMPLE = 2
"""Samples per side per focal-plane texel in ``bake_scene`` (``bake_object`` defaults to 1)."""

DEPTH_CLUSTER_TEXELS = 2.0
"""Depth of the front cluster in focal-plane texels (see the module docstring)."""

DILATE_RINGS = 2
"""Rings of missed texels around a silhouette that get their hit neighbours' albedo."""

_TARGET_BYTES_PER_TEXEL = 2 * 16 + 4 + 2 * 16  # samples + depth, resolved (upper bound)
_FLOATS_PER_VERTEX = 11
_GL_CLIP_DISTANCE0 = 0x3000  # moderngl has no flag for it: glEnable through enable_direct  # position 3, normal 3, texcoord 2, colour 3

ProgressFn = Callable[[str, int, int], None]
"""``progress(slab_name, done, total)``: camera-plane samples of that slab done so far."""


# --------------------------------------------------------------------------- NumPy stages


@dataclass
class _Resolved:
    """Float fields of some tiles at the focal resolution (before quantisation)."""

    albedo: np.ndarray  # (..., N, N, 3) linear, mean over hits
    coverage: np.ndarray  # (..., N, N) fraction of samples that hit
    zn: np.ndarray  # (..., N, N) normalised depth, +1 where nothing was hit
    diffuse: np.ndarray  # (..., N, N) D
    octa: np.ndarray  # (..., N, N, 2) octahedral normal, 0 where nothing was hit


def resolve_supersamples(
    albedo_hit: np.ndarray, geometry: np.ndarray, ss: int, cluster_zn: float
) -> _Resolved:
    """NumPy mirror of ``shaders/bake_resolve.frag`` (which the bake uses; this is for tests).

    Box-filters (..., H·ss, W·ss, 4) samples, indexed [..., row, column, channel], down to
    (..., H, W) texels: ``albedo_hit`` = (r, g, b, hit flag) and ``geometry`` = (zn, D, oct x,
    oct y) as ``bake.frag`` writes them; ``cluster_zn`` is the depth of the front cluster.
    """
    lead = albedo_hit.shape[:-3]
    rows, cols = albedo_hit.shape[-3] // ss, albedo_hit.shape[-2] // ss
    k = len(lead)

    def blocks(a: np.ndarray) -> np.ndarray:  # -> (..., H, W, ss*ss, C)
        b = a.reshape(*lead, rows, ss, cols, ss, a.shape[-1]).astype(np.float64)
        b = b.transpose(*range(k), k, k + 2, k + 1, k + 3, k + 4)
        return b.reshape(*lead, rows, cols, ss * ss, a.shape[-1])

    ab, gb = blocks(albedo_hit), blocks(geometry)
    h = ab[..., 3] > 0.5
    count = h.sum(axis=-1)
    any_hit = count > 0
    safe = np.maximum(count, 1)
    albedo = (ab[..., :3] * h[..., None]).sum(axis=-2) / safe[..., None]
    diffuse = (gb[..., 1] * h).sum(axis=-1) / safe
    z = np.where(h, gb[..., 0], np.inf)
    front = h & (z <= z.min(axis=-1, keepdims=True) + cluster_zn)
    zn = np.where(any_hit, (gb[..., 0] * front).sum(axis=-1) / np.maximum(front.sum(-1), 1), 1.0)
    decoded = S.oct_decode(gb[..., 2:4])
    normal = (decoded * h[..., None]).sum(axis=-2)
    front_normal = (decoded * front[..., None]).sum(axis=-2)
    cancel = np.linalg.norm(normal, axis=-1) <= 1e-3 * count
    normal = np.where(cancel[..., None], front_normal, normal)
    length = np.linalg.norm(normal, axis=-1, keepdims=True)
    normal = np.where(length > 0, normal / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return _Resolved(
        albedo=np.where(any_hit[..., None], albedo, 0.0),
        coverage=count / float(ss * ss),
        zn=zn,
        diffuse=np.where(any_hit, diffuse, 0.0),
        octa=np.where(any_hit[..., None], S.oct_encode(normal), 0.0),
    )


def dilate_albedo(albedo: np.ndarray, coverage: np.ndarray, rings: int = DILATE_RINGS) -> None:
    """Give missed texels the mean albedo of their filled 8-neighbours in (s, t), in place.

    Arrays are (..., N, N, 3) and (..., N, N); each ring fills the texels next to the filled
    ones, so ``rings`` = 2 covers the footprint of a bilinear lookup with a texel to spare.
    """
    filled = coverage > 0
    for _ in range(rings):
        if filled.all() or not filled.any():
            return
        pad_a = np.pad(albedo * filled[..., None], [(0, 0)] * (albedo.ndim - 3) + [(1, 1)] * 2 + [(0, 0)])
        pad_w = np.pad(filled.astype(np.float32), [(0, 0)] * (filled.ndim - 2) + [(1, 1)] * 2)
        n0, n1 = filled.shape[-2:]
        acc = np.zeros_like(albedo)
        wsum = np.zeros(filled.shape, dtype=np.float32)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dx == 1 and dy == 1:
                    continue
                acc += pad_a[..., dy : dy + n0, dx : dx + n1, :]
                wsum += pad_w[..., dy : dy + n0, dx : dx + n1]
        grow = ~filled & (wsum > 0)
        albedo[grow] = acc[grow] / wsum[grow][:, None]
        filled = filled | grow


def quantize_fields(r: _Resolved) -> tuple[np.ndarray, np.ndarray]:
    """(ambient uint16, geometry uint16) in the layout of ``bake.fields.SlabFields``.

    The albedo gets 16 bits: 8-bit sRGB steps are ~1 % of a bright albedo, which alone costs
    0.0048 mean FLIP on the demo's exact image (16 bits: 0.00004)."""
    ambient = np.empty(r.coverage.shape + (4,), dtype=np.uint16)
    ambient[..., :3] = np.round(
        srgb_encode(np.clip(np.asarray(r.albedo, dtype=np.float64), 0.0, 1.0)) * 65535.0
    )
    ambient[..., 3] = np.round(np.clip(r.coverage, 0.0, 1.0) * 65535.0)
    geometry = np.empty(r.coverage.shape + (4,), dtype=np.uint16)
    hit = r.coverage > 0
    geometry[..., 0] = np.where(hit, S.zn_to_unorm16(r.zn), 65535)
    octa = np.where(hit[..., None], np.clip(r.octa, -1.0, 1.0), 0.0)
    geometry[..., 1:3] = np.round((octa + 1.0) * 0.5 * 65535.0)
    geometry[..., 3] = np.round(np.where(hit, np.clip(r.diffuse, 0.0, 1.0), 0.0) * 65535.0)
    return ambient, geometry


# --------------------------------------------------------------------------- GL side


@dataclass(frozen=True)
class _Layout:
    """How the N_uv² tiles of a slab are split into atlases."""

    tile_px: int
    columns: int
    rows: int
    per_batch: int

    @property
    def size(self) -> tuple[int, int]:
        return self.columns * self.tile_px, self.rows * self.tile_px


def _layout(n_tiles: int, tile_px: int, limits, budget: int) -> _Layout:
    edge = min(limits.max_texture_size, limits.max_renderbuffer_size)
    if tile_px > edge:
        which = (
            "GL_MAX_TEXTURE_SIZE"
            if limits.max_texture_size <= limits.max_renderbuffer_size
            else "GL_MAX_RENDERBUFFER_SIZE"
        )
        raise GLLimitError(
            f"bake: a focal-plane tile of st × supersample = {tile_px} texels exceeds "
            f"{which} = {edge}; lower st or supersample"
        )
    fit = edge // tile_px
    by_memory = max(1, budget // (_TARGET_BYTES_PER_TEXEL * tile_px * tile_px))
    per_batch = max(1, min(n_tiles, fit * fit, by_memory))
    columns = min(per_batch, fit, max(1, math.ceil(math.sqrt(per_batch))))
    rows = math.ceil(per_batch / columns)
    per_batch = min(per_batch, columns * rows)
    return _Layout(tile_px=tile_px, columns=columns, rows=rows, per_batch=per_batch)


class _GpuPart:
    """One mesh part on the GPU: interleaved vertices, indices, base-colour texture."""

    def __init__(
        self, ctx: moderngl.Context, program: moderngl.Program, part: MeshPart, center: np.ndarray
    ) -> None:
        n = len(part.positions)
        data = np.empty((n, _FLOATS_PER_VERTEX), dtype=np.float32)
        # Relative to the box centre, in float64: the shader then never subtracts two large
        # float32 numbers (it gets c = 0).
        data[:, 0:3] = part.positions.astype(np.float64) - center
        data[:, 3:6] = part.normals
        data[:, 6:8] = 0.0 if part.uvs is None else part.uvs
        data[:, 8:11] = part.colors
        self.vbo = ctx.buffer(data.tobytes())
        self.ibo = ctx.buffer(np.ascontiguousarray(part.faces, dtype=np.uint32).tobytes())
        self.vao = ctx.vertex_array(
            program,
            [(self.vbo, "3f 3f 2f 3f", "in_position", "in_normal", "in_texcoord", "in_color")],
            index_buffer=self.ibo,
            index_element_size=4,
        )
        tex = part.texture if part.texture is not None and part.uvs is not None else None
        if tex is None:
            self.texture = ctx.texture((1, 1), 3, np.ones(3, dtype=np.float32).tobytes(), dtype="f4")
            self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        else:
            h, w = tex.shape[:2]
            self.texture = ctx.texture((w, h), 3, np.ascontiguousarray(tex, np.float16).tobytes(), dtype="f2")
            self.texture.build_mipmaps()
            self.texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            self.texture.anisotropy = 8.0
        self.texture.repeat_x = self.texture.repeat_y = True

    def release(self) -> None:
        for obj in (self.vao, self.ibo, self.vbo, self.texture):
            obj.release()


class _Targets:
    """The sample atlas (two RGBA32F colour textures + depth) and its resolved copy."""

    def __init__(self, ctx: moderngl.Context, layout: _Layout, ss: int) -> None:
        self.size = layout.size
        self.resolved_size = (self.size[0] // ss, self.size[1] // ss)
        self.albedo = ctx.texture(self.size, 4, dtype="f4")
        self.geometry = ctx.texture(self.size, 4, dtype="f4")
        for tex in (self.albedo, self.geometry):
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.depth = ctx.depth_renderbuffer(self.size)
        self.out_albedo = ctx.renderbuffer(self.resolved_size, 4, dtype="f4")
        self.out_geometry = ctx.renderbuffer(self.resolved_size, 4, dtype="f4")
        w, h = self.size
        check_made(
            ctx,
            f"the bake's {w}x{h} sample atlas",
            (self.albedo, self.geometry, self.depth, self.out_albedo, self.out_geometry),
            "; bake with a smaller --st or --uv, or --supersample 1",
        )
        self.fbo = ctx.framebuffer([self.albedo, self.geometry], self.depth)
        self.out_fbo = ctx.framebuffer([self.out_albedo, self.out_geometry])

    def read(self, attachment: int) -> np.ndarray:
        """(H, W, 4) float32 of a resolved target, row 0 = bottom = t texel 0."""
        w, h = self.resolved_size
        raw = self.out_fbo.read(components=4, dtype="f4", attachment=attachment)
        return np.frombuffer(raw, dtype=np.float32).reshape(h, w, 4)

    def release(self) -> None:
        for obj in (
            self.out_fbo,
            self.out_albedo,
            self.out_geometry,
            self.fbo,
            self.albedo,
            self.geometry,
            self.depth,
        ):
            obj.release()


def _slab_index(name) -> int:
    if isinstance(name, int | np.integer) and 0 <= int(name) < len(SLAB_NAMES):
        return int(name)
    if name in SLAB_NAMES:
        return SLAB_NAMES.index(name)
    raise LightslabError(f"bake: slab {name!r}: expected one of {list(SLAB_NAMES)} or 0..5")


def _check_int(what: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < minimum:
        raise LightslabError(f"bake: {what} = {value!r}: expected an integer >= {minimum}")
    return int(value)


def _available_memory() -> int | None:
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(name: str, field_bytes: int) -> None:
    """Refuse a bake whose fields would not fit in half the memory available now (the arrays
    are held, then written and mapped again): better a message than a killed process."""
    free = _available_memory()
    if free is not None and field_bytes > free // 2:
        raise LightslabError(
            f"bake: object {name!r} needs {field_bytes / 2**20:,.0f} MiB of fields, more than half the "
            f"{free / 2**20:,.0f} MiB of memory available: lower --uv/--st or bake fewer slabs"
        )


def _tiles_to_fields(img: np.ndarray, layout: _Layout, count: int, n_st: int) -> np.ndarray:
    """(H, W, 4) resolved atlas (row 0 = t texel 0) -> (count, js, jt, 4)."""
    t = n_st
    a = img.reshape(layout.rows, t, layout.columns, t, 4).transpose(0, 2, 3, 1, 4)
    return a.reshape(layout.rows * layout.columns, t, t, 4)[:count]


def bake_object(
    ctx: moderngl.Context,
    obj: ObjectDesc,
    mesh: ObjectMesh,
    *,
    uv: int | None = None,
    st: int | None = None,
    slabs: Iterable[str | int] | None = None,
    slab_st: dict[int, int] | None = None,
    supersample: int = 1,
    progress: ProgressFn | None = None,
    memory_budget: int = BAKE_MEMORY_BUDGET,
) -> ObjectFields:
    """Bake the fields of one object (its mesh in object space; placement plays no part).

    ``uv``, ``st`` and ``slabs`` default to ``obj.bake``; ``slabs`` are names from
    ``SLAB_NAMES`` or indices. ``slab_st`` (slab index -> st) gives slabs their own focal-plane
    resolution; by default ``obj.bake.resolutions(st)`` (its ``slab_st`` unless ``st`` is given). Raises GLLimitError
    (naming the limit) when a tile does not fit the device, LightslabError for a bad
    resolution.
    """
    start = time.perf_counter()
    n_uv = _check_int("uv", obj.bake.uv if uv is None else uv, 2)
    n_st = _check_int("st", obj.bake.st if st is None else st, 1)
    ss = _check_int("supersample", supersample, 1)
    slab_ids = sorted({_slab_index(k) for k in (obj.bake.slabs if slabs is None else slabs)})
    if slab_st is None:
        slab_st = obj.bake.resolutions(st)
    st_of = {k: _check_int(f"st of slab {SLAB_NAMES[k]}", slab_st.get(k, n_st), 1) for k in slab_ids}
    limits = gl_limits(ctx)
    for value, name in (
        (limits.max_draw_buffers, "GL_MAX_DRAW_BUFFERS"),
        (limits.max_color_attachments, "GL_MAX_COLOR_ATTACHMENTS"),
    ):
        if value < 2:
            raise GLLimitError(f"bake: needs 2 colour targets, {name} = {value}")
    layouts = {
        t: _layout(n_uv * n_uv, t * ss, limits, int(memory_budget)) for t in sorted(set(st_of.values()))
    }
    _check_memory(obj.name, sum(n_uv * n_uv * t * t for t in st_of.values()) * BYTES_PER_RAY)
    center, half = S.padded_box(mesh.bounds)
    fields = ObjectFields(
        hull=dop_extents(mesh.merged()[0]),
        name=obj.name,
        mesh_hash=mesh.content_hash,
        box_center=center,
        box_half=half,
        uv=n_uv,
        st=n_st,
        supersample=ss,
    )
    cache = ShaderCache(ctx)
    parts: list[_GpuPart] = []
    targets: _Targets | None = None
    resolve_vao: moderngl.VertexArray | None = None
    previous_fbo = ctx.fbo
    try:
        program = cache.program(vertex="bake.vert", fragment="bake.frag")
        resolve = cache.program(vertex="fullscreen_triangle.vert", fragment="bake_resolve.frag")
        parts = [_GpuPart(ctx, program, p, center) for p in mesh.parts if len(p.faces)]
        resolve_vao = ctx.vertex_array(resolve, [])
        resolve["u_albedo"].value = 0
        resolve["u_geometry"].value = 1
        resolve["u_ss"].value = ss
        program["u_center"].value = (0.0, 0.0, 0.0)  # vertices are uploaded relative to it
        program["u_half"].value = tuple(float(x) for x in half)
        program["u_n_uv"].value = n_uv
        program["u_texture"].value = 0
        for t, layout in layouts.items():  # slabs of one resolution share their targets
            if targets is not None:  # (rebound first: a new framebuffer restores the bound one)
                if previous_fbo is not None:
                    previous_fbo.use()
                targets.release()
                targets = None
            targets = _Targets(ctx, layout, ss)
            program["u_columns"].value = layout.columns
            program["u_tile_scale"].value = (1.0 / layout.columns, 1.0 / layout.rows)
            for k in slab_ids:
                if st_of[k] == t:
                    fields.slabs[k] = _bake_slab(
                        ctx, program, resolve_vao, parts, targets, layout, k, n_uv, t, half, progress
                    )
        fields.slabs = dict(sorted(fields.slabs.items()))
    finally:
        if resolve_vao is not None:
            resolve_vao.release()
        for plane in range(4):
            ctx.disable_direct(_GL_CLIP_DISTANCE0 + plane)
        if targets is not None:
            targets.release()
        for p in parts:
            p.release()
        cache.release()
        if previous_fbo is not None:
            previous_fbo.use()
    fields.bake_seconds = time.perf_counter() - start
    return fields


def _bake_slab(
    ctx: moderngl.Context,
    program: moderngl.Program,
    resolve_vao: moderngl.VertexArray,
    parts: Sequence[_GpuPart],
    targets: _Targets,
    layout: _Layout,
    k: int,
    n_uv: int,
    n_st: int,
    half: np.ndarray,
    progress: ProgressFn | None,
) -> SlabFields:
    n_tiles = n_uv * n_uv
    footprint = float(S.texel_footprint(half, k, n_st))
    resolve_vao.program["u_cluster_zn"].value = (
        DEPTH_CLUSTER_TEXELS * footprint / float(S.slab_depth_half(k, half))
    )
    program["u_slab"].value = k
    albedo_parts: list[np.ndarray] = []
    geometry_parts: list[np.ndarray] = []
    for first in range(0, n_tiles, layout.per_batch):
        count = min(layout.per_batch, n_tiles - first)
        program["u_first_sample"].value = first
        # 1. every uv sample of the batch into its tile, ss x ss samples per texel
        targets.fbo.use()
        targets.fbo.viewport = (0, 0, *targets.size)
        ctx.enable_only(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        for plane in range(4):
            ctx.enable_direct(_GL_CLIP_DISTANCE0 + plane)
        targets.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for part in parts:
            part.texture.use(location=0)
            part.vao.render(moderngl.TRIANGLES, instances=count)
        for plane in range(4):
            ctx.disable_direct(_GL_CLIP_DISTANCE0 + plane)
        # 2. resolve to focal resolution on the GPU, one read back per target
        ctx.enable_only(moderngl.NOTHING)
        targets.out_fbo.use()
        targets.out_fbo.viewport = (0, 0, *targets.resolved_size)
        targets.albedo.use(location=0)
        targets.geometry.use(location=1)
        resolve_vao.render(moderngl.TRIANGLES, vertices=3)
        albedo_parts.append(_tiles_to_fields(targets.read(0), layout, count, n_st))
        geometry_parts.append(_tiles_to_fields(targets.read(1), layout, count, n_st))
        if progress is not None:
            progress(SLAB_NAMES[k], first + count, n_tiles)
    a = np.concatenate(albedo_parts)
    g = np.concatenate(geometry_parts)
    r = _Resolved(albedo=a[..., :3], coverage=a[..., 3], zn=g[..., 0], diffuse=g[..., 1], octa=g[..., 2:4])
    dilate_albedo(r.albedo, r.coverage)
    ambient, geometry = quantize_fields(r)
    shape = (n_uv, n_uv, n_st, n_st, 4)
    return SlabFields(slab=k, ambient=ambient.reshape(shape), geometry=geometry.reshape(shape))


# --------------------------------------------------------------------------- whole scenes


def bake_scene(
    scene: Scene,
    *,
    objects: Iterable[str] | None = None,
    uv: int | None = None,
    st: int | None = None,
    supersample: int | None = None,
    ctx: moderngl.Context | None = None,
    progress: bool = True,
    summary_table: bool = True,
) -> dict[str, ObjectFields]:
    """Fields of every object of ``scene`` (or of the named ``objects``), by object name.

    ``uv``/``st`` override each object's ``[objects.bake]`` settings; ``supersample`` defaults
    to ``DEFAULT_SUPERSAMPLE``. Objects with the same mesh content (geometry and material) and
    the same bake settings are baked once and share the arrays (two identical arms). A mesh of
    one uniform colour is baked white and gets its colour as ``ObjectFields.tint``, so objects
    of one geometry in any uniform colours share one bake; a textured or vertex-coloured mesh
    is baked with its ``albedo`` key at 1, the key its tint, so its objects in any albedo share
    one bake; different bakes share identical geometry arrays (``bake.sharing``). With ``progress`` a
    bar and, with ``summary_table``, a table (object, rays, raw bytes, bake seconds) go to
    stderr.
    """
    names = [o.name for o in scene.objects]
    if objects is not None:
        wanted = list(objects)
        for name in wanted:
            if name not in names:
                raise SceneError(
                    str(scene.path or "<scene>"), "objects", f"an object name (one of {names}), got {name!r}"
                )
        chosen = [o for o in scene.objects if o.name in set(wanted)]
    else:
        chosen = list(scene.objects)
    ss = DEFAULT_SUPERSAMPLE if supersample is None else supersample
    ctx = ctx or headless_context()
    bar = ProgressBar(sys.stderr) if progress else None
    done: dict[tuple, ObjectFields] = {}
    geometry_done: dict[tuple, ObjectFields] = {}
    out: dict[str, ObjectFields] = {}
    rows: list[tuple[str, int, int, float, str | None]] = []
    for obj in chosen:
        n_uv = obj.bake.uv if uv is None else uv
        n_st = obj.bake.st if st is None else st
        slab_ids = tuple(sorted({_slab_index(k) for k in obj.bake.slabs}))
        slab_st = obj.bake.resolutions(st)
        ident = object_identity(obj)  # baked white or with its albedo at 1, which is the tint
        key = (ident.hash, n_uv, n_st, slab_ids, ss, tuple(sorted(slab_st.items())))
        shared = done[key].name if key in done else None
        if shared is not None:
            first = done[key]  # same arrays, own dict: editing one object's slabs spares the other
            out[obj.name] = dataclasses.replace(
                first, name=obj.name, slabs=dict(first.slabs), bake_seconds=0.0, tint=ident.tint
            )
            if bar is not None and len(chosen) <= NOTE_EACH_SHARED:
                bar.note(f"bake {obj.name}: same mesh and settings as {shared}, shared")
        else:
            if bar is not None:
                bar.start(obj.name)
            fields = bake_object(
                ctx,
                obj,
                ident.mesh,
                uv=n_uv,
                st=n_st,
                slabs=slab_ids,
                slab_st=slab_st,
                supersample=ss,
                progress=bar,
            )
            fields.tint = ident.tint
            geo_key = (ident.geometry, *key[1:])
            share_equal_geometry(fields, geometry_done.get(geo_key))
            geometry_done.setdefault(geo_key, fields)
            done[key] = out[obj.name] = fields
        f = out[obj.name]
        rows.append((obj.name, f.ray_count, f.raw_bytes, f.bake_seconds, shared))
    if bar is not None and summary_table:
        bar.note(summary(rows))
    return out
