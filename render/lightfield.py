"""The light-field renderer (docs/METHOD.md §5): any arrangement of baked objects, any lights,
any camera, drawn from the bundle alone.

Three passes: the G-buffer pass draws every object's proxy, its k-DOP (all objects of a
lighting class in one draw), looks each eye ray up (``lf_gbuffer.frag``), writes each
surface's object index, and its lighting class into the stencil (``gl/stencil.py``), which
culls the later passes to their pixels; the occlusion pass draws the shadow volume of every
(light, occluder) bound as one vertex stream per visibility group, extruded on the GPU to the
far side of the scene's box (``lf_geometry.far_caps``) or to infinity, depth-tested against
the G-buffer and stencil-tested off the background, and looks
the segment P -> light up in the occluder's field where a volume begins in front of P
(``lf_occlude.frag``); the lighting pass shades every pixel with a surface once, with self
shadows, a draw per lighting class (``lf_shade.frag``). All dynamic state — transforms,
lights, camera, ambient — lives in uniform blocks sized from the device's limits, so nothing
is re-baked when a scene changes and the draw calls of a frame do not grow with objects or
lights; the programs are specialised by defines to the scene's features and recompiled only
when those change (``ShaderCache``).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import time
from dataclasses import dataclass
from dataclasses import fields as dc_fields
from typing import Any

import moderngl
import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.bake.vq_codec import CompressedFields
from lightslab.core.errors import BundleError, LightslabError
from lightslab.core.geometry import NO_NEAR, look_at, perspective, spheres_in
from lightslab.core.scene import Scene, SceneChecks, SeenList
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.resources import image_target, resources_by_part
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import stencil_gl
from lightslab.render import lf_gbuffer, lf_geometry
from lightslab.render.field_atlas import FieldAtlas
from lightslab.render.lf_common import (
    MAX_VISIBILITY,
    DrawCounter,
    PassClock,
    PassUnits,
    ProgramVaos,
    Unit,
    set_uniform,
)
from lightslab.render.lf_field_shadows import FieldShadowPass
from lightslab.render.lf_gbuffer import STENCIL_LOOKUP, STENCIL_SKIP, BoundMeshes, GBufferPass
from lightslab.render.lf_mesh_shadows import MeshShadowPass
from lightslab.render.lf_meshes import MeshCloseups, MeshPass, pixels_per_unit
from lightslab.render.lf_occlusion import OcclusionPass
from lightslab.render.lf_shading import ShadingPass
from lightslab.render.lf_tables import MAX_LIGHTS, MAX_OBJECTS, MOVED_SHARE, SceneTables
from lightslab.render.vq_atlas import VQAtlas

__all__ = ["DEBUG_MODES", "MAX_LIGHTS", "MAX_OBJECTS", "LightFieldOptions", "LightFieldRenderer"]

_NAME = operator.attrgetter("name")

DEBUG_MODES = {
    None: 0,
    "ambient": 1,
    "diffuse": 2,
    "shadow": 3,
    "depth": 4,
    "slab": 5,
    "normal": 6,
    "cost": 7,
    "mesh": 8,
}
"""Debug outputs: albedo only, direct light only, one light's shadow mask, distance, slab index,
normal, fetch cost, and the shaded image with the pixels drawn as mesh (``lf_meshes``) tinted."""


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
    volumes: str = "auto"
    """Shadow volumes of the occluders' k-DOPs ("kdop"), of their boxes ("box": a tenth of
    the vertices, more fragments), or boxes from ``lf_occlusion.BOX_VOLUMES_FROM`` drawn
    pairs on ("auto")."""
    debug: str | None = None
    """One of DEBUG_MODES' keys."""
    debug_light: int = 0
    """Light whose shadow mask the "shadow" debug output shows."""
    mesh_closeups: bool = True
    """Draw objects whose field texels span several pixels as their meshes (``lf_meshes``)."""
    mesh_thin_parts: bool = True
    """With ``mesh_closeups``: objects whose fields are too coarse for their thin parts (a
    part narrower than a focal-plane texel, ``bake.budget.thin_resolution``) are drawn as
    their meshes at every distance, so wires and legs never vanish."""
    mesh_start_px: float = 2.0
    """Texel footprint on screen (pixels) where an object starts to dissolve into its mesh."""
    mesh_full_px: float = 4.0
    """Texel footprint on screen (pixels) from which an object is drawn as its mesh alone."""
    mesh_shadows: bool = True
    """Objects drawn as their meshes cast their shadows from their meshes too, through
    shadow maps of the lights (``lf_mesh_shadows``); False = from their fields."""
    mesh_shadow_triangles: int = 2_000_000
    """Triangles the shadow maps may draw per frame; the lights past it, in the order they
    light the close objects, keep the fields' shadows."""
    field_maps: str = "auto"
    """Shadows between objects through each light's shadow map of the fields ("on"), through
    pass 2's per-pair volumes ("off"), or maps for the lights with many occluders ("auto":
    ``lf_field_shadows.MAPS_FROM``)."""
    field_map_mib: float | None = None
    """GPU memory the lights' shadow maps of the fields may take, MiB (None: what their lights
    need, 48 MiB up to 16 lights and 3 MiB a light past that, within the device's texture
    size): under a cap their faces shrink to fit, and lights that do not fit at
    ``lf_field_shadows.MIN_FACE`` texels a face keep the volumes."""
    box_proxy_px: float = 1.0
    """Texel footprint on screen (pixels) up to which an object's G-buffer proxy is its box
    instead of its k-DOP: a far crowd's proxies drop from 92 triangles each to 12, and the
    halo the box lets through stays within a pixel."""

    @classmethod
    def paper(cls) -> LightFieldOptions:
        """The paper's own path: plain quadrilinear lookups, the diffuse field looked up along
        the light ray, one depth comparison per shadow test, every object drawn from its field."""
        return cls(depth_correction=False, normal_field=False, soft_shadows=False, mesh_closeups=False)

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


