"""GL state a GPU driver may treat differently from llvmpipe: what each light-field program
finds bound on the texture units, the proxies' faces and conservative depth in the G-buffer
pass (docs/METHOD.md §5, "GPU-sound shaders")."""

from __future__ import annotations

import dataclasses

import moderngl
import numpy as np
import pytest
from conftest import need
from scenes import ball_on_floor, refuse_allocations

from lightslab.bake import vq, vq_train
from lightslab.core.errors import GLLimitError
from lightslab.gl.shaders import load_source
from lightslab.gl.units import SAMPLER_TARGETS, TextureUnits
from lightslab.render import lf_gbuffer
from lightslab.render.lf_common import DRAW_WIDTH, FRAME_UNITS, Unit, row_texture, samplers
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

W, H = 160, 120
FIELDS_ONLY = LightFieldOptions(mesh_closeups=False)


@pytest.fixture(scope="module")
def ball(ctx):
    """(scene, plain fields, VQ fields) of the ball on its floor under a point and a spot."""
    from lightslab.bake.baker import bake_object
    from lightslab.core.mesh import load_object_mesh

    scene = ball_on_floor(spot=True)
    plain = {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=8, st=32, supersample=2) for o in scene.objects
    }
    settings = vq_train.VQSettings(
        codewords=1024, blocks_per_codeword=8.0, reference_distortion=0.0, sample=10_000, iterations=4
    )
    return scene, plain, vq.compress_fields(plain, settings=settings)


def _with_camera(scene, **camera):
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, **camera))


class Audit:
    """Before every draw: each unit up to the frame's last (and moderngl's default unit) holds
    a texture only where the draw's program has a sampler, of that sampler's target, and
    every sampler's unit holds one."""

    def __init__(self, ctx, monkeypatch, stray_at_draw: int | None = None) -> None:
        self.ctx, self.units = ctx, TextureUnits(ctx)
        self.problems: list[str] = []
        self.draws = 0
        self.stray = ctx.texture((1, 1), 4) if stray_at_draw is not None else None
        original = moderngl.VertexArray.render

        def render(vao, *args, **kwargs):
            if self.stray is not None and self.draws == stray_at_draw:
                self.stray.use(10)  # a unit no light-field program reads
            self.check(vao.program)
            self.draws += 1
            return original(vao, *args, **kwargs)

        monkeypatch.setattr(moderngl.VertexArray, "render", render)

    def check(self, prog) -> None:
        reads = {int(m.value): SAMPLER_TARGETS[m.gl_type] for m in samplers(prog)}
        for unit in sorted({*FRAME_UNITS, self.ctx.default_texture_unit, *reads}):
            bound = self.units.bound(unit)
            for target in bound:
                if reads.get(unit) != target:
                    self.problems.append(
                        f"draw {self.draws}: unit {unit} holds a {target} texture no sampler reads"
                    )
            if unit in reads and reads[unit] not in bound:
                self.problems.append(
                    f"draw {self.draws}: a sampler reads unit {unit}, which holds no {reads[unit]}"
                )


def _stray_bindings(ctx) -> None:
    """What other code may leave bound between frames: a texture on a unit the frame reads with
    another target, one on a visibility unit, one on a unit no light-field program reads."""
    tex = ctx.texture((2, 2), 4)
    for unit in (int(Unit.AMBIENT), int(Unit.VISIBILITY) + 3, 7):
        tex.use(unit)


@pytest.mark.parametrize("fields", ["plain", "vq"])
def test_units_hold_only_what_each_program_reads(ctx, ball, monkeypatch, fields):
    scene, plain, comp = ball
    r = LightFieldRenderer(ctx, plain if fields == "plain" else comp, scene)
    try:
        near = _with_camera(scene, position=(0.4, 0.9, 1.1))  # the ball as its mesh (lf_meshes.py)
        r.render(scene, W, H)  # (programs compiled, targets made)
        _stray_bindings(ctx)
        audit = Audit(ctx, monkeypatch)
        meshes = []
        maps = dataclasses.replace(FIELDS_ONLY, field_maps="on")  # the lights' maps of the fields
        for pose, options in (
            (scene, FIELDS_ONLY),
            (near, LightFieldOptions()),
            (scene, maps),
            (scene, FIELDS_ONLY),
        ):
            r.options = options
            r.render(pose, W, H)
            meshes.append(r.last_stats["mesh_objects"])
        assert meshes[0] == 0 and meshes[1] > 0 and audit.draws > 10
        assert r.last_stats["field_map_lights"] == 0  # (the last frame: volumes)
        assert not audit.problems, "\n".join(audit.problems[:20])
        assert ctx.default_texture_unit not in FRAME_UNITS
    finally:
        r.release()


def test_audit_sees_a_stray_binding(ctx, ball, monkeypatch):
    """The audit above can fail: a texture bound mid-frame on a unit no program reads."""
    scene, plain, _ = ball
    r = LightFieldRenderer(ctx, plain, scene)
    try:
        r.render(scene, W, H)
        audit = Audit(ctx, monkeypatch, stray_at_draw=1)
        r.render(scene, W, H)
        assert any("unit 10 holds" in p for p in audit.problems)
    finally:
        r.release()


def _pixels(scene, name: str, image_objects: np.ndarray) -> int:
    return int((image_objects == [o.name for o in scene.objects].index(name)).sum())


