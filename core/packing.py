"""Packing square images into the layers of a 2D texture array (the light-field atlas,
``render/field_atlas.py``; the bake's budget, ``bake/budget.py``, sizes it ahead)."""

from __future__ import annotations

__all__ = ["ATLAS_BYTES_PER_TEXEL", "LAYER_STEP", "pack_layers", "shelf_pack"]

ATLAS_BYTES_PER_TEXEL = 8 + 8
"""Bytes of one texel of the light-field atlas: its two RGBA16 arrays (ambient, geometry)."""


def shelf_pack(rects: list[tuple[int, int]], layer_size: int) -> list[tuple[int, int, int]]:
    """(layer, x0, y0) for rectangles (w, h), packed in order into square layers."""
    places: list[tuple[int, int, int]] = []
    layer, shelf_y, shelf_h, x = 0, 0, 0, 0
    for w, h in rects:
        if x + w > layer_size:  # next shelf
            shelf_y, x, shelf_h = shelf_y + shelf_h, 0, 0
        if shelf_y + h > layer_size:  # next layer
            layer, shelf_y, x, shelf_h = layer + 1, 0, 0, 0
        places.append((layer, x, shelf_y))
        x += w
        shelf_h = max(shelf_h, h)
    return places


LAYER_STEP = 256
"""Layer sizes tried by ``pack_layers`` are multiples of this."""


def pack_layers(
    sides: list[int], max_texture_size: int, max_array_layers: int
) -> tuple[int, list[tuple[int, int, int]], int, int]:
    """(layer size, (layer, x0, y0) per square, layers, layer height) of the smallest array.

    Slab atlases are squares of N_uv·N_st texels and come in a few sizes; in square layers of
    one fixed size most of a layer can stay empty (the demo with the duck at 16 x 128 and the
    bunny at 16 x 96: 1152 MiB in 2048² layers for 886 MiB of fields). Every layer size from
    the largest square up to GL_MAX_TEXTURE_SIZE, in steps of LAYER_STEP, is shelf-packed and
    the one with the fewest texels kept (a single layer is only as tall as what it holds);
    ties go to the smaller size. Arrays over GL_MAX_ARRAY_TEXTURE_LAYERS are the caller's to
    refuse.
    """
    max_side = max(sides, default=1)
    top = max(max_texture_size, max_side)
    start = -(-max_side // LAYER_STEP) * LAYER_STEP
    best = None
    for size in [max_side, *range(start, top + 1, LAYER_STEP)]:
        size = min(size, top)
        places = shelf_pack([(s, s) for s in sides], size)
        layers = (max(p[0] for p in places) + 1) if places else 1
        used = max((p[2] + s for p, s in zip(places, sides, strict=True)), default=1)
        height = size if layers > 1 else used
        texels = size * height * layers
        fits = layers <= max_array_layers
        key = (not fits, texels, size)
        if best is None or key < best[0]:
            best = (key, (size, places, layers, height))
    return best[1]
