"""Scene files (docs/SCENE.md §1): every invalid input is refused with file, key and expectation;
save -> load is the identity; the demo scene is valid and its figure holds together."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from scene_cases import BASE, INVALID, dump

from lightslab.core.errors import SceneError
from lightslab.core.scene import SLAB_NAMES, Light, ObjectDesc, Primitive, Scene, SeenList, versions
from lightslab.core.scene_load import load_scene
from lightslab.core.scene_save import save_scene, scene_to_toml


@pytest.fixture
def scene_dir(tmp_path: Path) -> Path:
    (tmp_path / "mesh.ply").write_bytes(b"not read by the loader, only checked to exist")
    return tmp_path


def write(scene_dir: Path, d: dict, name: str = "scene.toml") -> Path:
    p = scene_dir / name
    p.write_text(dump(d))
    return p


def test_base_scene_loads(scene_dir: Path) -> None:
    s = load_scene(write(scene_dir, BASE))
    assert [o.name for o in s.objects] == ["floor", "ball", "thing"]
    assert s.objects[2].mesh == (scene_dir / "mesh.ply").resolve()
    assert s.objects[1].primitive == Primitive("sphere", {"radius": 0.5, "subdivisions": 3})
    assert s.objects[1].bake.slabs == ("+y", "-y")  # canonical order of SLAB_NAMES
    assert s.objects[0].bake.slabs == SLAB_NAMES
    assert s.lights[1].type == "spot" and s.lights[1].outer_cone_deg == 30.0
    assert len(s.animation) == 3 and s.animation[2].intensity == 10.0
    assert s.path == (scene_dir / "scene.toml").resolve()


@pytest.mark.parametrize("case", INVALID, ids=[c[0] for c in INVALID])
def test_invalid_scene_is_refused(scene_dir: Path, case) -> None:
    _, mutations, key, expected = case
    d = copy.deepcopy(BASE)
    for m in mutations:
        m(d)
    path = write(scene_dir, d)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    e = info.value
    print(str(e))
    assert e.file == str(path.resolve())
    assert e.key == key
    assert expected in e.expected
    assert str(e).startswith(f"{path.resolve()}: {key}: ")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SceneError) as info:
        load_scene(tmp_path / "absent.toml")
    print(info.value)
    assert info.value.file == str((tmp_path / "absent.toml").resolve())
    assert "not found" in info.value.expected


def test_toml_syntax_error_names_line(scene_dir: Path) -> None:
    p = scene_dir / "bad.toml"
    p.write_text("background = [0.0, 0.0, 0.0]\n[camera]\nposition = = [1]\n")
    with pytest.raises(SceneError) as info:
        load_scene(p)
    print(info.value)
    assert info.value.key == "line 3"
    assert "valid TOML" in info.value.expected


def test_not_utf8(scene_dir: Path) -> None:
    p = scene_dir / "bin.toml"
    p.write_bytes(b"background = \xff\xfe\n")
    with pytest.raises(SceneError, match="UTF-8"):
        load_scene(p)


def test_resolved_mesh_path_in_message(scene_dir: Path) -> None:
    d = copy.deepcopy(BASE)
    d["objects"][2]["mesh"] = "sub/../gone.obj"
    with pytest.raises(SceneError) as info:
        load_scene(write(scene_dir, d))
    print(info.value)
    assert str((scene_dir / "gone.obj").resolve()) in info.value.expected


def test_accepted_variants(scene_dir: Path) -> None:
    d = copy.deepcopy(BASE)
    d["objects"][1]["rotation"] = [0.0, 0.0, 0.0, 1.0009]  # within the 1e-3 tolerance
    d["objects"][1]["scale"] = 2  # integers are numbers
    d["objects"][0]["primitive"] = {"type": "plane", "size": [3.0, 2.0]}
    d["objects"].append({"name": "p2", "primitive": {"type": "plane", "size": 2}})
    d["objects"].append(
        {"name": "t", "primitive": {"type": "torus", "major_radius": 1.0, "minor_radius": 0.2}}
    )
    d["objects"].append({"name": "sub", "mesh": "sub/../mesh.ply"})
    d["lights"][1]["inner_cone_deg"] = 0.0  # glTF's default inner cone
    d["lights"].append(dict(d["lights"][1], name="hard", inner_cone_deg=25.0, outer_cone_deg=25.0))
    d["lights"][0]["range"] = 0.0
    del d["animation"]
    s = load_scene(write(scene_dir, d))
    assert s.objects[0].primitive.params == {"size": (3.0, 2.0)}
    assert s.objects[3].primitive.params == {"size": 2.0}
    assert s.objects[1].scale == 2.0 and isinstance(s.objects[1].scale, float)
    assert s.objects[5].mesh == (scene_dir / "mesh.ply").resolve()
    assert s.animation == []


def test_bake_subtable_form(scene_dir: Path) -> None:
    """[objects.bake] as a sub-table is the same as the inline form."""
    text = dump({k: v for k, v in BASE.items() if k not in ("objects", "lights", "animation")})
    text += '[[objects]]\nname = "a"\nprimitive = { type = "box", extents = [1, 1, 1] }\n'
    text += '[objects.bake]\nuv = 4\nslabs = ["+z"]\n[objects.primitive_typo]\nx = 1\n'
    p = scene_dir / "sub.toml"
    p.write_text(text)
    with pytest.raises(SceneError) as info:
        load_scene(p)
    assert info.value.key == "objects[0].primitive_typo"
    p.write_text(text.rsplit("[objects.primitive_typo]", 1)[0])
    s = load_scene(p)
    assert s.objects[0].bake.uv == 4 and s.objects[0].bake.slabs == ("+z",)


def test_assets_prefix(scene_dir: Path, monkeypatch) -> None:
    assets = scene_dir / "assets"
    assets.mkdir()
    (assets / "m.obj").write_text("v 0 0 0\n")
    d = copy.deepcopy(BASE)
    d["objects"][2]["mesh"] = "@assets/m.obj"
    p = write(scene_dir, d)
    assert load_scene(p, assets_dir=assets).objects[2].mesh == (assets / "m.obj").resolve()
    monkeypatch.setenv("LIGHTSLAB_ASSETS", str(assets))
    assert load_scene(p).objects[2].mesh == (assets / "m.obj").resolve()
    with pytest.raises(SceneError) as info:
        load_scene(p, assets_dir=scene_dir / "elsewhere")
    print(info.value)
    assert info.value.key == "objects[2].mesh"


def test_gltf_node_reference(scene_dir: Path, assets_dir: Path) -> None:
    d = copy.deepcopy(BASE)
    d["objects"][2]["mesh"] = str(assets_dir / "CesiumMilkTruck.glb") + "#2"
    s = load_scene(write(scene_dir, d))
    assert str(s.objects[2].mesh) == f"{(assets_dir / 'CesiumMilkTruck.glb').resolve()}#2"
    d["objects"][2]["mesh"] = str(assets_dir / "CesiumMilkTruck.glb") + "#Wheelz"
    with pytest.raises(SceneError) as info:
        load_scene(write(scene_dir, d))
    print(info.value)
    assert info.value.key == "objects[2].mesh"
    assert "no node 'Wheelz'" in info.value.expected and "0, 2, 4" in info.value.expected


# --- save ------------------------------------------------------------------------------------


def _same(a, b) -> bool:
    return dataclasses.replace(a, path=None) == dataclasses.replace(b, path=None)


def test_round_trip(scene_dir: Path) -> None:
    s = load_scene(write(scene_dir, BASE))
    out = scene_dir / "saved" / "copy.toml"
    out.parent.mkdir()
    save_scene(s, out)
    text = out.read_text()
    assert 'mesh = "../mesh.ply"' in text  # relative to the destination
    s2 = load_scene(out)
    assert _same(s, s2)
    assert s2.path == out.resolve()
    assert sorted(p.name for p in out.parent.iterdir()) == ["copy.toml"]  # no temp left over


def test_round_trip_awkward_values(scene_dir: Path) -> None:
    s = load_scene(write(scene_dir, BASE))
    s.objects[1].translation = (1e-17, -3.0000000000000004, 12345678.9)
    s.objects[1].rotation = (0.0, 0.7071067811865476, 0.0, 0.7071067811865476)
    s.objects[0].primitive = Primitive("plane", {"size": (2.5, 1.0)})
    s.lights[0].intensity = 1e14  # below MAX_MAGNITUDE (1e15)
    s.background = (0.1, 0.2, 0.30000000000000004)
    out = scene_dir / 'we"ird \\ name.toml'
    save_scene(s, out)
    assert _same(s, load_scene(out))


def test_save_is_atomic_on_failure(scene_dir: Path) -> None:
    s = load_scene(write(scene_dir, BASE))
    out = scene_dir / "keep.toml"
    out.write_text("old contents\n")
    s.lights[0].intensity = math.nan  # cannot be written
    with pytest.raises(ValueError):
        save_scene(s, out)
    assert out.read_text() == "old contents\n"
    assert sorted(p.name for p in scene_dir.iterdir()) == ["keep.toml", "mesh.ply", "scene.toml"]


def test_saved_files_get_a_new_file_s_permissions(scene_dir: Path) -> None:
    """A saved scene (written through a temp file, which ``mkstemp`` makes 0600) is readable
    as any new file is under the process's umask: 0644 under 022, 0640 under 027."""
    s = load_scene(write(scene_dir, BASE))
    old = os.umask(0o022)
    try:
        for umask, mode in ((0o022, 0o644), (0o027, 0o640)):
            os.umask(umask)
            out = scene_dir / f"saved_{umask:o}.toml"
            save_scene(s, out)
            assert stat.S_IMODE(out.stat().st_mode) == mode, oct(out.stat().st_mode)
    finally:
        os.umask(old)


