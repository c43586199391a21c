"""GPU layout of vector-quantised light fields (docs/METHOD.md §6; encoder in ``bake/vq.py``).

The GPU holds only indices and codebooks; ``shaders/lf_vq.glsl`` decodes in the fragment
shader, behind the same ``lf_geometry`` / ``lf_ambient`` / ``lf_union`` functions as the
uncompressed ``FieldAtlas`` (define ``COMPRESSED``):

- ``index``  R32UI array: one word per block,
  ``geometry | ambient << GB | range class << (GB + AB) | d0 << (GB + AB + 2)``.
  A slab is an image of (N_uv/BU · N_st/BS) × (N_uv/BV · N_st/BT) words (x = block u · blocks
  per tile side + block s, as the uncompressed atlas lays out texels); slabs of every object
  are shelf-packed into the layers. Read with ``texelFetch`` (indices cannot be filtered).
- ``geometry`` RGBA8 array: geometry codewords as tiles of BU·(BS+1) × BV·(BT+1) texels (per
  camera-plane sample a patch of the block plus one overlap row and column), so that one
  hardware-bilinear fetch inside a tile filters exactly like the uncompressed atlas.
- ``ambient`` RGBA16 array: ambient codewords, same tiling (16 bits, as the uncompressed
  atlas: 8-bit albedo steps alone cost 0.0048 FLIP on the demo).
- ``union`` R8 array: each slab's union coverage tile (``field_atlas.union_coverage`` of the
  decoded coverage), which lets shadow tests skip objects a light ray misses.

Codebooks of all objects are concatenated; each slab record carries its object's first
geometry and ambient codeword (the ``w`` of ``place`` and ``union_place``). Objects whose
codebooks and indices are identical (two identical arms) share everything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.bake import vq_codec as vq
from lightslab.bake.fields import unorm16
from lightslab.bake.vq_codec import CompressedFields
from lightslab.core.errors import GLLimitError, LightslabError
from lightslab.core.packing import book_layout, pack_rects
from lightslab.gl.context import GLLimits, gl_limits
from lightslab.gl.resources import check_made
from lightslab.render.field_atlas import union_coverage
from lightslab.render.lf_common import Unit, set_uniform

INDEX_UNIT = Unit.VQ_INDEX
UNION_UNIT = Unit.VQ_UNION
"""Texture units of the index and union textures (0 and 1 hold the codebooks, as the
uncompressed atlas's ambient and geometry; the renderer's G-buffer and visibility use 2..11)."""


@dataclass
class VQSlabPlace:
    layer: int
    x0: int
    y0: int
    """Place of the slab's block words in ``index`` (in words)."""
    union_layer: int
    union_x0: int
    union_y0: int
    geometry_base: int
    """First geometry codeword of the object in ``geometry``."""
    ambient_base: int


def _bits(n: int) -> int:
    return max(1, math.ceil(math.log2(max(n, 2))))


