"""The light-field renderer against the exact renderer (issue: light-field renderer).

Any placement of the baked objects, any lights, any camera, from the same bundle: the baked
pose and three others per scene, at 640x480 with the default bake resolutions. Each pose has
its own bounds on PSNR, mean FLIP and the per-light shadow masks' agreement on the surface
pixels that face the light (lightslab.image.metrics.shadow_agreement), set from the figures
measured on llvmpipe; the same frame without depth correction, or without the shadows of
other objects, must fail them.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import moderngl
import numpy as np
import pytest
from conftest import in_ci
from scenes import assert_as_fresh, ball_on_floor

from lightslab.core.animation import scene_at
from lightslab.core.errors import BundleError, GLLimitError, LightslabError, SceneError
from lightslab.core.geometry import quat_to_matrix
from lightslab.core.scene import Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.image.metrics import compare, shadow_agreement
from lightslab.render import lf_geometry, lf_tables
from lightslab.render.lightfield import MAX_LIGHTS, MAX_OBJECTS, LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.render.truth import TruthRenderer


def FieldOptions(**kw) -> LightFieldOptions:  # noqa: N802 (reads as the options it makes)
    """Options of the fields alone: these tests measure the fields, so no object is drawn as its
    mesh (render/lf_meshes.py; the fallback for close-ups has tests/render/test_closeups.py)."""
    return LightFieldOptions(**{"mesh_closeups": False, **kw})


def FieldRenderer(ctx, fields, scene=None, options=None) -> LightFieldRenderer:  # noqa: N802
    """A light-field renderer drawing every object from its fields (``FieldOptions``)."""
    return LightFieldRenderer(ctx, fields, scene, options=options or FieldOptions())


W, H = 640, 480
GOLDEN = Path(__file__).resolve().parents[1] / "golden"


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
        from lightslab.core.geometry import matrix_to_quat

        ob.rotation = tuple(float(x) for x in matrix_to_quat(q))
    relit = scene.copy()
    relit.lights[0].position = (-2.5, 2.0, 2.0)
    relit.lights[0].color = (0.6, 0.8, 1.0)
    relit.lights.append(Light("warm", position=(2.5, 1.5, -1.0), color=(1.0, 0.7, 0.4), intensity=8.0))
    camera = scene.copy()
    camera.camera = _orbit(camera.camera, -50.0, 0.8)
    return {"baked": baked, "moved": moved, "relit": relit, "camera": camera}


def _measure(truth_buffers, lf_buffers, scene) -> tuple[float, float, float, int]:
    """(PSNR, mean FLIP, shadow agreement, pixels it was taken over) of a light-field frame."""
    m = compare(truth_buffers["color"], lf_buffers["color"])
    lights = [lt.position for lt in scene.lights]
    agree, n = shadow_agreement(truth_buffers, lf_buffers["shadow"], lf_buffers["object"], lights)
    return m["psnr"], m["flip"], agree, n


def _failures(bounds: tuple[float, float, float], psnr: float, flip: float, agree: float) -> list[str]:
    min_psnr, max_flip, min_agree = bounds
    out = []
    if psnr < min_psnr:
        out.append(f"PSNR {psnr:.2f} dB < {min_psnr}")
    if flip > max_flip:
        out.append(f"FLIP {flip:.4f} > {max_flip}")
    if agree < min_agree:
        out.append(f"shadow agreement {agree:.4f} < {min_agree}")
    return out


BROKEN = {
    "no depth correction": (FieldOptions(depth_correction=False), "FLIP"),
    "no shadows from other objects": (FieldOptions(shadows=1), "shadow agreement"),
}
"""Negative controls: paths that must fail the baked pose's bounds, and the figure that fails."""


def _check(ctx, scene_bundle, poses, name, bounds):
    """Every pose of ``poses(scene)`` within its ``bounds`` (pose -> (PSNR at least, FLIP at
    most, shadow agreement at least)); the first pose drawn by each path of BROKEN fails them."""
    scene, bundle = scene_bundle
    r = FieldRenderer(ctx, bundle, scene)
    truth = TruthRenderer()
    failed, first, broken = [], None, {}
    try:
        for pose, s in poses(scene).items():
            tb = truth.render_buffers(s, W, H)
            first = first or (pose, s, tb)
            p, f, a, n = _measure(tb, r.render_buffers(s, W, H), s)
            print(
                f"{name} {pose:7s}: PSNR {p:.2f} dB, FLIP {f:.4f}, shadow agreement {100 * a:.2f}% of {n} px"
            )
            failed += [f"{name} {pose}: {msg}" for msg in _failures(bounds[pose], p, f, a)]
        pose, s, tb = first
        for label, (options, _) in BROKEN.items():
            r.options = options
            broken[label] = _measure(tb, r.render_buffers(s, W, H), s)
    finally:
        r.release()
    for label, (p, f, a, _) in broken.items():
        why = _failures(bounds[pose], p, f, a)
        print(f"{name} {pose} with {label}: PSNR {p:.2f} dB, FLIP {f:.4f}, shadow agreement "
              f"{100 * a:.2f}%: fails {why}")  # fmt: skip
        figure = BROKEN[label][1]
        assert any(msg.startswith(figure) for msg in why), (
            f"{name} {pose} with {label} passes the {figure} bound"
        )
    assert ctx.error == "GL_NO_ERROR"
    assert not failed, "; ".join(failed)


def test_demo_scene_against_exact(ctx, demo_bundle):
    _check(ctx, demo_bundle, demo_poses, "demo", DEMO_BOUNDS)


def test_assets_scene_against_exact(ctx, assets_bundle):
    _check(ctx, assets_bundle, assets_poses, "assets", ASSETS_BOUNDS)


