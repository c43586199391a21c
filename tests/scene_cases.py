"""Scene-file cases shared by the scene, CLI and fuzz tests: a valid base scene, a TOML
writer for it, and the invalid variants with what their messages must name."""

from __future__ import annotations

import math
import re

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


def _key(k: str) -> str:
    """A TOML key: bare when it may be (``+x`` may not)."""
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _v(k)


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
        return "{ " + ", ".join(f"{_key(k)} = {_v(y)}" for k, y in x.items()) + " }"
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
