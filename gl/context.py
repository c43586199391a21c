"""OpenGL contexts, device limits and GPU-synchronous timing.

Every renderer (bake, raster, lightfield, viewer) gets its context here so that a missing or
too old GL turns into one ``GLUnavailableError`` with a message saying what to install,
never a raw traceback. Limits are queried from the device, never assumed: llvmpipe and a
discrete GPU differ (array layers, 3D size, texture units).

Headless contexts are chosen per platform, through glcontext (the library moderngl creates
its contexts with): EGL on Linux (no display needed), GLX on an X display when
``LIGHTSLAB_GL_CONTEXT=glx``, WGL on Windows and CGL on macOS. Nothing needs more than GL 3.3
core, so macOS's GL 4.1 core is enough; only the bench's fetch counter needs GL 4.3 and says so.

This module is imported by ``bake`` as well as ``viewer``; it must import nothing else from
``viewer``.
"""

from __future__ import annotations

import os
import re
import sys
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import moderngl

from lightslab.core.errors import GLUnavailableError
from lightslab.gl.loader import context_kind

__all__ = [
    "CONTEXT_ENV",
    "GLLimits",
    "bind_default_framebuffer",
    "GpuTimer",
    "REQUIRED_GL",
    "gl_description",
    "gl_limits",
    "gpu_timer",
    "headless_context",
    "headless_kind",
    "headless_kinds",
    "release_headless_context",
    "window_context",
]

REQUIRED_GL = 330
"""OpenGL 3.3 core: what every shader of the project is written for (``#version 330 core``)."""

CONTEXT_ENV = "LIGHTSLAB_GL_CONTEXT"
"""Environment variable choosing the headless context kind (see ``headless_kinds``)."""

_EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri"
_GLX_PACKAGES = "libgl1 libglx-mesa0 libgl1-mesa-dri"
_headless: moderngl.Context | None = None


def headless_kinds(platform: str | None = None) -> tuple[str, ...]:
    """The headless context kinds of ``platform`` (``sys.platform``), the default first:
    "wgl" on Windows, "cgl" on macOS, else "egl" (no display) and "glx" (an X display)."""
    platform = sys.platform if platform is None else platform
    if platform.startswith("win32"):
        return ("wgl",)
    if platform.startswith("darwin"):
        return ("cgl",)
    return ("egl", "glx")


def headless_kind() -> str:
    """The kind ``headless_context`` creates: ``$LIGHTSLAB_GL_CONTEXT``, else the platform's
    default; GLUnavailableError for a kind this platform has not."""
    kinds = headless_kinds()
    wanted = os.environ.get(CONTEXT_ENV, "").strip().lower()
    if not wanted:
        return kinds[0]
    if wanted not in kinds:
        raise GLUnavailableError(
            f"{CONTEXT_ENV}={os.environ[CONTEXT_ENV]!r}: this platform ({sys.platform}) has "
            f"headless contexts {', '.join(kinds)}; set one of them or unset {CONTEXT_ENV}"
        )
    return wanted


def _version_text(code: int) -> str:
    return f"{code // 100}.{(code // 10) % 10}"


def _explain(exc: BaseException, what: str, kind: str = "egl") -> str:
    """One sentence for a context-creation failure: what is missing and how to get it."""
    msg = str(exc).strip() or type(exc).__name__
    low = msg.lower()
    got = re.search(r"got version (\d+)", msg)
    if got:
        version = _version_text(int(got.group(1)))
        return (
            f"GL {_version_text(REQUIRED_GL)} core required, got {version} "
            f"({what}); update the GPU driver or Mesa"
        )
    if kind == "glx":
        if "display" in low:
            return (
                f"{CONTEXT_ENV}=glx: cannot open the X display {os.environ.get('DISPLAY')!r} ({msg}); "
                f"start an X server (e.g. run under xvfb-run -a) or use {CONTEXT_ENV}=egl"
            )
        return (
            f"GLX could not create a GL {_version_text(REQUIRED_GL)} core context: {msg}; "
            f"install Debian packages {_GLX_PACKAGES} or a GPU driver with GLX ({what})"
        )
    if kind in ("wgl", "cgl"):
        return (
            f"{kind.upper()} could not create a GL {_version_text(REQUIRED_GL)} core context ({what}: "
            f"{msg}); update the GPU driver"
        )
    if "libegl" in low or ("egl" in low and "not found" in low):
        return f"no EGL: install Debian packages {_EGL_PACKAGES} (or the GPU vendor's EGL) ({what}: {msg})"
    if "egl" in low or (kind == "egl" and "devices" in low):
        return (
            f"EGL could not create a GL {_version_text(REQUIRED_GL)} core context: {msg}; "
            f"install Debian packages {_EGL_PACKAGES} or a GPU driver with EGL"
            + (f", or use {CONTEXT_ENV}=glx on this X display" if os.environ.get("DISPLAY") else "")
        )
    if "cannot detect" in low or "context" in low:
        return f"no current OpenGL context to attach to ({what}: {msg})"
    return f"OpenGL {_version_text(REQUIRED_GL)} core is unavailable ({what}: {msg})"


