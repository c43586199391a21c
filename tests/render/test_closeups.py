"""Close-ups, silhouettes and thin parts at viewing resolution, against the exact renderer.

The scene is bench/closeup_scenes.py's (a chair with 6 mm wire legs, a fence of 3 mm wires, a
gear, an L-bracket on a floor), baked at the default settings. Each figure is measured as
``python -m lightslab.bench.closeup`` measures it (image/detail.py); each bound sits a little
beyond the figure measured on llvmpipe (Mesa 22.3), and the bounds the fallback to meshes
(render/lf_meshes.py) is needed for have a negative control: the field alone breaks them.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from scenes import assert_as_fresh, refuse_allocations

from lightslab.bake.baker import bake_scene
from lightslab.bench import closeup as B
from lightslab.bench import closeup_scenes as C
from lightslab.core.mesh import load_object_mesh
from lightslab.image import detail
from lightslab.image.metrics import flip, psnr
from lightslab.render import lf_mesh_shadows as M
from lightslab.render.lf_meshes import MeshCloseups, scene_texel_pixels
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

FIELD_ONLY = LightFieldOptions(mesh_closeups=False)


@pytest.fixture(scope="module")
def closeups(ctx, tmp_path_factory):
    scene = C.closeup_scene(tmp_path_factory.mktemp("meshes"))
    fields = bake_scene(scene, ctx=ctx, progress=False)
    r = LightFieldRenderer(ctx, fields)
    yield scene, fields, r
    r.release()


@pytest.fixture(scope="module")
def truth():
    return TruthRenderer()


def _lf(r, scene, size, options=None):
    r.options = options or LightFieldOptions()
    return r.render(scene, *size)


@pytest.mark.parametrize("name", ["closeup_gear", "closeup_chair", "closeup_fence"])
def test_closeup_at_1280x720(closeups, truth, name):
    scene, _, r = closeups
    s = C.view(scene, name)
    ref = truth.render(s, *C.CLOSEUP)
    img = _lf(r, s, C.CLOSEUP)
    p, f = psnr(ref, img), flip(ref, img)
    mesh_objects, shadow_tris = r.last_stats["mesh_objects"], r.last_stats.get("mesh_shadow_triangles", 0)
    field_shadows = _lf(r, s, C.CLOSEUP, LightFieldOptions(mesh_shadows=False))
    pf = psnr(ref, field_shadows)
    print(
        f"{name}: {p:.2f} dB, FLIP {f:.4f}, {mesh_objects} objects as meshes, {shadow_tris} shadow-map "
        f"triangles; shadows from the fields: {pf:.2f} dB"
    )
    # measured 36.6 / 38.9 / 41.7 dB and FLIP 0.012 / 0.009 / 0.006
    assert f <= 0.03
    assert p >= 34.0
    assert mesh_objects >= 1 and shadow_tris > 0
    assert pf < 34.0  # the negative control: measured 31.1 / 30.1 / 32.4 dB


@pytest.mark.parametrize("name", ["gear", "bracket"])
def test_a_near_object_under_one_light_gets_a_shadow_tile_of_its_own(closeups, truth, monkeypatch, name):
    """Seen close under one light, with the atlas' room to spare, the near object's shadows
    come from a tile of its own (``near_split``), as fine as it needs, and come closer to
    the exact renderer's than from the light's one tile around every caster."""
    scene, _, r = closeups
    s = dataclasses.replace(C.object_closeup(scene, name), lights=scene.lights[:1])
    size = (640, 360)
    ref = truth.render(s, *size)
    split = _lf(r, s, size)
    held = r.mesh_shadows._plan[3]
    monkeypatch.setattr(M, "SPLIT_MOST", 0)
    r.mesh_shadows._plan = None  # (the plan is kept while its inputs stay)
    whole = _lf(r, s, size)
    assert held.light_tiles[0, 3] == 1 and r.mesh_shadows._plan[3].light_tiles[0, 3] == 0
    r.mesh_shadows._plan = None
    a, b = flip(ref, split), flip(ref, whole)
    print(
        f"{name}: FLIP {a:.4f} with its own tile, {b:.4f} without; {psnr(ref, split):.2f} / {psnr(ref, whole):.2f} dB"
    )
    # measured 0.0070 / 0.0081 (gear), 0.0057 / 0.0065 (bracket) at 640x360
    assert a <= 0.95 * b and psnr(ref, split) >= psnr(ref, whole) + 0.5


def test_the_mesh_shadow_block_is_the_size_its_shaders_declare(closeups):
    """``MeshShadowPlan.block``'s bytes (``BLOCK_BYTES``: ``MAX_TILES`` tiles and
    ``BLOCK_LIGHTS`` lights) are the size of mesh_shadow.glsl's block as the GL lays it out."""
    scene, _, r = closeups
    s = C.view(scene, "closeup_gear")
    _lf(r, s, (160, 90))
    prog = r.mesh_shadows.program(r._defines(s))
    assert (
        prog["MeshShadowBlock"].size
        == M.BLOCK_BYTES
        == len(M.MeshShadowPlan(mapped=np.zeros(1, bool)).block())
    )


