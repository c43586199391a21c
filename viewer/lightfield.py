"""The light-field renderer (ALGORITHM.md §5): any arrangement of baked objects, any lights,
any camera, drawn from the bundle alone.

One instanced draw of every object's proxy box; the fragment shader (``lightfield.frag``)
does the lookups. All dynamic state — transforms, lights, camera, ambient — lives in uniform
blocks, so nothing is re-baked when a scene changes; the program is specialised by defines to
the scene's features and recompiled only when those change (``ShaderCache``).
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import fields as dc_fields
from typing import Any

import moderngl
import numpy as np

from lightslab.bake.errors import BundleError, LightslabError
from lightslab.bake.fields import ObjectFields
from lightslab.bake.geometry import look_at, perspective
from lightslab.bake.scene import Scene

from .field_atlas import FieldAtlas
from .gl import bind_default_framebuffer
from .shaders import ShaderCache

MAX_OBJECTS = 64
MAX_LIGHTS = 16

DEBUG_MODES = {None: 0, "ambient": 1, "diffuse": 2, "shadow": 3, "depth": 4, "slab": 5, "normal": 6}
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
        ("occluders", "<u4", (4,)),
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

    def key(self) -> tuple:
        return tuple(getattr(self, f.name) for f in dc_fields(self))


def _cube() -> np.ndarray:
    """36 corners of the unit cube [-1, 1]^3, counter-clockwise seen from outside."""
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, cc, d in quads:
        tris += [a, b, cc, a, cc, d]
    return c[tris]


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
        self.atlas = FieldAtlas(ctx, self.fields)
        self.shaders = ShaderCache(ctx)
        self._vbo = ctx.buffer(_cube().tobytes())
        self._ubo_objects = ctx.buffer(reserve=MAX_OBJECTS * _OBJECT_DTYPE.itemsize)
        self._ubo_slabs = ctx.buffer(reserve=MAX_OBJECTS * 6 * 16)
        self._ubo_lights = ctx.buffer(reserve=MAX_LIGHTS * _LIGHT_DTYPE.itemsize)
        self._vaos: dict[int, moderngl.VertexArray] = {}
        self._fbo: moderngl.Framebuffer | None = None
        self._fbo_size = (0, 0)
        self.last_stats: dict[str, float] = {}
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
        }

    def _upload_scene(self, scene: Scene) -> None:
        objs = np.zeros(MAX_OBJECTS, dtype=_OBJECT_DTYPE)
        slabs = np.zeros((MAX_OBJECTS * 6, 4), dtype=np.int32)
        world_spheres = []
        n_rec = 0
        for i, ob in enumerate(scene.objects):
            f = self.fields[ob.name]
            model = ob.model_matrix()
            objs[i]["world_to_obj"] = _gl_mat(np.linalg.inv(model))
            objs[i]["obj_to_world"] = _gl_mat(model)
            objs[i]["center_scale"] = [*f.box_center, ob.scale]
            objs[i]["half_extent"] = [*f.box_half, 0.0]
            rec = [-1] * 6
            for k in range(6):
                place = self.atlas.place(ob.name, k)
                if place is not None:
                    slabs[n_rec] = [place.layer, place.x0, place.y0, 0]
                    rec[k] = n_rec
                    n_rec += 1
            objs[i]["slab_rec03"] = rec[:4]
            objs[i]["slab_rec45"] = [rec[4], rec[5], f.uv, f.st]
            centre_w = model[:3, :3] @ f.box_center + model[:3, 3]
            world_spheres.append((centre_w, float(np.linalg.norm(f.box_half)) * ob.scale))
        lights = np.zeros(MAX_LIGHTS, dtype=_LIGHT_DTYPE)
        for i, lt in enumerate(scene.lights):
            lights[i]["position_type"] = [*lt.position, 1.0 if lt.type == "spot" else 0.0]
            lights[i]["radiance_range"] = [*(np.asarray(lt.color) * lt.intensity), lt.range]
            d = np.asarray(lt.direction, dtype=np.float64)
            d = d / max(np.linalg.norm(d), 1e-30)
            lights[i]["spot_dir_outer"] = [*d, np.cos(np.radians(lt.outer_cone_deg))]
            lights[i]["spot_inner"] = [np.cos(np.radians(lt.inner_cone_deg)), 0, 0, 0]
            lights[i]["occluders"] = self._occluder_mask(lt, world_spheres)
        self._ubo_objects.write(objs.tobytes())
        self._ubo_slabs.write(slabs.tobytes())
        self._ubo_lights.write(lights.tobytes())

    @staticmethod
    def _occluder_mask(light, spheres) -> list[int]:
        """Objects that may shadow something for this light: culls boxes out of range or cone."""
        lo = hi = 0
        pos = np.asarray(light.position, dtype=np.float64)
        for j, (c, r) in enumerate(spheres):
            v = c - pos
            dist = float(np.linalg.norm(v))
            if light.range > 0 and dist - r > light.range:
                continue
            if light.type == "spot" and dist > r:
                d = np.asarray(light.direction, dtype=np.float64)
                d = d / max(np.linalg.norm(d), 1e-30)
                ang = np.arccos(np.clip(np.dot(v / dist, d), -1, 1)) - np.arcsin(min(r / dist, 1.0))
                if ang > np.radians(light.outer_cone_deg):
                    continue
            if j < 32:
                lo |= 1 << j
            else:
                hi |= 1 << (j - 32)
        return [lo, hi, 0, 0]

    def _program(self, scene: Scene) -> moderngl.Program:
        return self.shaders.program(
            vertex="lightfield.vert", fragment="lightfield.frag", defines=self._defines(scene)
        )

    # ------------------------------------------------------------------ drawing
    def render_to(self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int) -> None:
        """Draw into ``fbo`` (already bound or not), clearing it to the background first."""
        self.check_scene(scene)
        prog = self._program(scene)
        self._upload_scene(scene)
        cam = scene.camera
        view = look_at(cam.position, cam.target, cam.up)
        proj = perspective(cam.fov_y_deg, width / height, cam.near, cam.far)
        view_proj = proj @ view
        prog["u_view_proj"].write(_gl_mat(view_proj).tobytes())
        self._set(prog, "u_cam_pos", tuple(float(x) for x in cam.position))
        amb = np.asarray(scene.ambient.color, dtype=np.float64) * scene.ambient.intensity
        self._set(prog, "u_ambient_light", tuple(float(x) for x in amb))
        self._set(prog, "u_num_objects", len(scene.objects))
        self._set(prog, "u_bias_scale", float(self.options.bias_scale))
        self._set(prog, "u_debug_light", int(self.options.debug_light))
        self._set(
            prog,
            "u_depth_range",
            float(np.linalg.norm(np.subtract(cam.position, cam.target)) * 2.0),
        )
        w, h, _ = self.atlas.size
        self._set(prog, "u_atlas_inv", (1.0 / w, 1.0 / h))
        self._set(prog, "u_ambient", 0)
        self._set(prog, "u_geometry", 1)
        for name, binding, buf in (
            ("ObjectBlock", 0, self._ubo_objects),
            ("SlabBlock", 1, self._ubo_slabs),
            ("LightBlock", 2, self._ubo_lights),
        ):
            if name in prog:
                prog[name].binding = binding
            buf.bind_to_uniform_block(binding)
        self.atlas.ambient.use(0)
        self.atlas.geometry.use(1)
        vao = self._vaos.get(prog.glo)
        if vao is None:
            vao = self.ctx.vertex_array(prog, [(self._vbo, "3f", "in_corner")])
            self._vaos[prog.glo] = vao
        fbo.use()
        self.ctx.viewport = (0, 0, width, height)
        bg = scene.background
        fbo.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.disable(moderngl.BLEND)
        self.ctx.front_face = "ccw"
        self.ctx.cull_face = "front"  # back faces: one fragment per pixel, even from inside a box
        vao.render(moderngl.TRIANGLES, instances=len(scene.objects))
        self.ctx.disable(moderngl.CULL_FACE)

    @staticmethod
    def _set(prog: moderngl.Program, name: str, value: object) -> None:
        if name in prog:
            prog[name].value = value

    def _target(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._fbo is None or self._fbo_size != (width, height):
            self._release_target()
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

    def _release_target(self) -> None:
        if self._fbo is None:
            return
        # Unbind first: creating a framebuffer later restores the bound one, and a deleted
        # binding would raise GL_INVALID_OPERATION there.
        bind_default_framebuffer(self.ctx)
        for a in (*self._fbo.color_attachments, self._fbo.depth_attachment):
            a.release()
        self._fbo.release()
        self._fbo = None

    def gpu_bytes_per_object(self) -> dict[str, int]:
        return dict(self.atlas.bytes_by_object)

    def release(self) -> None:
        for vao in self._vaos.values():
            vao.release()
        self._vaos.clear()
        self._release_target()
        for b in (self._vbo, self._ubo_objects, self._ubo_slabs, self._ubo_lights):
            b.release()
        self.shaders.release()
        self.atlas.release()
