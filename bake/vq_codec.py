"""VQ codec: the block layout and the codewords' storage (see ``bake/vq.py`` for the method).

Rays are grouped in blocks with their overlap texels (``slab_blocks``); geometry codewords are
8-bit, premultiplied and centred, with a depth range class each (``geometry_to_u8``); a block
holds a geometry index, an ambient index and a depth offset. Here also: the compressed object's
types (``CompressedFields`` and its ``VQSlab``s), their CPU decode to the uncompressed layout,
and their GPU size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from lightslab.bake.fields import BYTES_PER_RAY, ObjectFields, SlabFields, unorm
from lightslab.core import slab as S
from lightslab.core.errors import LightslabError

__all__ = [
    "DEFAULT_BLOCK",
    "DEFAULT_CODEWORDS",
    "DEPTH_BITS",
    "DEPTH_RANGES",
    "DEPTH_UNIT_TEXELS",
    "EMPTY_GEOMETRY",
    "INDEX_BITS",
    "RANGE_BITS",
    "CompressedFields",
    "VQCodebooks",
    "VQSlab",
    "block_grid",
    "codeword_tile",
    "decode_channels",
    "decode_coverage",
    "decode_slab",
    "decompress_object",
    "depth_units",
    "geometry_from_u8",
    "geometry_to_u8",
    "gpu_bytes",
    "parse_block",
    "range_classes",
    "slab_blocks",
    "slab_channels",
    "texel_weights",
    "texture_bytes",
    "tile_texels",
]

DEFAULT_CODEWORDS = 16384
DEFAULT_BLOCK = (1, 1, 4, 4)
DEPTH_BITS = 6
"""Bits of the per-block depth offset d0 (the block word's top byte also holds the range class)."""
RANGE_BITS = 2
"""Bits of the block's depth range class: residuals are in units of DEPTH_RANGES[class]."""
DEPTH_RANGES = (4.0, 8.0, 16.0, 32.0)
"""R per range class, in focal-plane texels: a geometry codeword takes the smallest that holds
its depth residuals (see ``bake/vq.py``); R of class k is 4·2^k (the shader's rule)."""
DEPTH_UNIT_TEXELS = 0.5
"""d0 is counted in units of this many focal-plane texels of the block's first camera-plane
sample (but at least 1/255 of depth01, so that 8 bits span the box): finer than the
codewords' residual needs, coarse enough that smooth surfaces give small, predictable steps."""
assert DEPTH_RANGES == tuple(DEPTH_RANGES[0] * 2**k for k in range(1 << RANGE_BITS))  # the shader's rule
INDEX_BITS = 32
"""The GPU index word: geometry index | ambient index | depth offset."""


@dataclass
class VQCodebooks:
    """The two codebooks of one object, in the GPU's texel layout."""

    block: tuple[int, int, int, int]
    geometry: np.ndarray
    """(K_g, BU, BV, BS+1, BT+1, 4) uint8: 128 + 127·(c·r/R, ·, c·ox, c·oy), 255·c; 0 = empty."""
    ambient: np.ndarray
    """(K_a, BU, BV, BS+1, BT+1, 4) uint16 unorm: sRGB albedo, 1 (uint8 in bundles from before
    16-bit ambient: same meaning, ``fields.unorm``)."""
    geometry_range: np.ndarray = field(default=None)  # type: ignore[assignment]
    """(K_g,) uint8: each geometry codeword's depth range class (c·r in DEPTH_RANGES[class])."""
    train_seconds: float = 0.0
    """Wall time of training and encoding this object."""


@dataclass
class VQSlab:
    """One compressed slab: per block a geometry index, an ambient index and a depth offset.

    ``ambient`` and ``geometry`` decode to the uncompressed layout on demand (tests, tools,
    anything that wants raw arrays); the renderer never asks for them.
    """

    slab: int
    geometry_index: np.ndarray
    """(NBU, NBV, NBS, NBT) uint16; 0 = every ray of the block misses."""
    ambient_index: np.ndarray
    """(NBU, NBV, NBS, NBT) uint16."""
    depth_offset: np.ndarray
    """(NBU, NBV, NBS, NBT) uint8 < 2^DEPTH_BITS: d0 in units of ``depth_units``."""
    owner: CompressedFields | None = field(default=None, repr=False, compare=False)
    _decoded: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)

    def _decode(self) -> tuple[np.ndarray, np.ndarray]:
        if self._decoded is None:
            if self.owner is None:
                raise ValueError("VQSlab without its object: cannot decode")
            self._decoded = decode_slab(self.owner, self)
        return self._decoded

    @property
    def depth_range(self) -> np.ndarray:
        """(NBU, NBV, NBS, NBT) uint8: the depth range class of each block's codeword."""
        assert self.owner is not None and self.owner.codebooks is not None
        return self.owner.codebooks.geometry_range[self.geometry_index]

    @property
    def ambient(self) -> np.ndarray:
        return self._decode()[0]

    @property
    def geometry(self) -> np.ndarray:
        return self._decode()[1]


