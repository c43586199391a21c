"""Where a light-field frame's time goes, against its fetch-only replay (software GL only).

``lightslab bench`` reports each configuration's frame time as a multiple of the fetch limit:
the same frame's texture fetches replayed by ``shaders/bench_fetch.frag`` and nothing else
(``bench/fetch_limit.py``). On llvmpipe the GPU is CPU threads, so the multiple can be taken
apart: per frame, the rasterizer threads' CPU time (``/proc/self/task/*/schedstat`` of the
``llvmpipe-N`` threads), the main thread's CPU time (binning, vertex shading, Python), and
what is left of (threads x wall), the time rasterizer threads wait for the main thread or
for each other at the end of a pass. The replay is one full-screen pass; the frame is three
passes, each of which waits for the one before.

For each pose of the demo scene at the default options: frame and replay interleaved,
``--frames`` each after warm-up, GPU-synchronous; medians of wall ms, main-thread CPU ms and
rasterizer CPU ms, and the ratios wall / wall, raster work / raster work, all work / all
work. Results: ``work_split.json`` and ``work_split.md`` in ``--out``.

    python -m lightslab.bench.work_split [--bundle DEMO.lsb] [--frames 30] [--out bench/results]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from lightslab.bake.cache import DEMO, bundle_for_scene
from lightslab.bench.fetch_limit import FetchCounter, FetchLimit
from lightslab.bench.matrix import demo_poses
from lightslab.bench.timing import environment, offscreen_target, release_target
from lightslab.core.demo import load_demo_scene
from lightslab.gl.context import headless_context
from lightslab.image.imageio import atomic_write
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer

__all__ = ["RasterThreads", "main", "measure", "split"]


class RasterThreads:
    """CPU time of this process's llvmpipe rasterizer threads, in ns (Linux ``schedstat``)."""

    def __init__(self) -> None:
        self._files = []
        task = Path("/proc/self/task")
        for t in sorted(task.iterdir()) if task.is_dir() else []:
            try:
                if (t / "comm").read_text().startswith("llvmpipe"):
                    self._files.append(open(t / "schedstat", "rb", buffering=0))  # noqa: SIM115
            except OSError:
                continue

    def __len__(self) -> int:
        return len(self._files)

    def keep_busy(self, draw) -> None:
        """Keep only the threads that run ``draw`` (another context's idle rasterizers in the
        same process would count in the idle time)."""
        before = [self._read(f) for f in self._files]
        draw()
        busy = [f for f, b in zip(self._files, before, strict=True) if self._read(f) > b]
        for f in self._files:
            if f not in busy:
                f.close()
        self._files = busy

    @staticmethod
    def _read(f) -> int:
        f.seek(0)
        return int(f.read().split()[0])

    def ns(self) -> int:
        return sum(self._read(f) for f in self._files)

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []


def split(frame: dict[str, float], replay: dict[str, float], threads: int) -> dict[str, float]:
    """Ratios of a frame to its replay from their medians (``wall``, ``main``, ``raster`` in ms):
    wall, rasterizer work, all work, and each one's idle rasterizer time (threads x wall, less
    what the threads and the main thread ran; the main thread shares the same cores)."""

    def idle(x: dict[str, float]) -> float:
        return threads * x["wall"] - x["raster"] - x["main"]

    return {
        "wall_ratio": frame["wall"] / replay["wall"],
        "raster_ratio": frame["raster"] / replay["raster"],
        "work_ratio": (frame["raster"] + frame["main"]) / (replay["raster"] + replay["main"]),
        "frame_idle_ms": idle(frame),
        "replay_idle_ms": idle(replay),
    }


