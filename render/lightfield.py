"""The light-field renderer (docs/METHOD.md §5): any arrangement of baked objects, any lights,
any camera, drawn from the bundle alone.

Three passes: the G-buffer pass draws every object's proxy, its k-DOP (a draw per object),
looks each eye ray up (``lf_gbuffer.frag``) and writes each surface's object code into the
stencil (``gl/stencil.py``, ``lf_gbuffer.stencil_codes``), which culls the later passes to their
pixels; the occlusion pass draws the shadow volume of every (light, occluder) k-DOP, extruded
on the GPU to the far side of the scene's box (``lf_geometry.far_caps``) or to infinity, depth-tested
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
from dataclasses import dataclass
from dataclasses import fields as dc_fields
from typing import Any

import moderngl
import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.bake.vq_codec import CompressedFields
from lightslab.core.errors import BundleError, LightslabError
from lightslab.core.geometry import look_at, perspective
from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import stencil_gl
from lightslab.render import lf_gbuffer, lf_geometry
from lightslab.render.field_atlas import FieldAtlas
from lightslab.render.lf_common import PassClock, ProgramVaos, Unit, set_uniform
from lightslab.render.lf_gbuffer import BoundMeshes, GBufferPass
from lightslab.render.lf_occlusion import OcclusionPass
from lightslab.render.lf_shading import ShadingPass
from lightslab.render.lf_tables import MAX_LIGHTS, MAX_OBJECTS, SceneTables
from lightslab.render.vq_atlas import VQAtlas

__all__ = ["DEBUG_MODES", "MAX_LIGHTS", "MAX_OBJECTS", "LightFieldOptions", "LightFieldRenderer"]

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


@dataclass
class LightFieldOptions:
    """Choices beside the paper's own path (docs/METHOD.md §8); the benchmark picks defaults."""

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


def make_atlas(ctx: moderngl.Context, fields: dict[str, ObjectFields]) -> FieldAtlas | VQAtlas:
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


def _gl_mat(m: np.ndarray) -> np.ndarray:
    return np.asarray(m, dtype=np.float32).T.reshape(16)