# pose -> (PSNR at least [dB], mean FLIP at most, shadow agreement at least), from figures
# measured on llvmpipe (Mesa 22.3): PSNR 1.5 dB below, FLIP 1.25x, disagreement 1.5x.
DEMO_BOUNDS = {
    "baked": (36.3, 0.0069, 0.9917),  # measured 37.88 dB, 0.0055, 99.45 %
    "walk": (35.6, 0.0083, 0.9917),  # measured 37.18 dB, 0.0066, 99.45 %
    "relit": (36.4, 0.0079, 0.9905),  # measured 37.98 dB, 0.0063, 99.37 %
    "moved": (36.1, 0.0073, 0.9947),  # measured 37.69 dB, 0.0058, 99.65 %
}
ASSETS_BOUNDS = {
    "baked": (30.2, 0.0203, 0.9910),  # measured 31.78 dB, 0.0162, 99.40 %
    "moved": (29.6, 0.0215, 0.9898),  # measured 31.19 dB, 0.0172, 99.32 %
    "relit": (28.1, 0.0259, 0.9877),  # measured 29.62 dB, 0.0207, 99.18 %
    "camera": (28.3, 0.0256, 0.9901),  # measured 29.82 dB, 0.0205, 99.34 %
}


# --------------------------------------------------------------------------- small scenes


def small_scene() -> Scene:
    return ball_on_floor(spot=True)


@pytest.fixture(scope="module")
def small_fields(ctx):
    from lightslab.bake.baker import bake_object
    from lightslab.core.mesh import load_object_mesh

    return {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=8, st=48, supersample=2)
        for o in small_scene().objects
    }


# --------------------------------------------------------------------------- debug goldens

WRITE_GOLDENS = "LIGHTSLAB_WRITE_GOLDENS"
GOLDEN_COMMAND = f"{WRITE_GOLDENS}=1 .venv/bin/python -m pytest tests/render/test_lightfield.py -k golden"
GOLDEN_TOLERANCE = 0.005
"""Share of pixels whose 8-bit value may differ from the golden by more than 2."""
GOLDEN_MODES = ["ambient", "diffuse", "shadow", "depth", "slab", "normal"]


def _quat(axis, deg: float) -> tuple[float, float, float, float]:
    a = np.radians(deg) / 2
    ax = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return (*(float(c) for c in ax * np.sin(a)), float(np.cos(a)))


def golden_scene(assets_dir: Path) -> Scene:
    """The debug goldens' view: the small scene's floor and ball, three more copies of the ball
    and the Duck (textured), close up through a wide lens. The eye rays' slab changes across
    the floor (-x at the left, -y near, -z far) and inside the Duck and two of the balls, each
    turned about y to put its seam between the -x and -z slabs through it; the centre ball,
    turned half way round, is seen through its +z slab, the one on the right, turned a quarter
    round, through its +x slab."""
    scene = small_scene()
    ball = scene.objects[0]
    scene.objects[0] = dataclasses.replace(ball, rotation=_quat((0, 1, 0), 180.0))
    scene.objects += [
        dataclasses.replace(ball, name="ball_l", translation=(-1.0, 0.3, -0.4), scale=0.6, rotation=_quat((0, 1, 0), -20.0)),
        dataclasses.replace(ball, name="ball_r", translation=(0.9, 0.35, 0.4), scale=0.7, rotation=_quat((0, 1, 0), 90.0)),
        dataclasses.replace(ball, name="ball_b", translation=(0.8, 0.25, -0.9), scale=0.5, rotation=_quat((0, 1, 0), -54.0)),
        ObjectDesc("duck", mesh=assets_dir / "Duck.glb", albedo=(1.0, 1.0, 1.0), translation=(-0.6, 0.0, 0.7),
                   rotation=_quat((0, 1, 0), -17.0), scale=0.5),
    ]  # fmt: skip
    scene.camera = Camera(position=(0.3, 1.3, 2.4), target=(0.0, 0.2, -0.3), fov_y_deg=75.0)
    return scene


@pytest.fixture(scope="module")
def golden_fields(ctx, small_fields, assets_dir):
    """(scene, fields) of the goldens: the balls share the small scene's ball, the Duck is baked
    small (uv 8, st 32)."""
    from lightslab.bake.baker import bake_object
    from lightslab.core.mesh import load_object_mesh

    scene = golden_scene(assets_dir)
    fields = {o.name: small_fields["ball"] for o in scene.objects if o.name.startswith("ball")}
    fields["floor"] = small_fields["floor"]
    duck = scene.object("duck")
    fields["duck"] = bake_object(ctx, duck, load_object_mesh(duck), uv=8, st=32, supersample=1)
    return scene, fields


def _debug_image(gl, scene_fields, mode: str, shaders=None) -> np.ndarray:
    """The 8-bit debug output ``mode`` of the goldens' scene at 160 x 120 (``shaders``: a
    ShaderCache to render with instead of the renderer's own)."""
    from lightslab.image.imageio import to_png8

    scene, fields = scene_fields
    r = FieldRenderer(gl, fields, scene, options=FieldOptions(debug=mode))
    try:
        if shaders is not None:
            r.shaders.release()
            r.shaders = shaders
        return to_png8(np.clip(r.render(scene, 160, 120), 0, 1))
    finally:
        r.release()


def _golden(mode: str) -> np.ndarray:
    """The reviewed image of debug output ``mode``; a missing one fails the test."""
    from lightslab.image.imageio import read_png8

    path = GOLDEN / f"lf_debug_{mode}.png"
    if not path.exists():
        pytest.fail(
            f"golden image {path} is missing: write it on purpose with `{GOLDEN_COMMAND}` "
            "and look at it before committing it",
            pytrace=False,
        )
    return read_png8(path)


