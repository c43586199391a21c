"""The light-field renderer against the exact renderer (issue: light-field renderer).

Any placement of the baked objects, any lights, any camera, from the same bundle: the baked
pose and three others per scene, at 640x480 with the default bake resolutions. Thresholds:
mean FLIP <= 0.06, PSNR >= 28 dB, per-light shadow masks agreeing on >= 97% of the surface
pixels that face the light (lightslab.viewer.metrics.shadow_agreement).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from scenes import ball_on_floor

from lightslab.bake.animation import scene_at
from lightslab.bake.errors import BundleError, GLLimitError, LightslabError
from lightslab.bake.geometry import quat_to_matrix
from lightslab.bake.scene import Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.viewer.lightfield import MAX_LIGHTS, LightFieldOptions, LightFieldRenderer
from lightslab.viewer.metrics import compare, shadow_agreement
from lightslab.viewer.truth import TruthRenderer

W, H = 640, 480
GOLDEN = Path(__file__).parent / "golden"


def _quat_y(deg: float) -> tuple[float, float, float, float]:
    a = np.radians(deg) / 2
    return (0.0, float(np.sin(a)), 0.0, float(np.cos(a)))


def _orbit(cam: Camera, deg: float, lift: float = 0.0) -> Camera:
    target = np.asarray(cam.target)
    off = np.asarray(cam.position) - target
    off = quat_to_matrix(_quat_y(deg)) @ off + np.array([0.0, lift, 0.0])
    return dataclasses.replace(cam, position=tuple(target + off))


def demo_poses(scene: Scene) -> dict[str, Scene]:
    baked = scene_at(scene, 0.0)
    walk = scene_at(scene, 1.3)  # limbs swung, the key light moved
    relit = scene_at(scene, 2.6)
    for lt in relit.lights:
        lt.color = (1.0, 0.75, 0.55)
        lt.position = tuple(np.asarray(lt.position) + np.array([0.8, -0.4, 0.6]))
    relit.lights.append(
        Light("extra", type="spot", position=(-2.0, 2.5, 2.0), direction=(0.6, -0.6, -0.5), color=(0.5, 0.7, 1.0),
              intensity=6.0, inner_cone_deg=15.0, outer_cone_deg=35.0)
    )  # fmt: skip
    moved = scene_at(scene, 3.4)
    moved.camera = _orbit(moved.camera, 35.0, 0.6)
    for ob in moved.objects:
        if ob.name in ("duck", "bunny"):
            ob.translation = tuple(np.asarray(ob.translation) + np.array([0.3, 0.0, -0.4]))
            ob.rotation = _quat_y(70.0)
    return {"baked": baked, "walk": walk, "relit": relit, "moved": moved}


def assets_poses(scene: Scene) -> dict[str, Scene]:
    baked = scene.copy()
    moved = scene.copy()
    for i, ob in enumerate(moved.objects[1:]):
        ob.translation = tuple(
            np.asarray(ob.translation) + np.array([0.25 * np.cos(i), 0.0, 0.25 * np.sin(i)])
        )
        q = quat_to_matrix(_quat_y(40.0 * (i + 1))) @ quat_to_matrix(ob.rotation)
        from lightslab.bake.geometry import matrix_to_quat

        ob.rotation = tuple(float(x) for x in matrix_to_quat(q))
    relit = scene.copy()
    relit.lights[0].position = (-2.5, 2.0, 2.0)
    relit.lights[0].color = (0.6, 0.8, 1.0)
    relit.lights.append(Light("warm", position=(2.5, 1.5, -1.0), color=(1.0, 0.7, 0.4), intensity=8.0))
    camera = scene.copy()
    camera.camera = _orbit(camera.camera, -50.0, 0.8)
    return {"baked": baked, "moved": moved, "relit": relit, "camera": camera}


def _check(ctx, scene_bundle, poses, name, max_flip):
    scene, bundle = scene_bundle
    r = LightFieldRenderer(ctx, bundle, scene)
    truth = TruthRenderer()
    rows = []
    try:
        for pose, s in poses(scene).items():
            tb = truth.render_buffers(s, W, H)
            lb = r.render_buffers(s, W, H)
            m = compare(tb["color"], lb["color"])
            agree, n = shadow_agreement(tb, lb["shadow"], lb["object"], [lt.position for lt in s.lights])
            rows.append((pose, m["psnr"], m["flip"], agree, n))
            print(f"{name} {pose:7s}: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}, SSIM {m['ssim']:.4f}, "
                  f"shadow agreement {100 * agree:.2f}% of {n} px")  # fmt: skip
    finally:
        r.release()
    assert ctx.error == "GL_NO_ERROR"
    for pose, p, f, a, _ in rows:
        assert p >= 28.0, f"{name} {pose}: PSNR {p:.2f} dB < 28"
        assert f <= max_flip, f"{name} {pose}: FLIP {f:.4f} > {max_flip}"
        assert a >= 0.97, f"{name} {pose}: shadow agreement {a:.4f} < 0.97"


def test_demo_scene_against_exact(ctx, demo_bundle):
    # duck at st 128, bunny at st 96: 0.0055-0.0066 (st 64 for both gave 0.0067-0.0081;
    # 8-bit albedo 0.0096-0.0110)
    _check(ctx, demo_bundle, demo_poses, "demo", max_flip=0.0075)


def test_assets_scene_against_exact(ctx, assets_bundle):
    # 16-bit albedo: 0.0162-0.0206 (8-bit albedo gave 0.0218-0.0258)
    _check(ctx, assets_bundle, assets_poses, "assets", max_flip=0.0215)


# --------------------------------------------------------------------------- small scenes


def small_scene() -> Scene:
    return ball_on_floor(spot=True)


@pytest.fixture(scope="module")
def small_fields(ctx):
    from lightslab.bake.baker import bake_object
    from lightslab.bake.mesh import load_object_mesh

    return {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=8, st=48, supersample=2)
        for o in small_scene().objects
    }


@pytest.mark.parametrize("mode", ["ambient", "diffuse", "shadow", "depth", "slab", "normal"])
def test_debug_output_golden(gl_clean, small_fields, mode, diff_on_failure):
    """Debug outputs look as they did when reviewed (tests/golden; regenerate with
    LIGHTSLAB_REGEN_GOLDEN=1). Compared on 8-bit values: <= 0.5% of pixels off by more than 2."""
    from lightslab.viewer.imageio import read_png8, to_png8

    scene = small_scene()
    r = LightFieldRenderer(gl_clean, small_fields, scene, options=LightFieldOptions(debug=mode))
    got = to_png8(np.clip(r.render(scene, 160, 120), 0, 1))
    r.release()
    path = GOLDEN / f"lf_debug_{mode}.png"
    if os.environ.get("LIGHTSLAB_REGEN_GOLDEN") or not path.exists():
        _write_png(path, got)
    want = read_png8(path)
    bad = np.mean(np.abs(got.astype(int) - want.astype(int)).max(axis=-1) > 2)
    print(f"debug {mode}: {100 * bad:.3f}% of pixels differ by > 2")
    if bad > 0.005:
        diff_on_failure(f"lf_debug_{mode}", got, want)
    assert bad <= 0.005


def _write_png(path: Path, img8: np.ndarray) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img8).save(path)


def test_debug_outputs_differ(gl_clean, small_fields):
    """Each debug output shows something of its own (not the shaded image, not black)."""
    scene = small_scene()
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    shaded = r.render(scene, 96, 72)
    outs = {}
    for mode in ["ambient", "diffuse", "shadow", "depth", "slab", "normal"]:
        r.options = LightFieldOptions(debug=mode)
        outs[mode] = r.render(scene, 96, 72)
    r.release()
    for mode, img in outs.items():
        assert img.max() > 0.05, mode
        assert np.abs(img - shaded).mean() > 1e-3, mode
    # the shadow mask of the key light: the ball's shadow on the floor is dark, the lit floor white
    mask = outs["shadow"][..., 0]
    assert 0.02 < np.mean(mask[outs["depth"][..., 0] > 0] < 0.5) < 0.5


def test_options_all_render(gl_clean, small_fields):
    """Every combination of the options renders; the normal field ones close to exact."""
    scene = small_scene()
    ref = TruthRenderer().render(scene, 160, 120)
    for dc in (False, True):
        for nf in (False, True):
            for soft in (False, True):
                opts = LightFieldOptions(depth_correction=dc, normal_field=nf, soft_shadows=soft)
                r = LightFieldRenderer(gl_clean, small_fields, scene, options=opts)
                m = compare(ref, r.render(scene, 160, 120))
                r.release()
                print(
                    f"depth_correction={dc} normal_field={nf} soft={soft}: PSNR {m['psnr']:.2f} FLIP {m['flip']:.4f}"
                )
                if nf and dc:
                    assert m["flip"] < 0.06 and m["psnr"] > 24
                else:
                    # plain quadrilinear lookups ghost the floor's thin front face, and the paper's
                    # diffuse field along the light ray (cos theta interpolated across camera-plane
                    # samples ~16 degrees apart) errs most near the terminator
                    assert m["flip"] < 0.15 and m["psnr"] > 16


def test_camera_inside_a_box(gl_clean, small_fields):
    """The camera inside the floor's (padded) box above the floor still sees the ball and floor."""
    scene = small_scene()
    scene.camera = Camera(position=(1.0, 0.07, 1.2), target=(0.0, 0.4, 0.0), near=0.01)
    ref = TruthRenderer().render(scene, 160, 120)
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    img = r.render(scene, 160, 120)
    r.release()
    m = compare(ref, img)
    print(f"camera inside the floor's box: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}")
    assert m["flip"] < 0.08


