"""The bundle's on-disk format: constants, the container header, manifest validation.

Kept apart from the reader and writer (``bundle.py``) so that the rules a manifest must obey
are in one place; every rule broken becomes a BundleError naming the bundle and the key.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.sharing import INSTANCES_FEATURE
from lightslab.core.errors import BundleError
from lightslab.core.scene import SLAB_NAMES

FORMAT_NAME = "lightslab-bundle"
FORMAT_VERSION = 2
"""Bumped only when the meaning of existing keys or bytes changes; new components are not.
2: each camera-plane sample's focal-plane texels span its own tight window (slab.windows)."""
SLAB_ST_FEATURE = "slab_st"
KNOWN_FEATURES: frozenset[str] = frozenset({"vq", "instances", SLAB_ST_FEATURE})
"""Features (manifest ``features``) this reader understands: "vq" = some objects are
vector-quantised (an entry with a ``vq`` record; components in ``VQ_COMPONENTS``);
"instances" = some objects have a ``tint`` other than 1 or a container not named for them
(``bake.sharing``); "slab_st" = some objects have slabs at their own focal-plane resolution
(an entry's ``slab_st``: slab name -> st, for the slabs whose differs from ``st``)."""
MANIFEST = "manifest.json"
OBJECTS_DIR = "objects"
ALIGN = 64
HEADER_SIZE = 64
MAGIC = b"LSLABOBJ"
ENCODINGS = ("raw", "zstd")
SLAB_COMPONENTS = {"ambient": np.dtype("<u2"), "geometry": np.dtype("<u2")}
"""The components every baked slab has (layout in docs/SLAB.md)."""


def ray_bytes(ambient_dtype: np.dtype) -> int:
    """Raw field bytes per ray of a slab whose ambient component has ``ambient_dtype``."""
    return 4 * (np.dtype(ambient_dtype).itemsize + SLAB_COMPONENTS["geometry"].itemsize)


VQ_COMPONENTS = {
    "vq_geometry_codebook": np.dtype(np.uint8),
    "vq_ambient_codebook": np.dtype("<u2"),
    "vq_geometry_index": np.dtype("<u2"),
    "vq_ambient_index": np.dtype("<u2"),
    "vq_depth_offset": np.dtype(np.uint8),
    "vq_geometry_range": np.dtype(np.uint8),
}
"""What a vector-quantised object has instead of slab fields (``bake/vq.py``), all per object
(slab null): codebooks (4, K, BU, BV, BS+1, BT+1) and the geometry codewords' depth range
classes (K_g,), index planes (n_slabs, NBU, NBV, NBS, NBT), depth offsets (n,): one per
non-empty block."""
OLDER_DTYPES = {"ambient": (np.dtype(np.uint8),), "vq_ambient_codebook": (np.dtype(np.uint8),)}
"""Dtypes a slab or VQ component also has in bundles from before 16-bit ambient (read as they
are: ``fields.unorm`` gives every unorm dtype the same meaning, so these are not another format
version)."""


def component_dtypes(name: str) -> tuple[np.dtype, ...]:
    """The dtypes a slab or VQ component may have: the current one first."""
    current = SLAB_COMPONENTS[name] if name in SLAB_COMPONENTS else VQ_COMPONENTS[name]
    return (current, *OLDER_DTYPES.get(name, ()))


# Little-endian plain numbers only: np.frombuffer of a manifest-chosen dtype must stay harmless.
DTYPES = frozenset({"|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"})
OBJECT_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")
COMPONENT_NAME_RE = re.compile(r"[a-z][a-z0-9_]*")
DIGEST_LEN = 16
CONTAINER_RE = re.compile(OBJECTS_DIR + r"/([A-Za-z0-9_-]+)\.([0-9a-f]{16})\.lsf")
_HEX64_RE = re.compile(r"[0-9a-f]{64}")


