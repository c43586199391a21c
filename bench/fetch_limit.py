"""The hardware limit of the light-field renderer: what its texture fetches alone cost.

The renderer's claim is "close to what the hardware can fetch": per pixel it does a handful
of bilinear lookups in the field atlas and little arithmetic. To put a number on it, every
benchmarked frame is also (1) *counted*: the renderer's own three passes run once with
instrumented copies of their shaders that add every fetch to a per-pixel counter, and (2)
*replayed*: ``shaders/bench_fetch.frag`` makes exactly that many fetches of the same kind at
every pixel, and nothing else, timed like the renderer. The frame time divided by the replay
time is the configuration's distance from the fetch limit.

Counting: every fetch of the renderer's light-field fragment shaders goes through a macro of
``shaders/lf_fetch.glsl`` (one per kind of fetch, and ``LF_COUNT_INVOCATION()`` at the top of
each pass's ``main``), which is the plain call in the renderer's programs. ``FetchCounter``
compiles the same files with ``BENCH_COUNT_FETCHES`` set, at ``#version 430 core`` (a shader
storage buffer), so the macros come from ``shaders/bench_count.glsl``: each adds one to a
counter of its pixel, pass and kind (``atomicAdd``), then fetches. The occlusion and lighting
passes declare ``layout(early_fragment_tests)`` there: their depth and stencil tests (receiver
behind the volume's face; a surface at the pixel, of the draw's lighting class) then cull
before the shader runs, as the plain shaders allow, so only fragments that do work are counted
(a storage write would otherwise force late tests). The counts follow the shaders as they
change; a fetch outside the macros is a test failure (``tests/gl/test_shaders.py``), and the bench
records any it finds in the counting programs as ``uncounted_fetch_calls``.

The counts are the fetches whose results the renderer uses. llvmpipe runs both sides of
every branch for a whole SIMD group (only loops end early), so it executes more than that:
the ratio to the limit includes that cost.

What the sources do per fragment (read from lf_eye.glsl / lf_light.glsl / lf_fields.glsl, default options:
depth correction, normal field, soft shadows, shadows between objects):

- G-buffer pass, per proxy fragment (every k-DOP covering the pixel: ``gl_FragDepth`` rules
  out early z): 0 fetches outside the slab window; 4 geometry fetches for the candidate
  depths; a hit adds 4 (re-aimed at their mean depth), 4 more unless the re-aimed samples
  agree with that depth (a fixed-point step), possibly 4 more (the nearest layer), and up to
  4 ambient fetches: up to 20 in all.
- Occlusion pass, per (light, occluder) shadow-volume fragment in front of a receiver
  (volumes of each occluder's k-DOP, core/hull.py): 1 texelFetch (G-buffer position), then on
  a receiver whose segment meets the box 1 geometry fetch of the union tile, and where the
  union is non-empty 4 candidate fetches (4 more when the first surface lies at the light: the lookup from P's end) and,
  when a candidate lies before P, 4 re-aimed ones (4 more for a fixed-point step).
- Lighting pass, per pixel with a surface: 3 texelFetch (G-buffer), 1 texelFetch per 4 lights (visibility),
  and per light facing P the self-shadow lookup: 4 candidate fetches, 4 more when a
  candidate lies before P; none for the objects that cannot shadow themselves, whose pixels a
  draw without the lookup lights (the G-buffer pass sorts them by stencil value, no fetch).
  The paper's diffuse field adds ambient fetches along the light ray; plain interpolation has
  no re-aim but 4 more fetches for soft shadows.

The replay reads the renderer's own atlas textures (same arrays, same formats, same size)
and a screen-sized RGBA32F texture for the nearest fetches; addresses follow the renderer's
pattern (groups of four neighbouring tiles, coherent between neighbouring pixels; see the
shader). It reads its per-pixel counts with one texelFetch more per pixel than the renderer.
It is one full-screen pass, so it also leaves out the renderer's pass and draw overheads.
It is not a tight floor, though, and errs in the renderer's favour: llvmpipe runs the first
pass of each of its loops at every pixel, so a pixel whose count of a kind is zero still pays
one fetch of that kind.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import moderngl
import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.shaders import DEFINES_NAME, Preprocessed, ShaderCache

__all__ = [
    "COUNTING_VERSION",
    "FETCH_KINDS",
    "FETCH_MACRO_FILES",
    "PASSES",
    "FetchCountUnavailable",
    "FetchCounter",
    "FetchCounts",
    "FetchLimit",
    "LoadProbe",
    "count_fetches",
    "counting_defines",
    "uncounted_fetches",
]

PASSES = ("gbuffer", "occlude", "shade")
"""The light-field renderer's fragment passes, in the order of their ``LF_PASS_INDEX``."""
FETCH_KINDS = ("geometry", "ambient", "screen", "invocations", "vq_index", "vq_union")
"""Counters per pixel and pass: bilinear fetches of the geometry array (RGBA16 atlas, or the
VQ geometry codebook), bilinear fetches of the ambient array (RGBA16 atlas or codebook),
nearest fetches of screen-sized textures (G-buffer, visibility), fragment-shader invocations,
and with VQ fields nearest fetches of the R32UI block-index array and bilinear fetches of the
R8 union array (the kind indices of ``shaders/bench_count.glsl``)."""
COUNTING_VERSION = "430 core"
"""GLSL version of the counting programs: shader storage buffers and ``atomicAdd`` on them."""
FETCH_MACRO_FILES = ("lf_fetch.glsl", "bench_count.glsl")
"""The only files whose fetches are not light-field fetches to count: the macros' own."""
_KINDS = len(FETCH_KINDS)
_BINDING = 5