def test_refusals(gl_clean, small_fields, monkeypatch):
    scene = small_scene()
    with pytest.raises(BundleError, match="ghost"):
        s = scene.copy()
        s.objects.append(ObjectDesc("ghost", primitive=Primitive("sphere", {"radius": 1.0})))
        LightFieldRenderer(gl_clean, small_fields, s)
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    s = scene.copy()
    s.lights = [Light(f"l{i}", position=(0.0, 3.0, float(i))) for i in range(MAX_LIGHTS + 1)]
    with pytest.raises(LightslabError, match="at most 16 lights"):
        r.render(s, 32, 32)
    s = scene.copy()
    s.objects = [dataclasses.replace(scene.objects[0], translation=(i * 0.1, 0.5, 0.0)) for i in range(65)]
    with pytest.raises(LightslabError, match="at most 64 objects"):
        r.render(s, 32, 32)
    r.release()
    # a device whose textures are too small for the fields: refused with the limit named
    import lightslab.viewer.field_atlas as fa
    from lightslab.viewer.gl import gl_limits

    small = dataclasses.replace(gl_limits(gl_clean), max_texture_size=256)
    monkeypatch.setattr(fa, "gl_limits", lambda ctx: small)
    with pytest.raises(GLLimitError, match="GL_MAX_TEXTURE_SIZE"):
        LightFieldRenderer(gl_clean, small_fields, scene)
    few = dataclasses.replace(gl_limits(gl_clean), max_array_layers=1, max_texture_size=512)
    monkeypatch.setattr(fa, "gl_limits", lambda ctx: few)
    with pytest.raises(GLLimitError, match="GL_MAX_ARRAY_TEXTURE_LAYERS"):
        LightFieldRenderer(gl_clean, small_fields, scene)


