"""Frame times without stalling the pipeline: GL_TIME_ELAPSED queries read a few frames later.

``gl.gpu_timer`` brackets a block with ``ctx.finish()``, so the CPU waits for the GPU before
and after every frame and the two never overlap. ``FrameTimer`` instead measures the wall time
of a frame's submission at once, and its GPU time with a timer query whose result is asked for
only once GL says it is available (GL_QUERY_RESULT_AVAILABLE), frames later: nothing waits.
The query calls come from the context's own GL (``gl.loader.gl_loader``); a GL without them
gives wall times only.

    timer = FrameTimer(ctx)
    with timer.measure("lightfield") as t:
        renderer.render_to(...)
    t.seconds                        # submission wall time of this frame
    for tag, gpu_seconds in timer.poll():  # earlier frames whose GPU time has arrived
        ...
"""

from __future__ import annotations

import ctypes
import sys
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import moderngl

from lightslab.gl.loader import gl_loader

__all__ = ["FrameTimer", "Submitted"]

GL_TIME_ELAPSED = 0x88BF
GL_QUERY_RESULT = 0x8866
GL_QUERY_RESULT_AVAILABLE = 0x8867

_FUNCTYPE = ctypes.WINFUNCTYPE if sys.platform == "win32" else ctypes.CFUNCTYPE
_U = ctypes.c_uint
_SIGNATURES = {
    "glGenQueries": (None, ctypes.c_int, ctypes.POINTER(_U)),
    "glDeleteQueries": (None, ctypes.c_int, ctypes.POINTER(_U)),
    "glBeginQuery": (None, _U, _U),
    "glEndQuery": (None, _U),
    "glGetQueryObjectiv": (None, _U, _U, ctypes.POINTER(ctypes.c_int)),
    "glGetQueryObjectui64v": (None, _U, _U, ctypes.POINTER(ctypes.c_uint64)),
}


@dataclass
class Submitted:
    """One measured frame: its tag and the wall time of its submission (set on exit)."""

    tag: str
    seconds: float = 0.0


class FrameTimer:
    """A ring of timer queries (``depth`` frames in flight at most; a frame that finds none
    free is timed by wall clock only)."""

    def __init__(self, ctx: moderngl.Context, depth: int = 8) -> None:
        self.ctx = ctx
        self._f: dict[str, object] = {}
        try:
            load = gl_loader(ctx)
            for name, (res, *args) in _SIGNATURES.items():
                address = load(name)
                if not address:
                    raise LookupError(name)
                self._f[name] = _FUNCTYPE(res, *args)(address)
        except Exception:  # no loader, or a GL without queries: wall time only
            self._f = {}
        self._free: list[int] = []
        if self._f:
            names = (_U * depth)()
            self._f["glGenQueries"](depth, names)
            self._free = list(names)
        self._all = list(self._free)
        self._pending: deque[tuple[int, str]] = deque()
        self._running = False

    @property
    def available(self) -> bool:
        """Whether GPU times come (the GL has timer queries)."""
        return bool(self._all)

    @contextmanager
    def measure(self, tag: str) -> Iterator[Submitted]:
        """Time the block: its wall time at once, its GPU time later (``poll``). Blocks do
        not nest: an inner one gets wall time only."""
        out = Submitted(tag)
        query = None
        if self._free and not self._running:
            query = self._free.pop()
            self._f["glBeginQuery"](GL_TIME_ELAPSED, query)
            self._running = True
        start = time.perf_counter()
        try:
            yield out
        finally:
            out.seconds = time.perf_counter() - start
            if query is not None:
                self._f["glEndQuery"](GL_TIME_ELAPSED)
                self._running = False
                self._pending.append((query, tag))

    def poll(self) -> list[tuple[str, float]]:
        """(tag, GPU seconds) of the measured frames whose results are available, oldest
        first; asks GL without waiting."""
        out: list[tuple[str, float]] = []
        ready = ctypes.c_int(0)
        value = ctypes.c_uint64(0)
        while self._pending:
            query, tag = self._pending[0]
            self._f["glGetQueryObjectiv"](query, GL_QUERY_RESULT_AVAILABLE, ctypes.byref(ready))
            if not ready.value:
                break
            self._f["glGetQueryObjectui64v"](query, GL_QUERY_RESULT, ctypes.byref(value))
            self._pending.popleft()
            self._free.append(query)
            out.append((tag, value.value * 1e-9))
        return out

    def release(self) -> None:
        if self._all:
            names = (_U * len(self._all))(*self._all)
            self._f["glDeleteQueries"](len(self._all), names)
        self._all, self._free = [], []
        self._pending.clear()