class VQAtlas:
    """Indices and codebooks of compressed objects in four texture arrays."""

    def __init__(
        self, ctx: moderngl.Context, fields: dict[str, CompressedFields], limits: GLLimits | None = None
    ) -> None:
        self.ctx = ctx
        limits = limits or gl_limits(ctx)
        blocks = {f.block for f in fields.values()}
        if len(blocks) > 1:
            raise LightslabError(
                f"the bundle's objects are compressed with different blocks {sorted(blocks)}: "
                "re-bake them with one --block"
            )
        self.block = blocks.pop() if blocks else vq.DEFAULT_BLOCK
        self.tile = vq.codeword_tile(self.block)
        # Identical objects (same codebooks and indices) share GPU memory.
        unique: dict[tuple, CompressedFields] = {}
        self._keys: dict[str, tuple] = {}
        for name, f in fields.items():
            key = _content_key(f)
            unique.setdefault(key, f)
            self._keys[name] = key
        kg = max((len(f.codebooks.geometry) for f in unique.values()), default=1)
        ka = max((len(f.codebooks.ambient) for f in unique.values()), default=1)
        self.geometry_bits, self.ambient_bits = _bits(kg), _bits(ka)
        if self.geometry_bits + self.ambient_bits + vq.DEPTH_BITS + vq.RANGE_BITS > vq.INDEX_BITS:
            raise LightslabError(
                f"codebooks of {kg} geometry and {ka} ambient codewords do not fit the 32-bit "
                "block word: re-bake with a smaller --vq"
            )

        # ---- block words: shelf-pack every slab's word image
        items: list[tuple[int, int, str, int]] = []  # (w, h, key, slab)
        for key, f in unique.items():
            nu, nv, ns, nt = vq.block_grid((f.uv, f.uv, f.st, f.st), self.block)
            for k in sorted(f.slabs):
                items.append((nu * ns, nv * nt, key, k))
        order = sorted(range(len(items)), key=lambda i: -items[i][1])
        if any(max(it[:2]) > limits.max_texture_size for it in items):
            raise GLLimitError(
                f"a slab's block words exceed GL_MAX_TEXTURE_SIZE {limits.max_texture_size} of "
                f"{limits.renderer}; bake with smaller --uv/--st"
            )
        rects = [items[i][:2] for i in order]
        packed, self.size = _best_pack(rects, limits, "block words")
        index_places = {(items[i][2], items[i][3]): p for i, p in zip(order, packed, strict=True)}

        # ---- union tiles (N_st², one per slab)
        uitems = [(f.st, f.st, key, k) for key, f in unique.items() for k in sorted(f.slabs)]
        uorder = sorted(range(len(uitems)), key=lambda i: -uitems[i][1])
        upacked, self.union_size = _best_pack([uitems[i][:2] for i in uorder], limits, "union tiles")
        union_places = {(uitems[i][2], uitems[i][3]): p for i, p in zip(uorder, upacked, strict=True)}

        # ---- codebooks: concatenated, tiled
        g_base, a_base, ng, na = {}, {}, 0, 0
        for key, f in unique.items():
            g_base[key], a_base[key] = ng, na
            ng += len(f.codebooks.geometry)
            na += len(f.codebooks.ambient)
        sizes = []
        for count in (ng, na):  # (tiles per row and per layer: the tile's and the device's alone)
            per_row, per_layer, size = book_layout(count, self.tile, limits.max_texture_size)
            if size[2] > limits.max_array_layers:
                raise GLLimitError(
                    f"{count} codewords need {size[2]} texture-array layers, more than "
                    f"GL_MAX_ARRAY_TEXTURE_LAYERS {limits.max_array_layers} of {limits.renderer}"
                )
            sizes.append(size)
        self.book_size, self.ambient_size = sizes
        self.tiles_per_row, self.tiles_per_layer = per_row, per_layer

        self.index = ctx.texture_array(self.size, 1, dtype="u4")
        self.geometry = ctx.texture_array(self.book_size, 4, dtype="f1")
        self.ambient = ctx.texture_array(self.ambient_size, 4, dtype="nu2")
        self.union = ctx.texture_array(self.union_size, 1, dtype="f1")
        check_made(
            ctx,
            "the compressed fields' atlas",
            (self.index, self.geometry, self.ambient, self.union),
            "; bake smaller fields (lightslab bake --budget)",
        )
        self.index.filter = (moderngl.NEAREST, moderngl.NEAREST)
        for tex in (self.geometry, self.ambient, self.union):
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        for tex in (self.index, self.geometry, self.ambient, self.union):
            tex.repeat_x = tex.repeat_y = False
        self._write_books(unique)

        self.places: dict[tuple[str, int], VQSlabPlace] = {}
        shift_a, shift_d = self.geometry_bits, self.geometry_bits + self.ambient_bits
        for key, f in unique.items():
            for k in sorted(f.slabs):
                s = f.slabs[k]
                words = (
                    s.geometry_index.astype(np.uint32)
                    | (s.ambient_index.astype(np.uint32) << shift_a)
                    | (s.depth_range.astype(np.uint32) << shift_d)
                    | (s.depth_offset.astype(np.uint32) << (shift_d + vq.RANGE_BITS))
                )
                nu, nv, ns, nt = words.shape
                # [bu, bv, bs, bt] -> row y = bv * nt + bt, column x = bu * ns + bs
                img = np.ascontiguousarray(words.transpose(1, 3, 0, 2).reshape(nv * nt, nu * ns))
                layer, x0, y0 = index_places[(key, k)]
                self.index.write(img.tobytes(), viewport=(x0, y0, layer, nu * ns, nv * nt, 1))
                u = union_coverage(vq.decode_coverage(f, s), k, f.box_half, f.uv, f.st)  # [js, jt]
                # rounded up: the union must stay non-zero wherever a lookup can find coverage
                u8 = np.ascontiguousarray(np.ceil(np.clip(u, 0.0, 1.0) * 255.0).astype(np.uint8).T)
                ul, ux, uy = union_places[(key, k)]
                self.union.write(u8.tobytes(), viewport=(ux, uy, ul, f.st, f.st, 1))
                self.places[(key, k)] = VQSlabPlace(layer, x0, y0, ul, ux, uy, g_base[key], a_base[key])

        self.bytes_by_object = {name: vq.gpu_bytes(f) for name, f in fields.items()}

    def _write_books(self, unique) -> None:
        """Every object's codebooks, concatenated in ``unique``'s order (the order of the bases)."""
        tw, th = self.tile
        for tex, books, dtype in (
            (self.geometry, [f.codebooks.geometry for f in unique.values()], np.uint8),
            # uint8 ambient codebooks (bundles from before 16-bit ambient) become uint16
            (self.ambient, [unorm16(f.codebooks.ambient) for f in unique.values()], np.uint16),
        ):
            allbooks = np.concatenate(books) if books else np.zeros((0, 1, 1, 1, 1, 4), dtype)
            # (K, BU, BV, BS+1, BT+1, 4) -> tiles: row y = bv * (BT+1) + t, column x = bu * (BS+1) + s
            k = len(allbooks)
            tiles = allbooks.transpose(0, 2, 4, 1, 3, 5).reshape(k, th, tw, 4)
            layers = tex.layers
            per_layer = self.tiles_per_layer
            for layer in range(layers):
                chunk = tiles[layer * per_layer : (layer + 1) * per_layer]
                n = len(chunk)
                if n == 0:
                    break
                rows = -(-n // self.tiles_per_row)
                pad = np.zeros((rows * self.tiles_per_row - n, th, tw, 4), dtype)
                grid = np.concatenate([chunk, pad]).reshape(rows, self.tiles_per_row, th, tw, 4)
                img = np.ascontiguousarray(
                    grid.transpose(0, 2, 1, 3, 4).reshape(rows * th, self.tiles_per_row * tw, 4)
                )
                tex.write(img.tobytes(), viewport=(0, 0, layer, img.shape[1], img.shape[0], 1))

    # ------------------------------------------------------------------ renderer interface
    def defines(self) -> dict[str, object]:
        bu, bv, bs, bt = self.block
        return {
            "COMPRESSED": 1,
            "VQ_BU": bu,
            "VQ_BV": bv,
            "VQ_BS": bs,
            "VQ_BT": bt,
            "VQ_GEOMETRY_BITS": self.geometry_bits,
            "VQ_AMBIENT_BITS": self.ambient_bits,
            "VQ_DEPTH_RANGE0": float(vq.DEPTH_RANGES[0]),
            "VQ_DEPTH_UNIT": float(vq.DEPTH_UNIT_TEXELS),
        }

    def bind(self, prog: moderngl.Program) -> None:
        """Set this atlas's samplers and uniforms on a program (the codebooks take the units
        of the uncompressed ambient and geometry textures, 0 and 1)."""
        values = {
            "u_vq_index": INDEX_UNIT,
            "u_vq_union": UNION_UNIT,
            "u_vq_book_inv": (1.0 / self.book_size[0], 1.0 / self.book_size[1]),
            "u_vq_ambient_inv": (1.0 / self.ambient_size[0], 1.0 / self.ambient_size[1]),
            "u_vq_union_inv": (1.0 / self.union_size[0], 1.0 / self.union_size[1]),
            "u_vq_tiles": (self.tiles_per_row, self.tiles_per_layer),
        }
        for name, value in values.items():
            set_uniform(prog, name, value)

    def textures(self) -> dict[int, moderngl.Texture]:
        """The four textures by the units the programs read them on (``bind``)."""
        return {
            Unit.AMBIENT: self.ambient,
            Unit.GEOMETRY: self.geometry,
            INDEX_UNIT: self.index,
            UNION_UNIT: self.union,
        }

    @property
    def gpu_bytes(self) -> int:
        """Bytes of the four textures as allocated (packing slack included)."""
        w, h, n = self.size
        books = sum(bw * bh * bn * b for (bw, bh, bn), b in ((self.book_size, 4), (self.ambient_size, 8)))
        uw, uh, un = self.union_size
        return w * h * n * 4 + books + uw * uh * un

    def place(self, name: str, slab: int) -> VQSlabPlace | None:
        return self.places.get((self._keys[name], slab))

    def release(self) -> None:
        for tex in (self.index, self.geometry, self.ambient, self.union):
            tex.release()


def _content_key(f: CompressedFields) -> tuple:
    """Objects with the same key have the same compressed fields: the same arrays (shared by
    compress_fields between identical parts and by read_bundle between identical components)."""
    books = f.codebooks
    arrays = tuple(
        (k, id(sl.geometry_index), id(sl.ambient_index), id(sl.depth_offset))
        for k, sl in sorted(f.slabs.items())
    )
    return (f.uv, f.st, tuple(f.box_center), tuple(f.box_half), id(books.geometry), id(books.ambient),
            id(books.geometry_range), arrays)  # fmt: skip


def _best_pack(rects: list[tuple[int, int]], limits: GLLimits, what: str):
    """``pack_rects`` on this device, refused with the limits named when nothing fits."""
    best = pack_rects(rects, limits.max_texture_size, limits.max_array_layers)
    if best is None:
        raise GLLimitError(
            f"the bundle's {what} do not fit GL_MAX_ARRAY_TEXTURE_LAYERS {limits.max_array_layers} "
            f"layers of GL_MAX_TEXTURE_SIZE {limits.max_texture_size} on {limits.renderer}"
        )
    return best
