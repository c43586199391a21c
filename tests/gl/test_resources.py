"""``gl.resources``: the bytes a texture, renderbuffer or buffer's format gives, and the GPU
memory of named parts found by walking what they keep."""

from __future__ import annotations

import dataclasses

from lightslab.core.scene import Scene
from lightslab.gl.resources import resource_bytes, resources_by_part


@dataclasses.dataclass
class _Part:
    kept: object = None
    more: object = None


def test_resource_bytes_follow_the_formats(gl_clean):
    ctx = gl_clean
    made = [
        (ctx.texture((4, 8), 2, dtype="f2"), 4 * 8 * 2 * 2),
        (ctx.texture((4, 4), 4, dtype="f4"), 4 * 4 * 16),
        (ctx.depth_texture((8, 8)), 8 * 8 * 4),
        (ctx.depth_renderbuffer((16, 4)), 16 * 4 * 4),
        (ctx.texture_array((4, 4, 3), 4, dtype="nu2"), 4 * 4 * 3 * 8),
        (ctx.texture3d((2, 2, 2), 1), 8),
        (ctx.buffer(reserve=100), 100),
    ]
    mip = ctx.texture((8, 8), 4)
    mip.build_mipmaps()  # (a mipmap filter: a third more)
    made.append((mip, 8 * 8 * 4 * 4 // 3))
    try:
        for obj, want in made:
            assert resource_bytes(obj) == want, type(obj).__name__
        assert resource_bytes(ctx) == 0 and resource_bytes("not a resource") == 0
    finally:
        for obj, _ in made:
            obj.release()
    assert resource_bytes(made[0][0]) == 0  # released


def test_parts_count_what_they_reach_once(gl_clean):
    """A resource is counted in the first part that reaches it; a part that keeps another
    part counts none of it; framebuffers count their attachments; CPU-side scene data and
    programs are not walked."""
    ctx = gl_clean
    shared = ctx.buffer(reserve=64)
    color, depth = ctx.texture((4, 4), 4), ctx.depth_renderbuffer((4, 4))
    fbo = ctx.framebuffer([color], depth)
    inner = _Part(kept=[ctx.buffer(reserve=32)])
    outer = _Part(kept={"a": shared, "b": (fbo,)}, more=inner)
    other = _Part(kept=shared, more=[Scene(), ctx])
    try:
        parts = resources_by_part({"outer": outer, "inner": inner, "other": other})
        assert parts == {"outer": 64 + 64 + 64, "inner": 32, "other": 0}
        assert resources_by_part({"other": other, "outer": outer})["other"] == 64
    finally:
        for obj in (fbo, color, depth, shared, inner.kept[0]):
            obj.release()
