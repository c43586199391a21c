"""What the light-field frame's passes share: the texture units and their binding, uniform
setting, the full-screen vertex arrays, framebuffers on the G-buffer's depth, the draw counter
and the per-pass clock."""

from __future__ import annotations

import time
import weakref
from collections.abc import Iterable, Mapping
from enum import IntEnum

import moderngl
import numpy as np

from lightslab.gl.resources import check_made
from lightslab.gl.stencil import StencilGL
from lightslab.gl.units import SAMPLER_TARGETS, TextureUnits


class Unit(IntEnum):
    """Texture units of the light-field frame: one map, so no two passes claim one unit."""

    AMBIENT = 0
    """Field atlas: ambient (or the VQ ambient codebook)."""
    GEOMETRY = 1
    """Field atlas: geometry (or the VQ geometry codebook)."""
    GPOSITION = 2
    """G-buffer: world position and object index."""
    GNORMAL = 3
    """G-buffer: normal and slab."""
    GALBEDO = 4
    """G-buffer: albedo."""
    MESH_ALBEDO = 5
    """Albedo texture of a mesh part drawn into the G-buffer (``lf_meshes``)."""
    MESH_SHADOW = 6
    """The lights' shadow maps of the objects drawn as meshes (``lf_mesh_shadows``)."""
    MESH_SHADOW_DRAWS = 7
    """Their instances: (caster, tile)."""
    FIELD_SHADOW = 8
    """The lights' shadow maps of the fields (``lf_field_shadows``)."""
    FIELD_SHADOW_DRAWS = 9
    """Their instances: (object, light, face, tile)."""
    VOLUME_CORNERS = 10
    """The fields' k-DOP shadow volumes by corner (the occlusion pass)."""
    MESH_DRAWS = 11
    """The instances of the objects drawn as meshes into the G-buffer: object (``lf_meshes``)."""
    VQ_INDEX = 12
    """VQ atlas: block indices."""
    VQ_UNION = 13
    """VQ atlas: union coverage."""
    VOLUMES = 14
    """The fields' bound meshes (shadow volumes and proxies)."""
    PAIRS = 15
    """The occlusion pass's (light, occluder) pairs."""
    VISIBILITY = 16
    """First of the visibility targets (four lights each, up to ``MAX_VISIBILITY``)."""


MAX_VISIBILITY = 16
"""Visibility targets at most (64 lights); the device may allow fewer (texture units)."""


FRAME_UNITS = tuple(range(Unit.VISIBILITY + MAX_VISIBILITY))
"""The units a light-field frame may bind (``Unit``), and those between them."""


def samplers(prog: moderngl.Program) -> list[moderngl.Uniform]:
    """``prog``'s active sampler uniforms."""
    out = []
    for name in prog:
        member = prog[name]
        if isinstance(member, moderngl.Uniform) and member.gl_type in SAMPLER_TARGETS:
            out.append(member)
    return out


