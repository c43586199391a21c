"""Pass 1 of the light-field frame, the G-buffer: every object's proxy (its convex bound)
drawn with the eye-ray lookup (``lightfield.vert``, ``lf_gbuffer.frag``), the nearest surface
per pixel written with its object's stencil code.

Also here: the objects' bound meshes on the GPU (``BoundMeshes``), which the G-buffer draws as
proxies and the occlusion pass extrudes into shadow volumes, and the stencil codes.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render.lf_common import ProgramVaos, Unit

VOLUME_WIDTH = 1024
"""Texels per row of the volume-mesh texture (two per vertex: corner, normal)."""

STENCIL_BACKGROUND = 0
"""Stencil of a pixel with no surface after the G-buffer pass. A surface's is its object's
code (``stencil_codes``), whose top two bits are its lighting class when the lighting is
split in two draws (``ShadingPass.draws``)."""


STENCIL_CLASS_MASK, STENCIL_SKIP, STENCIL_LOOKUP = 0xC0, 0x80, 0x40
"""Lighting classes in the stencil: a surface lit without the self-shadow lookup (its object
cannot shadow itself, ``lf_geometry.no_self_shadow``); any other surface."""


def _antichain(bits: int) -> list[int]:
    """Every ``bits``-bit value with half its bits set: none has its set bits within another's."""
    return [sum(1 << b for b in c) for c in itertools.combinations(range(bits), bits // 2)]


_CODES_ONE_CLASS = _antichain(8)  # 70


_CODES_PER_CLASS = _antichain(6)  # 20 under each class's two bits


def stencil_codes(no_self: np.ndarray, split: bool) -> tuple[np.ndarray, np.ndarray]:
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


@dataclass
class Meshes:
    """The scene's bound meshes as drawn (``BoundMeshes.bind``): indexed, an object's indices at
    ``j * stride`` in the index buffer."""

    rows: int
    """Texture rows per object (u_volume_verts)."""
    stride: int
    """Indices per object in the index buffer."""
    proxy: list[int]
    """Per object, the indices of its triangles (the G-buffer proxy; they come first)."""
    volume: list[int]
    """Per object, all its indices (triangles and edge quads: the shadow volume)."""


class BoundMeshes:
    """The scene's objects' bound meshes in a texture and an index buffer (``bound_mesh.glsl``
    pulls them by object and index), and each program's vertex array on that index buffer."""

    def __init__(self, ctx: moderngl.Context, volumes: dict[str, tuple[np.ndarray, np.ndarray, int]]):
        self.ctx = ctx
        self.volumes = volumes
        """name -> (distinct rows, indices, how many indices are its triangles: they come first)."""
        self.meshes: Meshes | None = None
        self._tex: moderngl.Texture | None = None
        self._ibo: moderngl.Buffer | None = None
        self._key: tuple[str, ...] = ()
        self._vaos: ProgramVaos | None = None

    def bind(self, scene: Scene) -> Meshes:
        """Bind the bound meshes of the scene's objects: their distinct rows in the texture
        (shorter lists end in repeats of their last row), their indices in the index buffer of
        ``vao``; both, and their layout, made once per set of objects."""
        key = tuple(o.name for o in scene.objects)
        if self._tex is None or self.meshes is None or key != self._key:
            meshes = [self.volumes[name] for name in key]
            n = max(len(rows) for rows, _, _ in meshes)
            stride = max(len(index) for _, index, _ in meshes)
            rows = np.concatenate(
                [np.concatenate([m, np.repeat(m[-1:], n - len(m), axis=0)]) for m, _, _ in meshes]
            )
            texels = np.zeros((-(-2 * len(rows) // VOLUME_WIDTH) * VOLUME_WIDTH, 4), dtype=np.float32)
            texels[0 : 2 * len(rows) : 2, :3] = rows[:, :3]
            texels[1 : 2 * len(rows) : 2, :3] = rows[:, 3:]
            index = np.concatenate([np.pad(i, (0, stride - len(i)), mode="edge") for _, i, _ in meshes])
            self.release()
            size = (VOLUME_WIDTH, len(texels) // VOLUME_WIDTH)
            self._tex = self.ctx.texture(size, 4, texels.tobytes(), dtype="f4")
            self._tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._ibo = self.ctx.buffer(index.astype(np.int32).tobytes())
            self._vaos = ProgramVaos(self.ctx, self._ibo)
            self._key = key
            self.meshes = Meshes(
                rows=n,
                stride=stride,
                proxy=[proxy for _, _, proxy in meshes],
                volume=[len(index) for _, index, _ in meshes],
            )
        self._tex.use(Unit.VOLUMES)
        return self.meshes

    def vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """``prog``'s vertex array on the bound meshes' index buffer (``bind``)."""
        return self._vaos.get(prog)

    def drop(self, glos: set[int]) -> None:
        """Release the vertex arrays of these programs (by GL name)."""
        if self._vaos is not None:
            self._vaos.drop(glos)

    def release(self) -> None:
        if self._vaos is not None:
            self._vaos.release()
            self._vaos = None
        for res in (self._tex, self._ibo):
            if res is not None:
                res.release()
        self._tex = self._ibo = None
        self.meshes = None


class GBufferPass:
    """Targets and draws of pass 1: position and object, normal and slab, albedo; a depth and
    stencil texture whose stencil holds each surface's code (``stencil_codes``)."""

    def __init__(self, ctx: moderngl.Context, shaders: ShaderCache, stencil: StencilGL) -> None:
        self.ctx, self.shaders, self.stencil = ctx, shaders, stencil
        self.framebuffer: moderngl.Framebuffer | None = None
        self._clear: moderngl.Framebuffer | None = None
        self.size = (0, 0)

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        return self.shaders.program(
            vertex="lightfield.vert",
            fragment="lf_gbuffer.frag",
            defines={**defines, "VOLUME_WIDTH": VOLUME_WIDTH},
        )

    def targets(self, width: int, height: int) -> moderngl.Framebuffer:
        """The G-buffer at this size (made anew when the size changes: see ``resized``)."""
        if self.framebuffer is None or self.size != (width, height):
            self.release()
            targets = [
                self.ctx.texture((width, height), 4, dtype="f4"),  # world P, object index
                self.ctx.texture((width, height), 4, dtype="f2"),  # normal, slab
                self.ctx.texture((width, height), 4, dtype="f2"),  # albedo
            ]
            for t in targets:
                t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            depth = self.ctx.depth_texture((width, height))
            self.stencil.make_depth_stencil(depth)  # each pixel's lighting class (render_to)
            self.framebuffer = self.ctx.framebuffer(targets, depth)
            self.stencil.attach(self.framebuffer, depth)
            # The same depth alone, for the clear: no colour target is read where no proxy
            # drew (the stencil culls every later pass there; render_buffers tells the
            # background by its depth, 1), so none is cleared.
            self._clear = self.ctx.framebuffer(depth_attachment=depth)
            self.stencil.attach(self._clear, depth)
            self.size = (width, height)
        return self.framebuffer

    def resized(self, width: int, height: int) -> bool:
        """Whether ``targets`` will make new targets (and so a new depth) for this size."""
        return self.framebuffer is None or self.size != (width, height)

    def draw(
        self,
        prog: moderngl.Program,
        bound: BoundMeshes,
        meshes: Meshes,
        codes: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        """Clear depth and stencil, then draw each object's proxy writing its stencil code:
        its lighting class, and which occluder's volumes may skip it; the background keeps
        ``STENCIL_BACKGROUND``. The later passes are culled to their pixels by the stencil
        test before their shaders run."""
        gbuf = self.framebuffer
        self._clear.use()
        self._clear.clear(depth=1.0)
        self.stencil.clear(STENCIL_BACKGROUND)
        gbuf.use()
        self.ctx.viewport = (0, 0, width, height)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.depth_func = "<="  # (surfaces stay below 1, the cleared depth: lf_gbuffer.frag)
        self.ctx.disable(moderngl.BLEND)
        self.ctx.front_face = "ccw"
        self.ctx.cull_face = "front"  # back faces: one fragment per pixel, even from inside a box
        vao = bound.vao(prog)
        draw_object = prog.get("u_draw_object", None)
        for j, code in enumerate(codes):
            self.stencil.write(int(code))
            if draw_object is not None:
                draw_object.value = j
            # the triangles of the bounds (their edge quads follow, with no area)
            vao.render(moderngl.TRIANGLES, vertices=meshes.proxy[j], first=j * meshes.stride)
        self.ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)

    def textures(self) -> None:
        """Bind the G-buffer's colour targets for the later passes."""
        for unit, tex in zip(
            (Unit.GPOSITION, Unit.GNORMAL, Unit.GALBEDO), self.framebuffer.color_attachments, strict=True
        ):
            tex.use(unit)

    def release(self) -> None:
        if self._clear is not None:
            bind_default_framebuffer(self.ctx)
            self._clear.release()  # its attachments are the G-buffer's, released below
            self._clear = None
        fbo = self.framebuffer
        if fbo is not None:
            # Unbind first: creating a framebuffer later restores the bound one, and a deleted
            # binding would raise GL_INVALID_OPERATION there.
            bind_default_framebuffer(self.ctx)
            for a in (*fbo.color_attachments, fbo.depth_attachment):
                a.release()
            fbo.release()
            self.framebuffer = None