# A fetch call (texture, textureLod, texelFetch, ... but not the size and level queries).
_FETCH_CALL_RE = re.compile(r"\b(texelFetch\w*|texture(?!Size|QueryLevels|QueryLod|Samples)\w*)\s*\(")
_COMMENT_RE = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)


class FetchCountUnavailable(LightslabError):
    """The device cannot run the counting programs (no OpenGL 4.3)."""


def counting_defines(width: int, height: int) -> dict[str, int]:
    """Defines of the counting programs (see ``shaders/bench_count.glsl``)."""
    return {
        "BENCH_COUNT_FETCHES": 1,
        "BENCH_WIDTH": int(width),
        "BENCH_HEIGHT": int(height),
        "BENCH_PASSES": len(PASSES),
        "BENCH_KINDS": _KINDS,
        "BENCH_BINDING": _BINDING,
    }


def uncounted_fetches(pre: Preprocessed) -> dict[str, int]:
    """File -> fetch calls (comments aside) of a preprocessed stage outside the fetch macros'
    own files: fetches a counting program would not count."""
    by_file: dict[str, list[str]] = {}
    for name, _, line in pre.file_lines():
        if name not in FETCH_MACRO_FILES and name != DEFINES_NAME:
            by_file.setdefault(name, []).append(line)
    found = {
        name: len(_FETCH_CALL_RE.findall(_COMMENT_RE.sub("", "\n".join(lines))))
        for name, lines in by_file.items()
    }
    return {name: n for name, n in found.items() if n}


@dataclass
class FetchCounts:
    """Per-pixel fetch counters of one frame, in GL order (row 0 at the bottom)."""

    counts: np.ndarray
    """(H, W, 3 passes, len(FETCH_KINDS)) uint32: see PASSES and FETCH_KINDS."""
    uncounted: dict[str, int] = field(default_factory=dict)
    """File -> fetch calls the counting programs make outside the macros (not counted)."""

    @property
    def per_pixel(self) -> np.ndarray:
        """(H, W, kinds) uint32 over all passes (kinds in FETCH_KINDS order)."""
        return self.counts.sum(axis=2, dtype=np.uint64).astype(np.uint32)

    def replay_counts(self) -> np.ndarray:
        """(H, W, 4) uint32 for ``bench_fetch.frag``: geometry, ambient, screen, and
        vq_index | vq_union << 16."""
        t = self.per_pixel
        out = np.empty(t.shape[:2] + (4,), dtype=np.uint32)
        out[..., 0], out[..., 1], out[..., 2] = t[..., 0], t[..., 1], t[..., 2]
        out[..., 3] = np.minimum(t[..., 4], 0xFFFF) | (np.minimum(t[..., 5], 0xFFFF) << 16)
        return out

    def summary(self) -> dict[str, Any]:
        """Means per pixel (all pixels, and pixels where the G-buffer pass ran), maxima, per pass."""
        c = self.counts.astype(np.float64)
        total = c.sum(axis=2)
        covered = c[:, :, 0, 3] > 0
        atlas = total[..., 0] + total[..., 1] + total[..., 5]
        out: dict[str, Any] = {
            "pixels": int(total.shape[0] * total.shape[1]),
            "covered_pixels": int(covered.sum()),
            "atlas_fetches_per_pixel": float(atlas.mean()),
            "atlas_fetches_per_covered_pixel": float(atlas[covered].mean()) if covered.any() else 0.0,
            "atlas_fetches_max": int(atlas.max()),
            "uncounted_fetch_calls": dict(self.uncounted),
            "per_pass": {},
        }
        for kind in (0, 1, 2, 4, 5):
            out[f"{FETCH_KINDS[kind]}_per_pixel"] = float(total[..., kind].mean())
        for p, name in enumerate(PASSES):
            out["per_pass"][name] = {FETCH_KINDS[k]: float(c[:, :, p, k].mean()) for k in range(_KINDS)}
        return out


