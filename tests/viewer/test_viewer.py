"""The desktop viewer, for real: picking headless, then the whole application under Xvfb driven
by scripted input, its screenshot compared with the headless light-field renderer.

The end-to-end test starts ``python -m lightslab.cli view`` on a small scene baked at tiny
resolution (uv 4, st 16), clicks an object (ID-buffer picking), drags the gizmo's x arrow,
undoes and redoes, orbits and zooms with the mouse, adds a light and edits a field, takes a
screenshot of the 3D view from the window's framebuffer, saves the scene, then tries to open
a bad scene and a bundle that does not match (both must be refused with a message and
change nothing). The saved scene rendered headless must match the screenshot (8-bit both,
within MAX_LSB), and differ clearly from the unedited scene.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import need

from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene

WIDTH, HEIGHT = 960, 540
MAX_LSB = 2
"""Largest 8-bit difference allowed between the window's pixels and the same renderer's
headless image of the same scene and view (measured 1 on llvmpipe: the window's blit encodes
sRGB on the GPU, to_png8 in NumPy)."""


def _max_lsb(a: np.ndarray, b: np.ndarray) -> int:
    """Largest difference between two 8-bit images of one shape."""
    assert a.shape == b.shape, f"{a.shape} against {b.shape}"
    return int(np.abs(a.astype(np.int16) - b.astype(np.int16)).max())


def small_scene() -> Scene:
    s = Scene(
        background=(0.05, 0.06, 0.08),
        camera=Camera(position=(0.0, 1.6, 4.0), target=(0.0, 0.5, 0.0), fov_y_deg=45.0),
        ambient=Ambient(intensity=0.2),
    )
    s.objects = [
        ObjectDesc(
            "floor",
            primitive=Primitive("box", {"extents": (4.0, 0.1, 4.0)}),
            albedo=(0.6, 0.6, 0.6),
            translation=(0, -0.05, 0),
        ),
        ObjectDesc(
            "ball",
            primitive=Primitive("sphere", {"radius": 0.4, "subdivisions": 3}),
            albedo=(0.8, 0.3, 0.2),
            translation=(-0.8, 0.4, 0),
        ),
        ObjectDesc(
            "crate",
            primitive=Primitive("box", {"extents": (0.6, 0.6, 0.6)}),
            albedo=(0.2, 0.5, 0.8),
            translation=(0.7, 0.3, 0.2),
        ),
    ]
    s.lights = [Light("key", "point", position=(1.5, 3.0, 2.0), intensity=12.0)]
    return s


# --------------------------------------------------------------------------- picking (headless)


def test_pick_matrix_maps_the_cursor_pixel_to_the_centre():
    from lightslab.viewer.picking import WINDOW, pick_matrix

    m = pick_matrix(100.7, 50.2, 640, 360)
    # NDC of pixel (100, 50)'s centre -> (0, 0); one pixel to the right -> one target pixel
    x = (100.5 / 640) * 2 - 1
    y = 1 - (50.5 / 360) * 2
    c = m @ np.array([x, y, 0.3, 1.0])
    assert np.allclose(c[:2], 0, atol=1e-12)
    c1 = m @ np.array([x + 2 / 640, y, 0.3, 1.0])
    assert c1[0] == pytest.approx(2 / WINDOW)


def test_picker_finds_objects_and_lights(gl_clean):
    from lightslab.gl.gpu_mesh import GpuMeshCache
    from lightslab.gl.shaders import ShaderCache
    from lightslab.viewer import camera_control as cc
    from lightslab.viewer.picking import Picker

    ctx = gl_clean
    scene = small_scene()
    meshes, shaders = GpuMeshCache(ctx), ShaderCache(ctx)
    picker = Picker(ctx, meshes, shaders)
    try:
        w, h = 320, 180
        pts = np.array([o.translation for o in scene.objects[1:]] + [scene.lights[0].position])
        xy, _ = cc.project(pts, scene.camera, w, h)
        got = [picker.pick(scene, w, h, *p) for p in xy]
        sky = picker.pick(scene, w, h, 5.0, 5.0)
        near_light = picker.pick(scene, w, h, xy[2, 0] + 4, xy[2, 1] + 3)  # within the marker
        print("picked ball, crate, light, sky, near light:", got, sky, near_light)
        assert got == [2, 3, -1]
        assert sky == 0
        assert near_light == -1
        floor = picker.pick(scene, w, h, w / 2, h - 3)
        assert floor == 1
    finally:
        picker.release()
        shaders.release()
        meshes.release()


def test_a_click_in_a_crowd_draws_the_objects_under_the_cursor(gl_clean):
    """The ID pass draws only the objects whose bounding spheres reach the window around the
    cursor: in the crowd of 1,000 a few dozen at most, and the same ids as drawing all."""
    from lightslab.bench.crowd_scene import crowd_scene
    from lightslab.gl.gpu_mesh import GpuMeshCache
    from lightslab.gl.shaders import ShaderCache
    from lightslab.viewer.picking import Picker

    ctx = gl_clean
    scene = crowd_scene(1000, 1)
    meshes, shaders = GpuMeshCache(ctx), ShaderCache(ctx)
    picker = Picker(ctx, meshes, shaders)
    w, h = 640, 360
    try:
        hits = set()
        for x, y in ((320, 180), (100, 300), (600, 40), (321.5, 250.2), (5, 5)):
            culled = picker.id_window(scene, w, h, x, y)
            drawn = picker.drawn
            every = picker.id_window(scene, w, h, x, y, cull=False)
            assert picker.drawn == len(scene.objects)
            assert np.array_equal(culled, every), (x, y)
            assert drawn <= 60, (x, y, drawn)
            hits |= set(np.unique(culled).tolist())
        assert len(hits - {0.0, 1.0}) >= 3, "the clicks hit no crowd object"  # (1: the floor)
    finally:
        picker.release()
        shaders.release()
        meshes.release()


# --------------------------------------------------------------------------- the real viewer


def _xvfb_prefix() -> list[str]:
    """The command prefix that gives the viewer a display: xvfb-run, else the X display set."""
    if shutil.which("xvfb-run"):
        return ["xvfb-run", "-a", "-s", f"-screen 0 {WIDTH + 200}x{HEIGHT + 200}x24"]
    if os.environ.get("DISPLAY"):
        return []
    need("xvfb-run", "no xvfb-run on PATH and no X display (DISPLAY unset)")
    raise AssertionError("unreachable")  # need() skips or fails


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The small scene as TOML and a tiny bundle; a bundle of another scene; a bad scene."""
    from lightslab.bake.baker import bake_scene
    from lightslab.bake.bundle import write_bundle
    from lightslab.core.scene_load import load_scene
    from lightslab.core.scene_save import save_scene

    d = tmp_path_factory.mktemp("viewer")
    save_scene(small_scene(), d / "scene.toml")
    scene = load_scene(d / "scene.toml")
    write_bundle(d / "scene.lsb", bake_scene(scene, uv=4, st=16, progress=False))
    other = Scene(
        objects=[ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 1.0, "subdivisions": 2}))]
    )
    save_scene(other, d / "other.toml")
    write_bundle(d / "other.lsb", bake_scene(load_scene(d / "other.toml"), uv=2, st=8, progress=False))
    (d / "bad.toml").write_text(
        (d / "scene.toml").read_text().replace("[ambient]", "[ambient]\nbrightness = 2.0")
    )
    return d


