"""``gl.resources``: the bytes a texture, renderbuffer or buffer's format gives, the GPU
memory of named parts found by walking what they keep, and allocations the device refuses."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
from scenes import refuse_allocations

from lightslab.core.errors import GLLimitError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import ObjectDesc, Scene
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.resources import resource_bytes, resources_by_part

ASSETS = Path(__file__).resolve().parents[2] / "lightslab" / "assets"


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


def test_a_mesh_the_device_has_no_memory_for_is_refused_whole(gl_clean, monkeypatch):
    """A driver out of memory for a textured mesh's texture: the upload is refused naming the
    mesh, its part, its sizes and MiB, and nothing of it stays (the parts before it, the
    part's buffers); with memory again the same cache uploads it."""
    truck = ObjectDesc(name="truck", mesh=ASSETS / "CesiumMilkTruck.glb")
    mesh = load_object_mesh(truck)
    textured = next(i for i, p in enumerate(mesh.parts) if p.texture is not None)
    h, w = mesh.parts[textured].texture.shape[:2]
    cache = GpuMeshCache(gl_clean)
    before = gl_clean.info  # (the context stays usable)
    try:
        refused = refuse_allocations(
            monkeypatch, lambda method, size, dtype: size == (w, h) and dtype == "f2"
        )
        with pytest.raises(GLLimitError) as e:
            cache.for_object(truck)
        assert refused == [("texture", (w, h))]
        assert re.search(
            rf"the mesh '[^']*CesiumMilkTruck\.glb', part {textured} \([\d,]+ vertices, [\d,]+ triangles, a {w}x{h} "
            r"texture\): .* \d+\.\d MiB \(GL_OUT_OF_MEMORY\); simplify it",
            str(e.value),
        ), str(e.value)
        assert len(cache) == 0 and cache.byte_size == 0
        monkeypatch.undo()
        assert gl_clean.error == "GL_NO_ERROR" and gl_clean.info == before
        gpu = cache.for_object(truck)
        assert len(gpu.parts) == len(mesh.parts) and gpu.parts[textured].texture is not None
    finally:
        cache.release()
