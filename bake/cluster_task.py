"""One bake task: the objects of one group, baked in the calling process (a Ray worker).

A group is the objects that share one bake (same mesh, material and settings: ``bake_scene``
bakes them once). The task runs the one-process baker (``bake_scene``, then ``compress_fields``
with VQ) on its group, writes each object's container and done record into the staging folder
(``bake.cluster_store``) and returns the manifest entries with a few figures for the driver's
progress lines. The bytes are those of a one-process bake: the same functions on the same
inputs, on this process's own headless GL context.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle_format import OBJECTS_DIR
from lightslab.bake.cluster_store import write_objects
from lightslab.bake.vq import compress_fields
from lightslab.bake.vq_train import VQSettings
from lightslab.core.scene import Scene

CRASH_ONCE_ENV = "LIGHTSLAB_BAKE_CRASH_ONCE"
"""Test hook: a folder. The first attempt of each task then leaves a partial container and
ends its process abruptly (as a killed worker does); a marker file there records that it did."""


def vq_row(f) -> dict:
    """What the VQ table (``vq.vq_summary``) shows of one compressed object."""
    return {
        "raw_bytes": f.raw_bytes,
        "gpu_bytes": f.gpu_bytes,
        "geometry_codewords": len(f.codebooks.geometry),
        "ambient_codewords": len(f.codebooks.ambient),
        "train_seconds": f.codebooks.train_seconds,
    }


def _crash_once(crash_dir: str, root: Path, name: str) -> None:
    marker = Path(crash_dir) / name
    if marker.exists():
        return
    marker.touch()
    with open(root / OBJECTS_DIR / f".tmp-crash-{name}.lsf", "wb") as f:
        f.write(b"LSLABOBJ half a container")
    os._exit(3)


def bake_group(
    scene: Scene,
    names: Sequence[str],
    keys: Mapping[str, str],
    *,
    root: str,
    uv: int | None,
    st: int | None,
    supersample: int | None,
    vq: VQSettings | None,
    encoding: str,
    zstd_level: int,
    crash_dir: str | None = None,
    progress: bool = False,
) -> dict:
    """Bake ``names`` (one group) of ``scene`` and write them into the staging folder ``root``;
    ``progress``: the baker's bar (and VQ's lines) on stderr, as the one-process bake shows them.

    Returns {"entries", "rows", "vq", "worker", "seconds"}."""
    start = time.perf_counter()
    fields = bake_scene(
        scene, objects=names, uv=uv, st=st, supersample=supersample, progress=progress, summary_table=False
    )
    vq_rows = {}
    if vq is not None:
        fields = compress_fields(fields, settings=vq, progress=sys.stderr if progress else None)
        vq_rows = {n: vq_row(fields[n]) for n in names}
    path = Path(root)
    if crash_dir:
        _crash_once(crash_dir, path, names[0])
    entries = write_objects(path, [fields[n] for n in names], keys, encoding, zstd_level)
    rows = {n: (fields[n].ray_count, fields[n].raw_bytes, float(fields[n].bake_seconds)) for n in names}
    return {
        "entries": entries,
        "rows": rows,
        "vq": vq_rows,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "seconds": time.perf_counter() - start,
    }