def test_viewer_scripted_session_matches_headless_render(baked, tmp_path, ctx, diff_on_failure):
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.scene_load import load_scene
    from lightslab.image.imageio import read_png8, to_png8
    from lightslab.image.metrics import flip
    from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
    from lightslab.viewer import camera_control as cc

    prefix = _xvfb_prefix()
    scene = load_scene(baked / "scene.toml")
    cam0 = scene.camera
    (crate_xy,), _ = cc.project(np.array([scene.object("crate").translation]), cam0, WIDTH, HEIGHT)
    cx, cy = (float(v) for v in crate_xy)
    out = tmp_path
    script = [
        {"wait": 3},
        {"click": [cx, cy]},  # ID-buffer picking selects the crate
        {"dump_state": str(out / "selected.json")},
        {"drag": [cx + 18, cy, cx + 58, cy], "steps": 5},  # the translate gizmo's x arrow
        {"dump_state": str(out / "gizmo.json")},
        {"key": "z", "ctrl": True},
        {"dump_state": str(out / "undone.json")},
        {"key": "y", "ctrl": True},
        {"drag": [480, 70, 540, 55], "steps": 6},  # orbit on empty background
        {"wheel": [480, 70, 1]},  # zoom one step
        {
            "edit": "add_light",
            "args": ["point"],
            "kwargs": {"name": "fill", "position": [-1.5, 2.0, 1.5], "intensity": 6.0},
        },
        {"edit": "set_object", "args": ["ball"], "kwargs": {"translation": [-0.6, 0.4, 0.5]}},
        {"wait": 3},
        {"screenshot": str(out / "shot.png")},
        {"save_scene": str(out / "edited.toml")},
        {"open_scene": str(baked / "bad.toml")},  # refused: the edited scene stays
        {"open_bundle": str(baked / "other.lsb")},  # refused: the light fields stay
        {"wait": 2},
        {"dump_state": str(out / "final.json")},
        {"screenshot": str(out / "with_panels.png"), "gui": True},
        # the lights' maps, then under a cap too small for any face (every light keeps its
        # volumes), then a cap the renderer refuses
        {"view": {"field_maps": "on"}},
        {"wait": 2},
        {"dump_state": str(out / "maps.json")},
        {"view": {"field_map_mib": 1}},
        {"wait": 2},
        {"screenshot": str(out / "capped.png")},
        {"dump_state": str(out / "capped.json")},
        {"exit": True},
    ]
    (out / "script.json").write_text(json.dumps(script))
    cmd = prefix + [
        sys.executable,
        "-m",
        "lightslab.cli",
        "view",
        str(baked / "scene.toml"),
        "--bundle",
        str(baked / "scene.lsb"),
        "--script",
        str(out / "script.json"),
        "--size",
        f"{WIDTH}x{HEIGHT}",
        "--view",
        json.dumps({"adaptive": False}),
        "--recent",
        str(out / "recent.json"),
    ]
    env = dict(os.environ, XDG_CACHE_HOME=str(out / "cache"))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    print(proc.stderr[-3000:])
    assert proc.returncode == 0, f"viewer exited with {proc.returncode}"

    selected = json.loads((out / "selected.json").read_text())
    gizmo = json.loads((out / "gizmo.json").read_text())
    undone = json.loads((out / "undone.json").read_text())
    final = json.loads((out / "final.json").read_text())
    assert selected["selection"] == ["object", "crate"]
    moved = gizmo["objects"]["crate"]["translation"]
    print("crate after the gizmo drag:", moved)
    assert moved[0] > 0.7 + 0.05  # dragged along +x
    assert moved[1:] == [0.3, 0.2]  # and only along x
    assert gizmo["undo_label"] == "transform crate"
    assert undone["objects"]["crate"]["translation"] == [0.7, 0.3, 0.2]
    assert final["objects"]["crate"]["translation"] == moved  # redone

    cam = final["camera"]
    d0 = float(np.linalg.norm(np.subtract(cam0.position, cam0.target)))
    d1 = float(np.linalg.norm(np.subtract(cam["position"], cam["target"])))
    print(f"camera {cam0.position} -> {cam['position']}, distance {d0:.4f} -> {d1:.4f}")
    assert cam["target"] == pytest.approx(list(cam0.target), abs=1e-9)  # orbit and zoom keep it
    assert d1 == pytest.approx(d0 * cc.ZOOM_PER_STEP, rel=1e-6)
    assert np.linalg.norm(np.subtract(cam["position"], np.asarray(cam0.position) * cc.ZOOM_PER_STEP)) > 0.2
    assert [lt["name"] for lt in final["lights"]] == ["key", "fill"]
    errors = [t for lvl, t in final["messages"] if lvl == "error"]
    print("messages shown:", errors)
    assert any("bad.toml" in t and "brightness" in t for t in errors)
    assert any("other.lsb" in t or "light fields unavailable" in t for t in errors)
    assert final["lightfield"] and sorted(final["objects"]) == ["ball", "crate", "floor"]
    # the stats panel's GPU memory: the fields and the rest the renderer holds
    print("GPU bytes:", final["gpu_bytes"], "of them the fields':", final["field_bytes"])
    assert final["gpu_bytes"] > final["field_bytes"] > 0
    assert final["path"] == str((out / "edited.toml").resolve()) and not final["dirty"]

    # the screenshot is the headless renderer's image of the saved scene
    edited = load_scene(out / "edited.toml")
    bundle = read_bundle(baked / "scene.lsb")
    renderer = LightFieldRenderer(ctx, bundle, edited)
    try:
        want = to_png8(renderer.render(edited, WIDTH, HEIGHT))
        before = to_png8(renderer.render(scene, WIDTH, HEIGHT))
    finally:
        renderer.release()
    shot = read_png8(out / "shot.png")
    same = _max_lsb(shot, want)
    f_same = flip(want, shot)
    f_before = flip(before, shot)
    print(
        f"screenshot vs headless render of the saved scene: FLIP {f_same:.5f}, max |diff| {same}; "
        f"vs the unedited scene: FLIP {f_before:.4f}, max |diff| {_max_lsb(shot, before)}"
    )
    if same > MAX_LSB:
        diff_on_failure("viewer_screenshot", shot, want)
    assert same <= MAX_LSB
    assert f_before > 0.05  # the edits are visible (measured 0.24): the comparison above can fail
    assert _max_lsb(shot, before) > 10 * MAX_LSB
    gui = read_png8(out / "with_panels.png")
    assert gui.shape == shot.shape and np.mean(np.any(gui != shot, axis=2)) > 0.2  # panels drawn on top
    # the view's cap is the renderer's (LightFieldOptions.field_map_mib), and a bad one is
    # one message, the frame before it kept
    maps = {}
    for cap in (1, None):
        r = LightFieldRenderer(ctx, bundle, edited, LightFieldOptions(field_maps="on", field_map_mib=cap))
        try:
            maps[cap] = to_png8(r.render(edited, WIDTH, HEIGHT))
        finally:
            r.release()
    capped = read_png8(out / "capped.png")
    stats = [json.loads((out / f"{k}.json").read_text())["lightfield_stats"] for k in ("maps", "capped")]
    print(f"capped maps: max |diff| {_max_lsb(capped, maps[1])}; lights mapped, face: "
          f"{[(s['field_map_lights'], s['field_map_face']) for s in stats]}")  # fmt: skip
    assert _max_lsb(capped, maps[1]) <= MAX_LSB
    assert (stats[0]["field_map_lights"], stats[0]["field_map_face"]) == (2, 512)
    assert (stats[1]["field_map_lights"], stats[1]["field_map_face"]) == (0, 0)