class FetchCounter:
    """Counts the fetches of light-field frames; the counting programs are compiled once per
    (options, scene features) and reused for every frame counted with this counter."""

    def __init__(self, ctx: moderngl.Context, width: int, height: int) -> None:
        if ctx.version_code < 430:
            got = ctx.info.get("GL_VERSION", str(ctx.version_code))
            raise FetchCountUnavailable(
                f"fetch counting needs OpenGL 4.3 (shader storage buffers), this device has {got}: "
                "no fetch counts and no fetch limit on it"
            )
        self.ctx = ctx
        self.width = int(width)
        self.height = int(height)
        self.cache = ShaderCache(ctx, defines=counting_defines(width, height), version=COUNTING_VERSION)
        self._buf = ctx.buffer(reserve=self.width * self.height * len(PASSES) * _KINDS * 4)
        self._color = ctx.texture((self.width, self.height), 4, dtype="f4")
        self._depth = ctx.depth_texture((self.width, self.height))
        self._fbo = ctx.framebuffer([self._color], self._depth)

    def count(self, renderer: Any, scene: Any) -> FetchCounts:
        """Render one frame of ``scene`` with ``renderer`` (a LightFieldRenderer) through the
        counting programs: the renderer's shader cache is swapped for this counter's (the same
        requests, compiled with the counting defines) during the frame and put back afterwards."""
        original = renderer.shaders
        try:
            self._buf.clear()
            self._buf.bind_to_storage_buffer(_BINDING)
            renderer.shaders = self.cache
            renderer.render_to(scene, self._fbo, self.width, self.height)
            self.ctx.finish()
            raw = self._buf.read()
        finally:
            renderer.shaders = original
        shape = (self.height, self.width, len(PASSES), _KINDS)
        counts = np.frombuffer(raw, dtype=np.uint32).reshape(shape).copy()
        return FetchCounts(counts=counts, uncounted=self.uncounted())

    def uncounted(self) -> dict[str, int]:
        """File -> fetch calls outside the macros in the counting programs' fragment stages
        (vertex stages fetch per vertex, not per pixel)."""
        out: dict[str, int] = {}
        for stages in self.cache.preprocessed():
            if "fragment_shader" in stages:
                for name, n in uncounted_fetches(stages["fragment_shader"]).items():
                    out[name] = max(out.get(name, 0), n)
        return out

    def detach(self, renderer: Any) -> None:
        """Drop (and release) the renderer's vertex arrays of counting programs, so that a
        program created after ``release`` cannot inherit one by its GL name."""
        glos = {p.glo for p in self.cache.compiled()}
        renderer.forget_programs(glos)

    def release(self) -> None:

        bind_default_framebuffer(self.ctx)
        self._fbo.release()
        self._color.release()
        self._depth.release()
        self._buf.release()
        self.cache.release()


def count_fetches(renderer: Any, scene: Any, width: int, height: int) -> FetchCounts:
    """Counters of one frame (a one-off ``FetchCounter``; reuse one to count many frames)."""
    counter = FetchCounter(renderer.ctx, width, height)
    try:
        return counter.count(renderer, scene)
    finally:
        counter.detach(renderer)
        counter.release()


