"""Read and verify bundles (docs/SCENE.md §3; the layout is described in ``bundle``).

``read_bundle`` maps raw components without a copy and decodes zstd ones once, checking sizes,
headers and (with ``verify``) every byte's SHA-256; ``check_bundle_against_scene`` refuses a
bundle baked from other meshes; ``bundle_summary`` gives the CLI's per-object table.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import mmap
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard

from lightslab.bake import vq_io as vq
from lightslab.bake.bundle_format import (
    HEADER_SIZE,
    container_header,
    hull_of_entry,
    parse_manifest,
    read_manifest_bytes,
    rebake_hint,
)
from lightslab.bake.fields import ObjectFields, SlabFields
from lightslab.bake.sharing import WHITE, entry_tint
from lightslab.core.errors import BundleError
from lightslab.core.scene import SLAB_NAMES, Scene


@dataclass
class Bundle:
    path: Path
    manifest: dict
    """The parsed, validated manifest.json."""
    objects: dict[str, ObjectFields]
    """Loaded objects; arrays are read-only (memory-mapped for raw components)."""
    components: dict[str, dict[tuple[str | None, str], np.ndarray]]
    """Every component of every loaded object, keyed (slab name or None, component name)."""

    def entry(self, name: str) -> dict:
        """The manifest entry of one object (loaded or not)."""
        for e in self.manifest["objects"]:
            if e["name"] == name:
                return e
        raise KeyError(name)


class _Vanished(Exception):
    """A container named by the manifest is missing (maybe swapped by a concurrent update)."""


def _load_object(
    path: Path, e: dict, verify: bool, seen: dict[tuple, np.ndarray], decoded: dict, files: dict
):
    """One object's fields and components. ``seen`` maps (sha256, dtype, shape) to arrays
    already loaded: identical parts (two arms) get the very same arrays, so whatever keys by
    identity downstream (the GPU atlases) stores them once; ``decoded`` does the same for
    what a compressed object's arrays decode to (``vq.fields_from_components``). ``files``
    maps a container already read (and verified) with its layout to its arrays: instances
    naming one container read it once."""
    name, rel = e["name"], e["file"]
    where = f"{path}: object '{name}'"
    layout = (rel, e["file_bytes"], repr(e["components"]))
    if layout in files:
        return _fields_of(e, dict(files[layout]), where, decoded)
    arrays = files[layout] = _read_container(path, e, verify, seen, where)
    return _fields_of(e, dict(arrays), where, decoded)


def _read_container(path: Path, e: dict, verify: bool, seen: dict[tuple, np.ndarray], where: str):
    name, rel = e["name"], e["file"]
    try:
        f = open(path / rel, "rb")  # closed below; the mmap outlives it
    except FileNotFoundError:
        raise _Vanished(f"{where}: {rel} is missing: {rebake_hint(name)}") from None
    except OSError as exc:
        raise BundleError(f"{where}: cannot open {rel}: {exc}") from exc
    with f:
        size = os.fstat(f.fileno()).st_size
        want = e["file_bytes"]
        if size != want:
            what = "is truncated" if size < want else "is longer than written"
            raise BundleError(
                f"{where}: {rel} {what}: {size} bytes, the manifest says {want}: " + rebake_hint(name)
            )
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    comps = e["components"]
    arrays: dict[tuple[str | None, str], np.ndarray] = {}
    with memoryview(mm) as mv:
        if mv[:HEADER_SIZE] != container_header(len(comps)):
            raise BundleError(f"{where}: {rel} has a damaged header: {rebake_hint(name)}")
        end = HEADER_SIZE
        for c in comps:
            off, n = c["offset"], c["nbytes"]
            label = f"{c['slab']}/{c['name']}" if c["slab"] else c["name"]
            bad = f"{where}: component {label} in {rel}"
            if verify:
                if any(mv[end:off]):
                    raise BundleError(f"{bad}: damaged padding before it: {rebake_hint(name)}")
                if hashlib.sha256(mv[off : off + n]).hexdigest() != c["sha256"]:
                    raise BundleError(f"{bad}: checksum mismatch (corrupt): {rebake_hint(name)}")
            end = off + n
            dtype, shape = np.dtype(c["dtype"]), tuple(c["shape"])
            same = (c["sha256"], dtype.str, shape)
            if same in seen:
                arrays[(c["slab"], c["name"])] = seen[same]
                continue
            if c["encoding"] == "raw":
                count = math.prod(shape)
                a = np.frombuffer(mm, dtype, count, off) if count else np.empty(0, dtype)
            else:
                a = _decode_zstd(mv[off : off + n], c["raw_nbytes"], dtype, bad, name)
            a = a.reshape(shape)
            a.flags.writeable = False
            arrays[(c["slab"], c["name"])] = seen[same] = a
    return arrays


def _fields_of(e: dict, arrays: dict, where: str, decoded: dict):
    name = e["name"]
    tint = tuple(float(x) for x in e.get("tint", WHITE))  # bundles from before tints: 1
    if "vq" in e:
        fields = vq.fields_from_components(e, arrays, where, decoded)
        fields.tint = tint
        return fields, arrays
    slabs = {
        SLAB_NAMES.index(s): SlabFields(SLAB_NAMES.index(s), arrays[(s, "ambient")], arrays[(s, "geometry")])
        for s in e["slabs"]
    }
    fields = ObjectFields(
        name=name,
        mesh_hash=e["mesh_hash"],
        box_center=np.array(e["box_center"], dtype=np.float64),
        box_half=np.array(e["box_half"], dtype=np.float64),
        uv=e["uv"],
        st=e["st"],
        slabs=dict(sorted(slabs.items())),
        supersample=e["supersample"],
        bake_seconds=float(e["bake_seconds"]),
        hull=hull_of_entry(e),
        tint=tint,
    )
    return fields, arrays


def _decode_zstd(data: memoryview, raw_nbytes: int, dtype: np.dtype, bad: str, name: str):
    try:
        size = zstandard.frame_content_size(data)
        if size != raw_nbytes:  # checked first: a damaged size must not allocate gigabytes
            raise BundleError(f"{bad}: decodes to {size} bytes, expected {raw_nbytes}")
        out = zstandard.ZstdDecompressor().decompress(data)
    except zstandard.ZstdError as exc:
        raise BundleError(f"{bad}: undecodable zstd data ({exc}): {rebake_hint(name)}") from None
    if len(out) != raw_nbytes:
        raise BundleError(f"{bad}: decodes to {len(out)} bytes, expected {raw_nbytes}")
    return np.frombuffer(out, dtype)


def read_bundle(
    path: str | os.PathLike[str], *, verify: bool = True, objects: Iterable[str] | None = None
) -> Bundle:
    """Load a bundle: raw components memory-mapped (no copy), zstd ones decoded once.

    verify=True checks every component's SHA-256 and that header and padding are intact (every
    byte of every container); verify=False (the viewer's hot reload) checks only the manifest,
    the sizes and the headers. ``objects``: load only these (all by default). Any problem is a
    BundleError naming the bundle, the object and the reason.
    """
    path = Path(path)
    for _ in range(3):
        data = read_manifest_bytes(path)
        manifest = parse_manifest(path, data)
        entries = manifest["objects"]
        if objects is not None:
            want = list(objects)
            by_name = {e["name"]: e for e in entries}
            for n in want:
                if n not in by_name:
                    raise BundleError(
                        f"{path}: object '{n}' is not in the bundle (it holds "
                        f"{', '.join(by_name) or 'no objects'})"
                    )
            entries = [by_name[n] for n in want]
        try:
            seen: dict[tuple, np.ndarray] = {}
            decoded: dict[tuple, tuple] = {}
            files: dict[tuple, dict] = {}
            loaded = {e["name"]: _load_object(path, e, verify, seen, decoded, files) for e in entries}
        except _Vanished as exc:
            # An update between reading the manifest and opening its files: read again.
            with contextlib.suppress(BundleError):
                if read_manifest_bytes(path) != data:
                    continue
            raise BundleError(str(exc)) from None
        return Bundle(
            path=path,
            manifest=manifest,
            objects={n: f for n, (f, _) in loaded.items()},
            components={n: a for n, (_, a) in loaded.items()},
        )
    raise BundleError(f"{path}: the bundle kept changing while it was read; try again")


# --------------------------------------------------------------------------- checks


def check_bundle_against_scene(bundle: Bundle, scene: Scene, meshes: Mapping[str, str]) -> list[str]:
    """Refuse a bundle that does not fit the scene (docs/SCENE.md §3); returns harmless notes.

    ``meshes``: scene object name -> ObjectMesh.content_hash of the mesh the scene names now.
    Placement, lights and camera never matter; names and mesh/material hashes must match.
    Fields baked white (``bake.sharing``) fit an object of the same geometry whose colour is
    uniform, whatever the colour: each such loaded object's ``tint`` is set to the scene's
    colour here, so a colour change needs no bake.
    The scene's [objects.bake] uv/st may differ (``bake --uv`` overrides them): not checked.
    """
    by_name = {e["name"]: e for e in bundle.manifest["objects"]}
    problems, notes = [], []
    tints: dict[str, tuple[float, float, float]] = {}
    for o in scene.objects:
        if o.name not in meshes:
            raise ValueError(f"meshes has no content hash for scene object '{o.name}'")
        e = by_name.get(o.name)
        if e is None:
            problems.append(
                f"object '{o.name}' is not in the bundle (it holds "
                f"{', '.join(by_name) or 'no objects'}): bake it with "
                f"lightslab bake --objects {o.name}"
            )
        elif e["mesh_hash"] != meshes[o.name] and (tint := entry_tint(e["mesh_hash"], o)) is None:
            problems.append(f"object '{o.name}' was baked from another mesh or albedo: {rebake_hint(o.name)}")
        else:
            if e["mesh_hash"] != meshes[o.name]:
                tints[o.name] = tint
            missing = [s for s in o.bake.slabs if s not in e["slabs"]]
            if missing:
                notes.append(f"object '{o.name}': slabs {missing} are not baked")
    if problems:
        raise BundleError(f"{bundle.path}: " + "; ".join(problems))
    for name, tint in tints.items():
        if name in bundle.objects:
            bundle.objects[name].tint = tint
    scene_names = {o.name for o in scene.objects}
    notes += [f"object '{n}' of the bundle is not in the scene" for n in by_name if n not in scene_names]
    return notes


def bundle_summary(bundle: Bundle) -> list[dict]:
    """One row per object for the CLI's table: object, slabs, uv, st, rays, raw / disk bytes."""
    return [
        {
            "object": e["name"],
            "slabs": len(e["slabs"]),
            "uv": e["uv"],
            "st": e["st"],
            "rays": e["rays"],
            "raw_bytes": e["raw_bytes"],
            "disk_bytes": e["file_bytes"],
            "encoding": "+".join(sorted({c["encoding"] for c in e["components"]})) or "-",
            "bake_seconds": e["bake_seconds"],
        }
        for e in bundle.manifest["objects"]
    ]