def _checked(ctx: moderngl.Context, what: str) -> moderngl.Context:
    """Refuse contexts below 3.3 even if the backend let them through."""
    if ctx.version_code < REQUIRED_GL:
        version = ctx.info.get("GL_VERSION", _version_text(ctx.version_code))
        ctx.release()
        raise GLUnavailableError(f"GL {_version_text(REQUIRED_GL)} core required, got {version} ({what})")
    return ctx


def headless_context() -> moderngl.Context:
    """The process's offscreen GL 3.3+ core context, created on first use and reused.

    Its kind is ``headless_kind()``: EGL by default on Linux, GLX with
    ``LIGHTSLAB_GL_CONTEXT=glx`` (needs ``DISPLAY``), WGL on Windows, CGL on macOS (GL 4.1
    core there). Reused because creating one costs ~50 ms and every test, bake and render
    would otherwise pay it; GL objects of one context cannot be used from another anyway.
    """
    global _headless
    if _headless is None:
        kind = headless_kind()
        if kind == "egl":
            what = "moderngl.create_standalone_context(backend='egl')"
            kwargs = {"backend": "egl"}
        else:  # glcontext's default backend of the platform: GLX (x11), WGL or CGL (darwin)
            what = f"moderngl.create_standalone_context() ({kind.upper()})"
            kwargs = {}
        if kind == "glx" and not os.environ.get("DISPLAY"):
            raise GLUnavailableError(
                f"{CONTEXT_ENV}=glx needs an X display and DISPLAY is not set: run under an X "
                f"server (e.g. xvfb-run -a ...) or use {CONTEXT_ENV}=egl"
            )
        try:
            ctx = moderngl.create_standalone_context(require=REQUIRED_GL, **kwargs)
        except Exception as exc:  # glcontext raises bare Exception / ValueError / moderngl.Error
            raise GLUnavailableError(_explain(exc, what, kind)) from None
        _headless = _checked(ctx, what)
        bind_default_framebuffer(_headless)
    return _headless


def release_headless_context() -> None:
    """Release the cached headless context (tests; the next call creates a fresh one)."""
    global _headless
    if _headless is not None:
        ctx, _headless = _headless, None
        fbo = _parking.pop(ctx, None)
        if fbo is not None:
            attachments = list(fbo.color_attachments)
            fbo.release()
            for attachment in attachments:
                attachment.release()
        _timer_queries.pop(ctx, None)
        ctx.release()


def window_context() -> moderngl.Context:
    """A moderngl context on the window's GL context that is current on this thread (glfw)."""
    what = "moderngl.create_context() on the current window"
    try:
        ctx = moderngl.create_context(require=REQUIRED_GL)
    except Exception as exc:
        raise GLUnavailableError(_explain(exc, what)) from None
    return _checked(ctx, what)


@dataclass(frozen=True)
class GLLimits:
    """Device limits that decide how light fields are laid out in textures."""

    max_array_layers: int
    """GL_MAX_ARRAY_TEXTURE_LAYERS: layers of one 2D array texture (slab views)."""
    max_3d_size: int
    """GL_MAX_3D_TEXTURE_SIZE: edge of a 3D texture."""
    max_texture_size: int
    """GL_MAX_TEXTURE_SIZE: edge of a 2D texture / array layer."""
    max_texture_units: int
    """GL_MAX_TEXTURE_IMAGE_UNITS: samplers one fragment shader can read."""
    max_combined_units: int
    """GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS: samplers of all stages together."""
    max_uniform_block_size: int
    """GL_MAX_UNIFORM_BLOCK_SIZE in bytes (object and light tables)."""
    max_color_attachments: int
    """GL_MAX_COLOR_ATTACHMENTS of one framebuffer."""
    max_draw_buffers: int
    """GL_MAX_DRAW_BUFFERS: fragment outputs written at once."""
    max_renderbuffer_size: int
    """GL_MAX_RENDERBUFFER_SIZE: edge of a render target."""
    max_samples: int
    """GL_MAX_SAMPLES: MSAA samples."""
    renderer: str
    """GL_RENDERER, e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)'."""
    version: str
    """GL_VERSION string."""
    vendor: str
    """GL_VENDOR string."""


_LIMIT_KEYS = {
    "max_array_layers": "GL_MAX_ARRAY_TEXTURE_LAYERS",
    "max_3d_size": "GL_MAX_3D_TEXTURE_SIZE",
    "max_texture_size": "GL_MAX_TEXTURE_SIZE",
    "max_texture_units": "GL_MAX_TEXTURE_IMAGE_UNITS",
    "max_combined_units": "GL_MAX_COMBINED_TEXTURE_IMAGE_UNITS",
    "max_uniform_block_size": "GL_MAX_UNIFORM_BLOCK_SIZE",
    "max_color_attachments": "GL_MAX_COLOR_ATTACHMENTS",
    "max_draw_buffers": "GL_MAX_DRAW_BUFFERS",
    "max_renderbuffer_size": "GL_MAX_RENDERBUFFER_SIZE",
    "max_samples": "GL_MAX_SAMPLES",
}