def align(n: int) -> int:
    """Offset of the next component: 64-byte aligned, so mapped arrays suit SIMD and GL uploads."""
    return -(-n // ALIGN) * ALIGN


def container_header(count: int) -> bytes:
    """The 64 bytes a container starts with: magic, format version and component count (u32)."""
    return MAGIC + struct.pack("<II", FORMAT_VERSION, count) + bytes(HEADER_SIZE - 16)


def rebake_hint(name: str) -> str:
    return f"re-bake with lightslab bake --objects {name}"


def read_manifest_bytes(path: Path) -> bytes:
    """manifest.json's bytes, or a BundleError saying why there is no bundle at ``path``."""
    if not path.exists():
        raise BundleError(f"{path}: no bundle here (bake one with lightslab bake SCENE -o {path})")
    if not path.is_dir():
        raise BundleError(f"{path}: not a bundle directory")
    try:
        return (path / MANIFEST).read_bytes()
    except FileNotFoundError:
        raise BundleError(
            f"{path}: missing {MANIFEST}: not a lightslab bundle, or its write never finished"
        ) from None
    except OSError as exc:
        raise BundleError(f"{path}: cannot read {MANIFEST}: {exc}") from exc


class _Bad(Exception):
    """A manifest key that fails validation; turned into BundleError with the path."""


def _need(d: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise _Bad(f"{where}.{key}: missing")
    v = d[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(v, bool) and bool not in kinds or not isinstance(v, kinds):
        raise _Bad(f"{where}.{key}: expected {'/'.join(k.__name__ for k in kinds)}, got {v!r}")
    return v


def _int(d: Any, key: str, where: str, lo: int = 0) -> int:
    v = _need(d, key, int, where)
    if v < lo:
        raise _Bad(f"{where}.{key}: expected an integer >= {lo}, got {v}")
    return v


def _vec3(d: Any, key: str, where: str, positive: bool = False) -> list[float]:
    v = _need(d, key, list, where)
    ok = len(v) == 3 and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v
    )
    if not ok or (positive and min(v) <= 0):
        raise _Bad(f"{where}.{key}: expected 3 finite{' positive' if positive else ''} numbers")
    return [float(x) for x in v]


HULL_EXTENTS = 13
"""Pairs in an object's optional "hull": its extents along bake.hull.DOP_DIRECTIONS."""


def hull_extents(v: Any) -> np.ndarray | None:
    """(13, 2) float64 from a manifest's or an object's "hull" (None stays None); ValueError
    unless 13 (min, max) pairs of finite numbers with min <= max."""
    if v is None:
        return None
    ok = isinstance(v, list | tuple | np.ndarray) and len(v) == HULL_EXTENTS
    ok = ok and all(
        isinstance(p, list | tuple | np.ndarray)
        and len(p) == 2
        and all(isinstance(x, int | float | np.floating) and not isinstance(x, bool) for x in p)
        for p in v
    )
    a = np.asarray(v, dtype=np.float64) if ok else None
    if a is None or not np.all(np.isfinite(a)) or np.any(a[:, 1] < a[:, 0]):
        raise ValueError(f"hull: expected {HULL_EXTENTS} (min, max) pairs of finite numbers, min <= max")
    return a


def hull_of_entry(e: dict) -> np.ndarray | None:
    """The checked "hull" of a parsed manifest entry (absent in bundles from before: None)."""
    return hull_extents(e.get("hull"))


def _check_component(c: Any, where: str, slabs: list[str]) -> None:
    name = _need(c, "name", str, where)
    if not COMPONENT_NAME_RE.fullmatch(name):
        raise _Bad(f"{where}.name: expected [a-z][a-z0-9_]*, got {name!r}")
    slab = _need(c, "slab", (str, type(None)), where)
    if slab is not None and slab not in slabs:
        raise _Bad(f"{where}.slab: {slab!r} is not one of the object's slabs {slabs}")
    dtype = _need(c, "dtype", str, where)
    if dtype not in DTYPES:
        raise _Bad(f"{where}.dtype: expected one of {sorted(DTYPES)}, got {dtype!r}")
    shape = _need(c, "shape", list, where)
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise _Bad(f"{where}.shape: expected a list of integers >= 0, got {shape!r}")
    enc = _need(c, "encoding", str, where)
    if enc not in ENCODINGS:
        raise _Bad(f"{where}.encoding: expected one of {ENCODINGS}, got {enc!r}")
    raw = _int(c, "raw_nbytes", where)
    if raw != math.prod(shape) * np.dtype(dtype).itemsize:
        raise _Bad(f"{where}.raw_nbytes: {raw} does not match {dtype} {shape}")
    nbytes = _int(c, "nbytes", where)
    if enc == "raw" and nbytes != raw:
        raise _Bad(f"{where}.nbytes: {nbytes}, a raw component must have raw_nbytes {raw}")
    sha = _need(c, "sha256", str, where)
    if not _HEX64_RE.fullmatch(sha):
        raise _Bad(f"{where}.sha256: expected 64 lowercase hex digits")
    _int(c, "offset", where, HEADER_SIZE)


_CONTAINER_KEYS = (
    "hull",
    "uv",
    "st",
    "slab_st",
    "supersample",
    "slabs",
    "file",
    "file_bytes",
    "components",
    "vq",
    "rays",
    "raw_bytes",
)
"""The keys of an entry that describe its container; ``_check_entry`` checks them only once for
entries that agree on all of them (the instances of one bake)."""


def _check_object_keys(e: Any, where: str, instances: bool) -> str:
    """The keys of one object's own (name, hashes, box, tint, file name); its ``where``."""
    name = _need(e, "name", str, where)
    if not OBJECT_NAME_RE.fullmatch(name):
        raise _Bad(f"{where}.name: expected [A-Za-z0-9_-]+, got {name!r}")
    where = f"object '{name}'"
    if not _need(e, "mesh_hash", str, where):
        raise _Bad(f"{where}.mesh_hash: empty")
    _vec3(e, "box_center", where)
    _vec3(e, "box_half", where, positive=True)
    secs = _need(e, "bake_seconds", (int, float), where)
    if not math.isfinite(secs) or secs < 0:
        raise _Bad(f"{where}.bake_seconds: expected a finite number >= 0")
    file = _need(e, "file", str, where)
    m = CONTAINER_RE.fullmatch(file)
    if not m or (m.group(1) != name and not instances):
        raise _Bad(f"{where}.file: expected '{OBJECTS_DIR}/{name}.<digest>.lsf', got {file!r}")
    if "tint" in e and min(_vec3(e, "tint", where)) < 0:
        raise _Bad(f"{where}.tint: expected 3 finite numbers >= 0")
    if "bake_key" in e and not (isinstance(e["bake_key"], str) and _HEX64_RE.fullmatch(e["bake_key"])):
        raise _Bad(f"{where}.bake_key: expected 64 lowercase hex digits (the digest of its bake)")
    return where


def _check_entry(e: Any, where: str, instances: bool = False, checked: set | None = None) -> None:
    """One manifest entry; ``checked`` holds the container keys of entries already checked."""
    where = _check_object_keys(e, where, instances)
    key = repr([e.get(k) for k in _CONTAINER_KEYS])
    if checked is not None and key in checked:
        return
    try:
        hull_extents(e.get("hull"))
    except ValueError as err:
        raise _Bad(f"{where}.{err}") from None
    uv, st = _int(e, "uv", where, 2), _int(e, "st", where, 1)
    _int(e, "supersample", where, 1)
    slabs = _need(e, "slabs", list, where)
    ok = all(isinstance(s, str) for s in slabs)
    if not ok or len(set(slabs)) != len(slabs) or not set(slabs) <= set(SLAB_NAMES):
        raise _Bad(f"{where}.slabs: expected distinct names from {SLAB_NAMES}, got {slabs!r}")
    st_of = _slab_st(e, slabs, st, where)
    file_bytes = _int(e, "file_bytes", where, HEADER_SIZE)
    comps = _need(e, "components", list, where)
    end, keys = HEADER_SIZE, set()
    for i, c in enumerate(comps):
        _check_component(c, f"{where}.components[{i}]", slabs)
        if (c["slab"], c["name"]) in keys:
            raise _Bad(f"{where}: component {c['slab']}/{c['name']} listed twice")
        keys.add((c["slab"], c["name"]))
        if c["offset"] != align(end):
            raise _Bad(f"{where}.components[{i}].offset: {c['offset']}, expected {align(end)}")
        end = c["offset"] + c["nbytes"]
    if end != file_bytes:
        raise _Bad(f"{where}.file_bytes: {file_bytes}, the components end at {end}")
    if "vq" in e:
        if "slab_st" in e:
            raise _Bad(f"{where}.slab_st: vector-quantised fields have one st for all slabs")
        _check_vq(e, comps, slabs, uv, st, where)
    else:
        ambient = set()
        for s in slabs:
            shape = [uv, uv, st_of[s], st_of[s], 4]
            for cname in SLAB_COMPONENTS:
                c = next((c for c in comps if c["slab"] == s and c["name"] == cname), None)
                if c is None:
                    raise _Bad(f"{where}: slab {s} has no {cname} component")
                allowed = [d.str for d in component_dtypes(cname)]
                if c["shape"] != shape or c["dtype"] not in allowed:
                    raise _Bad(
                        f"{where}: slab {s} {cname} is {c['dtype']} {c['shape']}, inconsistent with "
                        f"uv={uv}, st={st_of[s]} (expected {' or '.join(allowed)} {shape})"
                    )
                if cname == "ambient":
                    ambient.add(c["dtype"])
        if len(ambient) > 1:
            raise _Bad(f"{where}: the slabs' ambient components mix dtypes {sorted(ambient)}")
    if _int(e, "rays", where) != sum(uv * uv * st_of[s] ** 2 for s in slabs):
        raise _Bad(f"{where}.rays: does not match slabs, uv and st")
    if "vq" in e or not slabs:  # what the uncompressed fields take (or took, before 16-bit ambient)
        per_ray = [ray_bytes(d) for d in component_dtypes("ambient")]
    else:
        per_ray = [ray_bytes(np.dtype(next(iter(ambient))))]
    if _int(e, "raw_bytes", where) not in [e["rays"] * b for b in per_ray]:
        raise _Bad(f"{where}.raw_bytes: does not match rays × {' or '.join(map(str, per_ray))} bytes")
    if checked is not None:
        checked.add(key)


def _slab_st(e: dict, slabs: list[str], st: int, where: str) -> dict[str, int]:
    """Slab name -> focal-plane resolution: ``st``, or the entry's ``slab_st`` where it sets one."""
    if "slab_st" not in e:
        return dict.fromkeys(slabs, st)
    per = _need(e, "slab_st", dict, where)
    for s, v in per.items():
        if s not in slabs:
            raise _Bad(f"{where}.slab_st: {s!r} is not one of the baked slabs {slabs}")
        if not isinstance(v, int) or isinstance(v, bool) or v < 1 or v == st:
            raise _Bad(f"{where}.slab_st.{s}: expected an integer >= 1 other than st = {st}, got {v!r}")
    return {s: per.get(s, st) for s in slabs}


def _check_vq(e: dict, comps: list, slabs: list[str], uv: int, st: int, where: str) -> None:
    """The ``vq`` record and components of a vector-quantised object (``bake/vq.py``)."""
    vq = _need(e, "vq", dict, where)
    w = f"{where}.vq"
    block = _need(vq, "block", list, w)
    if len(block) != 4 or not all(
        isinstance(b, int) and not isinstance(b, bool) and 1 <= b <= 8 for b in block
    ):
        raise _Bad(f"{w}.block: expected 4 integers 1..8, got {block!r}")
    _int(vq, "depth_bits", w, 1)
    _int(vq, "range_bits", w, 0)
    x = _need(vq, "depth_unit_texels", (int, float), w)
    if not math.isfinite(x) or x <= 0:
        raise _Bad(f"{w}.depth_unit_texels: expected a positive number, got {x!r}")
    ranges = _need(vq, "depth_ranges", list, w)
    if not ranges or not all(
        isinstance(r, int | float) and not isinstance(r, bool) and r > 0 for r in ranges
    ):
        raise _Bad(f"{w}.depth_ranges: expected positive numbers, got {ranges!r}")
    counts = {"vq_geometry_codebook": _int(vq, "geometry_codewords", w, 1)}
    counts["vq_ambient_codebook"] = _int(vq, "ambient_codewords", w, 1)
    bu, bv, bs, bt = block
    grid = [-(-uv // bu), -(-uv // bv), -(-st // bs), -(-st // bt)]

    def find(slab, name):
        c = next((c for c in comps if c["slab"] == slab and c["name"] == name), None)
        if c is None:
            raise _Bad(f"{where}: {'slab ' + slab if slab else 'object'} has no {name} component")
        return c

    shapes = {
        "vq_geometry_codebook": [4, counts["vq_geometry_codebook"], bu, bv, bs + 1, bt + 1],
        "vq_ambient_codebook": [4, counts["vq_ambient_codebook"], bu, bv, bs + 1, bt + 1],
        "vq_geometry_index": [len(slabs), *grid],
        "vq_ambient_index": [len(slabs), *grid],
        "vq_geometry_range": [counts["vq_geometry_codebook"]],
    }
    for name, dtype in VQ_COMPONENTS.items():
        c = find(None, name)
        want = shapes.get(name)
        ok = c["dtype"] in [d.str for d in component_dtypes(name)] and (
            c["shape"] == want
            if want
            else len(c["shape"]) == 1 and c["shape"][0] <= len(slabs) * math.prod(grid)
        )
        if not ok:
            raise _Bad(
                f"{where}: {name} is {c['dtype']} {c['shape']}, inconsistent with {len(slabs)} slabs, "
                f"uv={uv}, st={st}, block {block} (expected {dtype.str} {want or '[n]'})"
            )


def parse_manifest(path: Path, data: bytes) -> dict:
    """Decode and validate manifest.json; every problem becomes a BundleError naming the key."""
    try:
        m = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path}: {MANIFEST} is not valid JSON ({exc}): the bundle is corrupt") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT_NAME:
        fmt = m.get("format") if isinstance(m, dict) else None
        raise BundleError(
            f"{path}: not a lightslab bundle ({MANIFEST} format {fmt!r}, expected {FORMAT_NAME!r})"
        )
    version = m.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise BundleError(f"{path}: {MANIFEST}: version: expected an integer, got {version!r}")
    if version != FORMAT_VERSION:
        raise BundleError(
            f"{path}: bundle format {version}, this lightslab reads {FORMAT_VERSION}: re-bake "
            f"(lightslab bake SCENE -o {path})"
        )
    try:
        features = _need(m, "features", list, "manifest")
        unknown = [f for f in features if f not in KNOWN_FEATURES]
        if unknown:
            raise BundleError(
                f"{path}: the bundle uses features {unknown} that this lightslab does not read: "
                "upgrade lightslab or re-bake"
            )
        objects = _need(m, "objects", list, "manifest")
        if "vq" not in features and any(isinstance(e, dict) and "vq" in e for e in objects):
            raise _Bad("features: objects are vector-quantised but 'vq' is not listed")
        if SLAB_ST_FEATURE not in features and any(isinstance(e, dict) and "slab_st" in e for e in objects):
            raise _Bad(f"features: objects have slab_st but '{SLAB_ST_FEATURE}' is not listed")
        names: set[str] = set()
        checked: set[str] = set()
        for i, e in enumerate(objects):
            _check_entry(e, f"objects[{i}]", INSTANCES_FEATURE in features, checked)
            if e["name"] in names:
                raise _Bad(f"objects[{i}].name: '{e['name']}' listed twice")
            names.add(e["name"])
    except _Bad as exc:
        raise BundleError(f"{path}: {MANIFEST}: {exc}: the bundle is corrupt or foreign") from None
    return m


@dataclass(frozen=True)
class Component:
    """One named array of an object beyond the slab fields (e.g. a VQ codebook or indices)."""

    name: str
    """[a-z][a-z0-9_]*; unique per (slab, name) within an object."""
    array: np.ndarray
    slab: int | None = None
    """Slab index it belongs to, or None for per-object data."""
    encoding: str = "raw"
    """"raw" (mapped at load) or "zstd" (decoded once at load)."""
    level: int | None = None
    """zstd level of this component (None: the writer's ``zstd_level``)."""
