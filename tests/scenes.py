"""Small scenes and fields shared by the tests: a ball on a 3 x 3 floor (the light-field, VQ
and hard-case tests'), random fields in the bundle layout (the bundle and hull tests'), and
the check that a kept renderer's frame is a fresh renderer's (``assert_as_fresh``)."""

from __future__ import annotations

import moderngl
import numpy as np

from lightslab.bake.fields import ObjectFields, SlabFields
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.render.lightfield import LightFieldRenderer


def ball_on_floor(spot: bool = True) -> Scene:
    """A red ball of radius 0.5 on a 3 x 3 floor, a point key light and (``spot``) a blue spot."""
    lights = [Light("key", position=(1.5, 2.5, 1.0), intensity=8.0)]
    if spot:
        lights.append(
            Light("spot", type="spot", position=(-1.0, 2.0, 1.0), direction=(0.4, -1.0, -0.3), intensity=4.0,
                  color=(0.6, 0.8, 1.0), inner_cone_deg=20.0, outer_cone_deg=35.0)
        )  # fmt: skip
    return Scene(
        camera=Camera(position=(0.0, 1.5, 3.5), target=(0.0, 0.4, 0.0)),
        ambient=Ambient(intensity=0.1),
        objects=[
            ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 0.5, "subdivisions": 4}),
                       translation=(0.0, 0.5, 0.0), albedo=(0.8, 0.3, 0.2)),
            ObjectDesc("floor", primitive=Primitive("box", {"extents": [3.0, 0.1, 3.0]}), translation=(0.0, -0.05, 0.0)),
        ],
        lights=lights,
    )  # fmt: skip


def make_fields(
    name: str,
    seed: int,
    uv: int = 3,
    st: int = 4,
    slabs=(0, 1, 4),
    mesh_hash: str | None = None,
    ambient=np.uint16,
) -> ObjectFields:
    """Random fields in the docs/SLAB.md layout (small sizes); ``ambient=np.uint8``: as bundles
    from before 16-bit ambient hold them."""
    rng = np.random.default_rng(seed)
    shape = (uv, uv, st, st, 4)
    return ObjectFields(
        name=name,
        mesh_hash=mesh_hash or f"hash-{name}-{seed}",
        box_center=rng.normal(size=3),
        box_half=rng.uniform(0.1, 2.0, size=3),
        uv=uv,
        st=st,
        slabs={
            k: SlabFields(
                k,
                rng.integers(0, np.iinfo(ambient).max + 1, shape, dtype=ambient),
                rng.integers(0, 65536, shape, dtype=np.uint16),
            )
            for k in slabs
        },
        supersample=2,
        bake_seconds=1.25 + seed,
    )


def assert_as_fresh(ctx, fields, scene: Scene, image: np.ndarray, size: tuple[int, int], what: str = "",
                    options=None) -> None:  # fmt: skip
    """``image`` (a kept renderer's frame of ``scene`` at ``size``) is a fresh renderer's, byte
    for byte: all the kept one carried from frame to frame holds what finding it again gives."""
    fresh = LightFieldRenderer(ctx, fields, scene, options)
    try:
        assert np.array_equal(image, fresh.render(scene, *size)), what
    finally:
        fresh.release()


ALLOCATIONS = ("texture", "depth_texture", "renderbuffer", "depth_renderbuffer")
"""The ``moderngl.Context`` methods that allocate images (``refuse_allocations``)."""


def refuse_allocations(monkeypatch, which) -> list[tuple]:
    """A driver out of memory (GL_OUT_OF_MEMORY, which moderngl does not report) just after an
    image allocation that ``which(method, size, dtype)`` picks (``ALLOCATIONS``' methods), or
    a buffer's (``which("buffer", (bytes,), None)``): ``ctx.error`` reads it once, as GL's
    error flag. Returns the (method, size) refused."""
    refused: list[tuple] = []
    pending = [False]
    error = moderngl.Context.error
    for method in ALLOCATIONS:
        made = getattr(moderngl.Context, method)

        def allocate(ctx, size, *a, _made=made, _method=method, **k):
            if which(_method, tuple(size), k.get("dtype", "f1")):
                pending[0] = True  # (until read: GL keeps the first error)
                refused.append((_method, tuple(size)))
            return _made(ctx, size, *a, **k)

        monkeypatch.setattr(moderngl.Context, method, allocate)
    made_buffer = moderngl.Context.buffer

    def buffer(ctx, data=None, *a, **k):
        size = (len(memoryview(data).cast("B")) if data is not None else int(k.get("reserve", 0)),)
        if which("buffer", size, None):
            pending[0] = True
            refused.append(("buffer", size))
        return made_buffer(ctx, data, *a, **k)

    monkeypatch.setattr(moderngl.Context, "buffer", buffer)

    def read(ctx):
        if pending[0]:
            pending[0] = False
            return "GL_OUT_OF_MEMORY"
        return error.fget(ctx)

    monkeypatch.setattr(moderngl.Context, "error", property(read))
    return refused