# --------------------------------------------------------------------------- errors keep the last good state


@contextlib.contextmanager
def raster_viewer(ctx, tmp_path):
    """A ``Viewer`` of the small scene with its raster renderer on ``ctx`` and no window, and
    a ``Slot`` to draw into; released after."""
    from lightslab.gl.gpu_mesh import GpuMeshCache
    from lightslab.gl.shaders import ShaderCache
    from lightslab.render.raster import RasterRenderer
    from lightslab.viewer.app import Viewer, ViewerOptions
    from lightslab.viewer.app_render import Slot
    from lightslab.viewer.recent import RecentFiles

    viewer = Viewer(small_scene(), options=ViewerOptions(recent=RecentFiles(tmp_path / "recent.json")))
    viewer.ctx = ctx
    viewer.shaders = ShaderCache(ctx)
    viewer.meshes = GpuMeshCache(ctx)
    viewer.raster = RasterRenderer(ctx, meshes=viewer.meshes, shaders=viewer.shaders)
    slot = Slot()
    try:
        yield viewer, slot
    finally:
        slot.release()
        viewer.raster.release()
        viewer.meshes.release()
        viewer.shaders.release()


def test_shader_error_keeps_the_last_good_frame(gl_clean, tmp_path, monkeypatch):
    """A shader that stops compiling (hot reload during development) must leave the last good
    frame on screen and a message, and be retried only when the shader files change."""
    from lightslab.gl.shaders import ShaderCompileError

    with raster_viewer(gl_clean, tmp_path) as (viewer, slot):
        scene = viewer.state.display_scene()
        viewer.render_slot(slot, "raster", scene, 64, 36, 1.0)
        good = slot.front
        image = good.read()
        assert image.mean() > 0.05
        calls = []

        def broken(*args, **kwargs):
            calls.append(1)
            raise ShaderCompileError("raster.frag:12: error: syntax error")

        monkeypatch.setattr(viewer.raster, "render_to", broken)
        viewer.state.set_object("crate", translation=(0.0, 0.3, 0.0))
        scene = viewer.state.display_scene()
        viewer.render_slot(slot, "raster", scene, 64, 36, 1.0)
        viewer.render_slot(slot, "raster", scene, 64, 36, 1.0)
        assert slot.front is good and np.array_equal(good.read(), image)
        assert len(calls) == 1  # not recompiled every frame while the files are unchanged
        assert viewer.shader_error and any("syntax error" in m.text for m in viewer.state.messages)
        viewer.shader_stamp = ("edited",)  # a shader file changed on disk
        monkeypatch.undo()
        viewer.render_slot(slot, "raster", scene, 64, 36, 1.0)
        assert viewer.shader_error is None and slot.front is not good
        assert not np.array_equal(slot.front.read(), image)