def test_mesh_shadow_plan_kept_while_still(closeups, monkeypatch):
    """The mesh casters' shadow plan is made once while the scene and camera stand still,
    again when the camera or a light moves; each frame is a fresh renderer's, byte for
    byte."""
    scene, fields, r = closeups
    made = []
    plan = M.plan
    monkeypatch.setattr(M, "plan", lambda *a, **k: made.append(1) or plan(*a, **k))
    s = C.view(scene, "closeup_gear")
    size = (320, 180)
    frames = []
    for step in ("first", "still", "camera", "light"):
        if step == "camera":
            s.camera = dataclasses.replace(
                s.camera, position=tuple(np.add(s.camera.position, (0.05, 0.0, 0.0)))
            )
        if step == "light":
            light = s.lights[0]
            light.position = (light.position[0], light.position[1] + 0.1, light.position[2])
        before = len(made)
        frames.append((_lf(r, s, size), len(made) - before))
        assert r.last_stats["mesh_shadow_lights"] >= 1
        assert_as_fresh(r.ctx, fields, s, frames[-1][0], size, step)
    assert [n for _, n in frames] == [1, 0, 1, 1]  # (plans made by the kept renderer's frames)


def _shadowed(with_obj: np.ndarray, without: np.ndarray) -> np.ndarray:
    """Pixels that an object darkens by more than a fifth (its shadow, and itself)."""
    lum = lambda a: a[..., :3].mean(axis=-1)  # noqa: E731
    return lum(with_obj) < 0.8 * lum(without)


def test_a_dissolving_caster_keeps_its_shadows(closeups, truth):
    """The chair half way between its field and its mesh (share 0.5: the dither gives half of
    each pixel block to each): its shadows come from the field at half the pixels and from
    the mesh at the others, so the shadowed pixels stay as many as the exact image's, none
    lit twice over or left out."""
    scene, fields, r = closeups
    s = C.view(scene, "closeup_chair")
    chair = [o.name for o in s.objects].index("chair")
    fp = float(scene_texel_pixels(s, fields, C.CLOSEUP[1])[chair])
    # (the chair's legs are thinner than its field's texels: held at share 1 by default)
    half = LightFieldOptions(mesh_start_px=fp - 1.0, mesh_full_px=fp + 1.0, mesh_thin_parts=False)
    gone = B.without(s, "chair")
    floor = truth.render_buffers(s, *C.CLOSEUP, outputs=("object",))["object"] == 0
    exact = _shadowed(truth.render(s, *C.CLOSEUP), truth.render(gone, *C.CLOSEUP)) & floor
    shown = {}
    for label, opts in (("half", half), ("mesh", LightFieldOptions()), ("field", FIELD_ONLY)):
        test = _shadowed(_lf(r, s, C.CLOSEUP, opts), _lf(r, gone, C.CLOSEUP, opts)) & floor
        shown[label] = (
            np.count_nonzero(test & exact) / exact.sum(),
            np.count_nonzero(test & ~exact) / exact.sum(),
        )
    print({k: f"{a:.3f} of the exact shadow, {b:.3f} beyond" for k, (a, b) in shown.items()}, exact.sum())
    assert exact.sum() > 20000
    assert shown["mesh"][0] >= 0.95 and shown["mesh"][1] <= 0.05
    # each pixel takes one of the two: as much of the shadow as the worse of the two shows
    assert shown["half"][0] >= min(shown["mesh"][0], shown["field"][0]) - 0.02
    assert shown["half"][1] <= max(shown["mesh"][1], shown["field"][1]) + 0.02


