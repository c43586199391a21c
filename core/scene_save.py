"""Write scene files (docs/SCENE.md §1) that ``scene_load.load_scene`` reads back to an equal Scene.

``scene_to_toml`` formats a ``Scene`` as TOML text; ``save_scene`` writes it atomically. Mesh
paths become relative to the destination, or ``@assets/...`` for meshes in the assets folder.
"""

from __future__ import annotations

import math
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from lightslab.core.errors import SceneError
from lightslab.core.files import publish
from lightslab.core.scene import BakeSettings, Scene
from lightslab.core.scene_keys import ANIM_PROPS, ASSETS_PREFIX


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif o < 0x20 or o == 0x7F:
            out.append(f"\\u{o:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write the non-finite number {v}")
        r = repr(v)
        return r if any(c in r for c in ".e") else r + ".0"
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _floats(v) -> list[float]:
    return [float(x) for x in v]


def _mesh_text(mesh: Path, dest_dir: Path, assets_dir: Path | None) -> str:
    text = str(mesh)
    fp, sep, node = Path(text), "", ""
    if "#" in text and not fp.is_file():  # a node reference: keep "#node" after the file part
        file_part, sep, node = text.rpartition("#")
        fp = Path(file_part)
    if assets_dir is not None:
        try:
            rel = fp.resolve().relative_to(assets_dir.resolve())
            return f"{ASSETS_PREFIX}{rel.as_posix()}{sep}{node}"
        except ValueError:
            pass
    try:
        rel_text = Path(os.path.relpath(fp.resolve(), dest_dir)).as_posix()
    except ValueError:  # another drive (Windows): keep it absolute
        rel_text = fp.resolve().as_posix()
    return f"{rel_text}{sep}{node}"


def scene_to_toml(
    scene: Scene, dest: str | Path, assets_dir: str | Path | None = None, header: str = ""
) -> str:
    """The TOML text ``save_scene`` writes (mesh paths relative to ``dest``'s folder)."""
    dest_dir = Path(dest).expanduser().resolve().parent
    assets = Path(assets_dir) if assets_dir is not None else None
    lines: list[str] = [f"# {h}".rstrip() for h in header.splitlines()]
    if lines:
        lines.append("")

    def kv(k: str, v: Any) -> None:
        lines.append(f"{k} = {_toml_value(v)}")

    kv("background", _floats(scene.background))
    cam = scene.camera
    lines += ["", "[camera]"]
    kv("position", _floats(cam.position))
    kv("target", _floats(cam.target))
    kv("up", _floats(cam.up))
    kv("fov_y_deg", float(cam.fov_y_deg))
    kv("near", float(cam.near))
    kv("far", float(cam.far))
    lines += ["", "[ambient]"]
    kv("color", _floats(scene.ambient.color))
    kv("intensity", float(scene.ambient.intensity))
    for o in scene.objects:
        lines += ["", "[[objects]]"]
        kv("name", o.name)
        if o.mesh is not None:
            kv("mesh", _mesh_text(Path(o.mesh), dest_dir, assets))
        elif o.primitive is not None:
            params: dict[str, Any] = {"type": o.primitive.type}
            for k, v in o.primitive.params.items():
                if isinstance(v, list | tuple):
                    params[k] = _floats(v)
                elif isinstance(v, int) and not isinstance(v, bool) and k == "subdivisions":
                    params[k] = v
                else:
                    params[k] = float(v)  # type: ignore[arg-type]
            kv("primitive", params)
        kv("albedo", _floats(o.albedo))
        kv("translation", _floats(o.translation))
        kv("rotation", _floats(o.rotation))
        kv("scale", float(o.scale))
        lines += ["", "[objects.bake]"]
        kv("uv", int(o.bake.uv))
        if o.bake.st_given or o.bake.st != BakeSettings.st:  # else --budget may choose it
            kv("st", int(o.bake.st))
        kv("slabs", list(o.bake.slabs))
        if o.bake.slab_st:
            lines.append("slab_st = { " + ", ".join(f'"{s}" = {int(v)}' for s, v in o.bake.slab_st) + " }")
    for lt in scene.lights:
        lines += ["", "[[lights]]"]
        kv("name", lt.name)
        kv("type", lt.type)
        kv("position", _floats(lt.position))
        kv("color", _floats(lt.color))
        kv("intensity", float(lt.intensity))
        kv("range", float(lt.range))
        if lt.type == "spot":
            kv("direction", _floats(lt.direction))
            kv("inner_cone_deg", float(lt.inner_cone_deg))
            kv("outer_cone_deg", float(lt.outer_cone_deg))
    for a in scene.animation:
        lines += ["", "[[animation]]"]
        kv("target", a.target)
        kv("time", float(a.time))
        for prop in ANIM_PROPS:
            v = getattr(a, prop)
            if v is not None:
                kv(prop, float(v) if prop == "intensity" else _floats(v))
    return "\n".join(lines) + "\n"


def save_scene(
    scene: Scene, path: str | Path, assets_dir: str | Path | None = None, header: str = ""
) -> None:
    """Write ``scene`` as a TOML file that ``load_scene`` reads back to an equal Scene.

    Atomic (temp file in the same folder, then ``os.replace``): a crash never leaves half a
    file. Mesh paths are written relative to the destination; meshes inside ``assets_dir`` are
    written as ``@assets/...``. ``header`` becomes leading comment lines.
    """
    dest = Path(path).expanduser().resolve()
    text = scene_to_toml(scene, dest, assets_dir=assets_dir, header=header)
    tomllib.loads(text)  # never write a file we could not read back
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    except OSError as e:
        raise SceneError(str(dest), "(file)", f"expected a writable folder ({e.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        publish(tmp, dest)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise SceneError(str(dest), "(file)", f"expected a writable file path ({e.strerror})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