@pytest.mark.parametrize(
    ("name", "camera"),
    [
        # inside the ball's proxy, 3 cm off the ball (its k-DOP bulges past the sphere there):
        # every face of the proxy is a back face
        ("ball", {"position": (0.49, 0.693, -0.062), "target": (0.0, 0.5, 0.0), "near": 0.01}),
        # 3 cm over the floor, looking down at 45 degrees, the near plane 5 cm ahead: it cuts
        # the floor and its proxy (the floor in front of it stays drawn just behind it, as
        # the exact renderer draws it)
        ("floor", {"position": (0.0, 0.03, 1.0), "target": (0.0, -0.97, 0.0), "near": 0.05}),
    ],
    ids=["inside", "near_plane"],
)
def test_proxies_seen_from_inside_or_cut_by_the_near_plane(ctx, ball, monkeypatch, name, camera):
    """The front faces' draw misses such proxies' pixels; their back faces are drawn too. The
    object's pixels against the exact renderer's, and without the back faces (the negative
    control)."""
    scene, plain, _ = ball
    pose = _with_camera(scene, **camera)
    exact = _pixels(pose, name, TruthRenderer().render_buffers(pose, W, H, outputs=("object",))["object"])
    r = LightFieldRenderer(ctx, plain, pose, FIELDS_ONLY)
    try:
        got = _pixels(pose, name, r.render_buffers(pose, W, H)["object"])
        monkeypatch.setattr(lf_gbuffer, "from_inside", lambda cam, near, c, h: np.zeros(len(c), dtype=bool))
        without = _pixels(pose, name, r.render_buffers(pose, W, H)["object"])
    finally:
        r.release()
    print(f"{name} pixels: exact {exact}, light field {got}, front faces alone {without}")
    # measured on llvmpipe (Mesa 22.3.6), of 19,200 pixels: inside 19,200 / 19,200 / 0; near
    # plane 19,200 / 19,200 / 6,400
    assert exact > 2000
    assert abs(got - exact) <= 0.03 * exact
    assert without < 0.8 * exact


def test_conservative_depth_changes_no_pixel(ctx, ball):
    """The front faces' program with and without the depth_greater declaration: the same
    image, byte for byte (the declaration only lets a GPU test depth early)."""
    scene, plain, _ = ball
    r = LightFieldRenderer(ctx, plain, scene, FIELDS_ONLY)
    try:
        if not r.gbuffer.conservative_depth:
            need("GL_ARB_conservative_depth", "the front faces' program cannot declare its depth")
        declared = r.render(scene, W, H)
        r.gbuffer.conservative_depth = False
        plain_depth = r.render(scene, W, H)
    finally:
        r.release()
    assert np.array_equal(declared, plain_depth)
    src = load_source("lf_gbuffer.frag", defines={"FRONT_FACES": 1, "CONSERVATIVE_DEPTH": 1})
    assert "layout(depth_greater) out float gl_FragDepth;" in src


def test_row_texture_holds_the_rows_and_pads_the_last(gl_clean):
    """``row_texture``: the texels ``DRAW_WIDTH`` a row, the last row padded with zeros, for
    counts of none, part of a row, whole rows and more; rewritten in place while tall enough,
    made anew when not."""
    rng = np.random.default_rng(2)
    tex = None
    for count in (0, 7, DRAW_WIDTH, 3 * DRAW_WIDTH + 5, 2 * DRAW_WIDTH):
        texels = rng.random((count, 4)).astype(np.float32)
        before = tex
        tex = row_texture(gl_clean, tex, texels, DRAW_WIDTH)
        rows = max(1, -(-count // DRAW_WIDTH))
        assert (tex is before) == (before is not None and before.height >= rows)
        got = np.frombuffer(tex.read(), dtype=np.float32).reshape(-1, DRAW_WIDTH * 4)[:rows].reshape(-1, 4)
        want = np.zeros((rows * DRAW_WIDTH, 4), dtype=np.float32)
        want[:count] = texels
        assert np.array_equal(got, want), count
    tex.release()


def test_a_row_texture_the_device_refuses_leaves_the_last(gl_clean, monkeypatch):
    """``row_texture`` grown where the driver is out of memory: refused with its size and MiB,
    and the texture it was to replace still holds its rows, to be grown by the next call."""
    texels = np.arange(8 * 4, dtype=np.float32).reshape(8, 4)
    tex = row_texture(gl_clean, None, texels, DRAW_WIDTH)
    more = np.ones((2 * DRAW_WIDTH, 4), dtype=np.float32)
    refuse_allocations(monkeypatch, lambda method, size, dtype: size == (DRAW_WIDTH, 2))
    with pytest.raises(
        GLLimitError, match=rf"a {DRAW_WIDTH}x2 texture of draw rows: .* 0\.1 MiB \(GL_OUT_OF_MEMORY\)"
    ):
        row_texture(gl_clean, tex, more, DRAW_WIDTH)
    monkeypatch.undo()
    assert np.array_equal(np.frombuffer(tex.read(), dtype=np.float32).reshape(-1, 4)[:8], texels)
    grown = row_texture(gl_clean, tex, more, DRAW_WIDTH)
    assert grown.height == 2 and np.array_equal(
        np.frombuffer(grown.read(), dtype=np.float32).reshape(-1, 4), more
    )
    grown.release()