def _thin_shown(r, truth, scene, obj, options=None):
    size = C.OVERVIEW
    mask = truth.render_buffers(scene, *size, outputs=("object",))["object"] == [
        o.name for o in scene.objects
    ].index(obj)
    thin = detail.thin_mask(mask)
    gone = B.without(scene, obj)
    exact = detail.contrast(truth.render(scene, *size), truth.render(gone, *size))
    test = detail.contrast(_lf(r, scene, size, options), _lf(r, gone, size, options))
    return detail.thin_shown(test, exact, thin)


@pytest.mark.parametrize("obj", ["chair", "fence"])
def test_thin_parts_shown_in_the_overview(closeups, truth, obj):
    scene, _, r = closeups
    s = C.view(scene, "overview")
    shown, n = _thin_shown(r, truth, s, obj)
    field, _ = _thin_shown(r, truth, s, obj, FIELD_ONLY)
    print(f"{obj}: {shown:.3f} of {n} thin pixels shown (field alone {field:.3f})")
    assert n > 500
    assert shown >= 0.9  # measured 1.000
    assert field < 0.9  # measured 0.757 (chair), 0.125 (fence)


@pytest.mark.parametrize("obj", ["gear", "chair", "bracket"])
def test_silhouettes_at_4x_magnification(closeups, truth, obj):
    scene, _, r = closeups
    s = B.alone(B.magnified(scene, obj), obj)
    size = C.OVERVIEW
    mask = truth.render_buffers(s, *size, outputs=("object",))["object"] == 0
    bg = np.broadcast_to(np.float32(s.background), (size[1], size[0], 3))
    exact = detail.contrast(truth.render(s, *size), bg)
    within, n = detail.silhouette_within(mask, detail.contrast(_lf(r, s, size), bg), exact)
    field, _ = detail.silhouette_within(mask, detail.contrast(_lf(r, s, size, FIELD_ONLY), bg), exact)
    print(f"{obj}: {within:.3f} of {n} silhouette pixels within 1 px (field alone {field:.3f})")
    assert within >= 0.95  # measured 0.996 / 0.998 / 0.998
    assert field < 0.95  # measured 0.882 / 0.867 / 0.901


def test_flyby_flicker(closeups, truth):
    scene, _, r = closeups
    frames = C.flyby(scene)
    exact = detail.flicker([truth.render(s, 320, 240) for s in frames])
    lf = detail.flicker([_lf(r, s, (320, 240)) for s in frames])
    print(f"flicker: light field {lf:.4f}, exact {exact:.4f} (x{lf / exact:.2f})")
    assert lf <= 1.5 * exact  # measured x0.93


def test_switch_follows_the_texel_footprint(closeups):
    scene, fields, r = closeups
    c = MeshCloseups()
    fp = np.array([0.5, c.start, (c.start + c.full) / 2, c.full, 50.0])
    assert np.allclose(c.share(fp), [0.0, 0.0, 0.5, 1.0, 1.0])
    assert not MeshCloseups(enabled=False).share(fp).any()
    # Moving the camera away shrinks every footprint in proportion (no jumps).
    near = C.view(scene, "closeup_gear")
    cam = near.camera
    far = dataclasses.replace(
        near,
        camera=dataclasses.replace(
            cam, position=tuple(np.add(cam.target, 4.0 * np.subtract(cam.position, cam.target)))
        ),
    )
    a, b = scene_texel_pixels(near, fields, 720), scene_texel_pixels(far, fields, 720)
    gear = [o.name for o in scene.objects].index("gear")
    assert a[gear] > 3.5 * b[gear] and b[gear] > 0


