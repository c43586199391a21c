"""The stencil buffer, which moderngl 5 does not expose: a few core GL 3.3 calls made directly.

The light-field renderer writes each surface's object code into the stencil in its G-buffer
pass (``lightfield._stencil_codes``: the object's lighting class in its top bits, 0 for the
background), so that the shadow volumes (off the background and their occluder's own pixels)
and the lighting draws (one per class) are culled to their pixels by the stencil test before
their shaders run, without full-screen passes that write a class per pixel into the depth
buffer (on llvmpipe each such pass costs a full-screen draw, 1.8 to 2.1 ms at 640x480).

moderngl keeps owning every object: a depth texture it created is given depth-and-stencil
storage of the same size (``glTexImage2D`` with ``GL_DEPTH24_STENCIL8``: moderngl still reads
and clears its depth as before), and attached as the stencil of framebuffers that already
have it as their depth. moderngl never touches stencil state, so what is set here stays set;
``StencilGL.off`` restores the GL default (test disabled, all bits writable).

Entry points come from the loader moderngl itself uses for the context (``gl/loader.py``):
EGL, GLX, WGL or CGL, whichever made it; no GL library is loaded here by name. All the calls
are core since GL 3.0, so a GL 4.1 core context (macOS) has them.
"""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Callable

import moderngl

from lightslab.core.errors import GLUnavailableError
from lightslab.gl.loader import gl_loader

__all__ = ["StencilGL", "stencil_gl"]

GL_TEXTURE_2D = 0x0DE1
GL_DEPTH24_STENCIL8 = 0x88F0
GL_DEPTH_STENCIL = 0x84F9
GL_UNSIGNED_INT_24_8 = 0x84FA
GL_FRAMEBUFFER = 0x8D40
GL_STENCIL_ATTACHMENT = 0x8D20
GL_FRAMEBUFFER_COMPLETE = 0x8CD5
GL_STENCIL_TEST = 0x0B90
GL_STENCIL_BUFFER_BIT = 0x0400
GL_DEPTH_BUFFER_BIT = 0x0100
GL_KEEP = 0x1E00
GL_REPLACE = 0x1E01
GL_TEXTURE_BINDING_2D = 0x8069

FUNCS = {
    "never": 0x0200,
    "<": 0x0201,
    "==": 0x0202,
    "<=": 0x0203,
    ">": 0x0204,
    "!=": 0x0205,
    ">=": 0x0206,
    "always": 0x0207,
}
"""Stencil comparisons by moderngl's depth_func names: the test passes when ``ref FUNC stencil``."""

_U = ctypes.c_uint
_I = ctypes.c_int
_SIGNATURES = {
    "glBindTexture": (None, _U, _U),
    "glTexImage2D": (None, _U, _I, _I, _I, _I, _I, _U, _U, ctypes.c_void_p),
    "glGetIntegerv": (None, _U, ctypes.POINTER(_I)),
    "glFramebufferTexture2D": (None, _U, _U, _U, _U, _I),
    "glCheckFramebufferStatus": (_U, _U),
    "glEnable": (None, _U),
    "glDisable": (None, _U),
    "glStencilFunc": (None, _U, _I, _U),
    "glStencilOp": (None, _U, _U, _U),
    "glStencilMask": (None, _U),
    "glClearStencil": (None, _I),
    "glClear": (None, _U),
    "glClearDepth": (None, ctypes.c_double),
    "glDepthMask": (None, ctypes.c_ubyte),
}


# GL's calling convention (APIENTRY): __stdcall on 32-bit Windows, the C one everywhere else.
_FUNCTYPE = ctypes.WINFUNCTYPE if sys.platform == "win32" else ctypes.CFUNCTYPE


