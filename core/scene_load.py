"""Read scene files (docs/SCENE.md §1): strict validation before any GL work.

Every rule of the contract is checked here, so the baker, the renderers and the viewer can
trust a ``Scene``: a bad file is refused with ``SceneError(file, key, expected)`` naming the
key path (``objects[2].rotation``) and what was expected. Unknown keys are errors at every
level: a typo must not silently change a render.

Extensions to docs/SCENE.md (all optional, nothing in the contract changes meaning):

- Keys docs/SCENE.md does not mark optional are required (camera position/target/fov_y_deg,
  ambient color/intensity, object name + mesh or primitive, light name/type/position/color/
  intensity, animation target/time). Every ``[objects.bake]`` key is optional.
- ``mesh = "@assets/Duck.glb"``: resolved in the assets folder (``assets_dir`` argument, else
  ``$LIGHTSLAB_ASSETS``, else the meshes shipped in ``lightslab/assets``), so the packaged demo
  scene works from any install.
- ``mesh = "truck.glb#Wheels"``: one node of a multi-node file (see ``gltf_import``); only the
  file part must exist, and for glTF files the node must exist.
- Spot cones: ``0 <= inner_cone_deg <= outer_cone_deg <= 90``, outer > 0 (inner 0 is glTF's
  default; equal cones are a hard edge: renderers must guard the division in docs/SCENE.md §2's
  falloff). Spot keys on a point light are refused (they would be silently ignored).
- Primitive ``sphere.subdivisions`` is an integer in 1..7, default 3 (filled in on load).
- A light's ``rotation`` key turns its file ``direction`` (see ``animation.scene_at``).
- Two keys of one target at the same time setting the same property are refused (ambiguous).

The keys and bounds live in ``scene_keys``; ``scene_save`` writes scenes back to TOML.
"""

from __future__ import annotations

import importlib.resources
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

from lightslab.core.errors import SceneError
from lightslab.core.gltf_import import GltfError, gltf_node_names, resolve_node
from lightslab.core.scene import (
    SLAB_NAMES,
    Ambient,
    AnimationKey,
    BakeSettings,
    Camera,
    Light,
    ObjectDesc,
    Primitive,
    Scene,
    camera_problem,
    light_problem,
)
from lightslab.core.scene_keys import (
    AMBIENT_KEYS,
    ANIM_KEYS,
    ANIM_PROPS,
    ASSETS_PREFIX,
    BAKE_KEYS,
    CAMERA_KEYS,
    DEFAULT_SUBDIVISIONS,
    LIGHT_KEYS,
    MAX_MAGNITUDE,
    MIN_POSITIVE,
    NAME_RE,
    OBJECT_KEYS,
    PRIMITIVES,
    QUAT_TOLERANCE,
    SPOT_KEYS,
    ST_RANGE,
    SUBDIVISIONS_RANGE,
    TOP_KEYS,
    UV_RANGE,
)


def packaged_assets_dir() -> Path:
    """The meshes shipped inside the package (``lightslab/assets``, see its NOTICE.md)."""
    return Path(str(importlib.resources.files("lightslab").joinpath("assets")))


def find_assets_dir(explicit: str | Path | None = None) -> Path:
    """The folder that ``@assets/`` mesh paths refer to.

    Order: ``explicit``, ``$LIGHTSLAB_ASSETS``, else the meshes shipped with the package. The
    packaged demo names its meshes this way because no path relative to the installed TOML can
    be relied on.
    """
    if explicit is not None:
        return Path(explicit).expanduser().resolve()
    env = os.environ.get("LIGHTSLAB_ASSETS")
    if env:
        return Path(env).expanduser().resolve()
    return packaged_assets_dir()


