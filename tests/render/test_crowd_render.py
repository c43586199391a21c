"""Crowds in the light-field renderer (docs/METHOD.md §5): a floor of 1,000 small objects of four
meshes under 16 point lights (``bench.crowd_scene``) renders close to the exact image, with the
same GL calls per frame as 16 objects, and 64 lights with barely more than one; objects that
share a mesh share its fields, each with its colour as a tint; scenes beyond the device's
limits are refused with the limit named.

The bakes are tiny (objects at uv 4, st 16; the floor at uv 8, st 64), the images small.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest
from scenes import assert_as_fresh, refuse_allocations

from lightslab.bake.baker import bake_scene
from lightslab.bench.crowd_scene import crowd_scene
from lightslab.core.errors import GLLimitError, LightslabError
from lightslab.core.scene import BakeSettings, Light
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.resources import resources_by_part
from lightslab.image.metrics import compare
from lightslab.render import lf_field_shadows as F
from lightslab.render import lightfield
from lightslab.render.lf_tables import capacity
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

W, H = 256, 192


def crowd(n: int, lights: int):
    scene = crowd_scene(n, lights, bake=BakeSettings(uv=4, st=16))
    scene.objects[0].bake = BakeSettings(uv=8, st=64)  # the floor: 8 m across
    return scene


@pytest.fixture(scope="module")
def crowds(ctx):
    """(scene, fields) of 1,000 and of 16 objects over the same floor, under 16 lights."""
    out = {}
    for n in (1000, 16):
        scene = crowd(n, 16)
        bundle = bake_scene(scene, ctx=ctx, progress=False)
        out[n] = (scene, dict(getattr(bundle, "objects", bundle)))
    return out


def test_a_thousand_objects_under_16_lights(gl_clean, crowds):
    """1,000 objects (the floor and 4 meshes in 8 colours: 5 distinct fields on the GPU) under
    16 lights: mean FLIP against exact <= 0.06, by default through the lights' shadow maps
    of the fields (16,016 pairs, past ``MAPS_FROM``: no volume drawn) and with the shadow
    volumes of the occluders' boxes; and the GL calls of the fields' passes within 1.5x of
    the frame of 16 objects. The 16 larger objects are close enough to be drawn as their
    meshes, with their shadow maps: those calls, a few per distinct mesh part, grow with
    the close objects by design (measured 22 more)."""
    draws, mesh_draws = {}, {}
    exact = TruthRenderer().render(crowds[1000][0], W, H)
    for n, maps in ((16, "auto"), (1000, "auto"), (1000, "off")):
        scene, fields = crowds[n]
        r = LightFieldRenderer(gl_clean, fields, scene, LightFieldOptions(field_maps=maps))
        try:
            img = r.render(scene, W, H)
            if maps == "auto":
                draws[n] = r.last_frame_stats["draws"] - r.last_frame_stats["mesh_draws"]
                mesh_draws[n] = r.last_frame_stats["mesh_draws"]
            table = r.tables.object_table(tuple(o.name for o in scene.objects))
            stats = dict(r.last_stats)
        finally:
            r.release()
        if n == 1000:
            m = compare(exact, img)
            print(
                f"1,000 objects x 16 lights, maps {maps}: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}, {stats}"
            )
            assert m["flip"] <= 0.06
            assert len(table.field_names) == 5
            if maps == "auto":
                assert stats["field_map_lights"] == 16 and stats["shadow_volumes"] == 0
            else:
                # every object under every light, but the floor, which casts onto nothing
                assert stats["shadow_volumes"] == 16000 and stats["box_volumes"] == 1
    print(f"GL calls per frame of the fields' passes: {draws}; of the meshes: {mesh_draws}")
    assert max(draws.values()) <= 1.5 * min(draws.values())
    assert mesh_draws[16] <= 2 * 17 + 8  # per mesh object, and per distinct part of the maps


def test_many_lights_keep_fine_maps(gl_clean, crowds):
    """Under 64 lights every light's map keeps the faces of 16 lights (``KEEP_FACE``, the
    atlas growing), not a quarter of their texels: 1,000 objects seen from 6 m come within
    FLIP 0.07 of the exact image (measured 0.0630; with the faces shrunk to share the 16
    lights' atlas, 128 texels, 0.0795)."""
    _, fields = crowds[1000]
    scene = crowd(1000, 64)
    scene.camera = dataclasses.replace(scene.camera, position=(0.2, 3.6, 4.6), target=(0.0, 0.0, 0.0))
    exact = TruthRenderer().render(scene, W, H)
    r = LightFieldRenderer(gl_clean, fields, scene)
    try:
        m = compare(exact, r.render(scene, W, H))
        stats = dict(r.last_stats)
    finally:
        r.release()
    print(f"1,000 objects x 64 lights from 6 m: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}")
    assert stats["field_map_lights"] == 64 and stats["field_map_face"] == 256
    assert m["flip"] <= 0.07


def test_far_objects_drawn_by_their_boxes(gl_clean, crowds):
    """Objects whose field texel spans at most ``box_proxy_px`` on screen are drawn into the
    G-buffer by their boxes (12 triangles) instead of their k-DOPs: the far crowd's proxies
    take a fifth of the indices or fewer, and the image is the k-DOPs' within 1/255 on 99.9 %
    of the pixels. A camera move that changes which objects are boxed rewrites the indices:
    the frame equals a fresh renderer's."""
    scene, fields = crowds[1000]
    opts = LightFieldOptions(mesh_closeups=False)
    images, indices = {}, {}
    for px in (0.0, opts.box_proxy_px):
        r = LightFieldRenderer(gl_clean, fields, scene, dataclasses.replace(opts, box_proxy_px=px))
        try:
            images[px] = r.render(scene, W, H)
            indices[px] = sum(int(s[-1] - s[0]) for s in r.bounds.proxy_starts)
            if px:
                moved = scene.copy()
                moved.camera = dataclasses.replace(scene.camera, position=(0.3, 1.0, 1.6))
                again = r.render(moved, W, H)
                changed = indices[px] != sum(int(s[-1] - s[0]) for s in r.bounds.proxy_starts)
        finally:
            r.release()
    print(f"proxy indices, k-DOPs against boxes where far: {indices}")
    assert indices[opts.box_proxy_px] * 5 <= indices[0.0]
    diff = np.abs(images[0.0] - images[opts.box_proxy_px]).max(axis=2)
    assert (diff > 1 / 255).mean() <= 0.001
    assert changed
    assert_as_fresh(gl_clean, fields, moved, again, (W, H), options=opts)


def test_64_lights(gl_clean, crowds):
    """16 objects under 64 lights (16 visibility targets, two draws' worth of eight) agree
    with exact (FLIP <= 0.06: measured 0.0277 on llvmpipe, the 16 objects close enough to
    cast from their meshes for the lights that light them most, within the maps' budget),
    and issue at most 1.5x the GL calls of one light (measured 18 and 20: one light's
    shadows are per-pair volumes, 64 lights' the maps')."""
    calls = {}
    base, fields = crowds[16]
    for n_lights in (1, 64):
        scene = base.copy()
        scene.lights = crowd(16, n_lights).lights  # (the same objects: lights come last)
        r = LightFieldRenderer(gl_clean, fields, scene)
        try:
            img = r.render(scene, W, H)
            calls[n_lights] = r.last_frame_stats["draws"]
        finally:
            r.release()
    m = compare(TruthRenderer().render(scene, W, H), img)
    print(f"16 objects x 64 lights: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}; GL calls {calls}")
    assert m["flip"] <= 0.06
    assert max(calls.values()) <= 1.5 * min(calls.values())


def test_maps_atlas_follows_the_lights(gl_clean, crowds):
    """One renderer taken from 16 lights to 40, 64 and back to 16: past 16 lights the maps'
    atlas grows by a light's faces (``atlas_height``: every light keeps ``KEEP_FACE``, 3 MiB a
    light with its depth), and shrinks back; each frame is a fresh renderer's, byte for
    byte."""
    base, fields = crowds[16]
    scene = base.copy()
    r = LightFieldRenderer(gl_clean, fields, scene)
    rows, sizes = [], []
    try:
        for n_lights in (16, 40, 64, 16):
            scene.lights = crowd(16, n_lights).lights
            image = r.render(scene, W, H)
            assert (
                r.last_stats["field_map_lights"] == n_lights and r.last_stats["field_map_face"] == F.KEEP_FACE
            )
            rows.append(r.field_shadows.map.height)
            sizes.append(r.gpu_bytes()["field_maps"] / 2**20)
            assert_as_fresh(gl_clean, fields, scene, image, (W, H), f"{n_lights} lights")
    finally:
        r.release()
    print(f"maps' atlas rows at 16, 40, 64, 16 lights: {rows}; GPU MiB {[round(m, 1) for m in sizes]}")
    assert rows == [1536, 3840, 6144, 1536] == [F.atlas_height(n, 16384) for n in (16, 40, 64, 16)]
    assert sizes[1] - sizes[0] == pytest.approx(24 * 3, abs=1) and sizes[2] - sizes[0] == pytest.approx(
        48 * 3, abs=1
    )
    assert sizes[3] == pytest.approx(sizes[0], abs=1)


def test_a_cap_on_the_maps_memory_shrinks_their_faces(gl_clean, crowds):
    """``field_map_mib`` caps the maps' atlas: 16 objects under 64 lights with 64 and 24 MiB
    keep every light's map, on smaller faces, within the cap, and stay near the exact image;
    1 MiB holds no face of ``MIN_FACE`` texels, so every light casts from the volumes, and
    the atlas held before is given back. Each frame is a fresh renderer's, byte for byte,
    and lifting the cap gives the uncapped frame again."""
    base, fields = crowds[16]
    scene = base.copy()
    scene.lights = crowd(16, 64).lights
    exact = TruthRenderer().render(scene, W, H)
    r = LightFieldRenderer(gl_clean, fields, scene)
    seen = {}
    try:
        free = r.render(scene, W, H)
        seen[None] = (
            r.last_stats["field_map_face"],
            r.gpu_bytes()["field_maps"],
            compare(exact, free)["flip"],
        )
        for cap in (64, 24, 1, None):
            r.options.field_map_mib = cap
            image = r.render(scene, W, H)
            atlas = (
                0 if r.field_shadows.map is None else r.field_shadows.map.width * r.field_shadows.map.height
            )
            seen[cap] = (
                r.last_stats["field_map_face"],
                atlas * F.MAP_TEXEL_BYTES,
                compare(exact, image)["flip"],
            )
            assert r.last_stats["field_map_lights"] == (0 if cap == 1 else 64), cap
            assert_as_fresh(
                gl_clean, fields, scene, image, (W, H), f"cap {cap}", dataclasses.replace(r.options)
            )
    finally:
        r.release()
    print("cap MiB: (face, atlas bytes, FLIP) " + ", ".join(f"{k}: {v}" for k, v in seen.items()))
    assert np.array_equal(image, free)
    assert seen[None][0] == F.KEEP_FACE > seen[64][0] > seen[24][0] >= F.MIN_FACE and seen[1][:2] == (0, 0)
    for cap in (64, 24):
        assert seen[cap][1] <= cap * 2**20 and seen[cap][2] <= 0.04, cap
    assert seen[1][2] <= 0.04  # (the volumes)


def test_tables_the_device_has_no_memory_for_are_refused(gl_clean, crowds, monkeypatch):
    """A driver out of memory for the scene's tables (uniform blocks sized from the device):
    the renderer is refused, naming them and their rows, and what it had made (the fields'
    atlas) is released; so is it for a scene refused at the making."""
    base, fields = crowds[16]
    atlases = []

    def atlas(*a, **k):
        atlases.append(make(*a, **k))
        return atlases[-1]

    make = lightfield.make_atlas
    monkeypatch.setattr(lightfield, "make_atlas", atlas)
    rows = capacity(gl_clean).objects
    refused = refuse_allocations(monkeypatch, lambda method, size, dtype: size == (rows * 64,))
    with pytest.raises(
        GLLimitError,
        match=rf"the scene's tables \({rows:,} objects, \d+ lights\): .*MiB \(GL_OUT_OF_MEMORY\)",
    ):
        LightFieldRenderer(gl_clean, fields, base)
    assert refused and refused[0] == ("buffer", (rows * 64,))
    assert resources_by_part({"atlas": atlases[0]})["atlas"] == 0
    monkeypatch.undo()  # (memory again)
    monkeypatch.setattr(lightfield, "make_atlas", atlas)
    bad = base.copy()
    bad.objects = [*bad.objects, dataclasses.replace(bad.objects[-1], name="unbaked")]
    with pytest.raises(LightslabError, match="no fields for object.s. unbaked"):
        LightFieldRenderer(gl_clean, fields, bad)
    assert len(atlases) == 2 and resources_by_part({"atlas": atlases[1]})["atlas"] == 0
    monkeypatch.undo()
    assert gl_clean.error == "GL_NO_ERROR"
    r = LightFieldRenderer(gl_clean, fields, base)
    try:
        assert_as_fresh(gl_clean, fields, base, r.render(base, W, H), (W, H))
    finally:
        r.release()


def test_an_allocation_the_device_refuses_is_named(gl_clean, crowds, monkeypatch):
    """A driver out of memory for the maps' grown atlas, then for pass 2's visibility
    targets at a new size: each frame is refused with what it made, its MiB and how to ask
    for less named, nothing half-made is kept, and the next frame is a fresh renderer's."""
    base, fields = crowds[16]
    scene = base.copy()
    r = LightFieldRenderer(gl_clean, fields, scene)
    try:
        r.render(scene, W, H)
        scene.lights = crowd(16, 64).lights
        refuse_allocations(monkeypatch, lambda method, size, dtype: size == (F.ATLAS_WIDTH, 6144))
        with pytest.raises(
            GLLimitError, match=r"shadow maps.*4096x6144.*192\.0 MiB \(GL_OUT_OF_MEMORY\).*field_map_mib"
        ):
            r.render(scene, W, H)
        monkeypatch.undo()
        assert r.field_shadows.map is None
        image = r.render(scene, W, H)
        assert r.field_shadows.map.height == 6144
        assert_as_fresh(gl_clean, fields, scene, image, (W, H))
        wide = (W + 64, H)
        refuse_allocations(
            monkeypatch, lambda method, size, dtype: (method, size, dtype) == ("texture", wide, "f1")
        )
        with pytest.raises(
            GLLimitError, match=rf"16 {wide[0]}x{H} visibility targets.*MiB \(GL_OUT_OF_MEMORY\).*fewer"
        ):
            r.render(scene, *wide)
        monkeypatch.undo()
        assert not r.occlusion.visibility
        assert_as_fresh(gl_clean, fields, scene, r.render(scene, *wide), wide)
    finally:
        r.release()


def test_instances_share_fields_with_a_tint(gl_clean, crowds):
    """Objects whose fields differ only in their tint draw the same albedo times the tint
    (the G-buffer's half floats: within 0.2 %), and hold one set of fields on the GPU."""
    scene, fields = crowds[16]
    scene = scene.copy()
    name = scene.objects[1].name
    tint = (0.5, 0.25, 1.0)
    opts = LightFieldOptions(debug="ambient", mesh_closeups=False)  # the fields' albedo, tinted
    plain = {**fields, name: dataclasses.replace(fields[name], tint=(1.0, 1.0, 1.0))}
    tinted = {**fields, name: dataclasses.replace(fields[name], tint=tint)}
    images = []
    for f in (plain, tinted):
        r = LightFieldRenderer(gl_clean, f, scene, opts)
        try:
            out = r.render_buffers(scene, W, H)
            images.append((out["color"], out["object"]))
            n_fields = len(r.tables.object_table(tuple(o.name for o in scene.objects)).field_names)
        finally:
            r.release()
        assert n_fields == 5
    (a, obj), (b, _) = images
    mask = obj == 1
    assert mask.sum() > 50
    ratio = b[mask] / np.maximum(a[mask], 1e-6)
    keep = a[mask] > 0.05
    np.testing.assert_allclose(ratio[keep[:, 0], 0], tint[0], rtol=2e-3)
    np.testing.assert_allclose(ratio[keep[:, 1], 1], tint[1], rtol=2e-3)
    np.testing.assert_allclose(ratio[keep[:, 2], 2], tint[2], rtol=2e-3)
    assert np.array_equal(a[obj != 1], b[obj != 1])


def test_beyond_the_device_limits_refused(gl_clean, crowds):
    """A crowd above the device's object limit (GL_MAX_UNIFORM_BLOCK_SIZE: 1,024 objects at
    64 KiB) or its light limit is refused with the limit named and the scene's count."""
    scene, fields = crowds[1000]
    r = LightFieldRenderer(gl_clean, fields, scene)
    try:
        cap = r.tables.capacity
        big = scene.copy()
        extra = [
            dataclasses.replace(o, name=f"{o.name}_copy")
            for o in scene.objects[1 : cap.objects + 2 - len(scene.objects)]
        ]
        big.objects += extra
        more = {**fields, **{o.name: fields[o.name.removesuffix("_copy")] for o in extra}}
        r2 = LightFieldRenderer(gl_clean, more)
        try:
            with pytest.raises(
                LightslabError, match=rf"at most {cap.objects} objects.*GL_MAX_UNIFORM_BLOCK_SIZE"
            ):
                r2.render(big, 32, 24)
        finally:
            r2.release()
        many = scene.copy()
        many.lights = crowd(4, r.max_lights() + 1).lights
        with pytest.raises(
            LightslabError, match=rf"at most {r.max_lights()} lights.*has {r.max_lights() + 1}"
        ):
            r.render(many, 32, 24)
    finally:
        r.release()


def test_frame_timer_reads_results_without_waiting(gl_clean, crowds):
    """``FrameTimer``: a frame's submission time at once, its GPU time from a timer query once
    GL has it (after ``finish`` here; in the viewer frames later), never waited for."""
    from lightslab.render.frame_timer import FrameTimer

    scene, fields = crowds[16]
    timer = FrameTimer(gl_clean, depth=2)
    r = LightFieldRenderer(gl_clean, fields, scene)
    try:
        assert timer.available
        with timer.measure("lightfield") as t:
            r.render(scene, 64, 48)
        with timer.measure("second"), timer.measure("nested") as inner:  # no query: wall time only
            r.render(scene, 64, 48)
        assert t.seconds > 0 and inner.seconds > 0
        gl_clean.finish()
        got = timer.poll()
        assert [tag for tag, _ in got] == ["lightfield", "second"]
        assert all(s >= 0 for _, s in got)
        assert timer.poll() == []
    finally:
        r.release()
        timer.release()


def test_close_objects_drawn_as_meshes_share_instanced_draws(gl_clean, crowds, monkeypatch):
    """Seen up close, the crowd's objects drawn as meshes take one instanced draw per distinct
    mesh (whatever the colours: each instance carries its albedo), part and stencil class,
    not one each; a frame that moves an object or changes an albedo looks no mesh up again
    and is a fresh renderer's, byte for byte."""
    scene, fields = crowds[1000]
    scene = scene.copy()
    scene.camera = dataclasses.replace(scene.camera, position=(0.4, 0.6, 1.2), target=(0.0, 0.05, 0.0))
    near = 1 + int(
        np.argmin([np.linalg.norm(np.subtract(o.translation, (0.0, 0.05, 0.4))) for o in scene.objects[1:]])
    )
    looked = []
    real = GpuMeshCache.for_object

    def counted(self, obj, *args, **kwargs):
        looked.append(obj.name)
        return real(self, obj, *args, **kwargs)

    monkeypatch.setattr(GpuMeshCache, "for_object", counted)
    r = LightFieldRenderer(gl_clean, fields, scene)
    frames = []
    try:
        r.render(scene, W, H)
        stats = dict(r.last_frame_stats)
        drawn = r.last_stats["mesh_objects"]
        kinds = {(o.mesh, o.primitive and o.primitive.type) for o in scene.objects}
        colours = {(o.mesh, o.primitive and o.primitive.type, o.albedo) for o in scene.objects}
        print(f"{drawn} objects drawn as meshes in {stats['mesh_draws']} draws ({len(kinds)} meshes)")
        assert len(colours) > 2 * len(kinds)  # (so one draw per colour would fail below)
        assert drawn >= 50 and 1 <= stats["mesh_draws"] <= 2 * len(kinds)
        assert max(collections.Counter(looked).values()) <= 2  # (the mesh pass, its shadows' draw)
        looked.clear()
        o = scene.objects[near]  # (in view, drawn as its mesh)
        o.translation = (o.translation[0] + 0.02, o.translation[1], o.translation[2])
        frames.append((r.render(scene, W, H), scene.copy()))
        assert r.last_stats["mesh_objects"] == drawn
        o.albedo = (0.9, 0.1, 0.1)
        frames.append((r.render(scene, W, H), scene.copy()))
        assert looked == [], "a move or an albedo looked meshes up again"
    finally:
        r.release()
    assert not np.array_equal(frames[0][0], frames[1][0]), "the albedo changes nothing"
    for image, seen in frames:
        assert_as_fresh(gl_clean, fields, seen, image, (W, H))


def test_objects_moving_through_a_crowd_are_followed_by_their_columns(gl_clean, crowds):
    """Frames in which a few of the 1,000 objects move (or turn, or grow) place those alone and find their (light,
    object) pairs' geometry alone (``lf_tables.MOVED_SHARE``, ``lf_field_shadows.PairGeometry``):
    the tables hold what placing every object gives, value for value, and each frame is a
    fresh renderer's, byte for byte; a frame that moves most objects places them all."""
    scene, fields = crowds[1000]
    scene = scene.copy()
    scene.objects = [dataclasses.replace(o) for o in scene.objects]
    r = LightFieldRenderer(gl_clean, fields, scene)
    steps = [[3], [3, 500], list(range(1, 1000, 2))]  # the last: half of them
    try:
        first = r.render(scene, W, H)
        for step in steps:
            for i in step:
                o = scene.objects[i]
                o.translation = (o.translation[0] + 0.01, o.translation[1], o.translation[2] - 0.01)
            if len(step) == 2:  # one turned and grown too
                o = scene.objects[500]
                o.rotation, o.scale = (0.0, 0.38268343, 0.0, 0.92387953), o.scale * 1.2
            kept = r.render(scene, W, H)
            placed = r.tables.upload_objects(scene)
            fresh = LightFieldRenderer(gl_clean, fields, scene)
            try:
                image = fresh.render(scene, W, H)
                again = fresh.tables.upload_objects(scene)
                for name in ("model", "inverse", "centres_w", "radii_w", "halves_w", "texels_w", "poses"):
                    assert np.array_equal(getattr(placed, name), getattr(again, name)), name
                geometry, whole = r.field_shadows.geometry, fresh.field_shadows.geometry
                for name in ("dist", "faces", "within", "any_within"):
                    assert np.array_equal(getattr(geometry, name), getattr(whole, name)), name
                assert np.array_equal(kept, image), f"moving {len(step)} objects"
            finally:
                fresh.release()
        # two objects of other meshes swap names in place (their fields: the whole table
        # again), and one is replaced by an equal copy (changed, not moved)
        a, b = scene.objects[10], scene.objects[11]
        assert fields[a.name] is not fields[b.name]
        a.name, b.name = b.name, a.name
        scene.objects[12] = dataclasses.replace(scene.objects[12])
        swapped = r.render(scene, W, H)
        assert_as_fresh(gl_clean, fields, scene, swapped, (W, H), "names swapped")
    finally:
        r.release()
    assert not np.array_equal(first, kept), "the moves change nothing"


def test_shadow_volumes_follow_objects_moving_through_the_crowd(gl_clean, crowds):
    """The volumes' per-pair memo (the light in the occluder's space, near / far, far cap) is
    kept through moves and forgotten for the objects that moved (one moved up under a light,
    which changes its pairs' kind and far cap): 16 objects casting through
    volumes alone, and the 1,000 seen up close, where the near ones cast through volumes
    under the maps, render each move as a fresh renderer does, byte for byte."""
    close = dict(position=(0.4, 0.6, 1.2), target=(0.0, 0.05, 0.0))
    for n, maps, camera in ((16, "off", None), (1000, "auto", close)):
        scene, fields = crowds[n]
        scene = scene.copy()
        if camera is not None:
            scene.camera = dataclasses.replace(scene.camera, **camera)
        # (the fields alone for the 16: the pairs' masks stay, and the listing with them)
        opts = LightFieldOptions(field_maps=maps, mesh_closeups=camera is not None)
        r = LightFieldRenderer(gl_clean, fields, scene, opts)
        try:
            first = r.render(scene, W, H)
            assert r.last_stats["shadow_volumes"] > 0
            order = np.argsort(
                [np.linalg.norm(np.subtract(o.translation, (0.0, 0.05, 0.4))) for o in scene.objects[1:]]
            )
            a, b = scene.objects[1 + int(order[0])], scene.objects[1 + int(order[1])]
            up = [lt.position for lt in scene.lights[:2]]
            for step in range(5):
                a.translation = (a.translation[0] + 0.02, a.translation[1], a.translation[2] + 0.01)
                if step == 2:  # up under a light: the scene's box grows (every pair found again)
                    a.translation = (up[0][0], up[0][1] - 0.25, up[0][2])
                if step == 3:  # another under a light, in the box: its pairs' kind changes
                    b.translation = (up[1][0], up[1][1] - 0.4, up[1][2])
                if step == 4:
                    light = scene.lights[0]
                    light.position = (light.position[0], light.position[1] + 0.2, light.position[2])
                kept = r.render(scene, W, H)
                assert_as_fresh(gl_clean, fields, scene, kept, (W, H), f"{n} objects, step {step}", opts)
        finally:
            r.release()
        assert not np.array_equal(first, kept), f"the moves change nothing ({n})"


def _random_edit(scene, rng) -> str:
    """One random edit of ``scene`` as a script makes them between frames; returns its kind."""
    objects, lights = scene.objects, scene.lights

    def some() -> int:
        return int(rng.integers(1, len(objects)))  # (not the floor)

    def nudge(o, d: float) -> None:
        t = o.translation
        o.translation = (t[0] + float(rng.uniform(-d, d)), t[1], t[2] + float(rng.uniform(-d, d)))

    kind = str(rng.choice([
        "move", "move some", "move all", "turn", "grow", "tint", "swap names", "reorder", "remove",
        "move light", "dim light", "spot", "add light", "drop light", "camera",
    ]))  # fmt: skip
    if kind == "move":
        nudge(objects[some()], 0.05)
    elif kind == "move some":
        for _ in range(len(objects) // 8):
            nudge(objects[some()], 0.05)
    elif kind == "move all":
        for o in objects[1:]:
            nudge(o, 0.01)
    elif kind == "turn":
        a = float(rng.uniform(0.0, 2 * np.pi))
        objects[some()].rotation = (0.0, float(np.sin(a / 2)), 0.0, float(np.cos(a / 2)))
    elif kind == "grow":
        o = objects[some()]
        o.scale *= float(rng.uniform(0.7, 1.4))
    elif kind == "tint":
        objects[some()].albedo = tuple(float(x) for x in rng.uniform(0.0, 1.0, 3))
    elif kind == "swap names":
        a, b = objects[some()], objects[some()]
        a.name, b.name = b.name, a.name
    elif kind == "reorder":
        objects.insert(some(), objects.pop(some()))
    elif kind == "remove":
        objects.pop(some())
    elif kind in ("move light", "dim light", "spot"):
        light = lights[int(rng.integers(0, len(lights)))]
        if kind == "move light":
            p = light.position
            light.position = (
                p[0] + float(rng.uniform(-0.3, 0.3)),
                p[1],
                p[2] + float(rng.uniform(-0.3, 0.3)),
            )
        elif kind == "dim light":
            light.intensity *= float(rng.uniform(0.5, 2.0))
        elif light.type == "point":
            light.type, light.direction = (
                "spot",
                tuple(-np.asarray(light.position) / np.linalg.norm(light.position)),
            )
        else:
            light.type = "point"
    elif kind == "add light":
        at = (float(rng.uniform(-2.0, 2.0)), 3.0, float(rng.uniform(-2.0, 2.0)))
        lights.append(Light(name=f"added_{len(lights)}", position=at, intensity=1.0))
    elif kind == "drop light" and len(lights) > 1:
        lights.pop(int(rng.integers(0, len(lights))))
    elif kind == "camera":
        c = scene.camera
        c.position = (c.position[0] + float(rng.uniform(-0.3, 0.3)), c.position[1], c.position[2])
    return kind


def test_random_edits_render_as_a_fresh_renderer(gl_clean, crowds):
    """A renderer kept through a sequence of random edits (``_random_edit``: objects moved,
    turned, grown, tinted, renamed, reordered and removed; lights moved, dimmed, turned to
    spots and back, added and dropped; the camera moved; every other frame a ``Scene.copy``,
    as ``scene_at`` makes them) renders each frame as a fresh renderer does, byte for byte:
    all it keeps from frame to frame (tables, pairs, the maps' plan and tiles, the volumes'
    memo) holds what finding it again gives. Seen from afar under the maps, then up close
    with the near objects' volumes and meshes."""
    _, fields = crowds[1000]
    rng = np.random.default_rng(7)
    scene = crowd(250, 16)
    r = LightFieldRenderer(gl_clean, fields, scene)
    kinds = collections.Counter()
    try:
        for step in range(24):
            if step == 12:
                scene.camera.position, scene.camera.target = (0.4, 0.6, 1.2), (0.0, 0.05, 0.0)
            if step % 2:
                scene = scene.copy()
            kind = _random_edit(scene, rng)
            kinds[kind] += 1
            kept = r.render(scene, W, H)
            assert_as_fresh(gl_clean, fields, scene, kept, (W, H), f"step {step}: {kind}")
    finally:
        r.release()
    print(f"edits: {dict(kinds)}")
    assert len(kinds) >= 10
