"""Click-to-select: an ID pass around the cursor (objects' meshes and lights' marker spheres).

Only a ``WINDOW`` x ``WINDOW`` pixel target is rendered: a pick matrix in front of the
camera's projection maps the pixels around the cursor to the whole target, so a click costs
one small draw of every mesh, not a window-sized pass. The target is R32F: objects write
``i + 1``, lights ``-(j + 1)`` (``app_state.pick_id_of``), the clear value 0 is "nothing".
The light-field renderer draws proxy boxes, not meshes, so the meshes come from the
shared ``GpuMeshCache`` (the raster renderer's): what is picked is the surface under the
cursor, not the box around it.

Lights are spheres of a constant size on screen (``marker_px``), drawn after the objects
without a depth test, so a light in front of or behind a surface is always clickable, the
way its marker is always drawn on top. A miss at the cursor takes the nearest hit in the
window (a few pixels of tolerance for thin limbs and small markers).
"""

from __future__ import annotations

import math

import moderngl
import numpy as np

from lightslab.core.geometry import gl_bytes
from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.render.lf_geometry import model_matrices
from lightslab.viewer.camera_control import view_proj

__all__ = ["Picker", "pick_matrix", "uv_sphere"]

WINDOW = 9
"""Side of the ID target in pixels (odd: the cursor's pixel is the centre)."""
MARKER_PX = 9.0
"""Radius of a light's pickable sphere on screen, pixels."""


def uv_sphere(stacks: int = 8, slices: int = 12) -> np.ndarray:
    """Triangle list (N, 3) float32 of a unit sphere: the light markers of the ID pass."""
    verts = []
    for i in range(stacks):
        t0, t1 = math.pi * i / stacks, math.pi * (i + 1) / stacks
        for j in range(slices):
            p0, p1 = 2 * math.pi * j / slices, 2 * math.pi * (j + 1) / slices

            def pt(t: float, p: float) -> tuple[float, float, float]:
                return (math.sin(t) * math.cos(p), math.cos(t), math.sin(t) * math.sin(p))

            a, b, c, d = pt(t0, p0), pt(t0, p1), pt(t1, p1), pt(t1, p0)
            verts += [a, b, c, a, c, d]
    return np.asarray(verts, dtype=np.float32)


def pick_matrix(x: float, y: float, width: int, height: int, window: int = WINDOW) -> np.ndarray:
    """Clip -> clip matrix that maps the ``window``-pixel square centred on window pixel
    (floor(x), floor(y)) (y down) to the whole viewport of a window x window target."""
    px, py = math.floor(x) + 0.5, math.floor(y) + 0.5
    xn = px / width * 2.0 - 1.0
    yn = 1.0 - py / height * 2.0
    sx, sy = width / window, height / window
    m = np.eye(4)
    m[0, 0], m[0, 3] = sx, -sx * xn
    m[1, 1], m[1, 3] = sy, -sy * yn
    return m


