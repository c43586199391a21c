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
import sys
from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.bake.budget import too_coarse_for_thin_parts
from lightslab.bake.fields import ObjectFields
from lightslab.core.errors import LightslabError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Camera, Scene
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render.lf_common import PassUnits, Unit, set_uniform
from lightslab.render.lf_tables import field_texel

__all__ = [
    "MeshCloseups",
    "MeshPass",
    "pixels_per_unit",
    "scene_texel_pixels",
    "screen_radius",
    "texel_pixels",
]

GL_DEPTH_CLAMP = 0x864F  # core since GL 3.2; moderngl has no flag for it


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
    """The meshes of the objects drawn as such, uploaded on first need (``GpuMeshCache``)."""

    def __init__(self, ctx: moderngl.Context, stencil: StencilGL) -> None:
        self.ctx, self.stencil = ctx, stencil
        self.shaders = ShaderCache(ctx)
        """Its own programs: they fetch no fields, so the bench's fetch counter, which swaps the
        other passes' cache (``LightFieldRenderer.shaders``), leaves them alone."""
        self.meshes = GpuMeshCache(ctx)
        self._missing: set[str] = set()
        """Objects whose mesh could not be loaded (``usable``)."""
        self._thin: dict[tuple[str, int], float] = {}
        """Per object and field: 1 when the field is too coarse for the mesh's thin parts
        (asked once, so the frame loads no mesh for it)."""

    def thin_parts(self, scene: Scene, fields: dict[str, ObjectFields]) -> np.ndarray:
        """(n,) 1.0 for each object whose field's focal plane is coarser than its mesh's thin
        parts (``too_coarse_for_thin_parts``): drawn as its mesh however far, else 0."""
        out = np.zeros(len(scene.objects))
        for j, o in enumerate(scene.objects):
            f = fields[o.name]
            key = (o.name, id(f))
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
        return out

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        keep = {k: v for k, v in defines.items() if k.startswith("MAX_")}  # the blocks' sizes
        return self.shaders.program(vertex="raster.vert", fragment="mesh_gbuffer.frag", defines=keep)

    def usable(self, scene: Scene, share: np.ndarray) -> np.ndarray:
        """``share`` with 0 for the objects whose mesh cannot be loaded (a bundle rendered
        without its mesh files): those stay fields, and stderr says so once per object."""
        out = share.copy()
        for j in np.flatnonzero(share > 0.0):
            o = scene.objects[j]
            if o.name in self._missing:
                out[j] = 0.0
                continue
            try:
                self.meshes.for_object(o)
            except LightslabError as e:
                self._missing.add(o.name)
                out[j] = 0.0
                print(f"lightslab: {o.name} stays drawn from its fields in close-ups: {e}", file=sys.stderr)
        return out

    def draw(self, prog: moderngl.Program, scene: Scene, model: np.ndarray, share: np.ndarray,
             stencil_of: np.ndarray, view_proj: bytes, units: PassUnits, counter) -> int:  # fmt: skip
        """Draw every object with a mesh share into the bound G-buffer, each writing its stencil
        value (``stencil_of``: the G-buffer pass's, per object), placed by its matrix of
        ``model`` (the frame's object -> world matrices), each part's albedo texture bound
        through ``units``. Returns the triangles drawn."""
        triangles = 0
        set_uniform(prog, "u_view_proj", view_proj, write=True)
        set_uniform(prog, "u_cam_pos", tuple(float(x) for x in scene.camera.position))
        set_uniform(prog, "u_albedo_texture", Unit.MESH_ALBEDO)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.depth_func = "<="
        self.ctx.disable(moderngl.CULL_FACE)  # two-sided, as the exact renderer
        # No near-plane clipping: a surface in front of the near plane stays at depth 0, drawn,
        # as the proxies' lookup keeps it (lf_gbuffer.frag) and the exact renderer shows it.
        self.ctx.enable_direct(GL_DEPTH_CLAMP)
        for j in np.flatnonzero(share > 0.0):
            o = scene.objects[j]
            gpu = self.meshes.for_object(o)
            self.stencil.write(int(stencil_of[j]))
            set_uniform(prog, "u_model", model[j].astype(np.float32).T.tobytes(), write=True)
            set_uniform(prog, "u_draw_object", int(j))
            for part in gpu.parts:
                units.use((prog,), {Unit.MESH_ALBEDO: part.texture or self.meshes.white})
                part.vertex_array(self.ctx, prog).render(moderngl.TRIANGLES)
                counter.add(mesh=True)
            triangles += gpu.triangle_count
        self.ctx.disable_direct(GL_DEPTH_CLAMP)
        self.ctx.disable(moderngl.DEPTH_TEST)
        return triangles

    def forget_program(self, prog: moderngl.Program) -> None:
        self.meshes.forget_program(prog)

    def release(self) -> None:
        self.meshes.release()
        self.shaders.release()