def test_save_to_bad_place(scene_dir: Path) -> None:
    s = load_scene(write(scene_dir, BASE))
    with pytest.raises(SceneError) as info:
        save_scene(s, scene_dir / "no" / "such" / "dir.toml")
    print(info.value)
    (scene_dir / "adir").mkdir()
    with pytest.raises(SceneError):
        save_scene(s, scene_dir / "adir")
    assert not [p for p in scene_dir.iterdir() if p.name.endswith(".tmp")]


def test_save_assets_prefix(scene_dir: Path) -> None:
    assets = scene_dir / "assets"
    assets.mkdir()
    (assets / "m.obj").write_text("v 0 0 0\n")
    d = copy.deepcopy(BASE)
    d["objects"][2]["mesh"] = "@assets/m.obj"
    s = load_scene(write(scene_dir, d), assets_dir=assets)
    text = scene_to_toml(s, scene_dir / "x.toml", assets_dir=assets)
    assert 'mesh = "@assets/m.obj"' in text


# --- demo ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demo(request):
    from lightslab.core.demo import load_demo_scene
    from lightslab.core.scene_load import find_assets_dir

    return load_demo_scene(find_assets_dir())


def test_demo_scene_is_valid(demo) -> None:
    from lightslab.core.animation import animation_duration
    from lightslab.core.demo import LIMBS, demo_scene_path

    names = [o.name for o in demo.objects]
    figure = [n for n in names if n not in ("floor", "duck", "bunny")]
    print("objects:", names, "keys:", len(demo.animation))
    assert len(figure) == 11 and len(LIMBS) == 8
    assert {lt.type for lt in demo.lights} == {"point", "spot"}
    assert animation_duration(demo) == pytest.approx(4.0)
    assert demo.camera.position == (0.0, 1.4, 4.5) and demo.camera.target == (0.0, 0.9, 0.0)
    text = demo_scene_path().read_text()
    assert '"@assets/Duck.glb"' in text and "/work/" not in text