def test_a_frame_the_device_has_no_memory_for_keeps_the_last(gl_clean, tmp_path, monkeypatch):
    """A driver out of memory for the frame's target at a new window size: the frame is
    refused with the target's size, its MiB and how to ask for less, the last good frame stays
    on screen, nothing half-made is kept, and the next frame at that size draws."""
    from scenes import refuse_allocations

    from lightslab.core.errors import GLLimitError

    with raster_viewer(gl_clean, tmp_path) as (viewer, slot):
        scene = viewer.state.display_scene()
        viewer.render_slot(slot, "raster", scene, 64, 36, 1.0)
        viewer.render_slot(slot, "raster", scene, 80, 45, 1.0)  # (a back target of each size)
        good, image = slot.front, slot.front.read()
        refuse_allocations(monkeypatch, lambda method, size, dtype: size == (96, 54) and method == "texture")
        with pytest.raises(
            GLLimitError, match=r"the viewer's 96x54 frame: .* MiB \(GL_OUT_OF_MEMORY\); make"
        ):
            viewer.render_slot(slot, "raster", scene, 96, 54, 1.0)
        monkeypatch.undo()
        assert slot.front is good and np.array_equal(good.read(), image) and slot.back is None
        viewer.render_slot(slot, "raster", scene, 96, 54, 1.0)
        assert slot.front.size == (96, 54) and slot.front.read().mean() > 0.05