class Picker:
    """ID-buffer picking on the viewer's context; ``release()`` frees its GL objects."""

    def __init__(self, ctx: moderngl.Context, meshes: GpuMeshCache, shaders: ShaderCache) -> None:
        self.ctx = ctx
        self.meshes = meshes
        self.shaders = shaders
        self._color = ctx.texture((WINDOW, WINDOW), 1, dtype="f4")
        self._depth = ctx.depth_renderbuffer((WINDOW, WINDOW))
        self._sphere = ctx.buffer(uv_sphere().tobytes())
        check_made(ctx, "the viewer's picking window", (self._color, self._depth, self._sphere))
        self._fbo = ctx.framebuffer(color_attachments=[self._color], depth_attachment=self._depth)
        self._sphere_vao: moderngl.VertexArray | None = None
        self._program: moderngl.Program | None = None
        self.drawn = 0
        """Objects the last ``id_window`` drew."""

    def _prog(self) -> moderngl.Program:
        program = self.shaders.program("pick.vert", "pick.frag")
        if program is not self._program:  # first use or hot reload: rebuild vertex arrays
            if self._program is not None:
                self.meshes.forget_program(self._program)
            if self._sphere_vao is not None:
                self._sphere_vao.release()
            self._sphere_vao = self.ctx.vertex_array(program, [(self._sphere, "3f", "in_position")])
            self._program = program
        return program

    @staticmethod
    def _meet_window(cam, meshes: list, models: np.ndarray, view_proj_m: np.ndarray, width: int, height: int,
                     x: float, y: float) -> np.ndarray:  # fmt: skip
        """(n,) whether each object's world bounding sphere meets the cone around the ray
        through window pixel (x, y) that holds the ``WINDOW``-pixel square around it (its
        half-diagonal, with a quarter to spare): those alone can write the ID window.
        ``view_proj_m``: the camera's world -> clip matrix."""
        ndc_x = (math.floor(x) + 0.5) / width * 2.0 - 1.0
        ndc_y = 1.0 - (math.floor(y) + 0.5) / height * 2.0
        far = np.linalg.inv(view_proj_m) @ np.array([ndc_x, ndc_y, 1.0, 1.0])
        eye = np.asarray(cam.position, dtype=np.float64)
        ray = far[:3] / far[3] - eye
        ray /= max(float(np.linalg.norm(ray)), 1e-30)
        # a pixel spans at most this per unit of distance along any ray (its depth is no more)
        per_px = 2.0 * math.tan(math.radians(cam.fov_y_deg) / 2.0) / max(height, 1)
        spread = 1.25 * (WINDOW / 2.0) * math.sqrt(2.0) * per_px
        centres = np.array([m.center for m in meshes], dtype=np.float64).reshape(-1, 3)
        centres = np.einsum("nij,nj->ni", models[:, :3, :3], centres) + models[:, :3, 3]
        radii = np.array([m.radius for m in meshes], dtype=np.float64) * np.linalg.norm(
            models[:, :3, 0], axis=1
        )
        rel = centres - eye
        along = rel @ ray
        across = np.linalg.norm(rel - along[:, None] * ray, axis=1)
        # (an eye inside a sphere has |along| and across within its radius: it passes too)
        reach = radii * math.sqrt(1.0 + spread * spread) + np.maximum(along, 0.0) * spread
        return (along >= -radii) & (across <= reach)

    def id_window(
        self, scene: Scene, width: int, height: int, x: float, y: float, marker_px: float = MARKER_PX,
        cull: bool = True,
    ) -> np.ndarray:  # fmt: skip
        """The (WINDOW, WINDOW) float32 ids around window pixel (x, y), row 0 at the top.
        ``cull``: draw only the objects whose bounding spheres can reach the window (a click
        in a crowd of 1,000 draws the few under the cursor); ``drawn`` counts them."""
        ctx = self.ctx
        program = self._prog()
        view, proj = view_proj(scene.camera, width, height)
        vp = pick_matrix(x, y, width, height) @ proj @ view
        program["u_view_proj"].write(gl_bytes(vp))
        previous = ctx.fbo
        try:
            self._fbo.use()
            ctx.viewport = (0, 0, WINDOW, WINDOW)
            self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
            meshes = [self.meshes.for_object(obj) for obj in scene.objects]
            models = model_matrices(scene.objects)
            drawn = np.arange(len(meshes))
            if cull:
                meet = self._meet_window(scene.camera, meshes, models, proj @ view, width, height, x, y)
                drawn = np.flatnonzero(meet)
            self.drawn = len(drawn)
            for i in drawn.tolist():
                program["u_model"].write(gl_bytes(models[i]))
                program["u_id"].value = float(i + 1)
                for part in meshes[i].parts:
                    part.vertex_array(ctx, program).render(moderngl.TRIANGLES)
            ctx.disable(moderngl.DEPTH_TEST)
            cam = scene.camera
            eye = np.asarray(cam.position, dtype=np.float64)
            forward = np.asarray(cam.target, dtype=np.float64) - eye
            forward /= max(float(np.linalg.norm(forward)), 1e-30)
            per_px = 2.0 * math.tan(math.radians(cam.fov_y_deg) / 2) / max(height, 1)
            assert self._sphere_vao is not None
            for j, light in enumerate(scene.lights):
                pos = np.asarray(light.position, dtype=np.float64)
                depth = float(np.dot(pos - eye, forward))
                if depth <= cam.near:
                    continue
                model = np.eye(4)
                model[:3, :3] *= depth * per_px * marker_px
                model[:3, 3] = pos
                program["u_model"].write(gl_bytes(model))
                program["u_id"].value = float(-(j + 1))
                self._sphere_vao.render(moderngl.TRIANGLES)
            data = np.frombuffer(self._color.read(), dtype=np.float32).reshape(WINDOW, WINDOW)
        finally:
            if previous is not None and previous is not self._fbo:
                previous.use()
            else:
                bind_default_framebuffer(ctx)
        return np.ascontiguousarray(data[::-1])

    def pick(
        self, scene: Scene, width: int, height: int, x: float, y: float, marker_px: float = MARKER_PX
    ) -> int:
        """Id under window pixel (x, y) (y down): i + 1 for object i, -(j + 1) for light j,
        0 for nothing; the nearest hit within the window when the cursor's pixel is empty."""
        ids = self.id_window(scene, width, height, x, y, marker_px)
        c = WINDOW // 2
        if ids[c, c] != 0:
            return int(round(float(ids[c, c])))
        rows, cols = np.nonzero(ids)
        if len(rows) == 0:
            return 0
        k = int(np.argmin((rows - c) ** 2 + (cols - c) ** 2))
        return int(round(float(ids[rows[k], cols[k]])))

    def release(self) -> None:
        if self._program is not None:
            self.meshes.forget_program(self._program)
        if self._sphere_vao is not None:
            self._sphere_vao.release()
            self._sphere_vao = None
        bind_default_framebuffer(self.ctx)
        self._fbo.release()
        self._color.release()
        self._depth.release()
        self._sphere.release()