class LightFieldRenderer:
    """Renders scenes whose objects are in ``fields`` (a Bundle or a dict name -> ObjectFields):
    the three passes (``gbuffer``, ``occlusion``, ``shading``) over the scene's tables."""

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
        self.atlas = make_atlas(ctx, self.fields)
        self._shaders = ShaderCache(ctx)
        self.tables = SceneTables(ctx, self.fields, self.atlas)
        bounds = {name: lf_geometry.hull_polytope(f) for name, f in self.fields.items()}
        # name -> (distinct rows, indices, how many indices are its triangles: they come first)
        self.bounds = BoundMeshes(
            ctx,
            {
                name: (*lf_geometry.indexed(lf_geometry.volume_mesh(*b)), 3 * len(b[1]))
                for name, b in bounds.items()
            },
        )
        stencil = stencil_gl(ctx)
        self._stencil = stencil
        self.gbuffer = GBufferPass(ctx, self._shaders, stencil)
        self.occlusion = OcclusionPass(ctx, self._shaders, stencil)
        self.shading = ShadingPass(ctx, self._shaders, stencil)
        self._fullscreen = ProgramVaos(ctx)
        self._fbo: moderngl.Framebuffer | None = None
        self._fbo_size = (0, 0)
        self.no_self = np.zeros(0, dtype=bool)
        """Per object of the last frame, whether it provably casts no shadow on what the camera
        sees of it (``lf_geometry.no_self_shadow``): its pixels skip the self-shadow lookup."""
        self._codes_key: tuple[bytes, bool] | None = None
        """What ``_codes`` were made for: the lighting classes (``no_self``) and the split."""
        self._codes = np.zeros(0, dtype=np.int64)
        self._own_masks = np.zeros(0, dtype=np.int64)
        """Per object, the stencil mask of its shadow volumes' test (``stencil_codes``)."""
        self.last_stats: dict[str, float] = {}
        self.time_passes = False
        """When set, every pass is waited for and its wall time (ms) lands in last_stats
        ("gbuffer_ms", "occlude_ms", "shade_ms"): for profiling, it serialises the GPU."""
        if scene is not None:
            self.check_scene(scene)

    @property
    def shaders(self) -> ShaderCache:
        """The program cache every pass compiles from."""
        return self._shaders

    @shaders.setter
    def shaders(self, cache: ShaderCache) -> None:
        """Swap the program cache of every pass (the benchmark's fetch counter does)."""
        self._shaders = cache
        for p in (self.gbuffer, self.occlusion, self.shading):
            p.shaders = cache

    def forget_programs(self, glos: set[int]) -> None:
        """Release the vertex arrays made for these programs (by GL name) before they go."""
        self._fullscreen.drop(glos)
        self.bounds.drop(glos)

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

    def _common(self, prog: moderngl.Program, scene: Scene) -> None:
        """What every program of the frame reads: the tables, the camera, the atlas."""
        w, h, _ = self.atlas.size
        self.tables.bind_blocks(prog)
        set_uniform(prog, "u_cam_pos", tuple(float(x) for x in scene.camera.position))
        set_uniform(prog, "u_num_objects", len(scene.objects))
        set_uniform(prog, "u_atlas_inv", (1.0 / w, 1.0 / h))
        set_uniform(prog, "u_ambient", Unit.AMBIENT)
        set_uniform(prog, "u_geometry", Unit.GEOMETRY)
        if isinstance(self.atlas, VQAtlas):
            self.atlas.bind(prog)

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
        gprog = self.gbuffer.program(defines)
        oprogs = self.occlusion.programs(defines)
        sfull = self.shading.program(defines)
        cam = scene.camera
        view = look_at(cam.position, cam.target, cam.up)
        proj = perspective(cam.fov_y_deg, width / height, cam.near, cam.far)
        view_proj = _gl_mat(proj @ view).tobytes()
        clock = PassClock(self.ctx, self.last_stats if self.time_passes else None)

        # Pass 1: proxies (each object's convex bound) -> nearest surface per pixel. It needs
        # the objects alone.
        placed = self.tables.upload_objects(scene)
        self.no_self = lf_geometry.no_self_shadow(
            scene.objects, scene.camera.position, placed.inverse, placed.table.centres, placed.table.halves
        )
        shade_draws = self.shading.draws(defines, sfull, self.no_self)
        key = (self.no_self.tobytes(), len(shade_draws) > 1)  # (they change with the classes only)
        if key != self._codes_key:
            self._codes, self._own_masks = lf_gbuffer.stencil_codes(self.no_self, split=key[1])
            self._codes_key = key
        self._common(gprog, scene)
        gprog["u_view_proj"].write(view_proj)
        self.atlas.ambient.use(Unit.AMBIENT)
        self.atlas.geometry.use(Unit.GEOMETRY)
        if isinstance(self.atlas, VQAtlas):
            self.atlas.use()
        if self.gbuffer.resized(width, height):
            self.occlusion.release()
            self.shading.release()
        self.gbuffer.targets(width, height)
        depth = self.gbuffer.framebuffer.depth_attachment
        meshes = self.bounds.bind(scene)
        for prog in (gprog, *oprogs):
            set_uniform(prog, "u_volumes", Unit.VOLUMES)
            set_uniform(prog, "u_volume_verts", meshes.rows)
        self.gbuffer.draw(gprog, self.bounds, meshes, self._codes, width, height)

        self.tables.upload_lights(scene)
        self.occlusion.list_pairs(scene, placed, self.options.bias_scale)
        sprogs = [p for p, _, _, _ in shade_draws]
        for prog in (*oprogs, *sprogs):
            self._common(prog, scene)
        for prog in oprogs:
            set_uniform(prog, "u_view_proj", view_proj, write=True)
            set_uniform(prog, "u_bias_scale", float(self.options.bias_scale))
            set_uniform(prog, "u_gposition", Unit.GPOSITION)
        amb = np.asarray(scene.ambient.color, dtype=np.float64) * scene.ambient.intensity
        for sprog in sprogs:
            set_uniform(sprog, "u_ambient_light", tuple(float(x) for x in amb))
            set_uniform(sprog, "u_bias_scale", float(self.options.bias_scale))
            set_uniform(sprog, "u_debug_light", int(self.options.debug_light))
            set_uniform(
                sprog, "u_depth_range", float(np.linalg.norm(np.subtract(cam.position, cam.target)) * 2.0)
            )
            set_uniform(sprog, "u_gposition", Unit.GPOSITION)
            set_uniform(sprog, "u_gnormal", Unit.GNORMAL)
            set_uniform(sprog, "u_galbedo", Unit.GALBEDO)
        self.gbuffer.textures()
        clock.lap("gbuffer_ms")

        # Pass 2: shadows between objects, only where a (light, occluder) shadow volume covers.
        if defines["SHADOWS"] == 2 and scene.lights:
            self.occlusion.draw(
                scene, oprogs, self.bounds, meshes, self._own_masks, self._fullscreen, depth, width, height
            )
            self.last_stats.update(self.occlusion.stats())
            self.occlusion.textures(sprogs)
        clock.lap("occlude_ms")

        # Pass 3: lighting of the kept surfaces, once per covered pixel.
        self.shading.draw(shade_draws, self._fullscreen, fbo, depth, scene.background, width, height)
        clock.lap("shade_ms")

    def _target(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._fbo is None or self._fbo_size != (width, height):
            self._release_fbo()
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

    def _release_fbo(self) -> None:
        fbo = self._fbo
        if fbo is None:
            return
        # Unbind first: creating a framebuffer later restores the bound one, and a deleted
        # binding would raise GL_INVALID_OPERATION there.
        bind_default_framebuffer(self.ctx)
        for a in (*fbo.color_attachments, fbo.depth_attachment):
            a.release()
        fbo.release()
        self._fbo = None

    def render_buffers(self, scene: Scene, width: int, height: int) -> dict[str, np.ndarray]:
        """For tests and the benchmark: "color" (H, W, 3), "object" (H, W) int index into
        scene.objects or -1, and "shadow" (L, H, W): each light's visibility mask (1 lit)."""
        out = {"color": self.render(scene, width, height)}
        gpos = np.frombuffer(self.gbuffer.framebuffer.color_attachments[0].read(), dtype=np.float32)
        gpos = gpos.reshape(height, width, 4)[::-1]
        depth = np.frombuffer(self.gbuffer.framebuffer.depth_attachment.read(), dtype=np.float32)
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
        self._fullscreen.release()
        self._release_fbo()
        self.occlusion.release()
        self.shading.release()
        self.gbuffer.release()
        self.bounds.release()
        self.tables.release()
        self.shaders.release()
        self.atlas.release()
