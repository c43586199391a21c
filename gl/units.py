"""Texture units: unbinding them and reading what is bound, which moderngl 5 does not expose.

moderngl binds a texture to a unit (``Texture.use``) and never unbinds one, so a texture stays
bound after the pass that read it: on the units of the next program, which does not declare
them, and possibly while it is that program's render target (the G-buffer's targets, the
visibility targets). GL allows it as long as no sampler of the program reads the unit, but
drivers differ on how they check it, so the light-field renderer unbinds what a pass does not
read (``render/lf_common.py`` ``PassUnits``).

Entry points come from the loader moderngl uses for the context (``gl/loader.py``). Where
the GL has ``glBindTextures`` (core since 4.4, or ARB_multi_bind) a run of units is unbound
in one call that leaves the active unit alone; otherwise each unit is made active and
unbound (core since GL 1.3), and the active unit, asked of the GL first, is made active again
(a glGet, which a threaded driver answers only after the calls queued before it).
"""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Iterable

import moderngl

from lightslab.core.errors import GLUnavailableError
from lightslab.gl.loader import gl_loader

__all__ = ["SAMPLER_TARGETS", "TextureUnits"]

GL_TEXTURE0 = 0x84C0
GL_ACTIVE_TEXTURE = 0x84E0
GL_TEXTURE_2D = 0x0DE1
GL_TEXTURE_2D_ARRAY = 0x8C1A
GL_TEXTURE_BINDING_2D = 0x8069
GL_TEXTURE_BINDING_2D_ARRAY = 0x8C1D

TARGETS = {
    "2d": (GL_TEXTURE_2D, GL_TEXTURE_BINDING_2D),
    "2d_array": (GL_TEXTURE_2D_ARRAY, GL_TEXTURE_BINDING_2D_ARRAY),
}
"""The texture targets the renderer binds: name -> (target, its binding query)."""

SAMPLER_TARGETS = {
    0x8B5E: "2d",  # sampler2D
    0x8DCA: "2d",  # isampler2D
    0x8DD2: "2d",  # usampler2D
    0x8B62: "2d",  # sampler2DShadow
    0x8DC1: "2d_array",  # sampler2DArray
    0x8DCF: "2d_array",  # isampler2DArray
    0x8DD7: "2d_array",  # usampler2DArray
    0x8DC4: "2d_array",  # sampler2DArrayShadow
}
"""GL sampler types (a program uniform's ``gl_type``) -> the target they read."""

_U = ctypes.c_uint
_I = ctypes.c_int
_FUNCTYPE = ctypes.WINFUNCTYPE if sys.platform == "win32" else ctypes.CFUNCTYPE
_SIGNATURES = {
    "glActiveTexture": (None, _U),
    "glBindTexture": (None, _U, _U),
    "glGetIntegerv": (None, _U, ctypes.POINTER(_I)),
}


_BIND_TEXTURES = (None, _U, _I, ctypes.POINTER(_U))
"""glBindTextures(first, count, textures)."""


class TextureUnits:
    """Unbind and query texture units of one GL (use it while its context is current).
    ``multi_bind``: False to unbind unit by unit even where the GL has ``glBindTextures``."""

    def __init__(self, ctx: moderngl.Context, multi_bind: bool = True) -> None:
        load = gl_loader(ctx)
        self._f = {}
        for name, (res, *args) in _SIGNATURES.items():
            address = load(name)
            if not address:
                raise GLUnavailableError(f"the GL driver has no {name} (core since GL 1.3)")
            self._f[name] = _FUNCTYPE(res, *args)(address)
        self._bind_textures = None
        if multi_bind and (ctx.version_code >= 440 or "GL_ARB_multi_bind" in ctx.extensions):
            address = load("glBindTextures")
            if address:
                self._bind_textures = _FUNCTYPE(*_BIND_TEXTURES)(address)

    def _get(self, pname: int) -> int:
        value = _I(0)
        self._f["glGetIntegerv"](pname, ctypes.byref(value))
        return value.value

    def unbind(self, units: Iterable[int]) -> None:
        """Bind no texture to either target on each of ``units``; the active unit stays."""
        units = sorted(set(units))
        if not units:
            return
        if self._bind_textures is not None:
            first = prev = units[0]
            for unit in (*units[1:], None):  # one call per run of consecutive units
                if unit is not None and unit == prev + 1:
                    prev = unit
                    continue
                self._bind_textures(first, prev - first + 1, None)  # (NULL: no texture, any target)
                if unit is not None:
                    first = prev = unit
            return
        f = self._f
        active = self._get(GL_ACTIVE_TEXTURE)
        for unit in units:
            f["glActiveTexture"](GL_TEXTURE0 + unit)
            for target, _ in TARGETS.values():
                f["glBindTexture"](target, 0)
        f["glActiveTexture"](active)

    def bound(self, unit: int) -> dict[str, int]:
        """The textures (GL names) bound to ``unit``, by target name; none bound: {}."""
        active = self._get(GL_ACTIVE_TEXTURE)
        self._f["glActiveTexture"](GL_TEXTURE0 + unit)
        out = {name: self._get(query) for name, (_, query) in TARGETS.items()}
        self._f["glActiveTexture"](active)
        return {name: glo for name, glo in out.items() if glo}
