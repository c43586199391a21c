"""``lightslab bake``: bake a scene into a bundle in this process or on Ray workers.

Every object bakes independently; objects with the same mesh, material and settings form one
group and bake once (as ``bake_scene`` shares them). ``bake_bundle`` plans the bake, skips what
is already baked, bakes the rest and writes the manifest once at the end:

- Incremental: an object of the bundle at OUT whose bake key (mesh and material hash, uv, st,
  slabs, supersampling, encoding, VQ settings: ``cluster_store.bake_key``) is unchanged and
  whose container verifies is kept, files untouched. ``force`` bakes everything named.
- Resume: a bake that stopped (Ctrl-C, a killed driver) leaves its finished objects in the
  staging folder beside OUT (``cluster_store``) and OUT as it was; the next bake keeps the
  staged objects whose key matches and whose container verifies.
- In this process (``pool=None``, ``LocalPool``): the groups' tasks one after another in scene
  order, each with the baker's progress bar, each group's containers staged as it ends. On Ray
  (``cluster_ray.RayPool``): one task per group, each on its own worker with its own GL
  context, writing its own containers. Either way a line per object as its task ends, and a
  table and a total at the end. The containers are the same bytes either way: the same
  functions on the same inputs, and the manifest lists the objects in scene order whatever
  order the tasks finish in.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

from lightslab.bake.bake_progress import summary
from lightslab.bake.baker import DEFAULT_SUPERSAMPLE
from lightslab.bake.bundle_format import parse_manifest, read_manifest_bytes
from lightslab.bake.cluster_store import (
    KEY_FIELD,
    bake_key,
    commit,
    committed_entries,
    open_staging,
    staged_entries,
    staged_root,
    verify_container,
)
from lightslab.bake.cluster_task import CRASH_ONCE_ENV, bake_group
from lightslab.bake.sharing import object_identity
from lightslab.bake.vq import vq_summary
from lightslab.bake.vq_train import VQSettings
from lightslab.core.errors import BundleError, SceneError
from lightslab.core.scene import SLAB_NAMES, ObjectDesc, Scene

COST_TRIANGLES = 10_000
"""Triangles that cost a bake about as much as its rays alone (llvmpipe, the asset scene: 4 s
for a 12-triangle box, 8.7 s for the 16k-triangle bunny, textured meshes about twice a plain
one's time), for the order of the tasks only."""


@dataclass(frozen=True)
class BakeOptions:
    """Settings of one bake (``None``: each object's ``[objects.bake]``, the baker's default)."""

    uv: int | None = None
    st: int | None = None
    supersample: int | None = None
    vq: VQSettings | None = None
    encoding: str = "raw"
    zstd_level: int = 3
    force: bool = False


@dataclass
class _Planned:
    obj: ObjectDesc
    key: str
    rays: int
    tint: list[float]
    cost: float
    """Estimated bake time, in arbitrary units (the order tasks are started in)."""


@dataclass
class BakeReport:
    """What ``bake_bundle`` did: object names baked now, kept from OUT, resumed from staging."""

    manifest: dict
    baked: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    resumed: list[str] = field(default_factory=list)
    rays: int = 0
    """Rays of the objects baked now (each shared bake counted once)."""
    seconds: float = 0.0
    """Wall time of the whole bake (planning, baking, verifying, committing)."""
    vq: dict[str, dict] = field(default_factory=dict)
    """Per object baked now with VQ: what ``vq.vq_summary`` shows (``cluster_task.vq_row``)."""

    @property
    def rays_per_second(self) -> float:
        return self.rays / self.seconds if self.seconds > 0 else 0.0


def _plan_one(obj: ObjectDesc, opts: BakeOptions) -> _Planned:
    ident = object_identity(obj)  # baked white or with its albedo at 1, tinted
    uv = obj.bake.uv if opts.uv is None else opts.uv
    st = obj.bake.st if opts.st is None else opts.st
    slabs = sorted({SLAB_NAMES.index(s) for s in obj.bake.slabs})
    st_of = obj.bake.resolutions(opts.st)
    slab_st = {k: v for k, v in st_of.items() if v != st}
    ss = DEFAULT_SUPERSAMPLE if opts.supersample is None else opts.supersample
    key = bake_key(
        ident.hash,
        uv=uv,
        st=st,
        slabs=slabs,
        supersample=ss,
        encoding=opts.encoding,
        zstd_level=opts.zstd_level,
        vq=None if opts.vq is None else asdict(opts.vq),
        slab_st=slab_st,
    )
    rays = sum(uv * uv * t * t for t in st_of.values())
    textured = any(p.texture is not None and p.uvs is not None for p in ident.mesh.parts)
    triangles = sum(len(p.faces) for p in ident.mesh.parts)
    cost = rays * (1.0 + textured + triangles / COST_TRIANGLES)
    return _Planned(obj=obj, key=key, rays=rays, tint=list(ident.tint), cost=cost)


def chosen_objects(scene: Scene, objects: Iterable[str] | None) -> list[ObjectDesc]:
    if objects is None:
        return list(scene.objects)
    wanted = list(objects)
    names = [o.name for o in scene.objects]
    for name in wanted:
        if name not in names:
            raise SceneError(
                str(scene.path or "<scene>"), "objects", f"an object name (one of {names}), got {name!r}"
            )
    return [o for o in scene.objects if o.name in set(wanted)]


def plan_in_background(scene: Scene, objects: Iterable[str] | None, opts: BakeOptions):
    """Start hashing the meshes on a thread (while a Ray cluster starts); ``bake_bundle``
    takes the returned future as ``plan``."""
    chosen = chosen_objects(scene, objects)
    pool = ThreadPoolExecutor(max_workers=1)
    future = pool.submit(lambda: [_plan_one(o, opts) for o in chosen])
    pool.shutdown(wait=False)
    return future


def _order(entries: dict[str, dict], chosen: list[ObjectDesc], committed: list[dict] | None, partial: bool):
    """Manifest order: scene order; with ``--objects`` into a bundle, its order, then new ones."""
    if partial and committed is not None:
        out = [entries.pop(e["name"], e) for e in committed]
        return out + [entries[o.name] for o in chosen if o.name in entries]
    return [entries[o.name] for o in chosen]


def _tinted(entry: dict, tint: list[float]) -> dict:
    """A kept entry with the scene's tint (fields baked white fit any uniform colour)."""
    if entry.get("tint", [1.0, 1.0, 1.0]) == tint:
        return entry
    return dict(entry, tint=tint)


def bake_bundle(
    scene: Scene,
    out: str | os.PathLike[str],
    *,
    objects: Iterable[str] | None = None,
    options: BakeOptions | None = None,
    pool=None,
    plan=None,
    progress: bool = True,
    on_object=None,
) -> BakeReport:
    """Bake ``scene`` (or the named ``objects``) into the bundle at ``out``; see the module doc.

    ``pool``: a started ``cluster_ray.RayPool`` (None: this process). ``plan``: the future of
    ``plan_in_background`` for the same scene, objects and options. ``on_object(name)`` is
    called as each object's container is on disk (tests interrupt the bake there).
    Objects not named by ``objects`` stay in an existing bundle as they are; without
    ``objects`` the bundle then holds exactly the scene's objects.
    """
    start = time.perf_counter()
    opts = options or BakeOptions()
    out = Path(out)
    partial = objects is not None
    chosen = chosen_objects(scene, objects)
    committed = committed_entries(out, keep_others=partial)
    planned = plan.result() if plan is not None else [_plan_one(o, opts) for o in chosen]

    def say(text: str) -> None:
        if progress:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()

    report = BakeReport(manifest={})
    with open_staging(out) as staging:
        previous = {e["name"]: e for e in committed or ()}
        staged = staged_entries(staging)
        entries: dict[str, dict] = {}
        todo: list[_Planned] = []
        in_place: set[str] = set()  # resumed, their containers already in ``out``
        for p in planned:
            name = p.obj.name
            old, half = previous.get(name), staged.get(name)
            if (
                not opts.force
                and old is not None
                and old.get(KEY_FIELD) == p.key
                and verify_container(out, old)
            ):
                entries[name] = _tinted(old, p.tint)
                report.kept.append(name)
            elif (
                not opts.force
                and half is not None
                and half[KEY_FIELD] == p.key
                and (root := staged_root(staging, out, half)) is not None
            ):
                entries[name] = _tinted(half, p.tint)
                report.resumed.append(name)
                if root == out:
                    in_place.add(name)
            else:
                todo.append(p)
        for name in report.kept:
            say(f"bake {name}: unchanged in {out}, kept")
        for name in report.resumed:
            say(f"bake {name}: baked by an earlier, unfinished bake, kept")
        if todo:
            here = pool or LocalPool(progress)
            _bake_on_pool(here, scene, todo, opts, staging, entries, report, say, on_object)
        report.baked = [p.obj.name for p in todo]
        fresh = set(report.baked) | set(report.resumed)
        final = _order(entries, chosen, committed, partial)
        if committed is not None and not fresh and final == committed:
            report.manifest = parse_manifest(out, read_manifest_bytes(out))  # nothing to write
            shutil.rmtree(staging, ignore_errors=True)
        else:
            report.manifest = commit(out, staging, final, fresh - in_place)
    report.seconds = time.perf_counter() - start
    where = "in this process" if pool is None else f"on {pool.cpus} Ray CPUs"
    rate = f", {report.rays_per_second / 1e6:.2f} M rays/s" if report.rays else ""
    shared = len({p.key for p in todo}) if todo else 0
    bakes = f" ({shared} distinct bake{'s' * (shared != 1)})" if shared < len(todo) else ""
    say(
        f"bake total: {len(report.baked)} baked {where}{bakes}, {len(report.kept) + len(report.resumed)} kept, "
        f"{report.rays:,} rays, {report.seconds:.1f} s{rate}"
    )
    return report


class LocalPool:
    """The one-process bake, as a pool: each task (``cluster_task.bake_group``) runs here, one
    after another in scene order, with the baker's progress bar. Its objects are staged as
    its task ends, so an interrupted bake resumes from them as one on Ray does."""

    cpus = None
    in_process = True
    """Tasks run here, in scene order (``RayPool``: on workers)."""

    def __init__(self, progress: bool = True) -> None:
        self.progress = progress

    def run(self, calls, on_done) -> None:
        for i, kw in enumerate(calls):
            on_done(i, bake_group(**kw, progress=self.progress))


def _bake_on_pool(pool, scene, todo, opts, staging, entries, report, say, on_object) -> None:
    groups: dict[str, list[_Planned]] = {}
    for p in todo:
        groups.setdefault(p.key, []).append(p)
    order = list(groups.values())  # in this process: scene order
    local = pool.in_process
    if not local:  # longest first: the last tasks to start are the short ones (balance)
        order.sort(key=lambda g: -g[0].cost)
    crash_dir = None if local else os.environ.get(CRASH_ONCE_ENV) or None
    calls = [
        {
            "scene": scene,
            "names": [p.obj.name for p in g],
            "keys": {p.obj.name: p.key for p in g},
            "root": str(staging),
            "uv": opts.uv,
            "st": opts.st,
            "supersample": opts.supersample,
            "vq": opts.vq,
            "encoding": opts.encoding,
            "zstd_level": opts.zstd_level,
            "crash_dir": crash_dir,
        }
        for g in order
    ]
    total = len(todo)
    done = 0
    rows: dict[str, tuple] = {}
    checked: set[str] = set()

    def finished(i: int, result: dict) -> None:
        nonlocal done
        for e in result["entries"]:
            if e["file"] not in checked and not verify_container(staging, e):
                raise BundleError(
                    f"{staging}: the container of '{e['name']}' written by {result['worker']} does not verify"
                )
            entries[e["name"]] = e
            checked.add(e["file"])
        first = True
        for name, (rays, nbytes, secs) in result["rows"].items():
            done += 1
            shared = None if first else order[i][0].obj.name
            rows[name] = (name, rays, nbytes, secs, shared)
            if first:
                report.rays += rays
            say(
                f"bake {name}: {done}/{total} done, {secs:.1f} s"
                + (f" (same bake as {shared})" if shared else "")
                + ("" if local else f" [{result['worker']}]")
            )
            first = False
            if on_object is not None:
                on_object(name)
        report.vq.update(result["vq"])

    pool.run(calls, finished)
    say(summary([rows[p.obj.name] for p in todo]))


def vq_table(report: BakeReport) -> str:
    """The VQ table of ``vq.vq_summary`` for the objects compressed by this bake."""
    disk = {e["name"]: e["file_bytes"] for e in report.manifest["objects"]}
    rows = {
        name: SimpleNamespace(
            raw_bytes=r["raw_bytes"],
            gpu_bytes=r["gpu_bytes"],
            codebooks=SimpleNamespace(
                geometry=range(r["geometry_codewords"]),
                ambient=range(r["ambient_codewords"]),
                train_seconds=r["train_seconds"],
            ),
        )
        for name, r in sorted(report.vq.items(), key=lambda kv: list(disk).index(kv[0]))
    }
    return vq_summary(rows, disk)