def measure(
    ctx, fields, poses, width: int = 640, height: int = 480, frames: int = 30, warmup: int = 3
) -> dict:
    """Frame and replay of every pose (``bench.matrix.Pose``), interleaved; see the module.
    ``fields``: what ``LightFieldRenderer`` takes (a bundle or a dict of fields)."""

    threads = RasterThreads()
    if not len(threads):
        threads.close()
        raise SystemExit("work_split: no llvmpipe rasterizer threads in this process (not software GL)")
    renderer = LightFieldRenderer(ctx, fields, poses[0].scene, LightFieldOptions(mesh_closeups=False))
    counter = FetchCounter(ctx, width, height)
    limit = FetchLimit(ctx)
    target = offscreen_target(ctx, width, height)
    fbo = target[0]
    tile = max(f.st for f in renderer.fields.values())

    def warm() -> None:
        renderer.render_to(poses[0].scene, fbo, width, height)
        ctx.finish()

    threads.keep_busy(warm)
    n_threads = len(threads)
    rows = []
    try:
        for pose in poses:
            limit.bind(
                counter.count(renderer, pose.scene),
                renderer.atlas.ambient,
                renderer.atlas.geometry,
                tile=tile,
            )
            draws = {
                "frame": lambda p=pose: renderer.render_to(p.scene, fbo, width, height),
                "replay": limit.draw,
            }
            samples: dict[str, list[tuple[float, float, float]]] = {k: [] for k in draws}
            for i in range(warmup + frames):
                for name, draw in draws.items():
                    ctx.finish()
                    w0, c0, r0 = time.perf_counter_ns(), time.thread_time_ns(), threads.ns()
                    draw()
                    ctx.finish()
                    if i >= warmup:
                        samples[name].append(
                            (
                                (time.perf_counter_ns() - w0) / 1e6,
                                (time.thread_time_ns() - c0) / 1e6,
                                (threads.ns() - r0) / 1e6,
                            )
                        )
            med = {
                name: {
                    key: statistics.median(s[k] for s in v)
                    for k, key in enumerate(("wall", "main", "raster"))
                }
                for name, v in samples.items()
            }
            rows.append({"pose": pose.name, **med, **split(med["frame"], med["replay"], n_threads)})
    finally:
        counter.detach(renderer)
        counter.release()
        renderer.release()
        release_target(ctx, target)
        threads.close()
    return {"raster_threads": n_threads, "frames": frames, "size": [width, height], "poses": rows}


def _markdown(res: dict) -> str:
    env = res["environment"]
    lines = [
        "# Where a light-field frame's time goes, against its fetch-only replay",
        "",
        f"Measured by `python -m lightslab.bench.work_split` on {env['date']}: demo scene, default options, "
        f"{res['size'][0]}x{res['size'][1]}, medians of {res['frames']} interleaved GPU-synchronous frames. "
        f"GL_RENDERER `{env.get('GL_RENDERER')}`, LP_NUM_THREADS {env.get('LP_NUM_THREADS') or 'unset'}, "
        f"{env.get('cpu_count')} CPUs, load average {env['load_average_start'][0]:.2f} at the start; "
        f"commit {str(env.get('git_commit'))[:10]}.",
        "",
        "| pose | frame ms | main thread CPU ms | rasterizer CPU ms | replay ms | replay rasterizer CPU ms "
        "| wall ratio | rasterizer work ratio | all work ratio | idle core-ms, frame / replay |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["poses"]:
        f, p = r["frame"], r["replay"]
        lines.append(
            f"| {r['pose']} | {f['wall']:.1f} | {f['main']:.1f} | {f['raster']:.1f} | {p['wall']:.1f} | {p['raster']:.1f} "
            f"| x{r['wall_ratio']:.2f} | x{r['raster_ratio']:.2f} | x{r['work_ratio']:.2f} "
            f"| {r['frame_idle_ms']:.1f} / {r['replay_idle_ms']:.1f} |"
        )
    lines += [
        "",
        "Rasterizer work: CPU time of the llvmpipe threads; all work adds the main thread's (binning, "
        "vertex shading, the renderer's Python). Idle: threads x wall less both, the time rasterizer "
        "threads wait for the main thread or for each other at the end of a pass.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m lightslab.bench.work_split", description=__doc__.splitlines()[0]
    )
    p.add_argument("--bundle", help="demo bundle (default: the cached bake, baked when missing)")
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--size", default="640x480")
    p.add_argument("--out", default="bench/results")
    args = p.parse_args(argv)

    ctx = headless_context()
    scene = load_demo_scene()
    w, h = (int(x) for x in args.size.lower().split("x"))
    bundle = bundle_for_scene(DEMO, scene, args.bundle, ctx=ctx)
    env: dict[str, Any] = environment(ctx)  # (GL_RENDERER, LP_NUM_THREADS, CPU, load, commit)
    res = {"environment": env, **measure(ctx, bundle, demo_poses(scene, 3), w, h, args.frames)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "work_split.json", json.dumps(res, indent=1).encode())
    text = _markdown(res)
    atomic_write(out / "work_split.md", text.encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