class _Checker:
    """Validation helpers that know the file being read, so every error can name it."""

    def __init__(self, file: Path, assets_dir: str | Path | None) -> None:
        self.file = file
        self.assets_arg = assets_dir

    def fail(self, key: str, expected: str) -> SceneError:
        return SceneError(str(self.file), key, expected)

    # -- structure ---------------------------------------------------------------------------

    def table(self, value: Any, key: str, allowed: set[str], required: tuple[str, ...] = ()):
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {_type_name(value)}")
        for k in value:
            if k not in allowed:
                raise self.fail(_join(key, k), f"unknown key; expected one of {', '.join(sorted(allowed))}")
        for k in required:
            if k not in value:
                raise self.fail(_join(key, k), "missing; this key is required")
        return value

    def array_of_tables(self, value: Any, key: str) -> list[dict]:
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"expected an array of tables [[{key}]], got {_type_name(value)}")
        return value

    # -- scalars -----------------------------------------------------------------------------

    def number(self, value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {_type_name(value)}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(key, f"expected a finite number, got {v}")
        if abs(v) > MAX_MAGNITUDE:
            raise self.fail(key, f"expected a number of magnitude at most {MAX_MAGNITUDE:g}, got {v:g}")
        return v

    def positive(self, value: Any, key: str) -> float:
        v = self.number(value, key)
        if v <= 0:
            raise self.fail(key, f"expected a number > 0, got {v}")
        if v < MIN_POSITIVE:
            raise self.fail(
                key, f"expected a number >= {MIN_POSITIVE:g} (smaller sizes underflow), got {v:g}"
            )
        return v

    def non_negative(self, value: Any, key: str) -> float:
        v = self.number(value, key)
        if v < 0:
            raise self.fail(key, f"expected a number >= 0, got {v}")
        return v

    def integer(self, value: Any, key: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer in {lo}..{hi}, got {_type_name(value)}")
        if not lo <= value <= hi:
            raise self.fail(key, f"expected an integer in {lo}..{hi}, got {value}")
        return value

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {_type_name(value)}")
        return value

    def vector(self, value: Any, key: str, n: int, what: str = "") -> tuple[float, ...]:
        label = what or f"a list of {n} numbers"
        if not isinstance(value, list):
            raise self.fail(key, f"expected {label}, got {_type_name(value)}")
        if len(value) != n:
            raise self.fail(key, f"expected {label}, got {len(value)} values")
        return tuple(self.number(c, f"{key}[{i}]") for i, c in enumerate(value))

    def vec3(self, value: Any, key: str) -> tuple[float, float, float]:
        return self.vector(value, key, 3, "a list of 3 numbers [x, y, z]")  # type: ignore[return-value]

    def color(self, value: Any, key: str) -> tuple[float, float, float]:
        c = self.vector(value, key, 3, "a linear RGB colour [r, g, b]")
        if min(c) < 0:
            raise self.fail(key, f"expected a linear RGB colour with components >= 0, got {list(c)}")
        return c  # type: ignore[return-value]

    def quaternion(self, value: Any, key: str) -> tuple[float, float, float, float]:
        q = self.vector(value, key, 4, "a unit quaternion [x, y, z, w]")
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > QUAT_TOLERANCE:
            raise self.fail(key, f"expected a unit quaternion [x, y, z, w] (|q| = {norm:.6g})")
        return q  # type: ignore[return-value]

    def direction(self, value: Any, key: str) -> tuple[float, float, float]:
        d = self.vec3(value, key)
        if math.sqrt(sum(c * c for c in d)) < 1e-9:
            raise self.fail(key, "expected a non-zero direction [x, y, z]")
        return d

    def name(self, value: Any, key: str) -> str:
        s = self.string(value, key)
        if not NAME_RE.fullmatch(s):
            raise self.fail(key, f"expected a name of letters, digits, '_' or '-', got {s!r}")
        return s

    # -- meshes ------------------------------------------------------------------------------

    def mesh_path(self, value: Any, key: str) -> Path:
        s = self.string(value, key)
        if not s:
            raise self.fail(key, "expected a mesh file path, got an empty string")
        if s.startswith(ASSETS_PREFIX):
            assets = find_assets_dir(self.assets_arg)
            if not assets.is_dir():
                raise self.fail(
                    key,
                    f"expected an assets folder for {s!r}: {assets} is not a folder "
                    "(pass assets_dir or set LIGHTSLAB_ASSETS)",
                )
            full = assets / s[len(ASSETS_PREFIX) :]
        else:
            p = Path(s).expanduser()
            full = p if p.is_absolute() else self.file.parent / p
        return self._existing_mesh(full, key)

    def _existing_mesh(self, full: Path, key: str) -> Path:
        resolved = full.resolve()
        if resolved.is_file():
            return resolved
        text = str(full)
        if "#" in text:
            file_part, node = text.rsplit("#", 1)
            file_res = Path(file_part).resolve()
            if not node:
                raise self.fail(key, f"expected a node name after '#' in {text!r}")
            if not file_res.is_file():
                raise self.fail(key, f"expected an existing mesh file ({file_res} not found)")
            if file_res.suffix.lower() in (".glb", ".gltf"):
                try:
                    resolve_node(file_res, node)
                except GltfError as e:
                    if e.node_missing:
                        raise self.fail(
                            key,
                            f"expected a node of {file_res.name} after '#' (no node {node!r}; "
                            f"nodes: {', '.join(gltf_node_names(file_res))})",
                        ) from None
                    # An unreadable file is reported by core/mesh.py when the mesh is loaded.
            return Path(f"{file_res}#{node}")
        raise self.fail(key, f"expected an existing mesh file ({resolved} not found)")

    def primitive(self, value: Any, key: str) -> Primitive:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table {{ type = ..., ... }}, got {_type_name(value)}")
        if "type" not in value:
            raise self.fail(_join(key, "type"), f"missing; expected one of {', '.join(PRIMITIVES)}")
        ptype = self.string(value["type"], _join(key, "type"))
        if ptype not in PRIMITIVES:
            raise self.fail(_join(key, "type"), f"expected one of {', '.join(PRIMITIVES)}, got {ptype!r}")
        spec = PRIMITIVES[ptype]
        self.table(value, key, {"type", *spec}, tuple(k for k, (_, req) in spec.items() if req))
        params: dict[str, object] = {}
        for pname, (kind, _) in spec.items():
            k = _join(key, pname)
            if pname not in value:
                if kind == "subdiv":
                    params[pname] = DEFAULT_SUBDIVISIONS
                continue
            v = value[pname]
            if kind == "pos":
                params[pname] = self.positive(v, k)
            elif kind == "vec3+":
                params[pname] = self._positive_vector(v, k, 3, f"{ptype} {pname} [x, y, z] > 0")
            elif kind == "size":
                if isinstance(v, list):
                    params[pname] = self._positive_vector(v, k, 2, "plane size [x, z] > 0")
                else:
                    params[pname] = self.positive(v, k)
            elif kind == "subdiv":
                params[pname] = self.integer(v, k, *SUBDIVISIONS_RANGE)
        return Primitive(type=ptype, params=params)

    def _positive_vector(self, v: Any, key: str, n: int, what: str) -> tuple[float, ...]:
        vec = self.vector(v, key, n, f"{n} numbers: {what}")
        if min(vec) <= 0:
            raise self.fail(key, f"expected {what}, got {list(vec)}")
        return vec


def _type_name(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return f"an integer ({v})"
    if isinstance(v, float):
        return f"a number ({v})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return f"a list of {len(v)}" if v else "an empty list"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _read_toml(file: Path) -> dict:
    if not file.exists():
        raise SceneError(str(file), "(file)", "expected an existing scene file (not found)")
    if not file.is_file():
        raise SceneError(str(file), "(file)", "expected a scene file, not a folder")
    try:
        text = file.read_bytes().decode("utf-8")
    except OSError as e:
        raise SceneError(str(file), "(file)", f"expected a readable file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise SceneError(str(file), "(file)", f"expected UTF-8 text ({e.reason})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = re.search(r"at line (\d+)", msg)
        where = f"line {m.group(1)}" if m else "(syntax)"
        raise SceneError(str(file), where, f"expected valid TOML ({msg})") from None


def load_scene(path: str | Path, assets_dir: str | Path | None = None) -> Scene:
    """Read and fully validate a scene file; raise ``SceneError`` on any invalid input.

    Mesh paths come back absolute (relative ones resolved against the scene file's folder,
    ``@assets/`` ones against ``find_assets_dir(assets_dir)``). Nothing touches GL.
    """
    file = Path(path).expanduser().resolve()
    data = _read_toml(file)
    ck = _Checker(file, assets_dir)
    ck.table(data, "", TOP_KEYS, ("camera", "ambient"))

    scene = Scene(path=file)
    if "background" in data:
        scene.background = ck.color(data["background"], "background")
    scene.camera = _camera(ck, data["camera"])
    amb = ck.table(data["ambient"], "ambient", AMBIENT_KEYS, ("color", "intensity"))
    scene.ambient = Ambient(
        color=ck.color(amb["color"], "ambient.color"),
        intensity=ck.non_negative(amb["intensity"], "ambient.intensity"),
    )

    names: dict[str, str] = {}  # name -> key path of its owner (objects and lights share them)

    def claim(name: str, key: str) -> None:
        if name in names:
            raise ck.fail(key, f"expected a unique name ({name!r} is already used by {names[name]})")
        names[name] = key.rsplit(".", 1)[0]

    for i, raw in enumerate(ck.array_of_tables(data.get("objects", []), "objects")):
        obj = _object(ck, raw, f"objects[{i}]")
        claim(obj.name, f"objects[{i}].name")
        scene.objects.append(obj)
    for i, raw in enumerate(ck.array_of_tables(data.get("lights", []), "lights")):
        light = _light(ck, raw, f"lights[{i}]")
        claim(light.name, f"lights[{i}].name")
        scene.lights.append(light)

    light_names = {lt.name for lt in scene.lights}
    seen: dict[tuple[str, float, str], int] = {}
    for i, raw in enumerate(ck.array_of_tables(data.get("animation", []), "animation")):
        key = _animation_key(ck, raw, f"animation[{i}]", names, light_names)
        for prop in ANIM_PROPS:
            if getattr(key, prop) is None:
                continue
            slot = (key.target, key.time, prop)
            if slot in seen:
                raise ck.fail(
                    f"animation[{i}].{prop}",
                    f"expected one {prop} per target and time (animation[{seen[slot]}] already "
                    f"sets {prop} of {key.target!r} at time {key.time})",
                )
            seen[slot] = i
        scene.animation.append(key)
    return scene


def _camera(ck: _Checker, raw: Any) -> Camera:
    c = ck.table(raw, "camera", CAMERA_KEYS, ("position", "target", "fov_y_deg"))
    cam = Camera(
        position=ck.vec3(c["position"], "camera.position"),
        target=ck.vec3(c["target"], "camera.target"),
        fov_y_deg=ck.number(c["fov_y_deg"], "camera.fov_y_deg"),
    )
    if "up" in c:
        cam.up = ck.direction(c["up"], "camera.up")
    if "near" in c:
        cam.near = ck.number(c["near"], "camera.near")
    if "far" in c:
        cam.far = ck.number(c["far"], "camera.far")
    problem = camera_problem(cam)
    if problem is not None:
        raise ck.fail(*problem)
    return cam


def _object(ck: _Checker, raw: dict, key: str) -> ObjectDesc:
    o = ck.table(raw, key, OBJECT_KEYS, ("name",))
    obj = ObjectDesc(name=ck.name(o["name"], f"{key}.name"))
    if ("mesh" in o) == ("primitive" in o):
        raise ck.fail(key, "expected exactly one of mesh or primitive")
    if "mesh" in o:
        obj.mesh = ck.mesh_path(o["mesh"], f"{key}.mesh")
    else:
        obj.primitive = ck.primitive(o["primitive"], f"{key}.primitive")
    if "albedo" in o:
        obj.albedo = ck.color(o["albedo"], f"{key}.albedo")
    if "translation" in o:
        obj.translation = ck.vec3(o["translation"], f"{key}.translation")
    if "rotation" in o:
        obj.rotation = ck.quaternion(o["rotation"], f"{key}.rotation")
    if "scale" in o:
        if isinstance(o["scale"], list):
            raise ck.fail(
                f"{key}.scale",
                "expected one number > 0: uniform scale only (objects are rigid; a list scale "
                "is not supported)",
            )
        obj.scale = ck.positive(o["scale"], f"{key}.scale")
    if "bake" in o:
        obj.bake = _bake(ck, o["bake"], f"{key}.bake")
    return obj


def _bake(ck: _Checker, raw: Any, key: str) -> BakeSettings:
    b = ck.table(raw, key, BAKE_KEYS)
    bake = BakeSettings()
    if "uv" in b:
        bake.uv = ck.integer(b["uv"], f"{key}.uv", *UV_RANGE)
    if "st" in b:
        bake.st = ck.integer(b["st"], f"{key}.st", *ST_RANGE)
        bake.st_given = True
    if "slabs" in b:
        slabs = b["slabs"]
        what = f"a non-empty list of distinct slab names from {list(SLAB_NAMES)}"
        if not isinstance(slabs, list) or not slabs:
            raise ck.fail(f"{key}.slabs", f"expected {what}, got {_type_name(slabs)}")
        for j, s in enumerate(slabs):
            if s not in SLAB_NAMES:
                raise ck.fail(f"{key}.slabs[{j}]", f"expected one of {list(SLAB_NAMES)}, got {s!r}")
            if s in slabs[:j]:
                raise ck.fail(f"{key}.slabs[{j}]", f"expected {what} ({s!r} repeats)")
        bake.slabs = tuple(s for s in SLAB_NAMES if s in slabs)  # canonical order = slab index
    if "slab_st" in b:
        per = b["slab_st"]
        if not isinstance(per, dict):
            raise ck.fail(f"{key}.slab_st", f"expected a table of slab name = st, got {_type_name(per)}")
        for s in per:
            if s not in bake.slabs:
                raise ck.fail(
                    f"{key}.slab_st", f"expected baked slab names from {list(bake.slabs)}, got {s!r}"
                )
        values = {s: ck.integer(per[s], f"{key}.slab_st.{s}", *ST_RANGE) for s in per}
        bake.slab_st = tuple((s, values[s]) for s in SLAB_NAMES if s in values and values[s] != bake.st)
    return bake


def _light(ck: _Checker, raw: dict, key: str) -> Light:
    lt = ck.table(raw, key, LIGHT_KEYS | SPOT_KEYS, ("name", "type", "position", "color", "intensity"))
    light = Light(name=ck.name(lt["name"], f"{key}.name"))
    light.type = ck.string(lt["type"], f"{key}.type")
    if light.type not in ("point", "spot"):
        raise ck.fail(f"{key}.type", f'expected "point" or "spot", got {light.type!r}')
    light.position = ck.vec3(lt["position"], f"{key}.position")
    light.color = ck.color(lt["color"], f"{key}.color")
    light.intensity = ck.non_negative(lt["intensity"], f"{key}.intensity")
    if "range" in lt:
        light.range = ck.non_negative(lt["range"], f"{key}.range")
    if light.type == "point":
        spot_keys = sorted(SPOT_KEYS & lt.keys())
        if spot_keys:
            raise ck.fail(f"{key}.{spot_keys[0]}", 'expected only on a spot light (this light is "point")')
        return light
    if "direction" not in lt:
        raise ck.fail(f"{key}.direction", "missing; a spot light needs a direction [x, y, z]")
    light.direction = ck.direction(lt["direction"], f"{key}.direction")
    if "inner_cone_deg" in lt:
        light.inner_cone_deg = ck.number(lt["inner_cone_deg"], f"{key}.inner_cone_deg")
    if "outer_cone_deg" in lt:
        light.outer_cone_deg = ck.number(lt["outer_cone_deg"], f"{key}.outer_cone_deg")
    problem = light_problem(light)  # (the cones: the rest is checked above)
    if problem is not None:
        raise ck.fail(f"{key}.{problem[0]}", problem[1])
    return light


def _animation_key(
    ck: _Checker, raw: dict, key: str, names: dict[str, str], light_names: set[str]
) -> AnimationKey:
    a = ck.table(raw, key, ANIM_KEYS, ("target", "time"))
    target = ck.string(a["target"], f"{key}.target")
    if target not in names:
        raise ck.fail(f"{key}.target", f"expected the name of an object or light, got {target!r} (no such)")
    time = ck.non_negative(a["time"], f"{key}.time")
    k = AnimationKey(target=target, time=time)
    if not any(p in a for p in ANIM_PROPS):
        raise ck.fail(key, f"expected at least one of {', '.join(ANIM_PROPS)}")
    if "translation" in a:
        k.translation = ck.vec3(a["translation"], f"{key}.translation")
    if "rotation" in a:
        k.rotation = ck.quaternion(a["rotation"], f"{key}.rotation")
    is_light = target in light_names
    for prop in ("color", "intensity"):
        if prop in a and not is_light:
            raise ck.fail(f"{key}.{prop}", f"expected only on a light target ({target!r} is an object)")
    if "color" in a:
        k.color = ck.color(a["color"], f"{key}.color")
    if "intensity" in a:
        k.intensity = ck.non_negative(a["intensity"], f"{key}.intensity")
    return k
