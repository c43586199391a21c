"""GL entry points of a moderngl context, on every platform, without loading a GL library.

moderngl reaches GL through a loader object it keeps on its context (``ctx.mglo._context``):
for contexts it creates, the glcontext backend's context (EGL, GLX, WGL or CGL), whose
``load(name)`` asks that platform's own ``*GetProcAddress`` (and, on WGL and CGL, the GL
library for the GL 1.x functions it does not return); for a context attached to a window
(``moderngl.create_context()``), moderngl's default loader of the current context. Asking the
same object for the few calls moderngl does not wrap (the stencil buffer, ``gl/stencil.py``)
gives the entry points of exactly the GL that moderngl draws with. Where a moderngl version
keeps no such object, glcontext's default backend in ``detect`` mode (the context current on
this thread: GLX, WGL or CGL) gives them.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import glcontext
import moderngl

from lightslab.core.errors import GLUnavailableError

__all__ = ["context_kind", "gl_loader", "native_context"]

_NATIVE_KINDS = {"egl": "egl", "x11": "glx", "wgl": "wgl", "darwin": "cgl"}
"""Module of a glcontext backend's context class -> the kind of GL context it made."""


def native_context(ctx: moderngl.Context) -> object | None:
    """The loader object moderngl keeps for ``ctx`` (a glcontext context or moderngl's default
    loader), or None where this moderngl keeps none."""
    return getattr(getattr(ctx, "mglo", None), "_context", None)


def context_kind(ctx: moderngl.Context) -> str:
    """How ``ctx``'s GL context was made: "egl", "glx", "wgl" or "cgl" (a glcontext backend),
    "window" (attached to a window's current context), or "unknown"."""
    native = native_context(ctx)
    if native is None:
        return "unknown"
    module = type(native).__module__.rsplit(".", 1)[-1]
    if module in _NATIVE_KINDS:
        return _NATIVE_KINDS[module]
    return "window" if getattr(native, "load_opengl_function", None) is not None else "unknown"


def _native_load(native: object | None) -> Callable[[str], int] | None:
    for attr in ("load_opengl_function", "load"):
        load = getattr(native, attr, None)
        if callable(load):
            return load
    return None


def _detected_load() -> Callable[[str], int]:
    """``load`` of glcontext's default backend attached to the thread's current context."""
    try:
        detected = glcontext.default_backend()(mode="detect", glversion=330)
    except Exception as exc:  # glcontext raises bare Exception
        raise GLUnavailableError(
            f"cannot reach GL entry points: moderngl {moderngl.__version__} keeps no loader on its "
            f"context and glcontext finds no current GL context on {sys.platform} ({exc})"
        ) from None
    return detected.load


def gl_loader(ctx: moderngl.Context) -> Callable[[str], int]:
    """``load(name) -> address`` (0 when the GL has no such function) in ``ctx``'s GL.

    Use the addresses while ``ctx`` is current: moderngl's loader and its context stay
    alive as long as ``ctx``.
    """
    load = _native_load(native_context(ctx)) or _detected_load()

    def address(name: str) -> int:
        return int(load(name) or 0)

    return address