def _mismatch(got: np.ndarray, want: np.ndarray) -> float:
    """Share of pixels whose 8-bit value differs by more than 2 in a channel."""
    assert got.shape == want.shape, f"image {got.shape} against golden {want.shape}"
    return float(np.mean(np.abs(got.astype(int) - want.astype(int)).max(axis=-1) > 2))


@pytest.mark.parametrize("mode", GOLDEN_MODES)
def test_debug_output_golden(gl_clean, golden_fields, mode, diff_on_failure):
    """Debug outputs look as they did when reviewed (tests/golden/lf_debug_<mode>.png; written
    only on purpose, with the command in GOLDEN_COMMAND). Compared on 8-bit values: at most
    GOLDEN_TOLERANCE of the pixels off by more than 2."""
    got = _debug_image(gl_clean, golden_fields, mode)
    if os.environ.get(WRITE_GOLDENS, "") not in ("", "0"):
        if in_ci():
            pytest.fail(f"{WRITE_GOLDENS} is set under CI: goldens are written by hand, never by CI")
        path = GOLDEN / f"lf_debug_{mode}.png"
        _write_png(path, got)
        pytest.skip(f"wrote {path} ({WRITE_GOLDENS} set): look at it before committing it")
    want = _golden(mode)
    bad = _mismatch(got, want)
    print(f"debug {mode}: {100 * bad:.3f}% of pixels differ by > 2")
    if bad > GOLDEN_TOLERANCE:
        diff_on_failure(f"lf_debug_{mode}", got, want)
    assert bad <= GOLDEN_TOLERANCE


def test_slab_golden_sees_a_shifted_seam(gl_clean, golden_fields, tmp_path):
    """The slab golden catches eye rays that take the wrong slab near a seam: with slab_of
    preferring the x axis up to a slope of 1.2 (the seams around the x slabs shifted by about
    5 degrees) far more pixels than the tolerance differ from it."""
    from lightslab.gl.shaders import ShaderCache, ShaderSource, default_source

    text = default_source().read("slab.glsl")
    shifted = text.replace("m.x >= m.y && m.x >= m.z", "1.2 * m.x >= m.y && 1.2 * m.x >= m.z")
    assert shifted != text, "slab.glsl's slab_of changed: update the shifted seam here"
    (tmp_path / "slab.glsl").write_text(shifted)
    cache = ShaderCache(gl_clean, ShaderSource(tmp_path, *default_source().roots))
    got = _debug_image(gl_clean, golden_fields, "slab", shaders=cache)
    bad = _mismatch(got, _golden("slab"))
    print(f"slab output with a shifted seam: {100 * bad:.2f}% of pixels differ from the golden by > 2")
    assert bad > 4 * GOLDEN_TOLERANCE


def _write_png(path: Path, img8: np.ndarray) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img8).save(path)


def test_debug_outputs_differ(gl_clean, small_fields):
    """Each debug output shows something of its own (not the shaded image, not black)."""
    scene = small_scene()
    r = FieldRenderer(gl_clean, small_fields, scene)
    shaded = r.render(scene, 96, 72)
    outs = {}
    for mode in ["ambient", "diffuse", "shadow", "depth", "slab", "normal"]:
        r.options = FieldOptions(debug=mode)
        outs[mode] = r.render(scene, 96, 72)
    r.release()
    for mode, img in outs.items():
        assert img.max() > 0.05, mode
        assert np.abs(img - shaded).mean() > 1e-3, mode
    # the shadow mask of the key light: the ball's shadow on the floor is dark, the lit floor white
    mask = outs["shadow"][..., 0]
    assert 0.02 < np.mean(mask[outs["depth"][..., 0] > 0] < 0.5) < 0.5


OPTION_BOUNDS = {
    # (depth_correction, normal_field, soft_shadows) -> (PSNR at least [dB], FLIP at most), from
    # the figures measured on llvmpipe (Mesa 22.3): PSNR 1.5 dB below, FLIP 1.25x
    (False, False, False): (17.9, 0.119),  # measured 19.40 dB, 0.0950
    (False, False, True): (17.8, 0.120),  # measured 19.39 dB, 0.0954
    (False, True, False): (19.9, 0.087),  # measured 21.45 dB, 0.0695
    (False, True, True): (19.9, 0.088),  # measured 21.43 dB, 0.0704
    (True, False, False): (16.9, 0.122),  # measured 18.49 dB, 0.0969
    (True, False, True): (16.9, 0.122),  # measured 18.48 dB, 0.0976
    (True, True, False): (26.9, 0.0223),  # measured 28.48 dB, 0.0178
    (True, True, True): (26.8, 0.0242),  # measured 28.36 dB, 0.0193
}
"""Plain quadrilinear lookups ghost the floor's thin front face, and the paper's diffuse field
along the light ray (cos theta interpolated across camera-plane samples ~16 degrees apart)
errs most near the terminator: the sets without both depth correction and the normal field
are far from exact, and each fails the defaults' FLIP bound."""


def test_options_all_render(gl_clean, small_fields):
    """Every combination of the options renders within its own bounds against the exact image;
    the combinations without depth correction or without the normal field fail the bound of the
    defaults (both, with soft shadows)."""
    scene = small_scene()
    ref = TruthRenderer().render(scene, 160, 120)
    r = FieldRenderer(gl_clean, small_fields, scene)
    figures = {}
    try:
        for key in OPTION_BOUNDS:
            dc, nf, soft = key
            r.options = FieldOptions(depth_correction=dc, normal_field=nf, soft_shadows=soft)
            m = compare(ref, r.render(scene, 160, 120))
            figures[key] = (m["psnr"], m["flip"])
            print(
                f"depth_correction={dc} normal_field={nf} soft={soft}: PSNR {m['psnr']:.2f} FLIP {m['flip']:.4f}"
            )
    finally:
        r.release()
    for key, (p, f) in figures.items():
        min_psnr, max_flip = OPTION_BOUNDS[key]
        assert p >= min_psnr and f <= max_flip, (
            f"{key}: PSNR {p:.2f} dB, FLIP {f:.4f} against {OPTION_BOUNDS[key]}"
        )
    default_flip = OPTION_BOUNDS[(True, True, True)][1]
    for key, (_, f) in figures.items():
        if not (key[0] and key[1]):
            assert f > default_flip, f"{key} passes the defaults' FLIP bound: FLIP {f:.4f}"