def test_the_shadow_mask_of_a_removed_light_shows_the_last(baked, gl_clean, tmp_path):
    """The "shadow" debug output of a light the user then removes shows the last light's mask
    (the renderer refuses a light the scene does not have), with no message."""
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer

    with raster_viewer(gl_clean, tmp_path) as (viewer, slot):
        viewer.state.add_light("point", position=(-1.5, 2.5, 1.0))
        scene = viewer.state.display_scene()
        viewer.lf = LightFieldRenderer(gl_clean, read_bundle(baked / "scene.lsb"), scene)
        try:
            viewer.state.view.update({"debug": "shadow", "debug_light": 1})
            viewer.render_slot(slot, "lightfield", scene, 64, 36, 1.0)
            second = slot.front.read()
            viewer.state.remove_light(scene.lights[1].name)
            scene = viewer.state.display_scene()
            viewer.render_slot(slot, "lightfield", scene, 64, 36, 1.0)
            first = LightFieldRenderer(
                gl_clean,
                read_bundle(baked / "scene.lsb"),
                scene,
                LightFieldOptions(debug="shadow", debug_light=0),
            )
            try:
                assert np.array_equal(slot.front.read(), first.render(scene, 64, 36))
            finally:
                first.release()
            assert not np.array_equal(slot.front.read(), second) and not viewer.state.messages
        finally:
            viewer.lf.release()


