"""The measuring of one bench run: exact images, every light-field and raster configuration
of a scene, and the geometry sweep, each timed GPU-synchronously with the load probe
(``bench/timing.py``) and, for the light field, against its fetch limit
(``bench/fetch_limit.py``). The fetch counter needs GL 4.3; on an older GL (macOS's 4.1) the
light field is still timed, without fetch counts and fetch limit, and each row says why
(``fetches_unavailable``).
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.baker import DEFAULT_SUPERSAMPLE
from lightslab.bake.vq import compress_fields
from lightslab.bake.vq_codec import DEFAULT_CODEWORDS
from lightslab.bench import matrix as M
from lightslab.bench.bakes import Bakes
from lightslab.bench.fetch_limit import FetchCounter, FetchCountUnavailable, FetchLimit, LoadProbe
from lightslab.bench.subdivide import sweep_levels
from lightslab.bench.timing import (
    Log,
    frame_stats,
    image_metrics,
    offscreen_target,
    probe_load,
    release_target,
    time_frames,
)
from lightslab.core.mesh import load_object_mesh
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.render.truth import TruthRenderer

__all__ = ["Runner"]


class Runner:
    """One run's measurements on one context at one ``Settings``; ``release`` frees its GL objects."""

    def __init__(self, ctx: Any, st: M.Settings, log: Log) -> None:
        self.ctx = ctx
        self.s = st
        self.log = log
        self.limit = FetchLimit(ctx)
        self.probe = LoadProbe(ctx, st.width, st.height)
        self.probe_samples: list[float] = []
        self.bake_records: list[dict] = []
        self.bakes = Bakes(ctx, log, self.bake_records)
        self.target = offscreen_target(ctx, st.width, st.height)
        self._vq_memo: dict[tuple, tuple] = {}
        self.fetch_unavailable: str | None = None
        """Why this device counts no fetches (GL < 4.3), once a counter was refused."""

    def counter(self, width: int, height: int) -> FetchCounter | None:
        """A fetch counter, or None on a device that cannot count (GL < 4.3): the light field
        is then timed without fetch counts and fetch limit (logged once)."""
        try:
            return FetchCounter(self.ctx, width, height)
        except FetchCountUnavailable as e:
            if self.fetch_unavailable is None:
                self.log(f"{e}; light-field frames are timed without them")
            self.fetch_unavailable = str(e)
            return None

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
        self, lf, pose: M.Pose, ref: np.ndarray, counter: FetchCounter | None, raster: dict | None = None
    ) -> dict:
        """Errors, fetch counts and frame times of one light-field pose; ``raster`` (name ->
        RasterRenderer) are timed in the same interleaved frames (the geometry sweep). Without
        ``counter`` (GL < 4.3) no fetch counts and no fetch limit: ``fetches_unavailable``."""
        w, h = self.s.width, self.s.height
        img = lf.render(pose.scene, w, h)
        row: dict[str, Any] = {"pose": pose.name, **image_metrics(ref, img)}
        fbo = self.target[0]

        def frame() -> None:
            lf.render_to(pose.scene, fbo, w, h)

        draws = [frame]
        if counter is not None:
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
            draws.append(self.limit.draw)
        else:
            row["fetches_unavailable"] = self.fetch_unavailable
        first_raster = len(draws)
        names = list(raster or {})
        for name in names:
            draws.append(lambda r=raster[name]: r.render_to(pose.scene, fbo, w, h))
        try:
            times, probe = self.timed(draws)
        finally:
            self.limit.unbind()
        row["time"] = frame_stats(times[0])
        row["load"] = probe_load(times[0], probe)
        if counter is not None:
            row["limit_time"] = frame_stats(times[1])
            ratios = [a / b for a, b in zip(times[0], times[1], strict=True) if b > 0]
            row["limit_multiple"] = statistics.median(ratios) if ratios else None
        # each interleaved draw's times, the probe's, and this frame over that draw's, frame by
        # frame (the sweep's first level)
        row["interleaved"] = {
            name: (
                times[first_raster + i],
                probe,
                statistics.median(
                    a / b for a, b in zip(times[0], times[first_raster + i], strict=True) if b > 0
                ),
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
        counter = self.counter(self.s.width, self.s.height)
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
                    + (f"(limit x{row['limit_multiple']:.2f}) " if row.get("limit_multiple") else "")
                    + f"FLIP {row['flip']:.4f}"
                )
                if images is not None and p.name == poses[0].name:
                    images[f"{label}_lightfield_{cfg.name}"] = lf.render(p.scene, self.s.width, self.s.height)
            result["poses"] = rows
        finally:
            lf.release()  # releases the counting programs' vertex arrays too
            if counter is not None:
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
                row: dict[str, Any] = {"pose": p.name, **image_metrics(refs[p.name]["image"], img)}
                times, probe = self._time_raster(r, p.scene)
                row["time"] = frame_stats(times)
                row["load"] = probe_load(times, probe)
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
        # the fields alone: the sweep measures that their cost does not follow the triangles
        lf = LightFieldRenderer(
            self.ctx, fields, poses[0].scene, options=LightFieldOptions(mesh_closeups=False)
        )
        counter = self.counter(w, h)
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
                        **image_metrics(refs[p.name], img),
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
                        lfrow["first_level"] = {"time": frame_stats(times), "ratio": over}
                        continue
                    rrows[name]["time"] = frame_stats(times)
                    rrows[name]["load"] = probe_load(times, probe)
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
            if counter is not None:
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
