"""Scene files (SCENE.md §1): every invalid input is refused with file, key and expectation;
save -> load is the identity; the demo scene is valid and its figure holds together."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from lightslab.core.errors import SceneError
from lightslab.core.scene import SLAB_NAMES, Primitive
from lightslab.core.scene_load import load_scene
from lightslab.core.scene_save import save_scene, scene_to_toml

BASE = {
    "background": [0.0, 0.0, 0.0],
    "camera": {"position": [0.0, 1.2, 4.0], "target": [0.0, 0.8, 0.0], "fov_y_deg": 45.0},
    "ambient": {"color": [1.0, 1.0, 1.0], "intensity": 0.15},
    "objects": [
        {"name": "floor", "primitive": {"type": "box", "extents": [4.0, 0.1, 4.0]}},
        {
            "name": "ball",
            "primitive": {"type": "sphere", "radius": 0.5},
            "translation": [0.0, 0.5, 0.0],
            "rotation": [0.0, 0.0, 0.0, 1.0],
            "scale": 1.0,
            "bake": {"uv": 8, "st": 16, "slabs": ["-y", "+y"]},
        },
        {"name": "thing", "mesh": "mesh.ply", "albedo": [0.8, 0.7, 0.6]},
    ],
    "lights": [
        {
            "name": "key",
            "type": "point",
            "position": [2.0, 3.0, 2.0],
            "color": [1.0, 1.0, 1.0],
            "intensity": 20.0,
        },
        {
            "name": "spot",
            "type": "spot",
            "position": [0.0, 3.0, 0.0],
            "color": [1.0, 1.0, 1.0],
            "intensity": 5.0,
            "direction": [0.0, -1.0, 0.0],
            "inner_cone_deg": 20.0,
            "outer_cone_deg": 30.0,
        },
    ],
    "animation": [
        {"target": "ball", "time": 0.0, "translation": [0.0, 0.5, 0.0]},
        {
            "target": "ball",
            "time": 1.0,
            "translation": [1.0, 0.5, 0.0],
            "rotation": [0.0, 0.0, 0.38268343, 0.92387953],
        },
        {"target": "key", "time": 1.0, "intensity": 10.0},
    ],
}


def _v(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(x, int):
        return str(x)
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, list):
        return "[" + ", ".join(_v(y) for y in x) + "]"
    if isinstance(x, dict):
        return "{ " + ", ".join(f"{k} = {_v(y)}" for k, y in x.items()) + " }"
    raise TypeError(x)


def dump(d: dict) -> str:
    """Just enough TOML for the tests (NaN and inf included, nested tables inline)."""
    lines = [f"{k} = {_v(v)}" for k, v in d.items() if not isinstance(v, dict | list)]
    lines += [f"{k} = {_v(v)}" for k, v in d.items() if isinstance(v, list) and not v]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_v(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {_v(vv)}" for kk, vv in item.items()]
        elif isinstance(v, list) and v:
            lines.insert(0, f"{k} = {_v(v)}")
    return "\n".join(lines) + "\n"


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


def _set(path: str, value):
    """Mutation: set (or with value=DEL delete) the key at a dotted path like objects.1.scale."""

    def apply(d: dict) -> None:
        parts = path.split(".")
        node = d
        for p in parts[:-1]:
            node = node[int(p)] if isinstance(node, list) else node[p]
        last = parts[-1]
        if value is DEL:
            if isinstance(node, list):
                del node[int(last)]
            else:
                del node[last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return apply


DEL = object()

# (id, mutations, key in the message, text the expectation must contain)
INVALID = [
    ("unknown-top", [_set("backgroud", [0.0, 0.0, 0.0])], "backgroud", "unknown key"),
    ("unknown-camera", [_set("camera.fov", 45.0)], "camera.fov", "unknown key"),
    ("unknown-ambient", [_set("ambient.power", 1.0)], "ambient.power", "unknown key"),
    ("unknown-object", [_set("objects.1.albdo", [1.0, 1.0, 1.0])], "objects[1].albdo", "unknown"),
    ("unknown-bake", [_set("objects.1.bake.uvv", 4)], "objects[1].bake.uvv", "unknown key"),
    ("unknown-prim", [_set("objects.0.primitive.radius", 1.0)], "objects[0].primitive.radius", "unknown"),
    ("unknown-light", [_set("lights.0.colour", [1.0, 1.0, 1.0])], "lights[0].colour", "unknown"),
    ("unknown-anim", [_set("animation.0.scale", 2.0)], "animation[0].scale", "unknown key"),
    ("string-number", [_set("camera.fov_y_deg", "45")], "camera.fov_y_deg", "expected a number"),
    ("bool-number", [_set("ambient.intensity", True)], "ambient.intensity", "expected a number"),
    ("int-name", [_set("objects.0.name", 3)], "objects[0].name", "expected a string"),
    ("nan", [_set("objects.1.translation", [0.0, math.nan, 0.0])], "objects[1].translation[1]", "finite"),
    ("inf", [_set("lights.0.intensity", math.inf)], "lights[0].intensity", "finite"),
    ("nan-scale", [_set("objects.1.scale", math.nan)], "objects[1].scale", "finite"),
    ("vec-short", [_set("camera.position", [0.0, 1.0])], "camera.position", "3 numbers"),
    ("vec-long", [_set("objects.1.translation", [0.0, 1.0, 2.0, 3.0])], "objects[1].translation", "got 4"),
    ("vec-item", [_set("lights.0.position", [0.0, "a", 0.0])], "lights[0].position[1]", "number"),
    ("quat", [_set("objects.1.rotation", [0.0, 0.0, 0.0, 1.2])], "objects[1].rotation", "|q| = 1.2"),
    ("quat-len", [_set("objects.1.rotation", [0.0, 0.0, 1.0])], "objects[1].rotation", "unit quaternion"),
    ("quat-anim", [_set("animation.1.rotation", [0.0, 0.0, 0.5, 0.5])], "animation[1].rotation", "unit quaternion"),
    ("scale-list", [_set("objects.1.scale", [1.0, 2.0, 1.0])], "objects[1].scale", "uniform scale only"),
    ("scale-uniform-list", [_set("objects.1.scale", [2.0, 2.0, 2.0])], "objects[1].scale", "uniform"),
    ("scale-zero", [_set("objects.1.scale", 0.0)], "objects[1].scale", "> 0"),
    ("scale-neg", [_set("objects.1.scale", -1.0)], "objects[1].scale", "> 0"),
    ("albedo-neg", [_set("objects.2.albedo", [0.5, -0.1, 0.5])], "objects[2].albedo", ">= 0"),
    ("bg-len", [_set("background", [0.0, 0.0])], "background", "RGB"),
    ("intensity-neg", [_set("lights.0.intensity", -1.0)], "lights[0].intensity", ">= 0"),
    ("range-neg", [_set("lights.0.range", -2.0)], "lights[0].range", ">= 0"),
    ("ambient-neg", [_set("ambient.intensity", -0.1)], "ambient.intensity", ">= 0"),
    ("anim-intensity-neg", [_set("animation.2.intensity", -1.0)], "animation[2].intensity", ">= 0"),
    ("cone-wider", [_set("lights.1.inner_cone_deg", 35.0)], "lights[1].inner_cone_deg", "not be wider"),
    ("cone-neg", [_set("lights.1.inner_cone_deg", -1.0)], "lights[1].inner_cone_deg", "[0,"),
    ("cone-big", [_set("lights.1.outer_cone_deg", 95.0)], "lights[1].outer_cone_deg", "(0, 90]"),
    ("cone-zero", [_set("lights.1.outer_cone_deg", 0.0)], "lights[1].outer_cone_deg", "(0, 90]"),
    ("spot-nodir", [_set("lights.1.direction", DEL)], "lights[1].direction", "needs a direction"),
    ("spot-zerodir", [_set("lights.1.direction", [0.0, 0.0, 0.0])], "lights[1].direction", "non-zero"),
    ("spot-key-on-point", [_set("lights.0.outer_cone_deg", 30.0)], "lights[0].outer_cone_deg", "spot"),
    ("light-type", [_set("lights.0.type", "directional")], "lights[0].type", '"point" or "spot"'),
    ("light-nocolor", [_set("lights.0.color", DEL)], "lights[0].color", "required"),
    ("dup-object", [_set("objects.2.name", "floor")], "objects[2].name", "already used by objects[0]"),
    ("dup-light-object", [_set("lights.0.name", "ball")], "lights[0].name", "already used by objects[1]"),
    ("dup-light", [_set("lights.1.name", "key")], "lights[1].name", "already used by lights[0]"),
    ("bad-name", [_set("objects.1.name", "my ball")], "objects[1].name", "letters, digits"),
    ("empty-name", [_set("lights.0.name", "")], "lights[0].name", "letters, digits"),
    ("mesh-and-prim", [_set("objects.2.primitive", {"type": "sphere", "radius": 1.0})], "objects[2]", "exactly one"),
    ("neither", [_set("objects.0.primitive", DEL)], "objects[0]", "exactly one of mesh or primitive"),
    ("prim-type", [_set("objects.0.primitive", {"type": "cone", "radius": 1.0})], "objects[0].primitive.type", "box, sphere"),
    ("prim-notype", [_set("objects.0.primitive", {"extents": [1.0, 1.0, 1.0]})], "objects[0].primitive.type", "missing"),
    ("box-missing", [_set("objects.0.primitive", {"type": "box"})], "objects[0].primitive.extents", "missing"),
    ("box-zero", [_set("objects.0.primitive.extents", [1.0, 0.0, 1.0])], "objects[0].primitive.extents", "> 0"),
    ("box-len", [_set("objects.0.primitive.extents", [1.0, 1.0])], "objects[0].primitive.extents", "3 numbers"),
    ("sphere-r0", [_set("objects.1.primitive.radius", 0.0)], "objects[1].primitive.radius", "> 0"),
    ("sphere-subdiv-float", [_set("objects.1.primitive.subdivisions", 2.5)], "objects[1].primitive.subdivisions", "integer"),
    ("sphere-subdiv-zero", [_set("objects.1.primitive.subdivisions", 0)], "objects[1].primitive.subdivisions", "1..7"),
    ("capsule-noheight", [_set("objects.1.primitive", {"type": "capsule", "radius": 0.1})], "objects[1].primitive.height", "missing"),
    ("capsule-neg", [_set("objects.1.primitive", {"type": "capsule", "radius": 0.1, "height": -1.0})], "objects[1].primitive.height", "> 0"),
    ("cylinder-extra", [_set("objects.1.primitive", {"type": "cylinder", "radius": 0.1, "height": 1.0, "sections": 8})], "objects[1].primitive.sections", "unknown"),
    ("torus-missing", [_set("objects.1.primitive", {"type": "torus", "major_radius": 1.0})], "objects[1].primitive.minor_radius", "missing"),
    ("plane-len", [_set("objects.0.primitive", {"type": "plane", "size": [1.0]})], "objects[0].primitive.size", "2 numbers"),
    ("plane-neg", [_set("objects.0.primitive", {"type": "plane", "size": -1.0})], "objects[0].primitive.size", "> 0"),
    ("uv-zero", [_set("objects.1.bake.uv", 0)], "objects[1].bake.uv", "1..256"),
    ("uv-big", [_set("objects.1.bake.uv", 300)], "objects[1].bake.uv", "1..256"),
    ("uv-float", [_set("objects.1.bake.uv", 8.0)], "objects[1].bake.uv", "integer"),
    ("st-small", [_set("objects.1.bake.st", 1)], "objects[1].bake.st", "2..1024"),
    ("st-big", [_set("objects.1.bake.st", 2048)], "objects[1].bake.st", "2..1024"),
    ("slabs-empty", [_set("objects.1.bake.slabs", [])], "objects[1].bake.slabs", "non-empty"),
    ("slabs-unknown", [_set("objects.1.bake.slabs", ["+y", "+w"])], "objects[1].bake.slabs[1]", "'+x'"),
    ("slabs-repeat", [_set("objects.1.bake.slabs", ["+y", "-y", "+y"])], "objects[1].bake.slabs[2]", "repeats"),
    ("slabs-string", [_set("objects.1.bake.slabs", "+y")], "objects[1].bake.slabs", "list"),
    ("cam-same", [_set("camera.target", [0.0, 1.2, 4.0])], "camera.target", "different from position"),
    ("cam-up", [_set("camera.target", [0.0, 0.0, 4.0])], "camera.up", "not parallel"),
    ("cam-up-zero", [_set("camera.up", [0.0, 0.0, 0.0])], "camera.up", "non-zero"),
    ("fov-zero", [_set("camera.fov_y_deg", 0.0)], "camera.fov_y_deg", "(0, 180)"),
    ("fov-180", [_set("camera.fov_y_deg", 180.0)], "camera.fov_y_deg", "(0, 180)"),
    ("near-zero", [_set("camera.near", 0.0)], "camera.near", "> 0"),
    ("far-near", [_set("camera.near", 1.0), _set("camera.far", 1.0)], "camera.far", "far > near"),
    ("no-camera", [_set("camera", DEL)], "camera", "required"),
    ("no-cam-pos", [_set("camera.position", DEL)], "camera.position", "required"),
    ("no-ambient", [_set("ambient", DEL)], "ambient", "required"),
    ("objects-table", [_set("objects", 3)], "objects", "array of tables"),
    ("anim-target", [_set("animation.0.target", "nobody")], "animation[0].target", "object or light"),
    ("anim-color-obj", [_set("animation.0.color", [1.0, 0.0, 0.0])], "animation[0].color", "light target"),
    ("anim-intensity-obj", [_set("animation.0.intensity", 1.0)], "animation[0].intensity", "light target"),
    ("anim-nan", [_set("animation.0.time", math.nan)], "animation[0].time", "finite"),
    ("anim-neg", [_set("animation.0.time", -1.0)], "animation[0].time", ">= 0"),
    ("anim-notime", [_set("animation.0.time", DEL)], "animation[0].time", "required"),
    ("anim-empty", [_set("animation.0.translation", DEL)], "animation[0]", "at least one of"),
    ("anim-dup", [_set("animation.1.time", 0.0)], "animation[1].translation", "animation[0] already"),
    ("mesh-missing", [_set("objects.2.mesh", "nope.ply")], "objects[2].mesh", "not found"),
    ("mesh-empty", [_set("objects.2.mesh", "")], "objects[2].mesh", "empty"),
    ("mesh-node-missing-file", [_set("objects.2.mesh", "nope.glb#wheel")], "objects[2].mesh", "not found"),
    ("mesh-node-empty", [_set("objects.2.mesh", "mesh.ply#")], "objects[2].mesh", "node name"),
]  # fmt: skip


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
