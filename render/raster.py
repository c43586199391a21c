"""The raster baseline (``--renderer raster``): what a user would pick instead of light fields.

Rasterised meshes, shaded by docs/SCENE.md §2 (``shaders/shading.glsl``), with hard shadows from
per-light shadow maps recomputed every frame (objects and lights move). Forward multi-pass:

1. Ambient pass: every visible object once, writing depth and ``a ⊙ ambient``.
2. Per light: its shadow map (below), then an additive pass (blend ONE + ONE, depth LEQUAL
   against the ambient pass, no depth write; ``gl_Position`` is invariant so the depths are
   bit-identical) adding ``V·S·R·a⊙radiance·max(0, n·ω)/d²``.

One pass per light scales to any number of lights and needs one shadow map in memory at a
time; GLSL 330 cannot index sampler arrays dynamically and cube-map arrays are GL 4.0, so a
single pass over many lights would need one sampler per light unrolled by a define.

Shadow maps. moderngl attaches neither cube faces nor depth-array layers to a framebuffer,
so a light's six cube faces are six S×S tiles of one 3S×2S depth texture (a shadow atlas),
each drawn with its own 90° frustum and viewport; the lookup (``shaders/shadow_lookup.glsl``)
picks the face by the major axis and fetches the texel (no filtering). Depth-only with the
hardware depth test (early-z). A spot whose cone fits a 90° frustum gets one face aimed
along its axis, narrower and therefore sharper than a cube face; wider spots use the cube
without the faces the cone cannot reach. Near/far planes hug the objects the light can
reach, and the 24-bit depth quantum at the receiver is added to the bias.

Bias, in shadow texels at the receiver (so it scales with the scene and the map size, not
with absolute units): ``constant`` + ``slope`` · tan θ along the light ray, and a normal
offset of ``normal`` · sin θ texels along the geometric normal (θ between the geometric
normal and the light). Receivers are compared at the depth where their tangent plane meets
the texel centre's ray (receiver-plane depth), which removes most acne on flat surfaces
without the large slope bias that would detach shadows from their casters.

Known limit of the additive passes: two different surfaces at bit-identical depth in one pixel
(coplanar overlapping faces, duplicated triangles) are both lit, where a single pass would
show one; such geometry z-fights in any rasteriser.

Culling: objects outside the camera frustum are skipped in camera passes, objects outside a
light's range or spot cone in its pass, and per shadow face the objects outside its frustum.
Textures are sampled as the exact renderer does (bilinear, repeat, no mipmaps by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import moderngl
import numpy as np

from lightslab.core.errors import GLLimitError, LightslabError
from lightslab.core.geometry import gl_bytes, look_at, normalize, perspective, spheres_in
from lightslab.core.scene import Light, ObjectDesc, Scene, SceneChecks
from lightslab.gl.context import gl_limits, gpu_timer
from lightslab.gl.gpu_mesh import GpuMesh, GpuMeshCache
from lightslab.gl.resources import check_made, image_target
from lightslab.gl.shaders import ShaderCache

__all__ = ["CUBE_FACES", "RasterRenderer", "RasterStats", "ShadowBias"]

CUBE_FACES: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
)
"""(forward, up hint) of cube faces 0..5 = +x, -x, +y, -y, +z, -z (order assumed by the shader)."""

SPOT_FACE_MAX_HALF_DEG = 45.0
"""A spot whose outer cone (plus margin) fits this half angle gets one frustum, not a cube."""
_SPOT_MARGIN_DEG = 1.0
_FACE_HALF_DIAGONAL_DEG = math.degrees(math.atan(math.sqrt(2.0)))  # axis to corner of a face
_DEPTH_BITS = 24
_NEAR_FLOOR = 1e-3  # near >= far * this when a light stands inside an object's bounds


@dataclass(frozen=True)
class ShadowBias:
    """Shadow-map bias in shadow texels at the receiver (scale-free; see the module doc).

    Defaults from a sweep against the exact renderer (ball, box under grazing light, quadknot,
    bunny, spot, Duck; maps of 256, 1024 and 4096): with receiver-plane depth, any normal
    offset cost 1-3 dB (it detaches contact shadows), no bias at all costs 15-20 dB (acne),
    and constant/slope between 0.25 and 1 are within 0.5 dB of each other.
    """

    constant: float = 0.5
    """Depth bias, texels."""
    slope: float = 0.5
    """Extra depth bias per unit tan θ (θ: geometric normal vs light direction), texels."""
    normal: float = 0.0
    """Normal offset of the lookup point, texels times sin θ."""


@dataclass
class RasterStats:
    """What the last frame did (the benchmark plots frame time vs triangles and map size)."""

    triangles: int = 0
    """Triangles submitted to camera passes (ambient + every light pass)."""
    shadow_triangles: int = 0
    """Triangles submitted to shadow-map faces."""
    draw_calls: int = 0
    shadow_faces: int = 0
    """Shadow-map faces rendered (6 per point light, 1 per narrow spot, fewer when culled)."""
    lights_drawn: int = 0
    objects_drawn: int = 0
    """Objects in the camera frustum."""
    shadow_map_bytes: int = 0
    """GPU bytes of the shadow atlas (one, reused by every light)."""
    mesh_bytes: int = 0
    """GPU bytes of uploaded vertex/index buffers and textures."""
    frame_seconds: float | None = None
    """Wall time from finish() to finish() of the last ``render`` (None for ``render_to``
    unless ``timed``)."""
    gpu_seconds: float | None = None
    """GL timer-query time of the last timed frame, when ``time_queries`` is on."""
    per_light_faces: list[int] = field(default_factory=list)
    """Shadow faces rendered per light, in ``scene.lights`` order (0: light skipped)."""


@dataclass
class _Placed:
    mesh: GpuMesh
    model: np.ndarray
    center: np.ndarray
    radius: float
    bounds: np.ndarray


def _aabb_distance(point: np.ndarray, bounds: np.ndarray) -> float:
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(bounds[0] - point, point - bounds[1]))))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(normalize(a), normalize(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _meeting(view_proj: np.ndarray, placed: list[_Placed]) -> list[_Placed]:
    """Those of ``placed`` whose bounding spheres meet the frustum of ``view_proj``
    (``spheres_in``)."""
    if not placed:
        return []
    meets = spheres_in(view_proj, [p.center for p in placed], [p.radius for p in placed])
    return [p for p, m in zip(placed, meets.tolist(), strict=True) if m]


class RasterRenderer:
    """Rasterised docs/SCENE.md §2 with shadow maps; ``render`` for files, ``render_to`` for the viewer.

    ``shadow_size``: texels per shadow face side (S); the atlas is 3S × 2S, so S may reach a
    third of GL_MAX_TEXTURE_SIZE. ``pcf``: percentage-closer filtering radius in texels, 0 for
    one tap ((2·pcf + 1)² taps). ``shadows=False`` lights everything (V = 1). ``mipmaps``:
    trilinear texture filtering instead of the exact renderer's bilinear lookup.
    ``meshes`` / ``shaders`` may be shared with the viewer; the renderer then does not release
    them. ``time_queries``: also measure GPU time with a timer query in ``render`` (do not
    nest inside another timer query).
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        *,
        shadow_size: int = 1024,
        shadow_bias: ShadowBias | None = None,
        pcf: int = 0,
        shadows: bool = True,
        mipmaps: bool = False,
        meshes: GpuMeshCache | None = None,
        shaders: ShaderCache | None = None,
        time_queries: bool = False,
    ) -> None:
        if isinstance(shadow_size, bool) or not isinstance(shadow_size, int) or shadow_size < 16:
            raise LightslabError(f"shadow_size: expected an integer >= 16, got {shadow_size!r}")
        if isinstance(pcf, bool) or not isinstance(pcf, int) or not 0 <= pcf <= 4:
            raise LightslabError(f"pcf: expected an integer radius 0..4, got {pcf!r}")
        self.ctx = ctx
        self.limits = gl_limits(ctx)
        atlas_w = 3 * shadow_size
        if shadows and atlas_w > self.limits.max_texture_size:
            raise GLLimitError(
                f"shadow_size {shadow_size}: the shadow atlas is 3x{shadow_size} = {atlas_w} "
                f"texels wide, over GL_MAX_TEXTURE_SIZE {self.limits.max_texture_size} of "
                f"{self.limits.renderer}; use shadow_size <= {self.limits.max_texture_size // 3}"
            )
        self.shadow_size = shadow_size
        self.shadow_bias = shadow_bias or ShadowBias()
        self.pcf = pcf
        self.shadows = shadows
        self.time_queries = time_queries
        self._own_meshes = meshes is None
        self._own_shaders = shaders is None
        self.meshes = meshes if meshes is not None else GpuMeshCache(ctx, mipmaps=mipmaps)
        self.shaders = shaders if shaders is not None else ShaderCache(ctx)
        self.stats = RasterStats()
        self._checks = SceneChecks()
        """Values set in code that no image can be drawn from refused (``core.scene``)."""
        self._programs: dict[str, moderngl.Program] = {}
        self._atlas: moderngl.Texture | None = None
        self._atlas_fbo: moderngl.Framebuffer | None = None
        self._target: tuple[moderngl.Texture, moderngl.Renderbuffer, moderngl.Framebuffer] | None
        self._target = None
        self._target_size: tuple[int, int] | None = None

    # -- public ---------------------------------------------------------------------------

    def render(self, scene: Scene, width: int, height: int) -> np.ndarray:
        """Linear float32 (H, W, 3) image of §2, row 0 at the top; ``background`` where empty."""
        fbo = self._offscreen(width, height)
        with gpu_timer(self.ctx, query=self.time_queries) as timer:
            self.render_to(scene, fbo, width, height)
        self.stats.frame_seconds = timer.seconds
        self.stats.gpu_seconds = timer.gpu_seconds
        data = fbo.read(viewport=(0, 0, width, height), components=3, dtype="f4")
        image = np.frombuffer(data, dtype=np.float32).reshape(height, width, 3)
        return np.ascontiguousarray(image[::-1])  # GL reads bottom row first

    def render_to(
        self,
        scene: Scene,
        fbo: moderngl.Framebuffer,
        width: int,
        height: int,
        *,
        timed: bool = False,
    ) -> None:
        """Draw ``scene`` into ``fbo`` (needs a depth attachment), clearing it first.

        Colour is linear (the caller encodes to sRGB for display). No readback; with
        ``timed`` the frame is bracketed by ``ctx.finish()`` and ``stats.frame_seconds`` set.
        """
        if timed:
            with gpu_timer(self.ctx, query=self.time_queries) as timer:
                self._draw(scene, fbo, width, height)
            self.stats.frame_seconds = timer.seconds
            self.stats.gpu_seconds = timer.gpu_seconds
        else:
            self._draw(scene, fbo, width, height)

    def raster_stats(self) -> RasterStats:
        """Figures of the last frame (a copy)."""
        s = self.stats
        return RasterStats(**{**s.__dict__, "per_light_faces": list(s.per_light_faces)})

    @property
    def shadow_map_bytes(self) -> int:
        """GPU bytes of the shadow atlas: 3S × 2S depth texels, 4 bytes each (DEPTH24 padded)."""
        return 6 * self.shadow_size * self.shadow_size * 4 if self.shadows else 0

    def release(self) -> None:
        """Free every GL object this renderer made (and the caches it owns)."""
        for program in self._programs.values():
            self.meshes.forget_program(program)
        self._programs.clear()
        self._release_target()
        for obj in (self._atlas_fbo, self._atlas):
            if obj is not None:
                obj.release()
        self._atlas_fbo = self._atlas = None
        if self._own_meshes:
            self.meshes.release()
        if self._own_shaders:
            self.shaders.release()

    # -- frame ----------------------------------------------------------------------------

    def _program(self, role: str) -> moderngl.Program:
        if role == "shadow":
            program = self.shaders.program("shadow_cube.vert", "shadow_cube.frag")
        elif role == "ambient":
            program = self.shaders.program("raster.vert", "raster.frag", defines={"AMBIENT_PASS": 1})
        else:
            defines = {"AMBIENT_PASS": 0, "SHADOWS": int(self.shadows), "PCF_RADIUS": self.pcf}
            program = self.shaders.program("raster.vert", "raster.frag", defines=defines)
        old = self._programs.get(role)
        if old is not None and old is not program:  # hot reload replaced it
            self.meshes.forget_program(old)
        self._programs[role] = program
        return program

    def _draw(self, scene: Scene, fbo: moderngl.Framebuffer, width: int, height: int) -> None:
        ctx = self.ctx
        self._checks.check(scene)
        stats = RasterStats(shadow_map_bytes=self.shadow_map_bytes)
        cam = scene.camera
        view = look_at(cam.position, cam.target, cam.up)
        proj = perspective(cam.fov_y_deg, width / height, cam.near, cam.far)
        view_proj = proj @ view
        placed = [self._place(obj) for obj in scene.objects]
        stats.mesh_bytes = self.meshes.byte_size
        visible = _meeting(view_proj, placed)
        stats.objects_drawn = len(visible)

        previous_fbo = ctx.fbo  # bound again at the end: the caller's binding survives a frame
        try:
            self._use(fbo, width, height, depth_mask=True)
            bg = [float(c) for c in scene.background]
            fbo.clear(bg[0], bg[1], bg[2], 1.0, depth=1.0)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
            ctx.depth_func = "<"

            ambient = self._program("ambient")
            ambient["u_view_proj"].write(gl_bytes(view_proj))
            amb = np.asarray(scene.ambient.color, dtype=np.float64) * scene.ambient.intensity
            ambient["u_ambient"].value = tuple(float(c) for c in amb)
            self._set(ambient, "u_albedo_texture", 0)
            self._draw_objects(ambient, visible, stats)

            light_prog = self._program("light")
            for light in scene.lights:
                radiance = np.asarray(light.color, dtype=np.float64) * light.intensity
                if not np.any(radiance > 0):
                    stats.per_light_faces.append(0)
                    continue
                lit = [p for p in placed if self._reaches(light, p)]
                receivers = [p for p in lit if any(p is v for v in visible)]
                if not receivers:
                    stats.per_light_faces.append(0)
                    continue
                shadow_uniforms = self._shadow_pass(light, lit, stats) if self.shadows else {}
                self._use(fbo, width, height, depth_mask=False)
                ctx.enable(moderngl.BLEND)
                ctx.blend_func = moderngl.ONE, moderngl.ONE
                ctx.blend_equation = moderngl.FUNC_ADD
                ctx.depth_func = "<="
                light_prog["u_view_proj"].write(gl_bytes(view_proj))
                self._set_light(light_prog, light, radiance, cam.position, shadow_uniforms)
                self._draw_objects(light_prog, receivers, stats)
                ctx.disable(moderngl.BLEND)
                stats.lights_drawn += 1
        finally:
            fbo.depth_mask = True
            ctx.disable(moderngl.BLEND)
            ctx.depth_func = "<"  # moderngl cannot read it back; "<" is its default
            if previous_fbo is not None and previous_fbo is not fbo:
                previous_fbo.use()
        self.stats = stats

    @staticmethod
    def _use(fbo: moderngl.Framebuffer, width: int, height: int, *, depth_mask: bool) -> None:
        fbo.depth_mask = depth_mask
        fbo.use()
        fbo.viewport = (0, 0, width, height)

    def _place(self, obj: ObjectDesc) -> _Placed:
        mesh = self.meshes.for_object(obj)
        model = obj.model_matrix()
        center, radius = mesh.world_sphere(model)
        return _Placed(mesh, model, center, radius, mesh.world_bounds(model))

    def _draw_objects(self, program: moderngl.Program, objs: list[_Placed], stats: RasterStats) -> None:
        textured = program.get("u_albedo_texture", None) is not None
        for p in objs:
            program["u_model"].write(gl_bytes(p.model))
            for part in p.mesh.parts:
                if textured:
                    (part.texture or self.meshes.white).use(location=0)
                part.vertex_array(self.ctx, program).render(moderngl.TRIANGLES)
                stats.draw_calls += 1
                stats.triangles += part.triangle_count

    @staticmethod
    def _set(program: moderngl.Program, name: str, value: object) -> None:
        """Set a uniform the GLSL compiler may have removed (unused under some defines)."""
        member = program.get(name, None)
        if member is not None:
            member.value = value

    # -- lights ---------------------------------------------------------------------------

    @staticmethod
    def _reaches(light: Light, p: _Placed) -> bool:
        """Can the light add anything to the object (range and spot cone, conservatively)?"""
        lpos = np.asarray(light.position, dtype=np.float64)
        to = p.center - lpos
        dist = float(np.linalg.norm(to))
        if light.range > 0 and dist - p.radius > light.range:
            return False
        if light.type == "spot" and dist > p.radius:
            spread = math.degrees(math.asin(min(1.0, p.radius / dist)))
            if _angle_deg(to, np.asarray(light.direction)) > light.outer_cone_deg + spread:
                return False
        return True

    def _set_light(
        self,
        program: moderngl.Program,
        light: Light,
        radiance: np.ndarray,
        eye: tuple[float, float, float],
        shadow_uniforms: dict,
    ) -> None:
        s = self._set
        s(program, "u_camera_position", tuple(float(c) for c in eye))
        s(program, "u_light.position", tuple(float(c) for c in light.position))
        s(program, "u_light.radiance", tuple(float(c) for c in radiance))
        spot = light.type == "spot"
        s(program, "u_light.is_spot", spot)
        direction = normalize(np.asarray(light.direction, dtype=np.float64))
        s(program, "u_light.direction", tuple(float(c) for c in direction))
        s(program, "u_light.cos_inner", math.cos(math.radians(light.inner_cone_deg)))
        s(program, "u_light.cos_outer", math.cos(math.radians(light.outer_cone_deg)))
        s(program, "u_light.range", float(light.range))
        s(program, "u_albedo_texture", 0)
        if not self.shadows:
            return
        b = self.shadow_bias
        s(program, "u_shadow_bias", (float(b.constant), float(b.slope), float(b.normal)))
        s(program, "u_shadow_atlas", 1)
        self._atlas.use(location=1)
        for name, value in shadow_uniforms.items():
            member = program.get(name, None)
            if member is None:
                continue
            if isinstance(value, np.ndarray):
                member.write(np.ascontiguousarray(value, dtype=np.float32).tobytes())
            else:
                member.value = value

    def _faces(self, light: Light) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, bool]:
        """(forward, up hint) per face, 1/tan(half fov), and whether it is one spot frustum."""
        if light.type == "spot":
            half = light.outer_cone_deg + _SPOT_MARGIN_DEG
            direction = normalize(np.asarray(light.direction, dtype=np.float64))
            if half <= SPOT_FACE_MAX_HALF_DEG:
                hint = np.eye(3)[int(np.argmin(np.abs(direction)))]
                return [(direction, hint)], 1.0 / math.tan(math.radians(half)), True
        return [(np.asarray(f), np.asarray(u)) for f, u in CUBE_FACES], 1.0, False

    def _shadow_pass(self, light: Light, casters: list[_Placed], stats: RasterStats) -> dict:
        """Render the light's shadow atlas; returns the lookup uniforms for the light pass."""
        ctx = self.ctx
        size = self.shadow_size
        lpos = np.asarray(light.position, dtype=np.float64)
        far = max((float(np.linalg.norm(p.center - lpos)) + p.radius for p in casters), default=1.0)
        if light.range > 0:
            far = min(far, float(light.range))
        far *= 1.01
        near = min((_aabb_distance(lpos, p.bounds) for p in casters), default=far) * 0.9
        near = max(near, far * _NEAR_FLOOR)
        faces, scale, single = self._faces(light)
        fov = 2.0 * math.degrees(math.atan(1.0 / scale))
        proj = perspective(fov, 1.0, near, far)

        if self._atlas is None:
            atlas = ctx.depth_texture((3 * size, 2 * size))
            check_made(
                ctx, f"the raster renderer's {3 * size}x{2 * size} shadow atlas", (atlas,),
                "; give a smaller shadow_size (lightslab render --shadow-size)",
            )  # fmt: skip
            self._atlas = atlas
            self._atlas.compare_func = ""  # raw depths through texelFetch
            self._atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._atlas_fbo = ctx.framebuffer(depth_attachment=self._atlas)
        fbo = self._atlas_fbo
        fbo.depth_mask = True
        fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.depth_func = "<"
        program = self._program("shadow")

        right = np.zeros((6, 3))
        up = np.zeros((6, 3))
        fwd = np.zeros((6, 3))
        spot_dir = normalize(np.asarray(light.direction, dtype=np.float64))
        drawn = 0
        mask = 0
        for f, (forward, hint) in enumerate(faces):
            view = look_at(lpos, lpos + forward, hint)
            right[f], up[f], fwd[f] = view[0, :3], view[1, :3], -view[2, :3]
            if light.type == "spot" and not single:
                reach = light.outer_cone_deg + _FACE_HALF_DIAGONAL_DEG + _SPOT_MARGIN_DEG
                if _angle_deg(forward, spot_dir) > reach:
                    continue  # the cone cannot reach this face (masked off: lit, S = 0)
            face_vp = proj @ view
            inside = _meeting(face_vp, casters)
            if not inside:
                continue
            tile = ((f % 3) * size, (f // 3) * size, size, size)
            fbo.viewport = tile
            fbo.clear(depth=1.0, viewport=tile)  # only faces drawn: the others are masked off
            program["u_face_view_proj"].write(gl_bytes(face_vp))
            for p in inside:
                program["u_model"].write(gl_bytes(p.model))
                for part in p.mesh.parts:
                    part.vertex_array(ctx, program).render(moderngl.TRIANGLES)
                    stats.draw_calls += 1
                    stats.shadow_triangles += part.triangle_count
            drawn += 1
            mask |= 1 << f
        stats.shadow_faces += drawn
        stats.per_light_faces.append(drawn)
        # Depth quantum of a 24-bit perspective depth at distance z along the face axis:
        # dz = z² (f - n) / (f n) · 2^-24; doubled for rounding on both sides of the compare.
        quantum = 2.0 * (far - near) / (far * near) * 2.0**-_DEPTH_BITS
        return {
            "u_shadow_faces": 1 if single else 6,
            "u_face_mask": mask,
            "u_shadow_size": size,
            "u_face_right": right,
            "u_face_up": up,
            "u_face_fwd": fwd,
            "u_face_scale": float(scale),
            "u_shadow_near": float(near),
            "u_shadow_far": float(far),
            "u_shadow_z_quantum": float(quantum),
        }

    # -- offscreen target -----------------------------------------------------------------

    def _offscreen(self, width: int, height: int) -> moderngl.Framebuffer:
        if width <= 0 or height <= 0:
            raise LightslabError(f"image size: expected positive width and height, got {width}x{height}")
        limit = min(self.limits.max_texture_size, self.limits.max_renderbuffer_size)
        if width > limit or height > limit:
            raise GLLimitError(
                f"image size {width}x{height}: over the render-target limit {limit} of {self.limits.renderer}"
            )
        if self._target is None or self._target_size != (width, height):
            self._release_target()
            fbo, color, depth = image_target(
                self.ctx, width, height, f"the raster renderer's {width}x{height} image", "; render a smaller --size",
                depth_texture=False,
            )  # fmt: skip
            self._target = (color, depth, fbo)
            self._target_size = (width, height)
        return self._target[2]

    def _release_target(self) -> None:
        if self._target is not None:
            for obj in reversed(self._target):
                obj.release()
        self._target = None
        self._target_size = None
