"""Pass 3 of the light-field frame: every pixel with a surface lit once (``lf_shade.frag``),
self shadows looked up in the object's own field, shadows between objects read from the
visibility targets, a draw per lighting class culled to its pixels by the stencil test.
"""

from __future__ import annotations

import moderngl
import numpy as np

from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.gl.stencil import StencilGL
from lightslab.render.lf_common import DrawCounter, ProgramVaos, on_depth
from lightslab.render.lf_gbuffer import STENCIL_BACKGROUND, STENCIL_CLASS_MASK, STENCIL_LOOKUP, STENCIL_SKIP

DIRECT_TARGETS = 4
"""Callers' colour textures the lighting pass keeps a framebuffer for (``target``)."""

Draw = tuple[moderngl.Program, str, int, int]
"""A lighting draw: program, stencil test, reference, mask."""


class ShadingPass:
    """Programs, draws and colour targets of the lighting pass."""

    def __init__(self, ctx: moderngl.Context, shaders: ShaderCache, stencil: StencilGL) -> None:
        self.ctx, self.shaders, self.stencil = ctx, shaders, stencil
        self.own: moderngl.Framebuffer | None = None
        """The renderer's own colour target, when a caller's cannot be drawn into."""
        self.direct: list[tuple[moderngl.Texture, moderngl.Framebuffer]] = []
        """Lighting targets on callers' colour textures (newest first), see ``target``."""

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        return self.shaders.program(
            vertex="fullscreen_triangle.vert", fragment="lf_shade.frag", defines=defines
        )

    def draws(self, defines: dict[str, object], full: moderngl.Program, no_self: np.ndarray) -> list[Draw]:
        """(program, stencil test, reference, mask) of each lighting draw. Where some objects
        cannot shadow themselves (``lf_geometry.no_self_shadow``) and the lighting has self
        shadows to look up, their pixels (class ``STENCIL_SKIP`` in the stencil) get a
        draw without the lookup, the others' (``STENCIL_LOOKUP``) one with it; else one draw
        lights every surface (stencil not 0, the background)."""
        if not (defines["NORMAL_FIELD"] and defines["SHADOWS"] >= 1 and no_self.any()):
            return [(full, "!=", STENCIL_BACKGROUND, 0xFF)]
        without = self.program({**defines, "SELF_SHADOW_LOOKUP": 0})
        if no_self.all():
            return [(without, "!=", STENCIL_BACKGROUND, 0xFF)]
        return [
            (without, "==", STENCIL_SKIP, STENCIL_CLASS_MASK),
            (full, "==", STENCIL_LOOKUP, STENCIL_CLASS_MASK),
        ]

    def draw(
        self,
        draws: list[Draw],
        fullscreen: ProgramVaos,
        out: moderngl.Framebuffer,
        depth: moderngl.Texture,
        background: tuple[float, ...],
        width: int,
        height: int,
        counter: DrawCounter,
    ) -> None:
        """Light the kept surfaces, once per covered pixel, into ``out``. A shader runs for
        every fragment it is started for (branches and discards only mask), so the background
        is left to the clear, and each draw is culled to its own pixels by the stencil test."""
        shaded = self.target(width, height, out, depth)
        shaded.use()
        self.ctx.viewport = (0, 0, width, height)
        shaded.clear(*(float(x) for x in background), 1.0)
        counter.add()
        for sprog, func, ref, mask in draws:
            self.stencil.test(func, ref, mask)
            fullscreen.get(sprog).render(moderngl.TRIANGLES, vertices=3)
            counter.add()
        self.stencil.off()
        if shaded is self.own:
            self.ctx.copy_framebuffer(out, shaded)
            counter.add()

    def target(
        self, width: int, height: int, out: moderngl.Framebuffer, depth: moderngl.Texture
    ) -> moderngl.Framebuffer:
        """Colour target of the lighting pass, on the G-buffer's depth (read only): ``out``'s
        own colour texture when it has one of this size (no copy afterwards), else the
        renderer's own texture, copied to ``out``."""
        colors = out.color_attachments
        if (
            len(colors) == 1
            and isinstance(colors[0], moderngl.Texture)
            and colors[0].size == (width, height)
            and colors[0].samples == 0
        ):
            for tex, fb in self.direct:
                if tex is colors[0] and fb.depth_attachment is depth:
                    return fb
            fb = on_depth(self.ctx, self.stencil, colors[0], depth)
            # Newest first. The viewer alternates two targets; a few more are kept for other
            # callers. One whose texture was released since (the viewer's on a resize) goes:
            # GL keeps a released texture alive while a framebuffer holds it.
            released = [e for e in self.direct if isinstance(e[0].mglo, moderngl.InvalidObject)]
            live = [e for e in self.direct if not isinstance(e[0].mglo, moderngl.InvalidObject)]
            self._drop(released + live[DIRECT_TARGETS - 1 :])
            self.direct = [(colors[0], fb), *live[: DIRECT_TARGETS - 1]]
            return fb
        if self.own is None or self.own.depth_attachment is not depth:
            self._release_own()
            color = self.ctx.texture((width, height), 4, dtype="f4")
            check_made(
                self.ctx, f"the {width}x{height} lighting target", (color,), "; render a smaller --size"
            )
            self.own = on_depth(self.ctx, self.stencil, color, depth)
        return self.own

    def _release_own(self) -> None:
        if self.own is not None:
            bind_default_framebuffer(self.ctx)
            self.own.color_attachments[0].release()
            self.own.release()
            self.own = None

    def _drop(self, entries: list[tuple[moderngl.Texture, moderngl.Framebuffer]]) -> None:
        if entries:
            bind_default_framebuffer(self.ctx)
        for _, fb in entries:
            fb.release()  # the colour texture is the caller's

    def release(self) -> None:
        """The lighting targets: the renderer's own and those on callers' textures."""
        self._release_own()
        self._drop(self.direct)
        self.direct = []