def test_camera_inside_a_box(gl_clean, small_fields):
    """The camera inside the floor's (padded) box above the floor still sees the ball and floor."""
    scene = small_scene()
    scene.camera = Camera(position=(1.0, 0.07, 1.2), target=(0.0, 0.4, 0.0), near=0.01)
    ref = TruthRenderer().render(scene, 160, 120)
    r = FieldRenderer(gl_clean, small_fields, scene)
    img = r.render(scene, 160, 120)
    r.release()
    m = compare(ref, img)
    print(f"camera inside the floor's box: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}")
    assert m["psnr"] >= 21.0 and m["flip"] <= 0.070  # measured 22.57 dB, 0.0560 on llvmpipe


def test_a_scene_of_no_objects_shows_its_background(gl_clean, small_fields):
    """A scene whose objects are all gone (a script's, a viewer user's) is its background:
    every pixel the background colour, no object in the buffers, no GL error; with its objects
    back, the next frame is a fresh renderer's."""
    scene = small_scene()
    r = LightFieldRenderer(gl_clean, small_fields, scene)
    try:
        r.options = LightFieldOptions(field_maps="on")  # (counts the default frame leaves 0)
        r.render(scene, 40, 30)
        r.render(scene, 40, 30)
        assert r.last_stats["field_maps_kept"] == 1
        r.options = LightFieldOptions()
        empty = scene.copy()
        empty.objects = []
        empty.background = (0.1, 0.2, 0.3)
        out = r.render_buffers(empty, 48, 36)
        assert np.allclose(out["color"], np.float32(empty.background)) and (out["object"] == -1).all()
        counts = {k: v for k, v in r.last_stats.items() if not k.endswith("_ms")}
        assert counts and not any(counts.values()), counts  # (every count of drawn things, none stale)
        assert {"mesh_objects", "shadow_volumes", "near_volumes", "field_map_lights"} <= counts.keys()
        assert gl_clean.error == "GL_NO_ERROR"
        assert_as_fresh(gl_clean, small_fields, scene, r.render(scene, 48, 36), (48, 36))
    finally:
        r.release()


@pytest.mark.parametrize(
    "camera, said",
    [
        ({"target": (0.0, 1.2, 4.0)}, "camera.target: expected a target different from position"),
        (
            {"position": (0.0, 3.0, 0.0), "target": (0.0, 0.0, 0.0)},
            "camera.up: expected an up vector not parallel",
        ),
        ({"fov_y_deg": 0.0}, r"camera.fov_y_deg: expected degrees in \(0, 180\), got 0.0"),
        ({"near": 0.0}, "camera.near: expected a distance > 0"),
        ({"far": 0.01}, r"camera.far: expected far > near \(0.05\)"),
        ({"position": (float("nan"), 1.2, 4.0)}, r"camera.position: expected 3 finite numbers, got \[nan"),
        ({"up": (0.0, float("inf"), 0.0)}, "camera.up: expected 3 finite numbers"),
    ],
)
def test_a_camera_no_renderer_can_draw_from_is_refused(gl_clean, small_fields, camera, said):
    """A camera set in code (the loader refuses a file's) that no image can be drawn from is
    refused by each renderer with its key and what it takes, not drawn black or raised from
    NumPy; the same renderer then draws a good camera's frame as a fresh one does."""
    scene = small_scene()
    scene.camera = Camera(position=(0.0, 1.2, 4.0), target=(0.0, 0.8, 0.0))
    bad = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, **camera))
    lf, raster = LightFieldRenderer(gl_clean, small_fields, scene), RasterRenderer(gl_clean)
    try:
        for r in (lf, raster, TruthRenderer()):
            with pytest.raises(SceneError, match="the scene: " + said):
                r.render(bad, 24, 18)
        assert_as_fresh(gl_clean, small_fields, scene, lf.render(scene, 24, 18), (24, 18))
    finally:
        lf.release()
        raster.release()


NAN = float("nan")
BAD_VALUES = [
    (
        lambda s: setattr(s.lights[0], "position", (NAN, 3.0, 2.0)),
        r"lights\[0\] \('key'\).position: expected 3 finite",
    ),
    (
        lambda s: setattr(s.lights[0], "intensity", -1.0),
        r"lights\[0\] \('key'\).intensity: expected a finite number >= 0",
    ),
    (
        lambda s: setattr(s.lights[0], "color", (1.0, NAN, 1.0)),
        r"lights\[0\] \('key'\).color: expected a linear RGB",
    ),
    (
        lambda s: setattr(s.lights[0], "type", "area"),
        r"lights\[0\] \('key'\).type: expected \"point\" or \"spot\"",
    ),
    (
        lambda s: setattr(s.ambient, "intensity", NAN),
        "ambient.intensity: expected a finite number >= 0, got nan",
    ),
    (lambda s: setattr(s, "background", (0.1, -1.0, 0.1)), "background: expected a linear RGB colour"),
    (
        lambda s: setattr(s.objects[1], "albedo", (NAN, 0.5, 0.5)),
        r"objects\[1\] \('floor'\).albedo: expected a linear RGB",
    ),
]