class StencilGL:
    """The stencil calls of one GL (use it while its context is current)."""

    def __init__(self, load: Callable[[str], int]) -> None:
        self._f = {}
        for name, (res, *args) in _SIGNATURES.items():
            address = load(name)
            if not address:
                raise GLUnavailableError(
                    f"the GL driver has no {name} (core since GL 3.0): no stencil buffer"
                )
            self._f[name] = _FUNCTYPE(res, *args)(address)

    def make_depth_stencil(self, depth: moderngl.Texture) -> None:
        """Give moderngl's depth texture ``depth`` 24-bit depth and 8-bit stencil storage."""
        f = self._f
        bound = _I(0)
        f["glGetIntegerv"](GL_TEXTURE_BINDING_2D, ctypes.byref(bound))
        f["glBindTexture"](GL_TEXTURE_2D, depth.glo)
        w, h = depth.size
        f["glTexImage2D"](
            GL_TEXTURE_2D, 0, GL_DEPTH24_STENCIL8, w, h, 0, GL_DEPTH_STENCIL, GL_UNSIGNED_INT_24_8, None
        )
        f["glBindTexture"](GL_TEXTURE_2D, bound.value)

    def attach(self, fbo: moderngl.Framebuffer, depth: moderngl.Texture) -> None:
        """Attach ``depth`` (after ``make_depth_stencil``; ``fbo``'s depth attachment) as its
        stencil. The framebuffer bound before stays bound (moderngl's record of it too)."""
        previous = fbo.ctx.fbo
        fbo.use()
        self._f["glFramebufferTexture2D"](GL_FRAMEBUFFER, GL_STENCIL_ATTACHMENT, GL_TEXTURE_2D, depth.glo, 0)
        status = self._f["glCheckFramebufferStatus"](GL_FRAMEBUFFER)
        if previous is not None and not isinstance(previous.mglo, moderngl.InvalidObject):
            previous.use()
        if status != GL_FRAMEBUFFER_COMPLETE:
            raise GLUnavailableError(f"a depth-and-stencil framebuffer is incomplete (status 0x{status:04X})")

    def clear(self, value: int = 0, depth: float | None = None) -> None:
        """Clear the bound framebuffer's stencil to ``value`` (every bit), and its depth to
        ``depth`` in the same call when given."""
        self._f["glStencilMask"](0xFF)
        self._f["glClearStencil"](value)
        bits = GL_STENCIL_BUFFER_BIT
        if depth is not None:
            self._f["glDepthMask"](1)
            self._f["glClearDepth"](float(depth))
            bits |= GL_DEPTH_BUFFER_BIT
        self._f["glClear"](bits)

    def write(self, ref: int) -> None:
        """Test on, always passing; a fragment that passes the depth test writes ``ref``."""
        self._f["glEnable"](GL_STENCIL_TEST)
        self._f["glStencilMask"](0xFF)
        self._f["glStencilFunc"](FUNCS["always"], ref, 0xFF)
        self._f["glStencilOp"](GL_KEEP, GL_KEEP, GL_REPLACE)

    def test(self, func: str, ref: int, mask: int = 0xFF) -> None:
        """Test on, read only: fragments pass where ``(ref & mask) func (stencil & mask)``."""
        self._f["glEnable"](GL_STENCIL_TEST)
        self._f["glStencilMask"](0)
        self._f["glStencilFunc"](FUNCS[func], ref, mask)
        self._f["glStencilOp"](GL_KEEP, GL_KEEP, GL_KEEP)

    def off(self) -> None:
        """Test off, every bit writable (the GL default, as other code expects it)."""
        self._f["glDisable"](GL_STENCIL_TEST)
        self._f["glStencilMask"](0xFF)
        self._f["glStencilFunc"](FUNCS["always"], 0, 0xFF)
        self._f["glStencilOp"](GL_KEEP, GL_KEEP, GL_KEEP)


def stencil_gl(ctx: moderngl.Context) -> StencilGL:
    """The stencil calls of ``ctx``'s GL; GLUnavailableError when it lacks one."""
    return StencilGL(gl_loader(ctx))
