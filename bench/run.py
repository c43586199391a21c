"""``lightslab bench``: speed against error for the light-field renderer and the raster baseline.

One run measures, in one process and on one GL device (``bench/matrix.py`` lists what):

1. the demo scene and the asset scene, several poses each: the exact image once per pose
   (ray traced, ``render/truth.py``; its time is recorded for scale), then every light-field
   and raster configuration: PSNR / SSIM / mean FLIP against the exact image, GPU bytes, bake
   time, and the median GPU-synchronous frame time over ``frames`` frames after ``warmup``;
2. the hardware limit (``bench/fetch_limit.py``): every light-field frame's fetches counted
   per pixel and replayed by a fetch-only shader, timed interleaved with the renderer (frame
   i of the renderer, then frame i of the replay), so the ratio holds even when the shared
   CPU's load changes during the run;
3. the geometry sweep: the demo's bunny subdivided from 16 k to over 2 M triangles, each level
   baked anew as the scene bakes the bunny; light field and raster timed at every level, in
   the demo's poses.

Timing: ``ctx.finish()`` before and after every frame, wall clock between them (llvmpipe's
timer queries are unreliable); median and minimum are reported; GL_RENDERER and
LP_NUM_THREADS go with every figure (``environment``). The report (``bench/report.py``) is
written to ``out``: ``results.json``, ``report.md``, plots, ``README_SNIPPET.md``.

``quick`` (CI): 160x120, 3 frames, bakes at 4 x 16 samples, a two-level sweep; it checks that
the harness runs and that its output parses, not the figures.

Development only: ``LIGHTSLAB_BENCH_CACHE=DIR`` keeps bakes between runs (pickles keyed by
scene, object meshes and settings); a report made with it says so, and its bake times are
those of the run that baked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.metadata
import math
import os
import pickle
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.baker import DEFAULT_SUPERSAMPLE, bake_object, bake_scene
from lightslab.bake.bundle import write_bundle
from lightslab.bake.vq import DEFAULT_CODEWORDS, compress_fields
from lightslab.bench import matrix as M
from lightslab.bench.fetch_limit import FetchCounter, FetchLimit, LoadProbe
from lightslab.bench.report import write_report
from lightslab.bench.subdivide import sweep_levels
from lightslab.core.demo import load_demo_scene
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene_load import find_assets_dir
from lightslab.gl.context import bind_default_framebuffer, gl_description, headless_context
from lightslab.image.imageio import atomic_write
from lightslab.image.metrics import compare
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.render.truth import TruthRenderer

__all__ = ["environment", "main", "run_benchmark", "time_frames"]

_PACKAGES = (
    "lightslab",
    "numpy",
    "moderngl",
    "glcontext",
    "trimesh",
    "embreex",
    "flip-evaluator",
    "scikit-image",
    "scipy",
    "faiss-cpu",
    "matplotlib",
)


# --------------------------------------------------------------------------- small helpers


class _Log:
    def __init__(self) -> None:
        self.start = time.perf_counter()

    def __call__(self, text: str) -> None:
        print(f"[bench {time.perf_counter() - self.start:7.1f} s] {text}", file=sys.stderr, flush=True)


def time_frames(ctx: Any, draws: list[Callable[[], None]], frames: int, warmup: int) -> list[list[float]]:
    """Seconds per frame of each draw, GPU-synchronously (``ctx.finish()`` before and after).

    The draws are interleaved (frame i of each, then frame i + 1), so a load change on the
    shared machine hits all of them alike and their ratios stay meaningful.
    """
    for _ in range(warmup):
        for draw in draws:
            draw()
            ctx.finish()
    out: list[list[float]] = [[] for _ in draws]
    for _ in range(frames):
        for k, draw in enumerate(draws):
            ctx.finish()
            start = time.perf_counter()
            draw()
            ctx.finish()
            out[k].append(time.perf_counter() - start)
    return out


def _stats(seconds: list[float]) -> dict[str, float | int]:
    ms = [s * 1000.0 for s in seconds]
    srt = sorted(ms)
    return {
        "median_ms": statistics.median(ms),
        "min_ms": srt[0],
        "p90_ms": srt[min(len(srt) - 1, int(math.ceil(0.9 * len(srt))) - 1)],
        "mean_ms": statistics.fmean(ms),
        "frames": len(ms),
    }


def _load(seconds: list[float], probe: list[float]) -> dict[str, float]:
    """Cost relative to the load probe timed in the same frames (see ``LoadProbe``)."""
    ratios = [a / b for a, b in zip(seconds, probe, strict=True) if b > 0]
    return {"probe_ratio": statistics.median(ratios), "probe_ms": statistics.median(probe) * 1000.0}


def _metrics(ref: np.ndarray, img: np.ndarray) -> dict[str, float | None]:

    m = compare(ref, img)
    return {k: (None if not math.isfinite(v) else float(v)) for k, v in m.items()}


def offscreen_target(ctx: Any, width: int, height: int):
    color = ctx.texture((width, height), 4, dtype="f4")
    depth = ctx.depth_texture((width, height))
    return ctx.framebuffer([color], depth), (color, depth)


def release_target(ctx: Any, target) -> None:

    fbo, attachments = target
    bind_default_framebuffer(ctx)
    fbo.release()
    for a in attachments:
        a.release()


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        r = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def environment(ctx: Any) -> dict[str, Any]:
    """What every figure depends on: the GL device, the CPU, threads, load, package versions."""

    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    dirty = _git("status", "--porcelain")
    return {
        **gl_description(ctx),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty_files": None if dirty is None else len([x for x in dirty.splitlines() if x.strip()]),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "host": platform.node(),
    }


# --------------------------------------------------------------------------- bakes


class _Bakes:
    """Bakes of one run, shared by configurations with the same bake key; optional dev cache."""

    def __init__(self, ctx: Any, log: _Log, records: list[dict]) -> None:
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


# --------------------------------------------------------------------------- measuring


class _Runner:
    def __init__(self, ctx: Any, st: M.Settings, log: _Log) -> None:
        self.ctx = ctx
        self.s = st
        self.log = log
        self.limit = FetchLimit(ctx)
        self.probe = LoadProbe(ctx, st.width, st.height)
        self.probe_samples: list[float] = []
        self.bake_records: list[dict] = []
        self.bakes = _Bakes(ctx, log, self.bake_records)
        self.target = offscreen_target(ctx, st.width, st.height)
        self._vq_memo: dict[tuple, tuple] = {}

    def release(self) -> None:
        self.limit.release()
        self.probe.release()
        release_target(self.ctx, self.target)

    def timed(self, draws: list[Callable[[], None]]) -> tuple[list[list[float]], list[float]]:
        """``time_frames`` of ``draws`` with the load probe as the last draw of every frame."""
        times = time_frames(self.ctx, [*draws, self.probe.draw], self.s.frames, self.s.warmup)
        self.probe_samples.extend(times[-1])
        return times[:-1], times[-1]

    # -- exact images
    def references(self, poses: list[M.Pose]) -> dict[str, dict]:

        truth = TruthRenderer()
        out = {}
        for p in poses:
            start = time.perf_counter()
            img = truth.render(p.scene, self.s.width, self.s.height)
            out[p.name] = {"image": img, "seconds": time.perf_counter() - start}
        return out

    # -- light field
    def lf_measure(
        self, lf, pose: M.Pose, ref: np.ndarray, counter: FetchCounter, raster: dict | None = None
    ) -> dict:
        """Errors, fetch counts and frame times of one light-field pose; ``raster`` (name ->
        RasterRenderer) are timed in the same interleaved frames (the geometry sweep)."""
        w, h = self.s.width, self.s.height
        img = lf.render(pose.scene, w, h)
        row: dict[str, Any] = {"pose": pose.name, **_metrics(ref, img)}
        fbo = self.target[0]

        def frame() -> None:
            lf.render_to(pose.scene, fbo, w, h)

        counts = counter.count(lf, pose.scene)
        row["fetches"] = counts.summary()
        tile = max(f.st for f in lf.fields.values())
        atlas = lf.atlas
        self.limit.bind(
            counts,
            atlas.ambient,
            atlas.geometry,
            tile=tile,
            index=getattr(atlas, "index", None),
            union=getattr(atlas, "union", None),
        )
        draws = [frame, self.limit.draw]
        names = list(raster or {})
        for name in names:
            draws.append(lambda r=raster[name]: r.render_to(pose.scene, fbo, w, h))
        try:
            times, probe = self.timed(draws)
        finally:
            self.limit.unbind()
        row["time"] = _stats(times[0])
        row["load"] = _load(times[0], probe)
        row["limit_time"] = _stats(times[1])
        ratios = [a / b for a, b in zip(times[0], times[1], strict=True) if b > 0]
        row["limit_multiple"] = statistics.median(ratios) if ratios else None
        # each interleaved draw's times, the probe's, and this frame over that draw's, frame by
        # frame (the sweep's first level)
        row["interleaved"] = {
            name: (
                times[2 + i],
                probe,
                statistics.median(a / b for a, b in zip(times[0], times[2 + i], strict=True) if b > 0),
            )
            for i, name in enumerate(names)
        }
        row["renderer_stats"] = {k: v for k, v in lf.last_stats.items() if isinstance(v, int | float)}
        return row

    def lf_config(self, label: str, scene, poses, refs, cfg: M.LFConfig, images: dict | None = None) -> dict:

        fields = self.bakes.scene_fields(label, scene, cfg)
        bake_seconds = float(sum(f.bake_seconds for f in fields.values()))
        vq_info: dict[str, Any] | None = None
        if cfg.vq:
            fields, vq_info = self._vq(fields, cfg.vq)
            if fields is None:
                return {"config": cfg.name, "renderer": "lightfield", "unavailable": vq_info.get("error")}
        result: dict[str, Any] = {
            "config": cfg.name,
            "renderer": "lightfield",
            "axis": cfg.axis,
            "describe": cfg.describe(),
            "options": cfg.options(),
            "vq": cfg.vq,
            "resolution": {o.name: list(cfg.resolution(o.bake)) for o in scene.objects},
            "supersample": cfg.supersample,
            "bake_seconds": bake_seconds,
            "raw_bytes": int(_unique_bytes(fields, "raw_bytes")),
        }
        lf = LightFieldRenderer(self.ctx, fields, poses[0].scene, options=LightFieldOptions(**cfg.options()))
        if vq_info:
            result["vq_info"] = {**vq_info, "decoded_on_gpu": type(lf.atlas).__name__ == "VQAtlas"}
        counter = FetchCounter(self.ctx, self.s.width, self.s.height)
        if cfg.poses:
            poses = poses[: cfg.poses]
        try:
            result["gpu_bytes"] = int(lf.atlas.gpu_bytes)
            result["atlas"] = {"type": type(lf.atlas).__name__, "size": list(getattr(lf.atlas, "size", ()))}
            rows = []
            for p in poses:
                row = self.lf_measure(lf, p, refs[p.name]["image"], counter)
                row.pop("interleaved", None)
                rows.append(row)
                self.log(
                    f"{label} lf {cfg.name} {p.name}: {row['time']['median_ms']:.1f} ms "
                    f"(limit x{row.get('limit_multiple') or float('nan'):.2f}) FLIP {row['flip']:.4f}"
                )
                if images is not None and p.name == poses[0].name:
                    images[f"{label}_lightfield_{cfg.name}"] = lf.render(p.scene, self.s.width, self.s.height)
            result["poses"] = rows
        finally:
            lf.release()  # releases the counting programs' vertex arrays too
            counter.release()
        return result

    def _vq(self, fields: dict, codewords: int):
        """Fields vector-quantised at ``codewords`` (remembered per bake for the run).

        Objects that share their baked arrays (``bake_scene`` bakes identical parts once) are
        compressed once by ``compress_fields`` and share its codebooks; their training time
        and GPU bytes are counted once.
        """
        key = (id(fields), codewords)
        if key in self._vq_memo:
            return self._vq_memo[key]

        start, cpu = time.perf_counter(), time.process_time()
        try:
            out = compress_fields(fields, codewords=codewords)
        except Exception as e:  # a failed compression (faiss missing, say) is recorded; the run goes on
            return None, {"error": f"compress_fields failed: {type(e).__name__}: {e}"}
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        unique = {id(c.codebooks): c for c in out.values()}
        info = {
            "codewords": codewords,
            "train_seconds": seconds,
            "train_cpu_seconds": cpu,
            "vq_gpu_bytes": int(sum(int(getattr(f, "gpu_bytes", 0)) for f in unique.values())),
        }
        self.log(f"VQ {codewords} codewords: {seconds:.1f} s for {len(unique)} unique objects")
        self._vq_memo[key] = (out, info)
        return out, info

    def trained_vq(self, fields: dict) -> tuple[dict, float, float] | None:
        """``fields`` compressed at the default codewords earlier in this run (objects, training
        wall and CPU seconds), or None."""

        out, info = self._vq_memo.get((id(fields), DEFAULT_CODEWORDS), (None, None))
        if out is None:
            return None
        return out, info["train_seconds"], info["train_cpu_seconds"]

    # -- raster
    def raster_config(self, label: str, poses, refs, cfg: M.RasterConfig, images: dict | None = None) -> dict:

        w, h = self.s.width, self.s.height
        r = RasterRenderer(self.ctx, shadow_size=cfg.shadow_size, pcf=cfg.pcf, shadows=cfg.shadows)
        result: dict[str, Any] = {
            "config": cfg.name,
            "renderer": "raster",
            "axis": "shadow_size" if cfg.shadows else "shadows",
            "describe": cfg.describe(),
            "shadow_size": cfg.shadow_size if cfg.shadows else 0,
            "pcf": cfg.pcf,
            "bake_seconds": 0.0,
        }
        try:
            rows = []
            for p in poses:
                img = r.render(p.scene, w, h)
                row: dict[str, Any] = {"pose": p.name, **_metrics(refs[p.name]["image"], img)}
                times, probe = self._time_raster(r, p.scene)
                row["time"] = _stats(times)
                row["load"] = _load(times, probe)
                stats = r.raster_stats()
                row["triangles"] = int(stats.triangles)
                row["shadow_triangles"] = int(stats.shadow_triangles)
                row["draw_calls"] = int(stats.draw_calls)
                result["gpu_bytes"] = int(stats.mesh_bytes + r.shadow_map_bytes)
                result["mesh_bytes"] = int(stats.mesh_bytes)
                result["shadow_map_bytes"] = int(r.shadow_map_bytes)
                rows.append(row)
                self.log(
                    f"{label} raster {cfg.name} {p.name}: {row['time']['median_ms']:.1f} ms FLIP {row['flip']:.4f}"
                )
                if images is not None and p.name == poses[0].name:
                    images[f"{label}_raster_{cfg.name}"] = img
            result["poses"] = rows
        finally:
            r.release()
        return result

    def _time_raster(self, r, scene) -> tuple[list[float], list[float]]:
        fbo = self.target[0]
        w, h = self.s.width, self.s.height
        times, probe = self.timed([lambda: r.render_to(scene, fbo, w, h)])
        return times[0], probe

    # -- one scene
    def scene_matrix(self, label: str, scene, poses, lf_cfgs, raster_cfgs, images: dict) -> dict:
        refs = self.references(poses)
        for p in poses:
            self.log(f"{label} truth {p.name}: {refs[p.name]['seconds']:.2f} s")
            if p.name == poses[0].name:
                images[f"{label}_truth"] = refs[p.name]["image"]
        out: dict[str, Any] = {
            "poses": [
                {"name": p.name, "note": p.note, "truth_seconds": refs[p.name]["seconds"]} for p in poses
            ],
            "objects": len(scene.objects),
            "lights": len(scene.lights),
            "triangles": _triangles(scene),
            "configs": [],
        }
        # Group by bake so each bake is made once and dropped after its last use.
        last_use = {cfg.bake_key: i for i, cfg in enumerate(lf_cfgs)}
        for i, cfg in enumerate(lf_cfgs):
            try:
                out["configs"].append(
                    self.lf_config(label, scene, poses, refs, cfg, images if cfg.name == "default" else None)
                )
            except Exception as e:  # one broken configuration must not lose the run
                self.log(f"{label} lf {cfg.name} FAILED: {type(e).__name__}: {e}")
                out["configs"].append(
                    {"config": cfg.name, "renderer": "lightfield", "error": f"{type(e).__name__}: {e}"}
                )
            keep = {c.bake_key for c in lf_cfgs if c.name == "default"}  # the sweep reuses it
            if last_use[cfg.bake_key] == i and cfg.bake_key not in keep:
                self.bakes.forget(label, cfg)
        for cfg in raster_cfgs:
            try:
                out["configs"].append(
                    self.raster_config(
                        label, poses, refs, cfg, images if cfg.shadow_size == 1024 and cfg.shadows else None
                    )
                )
            except Exception as e:
                self.log(f"{label} raster {cfg.name} FAILED: {type(e).__name__}: {e}")
                out["configs"].append(
                    {"config": cfg.name, "renderer": "raster", "error": f"{type(e).__name__}: {e}"}
                )
        return out

    # -- geometry sweep
    def sweep(self, demo, default_fields: dict, tmp: Path) -> dict:
        """Every level of the sweep object in the demo's bench poses: light field, its fetch
        limit and the raster sizes timed in the same interleaved frames, pose by pose, then
        combined as the scene matrix combines poses (``_combine``).

        The first level's light field stays and is timed in the same interleaved frames as
        every later level's (``first_level``: this level's frame over the first level's, frame
        by frame): "within 10 % of the first level" is then a ratio within one loop, immune to
        the machine's load drifting between levels minutes apart, as the raster / light-field
        ratio is.
        """

        sw = self.s.sweep
        base_obj = demo.object(sw.object)
        bake = (sw.uv or base_obj.bake.uv, sw.st or base_obj.bake.st, sw.supersample or DEFAULT_SUPERSAMPLE)
        levels = sweep_levels(Path(base_obj.mesh), sw.min_triangles, tmp)
        rows: list[dict] = []
        first: _FirstLevel | None = None
        try:
            for lv in levels:
                row, kept = self._sweep_level(lv, lv is levels[-1], demo, default_fields, bake, first)
                rows.append(row)
                first = first or kept
                lv.path.unlink(missing_ok=True)
        finally:
            if first is not None:
                first.renderer.release()
        return {
            "object": sw.object,
            "bake": {"uv": bake[0], "st": bake[1], "supersample": bake[2], "slabs": list(sw.slabs)},
            "poses": [pp["pose"] for pp in rows[0]["poses"]] if rows else [],
            "levels": rows,
        }

    def _sweep_level(
        self, lv, last: bool, demo, default_fields: dict, bake: tuple, first: _FirstLevel | None
    ) -> tuple[dict, _FirstLevel | None]:
        """One level of ``sweep``: its row, and for the first level (``first`` None) its light
        field kept for the later levels (released by ``sweep``)."""

        sw = self.s.sweep
        uv, st, ss = bake
        w, h = self.s.width, self.s.height
        poses = M.demo_poses(M.with_mesh(demo, sw.object, lv.path), self.s.poses)
        found = self.references(poses)
        refs = {name: r["image"] for name, r in found.items()}
        row: dict[str, Any] = {
            "triangles_object": lv.triangles,
            "truth_seconds": statistics.fmean(r["seconds"] for r in found.values()),
            "level": lv.path.stem,
            "triangles_scene": _triangles(poses[0].scene),
        }
        obj_fields, _ = self.bakes.object_fields(
            "sweep", poses[0].scene.object(sw.object), uv=uv, st=st, supersample=ss, slabs=sw.slabs
        )
        row["bake_seconds"] = float(obj_fields.bake_seconds)
        fields = dict(default_fields)
        fields[sw.object] = obj_fields
        sizes = list(sw.raster) + (list(sw.raster_top) if last else [])
        rasters = {str(size): RasterRenderer(self.ctx, shadow_size=size) for size in sizes}
        lf = LightFieldRenderer(self.ctx, fields, poses[0].scene, options=LightFieldOptions())
        counter = FetchCounter(self.ctx, w, h)
        per_pose = []
        keep = first is None
        try:
            for p in poses:
                rrows: dict[str, dict] = {}
                for name, r in rasters.items():
                    img = r.render(p.scene, w, h)
                    stats = r.raster_stats()
                    rrows[name] = {
                        "pose": p.name,
                        **_metrics(refs[p.name], img),
                        "triangles": int(stats.triangles),
                        "shadow_triangles": int(stats.shadow_triangles),
                        "gpu_bytes": int(stats.mesh_bytes + r.shadow_map_bytes),
                    }
                # Light field, its fetch limit, the raster sizes and the first level's light
                # field in the same frames.
                timed = dict(rasters)
                if first is not None:
                    timed[_FIRST_LEVEL] = first.at(p.name)
                lfrow = self.lf_measure(lf, p, refs[p.name], counter, raster=timed)
                for name, (times, probe, over) in lfrow.pop("interleaved").items():
                    if name == _FIRST_LEVEL:
                        lfrow["first_level"] = {"time": _stats(times), "ratio": over}
                        continue
                    rrows[name]["time"] = _stats(times)
                    rrows[name]["load"] = _load(times, probe)
                per_pose.append({"pose": p.name, "lightfield": lfrow, "raster": rrows})
                self.log(
                    f"sweep {lv.triangles:,} tris, {p.name}: lf {lfrow['time']['median_ms']:.1f} ms "
                    f"FLIP {lfrow['flip']:.4f}"
                    + (
                        f" (x{lfrow['first_level']['ratio']:.3f} the first level's)"
                        if "first_level" in lfrow
                        else ""
                    )
                    + "; "
                    + ", ".join(
                        f"raster {k} {v['time']['median_ms']:.1f} ms FLIP {v['flip']:.4f}"
                        for k, v in rrows.items()
                    )
                )
            row["lightfield"] = {
                **_combine([pp["lightfield"] for pp in per_pose]),
                "gpu_bytes": int(lf.atlas.gpu_bytes),
            }
            if first is not None:
                row["lightfield"]["first_level_ratio"] = statistics.median(
                    pp["lightfield"]["first_level"]["ratio"] for pp in per_pose
                )
            row["raster"] = {
                name: {
                    **_combine([pp["raster"][name] for pp in per_pose]),
                    **{
                        k: per_pose[0]["raster"][name][k]
                        for k in ("triangles", "shadow_triangles", "gpu_bytes")
                    },
                }
                for name in rasters
            }
            row["poses"] = per_pose
        finally:
            counter.detach(lf)  # (the counting programs' vertex arrays; the kept renderer goes on)
            counter.release()
            if not keep:
                lf.release()
            for r in rasters.values():
                r.release()
        self.log(
            f"sweep {lv.triangles:,} tris, {len(poses)} poses: lf {row['lightfield']['time']['median_ms']:.1f} ms "
            f"FLIP {row['lightfield']['flip']:.4f}, bake {row['bake_seconds']:.1f} s; "
            + ", ".join(
                f"raster {k} {v['time']['median_ms']:.1f} ms FLIP {v['flip']:.4f}"
                for k, v in row["raster"].items()
            )
        )
        return row, (_FirstLevel(lf, {p.name: p.scene for p in poses}) if keep else None)


_FIRST_LEVEL = "lightfield_first_level"


@dataclasses.dataclass
class _Pinned:
    """A renderer drawn at a fixed scene, whatever scene it is handed (``lf_measure`` hands
    its interleaved draws the level's)."""

    renderer: Any
    scene: Any

    def render_to(self, scene, fbo, width: int, height: int) -> None:
        self.renderer.render_to(self.scene, fbo, width, height)


@dataclasses.dataclass
class _FirstLevel:
    """The sweep's first level's light field and its poses' scenes."""

    renderer: Any
    scenes: dict[str, Any]

    def at(self, pose: str) -> _Pinned:
        return _Pinned(self.renderer, self.scenes[pose])


def _combine(rows: list[dict]) -> dict[str, Any]:
    """One measurement of several poses, as ``report.aggregate`` combines a configuration's:
    time the median of the poses' medians, errors their mean, and each pose's FLIP."""
    out: dict[str, Any] = {
        "time": {
            "median_ms": statistics.median(r["time"]["median_ms"] for r in rows),
            "min_ms": min(r["time"]["min_ms"] for r in rows),
            "frames": sum(r["time"]["frames"] for r in rows),
        },
        "load": {
            "probe_ratio": statistics.median(r["load"]["probe_ratio"] for r in rows),
            "probe_ms": statistics.median(r["load"]["probe_ms"] for r in rows),
        },
        "per_pose_flip": {r["pose"]: r.get("flip") for r in rows},
        "per_pose_ms": {r["pose"]: r["time"]["median_ms"] for r in rows},
    }
    for k in ("psnr", "ssim", "flip"):
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = statistics.fmean(vals) if vals else None
    if all(r.get("limit_multiple") for r in rows):
        out["limit_multiple"] = statistics.median(r["limit_multiple"] for r in rows)
        out["limit_time"] = {"median_ms": statistics.median(r["limit_time"]["median_ms"] for r in rows)}
    return out


def _triangles(scene) -> int:

    return int(sum(load_object_mesh(o).triangle_count for o in scene.objects))


def _unique_bytes(fields: dict, attr: str) -> int:
    seen: dict[int, int] = {}
    for f in fields.values():
        key = id(next(iter(f.slabs.values()))) if f.slabs else id(f)
        seen[key] = int(getattr(f, attr))
    return sum(seen.values())


def _optional_benches(out: Path, log: _Log, bundle: Path | None, vq: tuple | None = None) -> dict[str, Any]:
    """The other benches of ``bench/`` (interactive fps, VQ, the frame's work against its
    fetch-only replay): full mode only.

    They get this run's default bake of the demo as ``--bundle``, so they do not bake it again,
    and the VQ bench gets ``vq`` (the matrix's compression of that bake at the default
    codewords, with its training seconds), so it does not train it again.
    """
    found: dict[str, Any] = {}
    extra = ["--bundle", str(bundle)] if bundle is not None else []
    for name, argv, kwargs in (
        ("viewer_fps", ["--out", str(out), *extra], {}),
        ("vq_bench", ["--out", str(out), *extra], {} if vq is None else {"compressed": vq}),
        ("work_split", ["--out", str(out), *extra], {}),
    ):
        mod = importlib.import_module(f"lightslab.bench.{name}")
        start = time.perf_counter()
        status, error = 0, None
        try:
            status = mod.main(argv, **kwargs) or 0
        except SystemExit as e:  # sys.exit(message) exits with status 1, the message to stderr
            status, error = (e.code or 0, None) if isinstance(e.code, int | None) else (1, str(e.code))
        except Exception as e:  # a failing bench must not lose the matrix's report
            status, error = 1, f"{type(e).__name__}: {e}"
        # one shape: exit status (0: finished), the message it failed with (or None), seconds
        found[name] = {"exit_status": int(status), "error": error, "seconds": time.perf_counter() - start}
        log(f"{name}: {found[name]}")
    return found


# --------------------------------------------------------------------------- entry points


def run_benchmark(quick: bool, out: Path | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Measure everything; returns (results, images to save). In full mode the other benches
    of ``bench/`` run too (``out``: where they write)."""

    log = _Log()
    st = M.settings(quick)
    ctx = headless_context()
    results: dict[str, Any] = {
        "quick": quick,
        "settings": {
            "width": st.width,
            "height": st.height,
            "frames": st.frames,
            "warmup": st.warmup,
            "poses": st.poses,
            "sweep": dataclasses.asdict(st.sweep),
        },
        "environment": environment(ctx),
    }
    log(
        f"GL: {results['environment']['GL_RENDERER']}, LP_NUM_THREADS={results['environment']['LP_NUM_THREADS']}"
    )
    runner = _Runner(ctx, st, log)
    images: dict[str, np.ndarray] = {}
    stage_seconds: dict[str, float] = {}
    try:
        demo = load_demo_scene()
        t0 = time.perf_counter()
        lf_cfgs = M.lf_configs(quick)
        only = os.environ.get("LIGHTSLAB_BENCH_ONLY")  # development: "default,sweep" etc.
        if only:
            names = set(only.split(","))
            lf_cfgs = [c for c in lf_cfgs if c.name in names or c.name == "default"]
            results["only"] = sorted(names)
        results["demo"] = runner.scene_matrix(
            "demo",
            demo,
            M.demo_poses(demo, st.poses),
            lf_cfgs,
            [c for c in M.raster_configs(quick) if not only or c.name in names],
            images,
        )
        stage_seconds["demo"] = time.perf_counter() - t0
        default = next(c for c in M.lf_configs(quick) if c.name == "default")
        default_fields = runner.bakes.scene_fields("demo", demo, default)
        t0 = time.perf_counter()
        if not only or "sweep" in names:
            with tempfile.TemporaryDirectory(prefix="lightslab-sweep-") as tmp:
                results["sweep"] = runner.sweep(demo, default_fields, Path(tmp))
            stage_seconds["sweep"] = time.perf_counter() - t0
        runner.bakes.memo.clear()
        if st.asset_scene and (not only or "assets" in names):
            t0 = time.perf_counter()
            assets = M.asset_scene(find_assets_dir())
            sizes = (256,) if quick else (256, 1024, 4096)
            raster = [c for c in M.raster_configs(quick) if c.shadow_size in sizes and c.shadows]
            results["assets"] = runner.scene_matrix(
                "assets", assets, M.asset_poses(assets, st.poses), M.asset_lf_configs(quick), raster, images
            )
            stage_seconds["assets"] = time.perf_counter() - t0
            runner.bakes.memo.clear()
        if not quick and out is not None and not only:
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory(prefix="lightslab-bench-") as tmp:
                bundle = Path(tmp) / "demo.lsb"
                write_bundle(bundle, default_fields)
                results["other_benches"] = _optional_benches(
                    out, log, bundle, runner.trained_vq(default_fields)
                )
            stage_seconds["other_benches"] = time.perf_counter() - t0
        del default_fields
        results["bakes"] = runner.bake_records
        results["bake_cache_hits"] = runner.bakes.cache_hits
    finally:
        runner.release()
    results["stage_seconds"] = stage_seconds
    if runner.probe_samples:
        results["load_probe"] = {
            **_stats(runner.probe_samples),
            "fetches_per_pixel": list(LoadProbe.COUNTS),
            "reference_ms": statistics.median(runner.probe_samples) * 1000.0,
            "what": "fixed fetch-only frame timed after every measured frame; load-corrected ms = "
            "median(frame / probe) x reference_ms, the median of all probe frames (the run's "
            "typical load)",
        }
    results["environment"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results["run_seconds"] = time.perf_counter() - log.start
    return results, images


FULL_RESULTS = Path("bench/results")
"""Where a full run writes its report when no ``--out`` is given (the committed results)."""


def report_folder(quick: bool, out: str | os.PathLike[str] | None) -> Path:
    """``out`` when given; else ``bench/results`` for a full run, a new temp folder for quick."""
    if out is not None:
        return Path(out)
    if quick:
        return Path(tempfile.mkdtemp(prefix="lightslab-bench-quick-"))
    return FULL_RESULTS


def main(quick: bool = False, out: str | os.PathLike[str] | None = None) -> int:
    """``lightslab bench [--quick] [--out DIR]``: run the matrix and write the report to ``out``.

    Without ``out`` a full run replaces ``bench/results``; a quick run (CI's smoke check)
    writes to a new temporary folder, so it never overwrites the committed full report.
    """

    out_dir = report_folder(quick, out)
    out_dir.mkdir(parents=True, exist_ok=True)
    results, images = run_benchmark(quick, out_dir)
    paths = write_report(results, images, out_dir)
    for p in paths.values():
        print(f"wrote {p}", file=sys.stderr)
    return 0