def test_demo_toml_matches_generator(demo) -> None:
    """The packaged TOML is what ``_generate`` writes now (regenerate after editing demo.py)."""
    from lightslab.core.demo import build_demo_scene
    from lightslab.core.scene_load import find_assets_dir

    built = build_demo_scene(find_assets_dir())
    for o in built.objects:
        if o.mesh is not None:
            o.mesh = o.mesh.resolve()
        if o.primitive is not None:  # the loader stores vectors as float tuples
            o.primitive.params = {
                k: tuple(float(x) for x in v) if isinstance(v, tuple) else v
                for k, v in o.primitive.params.items()
            }
    assert _same(built, demo)


def _world_points(obj, mesh) -> np.ndarray:
    from lightslab.core.geometry import transform_points

    return np.concatenate([transform_points(obj.model_matrix(), p.positions) for p in mesh.parts])


def _cap(obj, sign: float) -> np.ndarray:
    """World position of a capsule's top (+1) or bottom (-1) cap centre."""
    from lightslab.core.geometry import quat_to_matrix

    h = float(obj.primitive.params["height"])
    return np.asarray(obj.translation) + quat_to_matrix(obj.rotation) @ [0.0, sign * h / 2, 0.0]


def test_demo_figure_holds_together(demo) -> None:
    """Joints coincide at and between keys; shoulders and hips stay fixed on the torso."""
    from lightslab.core.animation import scene_at
    from lightslab.core.demo import LIMBS

    worst_joint, worst_anchor = 0.0, 0.0
    rest = {}
    for t in np.linspace(0.0, 4.0, 53):  # 53 samples: most fall between keys
        s = scene_at(demo, float(t))
        torso = np.asarray(s.object("torso_upper").translation)
        pelvis = np.asarray(s.object("torso_lower").translation)
        for limb in LIMBS:
            obj = s.object(limb.name)
            top = _cap(obj, +1)
            if limb.parent is not None:
                gap = np.linalg.norm(top - _cap(s.object(limb.parent), -1))
                worst_joint = max(worst_joint, gap)
            else:
                anchor = top - (torso if limb.name.startswith("arm") else pelvis)
                rest.setdefault(limb.name, anchor)
                worst_anchor = max(worst_anchor, np.linalg.norm(anchor - rest[limb.name]))
    print(
        f"worst elbow/knee gap {worst_joint * 1000:.3f} mm, shoulder/hip drift {worst_anchor * 1000:.3f} mm"
    )
    assert worst_joint < 8e-4  # measured 0.592 mm
    assert worst_anchor < 8e-4  # measured 0.554 mm


