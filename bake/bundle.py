"""Bundles: the baked light fields of a scene's objects on disk (docs/SCENE.md §3).

A bundle is a directory, conventionally ``NAME.lsb/``::

    NAME.lsb/
      manifest.json                  format, version, per object: metadata + component layout
      objects/<name>.<digest>.lsf    one container per object

Objects whose fields are identical (instances of one mesh, ``bake.sharing``) name one
container, named by the first of them; their entries differ in name and ``tint``.

Why a directory: re-baking one object (``lightslab bake --objects bunny``) writes one new
container and swaps the manifest; the other objects' files stay untouched, byte for byte.
The manifest swap (``os.replace``) is the single commit point. Containers are named by a
digest of their content, so a write never overwrites a file the previous manifest names, and
an interrupted write leaves the previous bundle whole (a first write goes to a staging
directory beside the destination that is renamed into place).

Container: a 64-byte header (magic, format version, component count, zeros), then the
components in manifest order, each at a multiple of 64 bytes with zero padding between. A
``raw`` component is its C-order little-endian bytes, mapped without a copy (``np.frombuffer``
over ``mmap``); a ``zstd`` component is one zstd frame, decoded once at load. The manifest's
component layout lists each one: name, slab (``null`` for per-object data such as a VQ
codebook), dtype, shape, encoding, offset, stored and decoded bytes, SHA-256 of the stored
bytes. New kinds of data (docs/METHOD.md §6: ``codebook``, ``indices``) are new names in that
list, not a format break; the manifest's ``features`` list names whatever a reader must
understand to render, and a reader refuses features it does not know.

This module writes bundles; ``bundle_read`` reads and verifies them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import numbers
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import zstandard

from lightslab.bake import vq_io as vq
from lightslab.bake.bundle_format import (
    COMPONENT_NAME_RE,
    CONTAINER_RE,
    DIGEST_LEN,
    DTYPES,
    ENCODINGS,
    FORMAT_NAME,
    FORMAT_VERSION,
    HEADER_SIZE,
    MANIFEST,
    OBJECT_NAME_RE,
    OBJECTS_DIR,
    SLAB_COMPONENTS,
    SLAB_ST_FEATURE,
    Component,
    align,
    component_dtypes,
    container_header,
    hull_extents,
    parse_manifest,
    read_manifest_bytes,
)
from lightslab.bake.fields import ObjectFields
from lightslab.bake.sharing import instance_features, share_containers
from lightslab.bake.vq_codec import CompressedFields
from lightslab.core.errors import BundleError
from lightslab.core.scene import SLAB_NAMES

_TMP = ".tmp-"

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: writers are not serialised
    fcntl = None


@dataclass
class _Prepared:
    name: str
    entry: dict
    pieces: list[object] | None
    """Buffers to write in order: header, padding, component data (None: the container is
    another object's, ``bake.sharing.share_containers``)."""


def tool_version() -> str:
    """The installed lightslab version (recorded in manifests)."""
    try:
        return version("lightslab")
    except PackageNotFoundError:
        return "unknown"


def _finite_vec3(v: object, what: str) -> list[float]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: expected 3 finite numbers, got {v!r}")
    return [float(x) for x in a]


def _hull_entry(hull: object, where: str) -> list[list[float]] | None:
    try:
        a = hull_extents(hull)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    return None if a is None else a.tolist()


def _prepare(
    fields: ObjectFields,
    encoding: str,
    level: int,
    extras: Sequence[Component],
    memo: dict | None = None,
):
    """Validate and encode one object in memory (nothing touches the disk before all pass).

    ``memo`` (shared by the objects of one write) encodes and hashes an array that several
    objects share (instances, ``bake.sharing``) once."""
    name = fields.name
    where = f"object '{name}'"
    if not isinstance(name, str) or not OBJECT_NAME_RE.fullmatch(name):
        raise ValueError(f"object name {name!r}: expected [A-Za-z0-9_-]+")
    if not isinstance(fields.mesh_hash, str) or not fields.mesh_hash:
        raise ValueError(f"{where}: mesh_hash: expected a non-empty string")
    for key, lo in (("uv", 2), ("st", 1), ("supersample", 1)):
        v = getattr(fields, key)
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{where}: {key}: expected an integer >= {lo}, got {v!r}")
    half = _finite_vec3(fields.box_half, f"{where}: box_half")
    if min(half) <= 0:
        raise ValueError(f"{where}: box_half: expected positive half extents, got {half}")
    seconds = float(fields.bake_seconds)
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{where}: bake_seconds: expected a finite number >= 0")
    uv, st = int(fields.uv), int(fields.st)
    comps: list[Component] = []
    compressed = isinstance(fields, CompressedFields)
    slab_st: dict[str, int] = {}
    for k in sorted(fields.slabs):
        sf = fields.slabs[k]
        if k not in range(len(SLAB_NAMES)) or sf.slab != k:
            raise ValueError(f"{where}: slab key {k!r} and SlabFields.slab {sf.slab!r} disagree")
        st_k = st if compressed or np.ndim(sf.ambient) != 5 else int(np.shape(sf.ambient)[2])
        if st_k != st:
            slab_st[SLAB_NAMES[k]] = st_k
        shape = (uv, uv, st_k, st_k, 4)
        for cname in () if compressed else SLAB_COMPONENTS:
            a = np.asarray(getattr(sf, cname))
            allowed = component_dtypes(cname)
            if a.shape != shape or a.dtype not in allowed:
                raise ValueError(
                    f"{where}: slab {SLAB_NAMES[k]} {cname}: expected {' or '.join(map(str, allowed))} "
                    f"{shape} (uv={uv}, st={st_k}), got {a.dtype} {a.shape}"
                )
            comps.append(Component(cname, a, k, encoding))
    kinds = {c.array.dtype.str for c in comps if c.name == "ambient"}
    if len(kinds) > 1:
        raise ValueError(f"{where}: the slabs' ambient arrays mix dtypes {sorted(kinds)}")
    if compressed:  # indices and codebooks instead of the slab fields (docs/METHOD.md §6)
        comps += vq.bundle_components(fields)
    seen = {(c.slab, c.name) for c in comps}
    for c in extras:
        if not COMPONENT_NAME_RE.fullmatch(c.name):
            raise ValueError(f"{where}: component name {c.name!r}: expected [a-z][a-z0-9_]*")
        if c.slab is not None and c.slab not in fields.slabs:
            raise ValueError(f"{where}: component {c.name!r} names slab {c.slab}, not baked")
        if (c.slab, c.name) in seen:
            raise ValueError(f"{where}: component {c.name!r} (slab {c.slab}) given twice")
        seen.add((c.slab, c.name))
        comps.append(c)

    entries, pieces, offset = [], [container_header(len(comps))], HEADER_SIZE
    memo = {} if memo is None else memo
    for c in comps:
        if c.encoding not in ENCODINGS:
            raise ValueError(f"{where}: component {c.name!r}: encoding {c.encoding!r}")
        key = (id(c.array), c.encoding, level if c.level is None else c.level)
        if key in memo:
            _, a, data, sha = memo[key]
        else:
            a = np.asarray(c.array)
            a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
            if a.dtype.str not in DTYPES:
                raise ValueError(f"{where}: component {c.name!r}: dtype {a.dtype} not storable")
            data = a.reshape(-1).view(np.uint8).data
            if c.encoding == "zstd":
                cz = zstandard.ZstdCompressor(level=key[2], write_checksum=True)
                data = cz.compress(data)
            sha = hashlib.sha256(data).hexdigest()
            memo[key] = (c.array, a, data, sha)  # c.array kept: its id stays unique meanwhile
        nbytes = memoryview(data).nbytes
        start = align(offset)
        pieces += [bytes(start - offset), data]
        entries.append(
            {
                "name": c.name,
                "slab": None if c.slab is None else SLAB_NAMES[c.slab],
                "dtype": a.dtype.str,
                "shape": list(a.shape),
                "encoding": c.encoding,
                "offset": start,
                "nbytes": nbytes,
                "raw_nbytes": a.nbytes,
                "sha256": sha,
            }
        )
        offset = start + nbytes
    # Content-addressed name: header and padding follow from the layout, which holds the hashes.
    digest = hashlib.sha256(json.dumps(entries, sort_keys=True).encode()).hexdigest()
    entry = {
        "name": name,
        "mesh_hash": fields.mesh_hash,
        "box_center": _finite_vec3(fields.box_center, f"{where}: box_center"),
        "box_half": half,
        "uv": uv,
        "st": st,
        **({"slab_st": slab_st} if slab_st else {}),
        "supersample": int(fields.supersample),
        "hull": _hull_entry(fields.hull, where),
        "slabs": [SLAB_NAMES[k] for k in sorted(fields.slabs)],
        "bake_seconds": seconds,
        "tint": _tint_entry(fields.tint, where),
        "rays": fields.ray_count,
        "raw_bytes": fields.raw_bytes,
        "file": f"{OBJECTS_DIR}/{name}.{digest[:DIGEST_LEN]}.lsf",
        "file_bytes": offset,
        "components": entries,
    }
    if compressed:
        entry["vq"] = vq.vq_manifest_entry(fields)
    return _Prepared(name, entry, pieces)


def _tint_entry(tint: object, where: str) -> list[float]:
    t = _finite_vec3(tint, f"{where}: tint")
    if min(t) < 0:
        raise ValueError(f"{where}: tint: expected components >= 0, got {t}")
    return t


def write_new_file(path: Path, pieces: Iterable[object]) -> None:
    """Write a new file (never an existing one) and flush it to disk. Tests interrupt it."""
    with open(path, "xb") as f:
        for p in pieces:
            f.write(p)
        f.flush()
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def bundle_lock(path: Path) -> Iterator[None]:
    """Serialise writers of one bundle (flock on the directory itself: no lock file)."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def new_manifest(entries: list[dict]) -> dict:
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "features": ([vq.VQ_FEATURE] if any("vq" in e for e in entries) else [])
        + instance_features(entries)
        + ([SLAB_ST_FEATURE] if any("slab_st" in e for e in entries) else []),
        "tool": {"name": "lightslab", "version": tool_version()},
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "objects": entries,
    }


def manifest_bytes(manifest: dict) -> bytes:
    return (json.dumps(manifest, indent=1, allow_nan=False) + "\n").encode()


def _write_objects(root: Path, prepared: list[_Prepared], temps: list[Path], made: list[Path]):
    """Each container goes to a temp name, then to its content name (made: new final names)."""
    for p in prepared:
        if p.pieces is None:  # another object's container (bake.sharing.share_containers)
            continue
        final = root / p.entry["file"]
        tmp = root / OBJECTS_DIR / f"{_TMP}{secrets.token_hex(4)}-{p.name}.lsf"
        temps.append(tmp)
        write_new_file(tmp, p.pieces)
        existed = final.exists()
        os.replace(tmp, final)  # same name means same bytes: replacing is harmless
        temps.remove(tmp)
        if not existed:
            made.append(final)


def unwritable(path: Path, e: OSError) -> BundleError:
    """The error for a bundle folder ``path`` that cannot be made or written (not a folder,
    not writable), naming what the OS refused."""
    return BundleError(f"{path}: cannot write the bundle there ({e.strerror}: {e.filename})")


def _write_fresh(path: Path, prepared: list[_Prepared]) -> dict:
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        while True:
            staging = parent / f".{path.name}{_TMP}{secrets.token_hex(4)}"
            try:
                os.mkdir(staging)
                break
            except FileExistsError:  # pragma: no cover - 32 random bits collided
                continue
    except OSError as e:
        raise unwritable(path, e) from None
    share_containers(prepared)
    try:
        (staging / OBJECTS_DIR).mkdir()
        _write_objects(staging, prepared, [], [])
        manifest = new_manifest([p.entry for p in prepared])
        publish_staging(staging, manifest, path)
        return manifest
    except BaseException:
        _rmtree(staging)
        raise


def publish_staging(staging: Path, manifest: dict, path: Path) -> None:
    """Write ``manifest`` into the staging folder of a first write (its containers already
    there), flush both, and rename the folder to ``path``: the one commit point."""
    write_new_file(staging / MANIFEST, [manifest_bytes(manifest)])
    fsync_dir(staging / OBJECTS_DIR)
    fsync_dir(staging)
    try:
        os.rename(staging, path)
    except OSError as exc:
        raise BundleError(f"{path}: appeared while this bundle was written ({exc})") from exc
    fsync_dir(path.parent)


def _kept_containers(kept: list[dict]) -> dict[str, str]:
    """Content digest -> container file of the entries an update keeps."""
    return {CONTAINER_RE.fullmatch(e["file"]).group(2): e["file"] for e in kept}


def _rmtree(path: Path) -> None:

    shutil.rmtree(path, ignore_errors=True)


def _write_in_place(path: Path, prepared: list[_Prepared], replace_objects: bool) -> dict:
    mpath = path / MANIFEST
    kept: list[dict] = []
    if mpath.exists():
        if not replace_objects:
            kept = parse_manifest(path, read_manifest_bytes(path))["objects"]
    elif any(p for p in path.iterdir() if not p.name.startswith(".")):
        raise BundleError(
            f"{path}: exists and is not a lightslab bundle (no {MANIFEST}); refusing to write into it"
        )
    (path / OBJECTS_DIR).mkdir(exist_ok=True)
    share_containers(prepared, _kept_containers(kept))
    new = {p.name: p.entry for p in prepared}
    entries = [new.pop(e["name"], e) for e in kept] + list(new.values())
    temps: list[Path] = []
    made: list[Path] = []
    try:
        _write_objects(path, prepared, temps, made)
        fsync_dir(path / OBJECTS_DIR)
        manifest = new_manifest(entries)
        tmp = path / f".{MANIFEST}{_TMP}{secrets.token_hex(4)}"
        temps.append(tmp)
        write_new_file(tmp, [manifest_bytes(manifest)])
        os.replace(tmp, mpath)  # the commit point
        temps.remove(tmp)
        fsync_dir(path)
    except BaseException:
        for f in temps + made:
            with contextlib.suppress(OSError):
                f.unlink()
        raise
    # Committed: drop containers no manifest names any more, and litter of killed writers.
    referenced = {e["file"] for e in entries}
    for f in (path / OBJECTS_DIR).iterdir():
        rel = f"{OBJECTS_DIR}/{f.name}"
        if rel not in referenced and (CONTAINER_RE.fullmatch(rel) or f.name.startswith(_TMP)):
            with contextlib.suppress(OSError):
                f.unlink()
    for f in path.glob(f".{MANIFEST}{_TMP}*"):
        with contextlib.suppress(OSError):
            f.unlink()
    return manifest


def write_bundle(
    path: str | os.PathLike[str],
    fields: Mapping[str, ObjectFields],
    *,
    replace_objects: bool = True,
    encoding: str = "raw",
    zstd_level: int = 3,
    extra_components: Mapping[str, Sequence[Component]] | None = None,
) -> dict:
    """Write ``fields`` as the bundle at ``path`` atomically; returns the manifest written.

    replace_objects=True: the bundle then holds exactly ``fields`` (objects of a previous
    bundle that are not in ``fields`` are dropped, whatever its version). False: objects of
    the existing bundle that ``fields`` does not name are kept, files untouched. ``encoding``
    ("raw" or "zstd") applies to the slab fields; ``extra_components`` adds named arrays per
    object. Invalid fields raise ValueError (a baker bug) before anything is written.
    """
    path = Path(path)
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding {encoding!r}: expected one of {ENCODINGS}")
    extras = dict(extra_components or {})
    for key in extras:
        if key not in fields:
            raise ValueError(f"extra_components names object {key!r}, which is not in fields")
    prepared, memo = [], {}
    for key, f in fields.items():
        if key != f.name:
            raise ValueError(f"fields key {key!r} differs from ObjectFields.name {f.name!r}")
        prepared.append(_prepare(f, encoding, zstd_level, extras.get(key, ()), memo))
    if path.exists() and not path.is_dir():
        raise BundleError(f"{path}: exists and is not a bundle directory; refusing to replace it")
    if not path.exists():
        return _write_fresh(path, prepared)
    with bundle_lock(path):
        return _write_in_place(path, prepared, replace_objects)


def update_bundle(
    path: str | os.PathLike[str],
    fields_subset: Mapping[str, ObjectFields],
    *,
    encoding: str = "raw",
    zstd_level: int = 3,
    extra_components: Mapping[str, Sequence[Component]] | None = None,
) -> dict:
    """Re-bake some objects of an existing bundle: their containers are replaced, the others'
    files stay untouched, and the manifest is swapped at the end. Refuses (BundleError) a
    missing bundle or one of another format version: that needs a full re-bake."""
    path = Path(path)
    parse_manifest(path, read_manifest_bytes(path))
    return write_bundle(
        path,
        fields_subset,
        replace_objects=False,
        encoding=encoding,
        zstd_level=zstd_level,
        extra_components=extra_components,
    )


# --------------------------------------------------------------------------- staged writers
# What ``bake.cluster_store`` (a bake that writes objects as they finish and the manifest at
# the end) needs of this writer, so that its containers and manifest are this module's bytes.

TMP_PREFIX = _TMP
"""Start of the temporary names writers use; a committed writer deletes them as litter."""


def prepare_objects(
    fields: Sequence[ObjectFields], encoding: str = "raw", zstd_level: int = 3
) -> list[_Prepared]:
    """Validate and encode objects in memory as ``write_bundle`` does: each has ``entry`` (its
    manifest entry) and ``pieces`` (the container's buffers, None for an instance that names
    an earlier object's container)."""
    memo: dict = {}
    prepared = [_prepare(f, encoding, zstd_level, (), memo) for f in fields]
    share_containers(prepared)
    return prepared
