"""Packing images into the layers of a 2D texture array: the light-field atlas's squares
(``render/field_atlas.py``) and the VQ atlas's word images and codebooks
(``render/vq_atlas.py``). The bake's budget (``bake/budget.py``) sizes both ahead."""

from __future__ import annotations

__all__ = [
    "ATLAS_BYTES_PER_TEXEL",
    "BOOK_WIDTH",
    "LAYER_STEP",
    "book_layout",
    "pack_layers",
    "pack_rects",
    "shelf_pack",
]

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


RECT_WIDTHS = (256, 512, 1024, 1536, 2048, 3072, 4096)
"""Layer widths ``pack_rects`` tries."""


def pack_rects(
    rects: list[tuple[int, int]], max_texture_size: int, max_array_layers: int
) -> tuple[list[tuple[int, int, int]], tuple[int, int, int]] | None:
    """Shelf-pack (w, h) rectangles (sorted by height) into the layers of a texture array,
    trying the layer widths of ``RECT_WIDTHS`` and keeping the smallest area: (places,
    (w, h, layers)); None when no width fits ``max_array_layers``."""
    biggest = max([max(w, h) for w, h in rects] + [1])  # layers are square: the taller side too
    best = None
    for width in sorted({min(max_texture_size, x) for x in RECT_WIDTHS}):
        if width < biggest:
            continue
        packed = shelf_pack(rects, width)
        layers = (max(p[0] for p in packed) + 1) if packed else 1
        used_h = max((p[2] + r[1] for p, r in zip(packed, rects, strict=True)), default=1)
        used_w = max((p[1] + r[0] for p, r in zip(packed, rects, strict=True)), default=1)
        size = (width, width, layers) if layers > 1 else (used_w, used_h, 1)
        if layers > max_array_layers:
            continue
        if best is None or size[0] * size[1] * size[2] < best[1][0] * best[1][1] * best[1][2]:
            best = (packed, size)
    return best


BOOK_WIDTH = 2048
"""Widest row and tallest layer of a VQ codebook texture, in texels."""


def book_layout(
    count: int, tile: tuple[int, int], max_texture_size: int
) -> tuple[int, int, tuple[int, int, int]]:
    """(tiles per row, tiles per layer, (w, h, layers)) of a codebook texture of ``count``
    codeword tiles of ``tile`` (w, h) texels, in rows of at most ``BOOK_WIDTH`` texels (the
    caller refuses more layers than the device has)."""
    side = min(BOOK_WIDTH, max_texture_size)
    per_row = side // tile[0]
    rows_per_layer = side // tile[1]
    per_layer = per_row * rows_per_layer
    layers = -(-max(count, 1) // per_layer)
    rows = rows_per_layer if layers > 1 else -(-max(count, 1) // per_row)
    return per_row, per_layer, (per_row * tile[0], rows * tile[1], layers)
