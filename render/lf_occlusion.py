"""Pass 2 of the light-field frame: shadows between objects. The shadow volume of every
(light, occluder) pair that may cast, extruded on the GPU from the occluder's bound to the far
side of the scene's box or to infinity (``lf_occlude.vert``), depth-tested against the
G-buffer and stencil-tested off the background; where a volume begins in front of a surface
point P of another object, the segment P -> light is looked up in the occluder's field
(``lf_occlude.frag``). Visibility lands in RGBA8 targets, four lights each, by MIN blending,
up to GL_MAX_DRAW_BUFFERS targets written by one draw.

The pairs are culled for all lights and objects at once (NumPy over the pairs that may cast),
listed in a texture, and drawn, whatever the number of pairs and of distinct fields, as at
most two vertex streams per target group, one per program (the k-DOPs' volumes by corner, or
the boxes by index), and with box volumes one draw of the group's full-screen pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render import lf_geometry
from lightslab.render.lf_common import (
    MAX_VISIBILITY,
    BoxStream,
    DrawCounter,
    PassUnits,
    ProgramVaos,
    Unit,
    on_depth,
    row_texture,
    runs,
    set_uniform,
)
from lightslab.render.lf_gbuffer import STENCIL_BACKGROUND, VOLUME_WIDTH, BoundMeshes, Meshes
from lightslab.render.lf_tables import ObjectTable, Placed

GL_DEPTH_CLAMP = 0x864F  # core since GL 3.2; moderngl has no flag for it

PAIR_WIDTH = 1024
"""Texels per row of the pair texture (two per pair: light and occluder, far-cap plane)."""

BOX_VOLUMES_FROM = 512
"""Drawn pairs from which ``volumes="auto"`` extrudes the occluders' boxes instead of their
k-DOPs (docs/METHOD.md §5, pass 2: why there)."""


def _same(kept: np.ndarray | None, now) -> bool:
    """Whether a mask ``now`` holds what the kept copy does (both None: the same)."""
    if kept is None or now is None:
        return kept is None and now is None
    return np.array_equal(kept, now)


@dataclass
class _PairMemo:
    """What a pair's volume needs of the lights and placements ``OcclusionPass._memo`` keeps
    it for."""

    lights: np.ndarray
    bias: float
    table: ObjectTable
    box: np.ndarray
    model: np.ndarray
    """The placements its values are of, per object."""
    near: np.ndarray
    """(L, n) kind near 1 / far 0 / unknown -1."""
    caps: np.ndarray
    """(L, n, 4) far-cap planes."""
    light: np.ndarray
    """(L, n, 3) the light in the object's space."""
    version: int = 0
    """Counts the objects' moves it has forgotten pairs for."""
    seen: tuple = (None, None)
    """The placements and the light positions (the frame's arrays) it was last brought to."""