FRAME_COUNTS = ("mesh_objects", "mesh_triangles", "mesh_shadow_triangles", "mesh_shadow_lights",
                "field_map_lights", "field_map_boxes", "field_map_face", "shadow_volumes")  # fmt: skip
"""Counts of drawn things ``last_stats`` holds from the start; every frame sets each count it
holds to 0 before its passes set theirs (a pass a frame skips leaves none stale)."""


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
        try:
            self._make(ctx, scene)
        except BaseException:  # (a device that refuses a part, a scene refused: nothing is kept)
            self.release()
            raise

    def _make(self, ctx: moderngl.Context, scene: Scene | None) -> None:
        """The renderer's parts after its atlas, then ``scene``'s check where it is given."""
        self._shaders = ShaderCache(ctx)
        self.tables = SceneTables(ctx, self.fields, self.atlas)
        self._checked: int | None = None  # (check_scene: the lights' count it last passed)
        self._checked_objects = SeenList()
        self._checks = SceneChecks(objects=False)
        """The camera, ambient light, background and lights set in code that no frame can be
        drawn with refused (the objects' placements are checked where they are read,
        ``poses``, their albedos where the close-ups take them, ``MeshPass``)."""
        # one bound mesh per distinct field (objects sharing fields share it), by the name
        # that stands for it
        names = list(self.tables.field_rep.values())

        def meshes(polytope) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
            # name -> (distinct rows, indices, how many indices are its triangles: they come first)
            out = {}
            for name in names:
                points, triangles = polytope(self.fields[name])
                out[name] = (
                    *lf_geometry.indexed(lf_geometry.volume_mesh(points, triangles)),
                    3 * len(triangles),
                )
            return out

        self.bounds = BoundMeshes(ctx, meshes(lf_geometry.hull_polytope), meshes(lf_geometry.box_polytope))
        stencil = stencil_gl(ctx)
        self._stencil = stencil
        self.gbuffer = GBufferPass(ctx, self._shaders, stencil)
        self.occlusion = OcclusionPass(ctx, self._shaders, stencil)
        self.shading = ShadingPass(ctx, self._shaders, stencil)
        self.mesh_pass = MeshPass(ctx, stencil)
        self.mesh_shadows = MeshShadowPass(ctx, self.mesh_pass)
        self.field_shadows = FieldShadowPass(ctx, self.tables.capacity.objects)
        self.units = PassUnits(ctx)
        self._fullscreen = ProgramVaos(ctx)
        self._fbo: moderngl.Framebuffer | None = None
        self._fbo_size = (0, 0)
        self.no_self = np.zeros(0, dtype=bool)
        """Per object of the last frame, whether it provably casts no shadow on what the camera
        sees of it (``lf_geometry.no_self_shadow``): its pixels skip the self-shadow lookup."""
        self.last_stats: dict[str, float] = dict.fromkeys(FRAME_COUNTS, 0)
        self.last_frame_stats: dict[str, float] = {}
        """Of the last ``render_to``: "draws", the GL draw and clear calls it issued (flat in
        objects and lights: a draw per lighting class, per visibility group and program and
        field mesh of the volumes); "mesh_draws", those of them that draw the objects drawn
        as their meshes and their shadow maps (per distinct mesh part: they grow with the
        close objects); "cpu_ms", the CPU time of the calling thread in it
        (``time.thread_time``: the renderer's Python and NumPy and the driver's work in that
        thread; on llvmpipe that includes vertex processing, which runs in the calling
        thread); "wall_ms", its wall time (no final wait for the GPU, but llvmpipe waits for
        a pass's rendering when the next one reads it); "prep_ms", the CPU time of its
        preparation before the first draw: tables, pair culling and lists, stencil plan."""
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
        self.units.forget(glos)
        self.bounds.drop(glos)
        self.mesh_pass.meshes.drop(glos)
        self.occlusion.drop(glos)
        self.field_shadows.drop(glos)

    # ------------------------------------------------------------------ scene -> GPU state
    def check_scene(self, scene: Scene) -> None:
        if self._checked == len(scene.lights):
            if self._checked_objects.same(scene.objects):
                return  # (the objects and the number of lights last found fit)
            now, changed = self._checked_objects.look(scene.objects, MOVED_SHARE)
            if changed is not None and all(scene.objects[j].name in self.fields for j in changed.tolist()):
                self._checked_objects.see(scene.objects, now)
                return  # (as many objects as were found to fit; those that changed have fields)
        if not self.fields.keys() >= set(map(_NAME, scene.objects)):  # (one set test, in C)
            missing = [o.name for o in scene.objects if o.name not in self.fields]
            raise BundleError(
                f"the bundle holds no fields for object(s) {', '.join(missing)}: bake them (lightslab bake --objects {','.join(missing)})"
            )
        self.tables.check(len(scene.objects), len(scene.lights))
        max_lights = self.max_lights()
        if len(scene.lights) > max_lights:
            info = self.ctx.info
            raise LightslabError(
                f"the light-field renderer supports at most {max_lights} lights on this device "
                f"(GL_MAX_TEXTURE_IMAGE_UNITS {info.get('GL_MAX_TEXTURE_IMAGE_UNITS')}, "
                f"GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS {info.get('GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS')}: "
                f"a visibility target of four lights each); the scene has {len(scene.lights)}"
            )
        self._checked = len(scene.lights)
        self._checked_objects.see(scene.objects)

    def max_lights(self) -> int:
        """Lights this device can light with: the light block's rows, and the visibility
        targets the lighting pass can read beside its other samplers."""
        info = self.ctx.info
        fragment = int(info.get("GL_MAX_TEXTURE_IMAGE_UNITS", 16)) - 9  # fields, G-buffer, VQ, maps
        combined = int(info.get("GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS", 48)) - int(Unit.VISIBILITY)
        return min(self.tables.capacity.lights, 4 * max(0, min(MAX_VISIBILITY, fragment, combined)))

    def _defines(self, scene: Scene) -> dict[str, object]:
        o = self.options
        if o.debug not in DEBUG_MODES:
            raise LightslabError(
                f"unknown debug output {o.debug!r}; expected one of {[k for k in DEBUG_MODES if k]}"
            )
        if o.debug == "shadow" and not 0 <= o.debug_light < max(1, len(scene.lights)):
            raise LightslabError(
                f"debug_light {o.debug_light}: no such light (the scene has {len(scene.lights)}, from 0)"
            )
        cap = o.field_map_mib
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, (int, float)) or not cap > 0
                                or not math.isfinite(cap)):  # fmt: skip
            raise LightslabError(
                f"field_map_mib must be a number of MiB > 0, or None for no cap; got {cap!r}"
            )
        return {
            **self.tables.capacity.defines(),
            "NUM_LIGHTS": len(scene.lights),
            "HAS_SPOT": any(lt.type == "spot" for lt in scene.lights),
            "SHADOWS": int(o.shadows) if len(scene.objects) > 1 else min(int(o.shadows), 1),
            "DEPTH_CORRECTION": o.depth_correction,
            "NORMAL_FIELD": o.normal_field,
            "SOFT_SHADOWS": o.soft_shadows,
            "MESH_SHADOWS": self._mesh_shadows(scene),
            "FIELD_MAPS": int(o.shadows) == 2 and len(scene.objects) > 1 and o.field_maps != "off",
            "DEBUG_MODE": DEBUG_MODES[o.debug],
            **getattr(self.atlas, "defines", dict)(),  # COMPRESSED and the VQ layout
        }

    def _mesh_shadows(self, scene: Scene) -> bool:
        """Whether the mesh-drawn objects' shadows come from their meshes this frame."""
        o = self.options
        return bool(o.mesh_closeups and o.mesh_shadows and o.shadows == 2 and len(scene.objects) > 1)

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
        start, cpu = time.perf_counter(), time.thread_time()
        counter = DrawCounter()
        try:
            self._render_to(scene, fbo, width, height, counter)
        finally:
            self._stencil.off()  # (after a shader error too: other code draws with the GL default)
        self.last_frame_stats = {
            "draws": counter.calls,
            "mesh_draws": counter.mesh_calls,
            "cpu_ms": (time.thread_time() - cpu) * 1e3,
            "wall_ms": (time.perf_counter() - start) * 1e3,
            "prep_ms": counter.prep_ms,
        }

    def _render_to(
        self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int, counter: DrawCounter
    ) -> None:
        self.check_scene(scene)
        self._checks.check(scene)
        stats = self.last_stats
        for key in stats:  # (every count the last frame left, 0 until this one sets it again)
            if not key.endswith("_ms"):
                stats[key] = 0
        defines = self._defines(scene)
        if not scene.objects:  # the background alone: no surface to draw or light
            self._background(scene, fbo, width, height, counter)
            return
        gprog = self.gbuffer.program(defines)
        oprogs = self.occlusion.programs(defines)
        sfull = self.shading.program(defines)
        cam = scene.camera
        view = look_at(cam.position, cam.target, cam.up)
        proj = perspective(cam.fov_y_deg, width / height, cam.near, cam.far)
        world_to_clip = proj @ view
        view_proj = _gl_mat(world_to_clip).tobytes()
        clock = PassClock(self.ctx, self.last_stats if self.time_passes else None)
        prep = time.thread_time()

        # Pass 1: proxies (each object's convex bound) -> nearest surface per pixel. It needs
        # the objects alone.
        placed = self.tables.upload_objects(scene)
        self.no_self = lf_geometry.no_self_shadow(
            scene.objects, scene.camera.position, placed.inverse, placed.table.centres, placed.table.halves,
            placed.table.codes,
        )  # fmt: skip
        shade_draws = self.shading.draws(defines, sfull, self.no_self)
        if len(shade_draws) > 1:  # (the classes' stencil values: ShadingPass.draws)
            classes = [
                (STENCIL_SKIP, np.flatnonzero(self.no_self)),
                (STENCIL_LOOKUP, np.flatnonzero(~self.no_self)),
            ]
        else:
            classes = [(STENCIL_LOOKUP, np.arange(len(scene.objects)))]
        meshes = self.bounds.bind(placed.table.field_names, placed.table.field_of)
        light_rows = self.tables.upload_lights(scene)
        o = self.options
        per_unit = pixels_per_unit(cam, height, placed.centres_w, placed.radii_w)
        footprint = placed.texels_w * per_unit  # (texel_pixels)
        share = MeshCloseups(o.mesh_closeups, o.mesh_start_px, o.mesh_full_px).share(footprint)
        if o.mesh_closeups and o.mesh_thin_parts:
            share = np.maximum(share, self.mesh_pass.thin_parts(scene, self.fields))
        share = self.mesh_pass.usable(scene, share)
        cast = np.zeros(len(share), dtype=bool)
        if defines["MESH_SHADOWS"] and scene.lights:
            cast = self.mesh_shadows.casters(
                self.tables.light_positions, share, placed.centres_w, placed.radii_w
            )
        occluders = self.tables.occluders(scene, placed, light_rows)
        triangles = np.zeros(len(share), dtype=np.int64)
        triangles[cast] = self.mesh_pass.triangle_counts(scene, np.flatnonzero(cast))
        shadow_plan = self.mesh_shadows.planned(
            scene,
            light_rows,
            cast,
            placed.centres_w,
            placed.radii_w,
            triangles,
            placed.radii_w * per_unit,  # (screen_radius)
            o.mesh_shadow_triangles,
            world_to_clip,
            placed.texels_w,
            placed.box,
            occluders,
        )
        self.tables.upload_mesh_share(share, cast)
        mesh_pairs = shadow_plan.mapped[:, None] & cast[None, :]
        quiet = self.tables.casts_nothing(scene, placed, light_rows)
        field_plan, field_key, volume = self.field_shadows.frame(
            scene,
            placed,
            occluders,
            o.field_maps if defines["FIELD_MAPS"] else "off",
            mesh_pairs & (share >= 1.0),
            (width, height),
            quiet,
            self.tables.light_positions,
            o.field_map_mib,
        )
        # pairs whose occluder casts from its mesh for a light with a tile test its map
        self.occlusion.list_pairs(
            scene,
            placed,
            self.tables.light_positions,
            self.options.bias_scale,
            self.options.volumes,
            mesh_pairs=mesh_pairs,
            mesh_only=share >= 1.0,
            occluders=occluders,
            map_only=field_plan.mapped[:, None] & (volume <= 0.0)[None, :],
            quiet=quiet,
        )
        stencil_of = np.zeros(len(scene.objects), dtype=np.int64)
        for value, members in classes:
            stencil_of[members] = value
        gdraws = classes
        if (share >= 1.0).any():  # objects drawn as their meshes alone have no proxies
            gdraws = [(v, m[share[m] < 1.0]) for v, m in classes]
        self.occlusion.arrange()
        inside = lf_gbuffer.from_inside(
            np.asarray(cam.position, dtype=np.float64),
            lf_gbuffer.near_radius(cam.near, cam.fov_y_deg, width / height),
            placed.centres_w,
            placed.halves_w,
        )
        inside &= share < 1.0
        gback = self.gbuffer.program(defines, front=False) if inside.any() else None
        gprogs = [gprog] if gback is None else [gprog, gback]
        for prog in gprogs:
            self._common(prog, scene)
            set_uniform(prog, "u_view_proj", view_proj, write=True)
        fields_tex = {Unit.AMBIENT: self.atlas.ambient, Unit.GEOMETRY: self.atlas.geometry}
        if isinstance(self.atlas, VQAtlas):
            fields_tex.update(self.atlas.textures())
        depth = self._gbuffer_targets(width, height).depth_attachment
        for prog in (*gprogs, *oprogs):
            set_uniform(prog, "u_volumes", Unit.VOLUMES)
            set_uniform(prog, "u_volume_verts", meshes.rows)
            set_uniform(prog, "u_mesh_offset", meshes.n_fields)
        counter.prep_ms = (time.thread_time() - prep) * 1e3
        self.tables.bind_buffers()
        self.units.begin()
        self.units.use(gprogs, {**fields_tex, Unit.VOLUMES: self.bounds.texture})
        self.gbuffer.draw(
            gprog, gback, self.bounds, gdraws, inside, footprint <= o.box_proxy_px, width, height, counter
        )
        if share.any():
            # the meshes of the objects in view (their sides and far plane: the pass clamps
            # depth, so what lies before the near plane is drawn); the others draw no pixel
            seen = spheres_in(world_to_clip, placed.centres_w, placed.radii_w, NO_NEAR)
            drawn = np.where(seen, share, 0.0)
            self.last_stats["mesh_objects"] = int(np.count_nonzero(drawn))
            mprog = self.mesh_pass.program(defines)
            self.tables.bind_blocks(mprog)
            self.last_stats["mesh_triangles"] = self.mesh_pass.draw(
                mprog, scene, drawn, stencil_of, view_proj, self.units, counter
            )

        sprogs = [p for p, _, _, _ in shade_draws]
        mesh_lights = shadow_plan.bits()
        for prog in (*oprogs, *sprogs):
            self._common(prog, scene)
            set_uniform(prog, "u_mesh_lights", mesh_lights)
        for prog in oprogs:
            set_uniform(prog, "u_view_proj", view_proj, write=True)
            set_uniform(prog, "u_bias_scale", float(self.options.bias_scale))
            set_uniform(prog, "u_gposition", Unit.GPOSITION)
            set_uniform(prog, "u_gnormal", Unit.GNORMAL)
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
        read_tex = {**fields_tex, **self.gbuffer.textures()}
        clock.lap("gbuffer_ms")

        # The shadow maps of the objects that cast from their meshes (lf_mesh_shadows).
        self.last_stats["mesh_shadow_lights"] = int(shadow_plan.mapped.sum())
        if defines["MESH_SHADOWS"]:
            self.last_stats["mesh_shadow_triangles"] = self.mesh_shadows.draw(
                scene,
                shadow_plan,
                share,
                placed.model,
                self.mesh_shadows.program(defines),
                self.tables.bind_blocks,
                self.units,
                counter,
            )
            self.last_stats["mesh_shadow_maps_kept"] = int(self.mesh_shadows.kept)
            read_tex.update(self.mesh_shadows.bind((*oprogs, *sprogs)))

        # The lights' shadow maps of the fields (lf_field_shadows), for the lights pass 2 skips.
        self.last_stats["field_map_lights"] = int(field_plan.mapped.sum())
        self.last_stats["field_map_boxes"] = len(field_plan.order)
        self.last_stats["field_map_face"] = int(field_plan.face) if field_plan.mapped.any() else 0
        if defines["FIELD_MAPS"]:
            fprog = self.field_shadows.program({**defines, "VOLUME_WIDTH": lf_gbuffer.VOLUME_WIDTH})
            self._common(fprog, scene)
            self.field_shadows.draw(
                field_plan,
                field_key,
                volume,
                fprog,
                self.bounds.box_triangles(),
                meshes.rows,
                meshes.n_fields,
                self.units,
                {**fields_tex, Unit.VOLUMES: self.bounds.texture},
                counter,
            )
            self.last_stats["field_maps_kept"] = int(self.field_shadows.kept)
            self.last_stats["field_map_tiles_drawn"] = self.field_shadows.redrawn
            read_tex.update(self.field_shadows.bind((*oprogs, *sprogs), field_plan.cols))

        # Pass 2: shadows between objects, only where a (light, occluder) shadow volume covers.
        if defines["SHADOWS"] == 2 and scene.lights:
            self.occlusion.draw(
                scene,
                oprogs,
                self.bounds,
                meshes,
                self._fullscreen,
                depth,
                width,
                height,
                counter,
                self.units,
                {**read_tex, Unit.VOLUMES: self.bounds.texture},
            )
            self.last_stats.update(self.occlusion.stats())
            read_tex.update(self.occlusion.textures(sprogs))
        clock.lap("occlude_ms")

        # Pass 3: lighting of the kept surfaces, once per covered pixel.
        self.units.use(sprogs, read_tex)
        self.shading.draw(shade_draws, self._fullscreen, fbo, depth, scene.background, width, height, counter)
        clock.lap("shade_ms")

    def _background(
        self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int, counter: DrawCounter
    ) -> None:
        """A frame of no objects: ``fbo`` cleared to the background, the G-buffer to no
        surface (``render_buffers`` reads it); every count of drawn things stays the 0 the
        frame starts it at."""
        self._gbuffer_targets(width, height)
        self.gbuffer.clear(counter)
        fbo.use()
        self.ctx.viewport = (0, 0, width, height)
        fbo.clear(*(float(x) for x in scene.background), 1.0)
        counter.add()

    def _gbuffer_targets(self, width: int, height: int) -> moderngl.Framebuffer:
        """The G-buffer at this size; a new one (a new depth) drops the passes' targets made on
        the old depth."""
        if self.gbuffer.resized(width, height):
            self.occlusion.release()
            self.shading.release()
        return self.gbuffer.targets(width, height)

    def _target(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._fbo is None or self._fbo_size != (width, height):
            self._release_fbo()
            self._fbo = image_target(
                self.ctx, width, height, f"the {width}x{height} image", "; render a smaller --size"
            )[0]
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

    def gpu_layout(self) -> tuple | None:
        """A cheap key of what the renderer has allocated on the GPU: its targets' size, the
        lights it last drew (their visibility targets), the rows of the lights' maps' atlas
        (0: none), whether the meshes' maps' atlas is made, its close-up meshes. Equal keys,
        the same ``gpu_bytes`` but for row textures grown with their rows; None before its
        first frame."""
        if self.gbuffer.framebuffer is None:
            return None
        return (
            tuple(self.gbuffer.size),
            self._checked,
            0 if self.field_shadows.map is None else self.field_shadows.map.height,
            self.mesh_shadows.map is not None,
            len(self.mesh_pass.gpus),
        )

    def gpu_bytes(self) -> dict[str, int]:
        """The GPU memory the renderer holds now, by part (``gl.resources``: the sizes its
        textures' and buffers' formats give): the fields, the lights' maps of the fields, the
        meshes' shadow maps, the G-buffer, pass 2's visibility targets and pair rows, the
        lighting pass, the close-up meshes, the scene tables, the bound meshes; ``other``: what
        the renderer keeps itself (``render``'s target); ``total``, their sum. Targets are made
        at the first frame that needs them, so it grows with what the frames drew."""
        out = resources_by_part(
            {
                "other": self,
                "fields": self.atlas,
                "field_maps": self.field_shadows,
                "mesh_shadows": self.mesh_shadows,
                "gbuffer": self.gbuffer,
                "pass2": self.occlusion,
                "shading": self.shading,
                "meshes": self.mesh_pass,
                "tables": self.tables,
                "bounds": self.bounds,
            }
        )
        out["total"] = sum(out.values())
        return out

    def release(self) -> None:
        """Free the GL objects of every part (those made, where the making was refused)."""
        made = self.__dict__
        if "_fbo" in made:
            self._release_fbo()
        for name in ("_fullscreen", "occlusion", "shading", "gbuffer", "mesh_shadows", "field_shadows",
                     "mesh_pass", "bounds", "tables", "_shaders", "atlas"):  # fmt: skip
            part = made.get(name)
            if part is not None:
                (part.release_all if name == "occlusion" else part.release)()