def test_a_bad_view_setting_is_refused_at_the_start(tmp_path):
    """``--view`` settings are checked as a script's are (``ViewSettings.update``): a bad one
    is refused by name before the viewer opens."""
    from lightslab.core.errors import LightslabError
    from lightslab.viewer.app import Viewer, ViewerOptions
    from lightslab.viewer.recent import RecentFiles

    recent = RecentFiles(tmp_path / "recent.json")
    with pytest.raises(LightslabError, match="view setting 'debug': expected one of null, 'ambient'"):
        Viewer(small_scene(), options=ViewerOptions(view={"debug": ""}, recent=recent))
    assert (
        Viewer(small_scene(), options=ViewerOptions(view={"debug": "depth"}, recent=recent)).state.view.debug
        == "depth"
    )


PANEL_FAULT = """
import json, sys
from pathlib import Path
from lightslab.viewer.app import ViewerOptions
from lightslab.viewer.launch import run_viewer
from lightslab.viewer.recent import RecentFiles

scene, bundle, out = sys.argv[1:4]


def bad(viewer):
    viewer.state.view.debug = ""  # (past ViewSettings.update: the render panel's combo raises)


def good(viewer):
    viewer.state.view.debug = None


script = [{"wait": 2}, {"view": {"compare": "side", "debug": "nope"}}, {"wait": 1}, {"call": bad}, {"wait": 3},
          {"call": good}, {"wait": 2},
          {"dump_state": str(Path(out) / "state.json")}, {"exit": True}]
options = ViewerOptions(size=(320, 180), script=script, recent=RecentFiles(Path(out) / "recent.json"))
sys.exit(run_viewer(scene, bundle, options=options))
"""


