"""Timing and environment helpers of the benches: GPU-synchronous frame times, their
statistics, load-probe ratios, image errors, offscreen targets, and the machine description
that goes with every figure.

Timing: ``ctx.finish()`` before and after every frame, wall clock between them (llvmpipe's
timer queries are unreliable); median and minimum are reported.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.gl.context import bind_default_framebuffer, gl_description
from lightslab.gl.resources import image_target
from lightslab.image.metrics import compare

__all__ = [
    "Log",
    "environment",
    "frame_stats",
    "image_metrics",
    "offscreen_target",
    "probe_load",
    "release_target",
    "time_frames",
]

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


class Log:
    """Progress lines on stderr, each with the seconds since the run began."""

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


def frame_stats(seconds: list[float]) -> dict[str, float | int]:
    """Median, minimum, 90th percentile and mean of frame times (seconds in, ms out)."""
    ms = [s * 1000.0 for s in seconds]
    srt = sorted(ms)
    return {
        "median_ms": statistics.median(ms),
        "min_ms": srt[0],
        "p90_ms": srt[min(len(srt) - 1, int(math.ceil(0.9 * len(srt))) - 1)],
        "mean_ms": statistics.fmean(ms),
        "frames": len(ms),
    }


def probe_load(seconds: list[float], probe: list[float]) -> dict[str, float]:
    """Cost relative to the load probe timed in the same frames (see ``LoadProbe``)."""
    ratios = [a / b for a, b in zip(seconds, probe, strict=True) if b > 0]
    return {"probe_ratio": statistics.median(ratios), "probe_ms": statistics.median(probe) * 1000.0}


def image_metrics(ref: np.ndarray, img: np.ndarray) -> dict[str, float | None]:
    """PSNR / SSIM / FLIP of ``img`` against ``ref``; a non-finite figure becomes None."""
    m = compare(ref, img)
    return {k: (None if not math.isfinite(v) else float(v)) for k, v in m.items()}


def offscreen_target(ctx: Any, width: int, height: int):
    """A float colour + depth framebuffer and its attachments (``release_target`` frees them)."""
    fbo, color, depth = image_target(ctx, width, height, f"the bench's {width}x{height} target")
    return fbo, (color, depth)


def release_target(ctx: Any, target) -> None:
    """Free an ``offscreen_target``, the default framebuffer bound first."""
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