@pytest.mark.parametrize("edit, said", BAD_VALUES)
def test_a_light_or_colour_no_renderer_can_draw_is_refused(gl_clean, small_fields, edit, said):
    """A light, ambient light, background or albedo set in code (the loader refuses a
    file's) that is not a number a renderer can draw with is refused by each renderer, by
    key, not drawn as NaN; the light-field renderer, edited back, draws a fresh one's frame."""
    scene = small_scene()
    r, raster = LightFieldRenderer(gl_clean, small_fields, scene), RasterRenderer(gl_clean)
    try:
        good = r.render(scene, 24, 18)
        bad = scene.copy()
        edit(bad)
        for renderer in (r, raster, TruthRenderer()):
            with pytest.raises(SceneError, match="the scene: " + said):
                renderer.render(bad, 24, 18)
        assert np.array_equal(r.render(scene, 24, 18), good)
    finally:
        r.release()
        raster.release()


def test_refusals(gl_clean, small_fields, monkeypatch):
    scene = small_scene()
    with pytest.raises(BundleError, match="ghost"):
        s = scene.copy()
        s.objects.append(ObjectDesc("ghost", primitive=Primitive("sphere", {"radius": 1.0})))
        FieldRenderer(gl_clean, small_fields, s)
    r = FieldRenderer(gl_clean, small_fields, scene)
    n_lights, n_objects = r.max_lights(), r.tables.capacity.objects
    assert (n_lights, n_objects) == (MAX_LIGHTS, MAX_OBJECTS)  # llvmpipe: 64 KiB blocks, 32 units
    s = scene.copy()
    s.lights = [Light(f"l{i}", position=(0.0, 3.0, float(i))) for i in range(n_lights + 1)]
    with pytest.raises(LightslabError, match=f"at most {n_lights} lights.*the scene has {n_lights + 1}"):
        r.render(s, 32, 32)
    s = scene.copy()
    s.objects = [
        dataclasses.replace(scene.objects[0], translation=(i * 0.01, 0.5, 0.0)) for i in range(n_objects + 1)
    ]
    with pytest.raises(LightslabError, match=f"at most {n_objects} objects.*the scene has {n_objects + 1}"):
        r.render(s, 32, 32)
    # placements that are not numbers, or a scale that is not > 0: the object named, whether
    # every object is placed or one edited since the last frame
    edited = scene.copy()
    edited.objects = [
        dataclasses.replace(scene.objects[0], translation=(i * 0.3, 0.5, 0.0)) for i in range(8)
    ]
    r.render(edited, 32, 32)
    fresh = FieldRenderer(gl_clean, small_fields, edited)
    try:
        for field, value in (
            ("scale", 0.0),
            ("translation", (0.0, float("nan"), 0.0)),
            ("rotation", (0.0, 1.0)),
            ("rotation", (0.0, 0.0, 0.0, 0.0)),
        ):
            o = edited.objects[5]
            kept = getattr(o, field)
            setattr(o, field, value)
            for renderer in (r, fresh):  # (r: the one object edited since its last frame)
                with pytest.raises(LightslabError, match=rf"objects\[5\] \('{o.name}'\)\.{field}: expected"):
                    renderer.render(edited, 32, 32)
            setattr(o, field, kept)
        assert np.array_equal(r.render(edited, 32, 32), fresh.render(edited, 32, 32))
    finally:
        fresh.release()
    for bad in (0, -1.0, float("nan"), float("inf"), "64", True):  # a cap on the maps' memory
        r.options.field_map_mib = bad
        with pytest.raises(LightslabError, match=f"field_map_mib must be a number of MiB > 0.*got {bad!r}"):
            r.render(edited, 32, 32)
    r.options.field_map_mib = None
    r.options.debug = "shadow"  # the shadow mask of a light the scene does not have
    for bad in (len(edited.lights), -1):
        r.options.debug_light = bad
        with pytest.raises(
            LightslabError, match=rf"debug_light {bad}: no such light \(the scene has {len(edited.lights)}"
        ):
            r.render(edited, 32, 32)
    r.options.debug_light = len(edited.lights) - 1
    assert np.isfinite(r.render(edited, 32, 32)).all()
    r.options.debug, r.options.debug_light = None, 0
    r.release()
    # a device at GL's smallest uniform blocks (16 KiB): 256 objects, the limit named
    monkeypatch.setattr(lf_tables, "capacity", lambda ctx: lf_tables.capacity_for(16384))
    r = FieldRenderer(gl_clean, small_fields, scene)
    try:
        s.objects = s.objects[:257]
        with pytest.raises(LightslabError, match="at most 256 objects.*GL_MAX_UNIFORM_BLOCK_SIZE 16384"):
            r.render(s, 32, 32)
        s.objects = s.objects[:256]
        assert np.isfinite(r.render(s, 32, 32)).all()
    finally:
        r.release()
    monkeypatch.undo()
    # a device whose textures are too small for the fields: refused with the limit named
    import lightslab.render.field_atlas as fa
    from lightslab.gl.context import gl_limits

    small = dataclasses.replace(gl_limits(gl_clean), max_texture_size=256)
    monkeypatch.setattr(fa, "gl_limits", lambda ctx: small)
    with pytest.raises(GLLimitError, match="GL_MAX_TEXTURE_SIZE"):
        FieldRenderer(gl_clean, small_fields, scene)
    few = dataclasses.replace(gl_limits(gl_clean), max_array_layers=1, max_texture_size=512)
    monkeypatch.setattr(fa, "gl_limits", lambda ctx: few)
    with pytest.raises(GLLimitError, match="GL_MAX_ARRAY_TEXTURE_LAYERS"):
        FieldRenderer(gl_clean, small_fields, scene)
    monkeypatch.undo()
    # a driver that refuses the fields' textures (GL_OUT_OF_MEMORY, which moderngl does not
    # report), or has an error of an earlier call: refused with the atlas and its MiB named
    for error, kind, match in (
        ("GL_OUT_OF_MEMORY", GLLimitError, r"the fields' atlas .*MiB \(GL_OUT_OF_MEMORY\); bake smaller"),
        ("GL_INVALID_OPERATION", LightslabError, r"the fields' atlas .*MiB\): GL error GL_INVALID_OPERATION"),
    ):
        monkeypatch.setattr(moderngl.Context, "error", property(lambda ctx, e=error: e))
        with pytest.raises(kind, match=match):
            FieldRenderer(gl_clean, small_fields, scene)
        monkeypatch.undo()


