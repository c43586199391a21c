"""The bakes of one bench run: each scene's fields baked once per bake key and shared by the
configurations that use them, one record per baked object for the report.

Development only: ``LIGHTSLAB_BENCH_CACHE=DIR`` keeps bakes between runs (pickles keyed by
scene, object meshes and settings); ``cache_hits`` counts the bakes that came from it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import time
from pathlib import Path
from typing import Any

from lightslab.bake.baker import bake_object, bake_scene
from lightslab.bench import matrix as M
from lightslab.bench.timing import Log
from lightslab.core.mesh import load_object_mesh
from lightslab.image.imageio import atomic_write

__all__ = ["Bakes"]


class Bakes:
    """Bakes of one run, shared by configurations with the same bake key; optional dev cache."""

    def __init__(self, ctx: Any, log: Log, records: list[dict]) -> None:
        self.ctx = ctx
        self.log = log
        self.records = records
        self.memo: dict[tuple, dict] = {}
        env = os.environ.get("LIGHTSLAB_BENCH_CACHE")
        self.cache_dir = Path(env) if env else None
        self.cache_hits = 0

    def _cache_path(self, scene, key: tuple) -> Path | None:
        if self.cache_dir is None:
            return None
        h = hashlib.sha256(repr(key).encode())
        for o in scene.objects:
            h.update(f"{o.name}:{load_object_mesh(o).content_hash}:{o.bake}".encode())
        return self.cache_dir / f"bake-{h.hexdigest()[:20]}.pkl"

    def scene_fields(self, label: str, scene, cfg: M.LFConfig) -> dict:
        """Fields of every object of ``scene`` at ``cfg``'s resolution (baked or remembered)."""
        key = (label, cfg.bake_key)
        if key in self.memo:
            return self.memo[key]

        scaled = scene.copy()
        for o in scaled.objects:
            uv, st = cfg.resolution(o.bake)
            o.bake = dataclasses.replace(o.bake, uv=uv, st=st)
        path = self._cache_path(scaled, key)
        fields = None
        cached = False
        if path is not None and path.exists():
            try:
                with path.open("rb") as fh:
                    fields = pickle.load(fh)
                cached = True
                self.cache_hits += 1
            except Exception:  # a stale dev cache is only a miss
                fields = None
        if fields is None:
            start = time.perf_counter()
            fields = bake_scene(scaled, ctx=self.ctx, supersample=cfg.supersample, progress=False)
            self.log(f"baked {label} {cfg.bake_key} in {time.perf_counter() - start:.1f} s")
            if path is not None:
                atomic_write(path, lambda fh: pickle.dump(fields, fh, protocol=pickle.HIGHEST_PROTOCOL))
        self._record(label, scaled, fields, cached)
        self.memo[key] = fields
        return fields

    def object_fields(self, label: str, obj, *, uv: int, st: int, supersample: int, slabs=None):
        """One object baked alone (the sweep's levels)."""
        mesh = load_object_mesh(obj)
        f = bake_object(self.ctx, obj, mesh, uv=uv, st=st, supersample=supersample, slabs=slabs)
        self.records.append(self._row(label, obj, f, mesh.triangle_count, None, False))
        return f, mesh.triangle_count

    def _row(self, label, obj, f, triangles, shared, cached) -> dict:
        return {
            "scene": label,
            "object": obj.name,
            "triangles": int(triangles),
            "uv": int(f.uv),
            "st": int(f.st),
            "supersample": int(f.supersample),
            "slabs": len(f.slabs),
            "rays": int(f.ray_count),
            "raw_bytes": int(f.raw_bytes),
            "seconds": float(f.bake_seconds),
            "shared_with": shared,
            "cached": cached,
        }

    def _record(self, label, scene, fields, cached) -> None:
        first: dict[int, str] = {}
        for o in scene.objects:
            f = fields[o.name]
            key = id(next(iter(f.slabs.values())).ambient) if f.slabs else id(f)
            shared = first.get(key)
            first.setdefault(key, o.name)
            self.records.append(self._row(label, o, f, load_object_mesh(o).triangle_count, shared, cached))

    def forget(self, label: str, cfg: M.LFConfig) -> None:
        self.memo.pop((label, cfg.bake_key), None)