class OcclusionPass:
    """The pairs of a frame, the visibility targets, and the volumes' draws."""

    def __init__(self, ctx: moderngl.Context, shaders: ShaderCache, stencil: StencilGL) -> None:
        self.ctx, self.shaders, self.stencil = ctx, shaders, stencil
        info = ctx.info
        self.draw_buffers = max(
            1, min(8, int(info.get("GL_MAX_DRAW_BUFFERS", 1)), int(info.get("GL_MAX_COLOR_ATTACHMENTS", 1)))
        )
        """Visibility targets one draw writes (GL_MAX_DRAW_BUFFERS, GL_MAX_COLOR_ATTACHMENTS)."""
        self.visibility: list[moderngl.Texture] = []
        self.groups: list[moderngl.Framebuffer] = []
        """Framebuffers of up to ``draw_buffers`` visibility targets each, on the G-buffer's depth."""
        self._vis_depth = None
        self._pairs: moderngl.Texture | None = None
        self.pair_rows = np.zeros((0, 2), dtype=np.int64)
        """The listed pairs (light, object), in the order of the pair texture."""
        self.pair_caps = np.zeros((0, 4), dtype=np.float32)
        """Far-cap plane (n, d) of each listed pair, n = 0: none."""
        self.segments: list[tuple[int, int, int, int]] = []
        """The draws: (group, 0 kind-0 volumes / 1 the others / 2 full-screen pairs drawn
        apart from box volumes, first row, count)."""
        self.boxes = False
        """Whether the last frame's volumes were the occluders' boxes (``list_pairs``)."""
        self.n_pairs = 0
        self.n_near = 0
        self.n_fullscreen = 0
        self.n_mesh = 0
        self._boxes = BoxStream(ctx)
        """The box volumes' vertex stream."""
        self._per_pair: _PairMemo | None = None
        """``list_pairs``' memo of what each pair's volume needs (``_memo``)."""
        self._arranged: tuple | None = None
        """(boxes, the listed pairs, kinds and caps) that ``arrange`` last sorted."""
        self._listing: tuple | None = None
        """(that memo and its version, the masks, the pairs they list): ``list_pairs``'
        listing, kept while the memo and the masks hold the same values."""

    def targets_for(self, n_lights: int) -> int:
        """Visibility targets one draw writes for this many lights."""
        return max(1, min(self.draw_buffers, -(-n_lights // 4)))

    def programs(self, defines: dict[str, object]) -> tuple[moderngl.Program, ...]:
        """The occlusion programs with the lookup from P's end, and without (kind 0 pairs,
        ``lf_geometry.near_light``): a SIMD machine runs a branch's body whenever one lane
        takes it (llvmpipe whenever the branch is there), so it is compiled out for them."""
        dv = {
            **defines,
            "VOLUME_WIDTH": VOLUME_WIDTH,
            "PAIR_WIDTH": PAIR_WIDTH,
            "VIS_TARGETS": self.targets_for(int(defines["NUM_LIGHTS"])),
        }
        occl = self.shaders.program(vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines=dv)
        occl_far = self.shaders.program(
            vertex="lf_occlude.vert", fragment="lf_occlude.frag", defines={**dv, "REVERSE_LOOKUP": 0}
        )
        return occl, occl_far

    def list_pairs(
        self,
        scene: Scene,
        placed: Placed,
        positions: np.ndarray,
        bias_scale: float,
        volumes: str = "auto",
        mesh_pairs: np.ndarray | None = None,
        mesh_only: np.ndarray | None = None,
        occluders: np.ndarray | None = None,
        map_only: np.ndarray | None = None,
        quiet: np.ndarray | None = None,
    ) -> None:
        """The (light, occluder) pairs that may cast, culled by range and cone, for all lights
        at once, each of a kind: 2 where the segment camera -> light meets the occluder's box
        (the camera is inside its volume: drawn full-screen), else 1 where the lookup from P's
        end may be taken (the light near the occluder's box), 0 where it provably cannot.
        ``volumes``: extrude each occluder's k-DOP ("kdop"), its box ("box"), or the
        boxes from ``BOX_VOLUMES_FROM`` drawn pairs on ("auto"). ``mesh_pairs``: per (light,
        object), whether the pair casts from the object's mesh (``lf_mesh_shadows``: the
        lighting pass tests the light's map); ``mesh_only``: of those, the ones with no field
        pixels left (the object drawn as its mesh alone), which draw no volume here.
        ``occluders``: the frame's ``lf_geometry.occluder_mask``, when it has it; ``map_only``:
        per (light, object), whether the pair's shadow comes from the light's map of the fields
        alone (``lf_field_shadows``), which draws no volume either; ``quiet``: per (light,
        object), whether the object casts onto no other (``SceneTables.casts_nothing``), which
        draws none. ``positions``: the lights' (``SceneTables.light_positions``)."""
        if volumes not in ("auto", "kdop", "box"):
            raise LightslabError(f"unknown shadow volumes {volumes!r}; expected 'auto', 'kdop' or 'box'")
        inverse = placed.inverse
        n_l, n = len(scene.lights), len(scene.objects)
        if occluders is None:
            occluders = lf_geometry.occluder_mask(scene.lights, placed.centres_w, placed.radii_w)
        memo = self._memo(positions, placed, float(bias_scale), n_l, n)
        every = np.zeros((n_l, n), dtype=bool)
        if n_l and n:
            every = np.broadcast_to(occluders, (n_l, n))
            if quiet is not None:
                every = every & ~quiet
            if map_only is not None:
                every = every & ~np.asarray(map_only, dtype=bool)
        # which pairs are listed, and their kind near / far, cap and mesh flags, follow the
        # masks alone, not the camera: kept while the masks hold the same values
        key = (every, mesh_pairs, mesh_only)
        kept = self._listing
        if kept is not None and kept[0] is memo and kept[1] == memo.version and all(map(_same, kept[2], key)):
            pairs = kept[3]
        else:
            pairs = self._list(memo, every, positions, placed, bias_scale, mesh_pairs, mesh_only)
            self._listing = (
                memo,
                memo.version,
                tuple(None if a is None else np.array(a) for a in key),
                pairs,
            )
        oj, near, mesh, listed, light, centres, halves, shown = pairs
        eye = lf_geometry.in_object_spaces(scene.camera.position, inverse) if n else np.zeros((0, 3))
        meets = lf_geometry.object_segments_meet_boxes(np.take(eye, oj, axis=0), light, centres, halves)
        self.n_pairs = len(oj)
        self.n_fullscreen = int(meets.sum())
        self.n_near = int((near & ~meets).sum())
        self.n_mesh = int(mesh.sum())
        self.boxes = volumes == "box" or (
            volumes == "auto" and self.n_pairs - self.n_fullscreen >= BOX_VOLUMES_FROM
        )
        # kinds: 0 and 1 volumes without and with the lookup from P's end, 2 full-screen
        kind = np.where(meets, 2, near.astype(np.int64))[listed]
        li, oj, caps = shown
        self._listed = (li, oj, kind, li // (4 * self.targets_for(n_l)), caps)

    def _memo(self, positions: np.ndarray, placed: Placed, bias: float, n_l: int, n: int) -> _PairMemo:
        """The per-pair memo of these lights and placements. A pair's light in its occluder's
        object space, its kind near / far and its far cap follow the light, the occluder's
        placement and the scene's box (``lf_geometry.scene_box``, where the far caps lie):
        kept while they stay, and forgotten for the objects that moved alone."""
        memo = self._per_pair
        if memo is not None and memo.seen[0] is placed and memo.seen[1] is positions and memo.bias == bias:
            return memo  # (the placements and light positions of the last frame: the same arrays)
        box = placed.box
        if (
            memo is None
            or memo.near.shape != (n_l, n)
            or memo.bias != bias
            or memo.table is not placed.table
            or not np.array_equal(memo.lights, positions)
            or not np.array_equal(memo.box, box)
        ):
            memo = self._per_pair = _PairMemo(
                np.array(positions), bias, placed.table, box, np.array(placed.model),
                np.full((n_l, n), -1, dtype=np.int8), np.zeros((n_l, n, 4), np.float32), np.zeros((n_l, n, 3)),
            )  # fmt: skip
        else:
            moved = np.flatnonzero((placed.model != memo.model).reshape(n, 16).any(axis=1))
            if len(moved):
                memo.near[:, moved] = -1
                memo.model[moved] = placed.model[moved]
                memo.version += 1
        memo.seen = (placed, positions)
        return memo

    def _list(self, memo: _PairMemo, every: np.ndarray, positions: np.ndarray, placed: Placed, bias_scale: float,
              mesh_pairs: np.ndarray | None, mesh_only: np.ndarray | None) -> tuple:  # fmt: skip
        """The pairs ``every`` flags, with what of them does not follow the camera: (per pair
        its object, kind near / far and mesh flag (found in ``memo`` where a frame found them,
        else now and kept there), which are listed, the light and the object's box in the
        object's space; and the listed pairs' (light, object, far cap))."""
        table, inverse = placed.table, placed.inverse
        n_l, n = every.shape
        li, oj = np.nonzero(every)  # everything below per pair that may cast
        known_near, known_caps, known_light = (
            memo.near.reshape(-1),
            memo.caps.reshape(-1, 4),
            memo.light.reshape(-1, 3),
        )
        flat = li * n + oj
        new = np.take(known_near, flat) < 0
        if new.any():
            pick = np.flatnonzero(new)
            lp, op = li[pick], oj[pick]
            at, inv = np.take(positions, lp, axis=0), np.take(inverse, op, axis=0)
            known_light[flat[pick]] = lf_geometry.in_object_spaces(at, inv, paired=True)
            known_near[flat[pick]] = lf_geometry.near_light(
                at, inv, np.take(table.centres, op, axis=0), np.take(table.halves, op, axis=0),
                np.take(table.n_st, op), float(bias_scale), paired=True,
            )  # fmt: skip
            known_caps[flat[pick]] = lf_geometry.far_caps(
                positions, placed.centres_w, placed.halves_w, (lp, op)
            )
        near = np.take(known_near, flat).astype(bool)
        caps = np.take(known_caps, flat, axis=0)
        mesh = np.zeros(len(li), dtype=bool)
        if mesh_pairs is not None:
            mesh = np.take(np.broadcast_to(mesh_pairs, (n_l, n)).reshape(-1), flat)
        listed = np.ones(len(li), dtype=bool)
        if mesh_only is not None and len(li):  # drawn as its mesh alone: casts from its mesh
            listed = ~(mesh & np.asarray(mesh_only, dtype=bool)[oj])
        box = (np.take(table.centres, oj, axis=0), np.take(table.halves, oj, axis=0))
        shown = (li[listed], oj[listed], caps[listed])
        return oj, near, mesh, listed, np.take(known_light, flat, axis=0), *box, shown

    def arrange(self) -> None:
        """Sort the listed pairs into draws, per visibility group: the pairs of kind 0 (the
        program without the lookup from P's end), then the others, each a vertex stream; the
        full-screen pairs among the others, but drawn apart where the volumes are boxes
        (``segments``). Write the pair texture."""
        li, oj, kind, group, caps = self._listed
        last = self._arranged
        if (
            last is not None
            and self._pairs is not None
            and last[0] == self.boxes
            and all(map(_same, last[1], (li, oj, kind, caps)))
        ):
            return  # the same pairs of the same kinds: the same draws, the texture holds them
        self._arranged = (self.boxes, (li, oj, kind, caps))
        draw = np.minimum(kind, 1) + ((kind == 2) & self.boxes)
        n_l, n = int(li.max(initial=0)) + 1, int(oj.max(initial=0)) + 1
        order = np.argsort((((group * 3 + draw) * 3 + kind) * n_l + li) * n + oj)  # (each key once)
        li, oj, kind, group, draw = (np.take(a, order) for a in (li, oj, kind, group, draw))
        self.pair_rows = np.column_stack([li, oj])
        self.pair_caps = np.take(caps, order, axis=0).reshape(-1, 4)
        self.segments = []
        if len(li):
            starts, counts = runs(group, draw)
            self.segments = [
                (int(group[s]), int(draw[s]), int(s), int(c)) for s, c in zip(starts, counts, strict=True)
            ]
        self._upload(li, oj, kind)

    def _upload(self, li: np.ndarray, oj: np.ndarray, kind: np.ndarray) -> None:
        """The pair texture: per pair (light, occluder, kind) and its far-cap plane."""
        texels = np.zeros((max(len(li), 1), 2, 4), dtype=np.float32)
        texels[: len(li), 0, 0] = li
        texels[: len(li), 0, 1] = oj
        texels[: len(li), 0, 2] = kind
        texels[: len(li), 1] = self.pair_caps
        self._pairs = row_texture(self.ctx, self._pairs, texels.reshape(-1, 4), PAIR_WIDTH, headroom=2)

    def draw(
        self,
        scene: Scene,
        progs: tuple[moderngl.Program, ...],
        bound: BoundMeshes,
        meshes: Meshes,
        fullscreen: ProgramVaos,
        depth: moderngl.Texture,
        width: int,
        height: int,
        counter: DrawCounter,
        units: PassUnits,
        textures: dict[int, moderngl.Texture],
    ) -> None:
        """Shadow volumes of every listed pair into the visibility targets: per target group,
        a vertex stream of the kind-0 volumes and one of the others (by corner, or the boxes by
        index), and where the volumes are boxes one of the full-screen pairs. ``textures``:
        what the programs read (fields, G-buffer, bound meshes) by unit; the pair texture and
        the volumes' corners are added."""
        prog, far_prog = progs
        n_targets = -(-len(scene.lights) // 4)
        self._targets(n_targets, self.targets_for(len(scene.lights)), width, height, depth)
        for vfbo in self.groups:
            vfbo.clear(1.0, 1.0, 1.0, 1.0)  # colour only: their depth mask is off
            counter.add()
        self.ctx.enable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self.ctx.enable_direct(GL_DEPTH_CLAMP)  # volumes reach infinity: no far-plane clipping
        self.ctx.blend_equation = moderngl.MIN
        self.ctx.blend_func = moderngl.ONE, moderngl.ONE
        self.ctx.cull_face = "back"
        self.ctx.depth_func = "<"  # the volume's front face must lie in front of the receiver
        # and a surface there; the occluder's own pixels are discarded by their object index
        self.stencil.test("!=", STENCIL_BACKGROUND, 0xFF)
        for p in progs:
            set_uniform(p, "u_pairs", Unit.PAIRS)
            set_uniform(p, "u_volume_corners", Unit.VOLUME_CORNERS)
            set_uniform(p, "u_mesh_offset", meshes.n_fields)
        units.use(progs, {**textures, Unit.PAIRS: self._pairs, Unit.VOLUME_CORNERS: bound.corners})
        current = -1
        for group, draw, first, count in self.segments:
            if group >= len(self.groups):
                continue  # (targets kept from a scene with more lights have nothing to draw)
            if group != current:
                self.groups[group].use()
                self.ctx.viewport = (0, 0, width, height)
                current = group
            p = far_prog if draw == 0 else prog
            if self.boxes and draw < 2:  # every pair's box vertices in one index list
                vao, rows, per_pair = self._box_pairs(bound, p, first + count)
                set_uniform(p, "u_box_rows", rows)
                vao.render(moderngl.TRIANGLES, vertices=count * per_pair, first=first * per_pair)
            else:  # by corner: a full-screen pair's first three make its triangle
                stride = 3 if draw == 2 else meshes.stride
                set_uniform(p, "u_box_rows", 0)
                set_uniform(p, "u_corner_stride", stride)
                fullscreen.get(p).render(moderngl.TRIANGLES, vertices=count * stride, first=first * stride)
            counter.add()
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        self.stencil.off()
        self.ctx.disable_direct(GL_DEPTH_CLAMP)
        self.ctx.blend_equation = moderngl.FUNC_ADD
        self.ctx.depth_func = "<="

    def _box_pairs(
        self, bound: BoundMeshes, prog: moderngl.Program, pairs: int
    ) -> tuple[moderngl.VertexArray, int, int]:
        """(vertex array, rows per box, indices per pair) of the box volumes drawn as one
        vertex stream (``BoxStream``), for at least ``pairs`` pairs."""
        topology = bound.box_topology()
        if topology is None:
            raise LightslabError("the fields' box volumes differ in topology (lf_geometry.box_polytope)")
        rows = int(topology.max()) + 1
        return self._boxes.vao(prog, topology, rows, pairs), rows, len(topology)

    def drop(self, glos: set[int]) -> None:
        """Release the vertex arrays of these programs (by GL name)."""
        self._boxes.drop(glos)

    def stats(self) -> dict[str, int]:
        return {
            "shadow_volumes": self.n_pairs - self.n_fullscreen,
            "near_volumes": self.n_near,
            "fullscreen_volumes": self.n_fullscreen,
            "mesh_pairs": self.n_mesh,
            "box_volumes": int(self.boxes),
        }

    def textures(self, shade_progs: list[moderngl.Program]) -> dict[int, moderngl.Texture]:
        """The visibility targets by the units the lighting pass reads them on, its samplers
        set. Every sampler gets a unit of its own type: an unset one would share unit 0 with
        the sampler2DArray of the fields, which the GL refuses at draw time."""
        last = max(len(self.visibility) - 1, 0)
        for i in range(MAX_VISIBILITY):
            for sprog in shade_progs:
                set_uniform(sprog, f"u_vis{i}", Unit.VISIBILITY + min(i, last))
        return {Unit.VISIBILITY + i: tex for i, tex in enumerate(self.visibility)}

    def _targets(self, n: int, per_group: int, width: int, height: int, depth) -> None:
        """Visibility targets on the G-buffer's depth and stencil (read only, for the tests),
        ``per_group`` to a framebuffer."""
        n = max(n, 1)
        if len(self.visibility) >= n and self._vis_depth is depth and self._per_group == per_group:
            return
        self.release()
        made = [self.ctx.texture((width, height), 4, dtype="f1") for _ in range(n)]
        check_made(
            self.ctx,
            f"{n} {width}x{height} visibility targets (four lights each)",
            made,
            "; render a smaller --size, or with fewer lights",
        )
        for tex in made:
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.visibility = made
        for g in range(0, n, per_group):
            self.groups.append(on_depth(self.ctx, self.stencil, self.visibility[g : g + per_group], depth))
        self._vis_depth = depth
        self._per_group = per_group

    _per_group = 0

    def release(self) -> None:
        if self.groups:
            bind_default_framebuffer(self.ctx)
        for vfbo in self.groups:
            vfbo.release()
        for tex in self.visibility:
            tex.release()
        self.visibility = []
        self.groups = []
        self._vis_depth = None

    def release_all(self) -> None:
        """The targets and the pair texture."""
        self.release()
        self._boxes.release()
        if self._pairs is not None:
            self._pairs.release()
            self._pairs = None