def test_an_error_inside_a_panel_is_reported_and_the_viewer_goes_on(baked, tmp_path):
    """A script's bad view setting is refused by name, none of its settings set. A panel that
    raises inside its window (a bug, here a view setting set past its check) is reported
    once, as an internal error, and ImGui's window stack is recovered: the viewer runs its
    script to the end and exits 1 (an internal error), not on ImGui's abort."""
    driver = tmp_path / "drive.py"
    driver.write_text(PANEL_FAULT)
    cmd = _xvfb_prefix() + [sys.executable, str(driver), str(baked / "scene.toml"), str(baked / "scene.lsb"),
                            str(tmp_path)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    print(proc.stderr[-2000:])
    assert proc.returncode == 1 and "Missing End" not in proc.stderr
    state = json.loads((tmp_path / "state.json").read_text())
    errors = [t for lvl, t in state["messages"] if lvl == "error"]
    assert state["compare"] == "off"  # (the bad setting's neighbour not set either)
    assert errors == [
        "view setting 'debug': expected one of null, 'ambient', 'diffuse', 'shadow', 'depth', 'slab', 'normal', "
        "'mesh'; got 'nope'",
        "internal error in gui: ValueError: tuple.index(x): x not in tuple",
        "unknown debug output ''; expected one of ['ambient', 'diffuse', 'shadow', 'depth', 'slab', 'normal', "
        "'cost', 'mesh']",
    ]


def test_the_panels_follow_a_window_of_another_size(baked, tmp_path):
    """The panels' places are saved with the window's layout, and a window opened at another
    size than the saved layout's places them again for it (the render panel on the right
    edge, the scene panel down to the bottom), not where the saved size had them."""
    from lightslab.viewer.panels import LEFT_W, MENU_H, RIGHT_W

    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"), XDG_CACHE_HOME=str(tmp_path / "cache"))
    (tmp_path / "script.json").write_text(json.dumps([{"wait": 3}, {"exit": True}]))
    ini = tmp_path / "config" / "lightslab" / "viewer.ini"
    for w, h in ((480, 270), (640, 360)):
        cmd = _xvfb_prefix() + [sys.executable, "-m", "lightslab.cli", "view", str(baked / "scene.toml"),
                                "--bundle", str(baked / "scene.lsb"), "--script", str(tmp_path / "script.json"),
                                "--size", f"{w}x{h}", "--recent", str(tmp_path / "recent.json")]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
        assert proc.returncode == 0, proc.stderr[-2000:]
        windows, name = {}, None
        for line in ini.read_text().splitlines():
            if line.startswith("[Window]["):
                name = line[len("[Window][") : -1]
            elif name and line.startswith(("Pos=", "Size=")):
                key, value = line.split("=")
                windows.setdefault(name, {})[key] = tuple(int(v) for v in value.split(","))
        print(f"{w}x{h}: {windows.get('Render')}, {windows.get('Scene')}")
        assert windows["Render"]["Pos"] == (w - RIGHT_W, MENU_H)
        assert windows["Scene"]["Pos"] == (0, MENU_H) and windows["Scene"]["Size"] == (LEFT_W, h - MENU_H)


def test_demo_without_a_display_renders_headless(assets_dir, tmp_path, monkeypatch, ctx):
    """``lightslab demo`` without a display writes demo.png: the light-field renderer's image
    of the demo scene from its cached bake, as rendered here from the same bundle."""
    from lightslab.bake.baker import bake_scene
    from lightslab.bake.bundle import write_bundle
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.bake.cache import default_bundle_path
    from lightslab.core.demo import DEMO, load_demo_scene
    from lightslab.image.imageio import read_png8, to_png8
    from lightslab.render.lightfield import LightFieldRenderer
    from lightslab.viewer.launch import run_demo

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    bundle = default_bundle_path(DEMO)
    write_bundle(bundle, bake_scene(load_demo_scene(), uv=2, st=8, progress=False))
    assert run_demo(None) == 0
    image = read_png8(tmp_path / "demo.png")
    scene = load_demo_scene()
    r = LightFieldRenderer(ctx, read_bundle(bundle), scene)
    try:
        want = to_png8(r.render(scene, 1280, 720))
    finally:
        r.release()
    lsb = _max_lsb(image, want)
    print(
        f"headless demo {image.shape}: max |diff| {lsb} from the image rendered here; mean {image.mean():.1f}"
    )
    covered = float(np.mean(np.any(image != image[0, 0], axis=2)))  # not the background's colour
    print(f"{covered:.1%} of the pixels are not the background's colour")
    assert lsb == 0
    assert covered > 0.3  # a picture of the scene, not a cleared frame


def test_viewer_exact_progressive_split_and_heat_map(baked, tmp_path, ctx):
    """The exact renderer in the window (background thread, progressive) shows the truth
    image; the split view shows the light field left of the line and the exact image right of
    it, the side-by-side view the light field and the raster renderer, each at half the width;
    the FLIP heat map is shown and its mean is the FLIP of the two images."""
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.scene_load import load_scene
    from lightslab.image.imageio import read_png8, to_png8
    from lightslab.image.metrics import flip
    from lightslab.render.lightfield import LightFieldRenderer
    from lightslab.render.raster import RasterRenderer
    from lightslab.render.truth import TruthRenderer

    prefix = _xvfb_prefix()
    w, h = 480, 270
    out = tmp_path
    script = [
        {"wait": 2},
        {"view": {"renderer": "exact"}},
        {"wait_exact": 600},
        {"screenshot": str(out / "exact.png")},
        {"view": {"renderer": "lightfield", "compare": "split", "compare_renderer": "exact", "split": 0.5}},
        {"wait_exact": 600},
        {"screenshot": str(out / "split.png")},
        {"view": {"compare": "side", "compare_renderer": "raster"}},
        {"wait": 2},
        {"screenshot": str(out / "side.png")},
        {"view": {"compare": "off"}},
        {"wait": 2},
        {"heat_map": True},
        {"wait_idle": 600},
        {"wait": 2},
        {"screenshot": str(out / "heat.png")},
        {"dump_state": str(out / "state.json")},
        {"exit": True},
    ]
    (out / "script.json").write_text(json.dumps(script))
    cmd = prefix + [sys.executable, "-m", "lightslab.cli", "view", str(baked / "scene.toml")]
    cmd += ["--bundle", str(baked / "scene.lsb"), "--script", str(out / "script.json"), "--size", f"{w}x{h}"]
    cmd += ["--view", json.dumps({"adaptive": False}), "--recent", str(out / "recent.json")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    print(proc.stderr[-2000:])
    assert proc.returncode == 0
    scene = load_scene(baked / "scene.toml")
    truth_f = TruthRenderer().render(scene, w, h)
    lf_r, raster_r = LightFieldRenderer(ctx, read_bundle(baked / "scene.lsb"), scene), RasterRenderer(ctx)
    try:
        lf_f = lf_r.render(scene, w, h)
        lf_half = to_png8(lf_r.render(scene, w // 2, h))
        raster_half = to_png8(raster_r.render(scene, w - w // 2, h))
    finally:
        lf_r.release()
        raster_r.release()
    truth, lf = to_png8(truth_f), to_png8(lf_f)
    exact = read_png8(out / "exact.png")
    split = read_png8(out / "split.png")
    side = read_png8(out / "side.png")
    got = {
        "exact view vs TruthRenderer": _max_lsb(truth, exact),
        "split, left of the line, vs the light field": _max_lsb(lf[:, : w // 2 - 2], split[:, : w // 2 - 2]),
        "split, right of the line, vs TruthRenderer": _max_lsb(
            truth[:, w // 2 + 2 :], split[:, w // 2 + 2 :]
        ),
        "side by side, left half, vs the light field": _max_lsb(lf_half, side[:, : w // 2]),
        "side by side, right half, vs the raster renderer": _max_lsb(raster_half, side[:, w // 2 :]),
    }
    state = json.loads((out / "state.json").read_text())
    heat_lines = [t for lvl, t in state["messages"] if t.startswith("FLIP of lightfield vs exact")]
    # no frame refused (moderngl's read of the window leaves a GL error that the next
    # allocation's check would take for its own: FrameDrawing._save_screen reads a copy)
    assert [t for lvl, t in state["messages"] if lvl == "error"] == []
    for what, lsb in got.items():
        print(f"{what}: max |diff| {lsb}")
    print("heat map:", heat_lines, f"; FLIP of the headless images {flip(truth_f, lf_f):.4f}")
    assert all(lsb <= MAX_LSB for lsb in got.values()), got
    # the two halves differ: comparing each with its own renderer can fail
    assert _max_lsb(lf_half, raster_half) > 10 * MAX_LSB
    assert len(heat_lines) == 1
    mean = float(heat_lines[0].split("mean ")[1].split()[0])
    assert mean == pytest.approx(flip(truth_f, lf_f), abs=5e-4)
    heat = read_png8(out / "heat.png")
    assert np.abs(heat.astype(int) - exact.astype(int)).mean() > 10  # the heat map is shown, not the image


def test_gpu_memory_is_counted_again_only_once_the_view_is_still(baked, gl_clean):
    """The stats panel's GPU memory (``FrameDrawing.gpu_total``) walks the renderer, so it is
    kept while the view changes, even when the targets grew, and counted again once the view
    has been still for ``GPU_RECOUNT_S``; nothing before the light field has drawn."""
    from types import SimpleNamespace

    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.scene_load import load_scene
    from lightslab.render.lightfield import LightFieldRenderer
    from lightslab.viewer.app_render import GPU_RECOUNT_S, FrameDrawing

    scene = load_scene(baked / "scene.toml")
    lf = LightFieldRenderer(gl_clean, read_bundle(baked / "scene.lsb"), scene)
    try:
        view = FrameDrawing.__new__(FrameDrawing)  # (the panel's state alone, no window)
        still = [0.0]
        view._gpu_memory, view.lf = None, lf
        view.state = SimpleNamespace(display_scene=lambda: scene)
        view.seconds_since_change = lambda: still[0]
        assert view.gpu_total() is None
        lf.render(scene, 64, 48)
        first = view.gpu_total()
        assert first == lf.gpu_bytes()["total"] > 0
        lf.render(scene, 256, 192)  # larger targets while the view moves: the count is kept
        assert view.gpu_total() == first
        still[0] = GPU_RECOUNT_S
        assert view.gpu_total() == lf.gpu_bytes()["total"] > first
        # the lights' maps made, then capped (a smaller atlas): counted again, by part
        held = []
        for cap in (None, 8):
            lf.options.field_maps, lf.options.field_map_mib = "on", cap
            lf.render(scene, 256, 192)
            assert view.gpu_parts() == lf.gpu_bytes()
            held.append(view.gpu_parts()["field_maps"])
        print(f"the lights' maps: {held[0]:,} bytes, capped at 8 MiB: {held[1]:,} bytes")
        rest = held[0] - 48 * 2**20  # (the atlas 48 MiB; its block and rows the same in both)
        assert 0 < rest < 2**20 and 0 < held[1] - rest <= 8 * 2**20
    finally:
        lf.release()
