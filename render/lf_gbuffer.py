"""Pass 1 of the light-field frame, the G-buffer: every object's proxy (its convex bound)
drawn with the eye-ray lookup (``lightfield.vert``, ``lf_gbuffer.frag``), the nearest surface
per pixel written with its object's index and its lighting class in the stencil; all objects of
a class in one draw.

Also here: the distinct fields' bound meshes on the GPU (``BoundMeshes``), which the G-buffer
draws as proxies and the occlusion pass extrudes into shadow volumes.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render.lf_common import DrawCounter, ProgramVaos, Unit

VOLUME_WIDTH = 1024
"""Texels per row of the volume-mesh texture (two per vertex: corner, normal)."""

STENCIL_BACKGROUND = 0
"""Stencil of a pixel with no surface after the G-buffer pass. A surface's is its lighting
class (``STENCIL_SKIP`` or ``STENCIL_LOOKUP``)."""


STENCIL_CLASS_MASK, STENCIL_SKIP, STENCIL_LOOKUP = 0xC0, 0x80, 0x40
"""Lighting classes in the stencil: a surface lit without the self-shadow lookup (its object
cannot shadow itself, ``lf_geometry.no_self_shadow``); any other surface."""


@dataclass
class Meshes:
    """The scene's bound meshes as drawn (``BoundMeshes.bind``): the distinct fields' meshes,
    their k-DOPs then their boxes (mesh ``n_fields + f``) by distinct row; the k-DOPs'
    shadow volumes by corner."""

    rows: int
    """Texture rows per mesh (u_volume_verts)."""
    stride: int
    """Corners per k-DOP shadow volume (triangles and edge quads) in the corner texture
    (u_corner_stride): the longest, the others padded by degenerate triangles."""
    n_fields: int
    """Distinct fields: the offset of the box meshes."""
    field_of: np.ndarray
    """(n_objects,) each object's field."""


