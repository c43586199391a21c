"""The drawing of the viewer (``FrameDrawing``, a base class of ``app.Viewer``): render
targets, the per-frame render, the blit to the window, screenshots and frame statistics.

Each view (the main image, and the second one of a comparison) is a ``Slot``: the renderers'
``render_to`` draws into a float target that is swapped in only when the frame succeeded, so
a renderer failing (a shader that does not compile during development) leaves the last good
frame on screen. A slot whose frame key (state version, renderer, size, debug output) has not
changed is not rendered again. The exact renderer's slot shows CPU images from the background
worker, at growing resolution. ``blit.frag`` shows the slots on the window with the sRGB
encode of docs/SCENE.md §2.

Frame time is measured without waiting for the GPU (``render.frame_timer.FrameTimer``: the
submission's wall time at once, the GPU time by a timer query read frames later), and
GPU-synchronously in a benchmark run (``stats_out``; ``gl.gpu_timer``: ``ctx.finish()`` before
and after).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
from PIL import Image

from lightslab.core.scene import Scene
from lightslab.gl.context import bind_default_framebuffer, gl_description, gpu_timer
from lightslab.gl.resources import image_target
from lightslab.gl.shaders import FULLSCREEN_VERTEX, ShaderError
from lightslab.image.imageio import atomic_write, srgb_encode
from lightslab.render.frame_timer import FrameTimer
from lightslab.viewer.background import ExactJob, ExactResult, HeatJob, HeatResult

__all__ = ["GPU_RECOUNT_S", "IDLE_REFINE_SECONDS", "MIN_ADAPTIVE_SCALE", "FrameDrawing", "Slot"]

MIN_ADAPTIVE_SCALE = 0.35
"""Lowest resolution scale the adaptive mode uses while the scene changes."""
IDLE_REFINE_SECONDS = 0.3
"""After this long without a change, a frame drawn at a reduced scale is redrawn in full."""
GPU_RECOUNT_S = 1.0
"""After this long without a change, the stats panel's GPU memory is counted again (when
what the light-field renderer allocates may have changed)."""


class _Target:
    """A float RGBA colour texture with a depth renderbuffer: what ``render_to`` draws into."""

    def __init__(self, ctx: Any, width: int, height: int) -> None:

        self.size = (width, height)
        self.fbo, self.color, self.depth = image_target(
            ctx,
            width,
            height,
            f"the viewer's {width}x{height} frame",
            "; make the window smaller",
            depth_texture=False,
        )

    def read(self) -> np.ndarray:
        w, h = self.size
        data = np.frombuffer(self.fbo.read(components=3, dtype="f4"), dtype=np.float32)
        return np.ascontiguousarray(data.reshape(h, w, 3)[::-1])

    def release(self) -> None:
        self.fbo.release()
        self.color.release()
        self.depth.release()


@dataclass
class Slot:
    """One view of the window (the main image, or the second one of a comparison)."""

    front: _Target | None = None
    """Last good GL render (shown)."""
    back: _Target | None = None
    """Where the next GL render goes; swapped with front on success."""
    image: Any = None
    """Texture of the last exact (CPU) image, when this slot shows the exact renderer."""
    image_key: object = None
    image_divisor: int = 0
    key: object = None
    """Frame key of what the slot shows (None: nothing yet)."""
    renderer: str = ""
    changed_at: float = 0.0

    def texture(self) -> Any:
        if self.renderer == "exact":
            return self.image
        return self.front.color if self.front is not None else None

    def release(self) -> None:
        for t in (self.front, self.back):
            if t is not None:
                t.release()
        if self.image is not None:
            self.image.release()
        self.front = self.back = self.image = None


class FrameDrawing:
    """Rendering, blit, screenshots and statistics of ``Viewer`` (the attributes annotated
    here are set up there)."""

    ctx: Any
    state: Any
    options: Any
    lf: Any
    raster: Any
    shaders: Any
    worker: Any
    frame: int
    fb_size: tuple[int, int]
    gui_seconds: float
    shader_stamp: tuple
    shader_blocked: tuple | None

    def __init__(self) -> None:
        super().__init__()
        self.slots = {"a": Slot(), "b": Slot()}
        """The main view, and the second one of a comparison."""
        self.heat: dict[str, Any] | None = None
        """The last FLIP heat map: its frame key, texture, mean, label and seconds."""
        self.shader_error: str | None = None
        """The message of the shader that does not compile (None: all compile)."""
        self.frame_times: deque[float] = deque(maxlen=240)
        self.render_times: deque[float] = deque(maxlen=240)
        self.gpu_times: deque[float] = deque(maxlen=240)
        self.frame_log: list[dict] = []
        """Per-frame timings, kept when ``options.stats_out`` is set."""
        self._blit_vao: Any = None
        self._blit_prog: Any = None
        self._last_frame_t: float | None = None
        self._rendered_this_frame: dict[str, Any] = {}
        self._pending_screens: list[tuple[str, bool]] = []
        self._dyn_scale = 1.0
        self._last_change = time.perf_counter()
        self._last_version: object = None
        self._gpu_memory: tuple[tuple, dict[str, int]] | None = None
        """(what the light-field renderer held, its GPU bytes by part) at the last count
        (``gpu_total``)."""

    def release_frames(self) -> None:
        """Free the render targets, images and the blit's vertex array."""
        for slot in self.slots.values():
            slot.release()
        if self.heat is not None and self.heat.get("texture") is not None:
            self.heat["texture"].release()
        if self._blit_vao is not None:
            self._blit_vao.release()

    def seconds_since_change(self) -> float:
        """Seconds since the state last changed (what the renderers draw)."""
        return time.perf_counter() - self._last_change

    def poll_worker(self) -> None:
        """Take the exact images and heat maps the background worker finished."""
        if self.worker is None:
            return
        for r in self.worker.poll():
            if isinstance(r, tuple) and r[0] == "error":
                self.state.log("error", r[1])
                continue

            if isinstance(r, ExactResult):
                for slot in self.slots.values():
                    if slot.renderer == "exact" and slot.key == r.key:
                        self._upload_image(slot, r.image)
                        slot.image_key, slot.image_divisor = r.key, r.divisor
                if r.divisor == 1:
                    self.render_times.append(r.seconds)
            elif isinstance(r, HeatResult):
                if self.heat is not None and self.heat.get("texture") is not None:
                    self.heat["texture"].release()
                tex = self._image_texture(r.heat_rgb)
                self.heat = {
                    "key": r.key,
                    "texture": tex,
                    "mean": r.mean_flip,
                    "label": r.label,
                    "seconds": r.seconds,
                }
                self.state.log(
                    "info", f"FLIP of {r.label} vs exact: mean {r.mean_flip:.4f} ({r.seconds:.1f} s)"
                )

    def _image_texture(self, image: np.ndarray) -> Any:

        h, w = image.shape[:2]
        data = np.ascontiguousarray(image[::-1], dtype=np.float32)
        tex = self.ctx.texture((w, h), 3, data.tobytes(), dtype="f4")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return tex

    def _upload_image(self, slot: Slot, image: np.ndarray) -> None:
        if slot.image is not None:
            slot.image.release()
        slot.image = self._image_texture(image)

    def _lf_options_key(self) -> tuple:
        v = self.state.view
        return (v.debug, v.debug_light, v.mesh_closeups, v.mesh_thin_parts, v.mesh_shadows, v.field_maps,
                v.field_map_mib)  # fmt: skip

    def frame_key(self, renderer: str, size: tuple[int, int]) -> tuple:
        """Everything a frame depends on: an unchanged key is not rendered again."""
        st = self.state
        return (st.version, renderer, size, self._lf_options_key() if renderer == "lightfield" else None)

    def render_scale(self, changing: bool) -> float:
        v = self.state.view
        base = min(max(float(v.render_scale), 0.1), 1.0)
        if not v.adaptive or not changing:
            return base
        return min(base, self._dyn_scale)

    def _adapt(self, seconds: float, scale: float) -> None:
        """Next interactive scale from the last render time: a bounded step toward the scale
        that would meet ``target_ms`` if the cost went with the pixel count. Part of a frame's
        cost does not (per-object work), so the step is bounded and the scale never drops
        below ``MIN_ADAPTIVE_SCALE``, where a lower resolution would only blur."""
        target = max(self.state.view.target_ms, 1.0) / 1000.0
        if seconds <= 0:
            return
        step = min(max(math.sqrt(target / seconds), 0.8), 1.15)
        self._dyn_scale = min(1.0, max(MIN_ADAPTIVE_SCALE, scale * step))

    def slot_rects(self) -> dict[str, tuple[int, int, int, int]]:
        """(x, y, w, h) in framebuffer pixels of each slot the view shows: "a" alone, or "a"
        and "b" side by side or both over the whole window (the split slider's)."""
        w, h = self.fb_size
        compare = self.state.view.compare
        if compare == "side":
            return {"a": (0, 0, w // 2, h), "b": (w // 2, 0, w - w // 2, h)}
        if compare == "split":
            return {"a": (0, 0, w, h), "b": (0, 0, w, h)}
        return {"a": (0, 0, w, h)}

    def custom_background(self) -> None:
        """Runner callback before the GUI is drawn: render the views and show them."""
        w, h = self.fb_size
        st = self.state
        view = st.view
        now = time.perf_counter()
        if st.version != self._last_version:
            self._last_version = st.version
            self._last_change = now
        changing = now - self._last_change < IDLE_REFINE_SECONDS
        scale = self.render_scale(changing)
        rects = self.slot_rects()
        scene = st.display_scene()
        self._rendered_this_frame = {}
        renderers = {"a": view.renderer, "b": view.compare_renderer}
        for name, rect in rects.items():
            rw, rh = max(1, int(round(rect[2] * scale))), max(1, int(round(rect[3] * scale)))
            self.render_slot(self.slots[name], renderers[name], scene, rw, rh, scale)
        self._blit(rects)
        for path, _ in [s for s in self._pending_screens if not s[1]]:
            self._save_screen(path, (0, 0, w, h))
        self._pending_screens = [s for s in self._pending_screens if s[1]]
        self._frame_stats(now, time.perf_counter() - now)

    def render_slot(self, slot: Slot, renderer: str, scene: Scene, rw: int, rh: int, scale: float) -> None:
        """Draw ``scene`` with ``renderer`` into ``slot`` at rw x rh, unless the slot already
        shows that frame; the exact renderer is handed to the background worker."""
        if renderer == "lightfield" and self.lf is None:
            renderer = "raster"
        key = self.frame_key(renderer, (rw, rh))
        if slot.key == key and slot.renderer == renderer:
            return
        if renderer == "exact":
            if slot.renderer != "exact" or slot.key != key:
                # a copy: the GUI thread edits the document's dataclasses in place
                self.worker.submit_exact(ExactJob(key, scene.copy(), rw, rh))
                slot.key, slot.renderer = key, "exact"
            return
        if self.shader_blocked is not None and self.shader_blocked == self.shader_stamp:
            return  # the shaders on disk do not compile: keep the last good frame
        if slot.back is None or slot.back.size != (rw, rh):
            if slot.back is not None:
                self._unbind()
                slot.back.release()
                slot.back = None  # (until the new one is made: the device may refuse it)
            slot.back = _Target(self.ctx, rw, rh)
        try:
            with self._frame_clock(renderer) as t:
                if renderer == "lightfield":
                    self.lf.options.debug = self.state.view.debug
                    last = max(len(scene.lights) - 1, 0)  # (the light shown may have been removed)
                    self.lf.options.debug_light = min(int(self.state.view.debug_light), last)
                    self.lf.options.mesh_closeups = bool(self.state.view.mesh_closeups)
                    self.lf.options.mesh_thin_parts = bool(self.state.view.mesh_thin_parts)
                    self.lf.options.mesh_shadows = bool(self.state.view.mesh_shadows)
                    self.lf.options.field_maps = str(self.state.view.field_maps)
                    cap = self.state.view.field_map_mib
                    self.lf.options.field_map_mib = None if cap == 0 else cap  # (checked by the renderer)
                    self.lf.render_to(scene, slot.back.fbo, rw, rh)
                else:
                    self.raster.render_to(scene, slot.back.fbo, rw, rh)
        except ShaderError as exc:
            self.shader_blocked = self.shader_stamp
            if self.shader_error != str(exc):
                self.state.log("error", f"shader error (showing the last good frame): {exc}")
            self.shader_error = str(exc)
            return
        self.shader_error = None
        slot.front, slot.back = slot.back, slot.front
        slot.key, slot.renderer = key, renderer
        gpu = getattr(t, "gpu_seconds", None)
        for _, seconds in self.frame_timer.poll() if self.options.stats_out is None else ():
            gpu = seconds  # (an earlier frame's, frames late: FrameTimer)
        self._rendered_this_frame[renderer] = (t.seconds, gpu, rw, rh)
        self.render_times.append(t.seconds)
        if gpu is not None:
            self.gpu_times.append(gpu)
        self._adapt(max(t.seconds, gpu or 0.0), scale)

    @property
    def frame_timer(self) -> FrameTimer:
        """The asynchronous frame timer of the interactive viewer (made on first use)."""
        timer = self.__dict__.get("_frame_timer")
        if timer is None or timer.ctx is not self.ctx:
            timer = self.__dict__["_frame_timer"] = FrameTimer(self.ctx)
        return timer

    def _frame_clock(self, renderer: str):
        """Interactive: the frame's submission time now and its GPU time frames later, so the
        CPU never waits for the GPU (``FrameTimer``). With ``stats_out`` (a benchmark run)
        GPU-synchronous (``gl.gpu_timer``), so each recorded frame time is complete."""
        if self.options.stats_out is not None:
            return gpu_timer(self.ctx)
        return self.frame_timer.measure(renderer)

    def _unbind(self) -> None:

        bind_default_framebuffer(self.ctx)

    def _blit_program(self) -> Any:

        prog, err = self.shaders.try_program(FULLSCREEN_VERTEX, "blit.frag")
        if err is not None and self.shader_error != str(err):
            self.shader_error = str(err)
            self.state.log("error", f"shader error in blit.frag: {err}")
        if prog is not None and prog is not self._blit_prog:
            if self._blit_vao is not None:
                self._blit_vao.release()
            self._blit_vao = self.ctx.vertex_array(prog, [])
            self._blit_prog = prog
        return prog

    def _blit(self, rects: dict[str, tuple[int, int, int, int]]) -> None:

        ctx = self.ctx
        w, h = self.fb_size
        screen = ctx.screen
        screen.use()
        ctx.viewport = (0, 0, w, h)
        bg = self.state.scene.background

        prog = self._blit_program()
        a = self.slots["a"].texture()
        if prog is None or a is None:  # nothing to show yet: the background colour
            enc = [float(c) for c in srgb_encode(np.clip(np.asarray(bg, dtype=np.float64), 0, 1))]
            ctx.clear(enc[0], enc[1], enc[2], 1.0)
            return
        # No clear otherwise: the passes below cover every pixel, and on a software GL a
        # full-window clear costs as much as the blit itself.
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        view = self.state.view
        heat_tex = None
        if view.heat_map and self.heat is not None and self.heat["key"] == self.slots["a"].key:
            heat_tex = self.heat["texture"]
        a_encoded = heat_tex is not None
        if heat_tex is not None:
            a = heat_tex
        passes: list[tuple[tuple[int, int, int, int], Any, bool, Any, int]] = []
        if view.compare == "split":
            b = self.slots["b"].texture() or a
            passes.append((rects["a"], a, a_encoded, b, int(round(view.split * w))))
        elif view.compare == "side":
            b = self.slots["b"].texture() or a
            passes.append((rects["a"], a, a_encoded, a, -1))
            passes.append((rects["b"], b, False, b, -1))
        else:
            passes.append((rects["a"], a, a_encoded, a, -1))
        for rect, ta, ta_enc, tb, split in passes:
            for tex in (ta, tb):
                same = tex.size == (rect[2], rect[3])
                f = moderngl.NEAREST if same else moderngl.LINEAR
                tex.filter = (f, f)
            ta.use(0)
            tb.use(1)
            prog["u_a"].value = 0
            if "u_b" in prog:
                prog["u_b"].value = 1
            prog["u_a_encoded"].value = bool(ta_enc)
            if "u_b_encoded" in prog:
                prog["u_b_encoded"].value = False
            prog["u_split_px"].value = int(split)
            # moderngl viewports are bottom-left based; our rects are top-left based (same rows here)
            ctx.viewport = (rect[0], h - rect[1] - rect[3], rect[2], rect[3])
            self._blit_vao.render(moderngl.TRIANGLES, vertices=3)
        ctx.viewport = (0, 0, w, h)

    def request_screenshot(self, path: str | os.PathLike[str] | None, gui: bool = False) -> None:
        """Save the next frame as PNG: the 3D view only, or with the panels (``gui``)."""
        if path is None:
            path = Path.cwd() / time.strftime("lightslab-%Y%m%d-%H%M%S.png")
        self._pending_screens.append((str(path), gui))

    def before_swap(self) -> None:
        """Runner callback after the panels are drawn: the screenshots with the panels."""
        shots = [s for s in self._pending_screens if s[1]]
        self._pending_screens = [s for s in self._pending_screens if not s[1]]
        w, h = self.fb_size
        for path, _ in shots:
            self._save_screen(path, (0, 0, w, h))

    def _save_screen(self, path: str, rect: tuple[int, int, int, int]) -> None:
        """Read the window's back buffer (what is about to be shown) and write it as PNG.

        Through a copy into a framebuffer of its own: moderngl's read of the window's
        framebuffer selects a colour attachment it does not have, which reads the right pixels
        but leaves GL_INVALID_OPERATION for the next check (``check_made``) to find."""
        x, y, w, h = rect
        W, H = self.fb_size
        copy = self.ctx.simple_framebuffer((W, H), components=4)
        try:
            self.ctx.copy_framebuffer(copy, self.ctx.screen)
            data = copy.read(viewport=(x, H - y - h, w, h), components=3, alignment=1)
        finally:
            self._unbind()
            copy.color_attachments[0].release()
            copy.release()
        img = np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1]
        pil = Image.fromarray(np.ascontiguousarray(img))
        atomic_write(Path(path), lambda fh: pil.save(fh, format="PNG"))
        self.state.log("info", f"screenshot {path}")
        print(f"viewer: screenshot {path}", file=sys.stderr)

    def _frame_stats(self, now: float, background_seconds: float) -> None:
        if self._last_frame_t is not None:
            self.frame_times.append(now - self._last_frame_t)
        self._last_frame_t = now
        if self.options.stats_out is not None:
            rec: dict[str, Any] = {
                "frame": self.frame,
                "t": now,
                "gui_seconds": self.gui_seconds,
                "background_seconds": background_seconds,
            }
            for name, (sec, gpu, rw, rh) in self._rendered_this_frame.items():
                rec[name] = {"seconds": sec, "gpu_seconds": gpu, "width": rw, "height": rh}
            self.frame_log.append(rec)

    def write_stats(self, path: str) -> None:
        """Write the per-frame timings as JSON (``bench/viewer_fps.py`` reads them)."""
        out = {
            "gl": gl_description(self.ctx) if self.ctx is not None else None,
            "window": list(self.fb_size),
            "frames": self.frame_log,
            "field_bytes": self.stats()["field_bytes"],
        }
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(out, indent=1))

    def stats(self) -> dict[str, Any]:
        """Figures for the stats panel: frame and render times, fps, field bytes, rays."""
        ft = list(self.frame_times)[-30:]
        rt = list(self.render_times)[-30:]
        scene = self.state.display_scene()
        slot = self.slots["a"]
        size = slot.front.size if (slot.front is not None and slot.renderer != "exact") else self.fb_size
        pixels = size[0] * size[1]
        parts = self.gpu_parts()
        return {
            "frame_ms": 1000 * float(np.mean(ft)) if ft else None,
            "fps": 1.0 / float(np.mean(ft)) if ft and np.mean(ft) > 0 else None,
            "render_ms": 1000 * float(np.median(rt)) if rt else None,
            "gpu_ms": 1000 * float(np.median(list(self.gpu_times)[-30:])) if self.gpu_times else None,
            "field_bytes": int(self.lf.atlas.gpu_bytes) if self.lf is not None else 0,  # (shared fields once)
            "gpu_bytes": None if parts is None else parts["total"],
            "field_map_bytes": 0 if parts is None else parts.get("field_maps", 0),
            "eye_rays": pixels,
            "shadow_rays": pixels * len(scene.lights),
            "size": size,
        }

    def gpu_total(self) -> int | None:
        """The light-field renderer's GPU memory (``LightFieldRenderer.gpu_bytes``), counted
        again once the view has been still for ``GPU_RECOUNT_S`` after what the renderer
        allocates may have changed (``gpu_layout``): the count walks the renderer, tens of ms
        for a crowd, so not while the view moves. None before the light field has drawn."""
        parts = self.gpu_parts()
        return None if parts is None else parts["total"]

    def gpu_parts(self) -> dict[str, int] | None:
        """``gpu_total``'s count by part (``LightFieldRenderer.gpu_bytes``)."""
        lf = self.lf
        layout = None if lf is None else lf.gpu_layout()
        if layout is None:
            return None
        key = (id(lf), layout)
        kept = self._gpu_memory
        if kept is None or (kept[0] != key and self.seconds_since_change() >= GPU_RECOUNT_S):
            kept = self._gpu_memory = (key, {k: int(v) for k, v in lf.gpu_bytes().items()})
        return kept[1]

    def compute_heat_map(self) -> None:
        """FLIP of the main renderer's current frame against the exact image, in the worker."""

        slot = self.slots["a"]
        if slot.renderer == "exact" or slot.front is None:
            self.state.log(
                "warning",
                "the heat map compares the light-field or raster frame with the exact one: pick one of those",
            )
            return
        image = slot.front.read()
        self.worker.submit_heat(HeatJob(slot.key, self.state.display_scene().copy(), image, slot.renderer))
        self.state.view.heat_map = True
        self.state.log("info", "heat map: rendering the exact image…")
