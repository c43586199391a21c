"""The viewer's pure parts, without a window: state machine (selection, undo, edits, animation),
camera navigation math, the script driver and the background worker.

Edits are checked against the scene contract (docs/SCENE.md §1): anything the loader would refuse
is refused here too, and a saved edited scene loads back equal.
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
import time

import numpy as np
import pytest

from lightslab.core.animation import scene_at
from lightslab.core.errors import LightslabError
from lightslab.core.scene import Ambient, AnimationKey, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.core.scene_load import load_scene
from lightslab.core.scene_save import save_scene
from lightslab.viewer import camera_control as cc
from lightslab.viewer.app_state import REPEATS, AppState, Selection, pick_id_of
from lightslab.viewer.background import ExactJob, ExactResult, ExactWorker, levels_for
from lightslab.viewer.edit_values import EditError, euler_deg_from_quat, quat_from_euler_deg
from lightslab.viewer.recent import RecentFiles
from lightslab.viewer.scripting import ScriptDriver
from lightslab.viewer.view_settings import ViewSettings


def make_scene() -> Scene:
    s = Scene(
        background=(0.05, 0.06, 0.08),
        camera=Camera(position=(0.0, 1.6, 4.0), target=(0.0, 0.5, 0.0), fov_y_deg=45.0),
        ambient=Ambient(intensity=0.2),
    )
    s.objects = [
        ObjectDesc(
            "floor", primitive=Primitive("box", {"extents": (4.0, 0.1, 4.0)}), translation=(0, -0.05, 0)
        ),
        ObjectDesc(
            "ball",
            primitive=Primitive("sphere", {"radius": 0.4, "subdivisions": 3}),
            translation=(-0.8, 0.4, 0),
        ),
        ObjectDesc(
            "crate", primitive=Primitive("box", {"extents": (0.6, 0.6, 0.6)}), translation=(0.7, 0.3, 0.2)
        ),
    ]
    s.lights = [
        Light("key", "point", position=(1.5, 3.0, 2.0), intensity=12.0),
        Light("spot", "spot", position=(-1.0, 2.5, 1.0), direction=(0.0, -1.0, 0.0), intensity=5.0),
    ]
    s.animation = [
        AnimationKey("ball", 0.0, translation=(-0.8, 0.4, 0.0)),
        AnimationKey("ball", 2.0, translation=(0.8, 0.4, 0.0)),
        AnimationKey("spot", 1.0, intensity=1.0),
    ]
    return s


# --------------------------------------------------------------------------- rotations


def test_euler_round_trip(rng):
    worst = 0.0
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        back = np.asarray(quat_from_euler_deg(euler_deg_from_quat(q)))
        err = min(np.abs(back - q).max(), np.abs(back + q).max())  # q and -q are one rotation
        worst = max(worst, err)
    print(f"euler round trip: worst quaternion error {worst:.2e}")
    assert worst < 1e-9
    assert quat_from_euler_deg((0, 90, 0)) == pytest.approx((0, math.sqrt(0.5), 0, math.sqrt(0.5)))
    # a turn about +y (an object turned on the floor) shows as the y angle alone
    yaw = (0.0, math.sin(math.radians(-116) / 2), 0.0, math.cos(math.radians(-116) / 2))
    assert euler_deg_from_quat(yaw) == pytest.approx((0.0, -116.0, 0.0), abs=1e-9)


# --------------------------------------------------------------------------- edits and undo


def test_object_edit_validation_and_version():
    st = AppState(make_scene())
    v0 = st.version
    st.set_object("crate", translation=(1.0, 0.3, 0.2))
    assert st.scene.object("crate").translation == (1.0, 0.3, 0.2)
    assert st.version > v0 and st.dirty
    for bad in (
        {"translation": (math.nan, 0, 0)},
        {"translation": (1, 2)},
        {"rotation": (0, 0, 0, 0)},
        {"scale": 0.0},
        {"scale": -1.0},
        {"scale": math.inf},
    ):
        with pytest.raises(EditError):
            st.set_object("crate", **bad)
    with pytest.raises(EditError, match="no object named"):
        st.set_object("nothing", translation=(0, 0, 0))
    st.set_object("crate", rotation=(0.0, 0.0, 0.0, 2.0))  # renormalised, as the 1e-3 rule needs
    assert st.scene.object("crate").rotation == (0.0, 0.0, 0.0, 1.0)
    v = st.version
    st.set_object("crate", translation=(1.0, 0.3, 0.2))  # no change: no version, no undo step
    assert st.version == v


def test_set_object_matrix_decomposes_trs():
    st = AppState(make_scene())
    q = quat_from_euler_deg((10, 20, 30))
    m = ObjectDesc("x", translation=(1, 2, 3), rotation=q, scale=1.5).model_matrix()
    st.set_object_matrix("crate", m)
    o = st.scene.object("crate")
    assert o.translation == pytest.approx((1, 2, 3))
    assert o.scale == pytest.approx(1.5)
    assert np.allclose(o.rotation, q, atol=1e-12) or np.allclose(o.rotation, -np.asarray(q), atol=1e-12)


def test_undo_redo_and_merged_drags():
    st = AppState(make_scene())
    start = st.scene.object("crate").translation
    for i in range(5):  # one drag = one undo step
        st.set_object("crate", translation=(0.7 + 0.1 * (i + 1), 0.3, 0.2), merge=("drag", "crate"))
    st.end_interaction()
    st.set_object("crate", translation=(3.0, 0.3, 0.2), merge=("drag", "crate"))
    assert st.undo_label == "transform crate"
    assert st.undo()
    assert st.scene.object("crate").translation == pytest.approx((1.2, 0.3, 0.2))
    assert st.undo()
    assert st.scene.object("crate").translation == start
    assert not st.undo()
    assert st.redo()
    assert st.scene.object("crate").translation == pytest.approx((1.2, 0.3, 0.2))
    st.set_object("ball", translation=(0, 1, 0))  # a new edit clears the redo stack
    assert not st.redo()


def test_lights_add_duplicate_remove():
    st = AppState(make_scene())
    lt = st.add_light("point")
    assert lt.name == "point" and st.selection == Selection("light", "point")
    assert lt.intensity > 0
    spot = st.add_light("spot", position=(0.0, 3.0, 0.0))
    d = np.asarray(spot.direction)
    to_target = np.subtract(st.scene.camera.target, spot.position)
    assert np.allclose(d, to_target / np.linalg.norm(to_target))
    dup = st.duplicate_light("key")
    assert dup.name == "key_2" and st.selection == Selection("light", "key_2")
    key = next(x for x in st.scene.lights if x.name == "key")
    assert dup.intensity == key.intensity and dup.color == key.color and dup.position != key.position
    assert st.duplicate_light("key_2").name == "key_3"
    assert len(st.scene.lights) == 6
    st.remove_light("spot")  # its key frames go too: a saved scene must not name it
    assert all(k.target != "spot" for k in st.scene.animation)
    st.select("light", "key")
    assert st.delete_selection() and st.selection is None
    assert [x.name for x in st.scene.lights] == ["point", "spot_2", "key_2", "key_3"]
    for _ in range(4):  # back to just after the two additions
        st.undo()
    assert [x.name for x in st.scene.lights] == ["key", "spot", "point", "spot_2"]
    assert any(k.target == "spot" for k in st.scene.animation)


def test_light_validation():
    st = AppState(make_scene())
    for bad in (
        {"intensity": -1.0},
        {"range": -0.5},
        {"color": (1.0, -0.1, 0.0)},
        {"type": "area"},
        {"direction": (0.0, 0.0, 0.0)},
        {"position": (0.0, math.nan, 0.0)},
        {"inner_cone_deg": 40.0},  # wider than outer (30)
        {"outer_cone_deg": 95.0},
        {"brightness": 1.0},
    ):
        with pytest.raises(EditError):
            st.set_light("spot", **bad)
    st.set_light("spot", outer_cone_deg=45.0, inner_cone_deg=40.0, direction=(0, -2, 0))
    spot = next(x for x in st.scene.lights if x.name == "spot")
    assert (spot.inner_cone_deg, spot.outer_cone_deg, spot.direction) == (40.0, 45.0, (0.0, -1.0, 0.0))


def test_selection_and_pick_ids():
    scene = make_scene()
    st = AppState(scene)
    assert st.select_pick(3) == Selection("object", "crate")
    assert pick_id_of(scene, st.selection) == 3
    assert st.select_pick(-2) == Selection("light", "spot")
    assert pick_id_of(scene, st.selection) == -2
    assert st.select_pick(0) is None and st.selection is None
    assert st.select_pick(99) is None
    with pytest.raises(EditError):
        st.select("light", "nope")
    st.select("object", "ball")
    st.remove_object("ball")
    assert st.selection is None and all(k.target != "ball" for k in st.scene.animation)


def test_camera_navigation_is_not_undone_but_panel_edits_are():
    st = AppState(make_scene())
    cam = st.scene.camera
    st.set_camera(cc.orbit(cam, 50, 10))
    assert st.undo_label is None and st.dirty
    st.set_camera(dataclasses.replace(st.scene.camera, fov_y_deg=60.0), record=True)
    assert st.undo_label == "camera"
    for bad in (
        dataclasses.replace(cam, fov_y_deg=0.0),
        dataclasses.replace(cam, fov_y_deg=180.0),
        dataclasses.replace(cam, near=0.0),
        dataclasses.replace(cam, far=0.01),
        dataclasses.replace(cam, target=cam.position),
        dataclasses.replace(cam, up=(0.0, 0.0, 0.0)),
        dataclasses.replace(cam, up=tuple(np.subtract(cam.target, cam.position))),
    ):
        with pytest.raises(EditError):
            st.set_camera(bad, record=True)


def test_ambient_background():
    st = AppState(make_scene())
    st.set_ambient(color=(1.0, 0.5, 0.25), intensity=0.3)
    assert st.scene.ambient == Ambient((1.0, 0.5, 0.25), 0.3)
    with pytest.raises(EditError):
        st.set_ambient(intensity=-0.1)
    st.set_background((0.1, 0.2, 0.3))
    assert st.scene.background == (0.1, 0.2, 0.3)
    st.undo()
    st.undo()
    assert st.scene.ambient == Ambient(intensity=0.2) and st.scene.background == (0.05, 0.06, 0.08)


def test_animation_time_and_display_scene():
    st = AppState(make_scene())
    assert st.duration == 2.0
    st.toggle_play()
    st.tick(0.5)
    assert st.time == pytest.approx(0.5)
    shown = st.display_scene()
    assert shown.object("ball").translation == pytest.approx(
        scene_at(st.scene, 0.5).object("ball").translation
    )
    assert st.display_scene() is shown  # cached until something changes
    st.tick(1.75)
    assert st.time == pytest.approx(0.25)  # looped
    st.loop = False
    st.tick(5.0)
    assert st.time == 2.0 and not st.playing
    st.set_time(-1.0)
    assert st.time == 0.0
    assert st.animated("ball") == {"translation"} and st.animated("crate") == set()
    st.animate = False
    st.set_time(1.0)
    assert st.display_scene().object("ball").translation == st.scene.object("ball").translation
    assert not AppState(Scene()).playing
    still = AppState(Scene())
    still.toggle_play()  # no key frames: a message, no playing
    assert not still.playing and still.messages


def test_repeated_messages_are_shown_once():
    """A message equal to the last is not added again, nor an error equal to one of the last
    ``REPEATS`` (two errors each frame); an error from further back, or an info message
    after another, is."""
    st = AppState(Scene())
    for _ in range(5):
        st.log("error", "a frame refused")
        st.log("error", "a panel failed")
    for text in ("screenshot x.png", "screenshot x.png", "saved", "screenshot x.png"):
        st.log("info", text)
    assert [m.text for m in st.messages] == [
        "a frame refused", "a panel failed", "screenshot x.png", "saved", "screenshot x.png"
    ]  # fmt: skip
    for k in range(REPEATS):
        st.log("info", f"step {k}")
    st.log("error", "a frame refused")
    assert st.messages[-1].text == "a frame refused" and len(st.messages) == 5 + REPEATS + 1


def test_view_settings_are_checked_before_any_is_set():
    """``ViewSettings.update`` (``--view``, a script's "view"): each setting checked against
    its choices, type or range, a bad one refused by name with what it takes, none set."""
    view = ViewSettings()
    view.update({"renderer": "raster", "debug": "shadow", "split": 1, "debug_light": 2, "adaptive": False})
    assert (view.renderer, view.debug, view.split, view.debug_light, view.adaptive) == (
        "raster",
        "shadow",
        1.0,
        2,
        False,
    )
    assert isinstance(view.split, float)
    view.update({"debug": None})
    assert view.debug is None
    for bad, said in (
        ({"debug": ""}, "view setting 'debug': expected one of null, 'ambient'"),
        ({"renderer": "truth"}, "'renderer': expected one of 'lightfield', 'raster', 'exact'; got 'truth'"),
        ({"field_maps": True}, "'field_maps': expected one of 'auto', 'on', 'off'"),
        ({"split": 1.5}, "'split': expected a number from 0 to 1; got 1.5"),
        ({"render_scale": "half"}, "'render_scale': expected a number from 0.1 to 1"),
        ({"target_ms": float("nan")}, "'target_ms': expected a number from 1; got nan"),
        ({"debug_light": 1.5}, "'debug_light': expected a whole number from 0; got 1.5"),
        ({"markers": 1}, "'markers': expected true or false; got 1"),
        ({"shadows": "on"}, "unknown view setting 'shadows'"),
    ):
        with pytest.raises(LightslabError, match=re.escape(said)):
            view.update({"compare": "side", **bad})
        assert view.compare == "off"


def test_unique_names_share_one_namespace():
    st = AppState(make_scene())
    assert st.unique_name("crate") == "crate_2"
    assert st.unique_name("new light!") == "new_light_"
    st.add_light("point", name="crate")
    assert st.scene.lights[-1].name == "crate_2"


def test_edited_scene_saves_and_loads_back_equal(tmp_path):
    st = AppState(make_scene())
    st.set_object("crate", translation=(0.9, 0.3, -0.4), rotation=quat_from_euler_deg((0, 35, 0)), scale=1.25)
    st.add_light("spot", position=(2.0, 2.5, -1.0))
    st.set_light("key", color=(1.0, 0.9, 0.8), range=9.0)
    st.set_camera(cc.orbit(st.scene.camera, 40, -15))
    st.set_ambient(intensity=0.1)
    path = tmp_path / "edited.toml"
    save_scene(st.scene, path)
    st.mark_saved(path)
    assert not st.dirty
    back = load_scene(path)
    assert back.camera == st.scene.camera
    assert back.ambient == st.scene.ambient
    assert back.lights == st.scene.lights
    for a, b in zip(back.objects, st.scene.objects, strict=True):
        assert (a.name, a.translation, a.rotation, a.scale, a.albedo) == (
            b.name,
            b.translation,
            b.rotation,
            b.scale,
            b.albedo,
        )
    assert len(back.animation) == len(st.scene.animation)


def test_recent_files(tmp_path):
    path = tmp_path / "cfg" / "recent.json"
    r = RecentFiles(path, limit=3)
    assert r.items == []
    for name in ("a.toml", "b.toml", "c.toml", "a.toml", "d.toml"):
        r.add(tmp_path / name)
    assert [p.rsplit("/", 1)[1] for p in r.items] == ["d.toml", "a.toml", "c.toml"]
    assert RecentFiles(path, limit=3).items == r.items
    path.write_text("{not json")
    assert RecentFiles(path).items == []


# --------------------------------------------------------------------------- camera math


def _dist(cam: Camera) -> float:
    return float(np.linalg.norm(np.subtract(cam.position, cam.target)))


def test_orbit_keeps_target_and_distance_and_clamps_pitch():
    cam = make_scene().camera
    d0 = _dist(cam)
    c = cam
    for _ in range(12):  # 12 x 100 px x 0.3 deg = 360 deg of yaw
        c = cc.orbit(c, 100, 0)
    assert c.target == cam.target
    assert _dist(c) == pytest.approx(d0, rel=1e-12)
    assert np.allclose(c.position, cam.position, atol=1e-9)
    turned = cc.orbit(cam, 300, 0)  # 90 deg: the camera went to the left of the target
    assert turned.position[0] == pytest.approx(-d0 * math.cos(math.asin((1.6 - 0.5) / d0)), rel=1e-9)
    top = cc.orbit(cam, 0, 10_000)
    elev = math.degrees(math.asin((top.position[1] - top.target[1]) / _dist(top)))
    assert elev == pytest.approx(cc.MAX_PITCH_DEG)
    assert _dist(top) == pytest.approx(d0)


def test_pan_moves_the_target_with_the_cursor():
    cam = make_scene().camera
    w, h = 640, 360
    moved = cc.pan(cam, 40, -25, h)
    xy, _ = cc.project(np.array([cam.target]), moved, w, h)
    print("target after a (40, -25) px pan at", xy[0] - [w / 2, h / 2])
    assert np.allclose(xy[0], [w / 2 + 40, h / 2 - 25], atol=1e-6)
    assert _dist(moved) == pytest.approx(_dist(cam))


def test_zoom_and_frame():
    cam = make_scene().camera
    z = cc.zoom(cam, 2)
    assert _dist(z) == pytest.approx(_dist(cam) * cc.ZOOM_PER_STEP**2)
    assert cc.zoom(z, -2).position == pytest.approx(cam.position)
    assert _dist(cc.zoom(cam, 1000)) == pytest.approx(cam.near)
    center, radius = np.array([5.0, 1.0, -3.0]), 2.0
    for aspect in (16 / 9, 0.5):
        framed = cc.frame_sphere(cam, center, radius, aspect)
        w, h = int(400 * aspect), 400
        # the sphere's silhouette extremes (perpendicular to the view) project inside the view
        right, up, fwd = cc.camera_basis(framed)
        pts = np.array([center + s * radius * a for s in (1, -1) for a in (right, up)])
        xy, front = cc.project(pts, framed, w, h)
        assert front.all()
        assert (
            (xy[:, 0] >= 0).all()
            and (xy[:, 0] <= w).all()
            and (xy[:, 1] >= 0).all()
            and (xy[:, 1] <= h).all()
        )
        assert np.allclose(framed.target, center)
        assert framed.far > _dist(framed) + radius
    assert cc.sphere_of_boxes([]) is None
    c, r = cc.sphere_of_boxes([np.array([[0, 0, 0], [1, 1, 1]]), np.array([[2, 0, 0], [3, 1, 1]])])
    assert np.allclose(c, [1.5, 0.5, 0.5]) and r == pytest.approx(math.sqrt(9 + 1 + 1) / 2)


# --------------------------------------------------------------------------- script driver


def test_script_driver_expands_actions():
    drv = ScriptDriver(
        [
            {"wait": 2},
            {"drag": [0, 0, 30, 0], "steps": 3, "shift": True},
            {"key": "z", "ctrl": True},
            {"exit": True},
        ]
    )
    frames = []
    while not drv.done:
        frames.append(drv.next_frame())
    assert frames[0] == [] and frames[1] == []
    assert frames[2] == [("pos", 0.0, 0.0), ("key", "left_shift", True), ("key", "mod_shift", True)]
    assert frames[3] == [("pos", 0.0, 0.0), ("button", 0, True)]
    assert [f[0][1] for f in frames[4:7]] == [10.0, 20.0, 30.0]
    assert frames[7] == [
        ("pos", 30.0, 0.0),
        ("button", 0, False),
        ("key", "left_shift", False),
        ("key", "mod_shift", False),
    ]
    assert frames[9] == [("key", "left_ctrl", True), ("key", "mod_ctrl", True), ("key", "z", True)]
    assert frames[10] == [("key", "z", False), ("key", "left_ctrl", False), ("key", "mod_ctrl", False)]
    assert frames[12] == [("action", {"exit": True})]


# --------------------------------------------------------------------------- background worker


def test_levels():
    assert levels_for(1280, 720) == [4, 2, 1]
    assert levels_for(160, 120) == [2, 1]
    assert levels_for(40, 30) == [1]


def test_exact_worker_is_progressive_and_newest_wins():
    """A job superseded while its first level renders publishes nothing; the newer one
    publishes its three levels. The first job's render signals when it has started and waits
    until the newer job is queued, so the superseding always happens mid-render."""
    started, gate = threading.Event(), threading.Event()
    calls = []

    def render(scene, w, h):
        calls.append((scene.background, w, h))
        if scene.background == (1.0, 0.0, 0.0):
            started.set()
            assert gate.wait(10), "the newer job was never queued"
        return np.full((h, w, 3), scene.background[0], np.float32)

    worker = ExactWorker(render)
    try:
        worker.submit_exact(ExactJob("old", Scene(background=(1.0, 0.0, 0.0)), 400, 200))
        assert started.wait(10), "the worker never started the first job"
        worker.submit_exact(ExactJob("new", Scene(background=(0.5, 0.0, 0.0)), 400, 200))
        gate.set()
        results: list[ExactResult] = []
        deadline = time.time() + 10
        while time.time() < deadline and not any(r.divisor == 1 for r in results):
            results += [r for r in worker.poll() if isinstance(r, ExactResult)]
            time.sleep(0.01)
    finally:
        worker.close()
    print("exact worker results:", [(r.key, r.divisor, r.image.shape) for r in results])
    assert [r.key for r in results] == ["new", "new", "new"]  # the stale job published nothing
    assert [r.divisor for r in results] == [4, 2, 1]
    assert results[-1].image.shape == (200, 400, 3) and results[0].image.shape == (50, 100, 3)
    # the old job rendered its first level only (dropped mid-render), then the new one's three
    assert calls == [((1.0, 0.0, 0.0), 100, 50), ((0.5, 0.0, 0.0), 100, 50), ((0.5, 0.0, 0.0), 200, 100),
                     ((0.5, 0.0, 0.0), 400, 200)]  # fmt: skip


def test_exact_worker_reports_errors():
    def render(scene, w, h):
        raise ValueError("boom")

    worker = ExactWorker(render)
    try:
        worker.submit_exact(ExactJob(1, Scene(), 64, 64))
        deadline = time.time() + 5
        out = []
        while time.time() < deadline and not out:
            out = worker.poll()
            time.sleep(0.01)
    finally:
        worker.close()
    assert out and out[0][0] == "error" and "boom" in out[0][1]