def test_mesh_debug_output_marks_the_mesh_pixels(closeups):
    scene, fields, r = closeups
    s = B.alone(B.magnified(scene, "gear"), "gear")
    shaded = _lf(r, s, C.OVERVIEW)
    marked = _lf(r, s, C.OVERVIEW, LightFieldOptions(debug="mesh"))
    field = _lf(r, s, C.OVERVIEW, dataclasses.replace(FIELD_ONLY, debug="mesh"))
    tinted = np.any(np.abs(marked - shaded) > 1e-3, axis=-1)
    assert r.last_stats["mesh_objects"] == 0  # the last render: field alone
    surface = np.any(shaded != np.float32(s.background), axis=-1)
    assert np.count_nonzero(tinted & ~surface) == 0
    assert tinted.sum() > 0.99 * surface.sum()  # the gear's footprint: mesh everywhere
    assert np.array_equal(field, _lf(r, s, C.OVERVIEW, FIELD_ONLY))


def test_an_object_without_its_mesh_file_stays_a_field(ctx, tmp_path, capsys):
    """Rendering from a bundle whose mesh files are gone: the close object is drawn from its
    fields (stderr says so once), not refused."""
    scene = C.closeup_scene(tmp_path / "meshes")
    scene = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name == "bracket"])
    fields = bake_scene(scene, ctx=ctx, uv=4, st=16, progress=False)
    (tmp_path / "meshes" / "bracket.ply").unlink()
    s = B.magnified(scene, "bracket")
    r = LightFieldRenderer(ctx, fields)
    try:
        img = r.render(s, 160, 120)
        again = r.render(s, 160, 120)
    finally:
        r.release()
    err = capsys.readouterr().err
    assert err.count("bracket stays drawn from its fields") == 1
    assert r.last_stats["mesh_objects"] == 0
    assert np.array_equal(img, again) and np.any(img != np.float32(s.background))


def test_an_object_whose_mesh_the_device_refuses_stays_a_field(ctx, tmp_path, capsys, monkeypatch):
    """A driver out of memory for a close object's mesh: that object is drawn from its
    fields, stderr naming the mesh, its part and its size, and nothing of it is kept on the
    GPU; with memory again, a fresh renderer draws the mesh."""
    scene = C.closeup_scene(tmp_path / "meshes")
    scene = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name == "bracket"])
    fields = bake_scene(scene, ctx=ctx, uv=4, st=16, progress=False)
    s = B.magnified(scene, "bracket")
    vertices = len(load_object_mesh(scene.objects[0]).parts[0].positions)
    refused = refuse_allocations(
        monkeypatch, lambda method, size, dtype: method == "buffer" and size == (vertices * 44,)
    )
    r = LightFieldRenderer(ctx, fields)
    try:
        img = r.render(s, 160, 120)
        assert refused and r.last_stats["mesh_objects"] == 0 and len(r.mesh_pass.meshes) == 0
        monkeypatch.undo()
        assert np.array_equal(img, r.render(s, 160, 120))  # (the object stays a field while it stays)
    finally:
        r.release()
    err = capsys.readouterr().err
    assert err.count("bracket stays drawn from its fields") == 1
    assert re.search(
        r"the mesh '[^']*bracket\.ply', part 0 \([\d,]+ vertices, [\d,]+ triangles\): .* KiB \(GL_OUT_OF_MEMORY\); simplify",
        err,
    )
    assert np.any(img != np.float32(s.background))
    fresh = LightFieldRenderer(ctx, fields)
    try:
        fresh.render(s, 160, 120)
        assert fresh.last_stats["mesh_objects"] == 1
    finally:
        fresh.release()


@pytest.fixture(scope="module")
def far(ctx, closeups):
    scene = C.far_crowd(closeups[0])
    r = LightFieldRenderer(ctx, bake_scene(scene, ctx=ctx, progress=False))
    yield scene, r
    r.release()