def test_demo_parts_touch_and_stand(demo) -> None:
    """Neighbouring parts' boxes touch (gap below a tolerance from the primitive sizes), no part
    sinks into the floor, a foot is on it, and the meshes have the requested sizes."""
    from lightslab.core.animation import scene_at
    from lightslab.core.demo import NEIGHBOURS
    from lightslab.core.mesh import load_object_mesh

    meshes = {o.name: load_object_mesh(o) for o in demo.objects}
    worst_gap, lowest, highest_low = 0.0, math.inf, -math.inf
    for t in np.arange(0.0, 4.0 + 1e-9, 0.25):
        s = scene_at(demo, float(t))
        boxes, low = {}, math.inf
        for o in s.objects:
            p = _world_points(o, meshes[o.name])
            boxes[o.name] = (p.min(axis=0), p.max(axis=0))
            if o.name not in ("floor", "duck", "bunny"):
                low = min(low, p[:, 1].min())
        for a, b in NEIGHBOURS:
            (alo, ahi), (blo, bhi) = boxes[a], boxes[b]
            gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(alo - bhi, blo - ahi))))
            worst_gap = max(worst_gap, gap)
        lowest, highest_low = min(lowest, low), max(highest_low, low)
    # tolerance: 5 % of the thinnest limb radius (0.045) — a visible gap would be larger
    tol = 0.05 * 0.045
    print(f"worst neighbour gap {worst_gap:.5f} (tol {tol:.5f}); figure lowest point in "
          f"[{lowest:.5f}, {highest_low:.5f}]")  # fmt: skip
    assert worst_gap <= tol
    assert -1e-3 < lowest and highest_low < 1e-3  # the lowest foot is on the floor at every key
    for name, size in (("duck", 0.8), ("bunny", 0.6)):
        o = demo.object(name)
        p = _world_points(o, meshes[name])
        extent = p.max(axis=0) - p.min(axis=0)
        print(f"{name}: world extent {extent.round(4)}, bottom {p[:, 1].min():.5f}")
        assert max(extent) == pytest.approx(size, rel=0.02)
        assert abs(p[:, 1].min()) < 1e-3
    floor = boxes["floor"]
    assert abs(floor[1][1]) < 1e-9 and floor[1][0] - floor[0][0] == pytest.approx(6.0)


def test_seen_lists_notice_edits_and_list_changes() -> None:
    """``SeenList``: the same list of unedited objects is the same; an attribute set on any
    of them, an object added, taken away, swapped for another or reordered is not; nor is a
    list of lights after one of them is edited."""
    objects = [ObjectDesc(name=f"o{i}", primitive=Primitive("sphere")) for i in range(3)]
    seen = SeenList()
    assert not seen.same(objects)
    seen.see(objects)
    assert seen.same(objects) and seen.same(list(objects))
    objects[1].translation = (1.0, 0.0, 0.0)
    assert not seen.same(objects)
    seen.see(objects)
    for changed in (
        objects[:2],
        [*objects, ObjectDesc(name="o3")],
        objects[::-1],
        [objects[0], dataclasses.replace(objects[1], name="x"), objects[2]],
    ):
        seen.see(objects)
        assert not seen.same(changed)
    seen.see(objects)
    objects[2].scale = 2.0  # (an edit after the list was seen, of an object in it)
    assert not seen.same(objects)
    lights = [Light(name="a"), Light(name="b")]
    seen.see(lights)
    assert seen.same(lights)
    lights[1].intensity = 2.0
    assert not seen.same(lights)