@dataclass
class CompressedFields(ObjectFields):
    """An object whose fields are vector-quantised: ``slabs`` holds ``VQSlab``s."""

    codebooks: VQCodebooks | None = None
    gpu_bytes: int = 0
    """Bytes of GPU textures this object needs (indices + codebooks, see ``gpu_bytes``)."""

    @property
    def raw_bytes(self) -> int:  # what the uncompressed fields would take, as baked now
        return self.ray_count * BYTES_PER_RAY

    @property
    def block(self) -> tuple[int, int, int, int]:
        assert self.codebooks is not None
        return self.codebooks.block


def parse_block(block: object) -> tuple[int, int, int, int]:
    """(BU, BV, BS, BT) from a tuple or a "2x2x2x2" string; LightslabError otherwise."""
    parts: list[object]
    if isinstance(block, str):
        parts = block.lower().replace(",", "x").split("x")
    else:
        parts = list(block)  # type: ignore[call-overload]
    try:
        vals = [int(p) for p in parts]  # type: ignore[call-overload]
    except (TypeError, ValueError):
        vals = []
    if len(vals) != 4 or any(isinstance(p, bool) for p in parts) or not all(1 <= v <= 8 for v in vals):
        raise LightslabError(
            f"--block: expected four integers 1..8 (u, v, s, t samples, e.g. 2x2x2x2), got {block!r}"
        )
    return (vals[0], vals[1], vals[2], vals[3])


# --------------------------------------------------------------------------- channels


def tile_texels(f: ObjectFields, slab: int) -> np.ndarray:
    """(N_uv, N_uv) focal-plane texel of each camera-plane sample in depth01 units.

    Each sample is baked over its own tight window (``slab.windows`` with its slopes); the
    shader's texel is 2·max(W_b, W_e)/N_st, and depth01 = (A/h_a + 1)/2 spans 2·h_a.
    """
    us = S.uv_samples(f.uv)
    wb, we = S.windows(f.box_half, slab, us[:, None], us[None, :])
    return (np.maximum(wb, we) / (f.st * float(S.slab_depth_half(slab, f.box_half)))).astype(np.float32)


def depth_units(f: ObjectFields, slab: int, block: tuple[int, int, int, int]) -> np.ndarray:
    """(NBU, NBV, NBS, NBT) depth01 unit of each block's offset d0 (see DEPTH_UNIT_TEXELS)."""
    bu, bv, bs, bt = block
    first = tile_texels(f, slab)[::bu, ::bv]  # the block's first camera-plane sample
    unit = np.maximum(DEPTH_UNIT_TEXELS * first, 1.0 / ((1 << DEPTH_BITS) - 1)).astype(np.float32)
    nu, nv, ns, nt = block_grid((f.uv, f.uv, f.st, f.st), block)
    return np.broadcast_to(unit[:, :, None, None], (nu, nv, ns, nt))


def slab_channels(sf, box_half: np.ndarray) -> tuple[np.ndarray, ...]:
    """What the renderer reads of one slab, straight (not premultiplied), float32.

    Returns coverage c (U,V,S,T), depth01 z, octahedral normal code o (…, 2) in [-1, 1] in the
    slab frame with the pole at -A (as ``render/field_atlas.py`` uploads it), sRGB albedo
    (…, 3) in [0, 1].
    """
    amb = np.asarray(sf.ambient)
    geo = np.asarray(sf.geometry)
    c = unorm(amb[..., 3])
    z = geo[..., 0].astype(np.float32) / 65535.0
    o = np.stack(S.slab_frame_codes(geo[..., 1:3], sf.slab), axis=-1)
    rgb = unorm(amb[..., :3])
    return c, z, o, rgb