def test_atlas_layers_are_sized_to_the_fields(gl_clean):
    """The atlas packs slab squares into the layer size that wastes least, without overlap."""
    from lightslab.viewer.field_atlas import _pack_layers, _shelf_pack
    from lightslab.viewer.gl import gl_limits

    limits = dataclasses.replace(gl_limits(gl_clean), max_texture_size=16384, max_array_layers=2048)
    # the demo with the duck at 16 x 128 and the bunny at 16 x 96 (slab atlases, then unions)
    sides = [2048] * 6 + [1536] * 6 + [1024] * 6 + [768] * 12 + [512] * 6 + [128] * 6 + [96] * 6
    sides += [64] * 6 + [48] * 12 + [32] * 6
    size, places, layers, height = _pack_layers(sides, limits)
    raw = sum(s * s for s in sides)
    fixed = _shelf_pack([(s, s) for s in sides], 2048)
    print(f"{layers} layer(s) of {size} x {height}: {size * height * layers / raw:.3f} x the fields "
          f"(2048² layers: {(max(p[0] for p in fixed) + 1) * 2048**2 / raw:.3f})")  # fmt: skip
    assert size * height * layers <= 1.15 * raw
    for layer in range(layers):
        rects = [(x, y, s) for (ly, x, y), s in zip(places, sides, strict=True) if ly == layer]
        for x, y, s in rects:
            assert 0 <= x and x + s <= size and 0 <= y and y + s <= height
        for i, (x, y, s) in enumerate(rects):
            for x2, y2, s2 in rects[i + 1 :]:
                assert x + s <= x2 or x2 + s2 <= x or y + s <= y2 or y2 + s2 <= y, "overlap"
    # on a device of small textures the layers multiply; refusing them is FieldAtlas's part
    small = dataclasses.replace(limits, max_texture_size=2048, max_array_layers=4)
    size, _, layers, _ = _pack_layers(sides, small)
    assert size == 2048 and layers > 4


