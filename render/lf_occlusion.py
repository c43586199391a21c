"""Pass 2 of the light-field frame: shadows between objects. The shadow volume of every
(light, occluder) pair that may cast, extruded on the GPU from the occluder's bound to the far
side of the scene's box or to infinity (``lf_occlude.vert``), depth-tested against the
G-buffer and stencil-tested off the background and the occluder's own pixels; where a volume
begins in front of a surface point P, the segment P -> light is looked up in the occluder's
field (``lf_occlude.frag``). Visibility lands in RGBA8 targets, four lights each, by MIN
blending.
"""

from __future__ import annotations

import moderngl
import numpy as np

from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render import lf_geometry
from lightslab.render.lf_common import ProgramVaos, Unit, on_depth, set_uniform
from lightslab.render.lf_gbuffer import STENCIL_BACKGROUND, VOLUME_WIDTH, BoundMeshes, Meshes
from lightslab.render.lf_tables import MAX_OBJECTS, Placed

GL_DEPTH_CLAMP = 0x864F  # core since GL 3.2; moderngl has no flag for it


class OcclusionPass:
    """The pairs of a frame, the visibility targets, and the volumes' draws."""

    def __init__(self, ctx: moderngl.Context, shaders: ShaderCache, stencil: StencilGL) -> None:
        self.ctx, self.shaders, self.stencil = ctx, shaders, stencil
        self.visibility: list[tuple[moderngl.Framebuffer, moderngl.Texture]] = []
        self._vis_depth = None
        self.pair_rows: list[int] = []
        """The listed pairs (light * MAX_OBJECTS + object), in the order they are drawn."""
        self.pair_caps: list[tuple[float, ...]] = []
        """Far-cap plane (n, d) of each listed pair, n = 0: none."""
        self.pair_draws: list[tuple[tuple[int, int], tuple[int, int]]] = []
        """Per visibility target: (first, count) in ``pair_rows`` of its far and of its near pairs."""
        self.fullscreen_pairs: list[tuple[int, int]] = []
        self.n_pairs = 0
        self.n_near = 0

    def programs(self, defines: dict[str, object]) -> tuple[moderngl.Program, moderngl.Program]:
        """The occlusion programs with the lookup from P's end, and without (``near_light``)."""
        dv = {**defines, "VOLUME_WIDTH": VOLUME_WIDTH}
        occl = self.shaders.program(vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines=dv)
        occl_far = self.shaders.program(
            vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines={**dv, "REVERSE_LOOKUP": 0}
        )
        return occl, occl_far

    def list_pairs(self, scene: Scene, placed: Placed, bias_scale: float) -> None:
        """The (light, occluder) pairs that may cast, culled by range and cone; those whose
        segment camera -> light meets the occluder's box are drawn full-screen (the camera is
        inside their volume), the rest as volumes, by program: with the lookup from P's end
        (the light near the occluder's box) or without."""
        table, inverse = placed.table, placed.inverse
        centres, halves = table.centres, table.halves
        self.fullscreen_pairs, self.n_pairs, self.n_near = [], 0, 0
        far_pairs: list[list[int]] = [[] for _ in range(-(-len(scene.lights) // 4))]
        near_pairs: list[list[int]] = [[] for _ in far_pairs]
        for i, lt in enumerate(scene.lights):
            may = lf_geometry.occluder_mask(lt, placed.centres_w, placed.radii_w)
            full = lf_geometry.segment_meets_boxes(
                scene.camera.position, lt.position, inverse, centres, halves
            )
            fullscreen = full & may
            self.fullscreen_pairs += [(i, int(j)) for j in np.flatnonzero(fullscreen)]
            self.n_pairs += int(may.sum())
            near = lf_geometry.near_light(
                lt.position, inverse, centres, halves, table.n_st, float(bias_scale)
            )
            drawn = may & ~fullscreen
            pairs = i * MAX_OBJECTS + np.flatnonzero(drawn)
            far_pairs[i // 4] += pairs[~near[drawn]].tolist()
            near_pairs[i // 4] += pairs[near[drawn]].tolist()
            self.n_near += int((drawn & near).sum())
        positions = np.array([lt.position for lt in scene.lights], dtype=np.float64).reshape(-1, 3)
        caps = lf_geometry.far_caps(positions, placed.centres_w, placed.halves_w)
        self._order(far_pairs, near_pairs, caps)

    def _order(self, far_pairs: list[list[int]], near_pairs: list[list[int]], caps: np.ndarray) -> None:
        """Every visibility target's pairs, its far then its near ones, in the order they are
        drawn: a draw per listed pair, its pair and far-cap plane ((light, object) -> plane)
        in uniforms, so no vertex is processed for a pair that casts nothing."""
        rows: list[int] = []
        self.pair_draws = []
        for far, near in zip(far_pairs, near_pairs, strict=True):
            self.pair_draws.append(((len(rows), len(far)), (len(rows) + len(far), len(near))))
            rows += far + near
        self.pair_rows = rows
        light, obj = np.divmod(np.asarray(rows, dtype=np.int64), MAX_OBJECTS)
        self.pair_caps = [tuple(c) for c in caps[light, obj].astype(np.float64).tolist()]

    def draw(
        self,
        scene: Scene,
        progs: tuple[moderngl.Program, moderngl.Program],
        bound: BoundMeshes,
        meshes: Meshes,
        own_masks: np.ndarray,
        fullscreen: ProgramVaos,
        depth: moderngl.Texture,
        width: int,
        height: int,
    ) -> None:
        """Shadow volumes of every listed pair into the visibility targets: the pairs whose
        light is far outside the occluder's box by the program without the lookup from P's
        end, the rest, and the pairs drawn full-screen, by the one with it."""
        prog, far_prog = progs
        n_targets = (len(scene.lights) + 3) // 4
        self._targets(n_targets, width, height, depth)
        for vfbo, _ in self.visibility:
            vfbo.clear(1.0, 1.0, 1.0, 1.0)  # colour only: their depth mask is off
        self.ctx.enable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self.ctx.enable_direct(GL_DEPTH_CLAMP)  # volumes reach infinity: no far-plane clipping
        self.ctx.blend_equation = moderngl.MIN
        self.ctx.blend_func = moderngl.ONE, moderngl.ONE
        self.ctx.cull_face = "back"
        self.ctx.depth_func = "<"  # the volume's front face must lie in front of the receiver
        # and a surface there, not the occluder's own (stencil_codes): set per pair below
        vao = fullscreen.get(prog)
        # (targets kept from a scene with more lights have nothing to draw)
        for t, (vfbo, _) in enumerate(self.visibility[: len(self.pair_draws)]):
            vfbo.use()
            self.ctx.viewport = (0, 0, width, height)
            base = 4 * t
            n_lights = min(4, len(scene.lights) - base)
            for p, (first, count) in zip((far_prog, prog), self.pair_draws[t], strict=True):
                set_uniform(p, "u_fullscreen", 0)
                # a draw per pair: its test culls its occluder's pixels
                for row in range(first, first + count):
                    j = self.pair_rows[row] % MAX_OBJECTS
                    self.stencil.test("!=", STENCIL_BACKGROUND, int(own_masks[j]))
                    set_uniform(p, "u_pair", self.pair_rows[row])
                    set_uniform(p, "u_cap", self.pair_caps[row])
                    bound.vao(p).render(
                        moderngl.TRIANGLES, vertices=meshes.volume[j], first=j * meshes.stride
                    )
            for li, j in self.fullscreen_pairs:
                if base <= li < base + n_lights:
                    self.stencil.test("!=", STENCIL_BACKGROUND, int(own_masks[j]))
                    set_uniform(prog, "u_fullscreen", 1)
                    set_uniform(prog, "u_pair", li * MAX_OBJECTS + j)
                    vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self.stencil.off()
        self.ctx.disable_direct(GL_DEPTH_CLAMP)
        self.ctx.blend_equation = moderngl.FUNC_ADD
        self.ctx.depth_func = "<="

    def stats(self) -> dict[str, int]:
        return {
            "shadow_volumes": self.n_pairs - len(self.fullscreen_pairs),
            "near_volumes": self.n_near,
            "fullscreen_volumes": len(self.fullscreen_pairs),
        }

    def textures(self, shade_progs: list[moderngl.Program]) -> None:
        """Bind the visibility targets for the lighting pass. Every sampler gets a unit of its
        own type: an unset one would share unit 0 with the sampler2DArray of the fields, which
        the GL refuses at draw time."""
        for i, (vfbo, _) in enumerate(self.visibility):
            vfbo.color_attachments[0].use(Unit.VISIBILITY + i)
        for i in range(4):
            for sprog in shade_progs:
                set_uniform(sprog, f"u_vis{i}", Unit.VISIBILITY + min(i, len(self.visibility) - 1))

    def _targets(self, n: int, width: int, height: int, depth) -> None:
        """Visibility targets on the G-buffer's depth and stencil (read only, for the tests)."""
        if len(self.visibility) >= n and self._vis_depth is depth:
            return
        self.release()
        for _ in range(max(n, 1)):
            tex = self.ctx.texture((width, height), 4, dtype="f1")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self.visibility.append((on_depth(self.ctx, self.stencil, tex, depth), tex))
        self._vis_depth = depth

    def release(self) -> None:
        if self.visibility:
            bind_default_framebuffer(self.ctx)
        for vfbo, tex in self.visibility:
            vfbo.release()
            tex.release()
        self.visibility = []
        self._vis_depth = None
