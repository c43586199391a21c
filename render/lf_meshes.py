"""Close-ups: objects whose field is coarser than the screen drawn as their meshes in pass 1.

A field blurs whatever is smaller than one of its focal-plane texels. When an object comes so
close that a texel spans several pixels, its silhouettes and texture show texel steps; there
its mesh is drawn into the G-buffer instead of its proxy (``mesh_gbuffer.frag``: surface
point, normal and material albedo from the triangles), and lighting and shadows still come
from the fields. The cost then grows with the triangles of the close objects only.

The switch follows the object's *texel footprint on screen*: its widest focal-plane texel, at
the nearest point of its bounding sphere, in pixels. Between ``MeshCloseups.start`` and
``full`` pixels the object dissolves from field to mesh by an ordered dither
(``lf_dither.glsl``), so no frame switches a whole object at once.
"""

from __future__ import annotations

import math
import operator
import sys
from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.bake.budget import too_coarse_for_thin_parts
from lightslab.bake.fields import ObjectFields
from lightslab.core.errors import LightslabError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Camera, Scene, SeenList, check_objects, refreshed
from lightslab.gl.gpu_mesh import GpuMesh, GpuMeshCache, object_key
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render.lf_common import DRAW_WIDTH, PassUnits, Unit, row_texture, runs, set_uniform
from lightslab.render.lf_tables import MOVED_SHARE, field_texel

__all__ = [
    "MeshCloseups",
    "MeshPass",
    "pixels_per_unit",
    "scene_texel_pixels",
    "screen_radius",
    "texel_pixels",
]

GL_DEPTH_CLAMP = 0x864F  # core since GL 3.2; moderngl has no flag for it
NO_MESH = -2
"""``MeshPass.mesh_index`` of an object whose mesh cannot be loaded."""
WHITE = (1.0, 1.0, 1.0)
"""The albedo the meshes are uploaded with (their instances carry their own)."""
_LOOK = operator.attrgetter("name", "mesh", "primitive", "albedo")
"""What decides an object's mesh and field (``MeshPass``), not its placement."""


@dataclass
class MeshCloseups:
    """When objects are drawn as meshes: footprints in pixels (0 < start < full)."""

    enabled: bool = True
    start: float = 2.0
    """Texel footprint (pixels) where the first pixels of an object switch to its mesh."""
    full: float = 4.0
    """Texel footprint (pixels) from which the whole object is its mesh."""

    def share(self, footprint: np.ndarray) -> np.ndarray:
        """Share of each object's pixels drawn as mesh, from its texel footprint in pixels."""
        if not self.enabled:
            return np.zeros_like(footprint)
        return np.clip((footprint - self.start) / (self.full - self.start), 0.0, 1.0)


def texel_pixels(cam: Camera, height: int, centres: np.ndarray, radii: np.ndarray,
                 texels: np.ndarray) -> np.ndarray:  # fmt: skip
    """(n,) each object's field texel on screen, in pixels, at the nearest point of its bounding
    sphere (world ``centres``, ``radii``; the camera's near distance where the camera is inside
    it). ``texels``: each object's widest field texel in world units (any world lengths)."""
    return np.asarray(texels, dtype=np.float64) * pixels_per_unit(cam, height, centres, radii)