def test_which_pairs_may_need_the_reverse_lookup():
    """lightfield._near_light: True unless the light is provably far outside the box."""
    from lightslab.viewer.lightfield import _near_light

    def near(light, half=(0.5, 0.5, 0.5), inverse=None):
        inverse = np.eye(4) if inverse is None else inverse
        return bool(_near_light(light, [inverse], [np.zeros(3)], [np.asarray(half, float)], [64], 1.0)[0])

    assert near((0.0, 0.0, 0.0))  # inside
    assert near((0.0, 0.51, 0.0))  # within a texel of the top face
    assert not near((0.0, 3.0, 0.0)) and not near((5.0, 0.2, 0.0))  # far above, far beside
    # above a wide floor: rays to its far edges run along x, within its x range
    assert near((0.0, 2.6, 0.0), half=(3.0, 0.05, 3.0))
    assert not near((0.0, 2.6, 0.0), half=(0.3, 0.05, 0.3))
    a = np.radians(45.0)
    rot = np.array([[np.cos(a), 0, np.sin(a), 0], [0, 1, 0, 0], [-np.sin(a), 0, np.cos(a), 0], [0, 0, 0, 1]])
    assert not near((3.0, 0.0, 0.0), inverse=rot)  # outside along both object axes x and z


def test_which_objects_cannot_shadow_themselves():
    """lightfield._no_self_shadow: planes, and closed convex primitives seen from outside."""
    from lightslab.viewer.lightfield import _no_self_shadow

    objs = [
        ObjectDesc("s", primitive=Primitive("sphere", {"radius": 0.5})),
        ObjectDesc("p", primitive=Primitive("plane", {"size": 2.0})),
        ObjectDesc("t", primitive=Primitive("torus", {"major_radius": 0.5, "minor_radius": 0.1})),
        ObjectDesc("m", mesh=Path("bunny.ply")),
    ]
    box = ([np.eye(4)] * 4, [np.zeros(3)] * 4, [np.full(3, 0.51)] * 4)
    assert _no_self_shadow(objs, (0.0, 0.0, 3.0), *box).tolist() == [True, True, False, False]
    assert _no_self_shadow(objs, (0.0, 0.1, 0.2), *box).tolist() == [False, True, False, False]