def test_atlas_layers_are_sized_to_the_fields():
    """The atlas packs slab squares into the layer size that wastes least, without overlap."""
    from lightslab.core.packing import pack_layers, shelf_pack

    # the demo with the duck at 16 x 128 and the bunny at 16 x 96 (slab atlases, then unions)
    sides = [2048] * 6 + [1536] * 6 + [1024] * 6 + [768] * 12 + [512] * 6 + [128] * 6 + [96] * 6
    sides += [64] * 6 + [48] * 12 + [32] * 6
    size, places, layers, height = pack_layers(sides, 16384, 2048)
    raw = sum(s * s for s in sides)
    fixed = shelf_pack([(s, s) for s in sides], 2048)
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
    size, _, layers, _ = pack_layers(sides, 2048, 4)
    assert size == 2048 and layers > 4


def test_which_pairs_may_need_the_reverse_lookup():
    """lf_geometry.near_light: True unless the light is provably far outside the box."""
    from lightslab.render.lf_geometry import near_light

    def near(light, half=(0.5, 0.5, 0.5), inverse=None):
        inverse = np.eye(4) if inverse is None else inverse
        return bool(near_light(light, [inverse], [np.zeros(3)], [np.asarray(half, float)], [64], 1.0)[0])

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
    """lf_geometry.no_self_shadow: planes, and closed convex primitives seen from outside."""
    from lightslab.render.lf_geometry import no_self_shadow

    objs = [
        ObjectDesc("s", primitive=Primitive("sphere", {"radius": 0.5})),
        ObjectDesc("p", primitive=Primitive("plane", {"size": 2.0})),
        ObjectDesc("t", primitive=Primitive("torus", {"major_radius": 0.5, "minor_radius": 0.1})),
        ObjectDesc("m", mesh=Path("bunny.ply")),
    ]
    box = ([np.eye(4)] * 4, [np.zeros(3)] * 4, [np.full(3, 0.51)] * 4)
    assert no_self_shadow(objs, (0.0, 0.0, 3.0), *box).tolist() == [True, True, False, False]
    assert no_self_shadow(objs, (0.0, 0.1, 0.2), *box).tolist() == [False, True, False, False]