def screen_radius(cam: Camera, height: int, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(n,) each object's bounding sphere's radius on screen, in pixels, at its nearest point."""
    return texel_pixels(cam, height, centres, radii, radii)


def pixels_per_unit(cam: Camera, height: int, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(n,) screen pixels a world unit spans at the nearest point of each bounding sphere (the
    camera's near distance where the camera is inside it): ``texel_pixels`` per texel length,
    found once for every length a frame measures."""
    per_unit = height / (2.0 * math.tan(math.radians(cam.fov_y_deg) / 2.0))  # pixels at distance 1
    rel = np.asarray(centres, dtype=np.float64) - np.asarray(cam.position, dtype=np.float64)
    d = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    return per_unit / np.maximum(d - radii, cam.near)


def scene_texel_pixels(scene: Scene, fields: dict[str, ObjectFields], height: int) -> np.ndarray:
    """``texel_pixels`` of every object of ``scene`` (for tests and tools; the renderer uses the
    world boxes it has placed)."""
    centres, radii, texels = [], [], []
    for o in scene.objects:
        f = fields[o.name]
        m = o.model_matrix()
        centres.append(m[:3, :3] @ np.asarray(f.box_center, dtype=np.float64) + m[:3, 3])
        radii.append(float(np.linalg.norm(f.box_half)) * o.scale)
        texels.append(field_texel(f) * o.scale)
    return texel_pixels(scene.camera, height, np.reshape(centres, (-1, 3)), np.array(radii), np.array(texels))


class MeshPass:
    """The meshes of the objects drawn as such, uploaded on first need (``GpuMeshCache``), and
    which object draws which (``mesh_index``), kept while the objects' names, meshes and
    primitives stay (``_current``): a frame that moves or recolours objects looks no mesh up
    again, nor its file on disk (a mesh file changed on disk is read again once an object's
    mesh or the list of objects changes)."""

    def __init__(self, ctx: moderngl.Context, stencil: StencilGL) -> None:
        self.ctx, self.stencil = ctx, stencil
        self.shaders = ShaderCache(ctx)
        """Its own programs: they fetch no fields, so the bench's fetch counter, which swaps the
        other passes' cache (``LightFieldRenderer.shaders``), leaves them alone."""
        self.meshes = GpuMeshCache(ctx)
        self.gpus: list[GpuMesh] = []
        """The distinct meshes ``mesh_index`` has given objects, in the order it met them."""
        self.geometry: list[str] = []
        """Per row of ``gpus``, its geometry: the repr of ``object_key`` but the albedo (the
        meshes of one geometry in other colours have the same positions)."""
        self._gpu_rows: dict[str, int] = {}
        """Their rows in ``gpus``, by content hash."""
        self._index = np.zeros(0, dtype=np.int64)
        """Per object of the last scene: its row in ``gpus``, -1 not asked yet, ``NO_MESH``."""
        self._seen = SeenList()
        self._looks: tuple | None = None
        """Per object of the last scene, what decides its mesh and its colour (``_LOOK``)."""
        self._albedo = np.zeros((0, 3), dtype=np.float32)
        """Per object of the last scene, its albedo: the meshes are drawn white, each instance
        tinted by its object's albedo (``mesh_gbuffer.vert``)."""
        self._missing: set[str] = set()
        """Objects whose mesh could not be loaded (``usable``)."""
        self._thin: dict[tuple, float] = {}
        """Per mesh geometry (``object_key`` but the albedo) and field: 1 when the field is too
        coarse for the mesh's thin parts (asked once, so the frame loads no mesh for it)."""
        self._thin_of: tuple[int, np.ndarray] | None = None
        """(id of the fields, per object of the last scene its ``thin_parts``)."""
        self._draws: moderngl.Texture | None = None
        self._drawn: np.ndarray | None = None
        """What ``_draws`` holds: per instance, its object and albedo."""

    def _current(self, scene: Scene) -> None:
        """Forget what was derived from the objects' meshes when they changed: the list of
        objects, or an object's name, mesh or primitive (not its placement); take the albedos
        again when one changed."""
        if self._seen.same(scene.objects):
            return
        objects, last = scene.objects, self._looks
        now, changed = self._seen.look(objects, MOVED_SHARE)
        if changed is not None and last is not None:  # (those alone)
            looks, rows = refreshed(last, objects, changed.tolist(), _LOOK)
            pairs = [(looks[j], last[j]) for j in rows]
            differ = bool(rows)
        else:
            rows = None
            looks = tuple(map(_LOOK, objects))
            pairs = zip(looks, last or (), strict=False)
            differ = looks != last
        if differ:
            if last is None or len(last) != len(looks) or any(a[:3] != b[:3] for a, b in pairs):
                self._index = np.full(len(objects), -1, dtype=np.int64)
                self._thin_of = None
            taken = range(len(looks)) if rows is None else rows
            try:
                albedo = np.array([looks[j][3] for j in taken], dtype=np.float64).reshape(-1, 3)
            except (TypeError, ValueError):  # not colours: which one
                check_objects(objects, taken)
                raise
            bad = np.flatnonzero(~(np.isfinite(albedo) & (albedo >= 0)).all(axis=1))
            if len(bad):  # (found vectorised; named by the objects' own check)
                check_objects(objects, [taken[int(bad[0])]])
            if rows is None:
                self._albedo = albedo.astype(np.float32)
            else:
                self._albedo = self._albedo.copy()
                self._albedo[rows] = albedo
            self._looks = looks
        self._seen.see(objects, now)

    def mesh_index(self, scene: Scene, which: np.ndarray) -> np.ndarray:
        """(len(which),) the row in ``gpus`` of the mesh of each object ``which`` names, or
        ``NO_MESH`` where it cannot be loaded (stderr says so once per object)."""
        self._current(scene)
        which = np.asarray(which, dtype=np.int64)
        index = self._index
        for j in which[index[which] == -1]:  # (each object once while the objects stay)
            o = scene.objects[j]
            try:
                gpu = self.meshes.for_object(o, albedo=WHITE)
            except LightslabError as e:
                index[j] = NO_MESH
                if o.name not in self._missing:
                    self._missing.add(o.name)
                    print(
                        f"lightslab: {o.name} stays drawn from its fields in close-ups: {e}", file=sys.stderr
                    )
                continue
            row = self._gpu_rows.get(gpu.content_hash)
            if row is None:
                row = self._gpu_rows[gpu.content_hash] = len(self.gpus)
                self.gpus.append(gpu)
                self.geometry.append(repr(object_key(o)[:-1]))
            index[j] = row
        return index[which]

    def triangle_counts(self, scene: Scene, which: np.ndarray) -> np.ndarray:
        """(len(which),) the triangles of each named object's mesh (0 where it has none)."""
        rows = self.mesh_index(scene, which)
        counts = np.array([g.triangle_count for g in self.gpus] + [0], dtype=np.int64)
        return counts[np.where(rows >= 0, rows, len(self.gpus))]

    def thin_parts(self, scene: Scene, fields: dict[str, ObjectFields]) -> np.ndarray:
        """(n,) 1.0 for each object whose field's focal plane is coarser than its mesh's thin
        parts (``too_coarse_for_thin_parts``): drawn as its mesh however far, else 0. Asked
        once per mesh and field (the instances of a mesh share the answer), and kept per
        object while the objects stay."""
        self._current(scene)
        if self._thin_of is not None and self._thin_of[0] == id(fields):
            return self._thin_of[1]
        out = np.zeros(len(scene.objects))
        for j, o in enumerate(scene.objects):
            f = fields[o.name]
            key = (object_key(o)[:-1], id(f))  # (the mesh's geometry, not its albedo)
            if key not in self._thin:
                try:
                    mesh = load_object_mesh(o)
                except LightslabError:
                    self._thin[key] = 0.0  # no mesh to draw: ``usable`` says so if it is asked
                else:
                    self._thin[key] = float(
                        too_coarse_for_thin_parts(mesh, f.slabs, {k: f.st_of(k) for k in f.slabs})
                    )
            out[j] = self._thin[key]
        out.flags.writeable = False
        self._thin_of = (id(fields), out)
        return out

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        keep = {k: v for k, v in defines.items() if k.startswith("MAX_")}  # the blocks' sizes
        return self.shaders.program(vertex="mesh_gbuffer.vert", fragment="mesh_gbuffer.frag", defines=keep)

    def usable(self, scene: Scene, share: np.ndarray) -> np.ndarray:
        """``share`` with 0 for the objects whose mesh cannot be loaded (a bundle rendered
        without its mesh files): those stay fields, and stderr says so once per object."""
        out = share.copy()
        which = np.flatnonzero(share > 0.0)
        out[which[self.mesh_index(scene, which) == NO_MESH]] = 0.0
        return out

    def draw(self, prog: moderngl.Program, scene: Scene, share: np.ndarray, stencil_of: np.ndarray,
             view_proj: bytes, units: PassUnits, counter) -> int:  # fmt: skip
        """Draw every object with a mesh share into the bound G-buffer, each writing its stencil
        value (``stencil_of``: the G-buffer pass's, per object), placed by its row of the
        scene's model block and tinted by its albedo: one instanced draw per stencil value,
        distinct mesh and part (the objects of one mesh together, whatever their colours, in
        their scene order), each part's albedo texture bound through ``units``. Returns the
        triangles drawn."""
        which = np.flatnonzero(share > 0.0)
        rows = self.mesh_index(scene, which)
        which, rows = which[rows >= 0], rows[rows >= 0]
        if not len(which):
            return 0
        stencil = np.asarray(stencil_of, dtype=np.int64)[which]
        order = np.lexsort((which, rows, stencil))
        which, rows, stencil = which[order], rows[order], stencil[order]
        starts, counts = runs(rows, stencil)
        drawn = np.column_stack([which, self._albedo[which]]).astype(np.float32)
        if self._drawn is None or not np.array_equal(self._drawn, drawn):  # (else the texture holds them)
            self._draws = row_texture(self.ctx, self._draws, drawn, DRAW_WIDTH, headroom=2)
            self._drawn = drawn
        set_uniform(prog, "u_view_proj", view_proj, write=True)
        set_uniform(prog, "u_cam_pos", tuple(float(x) for x in scene.camera.position))
        set_uniform(prog, "u_albedo_texture", Unit.MESH_ALBEDO)
        set_uniform(prog, "u_draws", Unit.MESH_DRAWS)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.depth_func = "<="
        self.ctx.disable(moderngl.CULL_FACE)  # two-sided, as the exact renderer
        # No near-plane clipping: a surface in front of the near plane stays at depth 0, drawn,
        # as the proxies' lookup keeps it (lf_gbuffer.frag) and the exact renderer shows it.
        self.ctx.enable_direct(GL_DEPTH_CLAMP)
        triangles = 0
        for start, count in zip(starts.tolist(), counts.tolist(), strict=True):
            gpu = self.gpus[int(rows[start])]
            self.stencil.write(int(stencil[start]))
            set_uniform(prog, "u_draw_base", start)
            for part in gpu.parts:
                units.use(
                    (prog,),
                    {Unit.MESH_ALBEDO: part.texture or self.meshes.white, Unit.MESH_DRAWS: self._draws},
                )
                part.vertex_array(self.ctx, prog).render(moderngl.TRIANGLES, instances=count)
                counter.add(mesh=True)
            triangles += gpu.triangle_count * count
        self.ctx.disable_direct(GL_DEPTH_CLAMP)
        self.ctx.disable(moderngl.DEPTH_TEST)
        return triangles

    def forget_program(self, prog: moderngl.Program) -> None:
        self.meshes.forget_program(prog)

    def release(self) -> None:
        if self._draws is not None:
            self._draws.release()
            self._draws = self._drawn = None
        self.meshes.release()
        self.shaders.release()