class PassUnits:
    """The frame's texture bindings: each pass binds the textures its programs read, and every
    other unit the frame bound is unbound first (``gl/units.py``: nothing of an earlier pass
    stays bound where the next program declares no sampler, such as a target it renders to).

    moderngl binds a texture it creates or writes to ``ctx.default_texture_unit`` (by default
    the last fragment unit, one of the visibility targets' here): that unit is moved past
    ``FRAME_UNITS`` where the device has units to spare, and unbound before each pass too."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.gl = TextureUnits(ctx)
        combined = int(ctx.info.get("GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS", 48))
        if ctx.default_texture_unit in FRAME_UNITS and combined > max(FRAME_UNITS) + 1:
            ctx.default_texture_unit = combined - 1
        self.bound: set[int] = set(FRAME_UNITS)
        """Units that may hold a texture (all of them until ``begin`` has unbound them)."""
        self._reads: dict[int, frozenset[int]] = {}

    def begin(self) -> None:
        """Start a frame: unbind every unit of the frame (other code may have bound any since
        the last frame: the viewer's, the raster renderer's)."""
        self.gl.unbind({*FRAME_UNITS, self.ctx.default_texture_unit})
        self.bound = set()

    def reads(self, prog: moderngl.Program) -> frozenset[int]:
        """The units ``prog``'s active samplers read, asked of the GL once per program (at its
        first pass, its samplers set): the renderer gives each active sampler one unit for
        good, so no query runs per frame (a glGet may stall a threaded driver)."""
        units = self._reads.get(prog.glo)
        if units is None:
            units = self._reads[prog.glo] = frozenset(int(m.value) for m in samplers(prog))
        return units

    def use(self, progs: Iterable[moderngl.Program], textures: Mapping[int, moderngl.Texture]) -> None:
        """Before a pass drawing with ``progs``: unbind what they do not read, then bind those
        of ``textures`` (unit -> texture) that they do."""
        reads = frozenset().union(*(self.reads(p) for p in progs))
        default = self.ctx.default_texture_unit
        self.gl.unbind((self.bound - reads) | ({default} - reads))
        self.bound &= reads
        for unit, tex in textures.items():
            if unit in reads:
                tex.use(unit)
                self.bound.add(unit)

    def forget(self, glos: set[int]) -> None:
        """Drop what is kept of these programs (by GL name) before they go."""
        for glo in glos:
            self._reads.pop(glo, None)


class DrawCounter:
    """GL draw and clear calls of a frame (``LightFieldRenderer.last_frame_stats``)."""

    def __init__(self) -> None:
        self.calls = 0
        self.mesh_calls = 0
        """Of ``calls``, those that draw the objects drawn as their meshes (``lf_meshes``,
        ``lf_mesh_shadows``): they grow with the close objects by design."""
        self.prep_ms = 0.0
        """CPU time of the frame's preparation before its first draw."""

    def add(self, n: int = 1, mesh: bool = False) -> None:
        self.calls += n
        if mesh:
            self.mesh_calls += n


def runs(*keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, counts) of the runs of equal rows in ``keys`` (equal-length arrays, sorted so
    that equal rows are together): a draw per run."""
    n = len(keys[0])
    change = np.zeros(max(n - 1, 0), dtype=bool)
    for k in keys:
        change |= k[1:] != k[:-1]
    starts = np.flatnonzero(np.r_[n > 0, change])
    return starts, np.diff(np.r_[starts, n])


DRAW_WIDTH = 4096
"""Texels per row of the instanced passes' instance textures (shaders/draw_rows.glsl): one
per instance, an object drawn as its mesh, a (caster, tile) of the mesh shadows, an (object,
light, face) of the fields' maps, a tile cleared."""