def _by_corner(rows: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``index`` with every row replaced by the first row of the same corner: the proxy
    reads corners only, so each distinct corner is one vertex of the draw (a k-DOP's rows
    repeat a corner once per face, with that face's normal)."""
    _, first, inverse = np.unique(rows[:, :3], axis=0, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)][index]


class BoundMeshes:
    """The distinct fields' bound meshes in a texture (``bound_mesh.glsl`` pulls them by mesh
    and index): each field's k-DOP, then each field's box; the k-DOPs' shadow volumes by
    corner in another; and the proxy index buffer of the G-buffer's draws."""

    def __init__(
        self,
        ctx: moderngl.Context,
        volumes: dict[str, tuple[np.ndarray, np.ndarray, int]],
        boxes: dict[str, tuple[np.ndarray, np.ndarray, int]],
    ):
        self.ctx = ctx
        self.volumes = volumes
        """name -> (distinct rows, indices, how many indices are its triangles: they come first)."""
        self.boxes = boxes
        """name -> the same of the field's box (``lf_geometry.box_polytope``)."""
        self.meshes: Meshes | None = None
        self._tex: moderngl.Texture | None = None
        self._corners: moderngl.Texture | None = None
        self._key: tuple = ()
        self._proxy_key: tuple = ()
        self._proxy_vaos: ProgramVaos | None = None
        self._proxy_boxed: np.ndarray | None = None
        self._both: list[np.ndarray] = []
        """Per lighting class, (objects, k-DOP then box indices) of both proxies (``proxies``)."""
        self._proxy_pad = np.zeros((0, 0), dtype=np.int64)
        self._box_pad = np.zeros((0, 0), dtype=np.int64)
        self.proxy_starts: list[np.ndarray] = []
        """Per lighting class, its objects' first indices in the proxy index buffer, and its
        end (``proxies``)."""
        self._topology: np.ndarray | None = None
        self._topology_key: tuple | None = None

    def bind(self, field_names: list[str], field_of: np.ndarray) -> Meshes:
        """Bind the bound meshes of these distinct fields: their distinct rows in the texture
        (shorter lists end in repeats of their last row), the k-DOPs' shadow volumes by corner
        in ``corners``, and the proxies' layout; made once per set of fields."""
        key = tuple(field_names)
        if self._tex is None or self.meshes is None or key != self._key:
            meshes = [self.volumes[name] for name in key] + [self.boxes[name] for name in key]
            n = max(len(rows) for rows, _, _ in meshes)
            rows = np.concatenate(
                [np.concatenate([m, np.repeat(m[-1:], n - len(m), axis=0)]) for m, _, _ in meshes]
            )
            self.release()
            self._tex = _mesh_texture(self.ctx, rows)
            # the k-DOPs' volumes by corner, each padded to ``stride`` corners by repeats of
            # its last (degenerate triangles): the occlusion pass's vertex streams
            kdop_volumes = meshes[: len(key)]
            stride = max(len(index) for _, index, _ in kdop_volumes)
            corners = [m[np.pad(i, (0, stride - len(i)), mode="edge")] for m, i, _ in kdop_volumes]
            self._corners = _mesh_texture(self.ctx, np.concatenate(corners))
            self._key = key
            # each field's proxy triangles, padded to one length by degenerate triangles
            kdops = meshes[: len(key)]
            width = max(proxy for _, _, proxy in kdops)
            self._proxy_pad = np.stack(
                [np.pad(_by_corner(m, i[:proxy]), (0, width - proxy), mode="edge") for m, i, proxy in kdops]
            ).astype(np.int64)
            boxes = meshes[len(key) :]
            width = max(proxy for _, _, proxy in boxes)
            self._box_pad = np.stack(
                [np.pad(_by_corner(m, i[:proxy]), (0, width - proxy), mode="edge") for m, i, proxy in boxes]
            ).astype(np.int64)
            self.meshes = Meshes(
                rows=n,
                stride=stride,
                field_of=field_of,
                n_fields=len(key),
            )
        self.meshes.field_of = field_of
        return self.meshes

    @property
    def texture(self) -> moderngl.Texture:
        """The bound meshes' texture (``bind``), read on ``Unit.VOLUMES``."""
        return self._tex

    @property
    def corners(self) -> moderngl.Texture:
        """The k-DOPs' shadow volumes by corner (``bind``: ``Meshes.stride`` corners a field,
        two texels each, ``bound_mesh.glsl`` corner_texel), read on ``Unit.VOLUME_CORNERS``."""
        return self._corners

    def proxies(self, classes: list[np.ndarray], boxed: np.ndarray) -> list[np.ndarray]:
        """The proxy index buffer for these lighting classes (objects, in order, of each): per
        class, each object's proxy triangles, its k-DOP's or, where ``boxed`` (per object)
        flags it, its box's, each index (2 j + b) * rows + v (object j, b 1 for the box,
        vertex v of that mesh: ``lightfield.vert``). Both proxies of every object are laid out
        once per set of classes; a change of ``boxed`` (the camera moving) only selects and
        rewrites the buffer's indices. Returns ``proxy_starts``."""
        meshes = self.meshes
        boxed = np.asarray(boxed, dtype=bool)
        key = (self._key, *(c.tobytes() for c in classes), meshes.field_of.tobytes())
        if self._proxy_vaos is None or key != self._proxy_key:
            width = self._proxy_pad.shape[1]
            self._both = [
                np.concatenate(
                    [
                        2 * j[:, None] * meshes.rows + self._proxy_pad[meshes.field_of[j]],
                        (2 * j[:, None] + 1) * meshes.rows + self._box_pad[meshes.field_of[j]],
                    ],
                    axis=1,
                )
                for j in classes
            ]
            self._release_proxy()
            longest = max(width, self._box_pad.shape[1])
            self._proxy_vaos = ProgramVaos(self.ctx, np.zeros(max(1, sum(len(j) for j in classes) * longest)))
            self._proxy_key, self._proxy_boxed = key, None
        if self._proxy_boxed is None or not np.array_equal(boxed, self._proxy_boxed):
            width = self._proxy_pad.shape[1]
            parts, self.proxy_starts, base = [], [], 0
            for j, both in zip(classes, self._both, strict=True):
                box = boxed[j, None]  # each row: its k-DOP's indices, then its box's
                parts.append(both[np.where(np.arange(both.shape[1]) < width, ~box, box)])
                lengths = np.where(boxed[j], both.shape[1] - width, width)
                self.proxy_starts.append(base + np.r_[0, np.cumsum(lengths)].astype(np.int64))
                base += len(parts[-1])
            if base:
                self._proxy_vaos.index_buffer.write(np.concatenate(parts).astype(np.int32).tobytes())
            self._proxy_boxed = boxed.copy()
        return self.proxy_starts

    def box_topology(self) -> np.ndarray | None:
        """The one index list every bound field's box volume has (they are built alike:
        ``lf_geometry.box_polytope``), or None when two differ; found once per set of fields."""
        if self._topology_key != self._key:
            lists = [self.boxes[name][1] for name in self._key]
            same = lists and all(np.array_equal(lists[0], i) for i in lists[1:])
            self._topology = lists[0] if same else None
            self._topology_key = self._key
        return self._topology

    def box_triangles(self) -> np.ndarray:
        """The boxes' triangles alone (the first indices of their one topology)."""
        topology = self.box_topology()
        if topology is None:
            raise LightslabError("the fields' box volumes differ in topology (lf_geometry.box_polytope)")
        return topology[: self.boxes[self._key[0]][2]]

    def proxy_vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """``prog``'s vertex array on the proxy index buffer (``proxies``)."""
        return self._proxy_vaos.get(prog)

    def drop(self, glos: set[int]) -> None:
        """Release the vertex arrays of these programs (by GL name)."""
        if self._proxy_vaos is not None:
            self._proxy_vaos.drop(glos)

    def _release_proxy(self) -> None:
        if self._proxy_vaos is not None:
            self._proxy_vaos.release()
            self._proxy_vaos = None
        self._proxy_key, self._proxy_boxed = (), None

    def release(self) -> None:
        self._release_proxy()
        for tex in (self._tex, self._corners):
            if tex is not None:
                tex.release()
        self._tex = self._corners = None
        self.meshes = None


def _mesh_texture(ctx: moderngl.Context, rows: np.ndarray) -> moderngl.Texture:
    """An RGBA32F texture of mesh ``rows`` ((n, 6): corner, normal), two texels a row,
    VOLUME_WIDTH texels a texture row, nearest filtering."""
    texels = np.zeros((-(-2 * len(rows) // VOLUME_WIDTH) * VOLUME_WIDTH, 4), dtype=np.float32)
    texels[0 : 2 * len(rows) : 2, :3] = rows[:, :3]
    texels[1 : 2 * len(rows) : 2, :3] = rows[:, 3:]
    tex = ctx.texture((VOLUME_WIDTH, len(texels) // VOLUME_WIDTH), 4, texels.tobytes(), dtype="f4")
    check_made(ctx, f"the fields' bounds ({len(rows):,} mesh rows)", (tex,))
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    return tex


def from_inside(
    camera_pos: np.ndarray, reach: float, centres_w: np.ndarray, halves_w: np.ndarray
) -> np.ndarray:
    """(n,) per object, whether its proxy may hold the camera or meet the near plane: the
    camera within its world box grown by ``reach`` (the distance from the camera to the near
    plane's corners, ``near_radius``), all objects at once. Conservative: the box holds the
    proxy, and every point of the near plane's rectangle lies within ``reach``."""
    if len(centres_w) == 0:
        return np.zeros(0, dtype=bool)
    gap = np.maximum(np.abs(np.asarray(camera_pos, dtype=np.float64) - centres_w) - halves_w, 0.0)
    return np.einsum("ij,ij->i", gap, gap) <= (reach * 1.001) ** 2


def near_radius(near: float, fov_y_deg: float, aspect: float) -> float:
    """Distance from the camera to the corners of its near plane's rectangle."""
    t = np.tan(np.radians(fov_y_deg) / 2.0)
    return float(near * np.sqrt(1.0 + t * t * (1.0 + aspect * aspect)))


class GBufferPass:
    """Targets and draws of pass 1: position and object, normal and slab, albedo; a depth and
    stencil texture whose stencil holds each surface's lighting class."""

    def __init__(self, ctx: moderngl.Context, shaders: ShaderCache, stencil: StencilGL) -> None:
        self.ctx, self.shaders, self.stencil = ctx, shaders, stencil
        self.framebuffer: moderngl.Framebuffer | None = None
        self._clear: moderngl.Framebuffer | None = None
        self.size = (0, 0)
        self.conservative_depth = "GL_ARB_conservative_depth" in ctx.extensions
        """Whether the front faces' program declares its depth conservative (lf_gbuffer.frag)."""

    def program(self, defines: dict[str, object], front: bool = True) -> moderngl.Program:
        """The proxies' program for their front faces (every object) or their back faces (the
        objects that may hold the camera: ``from_inside``)."""
        return self.shaders.program(
            vertex="lightfield.vert",
            fragment="lf_gbuffer.frag",
            defines={
                **defines,
                "VOLUME_WIDTH": VOLUME_WIDTH,
                "FRONT_FACES": int(front),
                "CONSERVATIVE_DEPTH": int(front and self.conservative_depth),
            },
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
            check_made(
                self.ctx, f"the {width}x{height} G-buffer", (*targets, depth), "; render a smaller --size"
            )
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
        front_prog: moderngl.Program,
        back_prog: moderngl.Program | None,
        bound: BoundMeshes,
        plan: list[tuple[int, np.ndarray]],
        inside: np.ndarray,
        boxed: np.ndarray,
        width: int,
        height: int,
        counter: DrawCounter,
    ) -> None:
        """Clear depth and stencil, then draw the proxies of each lighting class of ``plan``
        (its stencil value, its objects) in one draw, each object by its k-DOP or, where
        ``boxed`` flags it, its box; the background keeps ``STENCIL_BACKGROUND``. The later
        passes are culled to their pixels by the stencil test before their shaders run, and
        tell objects apart by the index in ``g_position.w``.

        Every proxy's front faces are drawn by ``front_prog``; then, by ``back_prog`` (None
        where ``inside`` flags no object), the back faces of the objects ``inside`` flags
        (``from_inside``), a draw per run of them, which the front faces miss where the
        camera is inside the proxy or the near plane cuts it (elsewhere both find the same
        surface, at the same depth)."""
        gbuf = self.framebuffer
        self.clear(counter)
        gbuf.use()
        self.ctx.viewport = (0, 0, width, height)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.depth_func = "<="  # (surfaces stay below 1, the cleared depth: lf_gbuffer.frag)
        self.ctx.disable(moderngl.BLEND)
        self.ctx.front_face = "ccw"
        starts = bound.proxies([members for _, members in plan], boxed)
        for front, prog in ((True, front_prog), (False, back_prog)):
            if prog is None:
                continue
            self.ctx.cull_face = "back" if front else "front"
            vao = None
            for (value, members), at in zip(plan, starts, strict=True):
                # the class in one draw; for the back faces, its runs of objects inside
                drawn = np.ones(len(members), dtype=bool) if front else inside[members]
                runs = np.flatnonzero(np.diff(np.r_[False, drawn, False].astype(np.int8)))
                for a, b in zip(runs[0::2], runs[1::2], strict=True):
                    if vao is None:
                        vao = bound.proxy_vao(prog)
                    self.stencil.write(int(value))
                    vao.render(moderngl.TRIANGLES, vertices=int(at[b] - at[a]), first=int(at[a]))
                    counter.add()
        self.ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)

    def clear(self, counter: DrawCounter) -> None:
        """Depth 1 and ``STENCIL_BACKGROUND`` everywhere: no surface yet (``targets`` made)."""
        self._clear.use()
        self.stencil.clear(STENCIL_BACKGROUND, depth=1.0)  # (one call: depth and stencil)
        counter.add()

    def textures(self) -> dict[int, moderngl.Texture]:
        """The G-buffer's colour targets by the units the later passes read them on."""
        units = (Unit.GPOSITION, Unit.GNORMAL, Unit.GALBEDO)
        return dict(zip(units, self.framebuffer.color_attachments, strict=True))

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