def test_lighting_without_the_self_shadow_lookup_where_none_can_fall(gl_clean, small_fields, monkeypatch):
    """The ball and the floor are convex: their pixels are lit by the draw without the
    self-shadow lookup. Against the exact image that is no worse than looking it up."""

    scene = small_scene()
    truth = TruthRenderer().render_buffers(scene, 160, 120)
    r = FieldRenderer(gl_clean, small_fields, scene)
    split = r.render_buffers(scene, 160, 120)
    assert r.no_self.all()
    monkeypatch.setattr(lf_geometry, "no_self_shadow", lambda objects, *a: np.zeros(len(objects), dtype=bool))
    full = r.render_buffers(scene, 160, 120)
    monkeypatch.setattr(
        lf_geometry, "no_self_shadow", lambda objects, *a: np.arange(len(objects)) == 0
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
    """16 lights and 64 objects (the floor and 63 copies of the ball) render close to the exact
    image; the copies share one place per slab in the atlas, and each object's GPU bytes are its
    own fields' texels: per slab the (uv st)^2 image and the st^2 union, in two RGBA16 textures."""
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
    r = FieldRenderer(gl_clean, fields, scene)
    try:
        img = r.render(scene, 160, 120)
        gpu = r.gpu_bytes_per_object()
        places = {
            (p.layer, p.x0, p.y0) for o in scene.objects for k in range(6) if (p := r.atlas.place(o.name, k))
        }
        atlas_bytes = r.atlas.gpu_bytes
    finally:
        r.release()
    m = compare(TruthRenderer().render(scene, 160, 120), img)

    def texel_bytes(f) -> int:
        return len(f.slabs) * ((f.uv * f.st) ** 2 + f.st**2) * 2 * 4 * 2

    want = {name: texel_bytes(f) for name, f in fields.items()}
    unique = texel_bytes(small_fields["ball"]) + texel_bytes(small_fields["floor"])
    print(f"64 objects x 16 lights: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}; GPU bytes per ball "
          f"{gpu['b0']:,}, atlas {atlas_bytes:,} for {unique:,} bytes of distinct fields")  # fmt: skip
    assert m["psnr"] >= 30.0 and m["flip"] <= 0.031  # measured 31.46 dB, 0.0246 on llvmpipe
    assert gpu == want
    assert len(places) == 2 * 6  # the ball's six slabs and the floor's, once each
    assert unique <= atlas_bytes <= 1.15 * unique  # measured 1.026x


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
    reused = FieldRenderer(gl_clean, small_fields, scene)
    fresh = FieldRenderer(gl_clean, small_fields, scene)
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
        assert [tex for tex, _ in fresh.shading.direct] == [color, own]
        other = gl_clean.texture((160, 120), 4, dtype="f4")
        other_fbo = gl_clean.framebuffer([other])
        try:
            fresh.render_to(one, other_fbo, 160, 120)
            assert [tex for tex, _ in fresh.shading.direct] == [other, own]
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
    r = FieldRenderer(ctx, bundle, scene)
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
    r = FieldRenderer(gl_clean, small_fields, scene)
    counter = FetchCounter(gl_clean, W, H)
    try:
        counts = counter.count(r, scene)
        depth = np.frombuffer(r.gbuffer.framebuffer.depth_attachment.read(), dtype=np.float32).reshape(H, W)
        gpos = np.frombuffer(r.gbuffer.framebuffer.color_attachments[0].read(), dtype=np.float32).reshape(
            H, W, 4
        )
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

    r = FieldRenderer(gl, fields, scene)
    counter = FetchCounter(gl, W, H)
    try:
        counts = counter.count(r, scene)
        gpos = np.frombuffer(r.gbuffer.framebuffer.color_attachments[0].read(), dtype=np.float32).reshape(
            H, W, 4
        )
        depth = np.frombuffer(r.gbuffer.framebuffer.depth_attachment.read(), dtype=np.float32).reshape(H, W)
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
            lf_geometry,
            "occluder_mask",
            lambda light, centres, radii: np.arange(len(radii)) == j,
        )
        counts, obj, gpos, _ = _counted_frame(gl_clean, fields, scene)
        return counts[..., 1, 3], obj, gpos  # occlusion-shader invocations

    occlude, obj, gpos = volume_fragments(small_fields, "floor")
    top = (obj == names.index("floor")) & (gpos[..., 1] > -0.002)  # the floor's top is at y = 0
    assert top.sum() > 0.2 * W * H
    print(f"floor's top: {(occlude[top] > 0).mean():.2%} of its pixels in its own volumes")
    assert (occlude[top] > 0).mean() < 0.1
    # (on other objects' pixels: on its own the shader discards them by the object index)
    others = obj != names.index("ball")
    with_hull = volume_fragments(small_fields, "ball")[0][others].sum()
    boxed = {n: dataclasses.replace(f, hull=None) for n, f in small_fields.items()}
    with_box = volume_fragments(boxed, "ball")[0][others].sum()
    print(f"ball's volume fragments on other objects: {with_hull} from its k-DOP, {with_box} from its box")
    assert 0 < with_hull < 0.8 * with_box  # measured 0.63 on llvmpipe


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
    """lf_geometry.far_caps: each shadow volume may end at a face plane of the scene box (the
    objects' world boxes) that has the whole box and the light on its inner side and that every
    ray from the light through the occluder's box runs towards; the plane reached soonest is
    taken, none where no face qualifies (the volume reaches infinity). Volumes that end there
    render the same image as volumes to infinity."""

    centres = np.array([[0.0, -0.05, 0.0], [0.0, 0.5, 0.0]])  # a floor slab and a box on it
    halves = np.array([[3.0, 0.05, 3.0], [0.2, 0.2, 0.2]])
    lights = np.array([[-1.0, 2.5, 0.5], [0.0, 0.5, 0.0], [5.0, 0.45, 0.0]])  # above, inside, beside
    caps = lf_geometry.far_caps(lights, centres, halves)
    lo, hi = (centres - halves).min(0), (centres + halves).max(0)
    corners_box = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    np.testing.assert_allclose(caps[0, 1], [0.0, -1.0, 0.0, -lo[1] + lf_geometry.CAP_MARGIN * np.linalg.norm(hi - lo)],
                               rtol=1e-5)  # fmt: skip
    assert not caps[1, 1, :3].any()  # the light inside the occluder: to infinity
    li, oj = np.array([2, 0, 1]), np.array([1, 1, 0])  # some pairs alone
    np.testing.assert_array_equal(lf_geometry.far_caps(lights, centres, halves, (li, oj)), caps[li, oj])
    assert caps[2, 1, :3].tolist() == [-1.0, 0.0, 0.0]  # beside the box, level with it: its far side
    for li, light in enumerate(lights):
        for j in range(len(centres)):
            n, d = caps[li, j, :3].astype(np.float64), float(caps[li, j, 3])
            if not n.any():
                continue
            assert (corners_box @ n < d).all() and light @ n < d
            occ = centres[j] + lf_geometry.CORNERS * halves[j]
            assert ((occ - light) @ n > 0).all()

    scene = small_scene()
    r = FieldRenderer(gl_clean, small_fields, scene)
    try:
        capped = r.render(scene, W, H)
        assert any(any(c[:3]) for c in r.occlusion.pair_caps), "no drawn pair has a far cap"
        monkeypatch.setattr(
            lf_geometry,
            "far_caps",
            lambda lights, c, h, pairs: np.zeros((len(pairs[0]), 4), np.float32),
        )
        infinite = r.render(scene, W, H)
    finally:
        r.release()
    differ = int((np.abs(capped - infinite).max(axis=2) > 0).sum())
    print(f"volumes ending at the scene box: {differ} pixels differ from volumes to infinity")
    assert differ <= 2


def test_kept_pairs_follow_moved_objects_and_lights(gl_clean, small_fields):
    """Pass 2 keeps each pair's kind, far cap and light in object space while the objects and
    lights stay: after the ball moves and a light comes to 2 cm above its top (a pair that
    needs the lookup from P's end), and after the light alone moves back, a kept renderer's
    frame is a fresh renderer's, byte for byte."""
    scene = small_scene()
    opts = FieldOptions(field_maps="off")
    ball = [o.name for o in scene.objects].index("ball")
    moved = scene.copy()
    moved.objects[ball].translation = (0.3, 0.6, -0.2)  # radius 0.5: its top at y = 1.1
    moved.lights[0].position = (0.3, 1.12, -0.2)
    back = moved.copy()
    back.lights[0].position = scene.lights[0].position
    kept = FieldRenderer(gl_clean, small_fields, scene, opts)
    try:
        first = kept.render(scene, W, H)
        frames = [(s, kept.render(s, W, H), dict(kept.last_stats)) for s in (moved, back)]
    finally:
        kept.release()
    assert frames[0][2]["shadow_volumes"] > 0
    assert not np.array_equal(first, frames[0][1]), "the move changes nothing"
    for s, image, _ in frames:
        fresh = FieldRenderer(gl_clean, small_fields, s, opts)
        try:
            assert np.array_equal(image, fresh.render(s, W, H))
        finally:
            fresh.release()