def test_lighting_without_the_self_shadow_lookup_where_none_can_fall(gl_clean, small_fields, monkeypatch):
    """The ball and the floor are convex: their pixels are lit by the draw without the
    self-shadow lookup. Against the exact image that is no worse than looking it up."""
    import lightslab.viewer.lightfield as lf

    scene = small_scene()
    truth = TruthRenderer().render_buffers(scene, 160, 120)
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    split = r.render_buffers(scene, 160, 120)
    assert r._no_self.all()
    monkeypatch.setattr(lf, "_no_self_shadow", lambda objects, *a: np.zeros(len(objects), dtype=bool))
    full = r.render_buffers(scene, 160, 120)
    monkeypatch.setattr(
        lf, "_no_self_shadow", lambda objects, *a: np.arange(len(objects)) == 0
    )  # mixed draws
    mixed = r.render_buffers(scene, 160, 120)
    r.release()
    f_split, f_full, f_mixed = (compare(truth["color"], b["color"])["flip"] for b in (split, full, mixed))
    lights = [lt.position for lt in scene.lights]
    a_split, a_full = (shadow_agreement(truth, b["shadow"], b["object"], lights)[0] for b in (split, full))
    print(f"FLIP without the lookup {f_split:.5f}, with it {f_full:.5f}, mixed {f_mixed:.5f}; "
          f"shadow agreement {a_split:.4f} vs {a_full:.4f}")  # fmt: skip
    assert f_split <= f_full + 1e-4 and a_split >= a_full - 1e-3
    assert min(f_split, f_full) - 1e-4 <= f_mixed <= max(f_split, f_full) + 1e-4
    assert np.array_equal(split["object"], full["object"])