def block_grid(shape: tuple[int, ...], block: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    return tuple(-(-n // b) for n, b in zip(shape, block, strict=True))  # type: ignore[return-value]


def _patches(a: np.ndarray, block: tuple[int, int, int, int]) -> np.ndarray:
    """(U,V,S,T,C) -> (NBU,NBV,NBS,NBT, BU,BV,BS+1,BT+1, C): blocks with the overlap texels."""
    bu, bv, bs, bt = block
    nu, nv, ns, nt = block_grid(a.shape[:4], block)
    u, v, s, t = a.shape[:4]
    pad = [(0, nu * bu - u), (0, nv * bv - v), (0, ns * bs + 1 - s), (0, nt * bt + 1 - t), (0, 0)]
    a = np.pad(a, pad, mode="edge").reshape(nu, bu, nv, bv, ns * bs + 1, nt * bt + 1, a.shape[-1])
    w = sliding_window_view(a, (bs + 1, bt + 1), axis=(4, 5))[:, :, :, :, ::bs, ::bt]
    # (nu, bu, nv, bv, ns, nt, C, bs+1, bt+1) -> (nu, nv, ns, nt, bu, bv, bs+1, bt+1, C)
    return np.ascontiguousarray(w.transpose(0, 2, 4, 5, 1, 3, 7, 8, 6))


def texel_weights(block: tuple[int, int, int, int]) -> np.ndarray:
    """(BS+1, BT+1): sqrt of how much the bilinear lookups of a block's range use each texel
    (½ at the overlap edges, which the neighbouring block's range uses too)."""
    _, _, bs, bt = block
    ws = np.r_[0.5, np.ones(bs - 1), 0.5]
    wt = np.r_[0.5, np.ones(bt - 1), 0.5]
    return np.sqrt(ws[:, None] * wt[None, :]).astype(np.float32)


def _dilated(hit: np.ndarray) -> np.ndarray:
    """Texels within one ring (in s, t) of a hit: the ones a bilinear lookup of a hit uses."""
    p = np.pad(hit, [(0, 0), (0, 0), (1, 1), (1, 1)])
    s, t = hit.shape[2:]
    out = np.zeros_like(hit)
    for dy in range(3):
        for dx in range(3):
            out |= p[:, :, dy : dy + s, dx : dx + t]
    return out


@dataclass
class _SlabBlocks:
    slab: int
    grid: tuple[int, int, int, int]
    nonempty: np.ndarray  # (nb,) bool
    d0q: np.ndarray  # (nb,) uint8
    geo: np.ndarray  # (n_nonempty, BU,BV,BS+1,BT+1, 4) float32: c·r (texels), c, c·ox, c·oy
    rgb: np.ndarray  # (n_nonempty, BU,BV,BS+1,BT+1, 3) float32 (unused texels filled)


def slab_blocks(f: ObjectFields, k: int, block: tuple[int, int, int, int], tw: np.ndarray) -> _SlabBlocks:
    c, z, o, rgb = slab_channels(f.slabs[k], f.box_half)
    tau = np.broadcast_to(tile_texels(f, k)[:, :, None, None], c.shape)
    used = _dilated(c > 0).astype(np.float32)
    stack = np.concatenate([c[..., None], z[..., None], o, rgb, used[..., None], tau[..., None]], axis=-1)
    p = _patches(stack, block)
    grid = p.shape[:4]
    p = p.reshape(-1, *p.shape[4:])
    nonempty = p[..., 0].reshape(len(p), -1).max(axis=1) > 0
    p = p[nonempty]
    pc, pz, po, prgb, pused, ptau = p[..., 0], p[..., 1], p[..., 2:4], p[..., 4:7], p[..., 7], p[..., 8]
    w = pc * (tw * tw)
    d0 = (w * pz).reshape(len(p), -1).sum(1) / np.maximum(w.reshape(len(p), -1).sum(1), 1e-12)
    unit = depth_units(f, k, block).reshape(-1)[nonempty]
    d0q = np.clip(np.round(d0 / unit), 0, (1 << DEPTH_BITS) - 1)
    res = (pz - (d0q * unit).astype(np.float32)[:, None, None, None, None]) / ptau  # texels
    res = np.clip(res, -DEPTH_RANGES[-1], DEPTH_RANGES[-1])
    geo = np.stack([pc * res, pc, pc * po[..., 0], pc * po[..., 1]], axis=-1).astype(np.float32)
    # Albedo of texels no lookup of a hit uses: the block's mean, so that they cost nothing.
    # Summed in float64, the mean of equal float32 values is exactly that value (a uniform
    # albedo stays one vector).
    n_used = pused.reshape(len(p), -1).sum(1)
    prgb64 = prgb.astype(np.float64) * pused[..., None]
    mean = prgb64.reshape(len(p), -1, 3).sum(1) / np.maximum(n_used, 1)[:, None]
    prgb = np.where(pused[..., None] > 0, prgb, mean[:, None, None, None, None, :]).astype(np.float32)
    full = np.zeros(len(nonempty), dtype=np.uint8)
    full[nonempty] = d0q.astype(np.uint8)
    return _SlabBlocks(k, grid, nonempty, full, geo, prgb)


def range_classes(v: np.ndarray) -> np.ndarray:
    """(K,) smallest class of DEPTH_RANGES holding each codeword's depth residual c·r (texels)."""
    peak = np.abs(v[..., 0]).reshape(len(v), -1).max(axis=1)
    ranges = np.asarray(DEPTH_RANGES, dtype=np.float32)
    return np.minimum(np.searchsorted(ranges, peak), len(ranges) - 1).astype(np.uint8)


def geometry_to_u8(v: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Codewords (K, ..., 4) of c·r in texels, c, c·ox, c·oy -> the 8-bit codebook texels:
    128 + 127 x for the centred channels (zero exact; c·r divided by its class's range) and
    255 c for coverage."""
    v = v.copy()
    v[..., 0] /= np.asarray(DEPTH_RANGES, dtype=np.float32)[classes].reshape(-1, *(1,) * (v.ndim - 2))
    q = np.empty(v.shape, dtype=np.uint8)
    centred = np.clip(np.round(128.0 + 127.0 * v), 1, 255)
    q[..., 0], q[..., 2], q[..., 3] = centred[..., 0], centred[..., 2], centred[..., 3]
    q[..., 1] = np.clip(np.round(255.0 * v[..., 1]), 0, 255)
    return q


def geometry_from_u8(q: np.ndarray, classes: np.ndarray | None = None) -> np.ndarray:
    """Inverse of ``geometry_to_u8``; without classes c·r stays in units of its range."""
    v = (q.astype(np.float32) - 128.0) / 127.0
    v[..., 1] = q[..., 1].astype(np.float32) / 255.0
    if classes is not None:
        v[..., 0] *= np.asarray(DEPTH_RANGES, dtype=np.float32)[classes].reshape(-1, *(1,) * (v.ndim - 2))
    return v


EMPTY_GEOMETRY = np.array([128, 0, 128, 128], dtype=np.uint8)
"""The texel of the empty codeword 0: no coverage, zero residual and normal."""


# --------------------------------------------------------------------------- decoding (CPU)


def _blocks_to_rays(a: np.ndarray, block: tuple[int, int, int, int], shape: tuple[int, ...]) -> np.ndarray:
    """(NBU,NBV,NBS,NBT, BU,BV,BS,BT, C) -> (U,V,S,T,C), cropped to the slab's shape."""
    nu, nv, ns, nt, bu, bv, bs, bt, ch = a.shape
    r = a.transpose(0, 4, 1, 5, 2, 6, 3, 7, 8).reshape(nu * bu, nv * bv, ns * bs, nt * bt, ch)
    return r[: shape[0], : shape[1], : shape[2], : shape[3]]


def decode_channels(f: CompressedFields, vs: VQSlab) -> tuple[np.ndarray, ...]:
    """Decoded (c, z, o, rgb) of one slab, the inverse of ``slab_channels`` up to the VQ error
    (each texel from its own block's codeword, not from the overlap of the previous one)."""
    assert f.codebooks is not None
    bu, bv, bs, bt = block = f.codebooks.block
    g = geometry_from_u8(f.codebooks.geometry[vs.geometry_index][..., :bs, :bt, :])
    g[..., 0] *= np.asarray(DEPTH_RANGES, dtype=np.float32)[vs.depth_range][..., None, None, None, None]
    a = unorm(f.codebooks.ambient[vs.ambient_index][..., :bs, :bt, :3])
    shape = (f.uv, f.uv, f.st, f.st)
    g = _blocks_to_rays(g, block, shape)
    a = _blocks_to_rays(a, block, shape)
    d0 = vs.depth_offset.astype(np.float32) * depth_units(f, vs.slab, block)
    d0 = np.repeat(np.repeat(np.repeat(np.repeat(d0, bu, 0), bv, 1), bs, 2), bt, 3)
    d0 = d0[: shape[0], : shape[1], : shape[2], : shape[3]]
    tau = tile_texels(f, vs.slab)[:, :, None, None]
    c = np.clip(g[..., 1], 0.0, 1.0)
    hit = c > 1e-6
    safe = np.where(hit, c, 1.0)
    z = np.where(hit, d0 + g[..., 0] / safe * tau, 1.0)
    o = np.where(hit[..., None], g[..., 2:4] / safe[..., None], 0.0)
    return c, np.clip(z, 0.0, 1.0), np.clip(o, -1.0, 1.0), a


def decode_slab(f: CompressedFields, vs: VQSlab) -> tuple[np.ndarray, np.ndarray]:
    """(ambient uint16, geometry uint16) of one compressed slab in the bundle layout (SLAB.md)."""
    c, z, o, rgb = decode_channels(f, vs)
    c16 = np.round(c * 65535.0).astype(np.uint16)
    hit = c16 > 0
    v = S.oct_decode(o)
    n_loc = np.stack([-v[..., 2], v[..., 0], v[..., 1]], axis=-1)
    n_obj = S.slab_object_dir(vs.slab, n_loc)
    us = S.uv_samples(f.uv)
    d = np.stack(np.broadcast_arrays(1.0, us[:, None], us[None, :]), axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    diffuse = np.maximum(0.0, -np.einsum("uvstc,uvc->uvst", n_loc, d))
    ambient = np.empty((*c.shape, 4), dtype=np.uint16)
    ambient[..., :3] = np.round(rgb * 65535.0)
    ambient[..., 3] = c16
    geometry = np.empty((*c.shape, 4), dtype=np.uint16)
    geometry[..., 0] = np.where(hit, np.round(z * 65535.0), 65535)
    octa = np.where(hit[..., None], S.oct_encode(n_obj), 0.0)
    geometry[..., 1:3] = np.round((octa + 1.0) * 0.5 * 65535.0)
    geometry[..., 3] = np.where(hit, np.round(np.clip(diffuse, 0.0, 1.0) * 65535.0), 0)
    return ambient, geometry


def decompress_object(f: CompressedFields) -> ObjectFields:
    """The uncompressed fields a compressed object decodes to (each texel from its own
    block's codeword): for tools and tests that want the plain layout."""
    out = ObjectFields(
        name=f.name,
        mesh_hash=f.mesh_hash,
        box_center=f.box_center,
        box_half=f.box_half,
        uv=f.uv,
        st=f.st,
        supersample=f.supersample,
        bake_seconds=f.bake_seconds,
        hull=f.hull,
        tint=f.tint,
    )
    for k, vs in f.slabs.items():
        ambient, geometry = decode_slab(f, vs)
        out.slabs[k] = SlabFields(k, ambient, geometry)
    return out


def decode_coverage(f: CompressedFields, vs: VQSlab) -> np.ndarray:
    """(U, V, S, T) float32 coverage of one compressed slab (cheap: one channel)."""
    assert f.codebooks is not None
    _, _, bs, bt = block = f.codebooks.block
    c = f.codebooks.geometry[vs.geometry_index][..., :bs, :bt, 1:2].astype(np.float32) / 255.0
    return _blocks_to_rays(c, block, (f.uv, f.uv, f.st, f.st))[..., 0]


# --------------------------------------------------------------------------- sizes


def codeword_tile(block: tuple[int, int, int, int]) -> tuple[int, int]:
    """(w, h) texels of one codeword in the GPU's codebooks: per camera-plane sample of the
    block, its focal-plane patch with one overlap row and column."""
    bu, bv, bs, bt = block
    return bu * (bs + 1), bv * (bt + 1)


def texture_bytes(
    blocks: int, union_texels: int, block: tuple[int, int, int, int], geometry: int, ambient: int
) -> int:
    """GPU texture bytes of VQ fields in ``render/vq_atlas.py``'s layout (packing slack
    excluded): a 32-bit word per block, an R8 union texel, and ``geometry`` RGBA8 and
    ``ambient`` RGBA16 codewords of BU·(BS+1) × BV·(BT+1) texels each."""
    w, h = codeword_tile(block)
    return blocks * 4 + union_texels + w * h * (4 * geometry + 8 * ambient)


def gpu_bytes(f: CompressedFields) -> int:
    """GPU texture bytes of one object (``texture_bytes`` of its blocks, union tiles (N_st² per
    slab) and codebooks)."""
    assert f.codebooks is not None
    blocks = sum(int(np.prod(s.geometry_index.shape)) for s in f.slabs.values())
    return texture_bytes(
        blocks,
        len(f.slabs) * f.st * f.st,
        f.codebooks.block,
        len(f.codebooks.geometry),
        len(f.codebooks.ambient),
    )