def test_objects_and_lights_edited_in_place_are_followed(gl_clean, small_fields):
    """The renderer keeps what it derived from the objects and the lights while the scene's
    lists hold the same items unedited (``SeenList``): an attribute set on an object or a
    light of the same list is seen by the next frame, which is a fresh renderer's, byte for
    byte, and setting it back gives the first frame again."""
    scene = small_scene()
    ball = scene.objects[[o.name for o in scene.objects].index("ball")]
    light = scene.lights[0]
    edits = [
        (ball, "translation", (ball.translation[0] + 0.3, ball.translation[1], ball.translation[2] - 0.2)),
        (light, "position", (light.position[0] + 0.5, light.position[1], light.position[2])),
    ]
    for item, name, value in edits:
        start = getattr(item, name)
        kept = FieldRenderer(gl_clean, small_fields, scene, FieldOptions())
        try:
            first = kept.render(scene, W, H)
            assert np.array_equal(first, kept.render(scene, W, H))
            setattr(item, name, value)
            edited = kept.render(scene, W, H)
            setattr(item, name, start)
            back = kept.render(scene, W, H)
            setattr(item, name, value)
        finally:
            kept.release()
        assert not np.array_equal(first, edited), f"the {name} edit changes nothing"
        assert np.array_equal(first, back), name
        fresh = FieldRenderer(gl_clean, small_fields, scene, FieldOptions())
        try:
            assert np.array_equal(edited, fresh.render(scene, W, H)), name
        finally:
            fresh.release()
        setattr(item, name, start)


def test_placements_given_as_arrays_each_frame_render_as_tuples(gl_clean, small_fields):
    """A script that gives the objects and lights NumPy arrays each frame (new items or set
    in place) renders what the same values as tuples render, byte for byte."""
    scene = small_scene()
    r = FieldRenderer(gl_clean, small_fields, scene, FieldOptions())
    try:
        first = r.render(scene, W, H)
        for _ in range(2):
            scene.objects = [
                dataclasses.replace(o, translation=np.array(o.translation)) for o in scene.objects
            ]
            scene.lights[0].position = np.array(scene.lights[0].position, dtype=np.float32)
            assert np.array_equal(first, r.render(scene, W, H))
        ball = scene.objects[[o.name for o in scene.objects].index("ball")]
        ball.translation = np.asarray(ball.translation) + np.array([0.3, 0.0, -0.2])
        assert isinstance(ball.translation, tuple)
        moved = r.render(scene, W, H)
    finally:
        r.release()
    assert not np.array_equal(first, moved), "the move changes nothing"
    fresh = FieldRenderer(gl_clean, small_fields, scene, FieldOptions())
    try:
        assert np.array_equal(moved, fresh.render(scene, W, H))
    finally:
        fresh.release()


def test_blocks_bound_elsewhere_between_frames_are_bound_again(gl_clean, small_fields):
    """The tables' uniform buffers are bound once a frame (``SceneTables.bind_buffers``): a
    buffer that other code binds to their binding points between two frames changes no
    pixel of the second."""
    scene = small_scene()
    r = FieldRenderer(gl_clean, small_fields, scene, FieldOptions())
    junk = gl_clean.buffer(b"\xff" * 65536)
    try:
        first = r.render(scene, W, H)
        assert first.mean() > 0.1, "the scene is not drawn"
        for binding in range(len(lf_tables.SceneTables.BLOCKS) + 2):
            junk.bind_to_uniform_block(binding)
        assert np.array_equal(first, r.render(scene, W, H))
    finally:
        junk.release()
        r.release()


def test_volumes_leave_the_occluders_own_pixels(gl_clean, small_fields, monkeypatch):
    """The occlusion shader leaves an occluder's own pixels by their object index (its field
    shadows itself in the lighting pass): with the ball the only occluder, its volumes run the
    shader on the ball's own pixels, write no visibility there, and shadow the floor."""
    scene = small_scene()
    ball = [o.name for o in scene.objects].index("ball")
    monkeypatch.setattr(
        lf_geometry,
        "occluder_mask",
        lambda lights, c, radii: np.tile(np.arange(len(radii)) == ball, (len(lights), 1)),
    )
    counts, obj, _, _ = _counted_frame(gl_clean, small_fields, scene)
    occlude = counts[..., 1, 3]  # occlusion-shader invocations
    assert (obj == ball).sum() > 1000 and occlude[obj == ball].sum() > 0
    r = FieldRenderer(gl_clean, small_fields, scene, FieldOptions(field_maps="off"))
    try:
        r.render(scene, W, H)
        vis = np.frombuffer(r.occlusion.visibility[0].read(), dtype=np.uint8).reshape(H, W, 4)
    finally:
        r.release()
    lit = vis[..., : len(scene.lights)].min(axis=2)
    print(f"ball's volumes: {occlude[obj == ball].sum()} invocations on the ball, "
          f"{int((lit[obj != ball] < 255).sum())} shadowed pixels elsewhere")  # fmt: skip
    assert (lit[obj == ball] == 255).all()
    assert (lit[(obj >= 0) & (obj != ball)] < 255).sum() > 500
