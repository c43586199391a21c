"""Where a resumable bake keeps its objects until the one manifest write commits them.

``lightslab bake`` (one process or Ray workers, ``bake.cluster``) writes each object's
container as soon as it is baked into a staging folder beside the bundle::

    .NAME.lsb.partial/
      objects/<name>.<digest>.lsf   containers, named by content as in a bundle
      done/<name>.json              {"key": bake key, "entry": manifest entry}, written last

A ``done`` record is written (temp name, fsync, ``os.replace``) only after its container is on
disk, so a record always names a whole container; a process killed before that leaves at most
a ``.tmp-*`` file. The bundle at ``NAME.lsb`` is not touched until ``commit``: the containers
move into its ``objects/`` folder (content names never clash with different bytes) and its
manifest is swapped once (``os.replace``, the commit point of ``bake.bundle``). An interrupted
bake therefore leaves the earlier bundle readable, and the next bake of the same bundle finds
the records and keeps every object whose key still matches and whose container verifies,
in the staging folder or, where a commit ended before its manifest, in the bundle's folder.

The bake key (``bake_key``) is a digest of everything an object's bytes depend on: the mesh
and material (``ObjectMesh.content_hash``), uv, st, slabs, supersampling, encoding, VQ
settings and the format and tool versions. Committed manifest entries carry it too
(``bake_key``), which is what makes a re-bake incremental.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import mmap
import os
import secrets
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from lightslab.bake.bundle import (
    TMP_PREFIX,
    bundle_lock,
    fsync_dir,
    manifest_bytes,
    new_manifest,
    prepare_objects,
    publish_staging,
    tool_version,
    unwritable,
    write_new_file,
)
from lightslab.bake.bundle_format import (
    CONTAINER_RE,
    FORMAT_VERSION,
    HEADER_SIZE,
    MANIFEST,
    OBJECTS_DIR,
    container_header,
    parse_manifest,
    read_manifest_bytes,
)
from lightslab.bake.fields import ObjectFields
from lightslab.core.errors import BundleError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: bakes of one bundle are not serialised
    fcntl = None

DONE_DIR = "done"
KEY_FIELD = "bake_key"
"""Manifest entry field holding the object's bake key."""


def bake_key(
    mesh_hash: str,
    *,
    uv: int,
    st: int,
    slabs: Sequence[int],
    supersample: int,
    encoding: str,
    zstd_level: int,
    vq: Mapping | None,
    slab_st: Mapping[int, int] | None = None,
) -> str:
    """Digest of everything the bytes of one object's container depend on."""
    desc = {
        "format": FORMAT_VERSION,
        "tool": tool_version(),
        "mesh": mesh_hash,
        "uv": int(uv),
        "st": int(st),
        "slabs": sorted(int(k) for k in slabs),
        "supersample": int(supersample),
        "encoding": encoding,
        "zstd_level": int(zstd_level) if encoding == "zstd" else None,
        "vq": None if vq is None else {k: list(v) if isinstance(v, tuple) else v for k, v in vq.items()},
    }
    if slab_st:  # slabs with their own st (absent otherwise: the keys of earlier bakes hold)
        desc["slab_st"] = {str(int(k)): int(v) for k, v in sorted(slab_st.items())}
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()


def staging_path(out: Path) -> Path:
    return out.parent / f".{out.name}.partial"


@contextlib.contextmanager
def open_staging(out: Path) -> Iterator[Path]:
    """The staging folder of ``out`` (made when missing), held exclusively while in use."""
    staging = staging_path(out)
    try:
        (staging / OBJECTS_DIR).mkdir(parents=True, exist_ok=True)
        (staging / DONE_DIR).mkdir(exist_ok=True)
    except OSError as e:
        raise unwritable(out, e) from None
    fd = os.open(staging, os.O_RDONLY)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise BundleError(f"{out}: another bake is writing this bundle ({staging})") from None
        yield staging
    finally:
        # Nothing finished (an error before the first object): no folder left behind.
        if staging.exists() and not any((staging / DONE_DIR).glob("*.json")):
            shutil.rmtree(staging, ignore_errors=True)
        os.close(fd)


def write_objects(
    root: Path, fields: Sequence[ObjectFields], keys: Mapping[str, str], encoding: str, zstd_level: int
) -> list[dict]:
    """Write objects' containers into ``root``/objects and their done records; their entries.

    Objects with identical fields (instances, ``bake.sharing``) name one container, as
    ``write_bundle`` writes them; each object gets its own record."""
    prepared = prepare_objects(fields, encoding, zstd_level)
    entries = []
    for p in prepared:
        entry = dict(p.entry)
        entry[KEY_FIELD] = keys[p.name]
        entries.append(entry)
        if p.pieces is None:  # another object's container
            continue
        tmp = root / OBJECTS_DIR / f"{TMP_PREFIX}{secrets.token_hex(4)}-{p.name}.lsf"
        try:
            write_new_file(tmp, p.pieces)
            os.replace(tmp, root / entry["file"])  # same name means same bytes
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
    fsync_dir(root / OBJECTS_DIR)
    for entry in entries:
        name = entry["name"]
        rtmp = root / DONE_DIR / f"{TMP_PREFIX}{secrets.token_hex(4)}-{name}.json"
        write_new_file(
            rtmp, [json.dumps({"key": entry[KEY_FIELD], "entry": entry}, allow_nan=False).encode()]
        )
        os.replace(rtmp, root / DONE_DIR / f"{name}.json")
    return entries