class FetchLimit:
    """``shaders/bench_fetch.frag``: replays a frame's per-pixel fetch counts, nothing else."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.cache = ShaderCache(ctx)
        self.program = self.cache.program("fullscreen_triangle.vert", "bench_fetch.frag")
        self.vao = ctx.vertex_array(self.program, [])
        self._screen: moderngl.Texture | None = None
        self._target: tuple[moderngl.Framebuffer, moderngl.Texture] | None = None
        self._size = (0, 0)
        self._counts: moderngl.Texture | None = None
        # Stand-ins for the VQ arrays when the fields are uncompressed (their counts are 0).
        self._dummy_index = ctx.texture_array((1, 1, 1), 1, np.zeros(1, np.uint32).tobytes(), dtype="u4")
        self._dummy_index.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._dummy_union = ctx.texture_array((1, 1, 1), 1, np.zeros(1, np.uint8).tobytes(), dtype="f1")
        self._arrays: tuple = ()
        self._fbo: moderngl.Framebuffer | None = None
        self._size_drawn = (0, 0)

    def _resources(self, width: int, height: int) -> moderngl.Framebuffer:
        if self._size != (width, height):
            self._release_sized()
            rng = np.random.default_rng(7)
            data = rng.random((height, width, 4), dtype=np.float32)
            self._screen = self.ctx.texture((width, height), 4, data.tobytes(), dtype="f4")
            self._screen.filter = (moderngl.NEAREST, moderngl.NEAREST)
            color = self.ctx.texture((width, height), 4, dtype="f4")
            self._target = (self.ctx.framebuffer([color]), color)
            self._size = (width, height)
        assert self._target is not None
        return self._target[0]

    def bind(
        self,
        counts: FetchCounts,
        ambient: moderngl.TextureArray,
        geometry: moderngl.TextureArray,
        *,
        tile: int,
        step: float = 0.25,
        index: moderngl.TextureArray | None = None,
        union: moderngl.TextureArray | None = None,
    ) -> None:
        """Upload a frame's counts and choose the arrays to read: the renderer's own atlas
        (``renderer.atlas.ambient`` / ``.geometry``, and with VQ fields ``.index`` / ``.union``);
        ``tile``: focal-plane texels per tile side (N_st of the scene's finest object);
        ``step``: focal-plane texels per pixel."""
        self.unbind()
        height, width = counts.counts.shape[:2]
        self._fbo = self._resources(width, height)
        replay = np.ascontiguousarray(counts.replay_counts())
        self._counts = self.ctx.texture((width, height), 4, replay.tobytes(), dtype="u4")
        self._counts.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._arrays = (ambient, geometry, index or self._dummy_index, union or self._dummy_union)
        w, h, layers = ambient.size
        prog = self.program
        prog["u_atlas"].value = (float(w), float(h), float(layers))
        prog["u_tile"].value = float(max(tile, 4))
        prog["u_step"].value = float(step)
        prog["u_layer"].value = 0.0
        names = ("u_ambient", "u_geometry", "u_index", "u_union", "u_screen", "u_counts")
        for unit, name in enumerate(names):
            if name in prog:
                prog[name].value = unit
        self._size_drawn = (width, height)

    def draw(self) -> None:
        """One replayed frame (not synchronised: time it between ``ctx.finish()`` calls).

        Rebinds its textures and state every time: the renderer timed in between changes both.
        """
        if self._counts is None:
            raise RuntimeError("FetchLimit.draw before bind")
        for unit, tex in enumerate((*self._arrays, self._screen, self._counts)):
            tex.use(unit)
        self.ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self._fbo.use()
        self.ctx.viewport = (0, 0, *self._size_drawn)
        self.vao.render(moderngl.TRIANGLES, vertices=3)

    def unbind(self) -> None:
        if self._counts is not None:
            self._counts.release()
            self._counts = None

    def _release_sized(self) -> None:

        if self._target is not None:
            bind_default_framebuffer(self.ctx)
            self._target[0].release()
            self._target[1].release()
            self._target = None
        if self._screen is not None:
            self._screen.release()
            self._screen = None
        self._size = (0, 0)

    def release(self) -> None:
        self.unbind()
        self._release_sized()
        self._dummy_index.release()
        self._dummy_union.release()
        self.vao.release()
        self.cache.release()


class LoadProbe:
    """A fixed fetch-only workload timed beside every measurement: a yardstick for the load.

    On a machine shared with other work the same frame takes two to four times longer when
    the other processes are busy, which would make configurations measured minutes apart
    incomparable. Every measured frame is therefore paired with a frame of this probe (same
    interleaved loop); a configuration's cost relative to the probe cancels the load, and the
    report turns it back into milliseconds at the run's median probe time.
    """

    COUNTS = (4, 1, 1)
    """Geometry, ambient and screen fetches per pixel."""

    def __init__(self, ctx: moderngl.Context, width: int, height: int) -> None:
        self.ctx = ctx
        rng = np.random.default_rng(11)
        size = (1024, 1024, 1)
        self.geometry = ctx.texture_array(
            size, 4, rng.integers(0, 65535, (1024, 1024, 4), dtype=np.uint16).tobytes(), dtype="nu2"
        )
        self.ambient = ctx.texture_array(
            size, 4, rng.integers(0, 255, (1024, 1024, 4), dtype=np.uint8).tobytes(), dtype="f1"
        )
        for tex in (self.ambient, self.geometry):
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        counts = np.zeros((height, width, 3, _KINDS), dtype=np.uint32)
        counts[:, :, 0, :3] = self.COUNTS
        self.limit = FetchLimit(ctx)
        self.limit.bind(FetchCounts(counts=counts), self.ambient, self.geometry, tile=64)

    def draw(self) -> None:
        self.limit.draw()

    def release(self) -> None:
        self.limit.release()
        self.ambient.release()
        self.geometry.release()