def test_a_far_crowd_keeps_its_wires(far, truth):
    """64 chairs, fences, gears and brackets seen from 25 m (C.far_crowd): the fences' 6 mm
    wires and the chairs' legs are a fraction of a pixel wide and a fraction of a texel of
    their fields. Those objects are drawn from their meshes at any distance
    (``mesh_thin_parts``), so their thin pixels show as in the exact image; without it they
    vanish. The fly-by's flicker stays within the bound of the close-up fly-by."""
    scene, r = far
    size = C.OVERVIEW
    thin_kinds = [o.name for o in scene.objects if o.name.startswith(("fence", "chair"))]
    index = truth.render_buffers(scene, *size, outputs=("object",))["object"]
    names = [o.name for o in scene.objects]
    mask = np.isin(index, [names.index(n) for n in thin_kinds])
    thin = detail.thin_mask(mask)
    gone = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name not in thin_kinds])
    ref = truth.render(scene, *size)
    exact = detail.contrast(ref, truth.render(gone, *size))
    shown = {}
    for label, opts in (
        ("default", LightFieldOptions()),
        ("fields", LightFieldOptions(mesh_thin_parts=False)),
    ):
        img = _lf(r, scene, size, opts)
        meshes = r.last_stats["mesh_objects"]
        test = detail.contrast(img, _lf(r, gone, size, opts))
        shown[label] = (detail.thin_shown(test, exact, thin)[0], flip(ref, img), psnr(ref, img), meshes)
    frames = {"exact": [], "lf": [], "fields": []}
    alone = LightFieldOptions(mesh_closeups=False, mesh_thin_parts=False)
    for s in C.far_flyby(scene):
        frames["exact"].append(truth.render(s, *size))
        frames["lf"].append(_lf(r, s, size))
        frames["fields"].append(_lf(r, s, size, alone))
    ratio = detail.flicker(frames["lf"]) / detail.flicker(frames["exact"])
    # the fields alone, minified without mip levels: their supersampled bake is the prefilter
    fields_ratio = detail.flicker(frames["fields"]) / detail.flicker(frames["exact"])
    print({k: f"{a:.3f} of {int(thin.sum())} thin px, FLIP {f:.4f}, {p:.2f} dB, {m} meshes" for k, (a, f, p, m) in shown.items()},
          f"flicker x{ratio:.2f} of exact, fields alone x{fields_ratio:.2f}")  # fmt: skip
    # measured: 0.997 of 2993 thin pixels, FLIP 0.0077, 37.1 dB, flicker x0.90; from the fields
    # (the negative control) 0.594, FLIP 0.0153, 31.9 dB; fields alone flicker x0.51
    assert thin.sum() > 1000
    assert shown["default"][3] >= len(thin_kinds)  # and the floor, whose texels are large
    assert shown["default"][0] >= 0.9
    assert shown["default"][1] <= 0.015 and shown["default"][2] >= 35.0
    assert shown["fields"][0] < 0.8 and shown["fields"][2] < 35.0
    assert ratio <= 1.5 and fields_ratio <= 1.5


@pytest.fixture(scope="module")
def assets_lf(ctx, assets_bundle):
    r = LightFieldRenderer(ctx, assets_bundle[1].objects)
    yield assets_bundle[0], r
    r.release()


@pytest.mark.parametrize("name", ["duck", "bunny", "teapot", "knot", "fuze", "truck"])
def test_real_meshes_up_close_at_1280x720(assets_lf, truth, name):
    """Meshes made by others (the assets scene, default bakes), each filling the 1280x720 frame
    (``C.object_closeup``): the same bounds as the close-up scene's."""
    scene, r = assets_lf
    s = C.object_closeup(scene, name)
    img = _lf(r, s, C.CLOSEUP)
    ref = truth.render(s, *C.CLOSEUP)
    field = psnr(ref, _lf(r, s, C.CLOSEUP, FIELD_ONLY))
    p, f = psnr(ref, img), flip(ref, img)
    print(f"{name} up close: {p:.2f} dB, FLIP {f:.4f} (fields alone {field:.2f} dB)")
    # measured 39.15 / 37.11 / 39.63 / 40.52 / 41.94 / 39.79 dB, FLIP 0.0052 to 0.0107
    assert p >= 34.0 and f <= 0.03
    assert field < 34.0  # the negative control: measured 26.4 to 30.2 dB