def verify_container(root: Path, entry: Mapping) -> bool:
    """True when the container ``entry`` names under ``root`` is whole: size, header, padding
    and every component's SHA-256."""
    comps = entry["components"]
    try:
        with open(root / entry["file"], "rb") as f:
            if os.fstat(f.fileno()).st_size != entry["file_bytes"]:
                return False
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm, memoryview(mm) as mv:
                if mv[:HEADER_SIZE] != container_header(len(comps)):
                    return False
                end = HEADER_SIZE
                for c in comps:
                    off, n = c["offset"], c["nbytes"]
                    if any(mv[end:off]) or hashlib.sha256(mv[off : off + n]).hexdigest() != c["sha256"]:
                        return False
                    end = off + n
    except (OSError, ValueError):
        return False
    return True


def staged_root(staging: Path, out: Path, entry: Mapping) -> Path | None:
    """Where the container of a done record's ``entry`` is whole: the staging folder, or the
    bundle's folder ``out`` (where a commit that ended before its manifest had moved it);
    None when in neither."""
    return next((root for root in (staging, out) if verify_container(root, entry)), None)


def staged_entries(staging: Path) -> dict[str, dict]:
    """Done records of an earlier, unfinished bake: object name -> entry (bake key inside)."""
    found: dict[str, dict] = {}
    for rec in sorted((staging / DONE_DIR).glob("*.json")):
        if rec.name.startswith(TMP_PREFIX):
            continue
        try:
            data = json.loads(rec.read_text())
            entry = data["entry"]
            if entry.get(KEY_FIELD) != data["key"] or not CONTAINER_RE.fullmatch(entry["file"]):
                continue
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        found[entry["name"]] = entry
    return found


def committed_entries(out: Path, keep_others: bool) -> list[dict] | None:
    """The entries of the bundle at ``out`` (None when there is none).

    Refuses what ``write_bundle`` refuses: a file, or a non-empty folder that is not a bundle.
    A bundle whose manifest cannot be read counts as none when it is replaced whole; with
    ``keep_others`` (``--objects``) its other objects must be kept, so it is an error.
    """
    if not out.exists():
        return None
    if not out.is_dir():
        raise BundleError(f"{out}: exists and is not a bundle directory; refusing to replace it")
    if not (out / MANIFEST).exists():
        if any(p for p in out.iterdir() if not p.name.startswith(".")):
            raise BundleError(
                f"{out}: exists and is not a lightslab bundle (no {MANIFEST}); refusing to write into it"
            )
        return None
    try:
        return parse_manifest(out, read_manifest_bytes(out))["objects"]
    except BundleError:
        if keep_others:
            raise
        return None


def commit(out: Path, staging: Path, entries: list[dict], staged: set[str]) -> dict:
    """Make ``entries`` the bundle at ``out``: the containers of the objects named in
    ``staged`` move from the staging folder, the others are already in ``out``. One manifest
    write is the commit point; the staging folder is removed after it."""
    manifest = new_manifest(entries)
    referenced = {e["file"] for e in entries}
    if not out.exists():
        for f in (staging / OBJECTS_DIR).iterdir():
            if f"{OBJECTS_DIR}/{f.name}" not in referenced:
                f.unlink()
        shutil.rmtree(staging / DONE_DIR)
        publish_staging(staging, manifest, out)
        return manifest
    with bundle_lock(out):
        (out / OBJECTS_DIR).mkdir(exist_ok=True)
        moved: set[str] = set()
        for e in entries:
            if e["name"] in staged and e["file"] not in moved:
                os.replace(staging / e["file"], out / e["file"])  # same name, same bytes
                moved.add(e["file"])
        fsync_dir(out / OBJECTS_DIR)
        tmp = out / f".{MANIFEST}{TMP_PREFIX}{secrets.token_hex(4)}"
        try:
            write_new_file(tmp, [manifest_bytes(manifest)])
            os.replace(tmp, out / MANIFEST)  # the commit point
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        fsync_dir(out)
        for f in (out / OBJECTS_DIR).iterdir():
            rel = f"{OBJECTS_DIR}/{f.name}"
            if rel not in referenced and (CONTAINER_RE.fullmatch(rel) or f.name.startswith(TMP_PREFIX)):
                with contextlib.suppress(OSError):
                    f.unlink()
    shutil.rmtree(staging, ignore_errors=True)
    return manifest