def test_seen_lists_compare_copies_by_version_once(monkeypatch) -> None:
    """``SeenList.same`` of equal items that are other objects: a ``Scene.copy``'s (of the
    same versions) is found the same without comparing any two items field by field, an
    equal list made anew (other versions) by comparing them once; either is then kept, so
    that the next check is by identity. Neither is the same after an edit."""
    scene = Scene(objects=[ObjectDesc(name=f"o{i}", primitive=Primitive("sphere")) for i in range(5)])
    copy = scene.copy()
    anew = [dataclasses.replace(o) for o in scene.objects]
    other = [*anew[:4], dataclasses.replace(anew[4], name="x")]
    lights = [Light(name="a")], [Light(name="a")], [Light(name="b")]
    compared = []
    field_by_field = ObjectDesc.__eq__
    monkeypatch.setattr(ObjectDesc, "__eq__", lambda a, b: compared.append(1) or field_by_field(a, b))
    seen = SeenList()
    seen.see(scene.objects)
    assert seen.same(copy.objects) and not compared
    assert seen.same(copy.objects) and not compared
    assert seen.same(anew) and len(compared) == 5
    assert seen.same(anew) and len(compared) == 5
    assert seen.changed(anew).tolist() == []
    assert not seen.same(other)
    anew[3].scale = 2.0
    assert not seen.same(anew) and not seen.same(copy.objects)
    unlit = SeenList(track=False)
    unlit.see(lights[0])
    assert unlit.same(lights[1]) and not unlit.same(lights[2])


def test_seen_lists_read_the_versions_once_a_look() -> None:
    """``SeenList.versions``: the versions the last ``same`` read of a list it found other,
    for the caller's look that follows; read again after another check, even of the same list
    with one of its items replaced (no edit counted)."""
    scene = Scene(objects=[ObjectDesc(name=f"o{i}", primitive=Primitive("sphere")) for i in range(5)])
    moved = scene.copy().objects
    moved[2] = dataclasses.replace(moved[2], scale=3.0)
    other = dataclasses.replace(moved[4], scale=4.0)
    seen = SeenList()
    seen.see(scene.objects)
    assert not seen.same(moved)
    now = seen.versions(moved)
    assert np.array_equal(now, versions(moved)) and seen.versions(moved) is now
    assert seen.changed(moved, now).tolist() == [2]
    seen.see(moved, now)
    moved[4] = other
    assert not seen.same(moved)
    assert np.array_equal(seen.versions(moved), versions(moved)) and seen.changed(moved).tolist() == [4]


def test_seen_lists_name_the_items_that_changed() -> None:
    """``SeenList.changed``: the indices of the items edited since the list was seen, or not
    the same items at their places (an equal object made anew included); none for the same
    list, nor for a ``Scene.copy`` of it; None before any list was seen, or for a list of
    another length."""
    objects = [ObjectDesc(name=f"o{i}", primitive=Primitive("sphere")) for i in range(6)]
    seen = SeenList()
    assert seen.changed(objects) is None
    seen.see(objects)
    assert seen.changed(objects).tolist() == [] and seen.changed(list(objects)).tolist() == []
    objects[4].translation = (1.0, 0.0, 0.0)
    objects[1].albedo = objects[1].albedo  # (an edit, even to the same value)
    now = list(objects)
    now[2] = dataclasses.replace(objects[2])  # equal, but another object
    assert seen.changed(now).tolist() == [1, 2, 4]
    assert seen.changed(objects[:5]) is None
    seen.see(now)
    assert seen.changed(now).tolist() == []
    assert seen.changed(objects).tolist() == [2]  # (the object that was swapped back)
    lights = [Light(name="a"), Light(name="b")]
    seen.see(lights)
    lights[0].position = (0.0, 5.0, 0.0)
    assert seen.changed(lights).tolist() == [0]
    scene = Scene(objects=list(objects), lights=lights)
    copy = scene.copy()
    seen.see(scene.objects)
    assert seen.changed(copy.objects).tolist() == []  # (unedited copies)
    copy.objects[3].scale = 3.0
    scene.objects[5].translation = (0.0, 2.0, 0.0)  # the original edited after it was copied
    seen.see(scene.objects)
    assert seen.changed(copy.objects).tolist() == [3, 5]
    # the versions read once by the caller, for both calls; a list that keeps none refuses
    now = versions(copy.objects)
    assert seen.changed(copy.objects, now).tolist() == [3, 5]
    seen.see(copy.objects, now)
    assert seen.changed(copy.objects).tolist() == []
    untracked = SeenList(track=False)
    untracked.see(lights)
    assert untracked.same(lights)
    with pytest.raises(ValueError, match="track=False"):
        untracked.changed(lights)
