"""The crowd sweep: how the light-field frame scales with the number of objects and lights.

Scenes from ``bench/crowd_scene.py`` (a floor of small objects of four meshes in eight colours
under a ring of point lights; any count covers the same share of the floor), over objects x
lights. The fields are baked once: the largest crowd's bake holds every smaller crowd's
objects (object ``i`` has the same mesh and colour in every crowd), and its objects of one mesh
share one bake (``bake.sharing``), so the whole sweep bakes five fields (four meshes and the
floor). Every scene's renderer is open at once, and after warm-up their frames are timed in
turn, one frame of each scene after another, GPU-synchronous (``ctx.finish()`` before and
after), so the machine's load falls on every row alike; per scene:

- frame ms: median and minimum wall time of the frame;
- CPU ms: the main thread's CPU time (``time.thread_time``) inside the frame's calls, before
  the closing ``ctx.finish()`` (on llvmpipe this includes vertex processing and binning,
  which Mesa runs on the calling thread), and of it the time inside the GL draw and clear
  calls (``DrawClock``) and the rest, the renderer's own; and, after the timed frames, the
  main-thread CPU time of as many frames with the draw and clear calls skipped (the renderer's
  own work with no rasterizer evicting its caches);
- draws: draw calls of the frame, from the renderer's ``last_frame_stats["draws"]`` (None
  when the renderer does not count them);
- atlas bytes: GPU bytes of the field atlas.

A scene the renderer refuses (more objects or lights than it draws) is a row
``refused: <message>``. The pair (``CrowdSettings.pair``: few vs many objects under the same
lights) is also timed interleaved, frame by frame, and both are compared with the exact image
(mean FLIP). The bake of the crowd is timed against a bake of its distinct meshes alone, and
the crowd's bundle is written once to count its bytes and containers.

    python -m lightslab.bench.crowd [--quick] [--out DIR] [--frames N] [--size WxH]

Writes ``crowd.json`` and ``crowd.md`` to ``--out`` (default ``bench/results``; with
``--quick`` a new temporary folder) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import moderngl

from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle import write_bundle
from lightslab.bake.fields import ObjectFields
from lightslab.bench.crowd_scene import crowd_scene
from lightslab.bench.timing import (
    Log,
    environment,
    image_metrics,
    offscreen_target,
    release_target,
    time_frames,
)
from lightslab.core.errors import LightslabError
from lightslab.core.scene import BakeSettings
from lightslab.gl.context import headless_context
from lightslab.gl.resources import in_mib
from lightslab.image.imageio import atomic_write
from lightslab.render.lf_field_shadows import MAPS_FROM
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

__all__ = ["FULL", "QUICK", "CrowdSettings", "main", "markdown", "run_crowd"]


@dataclass(frozen=True)
class CrowdSettings:
    objects: tuple[int, ...]
    lights: tuple[int, ...]
    width: int
    height: int
    frames: int
    warmup: int
    uv: int
    st: int
    supersample: int
    pair: tuple[int, int, int] | None
    """(few objects, many objects, lights): timed interleaved and compared with the exact image."""
    bake_meshes_alone: bool = True
    """Also bake the distinct meshes alone (the crowd's bake time against theirs)."""
    crossover: tuple[tuple[int, int], ...] = ()
    """(objects, lights) scenes timed with the volumes alone and with the maps alone, still
    and redrawn every frame: where ``field_maps="auto"`` should switch."""
    closeup: tuple[int, int, int, int] | None = None
    """(objects, lights, width, height): the crowd seen up close (``CLOSE_CAMERA``) with the
    default shadows and with the volumes alone, against the exact image."""
    row_seconds: float = 40.0
    """Timing budget of one row: slow warm-up frames give every row fewer timed frames (at
    least ``MIN_FRAMES``; the rows' ``frames`` say how many), so the full sweep stays within
    about 20 minutes."""


MIN_FRAMES = 3


FULL = CrowdSettings(
    objects=(16, 63, 250, 1000),
    lights=(1, 4, 16, 64),
    width=640,
    height=480,
    frames=10,
    warmup=2,
    uv=8,
    st=32,
    supersample=2,
    pair=(16, 1000, 16),
    closeup=(1000, 16, 1280, 720),
    crossover=((4, 4), (16, 4), (63, 4), (16, 1), (63, 1), (16, 16), (1000, 64)),
)
QUICK = CrowdSettings(
    objects=(16, 250),
    lights=(1, 16),
    width=160,
    height=120,
    frames=2,
    warmup=1,
    uv=4,
    st=16,
    supersample=1,
    pair=(16, 250, 16),
    bake_meshes_alone=False,
)


def _scene(n: int, lights: int, s: CrowdSettings):
    return crowd_scene(n, lights, bake=BakeSettings(uv=s.uv, st=s.st))


def _distinct(fields: Mapping[str, ObjectFields]) -> int:
    return len({tuple(id(sf.ambient) for sf in f.slabs.values()) for f in fields.values()})


def _bake(s: CrowdSettings, log: Log, ctx) -> tuple[dict[str, ObjectFields], dict[str, Any]]:
    """The largest crowd's fields (every smaller crowd's objects among them) and the bake's figures."""
    n = max(s.objects + ((s.pair[1],) if s.pair else ()))
    scene = _scene(n, 1, s)
    start = time.perf_counter()
    fields = bake_scene(scene, ctx=ctx, supersample=s.supersample, progress=False)
    seconds = time.perf_counter() - start
    info: dict[str, Any] = {
        "objects": len(scene.objects),
        "distinct_fields": _distinct(fields),
        "seconds": seconds,
        "uv": s.uv,
        "st": s.st,
        "supersample": s.supersample,
    }
    log(
        f"baked the crowd of {n} objects (+ floor): {info['distinct_fields']} distinct fields, {seconds:.1f} s"
    )
    if s.bake_meshes_alone:
        alone = _scene(4, 1, s)  # the floor and one object of each mesh
        start = time.perf_counter()
        bake_scene(alone, ctx=ctx, supersample=s.supersample, progress=False)
        info["meshes_alone_objects"] = len(alone.objects)
        info["meshes_alone_seconds"] = time.perf_counter() - start
    with tempfile.TemporaryDirectory(prefix="lightslab-crowd-") as tmp:
        path = Path(tmp) / "crowd.lsb"
        manifest = write_bundle(path, fields)
        info["bundle_bytes"] = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        info["manifest_bytes"] = (path / "manifest.json").stat().st_size
        info["containers"] = len({e["file"] for e in manifest["objects"]})
        info["field_bytes"] = sum(
            f.raw_bytes
            for f in {id(f.slabs[next(iter(f.slabs))].ambient): f for f in fields.values()}.values()
        )
    return fields, info


def _renderer(ctx, fields: Mapping[str, ObjectFields], scene, field_maps: str = "auto"):
    """The renderer of the fields alone: close objects are not drawn as meshes, so the sweep
    measures how the fields' passes scale (a 16-object crowd's objects are large enough on
    screen that the default would draw them as meshes). ``field_maps``: the shadows between
    objects (``LightFieldOptions.field_maps``; "auto" the default)."""
    return LightFieldRenderer(
        ctx,
        {o.name: fields[o.name] for o in scene.objects},
        scene,
        LightFieldOptions(mesh_closeups=False, field_maps=field_maps),
    )


def _moved(scene, rows: slice):
    """The scene with its objects at ``rows`` moved by a millimetre along x."""
    moved = scene.copy()
    objects = list(moved.objects)
    objects[rows] = [
        replace(o, translation=(o.translation[0] + 1e-3, *o.translation[1:])) for o in objects[rows]
    ]
    moved.objects = objects
    return moved


def _nudged(scene):
    """The scene with its first object after the floor moved by a millimetre: frames
    alternating between the two move an object every frame, so the lights' shadow maps are
    drawn every frame (``lf_field_shadows``: kept only while nothing moves)."""
    return _moved(scene, slice(1, 2))


def _all_moved(scene):
    """The scene with every object after the floor moved by a millimetre: a crowd that walks
    (every placement, pair and map tile found again each frame)."""
    return _moved(scene, slice(1, None))


ORBIT_DEG = 0.1
"""How far the camera turns about its target's vertical each orbiting frame."""


def _orbited(scene):
    """The scene seen from a camera turned by ``ORBIT_DEG`` about its target's vertical, the
    objects and lights the same: frames alternating between the two turn the camera every
    frame, as the viewer's frames while the user orbits (it draws no frame while nothing
    changes)."""
    cam = scene.camera
    (x, y, z), (tx, _, tz) = cam.position, cam.target
    c, s = math.cos(math.radians(ORBIT_DEG)), math.sin(math.radians(ORBIT_DEG))
    eye = (tx + (x - tx) * c - (z - tz) * s, y, tz + (x - tx) * s + (z - tz) * c)
    return replace(scene, camera=replace(cam, position=eye))


IDLE_SECONDS = 0.05
"""The wait before each idle frame (``_Row.draw_idle``): about a drawn frame's own."""


def _frame_stats(r) -> dict | None:
    stats = getattr(r, "last_frame_stats", None)
    return dict(stats) if isinstance(stats, Mapping) else None


def _median(values: list) -> float | None:
    known = [v for v in values if v is not None]
    return statistics.median(known) if known else None


class DrawClock:
    """Main-thread CPU time inside the GL draw and clear calls (``VertexArray.render``,
    ``Framebuffer.clear``) while it is entered: what a driver spends in them. On llvmpipe that
    is the vertex processing and binning Mesa runs on the calling thread, which a GPU does
    itself; the rest of a frame's CPU time is the renderer's own (Python, NumPy, state and
    uniform calls).

    ``skip``: the draw and clear calls do nothing, so that a frame's CPU time is the
    renderer's own with no GPU work done between its calls (on llvmpipe the rasterizer's work
    on the same cores evicts the caches the renderer's Python and NumPy run from)."""

    def __init__(self, skip: bool = False) -> None:
        self.seconds = 0.0
        self.skip = skip
        self._saved: list[tuple[type, str, Any]] = []

    def __enter__(self) -> DrawClock:
        for cls, name in ((moderngl.VertexArray, "render"), (moderngl.Framebuffer, "clear")):
            original = getattr(cls, name)

            def timed(*a, _original=original, **k):
                start = time.thread_time()
                try:
                    return None if self.skip else _original(*a, **k)
                finally:
                    self.seconds += time.thread_time() - start

            self._saved.append((cls, name, original))
            setattr(cls, name, timed)
        return self

    def __exit__(self, *exc) -> None:
        for cls, name, original in reversed(self._saved):
            setattr(cls, name, original)
        self._saved.clear()


def skipped_cpu(renderer, scene, fbo, size: tuple[int, int]) -> float:
    """Main-thread CPU seconds of one frame of ``renderer`` into ``fbo`` with its draw and
    clear calls skipped (``DrawClock(skip=True)``)."""
    with DrawClock(skip=True):
        start = time.thread_time()
        renderer.render_to(scene, fbo, *size)
        return time.thread_time() - start


@dataclass
class _Row:
    """One scene of the sweep while it is timed: its renderer and target, and the CPU
    figures of each frame it drew (``draw``)."""

    row: dict[str, Any]
    scene: Any = None
    renderer: Any = None
    target: Any = None
    size: tuple[int, int] = (0, 0)
    samples: dict[str, list] = field(
        default_factory=lambda: {k: [] for k in (*SAMPLES, "alone", "idle", *MOVES)}
    )
    moved: dict[str, Any] = field(default_factory=dict)
    """Per ``MOVES`` sample, its moved scene."""

    def draw(self) -> None:
        """One frame: its main-thread CPU time, of it the time in draw calls, the renderer's
        draws and preparation, recorded (the caller times its wall clock)."""
        with DrawClock() as clock:
            c0 = time.thread_time()
            self.renderer.render_to(self.scene, self.target[0], *self.size)
            c1 = time.thread_time()
        stats = _frame_stats(self.renderer) or {}
        for key, v in zip(SAMPLES, (c1 - c0, clock.seconds, stats.get("draws"), stats.get("prep_ms")),
                          strict=True):  # fmt: skip
            self.samples[key].append(v)

    def draw_skipped(self) -> None:
        """One frame with its draw and clear calls skipped (``skipped_cpu``): its main-thread
        CPU time, recorded."""
        self.samples["alone"].append(skipped_cpu(self.renderer, self.scene, self.target[0], self.size))

    def draw_idle(self) -> None:
        """As ``draw_skipped``, of a frame that follows ``IDLE_SECONDS`` of sleep, recorded as
        "idle": the renderer's own work when it starts with the caches as a wait leaves them
        (a drawn frame's starts after the last frame's GPU work, on llvmpipe the rasterizer's
        threads on the same cores)."""
        time.sleep(IDLE_SECONDS)
        self.samples["idle"].append(skipped_cpu(self.renderer, self.scene, self.target[0], self.size))

    def draw_moved(self, frame: int, sample: str) -> None:
        """As ``draw_skipped``, of a frame that moves objects: the scene ``MOVES[sample]`` makes of
        it (made once) on even frames, the scene itself on odd ones, recorded as ``sample``."""
        if sample not in self.moved:
            self.moved[sample] = MOVES[sample](self.scene)
        scene = self.moved[sample] if frame % 2 == 0 else self.scene
        self.samples[sample].append(skipped_cpu(self.renderer, scene, self.target[0], self.size))


SAMPLES = ("cpu", "driver", "draws", "prep")
MOVES = {"orbiting": _orbited, "moving": _nudged, "walking": _all_moved}
"""The samples of frames that move objects, and the scenes they alternate with the row's."""


def measure_sweep(
    ctx, fields: Mapping[str, ObjectFields], s: CrowdSettings, log: Log
) -> list[dict[str, Any]]:
    """Every (objects, lights) row of the sweep: frame ms, main-thread CPU ms (in the draw
    calls and the rest), draws, atlas bytes, or refused. All rows are open at once and timed
    frame by frame in turn (``time_frames``), so a shared machine's load falls on all alike;
    the frames per row fit ``row_seconds`` per row in all (at least ``MIN_FRAMES``)."""
    rows: list[_Row] = []
    try:
        for n in s.objects:
            for lights in s.lights:
                scene = _scene(n, lights, s)
                r = _Row({"objects": n, "lights": lights, "scene_objects": len(scene.objects)}, scene)
                rows.append(r)
                try:
                    r.renderer = _renderer(ctx, fields, scene)
                except LightslabError as e:
                    r.row["refused"] = str(e)
                    continue
                r.target, r.size = offscreen_target(ctx, s.width, s.height), (s.width, s.height)
        live, warm = [], 0.0
        for r in (r for r in rows if r.renderer is not None):  # the first warm-up frame, timed
            try:
                start = time.perf_counter()
                r.draw()
                ctx.finish()
                warm += time.perf_counter() - start
                live.append(r)
            except LightslabError as e:
                r.row["refused"] = str(e)
        frames = min(s.frames, max(MIN_FRAMES, int(s.row_seconds * len(live) / max(warm, 1e-9))))
        secs = time_frames(ctx, [r.draw for r in live], frames, max(0, s.warmup - 1))
        for _ in range(frames):  # after the timed frames: these leave the targets undrawn
            for r in live:
                r.draw_skipped()
                ctx.finish()
        for _ in range(frames):
            for r in live:
                r.draw_idle()
        for sample in MOVES:
            for k in range(frames + 1):  # (the first: the move from the still frames)
                for r in live:
                    r.draw_moved(k, sample)
                    ctx.finish()
        for r, wall in zip(live, secs, strict=True):
            smp = {k: v[-frames:] for k, v in r.samples.items()}  # (the warm-up frames left out)
            r.row.update(
                frame_ms=statistics.median(wall) * 1000.0,
                min_ms=min(wall) * 1000.0,
                cpu_ms=statistics.median(smp["cpu"]) * 1000.0,
                draw_cpu_ms=statistics.median(smp["driver"]) * 1000.0,
                own_cpu_ms=statistics.median([c - d for c, d in zip(smp["cpu"], smp["driver"], strict=True)])
                * 1000.0,
                draws=_median(smp["draws"]),
                prep_ms=_median(smp["prep"]),
                alone_cpu_ms=statistics.median(r.samples["alone"]) * 1000.0,
                idle_cpu_ms=statistics.median(r.samples["idle"]) * 1000.0,
                orbiting_cpu_ms=statistics.median(r.samples["orbiting"][1:]) * 1000.0,
                moving_cpu_ms=statistics.median(r.samples["moving"][1:]) * 1000.0,
                walking_cpu_ms=statistics.median(r.samples["walking"][1:]) * 1000.0,
                field_map_lights=r.renderer.last_stats.get("field_map_lights"),
                volumes=r.renderer.last_stats.get("shadow_volumes"),
                atlas_bytes=getattr(r.renderer.atlas, "gpu_bytes", None),
                gpu_bytes=r.renderer.gpu_bytes(),
                frames=len(wall),
            )
    finally:
        for r in rows:
            if r.target is not None:
                release_target(ctx, r.target)
            if r.renderer is not None:
                r.renderer.release()
    for r in rows:
        log(f"{r.row['objects']} objects, {r.row['lights']} lights: "
            + (r.row.get("refused") or f"{r.row['frame_ms']:.1f} ms"))  # fmt: skip
    return [r.row for r in rows]


VARIANTS = (("", "auto", False), ("moving_", "auto", True), ("volumes_", "off", False))
"""The pair's variants: (key prefix, ``field_maps``, an object moving every frame)."""


def measure_pair(ctx, fields: Mapping[str, ObjectFields], s: CrowdSettings, log: Log) -> dict[str, Any]:
    """Few vs many objects under the same lights: interleaved frame times with the default
    shadows (the scene still, and an object moving every frame) and with the shadow volumes
    alone; FLIP of the default and of the volumes against the exact image."""
    few, many, lights = s.pair
    out: dict[str, Any] = {"few": few, "many": many, "lights": lights}
    scenes = [_scene(n, lights, s) for n in (few, many)]
    renderers, draws = [], []
    try:
        for _, maps, moving in VARIANTS:
            for sc in scenes:
                r = _renderer(ctx, fields, sc, maps)
                renderers.append(r)
                frames = [sc, _nudged(sc)] if moving else [sc]
                state = {"i": 0}

                def draw(r=r, frames=frames, state=state):
                    r.render_to(frames[state["i"] % len(frames)], target[0], s.width, s.height)
                    state["i"] += 1

                draws.append(draw)
    except LightslabError as e:
        for r in renderers:
            r.release()
        out["refused"] = str(e)
        return out
    target = offscreen_target(ctx, s.width, s.height)
    try:
        t0 = time.perf_counter()
        for draw in draws:  # the first warm-up frame, timed for the budget
            draw()
            ctx.finish()
        warm = time.perf_counter() - t0
        frames = min(s.frames, max(MIN_FRAMES, int(3 * s.row_seconds / max(warm, 1e-9))))
        secs = time_frames(ctx, draws, frames, max(0, s.warmup - 1))
        out["frames"] = frames
        for v, (prefix, _, _) in enumerate(VARIANTS):
            for k, label in enumerate(("few", "many")):
                out[f"{label}_{prefix}frame_ms"] = statistics.median(secs[2 * v + k]) * 1000.0
            out[f"{prefix}ratio"] = out[f"many_{prefix}frame_ms"] / out[f"few_{prefix}frame_ms"]
        for k, (label, sc) in enumerate(zip(("few", "many"), scenes, strict=True)):
            start = time.perf_counter()
            exact = TruthRenderer().render(sc, s.width, s.height)
            log(
                f"exact image of {len(sc.objects)} objects, {lights} lights: {time.perf_counter() - start:.1f} s"
            )
            out[f"{label}_flip"] = image_metrics(exact, renderers[k].render(sc, s.width, s.height))["flip"]
            out[f"{label}_volumes_flip"] = image_metrics(
                exact, renderers[4 + k].render(sc, s.width, s.height)
            )["flip"]
            out[f"{label}_field_map_lights"] = renderers[k].last_stats.get("field_map_lights")
    finally:
        release_target(ctx, target)
        for r in renderers:
            r.release()
    return out


CLOSE_CAMERA = ((0.4, 0.6, 1.2), (0.0, 0.05, 0.0))
"""(position, target) of the close-up: 1.3 m from the crowd's centre, looking down on it."""
CLOSE_FRAMES = 5
"""Frames of the close-up timed, GPU-synchronously after a warm-up, and with their draws
skipped (after its measured one)."""


def measure_closeup(ctx, fields: Mapping[str, ObjectFields], s: CrowdSettings, log: Log) -> dict[str, Any]:
    """The crowd seen up close: PSNR and FLIP against the exact image, the volumes drawn, the
    draws (of them the meshes'), and the median frame ms of ``CLOSE_FRAMES`` more frames and
    main-thread CPU ms of as many with their draws skipped, with the default renderer (meshes for the close
    objects, near objects' volumes within their budget) and with the volumes alone."""
    n, lights, width, height = s.closeup
    scene = _scene(n, lights, s)
    scene.camera = replace(scene.camera, position=CLOSE_CAMERA[0], target=CLOSE_CAMERA[1])
    out: dict[str, Any] = {"objects": n, "lights": lights, "width": width, "height": height}
    start = time.perf_counter()
    exact = TruthRenderer().render(scene, width, height)
    log(f"exact close-up of {n} objects, {lights} lights: {time.perf_counter() - start:.1f} s")
    for key, maps in (("default", "auto"), ("volumes", "off")):
        r = LightFieldRenderer(ctx, {o.name: fields[o.name] for o in scene.objects}, scene,
                               LightFieldOptions(field_maps=maps))  # fmt: skip
        try:
            m = image_metrics(exact, r.render(scene, width, height))
            out[key] = {"psnr": m["psnr"], "flip": m["flip"], "volumes": r.last_stats.get("shadow_volumes"),
                        "mesh_objects": r.last_stats.get("mesh_objects"),
                        "draws": r.last_frame_stats["draws"], "mesh_draws": r.last_frame_stats["mesh_draws"]}  # fmt: skip
            target = offscreen_target(ctx, width, height)
            try:  # (into a target: no image read back)
                secs = time_frames(ctx, [lambda r=r, t=target: r.render_to(scene, t[0], width, height)],
                                   CLOSE_FRAMES, 1)[0]  # fmt: skip
                cpu = [skipped_cpu(r, scene, target[0], (width, height)) for _ in range(CLOSE_FRAMES)]
            finally:
                release_target(ctx, target)
            out[key]["frame_ms"] = statistics.median(secs) * 1000.0
            out[key]["alone_cpu_ms"] = statistics.median(cpu) * 1000.0
            out[key]["gpu_bytes"] = r.gpu_bytes()
        finally:
            r.release()
    return out


CROSSOVER_FRAMES = 5


def measure_crossover(ctx, fields: Mapping[str, ObjectFields], s: CrowdSettings) -> list[dict[str, Any]]:
    """Per ``s.crossover`` scene: its (light, occluder) pairs after culling, and frame ms with
    the volumes alone, the maps alone with nothing moving, and the maps drawn again every
    frame (an object moving), the three interleaved."""
    out = []
    for n, lights in s.crossover:
        sc = _scene(n, lights, s)
        row: dict[str, Any] = {"objects": n, "lights": lights}
        renderers, draws = [], []
        target = offscreen_target(ctx, s.width, s.height)
        try:
            for maps, moving in (("off", False), ("on", False), ("on", True)):
                r = _renderer(ctx, fields, sc, maps)
                renderers.append(r)
                frames = [sc, _nudged(sc)] if moving else [sc]
                state = {"i": 0}

                def draw(r=r, frames=frames, state=state, target=target):
                    r.render_to(frames[state["i"] % len(frames)], target[0], s.width, s.height)
                    state["i"] += 1

                draws.append(draw)
            secs = time_frames(ctx, draws, CROSSOVER_FRAMES, 1)
            row["pairs"] = renderers[0].occlusion.n_pairs
            for key, t in zip(("volumes_ms", "maps_still_ms", "maps_moving_ms"), secs, strict=True):
                row[key] = statistics.median(t) * 1000.0
        except LightslabError as e:
            row["refused"] = str(e)
        finally:
            release_target(ctx, target)
            for r in renderers:
                r.release()
        out.append(row)
    return out


def _spread(rows: list[dict], key: str, axis: str, other: str) -> dict[str, float | None]:
    """max / min of ``key`` along ``axis`` at each value of ``other`` (rows that were measured)."""
    out: dict[str, float | None] = {}
    for v in sorted({r[other] for r in rows}):
        vals = [r[key] for r in rows if r[other] == v and r.get(key) is not None]
        out[str(v)] = max(vals) / min(vals) if len(vals) > 1 and min(vals) > 0 else None
    return out


SPREAD_KEYS = ("cpu_ms", "own_cpu_ms", "alone_cpu_ms", "idle_cpu_ms", "orbiting_cpu_ms", "moving_cpu_ms",
               "walking_cpu_ms", "draws", "frame_ms")  # fmt: skip


def run_crowd(s: CrowdSettings, log: Log | None = None, ctx=None) -> dict[str, Any]:
    """Bake once, then measure every (objects, lights) of ``s`` and the pair."""
    log = log or Log()
    ctx = ctx or headless_context()
    res: dict[str, Any] = {"settings": asdict(s), "environment": environment(ctx)}
    log(f"crowd sweep on {res['environment'].get('GL_RENDERER')}")
    fields, res["bake"] = _bake(s, log, ctx)
    rows = measure_sweep(ctx, fields, s, log)
    res["rows"] = rows
    measured = [r for r in rows if "refused" not in r]
    res["spread"] = {
        key: {"over_objects": _spread(measured, key, "objects", "lights"),
              "over_lights": _spread(measured, key, "lights", "objects")}
        for key in SPREAD_KEYS
    }  # fmt: skip
    if s.pair is not None:
        res["pair"] = measure_pair(ctx, fields, s, log)
    if s.closeup is not None:
        res["closeup"] = measure_closeup(ctx, fields, s, log)
    if s.crossover:
        res["crossover"] = measure_crossover(ctx, fields, s)
        log("crossover: " + ", ".join(f"{r['objects']}x{r['lights']}" for r in res["crossover"]))
    return res


def _fmt(v, digits: int = 1) -> str:
    if v is None:
        return "—"
    return f"{v:,.{digits}f}"


def markdown(res: dict[str, Any]) -> str:
    env, b, s = res["environment"], res["bake"], res["settings"]
    lines = [
        "# Crowd sweep",
        "",
        f"GL_RENDERER: {env.get('GL_RENDERER')}; {env.get('cpu')} ({env.get('cpu_count')} CPUs); "
        f"{s['width']}x{s['height']}, median of {s['frames']} frames after {s['warmup']} warm-up, the rows timed in turn, "
        f"bake uv {s['uv']} st {s['st']} supersample {s['supersample']}; load average at the start "
        f"{_fmt((env.get('load_average_start') or [None])[0], 2)} (a shared machine: compare ratios).",
        "",
        f"Bake: {b['objects']} objects, {b['distinct_fields']} distinct fields, {b['seconds']:.1f} s"
        + (
            f" (the {b['meshes_alone_objects']} distinct meshes alone: {b['meshes_alone_seconds']:.1f} s)"
            if "meshes_alone_seconds" in b
            else ""
        )
        + f"; bundle {b['bundle_bytes']:,} bytes in {b['containers']} containers "
        f"(manifest {b['manifest_bytes']:,} bytes, fields {b['field_bytes']:,} bytes).",
        "",
        "| objects | lights | frame ms | min ms | CPU ms | in draws ms | own CPU ms | prep ms | CPU ms, draws skipped "
        "| after a wait | orbiting | moving | all moving | draws | volumes | GPU MiB (fields) | lights mapped "
        "| note |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in res["rows"]:
        if "refused" in r:
            lines.append(f"| {r['objects']} | {r['lights']} |" + " |" * 15 + f" refused: {r['refused']} |")
            continue
        mib = None if r["atlas_bytes"] is None else r["atlas_bytes"] / 2**20
        gpu = r.get("gpu_bytes", {}).get("total")
        memory = _fmt(mib) if gpu is None else f"{_fmt(gpu / 2**20)} ({_fmt(mib)})"
        lines.append(
            f"| {r['objects']} | {r['lights']} | {_fmt(r['frame_ms'])} | {_fmt(r['min_ms'])} | "
            f"{_fmt(r['cpu_ms'], 2)} | {_fmt(r.get('draw_cpu_ms'), 2)} | {_fmt(r.get('own_cpu_ms'), 2)} | "
            f"{_fmt(r.get('prep_ms'), 2)} | {_fmt(r.get('alone_cpu_ms'), 2)} | {_fmt(r.get('idle_cpu_ms'), 2)} | "
            f"{_fmt(r.get('orbiting_cpu_ms'), 2)} | {_fmt(r.get('moving_cpu_ms'), 2)} | "
            f"{_fmt(r.get('walking_cpu_ms'), 2)} | "
            f"{_fmt(r['draws'], 0)} | {_fmt(r.get('volumes'), 0)} | {memory} | "
            f"{_fmt(r.get('field_map_lights'), 0)} | |"
        )
    lines += [
        "",
        "CPU ms: main-thread CPU time inside the frame's calls; in draws ms: of it, the time inside "
        "the GL draw and clear calls (on llvmpipe the vertex processing and binning, which a GPU "
        "does itself); own CPU ms: the rest, the renderer's Python, NumPy, state and uniform calls; "
        "prep ms: of that, the renderer's preparation before its first draw "
        "(tables, culling, pair lists, the maps' plan); CPU ms, draws skipped: the same frames' main-thread CPU "
        "time with the draw and clear calls doing nothing, after the timed frames (the renderer's own work "
        "with no rasterizer sharing the cores and their caches, as with a GPU, the frames back to back); "
        f"after a wait: the same, each frame after {IDLE_SECONDS * 1000:.0f} ms of sleep (the caches as a "
        "wait leaves them, as a drawn frame finds them after the last one's GPU work); orbiting: the same, "
        f"of frames that each turn the camera by {ORBIT_DEG} degrees (the viewer's frames while the user "
        "orbits); moving: of frames that each move an object (the lights' maps and the pairs found again); "
        "all moving: of frames that each move every object (a crowd that walks); "
        "draws: the renderer's own count (— where it does not count); "
        "volumes: shadow volumes drawn in pass 2; "
        "GPU MiB: the textures and buffers the renderer holds after the row's frames "
        "(`LightFieldRenderer.gpu_bytes`, the sizes their formats give), of it the fields'; "
        "lights mapped: lights whose shadows between objects come from their shadow maps of the "
        "fields (the others' from per-pair volumes).",
        "",
        "Spread (max / min) of CPU ms, own CPU ms, CPU ms with the draws skipped (still, after a wait, orbiting, "
        "one moving, all moving) "
        "and draws "
        "per frame:",
        "",
    ]
    for key in SPREAD_KEYS[:-1]:
        for axis in ("over_objects", "over_lights"):
            at = "lights" if axis == "over_objects" else "objects"
            vals = ", ".join(f"{at} {k}: {_fmt(v, 2)}" for k, v in res["spread"][key][axis].items())
            lines.append(f"- {key} {axis.replace('_', ' ')}: {vals or '—'}")
    p = res.get("pair")
    if p is not None:
        lines.append("")
        if "refused" in p:
            lines.append(
                f"Pair {p['few']} vs {p['many']} objects, {p['lights']} lights: refused: {p['refused']}"
            )
        else:
            lines += [
                f"Pair, {p['few']} against {p['many']} objects under {p['lights']} lights, timed interleaved "
                f"({p['frames']} frames each):",
                "",
                f"| shadows between objects | {p['few']} objects ms | {p['many']} objects ms | ratio | FLIP {p['few']} / {p['many']} |",
                "|---|---:|---:|---:|---|",
                f"| default, still | {p['few_frame_ms']:.1f} | {p['many_frame_ms']:.1f} | {p['ratio']:.2f} | "
                f"{_fmt(p['few_flip'], 4)} / {_fmt(p['many_flip'], 4)} |",
                f"| default, an object moving every frame | {p['few_moving_frame_ms']:.1f} | "
                f"{p['many_moving_frame_ms']:.1f} | {p['moving_ratio']:.2f} | |",
                f'| volumes alone (`field_maps="off"`) | {p["few_volumes_frame_ms"]:.1f} | '
                f"{p['many_volumes_frame_ms']:.1f} | {p['volumes_ratio']:.2f} | "
                f"{_fmt(p['few_volumes_flip'], 4)} / {_fmt(p['many_volumes_flip'], 4)} |",
                "",
                f"Lights mapped by default: {p['few_field_map_lights']} and {p['many_field_map_lights']} of {p['lights']}.",
            ]
    c = res.get("closeup")
    if c is not None:
        lines += [
            "",
            f"Close-up: the {c['objects']} objects under {c['lights']} lights from {CLOSE_CAMERA[0]}, "
            f"{c['width']}x{c['height']}, the defaults (close objects drawn as meshes):",
            "",
            "| shadows between objects | PSNR dB | FLIP | volumes drawn | objects drawn as meshes | draws (meshes') "
            "| frame ms | CPU ms, draws skipped | GPU MiB |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for key, label in (("default", "default"), ("volumes", 'volumes alone (`field_maps="off"`)')):
            v = c[key]
            gpu = v.get("gpu_bytes", {}).get("total")
            lines.append(
                f"| {label} | {_fmt(v['psnr'], 2)} | {_fmt(v['flip'], 4)} | {_fmt(v['volumes'], 0)} | "
                f"{_fmt(v['mesh_objects'], 0)} | {v['draws']} ({v['mesh_draws']}) | {_fmt(v.get('frame_ms'))} | "
                f"{_fmt(v['alone_cpu_ms'], 2)} | "
                f"{_fmt(None if gpu is None else gpu / 2**20)} |"
            )
        parts = c["default"].get("gpu_bytes")
        if parts:
            lines += ["", f"Its GPU memory, MiB: {in_mib(parts)}."]
    cross = res.get("crossover")
    if cross:
        lines += [
            "",
            f"Crossover of the shadows between objects ({CROSSOVER_FRAMES} frames each, the three interleaved; "
            f'`field_maps="auto"` maps every light from {MAPS_FROM} pairs):',
            "",
            "| objects | lights | pairs | volumes ms | maps, still ms | maps, redrawn every frame ms |",
            "|---:|---:|---:|---:|---:|---:|",
        ]
        for r in cross:
            if "refused" in r:
                lines.append(f"| {r['objects']} | {r['lights']} | | | | refused: {r['refused']} |")
                continue
            lines.append(
                f"| {r['objects']} | {r['lights']} | {r['pairs']:,} | {_fmt(r['volumes_ms'])} | "
                f"{_fmt(r['maps_still_ms'])} | {_fmt(r['maps_moving_ms'])} |"
            )
    return "\n".join(lines) + "\n"


def _size(text: str) -> tuple[int, int]:
    w, h = (int(x) for x in text.lower().split("x"))
    return w, h


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lightslab.bench.crowd", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="two crowds x two light counts, small and fast")
    p.add_argument("--out", help="report folder (default bench/results; --quick: a new temporary folder)")
    p.add_argument("--frames", type=int, help="timed frames per scene")
    p.add_argument("--size", type=_size, help="image size WxH")
    args = p.parse_args(argv)
    s = QUICK if args.quick else FULL
    if args.frames:
        s = replace(s, frames=args.frames)
    if args.size:
        s = replace(s, width=args.size[0], height=args.size[1])
    if args.out:
        out = Path(args.out)
    elif args.quick:
        out = Path(tempfile.mkdtemp(prefix="lightslab-crowd-quick-"))
    else:
        out = Path("bench/results")
    res = run_crowd(s)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "crowd.json", json.dumps(res, indent=1).encode())
    text = markdown(res)
    atomic_write(out / "crowd.md", text.encode())
    print(text)
    print(f"wrote {out / 'crowd.json'} and {out / 'crowd.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