def row_texture(ctx: moderngl.Context, old: moderngl.Texture | None, texels: np.ndarray, width: int,
                headroom: int = 1) -> moderngl.Texture:  # fmt: skip
    """An RGBA32F texture of ``texels`` ((n, 4), ``width`` a row, nearest filtering): ``old``
    rewritten when it is tall enough, else a new one ``headroom`` times the rows needed (the
    old one released once the new one is made: one the device refuses leaves ``old`` as it
    was, ``check_made``)."""
    rows = max(1, -(-len(texels) // width))
    if old is None or old.size[1] < rows or old.size[0] != width:
        new = ctx.texture((width, headroom * rows), 4, dtype="f4")
        check_made(ctx, f"a {width}x{headroom * rows} texture of draw rows", (new,), "; draw fewer objects")
        if old is not None:
            old.release()
        old = new
        old.filter = (moderngl.NEAREST, moderngl.NEAREST)
    # the whole rows straight from the texels (no padded copy of them all), the last one padded
    texels = np.ascontiguousarray(texels, dtype=np.float32).reshape(-1, 4)
    full = len(texels) // width
    if full:
        old.write(texels[: full * width], viewport=(0, 0, width, full))
    if full < rows:
        last = np.zeros((width, 4), dtype=np.float32)
        last[: len(texels) - full * width] = texels[full * width :]
        old.write(last, viewport=(0, full, width, 1))
    return old


_HELD: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Per program, the value each uniform was last given through ``set_uniform``."""
_KEPT_TYPES = (int, float, bool, tuple, bytes)


def set_uniform(prog: moderngl.Program, name: str, value: object, write: bool = False) -> None:
    """Set ``name`` on ``prog`` when the program has it (the compiler drops unused ones),
    unless it holds that value already: the renderer sets its programs' uniforms through
    here alone, so what each holds is known, and a uniform a frame does not change costs no
    GL call."""
    held = _HELD.get(prog)
    if held is None:
        held = _HELD[prog] = {}
    last = held.get(name, held)  # (held itself: nothing kept)
    if last is not held and type(last) is type(value) and last == value:
        return
    member = prog.get(name, None)  # (`name in prog` walks every member)
    if member is not None:
        if write:
            member.write(value)
        else:
            member.value = value
    if isinstance(value, _KEPT_TYPES):
        held[name] = value
    else:
        held.pop(name, None)


class ProgramVaos:
    """One attribute-less vertex array per program, kept: full-screen triangles, or vertices
    pulled by index from an index buffer of ``indices`` (32-bit) when they are given, which
    it owns (``release`` releases it with the vertex arrays)."""

    def __init__(self, ctx: moderngl.Context, indices: np.ndarray | None = None) -> None:
        self.ctx = ctx
        self.index_buffer = None
        if indices is not None:
            data = np.asarray(indices, dtype=np.int32)
            self.index_buffer = ctx.buffer(data.tobytes() if len(data) else b"\0" * 4)
        self._vaos: dict[int, moderngl.VertexArray] = {}

    def get(self, prog: moderngl.Program) -> moderngl.VertexArray:
        vao = self._vaos.get(prog.glo)
        if vao is None:
            if self.index_buffer is None:
                vao = self.ctx.vertex_array(prog, [])
            else:
                vao = self.ctx.vertex_array(prog, [], index_buffer=self.index_buffer, index_element_size=4)
            self._vaos[prog.glo] = vao
        return vao

    def drop(self, glos: set[int]) -> None:
        """Release the vertex arrays of these programs (by GL name)."""
        for glo in [g for g in self._vaos if g in glos]:
            self._vaos.pop(glo).release()

    def release(self) -> None:
        for vao in self._vaos.values():
            vao.release()
        self._vaos.clear()
        if self.index_buffer is not None:
            self.index_buffer.release()
            self.index_buffer = None


class BoxStream:
    """Boxes drawn without instancing, as one vertex stream: index p * rows + v for box p and
    index v of the boxes' one ``topology`` (indices into a box's ``rows`` distinct rows), so
    llvmpipe processes a draw's boxes as one stream (an instance costs it more than a box's
    vertices). The index buffer is made for at least the boxes asked for, grown by doubling."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self._vaos: ProgramVaos | None = None
        self._capacity = 0
        self._key = b""

    def vao(
        self, prog: moderngl.Program, topology: np.ndarray, rows: int, boxes: int
    ) -> moderngl.VertexArray:
        topo = np.asarray(topology, dtype=np.int64)
        key = topo.tobytes() + int(rows).to_bytes(4, "little")
        if self._vaos is None or self._capacity < boxes or self._key != key:
            capacity = max(boxes, 2 * self._capacity, 256)
            self.release()
            self._vaos = ProgramVaos(
                self.ctx, (np.arange(capacity)[:, None] * rows + topo[None, :]).reshape(-1)
            )
            self._capacity, self._key = capacity, key
        return self._vaos.get(prog)

    def drop(self, glos: set[int]) -> None:
        if self._vaos is not None:
            self._vaos.drop(glos)

    def release(self) -> None:
        if self._vaos is not None:
            self._vaos.release()
            self._vaos = None
        self._capacity = 0


def on_depth(
    ctx: moderngl.Context,
    stencil: StencilGL,
    color: moderngl.Texture | list[moderngl.Texture],
    depth: moderngl.Texture,
) -> moderngl.Framebuffer:
    """A framebuffer of ``color`` on the G-buffer's depth and stencil, both read only: the
    later passes' depth and stencil tests read what the G-buffer pass wrote (with the depth
    mask off, clear() leaves the depth too; clearing it would make the volumes' depth test
    cull nothing; moderngl never clears a stencil)."""
    fb = ctx.framebuffer(color if isinstance(color, list) else [color], depth)
    fb.depth_mask = False
    stencil.attach(fb, depth)
    return fb


class PassClock:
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
