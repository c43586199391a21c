"""Interactive frame rate of the desktop viewer on the demo scene (default 1280x720).

Runs the real viewer (``python -m lightslab.cli view @demo``), under ``xvfb-run`` when no
display is named, with the animation playing at a fixed step per frame, so every frame moves
the figure and the key light and has to be rendered anew: the worst case of interaction.
Two runs:

- ``full``: the light-field renderer at the full window resolution every frame;
- ``adaptive``: the viewer's default, which lowers the render resolution while the scene
  changes so that a frame stays near ``ViewSettings.target_ms``.

Per frame the viewer records the wall time between frames (everything: GUI, render, blit,
swap) and the render itself, GPU-synchronously (``gl.gpu_timer``: ``ctx.finish()`` before and
after, plus a GL timer query). The first ``--warmup`` frames (shader compiles, uploads) are
dropped. Results go to ``bench/results/viewer_fps.json`` and ``viewer_fps.md``; the report
names the GL renderer (llvmpipe timings depend on the CPU cores and ``LP_NUM_THREADS``).

    python -m lightslab.bench.viewer_fps [--frames 90] [--size 1280x720] [--out bench/results]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lightslab.image.imageio import atomic_write

__all__ = ["main", "run_mode", "summarise"]

MODES = {
    "full": {"adaptive": False, "render_scale": 1.0},
    "adaptive": {"adaptive": True, "render_scale": 1.0},
}


def _prefix(width: int, height: int) -> list[str]:
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return []
    if not shutil.which("xvfb-run"):
        raise SystemExit("no display and no xvfb-run: install xvfb or run inside a desktop session")
    return ["xvfb-run", "-a", "-s", f"-screen 0 {width + 100}x{height + 100}x24"]


def run_mode(view: dict, frames: int, size: tuple[int, int], fixed_dt: float, bundle: str | None) -> dict:
    """Run the viewer once; the per-frame log it wrote (``Viewer.write_stats``)."""
    w, h = size
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        cmd = _prefix(w, h) + [
            sys.executable,
            "-m",
            "lightslab.cli",
            "view",
            "@demo",
            "--size",
            f"{w}x{h}",
            "--play",
            "--fixed-dt",
            str(fixed_dt),
            "--exit-after",
            str(frames),
            "--stats-out",
            str(stats),
            "--view",
            json.dumps(view),
            "--recent",
            str(Path(tmp) / "recent.json"),
        ]
        if bundle:
            cmd[cmd.index("@demo") + 1 : cmd.index("@demo") + 1] = ["--bundle", bundle]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=max(600, frames * 10))
        if proc.returncode != 0 or not stats.exists():
            sys.stderr.write(proc.stderr[-4000:])
            raise SystemExit(f"viewer run failed with status {proc.returncode}")
        data = json.loads(stats.read_text())
        data["run_seconds"] = time.perf_counter() - t0
        return data


def summarise(data: dict, warmup: int) -> dict:
    """Median / p90 frame time, fps, render time and render resolution after the warm-up."""
    frames = data["frames"][warmup:]
    t = np.array([f["t"] for f in frames])
    dt = np.diff(t) * 1000.0
    lf = [f["lightfield"] for f in frames if "lightfield" in f]
    render = np.array([r["seconds"] for r in lf]) * 1000.0
    gpu = np.array([r["gpu_seconds"] for r in lf if r["gpu_seconds"] is not None]) * 1000.0
    px = np.array([r["width"] * r["height"] for r in lf], dtype=np.float64)
    win = data["window"][0] * data["window"][1]
    return {
        "frames": int(len(dt)),
        "frame_ms_median": float(np.median(dt)),
        "frame_ms_p90": float(np.percentile(dt, 90)),
        "fps_median": float(1000.0 / np.median(dt)),
        "fps_mean": float(1000.0 * len(dt) / dt.sum()),
        "render_ms_median": float(np.median(render)) if len(render) else None,
        "gpu_query_ms_median": float(np.median(gpu)) if len(gpu) else None,
        "rendered_frames": len(lf),
        "render_pixels_fraction_median": float(np.median(px) / win) if len(px) else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m lightslab.bench.viewer_fps", description=__doc__.splitlines()[0]
    )
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--size", default="1280x720")
    p.add_argument("--fixed-dt", type=float, default=1.0 / 30.0, help="animation seconds per frame")
    p.add_argument("--bundle", help="demo bundle (default: the cached bake, baked when missing)")
    p.add_argument("--modes", default="full,adaptive")
    p.add_argument("--out", default="bench/results")
    args = p.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))
    results: dict = {
        "what": "viewer frame rate, demo scene playing (every frame re-rendered)",
        "size": [w, h],
        "frames": args.frames,
        "warmup": args.warmup,
        "fixed_dt": args.fixed_dt,
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "modes": {},
    }
    for mode in args.modes.split(","):
        load_before = os.getloadavg()[0]
        data = run_mode(MODES[mode], args.frames + args.warmup, (w, h), args.fixed_dt, args.bundle)
        summary = summarise(data, args.warmup)
        # other processes on the machine slow a software GL down: say how busy it was
        summary["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
        results["gl"] = data["gl"]
        results["field_bytes"] = data["field_bytes"]
        results["modes"][mode] = {"view": MODES[mode], **summary}
        print(f"{mode:>9}: {summary['fps_median']:.2f} fps (frame {summary['frame_ms_median']:.0f} ms median, "
              f"p90 {summary['frame_ms_p90']:.0f} ms; render {summary['render_ms_median']:.0f} ms GPU-synchronous "
              f"at {100 * (summary['render_pixels_fraction_median'] or 0):.0f} % of the pixels)")  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "viewer_fps.json", json.dumps(results, indent=1).encode())
    gl = results.get("gl") or {}
    lines = [
        f"# Viewer frame rate: demo scene playing, {w}x{h}",
        "",
        f"GL: {gl.get('GL_RENDERER')} ({gl.get('GL_VERSION')}), LP_NUM_THREADS={gl.get('LP_NUM_THREADS')}, "
        f"{results['machine']['cpus']} CPUs; light fields on the GPU: {results['field_bytes'] / 2**20:.1f} MiB.",
        "",
        "| mode | fps (median) | frame ms median | frame ms p90 | render ms (GPU-sync) | render pixels | load avg before/after |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode, r in results["modes"].items():
        lines.append(
            f"| {mode} | {r['fps_median']:.2f} | {r['frame_ms_median']:.0f} | {r['frame_ms_p90']:.0f} | "
            f"{r['render_ms_median']:.0f} | {100 * (r['render_pixels_fraction_median'] or 0):.0f} % | "
            f"{r['load_average_1min'][0]} / {r['load_average_1min'][1]} |"
        )
    atomic_write(out / "viewer_fps.md", ("\n".join(lines) + "\n").encode())
    print(f"wrote {out / 'viewer_fps.json'} and {out / 'viewer_fps.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
