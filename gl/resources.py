"""The GPU memory a renderer holds: its textures, renderbuffers and buffers, found by walking
what it keeps, so a pass's new target is counted without being listed anywhere.

GL has no portable query of the memory an object takes; this is the size its format gives
(width x height x layers x components x bytes a component, a third more where its filter
reads mipmaps, times its samples). Drivers pad and compress, so the figure is what the
renderer asked for, not what the driver spent.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import PurePath

import moderngl
import numpy as np

from lightslab.core.errors import GLLimitError, LightslabError

__all__ = ["check_made", "in_mib", "resource_bytes", "resources_by_part"]

_MIPMAP_FILTERS = frozenset(
    {
        moderngl.NEAREST_MIPMAP_NEAREST,
        moderngl.LINEAR_MIPMAP_NEAREST,
        moderngl.NEAREST_MIPMAP_LINEAR,
        moderngl.LINEAR_MIPMAP_LINEAR,
    }
)
_TEXTURES = (moderngl.Texture, moderngl.TextureArray, moderngl.Texture3D, moderngl.TextureCube)
_MAX_DEPTH = 8
"""How deep ``resources_by_part`` follows attributes, containers and framebuffers."""


def resource_bytes(obj: object) -> int:
    """The bytes of one texture, renderbuffer or buffer (0 for anything else, and for one
    released)."""
    if isinstance(getattr(obj, "mglo", None), moderngl.InvalidObject):
        return 0
    if isinstance(obj, moderngl.Buffer):
        return int(obj.size)
    if not isinstance(obj, (*_TEXTURES, moderngl.Renderbuffer)):
        return 0
    texel = int(obj.components) * int(str(obj.dtype)[-1])
    count = int(obj.width) * int(obj.height)
    if isinstance(obj, moderngl.TextureArray):
        count *= int(obj.layers)
    elif isinstance(obj, moderngl.Texture3D):
        count *= int(obj.depth)
    elif isinstance(obj, moderngl.TextureCube):
        count *= 6
    count *= max(int(getattr(obj, "samples", 0) or 0), 1)
    out = count * texel
    if isinstance(obj, _TEXTURES) and obj.filter[0] in _MIPMAP_FILTERS:
        out += out // 3
    return out


def image_target(ctx: moderngl.Context, width: int, height: int, what: str, hint: str = "",
                 depth_texture: bool = True) -> tuple[moderngl.Framebuffer, moderngl.Texture, object]:  # fmt: skip
    """A framebuffer of a float RGBA colour texture (nearest filtering) and a depth texture
    (or, without ``depth_texture``, a depth renderbuffer) of ``width`` x ``height``, refused
    as ``what`` (``check_made``, with ``hint``) where the device cannot hold them: (the
    framebuffer, its colour, its depth)."""
    color = ctx.texture((width, height), 4, dtype="f4")
    color.filter = (moderngl.NEAREST, moderngl.NEAREST)
    size = (width, height)
    depth = ctx.depth_texture(size) if depth_texture else ctx.depth_renderbuffer(size)
    check_made(ctx, what, (color, depth), hint)
    return ctx.framebuffer(color_attachments=[color], depth_attachment=depth), color, depth


def check_made(ctx: moderngl.Context, what: str, made: Iterable[object], hint: str = "") -> None:
    """Raise where the GL objects just ``made`` for ``what`` were refused, after releasing
    them, so that nothing half-made is kept: GL_OUT_OF_MEMORY as a ``GLLimitError`` giving
    their bytes and ``hint`` (how to ask for less); any other error (this call's or an earlier
    one's: GL keeps the first until it is read) as a ``LightslabError`` naming it. moderngl
    reports neither, and an allocation the driver refuses would otherwise draw black."""
    error = ctx.error
    if error == "GL_NO_ERROR":
        return
    made = [ob for ob in made if ob is not None]
    size = _size(sum(map(resource_bytes, made)))
    for ob in made:
        ob.release()
    renderer = ctx.info.get("GL_RENDERER", "the GL device")
    if error == "GL_OUT_OF_MEMORY":
        raise GLLimitError(f"{what}: {renderer} could not allocate {size} (GL_OUT_OF_MEMORY){hint}")
    raise LightslabError(f"{what} ({size}): GL error {error} on {renderer}, by this allocation or before it")


def _size(nbytes: int) -> str:
    """Bytes as MiB to a tenth, or as KiB where that would read 0.0 MiB (a small buffer's)."""
    return f"{nbytes / 2**20:.1f} MiB" if nbytes >= 0.05 * 2**20 else f"{nbytes / 2**10:.1f} KiB"


def resources_by_part(parts: Mapping[str, object]) -> dict[str, int]:
    """Per named part (a pass, a cache, a table), the bytes of the GL resources reachable from
    it through its attributes, dataclass fields, containers and framebuffers' attachments,
    not through another part (a part that keeps another's object counts none of it); a
    resource two parts reach is counted once, in the first. Contexts, programs, vertex arrays
    and the CPU-side data of ``lightslab.core`` and ``lightslab.bake`` are not followed."""
    seen: set[int] = set()
    roots = {id(part) for part in parts.values()}
    return {name: _walk(part, seen, roots - {id(part)}, 0) for name, part in parts.items()}


def in_mib(parts: Mapping[str, int]) -> str:
    """``resources_by_part``'s bytes with their ``total`` as text: ``T (part p, ...)`` in
    MiB, the parts largest first, the empty ones left out."""
    shown = sorted(((v, k) for k, v in parts.items() if k != "total" and v), reverse=True)
    return f"{parts['total'] / 2**20:.1f} (" + ", ".join(f"{k} {v / 2**20:.1f}" for v, k in shown) + ")"


_CPU_MODULES = ("lightslab.core.", "lightslab.bake.")


_PLAIN = (str, bytes, int, float, bool, type(None), np.ndarray, np.generic, PurePath)
"""Values that hold no GL resource."""


def _plain(v: object) -> bool:
    """Whether ``v`` is a plain value, or a tuple of them (a key, a placement)."""
    return isinstance(v, _PLAIN) or (type(v) is tuple and all(map(_plain, v)))


def _walk(obj: object, seen: set[int], stop: set[int], depth: int) -> int:
    """The bytes under ``obj`` not yet ``seen`` (which it adds to), not through ``stop``."""
    if isinstance(obj, _PLAIN):
        return 0
    if id(obj) in seen or id(obj) in stop or type(obj).__module__.startswith(_CPU_MODULES):
        return 0
    seen.add(id(obj))
    if isinstance(obj, (moderngl.Buffer, moderngl.Renderbuffer, *_TEXTURES)):
        return resource_bytes(obj)
    if depth >= _MAX_DEPTH or isinstance(
        obj, (moderngl.Context, moderngl.Program, moderngl.VertexArray, moderngl.Sampler)
    ):
        return 0
    if isinstance(obj, moderngl.Framebuffer):
        return sum(_walk(a, seen, stop, depth + 1) for a in (*obj.color_attachments, obj.depth_attachment))
    if isinstance(obj, Mapping):
        return sum(_walk(v, seen, stop, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple, set, frozenset)):
        if all(map(_plain, obj)):  # (keys, placements: no recursion)
            return 0
        return sum(_walk(v, seen, stop, depth + 1) for v in obj)
    if dataclasses.is_dataclass(obj) or type(obj).__module__.startswith("lightslab."):
        values: Iterable[object] = vars(obj).values() if hasattr(obj, "__dict__") else ()
        slots = getattr(type(obj), "__slots__", ())
        values = [*values, *(getattr(obj, s, None) for s in ([slots] if isinstance(slots, str) else slots))]
        return sum(_walk(v, seen, stop, depth + 1) for v in values)
    return 0
