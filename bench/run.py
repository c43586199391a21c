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

Timing (``bench/timing.py``): ``ctx.finish()`` before and after every frame, wall clock
between them (llvmpipe's timer queries are unreliable); median and minimum are reported;
GL_RENDERER and LP_NUM_THREADS go with every figure (``environment``). The measuring is
``bench/runner.py``, the bakes ``bench/bakes.py``. The report (``bench/report.py``) is
written to ``out``: ``results.json``, ``report.md``, plots, ``README_SNIPPET.md``.

``quick`` (CI): 160x120, 3 frames, bakes at 4 x 16 samples, a two-level sweep; it checks that
the harness runs and that its output parses, not the figures.

Development only: ``LIGHTSLAB_BENCH_CACHE=DIR`` keeps bakes between runs (pickles keyed by
scene, object meshes and settings); a report made with it says so, and its bake times are
those of the run that baked.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.bundle import write_bundle
from lightslab.bench import closeup, crowd, viewer_fps, vq_bench, work_split
from lightslab.bench import matrix as M
from lightslab.bench.fetch_limit import LoadProbe
from lightslab.bench.report import write_report
from lightslab.bench.runner import Runner
from lightslab.bench.timing import Log, environment, frame_stats
from lightslab.core.demo import load_demo_scene
from lightslab.core.scene_load import find_assets_dir
from lightslab.gl.context import headless_context

__all__ = ["FULL_RESULTS", "main", "optional_benches", "report_folder", "run_benchmark"]


def optional_benches(out: Path, log: Log, bundle: Path | None, vq: tuple | None = None) -> dict[str, Any]:
    """The other benches of ``bench/`` (interactive fps, VQ, the frame's work against its
    fetch-only replay, close-ups and thin parts, crowds): full mode only.

    They get this run's default bake of the demo as ``--bundle``, so they do not bake it again,
    and the VQ bench gets ``vq`` (the matrix's compression of that bake at the default
    codewords, with its training seconds), so it does not train it again.
    """
    found: dict[str, Any] = {}
    extra = ["--bundle", str(bundle)] if bundle is not None else []
    for mod, argv, kwargs in (
        (viewer_fps, ["--out", str(out), *extra], {}),
        (vq_bench, ["--out", str(out), *extra], {} if vq is None else {"compressed": vq}),
        (work_split, ["--out", str(out), *extra], {}),
        (closeup, ["--out", str(out)], {}),
        (crowd, ["--out", str(out)], {}),
    ):
        name = mod.__name__.rsplit(".", 1)[-1]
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
    log = Log()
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
    runner = Runner(ctx, st, log)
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
                results["other_benches"] = optional_benches(
                    out, log, bundle, runner.trained_vq(default_fields)
                )
            stage_seconds["other_benches"] = time.perf_counter() - t0
        del default_fields
        if runner.fetch_unavailable:  # GL < 4.3: light fields timed, fetches not counted
            results["fetch_counts_unavailable"] = runner.fetch_unavailable
        results["bakes"] = runner.bake_records
        results["bake_cache_hits"] = runner.bakes.cache_hits
    finally:
        runner.release()
    results["stage_seconds"] = stage_seconds
    if runner.probe_samples:
        results["load_probe"] = {
            **frame_stats(runner.probe_samples),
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
