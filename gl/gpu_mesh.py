"""Object meshes on the GPU: one interleaved vertex buffer, index buffer and albedo texture per part.

Used by the raster baseline and by the viewer (mesh overlays, picking), so the upload lives
here and not inside a renderer. A mesh is uploaded once per ``ObjectMesh.content_hash`` and
shared by every object that uses it; placement stays a per-draw uniform (the model matrix).

Vertex layout (interleaved float32, 44 bytes): ``in_position`` vec3, ``in_normal`` vec3,
``in_uv`` vec2 (zeros for parts without uv), ``in_color`` vec3 (linear albedo). A vertex
array is made per (part, program) on first use with only the attributes that program reads
(the others are padding in the format string).

Textures are RGB16F, linear, bilinear, repeat, without mipmaps by default — what the exact
renderer samples (``truth.sample_texture``: one bilinear lookup per pixel). Half floats keep
2^-11 relative precision, 16x finer than one 8-bit sRGB output step anywhere in [0, 1], at
half the memory of float32; an 8-bit sRGB texture decoded in the shader would filter in the
wrong (encoded) space. Parts without a texture sample a shared 1x1 white texture, so the
shader always computes ``colors × texture(uv)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import moderngl
import numpy as np

from lightslab.core.mesh import MeshPart, ObjectMesh, load_object_mesh
from lightslab.core.scene import ObjectDesc
from lightslab.gl.resources import check_made

__all__ = ["ATTRIBUTES", "GpuMesh", "GpuMeshCache", "GpuPart", "object_key"]

ATTRIBUTES: tuple[tuple[str, int], ...] = (
    ("in_position", 3),
    ("in_normal", 3),
    ("in_uv", 2),
    ("in_color", 3),
)
"""(name, float count) of the interleaved vertex layout, in order."""

_STRIDE_FLOATS = sum(n for _, n in ATTRIBUTES)


def _layout_for(program: moderngl.Program) -> tuple[str, list[str]]:
    """moderngl format string and attribute names for the attributes ``program`` reads."""
    parts: list[str] = []
    names: list[str] = []
    for name, count in ATTRIBUTES:
        if isinstance(program.get(name, None), moderngl.Attribute):
            parts.append(f"{count}f")
            names.append(name)
        else:
            parts.append(f"{count * 4}x")
    return " ".join(parts), names


@dataclass
class GpuPart:
    """One material part: buffers, its albedo texture and vertex arrays per program."""

    vbo: moderngl.Buffer
    ibo: moderngl.Buffer
    texture: moderngl.Texture | None
    """RGB16F albedo texture, or None (then the shared white texture is bound)."""
    triangle_count: int
    byte_size: int
    """GPU bytes of buffers and texture."""
    _vaos: dict[int, moderngl.VertexArray] = field(default_factory=dict)

    def vertex_array(self, ctx: moderngl.Context, program: moderngl.Program) -> moderngl.VertexArray:
        """The VAO of this part for ``program`` (made on first use, kept until ``release``)."""
        vao = self._vaos.get(program.glo)
        if vao is None:
            layout, names = _layout_for(program)
            vao = ctx.vertex_array(program, [(self.vbo, layout, *names)], self.ibo, 4)
            self._vaos[program.glo] = vao
        return vao

    def forget_program(self, program: moderngl.Program) -> None:
        """Drop the VAO made for ``program`` (call before releasing or replacing it)."""
        vao = self._vaos.pop(program.glo, None)
        if vao is not None:
            vao.release()

    def release(self) -> None:
        for vao in self._vaos.values():
            vao.release()
        self._vaos.clear()
        self.vbo.release()
        self.ibo.release()
        if self.texture is not None:
            self.texture.release()


class GpuMesh:
    """An ``ObjectMesh`` uploaded: its parts, bounds and a bounding sphere in object space."""

    def __init__(self, ctx: moderngl.Context, mesh: ObjectMesh, *, mipmaps: bool = False) -> None:
        self.ctx = ctx
        self.name = mesh.name
        self.content_hash = mesh.content_hash
        self.bounds = np.asarray(mesh.bounds, dtype=np.float64).copy()
        self.center = self.bounds.mean(axis=0)
        """Object-space centre of the bounds (bounding sphere centre)."""
        allpos = np.concatenate([p.positions for p in mesh.parts]).astype(np.float64)
        self.radius = float(np.sqrt(((allpos - self.center) ** 2).sum(axis=1).max()))
        """Object-space radius of the bounding sphere around ``center`` (tight over vertices)."""
        self.parts: list[GpuPart] = []
        try:
            for index, part in enumerate(mesh.parts):
                self.parts.append(self._upload(index, part, mipmaps))
        except BaseException:
            self.release()
            raise

    def _upload(self, index: int, part: MeshPart, mipmaps: bool) -> GpuPart:
        """Part ``index``'s vertices, triangles and texture on the GPU; refused by name and
        size where the device has no memory for them (``check_made``: nothing of it kept)."""
        n = len(part.positions)
        data = np.empty((n, _STRIDE_FLOATS), dtype=np.float32)
        data[:, 0:3] = part.positions
        data[:, 3:6] = part.normals
        data[:, 6:8] = 0.0 if part.uvs is None else part.uvs
        data[:, 8:11] = part.colors
        vbo = self.ctx.buffer(data.tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(part.faces, dtype=np.uint32).tobytes())
        texture = None
        tex_bytes = 0
        if part.texture is not None and part.uvs is not None:
            img = np.ascontiguousarray(part.texture, dtype=np.float16)
            h, w = img.shape[:2]
            texture = self.ctx.texture((w, h), 3, img.tobytes(), dtype="f2", alignment=2)
            texture.repeat_x = texture.repeat_y = True
            if mipmaps:
                texture.build_mipmaps()
                texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
                tex_bytes = int(w * h * 6 * 4 / 3)
            else:
                texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
                tex_bytes = w * h * 6
        what = f"the mesh {self.name!r}, part {index} ({n:,} vertices, {len(part.faces):,} triangles"
        what += (
            f", a {part.texture.shape[1]}x{part.texture.shape[0]} texture)" if texture is not None else ")"
        )
        check_made(self.ctx, what, (vbo, ibo, texture), "; simplify it (fewer triangles, a smaller texture)")
        return GpuPart(
            vbo=vbo,
            ibo=ibo,
            texture=texture,
            triangle_count=len(part.faces),
            byte_size=vbo.size + ibo.size + tex_bytes,
        )

    @property
    def triangle_count(self) -> int:
        return sum(p.triangle_count for p in self.parts)

    @property
    def byte_size(self) -> int:
        return sum(p.byte_size for p in self.parts)

    def world_sphere(self, model: np.ndarray) -> tuple[np.ndarray, float]:
        """Bounding sphere (centre, radius) in world space under ``model`` (uniform scale)."""
        c = model[:3, :3] @ self.center + model[:3, 3]
        scale = float(np.linalg.norm(model[:3, 0]))
        return c, self.radius * scale

    def world_bounds(self, model: np.ndarray) -> np.ndarray:
        """(2, 3) world AABB of the transformed object-space bounds (conservative)."""
        lo, hi = self.bounds
        corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
        w = corners @ model[:3, :3].T + model[:3, 3]
        return np.stack([w.min(axis=0), w.max(axis=0)])

    def forget_program(self, program: moderngl.Program) -> None:
        for p in self.parts:
            p.forget_program(program)

    def release(self) -> None:
        for p in self.parts:
            p.release()
        self.parts.clear()


def object_key(obj: ObjectDesc, albedo: tuple[float, float, float] | None = None) -> tuple:
    """What decides an object's mesh (file + mtime or primitive, and albedo: ``albedo`` in
    place of the object's, when given), not its placement.

    Lets a renderer skip ``load_object_mesh`` and its content hash on every frame.
    """
    albedo = tuple(float(a) for a in (obj.albedo if albedo is None else albedo))
    if obj.mesh is not None:
        path = str(obj.mesh)
        file = path.rsplit("#", 1)[0]
        try:
            mtime = os.path.getmtime(file)
        except OSError:
            mtime = None
        return ("file", path, mtime, albedo)
    if obj.primitive is not None:
        params = tuple(sorted((k, repr(v)) for k, v in obj.primitive.params.items()))
        return ("primitive", obj.primitive.type, params, albedo)
    return ("none", obj.name, albedo)


class GpuMeshCache:
    """Uploaded meshes of one context, by content hash; objects map to them by ``object_key``.

    Owns every ``GpuMesh`` and the shared white texture; ``release()`` frees them all.
    """

    def __init__(self, ctx: moderngl.Context, *, mipmaps: bool = False) -> None:
        self.ctx = ctx
        self.mipmaps = mipmaps
        self._by_hash: dict[str, GpuMesh] = {}
        self._by_key: dict[tuple, str] = {}
        self.white = ctx.texture((1, 1), 3, np.ones(3, np.float16).tobytes(), dtype="f2", alignment=2)
        """1x1 white RGB16F texture bound for parts without a texture."""
        self.white.filter = (moderngl.NEAREST, moderngl.NEAREST)

    def get(self, mesh: ObjectMesh) -> GpuMesh:
        """The uploaded form of ``mesh`` (uploaded on first request)."""
        key = mesh.content_hash
        gpu = self._by_hash.get(key)
        if gpu is None:
            gpu = self._by_hash[key] = GpuMesh(self.ctx, mesh, mipmaps=self.mipmaps)
        return gpu

    def for_object(self, obj: ObjectDesc, albedo: tuple[float, float, float] | None = None) -> GpuMesh:
        """The uploaded mesh of a scene object (``albedo``: in place of its own, when given);
        loads it (MeshError on bad files) when new."""
        key = object_key(obj, albedo)
        h = self._by_key.get(key)
        if h is not None and h in self._by_hash:
            return self._by_hash[h]
        gpu = self.get(load_object_mesh(obj, albedo))
        self._by_key[key] = gpu.content_hash
        return gpu

    def forget_program(self, program: moderngl.Program) -> None:
        """Drop every VAO made for ``program`` (before it is released or hot-reloaded)."""
        for gpu in self._by_hash.values():
            gpu.forget_program(program)

    def drop(self, glos: set[int]) -> None:
        """Drop every VAO made for the programs of these GL names (before they are released)."""
        for gpu in self._by_hash.values():
            for part in gpu.parts:
                for glo in glos & part._vaos.keys():
                    part._vaos.pop(glo).release()

    @property
    def byte_size(self) -> int:
        return sum(g.byte_size for g in self._by_hash.values())

    def __len__(self) -> int:
        return len(self._by_hash)

    def release(self) -> None:
        for gpu in self._by_hash.values():
            gpu.release()
        self._by_hash.clear()
        self._by_key.clear()
        self.white.release()