def test_many_lights_and_objects_at_the_maxima(gl_clean, small_fields):
    """16 lights and 64 objects (copies of the ball) render, finite, with no GL error."""
    scene = small_scene()
    ball = scene.objects[0]
    scene.objects = [scene.objects[1]] + [
        dataclasses.replace(ball, name=f"b{i}", translation=((i % 9 - 4) * 0.32, 0.5 + (i // 9) * 0.0, (i // 9 - 3) * 0.4), scale=0.3)
        for i in range(63)
    ]  # fmt: skip
    fields = dict(small_fields)
    for ob in scene.objects[1:]:
        fields[ob.name] = small_fields["ball"]
    scene.lights = [
        Light(f"l{i}", position=(np.cos(i) * 2, 2.0 + 0.1 * i, np.sin(i) * 2), intensity=0.5)
        for i in range(16)
    ]
    r = LightFieldRenderer(gl_clean, fields, scene)
    img = r.render(scene, 160, 120)
    gpu = r.gpu_bytes_per_object()
    r.release()
    assert np.isfinite(img).all() and img.min() >= 0 and img.max() > 0.1
    # identical objects share their fields on the GPU
    assert len({id(fields[o.name]) for o in scene.objects}) == 2
    print(f"64 objects x 16 lights: mean {img.mean():.3f}; GPU bytes per object {gpu['b0']:,}")


def test_fewer_lights_after_more_on_one_renderer(gl_clean, small_fields):
    """A renderer that drew six lights (two visibility targets) and then one draws that one
    light as a fresh renderer does: the targets kept from the larger scene draw nothing, and
    the lighting into the caller's framebuffer and into the renderer's own agree."""
    scene = small_scene()
    many = dataclasses.replace(
        scene,
        lights=[
            Light(f"l{i}", position=(np.cos(i) * 2, 2.0 + 0.1 * i, np.sin(i) * 2), intensity=2.0)
            for i in range(6)
        ],
    )
    one = dataclasses.replace(scene, lights=[many.lights[0]])
    reused = LightFieldRenderer(gl_clean, small_fields, scene)
    fresh = LightFieldRenderer(gl_clean, small_fields, scene)
    try:
        reused.render(many, 160, 120)
        again = reused.render(one, 160, 120)
        expected = fresh.render(one, 160, 120)
        # the same frame drawn into a framebuffer with a depth buffer of its own (copied)
        color = gl_clean.texture((160, 120), 4, dtype="f4")
        depth = gl_clean.depth_renderbuffer((160, 120))
        fbo = gl_clean.framebuffer([color], depth)
        big = gl_clean.texture((320, 240), 4, dtype="f4")
        big_fbo = gl_clean.framebuffer([big])
        try:
            fresh.render_to(one, fbo, 160, 120)
            direct = np.frombuffer(color.read(), np.float32).reshape(120, 160, 4)[::-1, :, :3]
            fresh.render_to(one, big_fbo, 160, 120)  # not the frame's size: drawn, then copied
            copied = np.frombuffer(big.read(), np.float32).reshape(240, 320, 4)[::-1][-120:, :160, :3]
        finally:
            for o in (fbo, big_fbo, color, depth, big):
                o.release()
        # a released target's framebuffer is let go when the next target comes (render() draws
        # into the renderer's own target, which stays)
        own = fresh._fbo.color_attachments[0]
        assert [tex for tex, _ in fresh._direct] == [color, own]
        other = gl_clean.texture((160, 120), 4, dtype="f4")
        other_fbo = gl_clean.framebuffer([other])
        try:
            fresh.render_to(one, other_fbo, 160, 120)
            assert [tex for tex, _ in fresh._direct] == [other, own]
            redrawn = np.frombuffer(other.read(), np.float32).reshape(120, 160, 4)[::-1, :, :3]
        finally:
            other_fbo.release()
            other.release()
        assert np.array_equal(redrawn, expected)
    finally:
        reused.release()
        fresh.release()
    assert np.array_equal(again, expected)
    assert np.array_equal(direct, expected)
    assert np.array_equal(copied, expected)
    assert expected.max() > 0.05


def test_identical_parts_share_the_atlas(ctx, demo_bundle):
    """The demo's limb pairs are the same mesh baked with the same settings: after the bundle is
    read back (separate arrays per object) they still share one place per slab in the atlas,
    and a part whose fields differ does not."""
    scene, bundle = demo_bundle
    r = LightFieldRenderer(ctx, bundle, scene)
    try:
        atlas = r.atlas
        for left in ("arm_upper_l", "forearm_l", "thigh_l", "shin_l"):
            right = left[:-1] + "r"
            assert all(atlas.place(left, k) == atlas.place(right, k) for k in range(6)), left
        assert atlas.place("duck", 0) != atlas.place("bunny", 0)
        places = {
            (p.layer, p.x0, p.y0) for o in scene.objects for k in range(6) if (p := atlas.place(o.name, k))
        }
        print(f"demo: {len(places)} slab places for {len(scene.objects)} objects")
        assert len(places) == 6 * (len(scene.objects) - 4)
    finally:
        r.release()


def test_occlusion_pass_keeps_the_gbuffer_depth(gl_clean, small_fields):
    """The visibility targets share the G-buffer's depth and stencil for the volumes' tests:
    clearing them must leave both as the G-buffer pass wrote them (depth < 1 on covered
    pixels, stencil 0 on the background), else volume fragments run their shader where they
    cannot shadow anything (on the demo 3.0 instead of 1.35 per pixel, same image)."""
    from lightslab.bench.fetch_limit import FetchCounter

    scene = small_scene()
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    counter = FetchCounter(gl_clean, W, H)
    try:
        counts = counter.count(r, scene)
        depth = np.frombuffer(r._gbuf.depth_attachment.read(), dtype=np.float32).reshape(H, W)
        gpos = np.frombuffer(r._gbuf.color_attachments[0].read(), dtype=np.float32).reshape(H, W, 4)
    finally:
        counter.detach(r)
        counter.release()
    covered = depth < 1.0
    assert covered.mean() > 0.2
    assert (gpos[covered, 3] > -0.5).all()
    occlude = counts.counts[..., 1, 3]  # occlusion shader invocations per pixel
    assert occlude[covered].sum() > 0
    assert occlude[~covered].max() == 0  # background: culled by the stencil test
    shade = counts.counts[..., 2, 3]
    assert (shade[covered] >= 1).all() and shade[~covered].max() == 0
    r.release()


def _counted_frame(gl, fields, scene, image: bool = False):
    """One frame through the fetch counters (``bench.fetch_limit.FetchCounter``): its counts
    (H, W, pass, kind; GL order), the G-buffer's object per pixel (-1: background), its
    positions, and with ``image`` the renderer's plain image of the scene."""
    from lightslab.bench.fetch_limit import FetchCounter

    r = LightFieldRenderer(gl, fields, scene)
    counter = FetchCounter(gl, W, H)
    try:
        counts = counter.count(r, scene)
        gpos = np.frombuffer(r._gbuf.color_attachments[0].read(), dtype=np.float32).reshape(H, W, 4)
        depth = np.frombuffer(r._gbuf.depth_attachment.read(), dtype=np.float32).reshape(H, W)
        picture = r.render(scene, W, H) if image else None
    finally:
        counter.detach(r)
        counter.release()
        r.release()
    obj = np.where(depth >= 1.0, -1, np.round(gpos[..., 3])).astype(int)
    return counts.counts.astype(np.int64), obj, gpos, picture


def test_volumes_skip_the_occluders_own_surface(gl_clean, small_fields, monkeypatch):
    """Shadow volumes are built on each occluder's k-DOP, a hair inside: the floor's own top
    (on its bound) is culled by the depth test instead of running the occlusion shader to be
    discarded (but where the field's depth errs by more than the hair, 4.7 % here; the floor's
    sides facing away from the light are in its volume), and the ball's volumes from its k-DOP
    hold fewer fragments than from its box (the fallback of bundles without a hull)."""
    import dataclasses

    scene = small_scene()
    names = [o.name for o in scene.objects]

    def volume_fragments(fields, occluder: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        j = names.index(occluder)
        monkeypatch.setattr(
            LightFieldRenderer,
            "_occluder_mask",
            staticmethod(lambda light, centres, radii: np.arange(len(radii)) == j),
        )
        counts, obj, gpos, _ = _counted_frame(gl_clean, fields, scene)
        return counts[..., 1, 3], obj, gpos  # occlusion-shader invocations

    occlude, obj, gpos = volume_fragments(small_fields, "floor")
    top = (obj == names.index("floor")) & (gpos[..., 1] > -0.002)  # the floor's top is at y = 0
    assert top.sum() > 0.2 * W * H
    print(f"floor's top: {(occlude[top] > 0).mean():.2%} of its pixels in its own volumes")
    assert (occlude[top] > 0).mean() < 0.1
    with_hull = volume_fragments(small_fields, "ball")[0].sum()
    boxed = {n: dataclasses.replace(f, hull=None) for n, f in small_fields.items()}
    with_box = volume_fragments(boxed, "ball")[0].sum()
    print(f"ball's volume fragments: {with_hull} from its k-DOP, {with_box} from its box")
    assert 0 < with_hull < 0.9 * with_box  # 0.82 measured


def test_eye_lookup_first_guess_needs_no_step_on_planes(gl_clean, small_fields):
    """lf_eye.glsl's first depth guess: where the four camera-plane samples see one plane it
    interpolates their depths as inverses (exact for a plane), so the floor, seen along slabs
    whose focal plane crosses it, mostly skips the fixed-point step (81 % of its pixels took
    it with the depths' mean: 8 geometry fetches for a pixel that converges at once, 12 with
    the step); on the curved ball the mean stays (37 % of its pixels; 88 % when a looser
    planarity test let the ball in)."""
    scene = small_scene()
    counts, obj, _, _ = _counted_frame(gl_clean, small_fields, scene)
    geometry, invocations = counts[..., 0, 0], counts[..., 0, 3]
    stepped = {}
    for k, o in enumerate(scene.objects):
        alone = (obj == k) & (invocations == 1)  # one proxy fragment: its count is its lookup's
        stepped[o.name] = float((geometry[alone] > 8).mean())
    print(f"pixels that took the fixed-point step: {stepped}")
    assert stepped["floor"] < 0.6
    assert stepped["ball"] < 0.45


def test_volumes_end_at_the_scene_box(gl_clean, small_fields, monkeypatch):
    """lightfield._far_caps: each shadow volume may end at a face plane of the scene box (the
    objects' world boxes) that has the whole box and the light on its inner side and that every
    ray from the light through the occluder's box runs towards; the plane reached soonest is
    taken, none where no face qualifies (the volume reaches infinity). Volumes that end there
    render the same image as volumes to infinity."""
    import lightslab.viewer.lightfield as lf

    centres = np.array([[0.0, -0.05, 0.0], [0.0, 0.5, 0.0]])  # a floor slab and a box on it
    halves = np.array([[3.0, 0.05, 3.0], [0.2, 0.2, 0.2]])
    lights = np.array([[-1.0, 2.5, 0.5], [0.0, 0.5, 0.0], [5.0, 0.45, 0.0]])  # above, inside, beside
    caps = lf._far_caps(lights, centres, halves)
    lo, hi = (centres - halves).min(0), (centres + halves).max(0)
    corners_box = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    np.testing.assert_allclose(caps[0, 1], [0.0, -1.0, 0.0, -lo[1] + lf.CAP_MARGIN * np.linalg.norm(hi - lo)],
                               rtol=1e-5)  # fmt: skip
    assert not caps[1, 1, :3].any()  # the light inside the occluder: to infinity
    assert caps[2, 1, :3].tolist() == [-1.0, 0.0, 0.0]  # beside the box, level with it: its far side
    for li, light in enumerate(lights):
        for j in range(len(centres)):
            n, d = caps[li, j, :3].astype(np.float64), float(caps[li, j, 3])
            if not n.any():
                continue
            assert (corners_box @ n < d).all() and light @ n < d
            occ = centres[j] + lf._CORNERS * halves[j]
            assert ((occ - light) @ n > 0).all()

    scene = small_scene()
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    try:
        capped = r.render(scene, W, H)
        assert any(any(c[:3]) for c in r._pair_caps), "no drawn pair has a far cap"
        monkeypatch.setattr(
            lf, "_far_caps", lambda lights, c, h: np.zeros((len(lights), len(c), 4), np.float32)
        )
        infinite = r.render(scene, W, H)
    finally:
        r.release()
    differ = int((np.abs(capped - infinite).max(axis=2) > 0).sum())
    print(f"volumes ending at the scene box: {differ} pixels differ from volumes to infinity")
    assert differ <= 2


def test_stencil_codes_cull_each_occluders_own_pixels(gl_clean, small_fields, monkeypatch):
    """lightfield._stencil_codes: the stencil test of occluder j's volumes, (stencil & mask_j)
    != 0, fails on the background and on j's own pixels and passes on every other object's,
    with the lighting classes in the top bits when split, past the codes' count too. In a
    frame no occlusion shader runs on its occluder's own pixels, and the image is the one
    drawn without that culling."""
    import lightslab.viewer.lightfield as lf

    for n_skip, n_lookup in ((12, 2), (25, 23), (0, 64), (64, 0)):
        no_self = np.array([True] * n_skip + [False] * n_lookup)
        for split in (True, False):
            codes, masks = lf._stencil_codes(no_self, split)
            assert (codes > 0).all() and (codes <= 0xFF).all()
            passes = (codes[None, :] & masks[:, None]) != 0  # [j, k]: j's volumes pass on k's pixels
            culled = masks != 0xFF
            assert not (passes.diagonal()[culled]).any()  # own pixels culled where coded
            off = ~np.eye(len(codes), dtype=bool)
            assert passes[off].all()  # every other object's pixels kept
            # the background fails (BG & mask) != (BG & mask); passes above compares with 0
            assert ((lf.STENCIL_BACKGROUND & masks) == 0).all()
            if split:
                cls = codes & lf.STENCIL_CLASS_MASK
                assert (cls[no_self] == lf.STENCIL_SKIP).all() and (cls[~no_self] == lf.STENCIL_LOOKUP).all()
            assert culled.sum() == (min(n_skip, 20) + min(n_lookup, 20) if split else min(len(codes), 70))

    scene = small_scene()

    def frame():
        counts, obj, _, image = _counted_frame(gl_clean, small_fields, scene, image=True)
        return counts[..., 1, 3], obj, image  # occlusion-shader invocations

    ball = [o.name for o in scene.objects].index("ball")
    monkeypatch.setattr(
        LightFieldRenderer, "_occluder_mask", staticmethod(lambda l, c, radii: np.arange(len(radii)) == ball)
    )
    occlude, obj, culled = frame()
    assert (obj == ball).sum() > 1000 and occlude[obj == ball].max() == 0
    assert occlude[obj != ball].sum() > 0
    codes = lf._stencil_codes
    monkeypatch.setattr(
        lf, "_stencil_codes", lambda no_self, split: (codes(no_self, split)[0], np.full(len(no_self), 0xFF))
    )
    occlude_all, _, kept = frame()
    print(
        f"ball's volumes: {occlude_all[obj == ball].sum()} fragments on the ball itself without the culling"
    )
    assert occlude_all[obj == ball].sum() > 0
    assert np.array_equal(culled, kept)