def gl_limits(ctx: moderngl.Context) -> GLLimits:
    """Query the device limits (glGet through ``ctx.info``)."""
    info = ctx.info
    values: dict[str, int] = {}
    for field, key in _LIMIT_KEYS.items():
        if key not in info:
            raise GLUnavailableError(f"the GL driver does not report {key}")
        values[field] = int(info[key])
    return GLLimits(
        **values,
        renderer=str(info.get("GL_RENDERER", "")),
        version=str(info.get("GL_VERSION", "")),
        vendor=str(info.get("GL_VENDOR", "")),
    )


def gl_description(ctx: moderngl.Context) -> dict[str, str | None]:
    """What a benchmark report must say about the device (llvmpipe timings depend on threads)."""
    info = ctx.info
    return {
        "GL_RENDERER": str(info.get("GL_RENDERER", "")),
        "GL_VERSION": str(info.get("GL_VERSION", "")),
        "GL_VENDOR": str(info.get("GL_VENDOR", "")),
        "GL_CONTEXT": context_kind(ctx),
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS"),
    }


# A surfaceless EGL context has no usable framebuffer 0: every draw, even transform feedback
# with rasterizer discard, fails with GL_INVALID_FRAMEBUFFER_OPERATION. Headless contexts
# therefore keep a complete 1x1 framebuffer bound whenever nothing else is.
_parking: weakref.WeakKeyDictionary[moderngl.Context, moderngl.Framebuffer] = weakref.WeakKeyDictionary()


def bind_default_framebuffer(ctx: moderngl.Context) -> None:
    """Bind the window's framebuffer, or on a headless context a complete 1x1 one.

    Call it before releasing a framebuffer that is bound: moderngl rebinds its last bound
    framebuffer after creating the next one, and binding a deleted name is
    GL_INVALID_OPERATION (found by the gl_clean fixture). ``headless_context()`` binds it
    at creation so transform feedback works without a render target.
    """
    screen = ctx.screen
    if screen is not None:
        screen.use()
        return
    fbo = _parking.get(ctx)
    if fbo is None:
        fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((1, 1))])
        _parking[ctx] = fbo
    fbo.use()


@dataclass
class GpuTimer:
    """Result of ``gpu_timer``: filled in when the ``with`` block exits."""

    seconds: float = 0.0
    """Wall time from a finished pipeline to a finished pipeline (includes CPU submission)."""
    gpu_seconds: float | None = None
    """GL_TIME_ELAPSED of the block's commands; None when queries are off, nested, unsupported,
    invalid (llvmpipe sometimes) or the block took over 4 s (32-bit result)."""


# One timer query per context, reused: moderngl 5.13 queries have no release(), so a query
# per measurement would leak GL objects over a long benchmark. None while one is running.
_timer_queries: weakref.WeakKeyDictionary[moderngl.Context, moderngl.Query | None] = (
    weakref.WeakKeyDictionary()
)


def _take_query(ctx: moderngl.Context) -> moderngl.Query | None:
    if ctx in _timer_queries:
        query = _timer_queries[ctx]
    else:
        try:
            query = ctx.query(time=True)
        except moderngl.Error:
            _timer_queries[ctx] = None
            return None
    _timer_queries[ctx] = None  # busy: a nested timer measures wall time only
    return query


@contextmanager
def gpu_timer(ctx: moderngl.Context, query: bool = True) -> Iterator[GpuTimer]:
    """Time a block GPU-synchronously: ``ctx.finish()`` before and after, ``perf_counter``.

    Without the finish() calls a GL driver returns before the work is done and timings
    measure submission only. With ``query`` a GL_TIME_ELAPSED query also measures the GPU
    time of the block's commands; such queries cannot nest, so an inner timer reports
    ``gpu_seconds = None``.

        with gpu_timer(ctx) as t:
            renderer.render(...)
        print(t.seconds, t.gpu_seconds)
    """
    result = GpuTimer()
    timer = _take_query(ctx) if query else None
    ctx.finish()
    start = time.perf_counter()
    try:
        if timer is not None:
            with timer:
                yield result
        else:
            yield result
        ctx.finish()
        result.seconds = time.perf_counter() - start
        if timer is not None:
            elapsed = int(timer.elapsed)
            # moderngl reads the result as a 32-bit GLuint: it wraps after 4.29 s, and llvmpipe
            # sometimes reports 0xFFFFFFFF; neither is a measurement.
            if 0 <= elapsed < 0xFFFFFFFF and result.seconds < 4.0:
                result.gpu_seconds = elapsed * 1e-9
    finally:
        if timer is not None:
            _timer_queries[ctx] = timer
