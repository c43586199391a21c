"""Vector quantisation of the light fields (ALGORITHM.md §6, the paper's §3.4).

What is quantised: what the renderer reads. The GPU layout of ``render/field_atlas.py`` has
eight channels per ray; the light-field shader reads seven and the eighth follows from them:

- geometry, premultiplied by coverage c: depth, coverage, octahedral normal (2 components, in
  the slab frame with the pole at -A, as the atlas uploads it);
- ambient: sRGB albedo (dilated into misses, so bilinear lookups at silhouettes stay clean);
- the diffuse field D·c is *not* stored: in this project D = max(0, -n·d) exactly (k_d/k_a = 1,
  SLAB.md), so the decoder computes it from the decoded normal and the camera sample's slope.
  One dimension less to quantise, and the default path (normal field) never pays for it.

Blocks. Rays are grouped in blocks of ``block = (BU, BV, BS, BT)`` samples over (u, v, s, t).
A GPU lookup is a hardware-bilinear fetch in (s, t) at one camera-plane sample whose 2×2
footprint straddles two or four blocks at block edges; so each codeword holds (BS+1)×(BT+1)
texels per camera-plane sample, its block plus the first column and row of the next one. Every
footprint in the block's range then lies inside one codeword: the shader decodes with one index
fetch and one bilinear codebook fetch, filtering exactly like the uncompressed atlas (the
overlap texels are a second approximation of the next block's first texels; the two differ by
the quantisation error, a faint seam every BS texels). Training weighs each texel by how often
lookups use it (½ at the overlap edges). The default block is 1×1×4×4, not the paper's
2×2×2×2: at the same index rate (16 rays per index) and the same codebook bytes it gave 25-30 %
less error on the bunny and the duck (a 5×5 patch overlaps by 1.56×, a 2×2×3×3 one by 2.25×, and
neighbouring camera samples see a surface shifted by about two texels, which a codebook can
only learn as separate codewords).

Two codebooks per object (product VQ), one index each: geometry and ambient are nearly
independent (texture against shape), a joint codebook would need their product. The depth of a
block is split into an offset ``d0`` (6 bits in the block word, in units of
``DEPTH_UNIT_TEXELS`` texels of its tile, at least 1/63 of the box) and a residual in the
codeword, in texels of the sample's own tight window: codewords describe shapes, not
positions, so one shape at another depth, slab or object scale is the same codeword.
Geometry codewords are 8-bit, premultiplied and centred: 128 + 127·(c·r/R, ·, c·ox, c·oy) and
255·c, where R is the codeword's own depth range (``DEPTH_RANGES``: 4, 8, 16 or 32 texels, the
smallest that holds it; its 2-bit class is a function of the index, so it costs nothing on disk
and travels in the block word to the shader). Smooth shapes are stored at 0.03-texel steps,
occluding edges inside a block still fit; one fixed R is a poor compromise on the demo
scene (8 texels clipped 1.8 % of the bunny's covered texels, 32 resolved only 0.25 texel:
PSNR drops of 1.1 and 1.5 dB against 1.0 at 16 and 0.8-1.0 with the classes). The centring is
affine and so commutes with bilinear filtering: dividing the filtered values by the filtered c
averages hit samples only, as in the uncompressed layout, and a small coverage error scales the
(small) centred residual and normal instead of turning into a depth or normal error. 8-bit
texels are also what llvmpipe filters fastest (an RGBA16 bilinear fetch costs about three times
as much). Ambient codewords are sRGB 8-bit.

Weights ("errors weigh what they cost in the image"): depth residual in focal-plane texels (the
shadow tests compare depths with a bias of about a texel), normal code in octahedral units
(1° ≈ 0.011: about 1.7 % of the light), coverage in its own units; ``VQSettings`` has the
values, chosen on the demo scene's images. Blocks whose rays all miss are not trained on and
cost one shared code (0, all zeros): more than half of all blocks.

Training: k-means on a sample of the object's non-empty blocks (identical blocks once, with
their count as weight; codewords that store identically, or win nothing, split the clusters of
largest error), then ``refine`` Lloyd steps on all of them, against the 8-bit codewords the GPU
holds. The result is the same on every machine and at every thread count: the nearest
codeword is searched with faiss in float32 and decided on exact integer distances wherever
float32 rounding could change it (see "training" below). Codebook size adapts to the
object: one codeword per ``blocks_per_codeword`` non-empty blocks, times the object's
difficulty (the distortion of a small probe codebook relative to ``reference_distortion``), at
most ``codewords`` (the paper's 16,384 = a 14-bit index) and at least ``MIN_CODEWORDS``; the
ambient codebook gets the 10 bits left in the 32-bit block word (14 + 10 + 2 + 6). Codewords are sorted along
their first principal component (similar codewords side by side compress better on disk).

On disk (``bundle_components``), all per object and zstd-compressed: the codebooks
channel-planar, the codewords' range classes, the index planes of all slabs in one frame each
(an object's slabs look alike: a third smaller than a frame per slab), the depth offsets of
non-empty blocks as residuals of a median predictor. The GPU layout packs index planes and offsets into one 32-bit word per block
(``render/vq_atlas.py``); the shader is ``shaders/lf_vq.glsl``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from lightslab.bake.bundle_format import Component, component_dtypes, hull_of_entry
from lightslab.bake.fields import BYTES_PER_RAY, ObjectFields, SlabFields, unorm
from lightslab.core import slab as S
from lightslab.core.errors import BundleError, LightslabError
from lightslab.core.scene import SLAB_NAMES

__all__ = [
    "DEFAULT_BLOCK",
    "DEFAULT_CODEWORDS",
    "DEPTH_BITS",
    "VQ_FEATURE",
    "CompressedFields",
    "VQCodebooks",
    "VQSettings",
    "VQSlab",
    "bundle_components",
    "compress_fields",
    "compress_object",
    "decompress_object",
    "fields_from_components",
    "gpu_bytes",
    "parse_block",
    "slab_channels",
    "vq_manifest_entry",
    "vq_summary",
]

VQ_FEATURE = "vq"
"""The manifest feature a reader must understand to render compressed objects."""
DEFAULT_CODEWORDS = 16384
DEFAULT_BLOCK = (1, 1, 4, 4)
DEPTH_BITS = 6
"""Bits of the per-block depth offset d0 (the block word's top byte also holds the range class)."""
RANGE_BITS = 2
"""Bits of the block's depth range class: residuals are in units of DEPTH_RANGES[class]."""
DEPTH_RANGES = (4.0, 8.0, 16.0, 32.0)
"""R per range class, in focal-plane texels: a geometry codeword takes the smallest that holds
its depth residuals (see the module docstring); R of class k is 4·2^k (the shader's rule)."""
DEPTH_UNIT_TEXELS = 0.5
"""d0 is counted in units of this many focal-plane texels of the block's first camera-plane
sample (but at least 1/255 of depth01, so that 8 bits span the box): finer than the
codewords' residual needs, coarse enough that smooth surfaces give small, predictable steps."""
assert DEPTH_RANGES == tuple(DEPTH_RANGES[0] * 2**k for k in range(1 << RANGE_BITS))  # the shader's rule
MIN_CODEWORDS = 64
INDEX_BITS = 32
"""The GPU index word: geometry index | ambient index | depth offset."""

# Bundle component names (per slab / per object).
C_GEOMETRY_INDEX = "vq_geometry_index"
C_AMBIENT_INDEX = "vq_ambient_index"
C_DEPTH_OFFSET = "vq_depth_offset"
C_DEPTH_RANGE = "vq_geometry_range"
C_GEOMETRY_BOOK = "vq_geometry_codebook"
C_AMBIENT_BOOK = "vq_ambient_codebook"
ZSTD_LEVEL = 19
"""zstd level of the VQ components (a few megabytes: the strongest levels take seconds)."""
SLAB_VQ_COMPONENTS = (C_GEOMETRY_INDEX, C_AMBIENT_INDEX, C_DEPTH_OFFSET)  # per object, all slabs stacked
OBJECT_VQ_COMPONENTS = (C_GEOMETRY_BOOK, C_AMBIENT_BOOK)


@dataclass(frozen=True)
class VQSettings:
    """How ``compress_object`` quantises; every field can be changed from Python, the CLI sets
    ``codewords`` and ``block``."""

    codewords: int = DEFAULT_CODEWORDS
    """Largest geometry codebook of one object, the empty codeword included (the paper:
    16,384 = 2^14, a 14-bit index)."""
    block: tuple[int, int, int, int] = DEFAULT_BLOCK
    """Block shape (BU, BV, BS, BT) in camera-plane and focal-plane samples."""
    blocks_per_codeword: float = 24.0
    """Geometry codebook size = non-empty blocks / this × the object's difficulty (below)."""
    reference_distortion: float = 3.0
    """Difficulty: the object's distortion with a small probe codebook divided by this (0: off,
    every object gets blocks / blocks_per_codeword). Complex objects get more codewords than
    flat ones with as many blocks."""
    ambient_codewords: int = 1024
    """Largest ambient codebook, the empty codeword included (also bounded by the bits left in
    the 32-bit block word: 2^10 beside a 14-bit geometry index)."""
    ambient_blocks_per_codeword: float = 16.0
    """Ambient codebook size = non-empty blocks / this (clamped like the geometry one)."""
    sample: int = 64_000
    """Non-empty blocks k-means trains on (a random sample when the object has more)."""
    iterations: int = 8
    """k-means iterations on the sample."""
    refine: int = 2
    """Lloyd steps on all blocks after training on the sample (assign, move to the mean)."""
    seed: int = 1234
    depth_weight: float = 0.5
    """Weight of one focal-plane texel of depth error."""
    coverage_weight: float = 1.0
    normal_weight: float = 3.0
    """Weight of one octahedral unit of normal-code error (1° ≈ 0.011 units)."""

    def __post_init__(self) -> None:
        if isinstance(self.codewords, bool) or not isinstance(self.codewords, int):
            raise LightslabError(f"--vq: expected an integer number of codewords, got {self.codewords!r}")
        if not 2 <= self.codewords <= 65535:
            raise LightslabError(f"--vq: codewords = {self.codewords}: expected 2..65535")
        parse_block(self.block)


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
    nu, nv, ns, nt = _grid((f.uv, f.uv, f.st, f.st), block)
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


def _grid(shape: tuple[int, ...], block: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    return tuple(-(-n // b) for n, b in zip(shape, block, strict=True))  # type: ignore[return-value]


def _patches(a: np.ndarray, block: tuple[int, int, int, int]) -> np.ndarray:
    """(U,V,S,T,C) -> (NBU,NBV,NBS,NBT, BU,BV,BS+1,BT+1, C): blocks with the overlap texels."""
    bu, bv, bs, bt = block
    nu, nv, ns, nt = _grid(a.shape[:4], block)
    u, v, s, t = a.shape[:4]
    pad = [(0, nu * bu - u), (0, nv * bv - v), (0, ns * bs + 1 - s), (0, nt * bt + 1 - t), (0, 0)]
    a = np.pad(a, pad, mode="edge").reshape(nu, bu, nv, bv, ns * bs + 1, nt * bt + 1, a.shape[-1])
    w = sliding_window_view(a, (bs + 1, bt + 1), axis=(4, 5))[:, :, :, :, ::bs, ::bt]
    # (nu, bu, nv, bv, ns, nt, C, bs+1, bt+1) -> (nu, nv, ns, nt, bu, bv, bs+1, bt+1, C)
    return np.ascontiguousarray(w.transpose(0, 2, 4, 5, 1, 3, 7, 8, 6))


def _texel_weights(block: tuple[int, int, int, int]) -> np.ndarray:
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


def _slab_blocks(f: ObjectFields, k: int, block: tuple[int, int, int, int], tw: np.ndarray) -> _SlabBlocks:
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


def _range_classes(v: np.ndarray) -> np.ndarray:
    """(K,) smallest class of DEPTH_RANGES holding each codeword's depth residual c·r (texels)."""
    peak = np.abs(v[..., 0]).reshape(len(v), -1).max(axis=1)
    ranges = np.asarray(DEPTH_RANGES, dtype=np.float32)
    return np.minimum(np.searchsorted(ranges, peak), len(ranges) - 1).astype(np.uint8)


def _geometry_to_u8(v: np.ndarray, classes: np.ndarray) -> np.ndarray:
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


def _geometry_from_u8(q: np.ndarray, classes: np.ndarray | None = None) -> np.ndarray:
    """Inverse of ``_geometry_to_u8``; without classes c·r stays in units of its range."""
    v = (q.astype(np.float32) - 128.0) / 127.0
    v[..., 1] = q[..., 1].astype(np.float32) / 255.0
    if classes is not None:
        v[..., 0] *= np.asarray(DEPTH_RANGES, dtype=np.float32)[classes].reshape(-1, *(1,) * (v.ndim - 2))
    return v


EMPTY_GEOMETRY = np.array([128, 0, 128, 128], dtype=np.uint8)
"""The texel of the empty codeword 0: no coverage, zero residual and normal."""


# --------------------------------------------------------------------------- training
#
# Same input, same codebooks, on any machine and at any thread count. Every decision (the
# codeword a block takes, which codewords are dropped or merged, the codebook's size and order)
# is made on numbers that are computed exactly or in one fixed order of IEEE operations:
#
# - vectors are rounded onto an integer lattice (``_Lattice``) fine enough to lose nothing the
#   codebooks store and coarse enough that every squared distance, dot product and centroid sum
#   is an integer below 2^53: float64 computes it exactly whatever the BLAS kernel, its blocking,
#   its FMA use or its thread count;
# - faiss proposes the nearest codewords in float32 (fast), exact distances choose among them,
#   and a row where a codeword left out could be nearer within the bound of float32 rounding is
#   decided on exact distances to all codewords (``_nearest``); an exact tie goes to the lowest
#   index;
# - identical vectors are trained on once with their count as weight (a uniform albedo is one
#   vector: one codeword), and codewords that store identically are merged;
# - centroids are sums in one fixed order, then one division;
# - the codebook order comes from a power iteration in element-wise NumPy (no BLAS, no LAPACK).

LATTICE_LIMIT = 2**20
"""Largest |coordinate| of a lattice point (also exact in float32, whose integers end at 2^24)."""
PCA_ITERATIONS = 24


@dataclass(frozen=True)
class _Lattice:
    """Integer coordinates round(v · scale) - centre of vectors v of one codebook's space.

    ``scale`` is a power of two with |v| · scale <= limit / 4 for the data and ``centre`` the
    lattice point nearest the data's mean; codewords are clipped to |v| · scale <= limit / 2.
    With d · limit² <= 2^50, every coordinate difference is below 1.25 limit, and every squared
    distance, dot product and norm of lattice points is an exact float64 integer.
    """

    scale: float
    centre: np.ndarray  # (d,) float64, integer-valued
    limit: float

    def points(self, v: np.ndarray, clip: bool = False) -> np.ndarray:
        """(n, d) float32 lattice coordinates (integers, exact in float32) of rows v."""
        out = np.empty(v.shape, dtype=np.float32)
        for i in range(0, len(v), 65536):
            p = np.round(v[i : i + 65536].astype(np.float64) * self.scale)
            if clip:
                np.clip(p, -self.limit / 2, self.limit / 2, out=p)
            out[i : i + 65536] = p - self.centre + 0.0  # + 0.0: no negative zeros (row identity)
        return out

    def values(self, p: np.ndarray) -> np.ndarray:
        """Float32 vectors of (possibly fractional) lattice coordinates p."""
        return ((np.asarray(p, dtype=np.float64) + self.centre) / self.scale).astype(np.float32)


def _lattice(x: np.ndarray) -> _Lattice:
    d = x.shape[1]
    limit = float(min(LATTICE_LIMIT, math.floor(2.0**25 / math.sqrt(d))))  # d · limit² <= 2^50
    peak = float(np.abs(x).max()) if x.size else 0.0
    scale = 1.0
    if peak > 0:
        _, e = math.frexp(limit / (4.0 * peak))  # the largest power of two <= limit / (4 peak)
        scale = math.ldexp(1.0, e - 1)
    total = np.zeros(d, dtype=np.float64)
    for i in range(0, len(x), 65536):  # integers: the sum is exact in any order
        total += np.round(x[i : i + 65536].astype(np.float64) * scale).sum(axis=0)
    centre = np.round(total / max(len(x), 1)) + 0.0
    return _Lattice(scale, centre, limit)


def _unique_rows(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first index of each distinct row in ascending order, inverse, counts) of rows p."""
    if len(p) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows = np.ascontiguousarray(p).view(np.dtype((np.void, p.dtype.itemsize * p.shape[1])))[:, 0]
    _, first, inverse, counts = np.unique(rows, return_index=True, return_inverse=True, return_counts=True)
    order = np.argsort(first, kind="stable")  # distinct rows in order of first appearance
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return first[order], rank[inverse.reshape(-1)], counts[order]


NEAREST_CANDIDATES = 8
"""Codewords the float32 search proposes per row; the exact distances choose among them."""


def _nearest(p: np.ndarray, c: np.ndarray, distances: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(index of the nearest codeword, exact squared distance or None without ``distances``) of
    every row of p (n, d) among the rows of c (k, d), both float32 lattice points (``_Lattice``).

    faiss proposes the NEAREST_CANDIDATES nearest in float32. Its distance is
    ||x||² + ||c||² - 2 x·c with every float32 input exact, so whatever the order of its sums
    it is off by less than E = γ_d (||x|| + ||c||)² + 3 u (||x|| + ||c||)², with u = 2^-24 and
    γ_d = d u / (1 - d u) (``bound`` below is twice that, with the largest ||c||). A row whose
    second candidate is farther than the first by more than 2E takes the first; otherwise the
    exact float64 distances (integers below 2^53) choose among the candidates, an exact tie
    going to the lowest index, when every codeword left out is farther (the last candidate's
    distance minus E exceeds the best exact one), and among all codewords when not.
    Identical codewords: the first one wins.
    """
    import faiss

    n, d = p.shape
    first, _, _ = _unique_rows(c)
    reps = c[first]
    cp = reps.astype(np.float64)
    cnorm2 = (cp * cp).sum(axis=1)  # exact
    assign = np.zeros(n, dtype=np.int64)
    if len(reps) > 1:
        index = faiss.IndexFlatL2(d)
        index.add(np.ascontiguousarray(reps, dtype=np.float32))
        m = min(NEAREST_CANDIDATES, len(reps))
        cmax = math.sqrt(float(cnorm2.max()))
        factor = 2.0 * (d + 3) * 2.0**-24 / (1.0 - (d + 3) * 2.0**-24)
        for i in range(0, n, 4096):
            q = np.ascontiguousarray(p[i : i + 4096], dtype=np.float32)
            approx, lab = index.search(q, m)
            approx = approx.astype(np.float64)
            lab = np.where(lab >= 0, lab, 0).astype(np.int64)
            got = lab[:, 0].copy()
            q64 = q.astype(np.float64)
            bound = factor * (np.sqrt((q64 * q64).sum(axis=1)) + cmax) ** 2
            # The first candidate is the nearest when the second is farther by twice the bound.
            near = np.flatnonzero(~(approx[:, 1] - approx[:, 0] > 2.0 * bound))
            diff = q64[near, None, :] - cp[lab[near]]
            exact = (diff * diff).sum(axis=2)
            best = exact.min(axis=1)
            got[near] = np.where(exact == best[:, None], lab[near], len(reps)).min(axis=1)
            if m < len(reps):
                unsure = near[~(approx[near, -1] - bound[near] > best)]
                for j in range(0, len(unsure), 1024):  # exact: integers below 2^53
                    rows = unsure[j : j + 1024]
                    got[rows] = np.argmin(cnorm2[None, :] - 2.0 * (q64[rows] @ cp.T), axis=1)
            assign[i : i + 4096] = got
    assign = first[assign]  # back to c's indices: the first of identical codewords
    if not distances:
        return assign, None
    dist = np.empty(n, dtype=np.float64)
    for i in range(0, n, 65536):
        diff = p[i : i + 65536].astype(np.float64) - c[assign[i : i + 65536]].astype(np.float64)
        dist[i : i + 65536] = (diff * diff).sum(axis=1)
    return assign, dist


def _cluster_means(p: np.ndarray, w: np.ndarray, assign: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """((k, d) float64 weighted means of the rows of p in each cluster, (k,) weights), summed
    in float64 in one fixed order (the rows of a cluster in their order): of lattice points
    the sums are exact, and the mean of equal float32 rows is that row exactly."""
    sums = np.zeros((k, p.shape[1]), dtype=np.float64)
    for i in range(0, len(p), 65536):
        a = assign[i : i + 65536]
        order = np.argsort(a, kind="stable")
        lab, start = np.unique(a[order], return_index=True)
        part = p[i : i + 65536][order].astype(np.float64) * w[i : i + 65536][order, None]
        sums[lab] += np.add.reduceat(part, start, axis=0)
    weight = np.bincount(assign, weights=w.astype(np.float64), minlength=k)
    return sums / np.maximum(weight, 1.0)[:, None], weight


SPLIT_EPS = 1.0 / 1024
"""Relative offset of the two halves of a split cluster (as faiss splits them)."""


def _lloyd(
    p: np.ndarray, w: np.ndarray, cent: np.ndarray, iterations: int, lat: _Lattice, store=None
) -> np.ndarray:
    """Weighted k-means of the lattice points p from the centroids ``cent`` (lattice units).

    After each update, the centroids that won nothing, and (with ``store``) those that store
    identically to an earlier one (the GPU could not tell them apart), split the clusters of
    largest squared error instead, one each (ties: the first), the two halves offset by
    ±SPLIT_EPS. Most blocks of an object are near-duplicates at the codebook's resolution (on
    a ball, 15,300 blocks store as 2,793 distinct codewords), and without the splits a third
    of the codewords would end up as duplicates of others.
    """
    cent = cent.astype(np.float64)
    sign = np.where(np.arange(p.shape[1]) % 2 == 0, 1.0, -1.0)
    for _ in range(iterations):
        assign, dist = _nearest(p, np.round(cent).astype(np.float32) + np.float32(0.0))
        new, weight = _cluster_means(p, w, assign, len(cent))
        error = np.bincount(assign, weights=dist * w, minlength=len(cent))
        cent = np.where((weight > 0)[:, None], new, cent)
        free = weight == 0
        if store is not None:
            _, back = store(lat.values(cent))
            first, _, _ = _unique_rows(np.asarray(back, dtype=np.float32) + np.float32(0.0))
            free[np.setdiff1d(np.arange(len(cent)), first)] = True
        free = np.flatnonzero(free)
        if len(free):
            error[free] = 0.0
            big = np.lexsort((np.arange(len(error)), -error))[: len(free)]
            big = big[error[big] > 0]
            base = cent[big] + lat.centre  # the offset is relative to the lattice origin, as faiss's
            cent[free[: len(big)]] = base * (1.0 + SPLIT_EPS * sign) - lat.centre
            cent[big] = base * (1.0 - SPLIT_EPS * sign) - lat.centre
    return cent


def _kmeans(
    x: np.ndarray, k: int, settings: VQSettings, rng: np.random.Generator, store
) -> tuple[np.ndarray, np.ndarray]:
    """(centroids, assignment of every row of x) for x (n, d) float32.

    Lloyd's k-means (``settings.iterations``) on a sample of at most ``settings.sample`` rows,
    starting from k distinct rows of it in random order; then ``settings.refine`` Lloyd steps on
    all the data against the *stored* codewords (``store`` maps float centroids to what the GPU
    holds and back): every row is assigned to the nearest stored codeword and the codewords move
    to the mean of the rows they won (the last assignment is kept). Codewords that won nothing
    are dropped, codewords that store identically are merged. Deterministic: see above.
    """
    lat = _lattice(x)
    points = lat.points(x)
    first, inverse, counts = _unique_rows(points)
    up = points[first]  # the distinct lattice points, in order of first appearance
    del points
    n_train = min(len(x), settings.sample)
    drawn = rng.choice(len(x), n_train, replace=False) if n_train < len(x) else rng.permutation(len(x))
    ids = inverse[drawn]
    weight = np.bincount(ids, minlength=len(up))
    train = np.flatnonzero(weight)
    _, at = np.unique(ids, return_index=True)
    seeds = ids[np.sort(at)]  # distinct sample rows in random order
    if len(seeds) <= k:  # few distinct vectors (a uniform albedo): exact, no training
        cent = np.array(x[first[seeds]], dtype=np.float32)
    else:
        start = up[seeds[:k]].astype(np.float64)
        cent = lat.values(_lloyd(up[train], weight[train], start, settings.iterations, lat, store))
    w = counts.astype(np.float64)
    values = x[first]  # the codewords move to means of the data itself, not of its lattice points
    for _ in range(max(1, settings.refine)):
        _, back = store(cent)
        assign, _ = _nearest(up, lat.points(back, clip=True), distances=False)
        means, won = _cluster_means(values, w, assign, len(cent))
        cent = np.where((won > 0)[:, None], means.astype(np.float32), cent)
    used = np.flatnonzero(won > 0)
    _, back = store(cent[used])
    same, merged, _ = _unique_rows(np.asarray(back, dtype=np.float32) + np.float32(0.0))
    remap = np.full(len(cent), -1, dtype=np.int64)
    remap[used] = merged  # codewords that store identically: the first one's index
    return cent[used[same]], remap[assign][inverse]


def _pca_order(book: np.ndarray) -> np.ndarray:
    """Permutation of codewords along their first principal component: similar codewords get
    near indices and sit side by side on disk, which zstd compresses about 10 % better. The
    component comes from a power iteration in element-wise float64 (the same on every machine)."""
    x = book.reshape(len(book), -1).astype(np.float64)
    if len(x) < 3:
        return np.arange(len(book))
    x = x - x.mean(axis=0)
    s = x[:: max(1, len(x) // 8192)]
    v = s[int(np.argmax((s * s).sum(axis=1)))]
    for _ in range(PCA_ITERATIONS):
        v = (s * (s * v).sum(axis=1)[:, None]).sum(axis=0)
        norm = math.sqrt(math.fsum(v * v))
        if norm == 0.0:
            return np.arange(len(book))
        v = v / norm
    return np.argsort((x * v).sum(axis=1), kind="stable")


def _reorder(book: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_pca_order`` of codewords 1.. (0, the reserved one, stays first), indices remapped."""
    perm = np.r_[0, _pca_order(book[1:]) + 1]
    inverse = np.empty(len(perm), dtype=np.int64)
    inverse[perm] = np.arange(len(perm))
    return book[perm], inverse[idx]


def _codebook_size(n: int, per: float, cap: int) -> int:
    return int(max(1, min(cap, max(MIN_CODEWORDS, math.ceil(n / per)))))


PROBE_CODEWORDS = 256


def _difficulty(x: np.ndarray, settings: VQSettings, rng: np.random.Generator) -> float:
    """Mean distortion of a small probe codebook (PROBE_CODEWORDS) over a sample, relative to
    ``reference_distortion``: how many codewords the object needs per block, relatively."""
    if settings.reference_distortion <= 0 or len(x) <= 4 * PROBE_CODEWORDS:
        return 1.0
    sample = x[rng.choice(len(x), min(len(x), 16 * PROBE_CODEWORDS * 4), replace=False)]
    lat = _lattice(sample)
    points = lat.points(sample)
    first, _, counts = _unique_rows(points)
    up = points[first]  # in order of first appearance in the (random) sample
    cent = _lloyd(up, counts, up[:PROBE_CODEWORDS].astype(np.float64), 6, lat)
    _, dist = _nearest(up, np.round(cent).astype(np.float32) + np.float32(0.0))
    distortion = math.fsum(dist * counts) / len(sample) / lat.scale**2
    # No distortion (as few distinct blocks as probe codewords): the smallest codebook.
    return max(distortion / settings.reference_distortion, 1e-9)


def ambient_cap(settings: VQSettings) -> int:
    """Trained ambient codewords that fit the 32-bit block word beside the geometry index and
    d0 (the empty codeword 0 comes on top)."""
    geo_bits = max(1, math.ceil(math.log2(settings.codewords)))
    return int(min(settings.ambient_codewords, 1 << (INDEX_BITS - DEPTH_BITS - RANGE_BITS - geo_bits)) - 1)


def compress_object(f: ObjectFields, settings: VQSettings | None = None) -> CompressedFields:
    """Vector-quantise one object's fields (see the module docstring)."""
    settings = settings or VQSettings()
    start = time.perf_counter()
    block = parse_block(settings.block)
    tw = _texel_weights(block)
    blocks = [_slab_blocks(f, k, block, tw) for k in sorted(f.slabs)]
    bu, bv, bs, bt = block
    cshape = (bu, bv, bs + 1, bt + 1)
    geo = np.concatenate([b.geo for b in blocks]) if blocks else np.zeros((0, *cshape, 4), np.float32)
    rgb = np.concatenate([b.rgb for b in blocks]) if blocks else np.zeros((0, *cshape, 3), np.float32)
    n = len(geo)
    rng = np.random.default_rng(settings.seed)

    # Geometry, scaled so that squared distance measures image cost (c·r in texels). Each
    # codeword then gets the smallest depth range that holds it (``_range_classes``): smooth
    # shapes are stored at 0.03-texel steps, occluding edges still fit; the class travels in
    # the block word (derived from the index, it costs nothing on disk).
    lam = np.array(
        [settings.depth_weight, settings.coverage_weight, settings.normal_weight, settings.normal_weight],
        dtype=np.float32,
    )
    scale = (lam * tw[..., None]).astype(np.float32)  # (BS+1, BT+1, 4), broadcast over BU, BV
    gbook = np.broadcast_to(EMPTY_GEOMETRY, (1, *cshape, 4)).copy()  # entry 0: the empty block
    granges = np.zeros(1, dtype=np.uint8)
    ambook = np.zeros((1, *cshape, 4), dtype=np.uint16)
    ambook[..., 3] = 65535
    gidx = np.zeros(n, dtype=np.int64)
    aidx = np.zeros(n, dtype=np.int64)
    if n:
        x = (geo * scale).reshape(n, -1)
        difficulty = _difficulty(x, settings, rng)
        kg = _codebook_size(n, settings.blocks_per_codeword / difficulty, settings.codewords - 1)

        def store_geometry(cent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v = cent.reshape(-1, *cshape, 4) / scale
            cls = _range_classes(v)
            q = _geometry_to_u8(v, cls)
            return q, (_geometry_from_u8(q, cls) * scale).reshape(len(q), -1)

        cent, gidx = _kmeans(x, kg, settings, rng, store_geometry)
        v = cent.reshape(-1, *cshape, 4) / scale
        cls = _range_classes(v)
        stored = _geometry_to_u8(v, cls)
        perm = _pca_order(stored)
        inverse = np.empty(len(perm), dtype=np.int64)
        inverse[perm] = np.arange(len(perm))
        gidx = inverse[gidx] + 1
        gbook = np.concatenate([gbook, stored[perm]])
        granges = np.concatenate([granges, cls[perm]])

        y = (rgb * tw[..., None]).reshape(n, -1)
        ka = _codebook_size(n, settings.ambient_blocks_per_codeword, ambient_cap(settings))

        def store_ambient(cent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            q = np.clip(np.round(cent.reshape(-1, *cshape, 3) / tw[..., None] * 65535.0), 0, 65535)
            q = q.astype(np.uint16)
            return q, (unorm(q) * tw[..., None]).reshape(len(q), -1)

        acent, aidx = _kmeans(y, ka, settings, rng, store_ambient)
        arg, _ = store_ambient(acent)
        aidx = aidx + 1
        full = np.full((len(arg), *cshape, 4), 65535, dtype=np.uint16)
        full[..., :3] = arg
        ambook = np.concatenate([ambook, full])

    ambook, aidx = _reorder(ambook, aidx)
    books = VQCodebooks(block=block, geometry=gbook, ambient=ambook, geometry_range=granges)
    out = CompressedFields(
        name=f.name,
        mesh_hash=f.mesh_hash,
        box_center=np.asarray(f.box_center, dtype=np.float64),
        box_half=np.asarray(f.box_half, dtype=np.float64),
        uv=f.uv,
        st=f.st,
        supersample=f.supersample,
        bake_seconds=f.bake_seconds,
        hull=f.hull,
        codebooks=books,
    )
    at = 0
    for b in blocks:
        m = int(b.nonempty.sum())
        g = np.zeros(len(b.nonempty), dtype=np.uint16)
        a = np.zeros(len(b.nonempty), dtype=np.uint16)
        g[b.nonempty] = gidx[at : at + m]
        a[b.nonempty] = aidx[at : at + m]
        at += m
        out.slabs[b.slab] = VQSlab(
            slab=b.slab,
            geometry_index=g.reshape(b.grid),
            ambient_index=a.reshape(b.grid),
            depth_offset=b.d0q.reshape(b.grid),
            owner=out,
        )
    books.train_seconds = time.perf_counter() - start
    out.gpu_bytes = gpu_bytes(out)
    return out


def compress_fields(
    fields: Mapping[str, ObjectFields],
    codewords: int = DEFAULT_CODEWORDS,
    block: tuple[int, int, int, int] | str | None = None,
    *,
    settings: VQSettings | None = None,
    progress: TextIO | None = None,
) -> dict[str, CompressedFields]:
    """Vector-quantise every object (``lightslab bake --vq CODEWORDS --block BUxBVxBSxBT``).

    ``codewords`` caps each object's geometry codebook; ``settings`` overrides everything.
    Objects sharing the same baked arrays (identical parts, as ``bake_scene`` shares them) are
    compressed once and share the result. Already compressed objects pass through.
    """
    if settings is None:
        settings = VQSettings(
            codewords=codewords, block=DEFAULT_BLOCK if block is None else parse_block(block)
        )
    done: dict[tuple, CompressedFields] = {}
    out: dict[str, CompressedFields] = {}
    for name, f in fields.items():
        if isinstance(f, CompressedFields):
            out[name] = f
            continue
        key = tuple((k, id(sf.ambient), id(sf.geometry)) for k, sf in sorted(f.slabs.items()))
        if key in done:
            out[name] = dataclasses.replace(done[key], name=f.name, bake_seconds=0.0)
            if progress is not None:
                progress.write(f"vq {name}: same fields as {done[key].name}, shared\n")
            continue
        c = compress_object(f, settings)
        done[key] = out[name] = c
        if progress is not None:
            assert c.codebooks is not None
            progress.write(
                f"vq {name}: {len(c.codebooks.geometry) - 1} geometry + {len(c.codebooks.ambient) - 1} "
                f"ambient codewords, {c.codebooks.train_seconds:.1f} s\n"
            )
            progress.flush()
    return out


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
    g = _geometry_from_u8(f.codebooks.geometry[vs.geometry_index][..., :bs, :bt, :])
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


def gpu_bytes(f: CompressedFields) -> int:
    """GPU texture bytes of one object in ``render/vq_atlas.py``'s layout (packing slack
    excluded): a 32-bit word per block, RGBA8 geometry and RGBA16 ambient codeword texels, an R8
    union tile (N_st²) per slab."""
    assert f.codebooks is not None
    bu, bv, bs, bt = f.codebooks.block
    index = sum(int(np.prod(s.geometry_index.shape)) * 4 for s in f.slabs.values())
    texels = bu * (bs + 1) * bv * (bt + 1)
    unions = len(f.slabs) * f.st * f.st
    return index + unions + texels * 4 * (len(f.codebooks.geometry) + 2 * len(f.codebooks.ambient))


# --------------------------------------------------------------------------- bundle


def vq_manifest_entry(f: CompressedFields) -> dict:
    """The object's ``vq`` manifest record (what a reader needs besides the components)."""
    assert f.codebooks is not None
    return {
        "block": list(f.codebooks.block),
        "depth_bits": DEPTH_BITS,
        "range_bits": RANGE_BITS,
        "depth_ranges": list(DEPTH_RANGES),
        "depth_unit_texels": DEPTH_UNIT_TEXELS,
        "geometry_codewords": len(f.codebooks.geometry),
        "ambient_codewords": len(f.codebooks.ambient),
        "train_seconds": round(float(f.codebooks.train_seconds), 3),
    }


def _median_prediction(d0: np.ndarray) -> np.ndarray:
    """LOCO-I median predictor of each offset from its decoded neighbours in (s, t) (left,
    above, above-left; 0 outside), over the last two axes, all other axes at once."""
    a = np.zeros_like(d0)
    b = np.zeros_like(d0)
    c = np.zeros_like(d0)
    a[..., :, 1:] = d0[..., :, :-1]
    b[..., 1:, :] = d0[..., :-1, :]
    c[..., 1:, 1:] = d0[..., :-1, :-1]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.where(c >= hi, lo, np.where(c <= lo, hi, a + b - c))


def _pack_offsets(d0: np.ndarray, gidx: np.ndarray) -> np.ndarray:
    """Depth offsets as residuals (mod 256) of ``_median_prediction``, kept for the non-empty
    blocks only (the empty ones are 0): a smooth surface's offsets become small numbers."""
    d = d0.astype(np.int16)
    return (d - _median_prediction(d))[gidx > 0].astype(np.uint8)


def _unpack_offsets(packed: np.ndarray, gidx: np.ndarray) -> np.ndarray:
    """Inverse of ``_pack_offsets``: one anti-diagonal of (s, t) at a time, every other axis
    at once (a prediction uses only decoded neighbours)."""
    full = gidx > 0
    res = np.zeros(gidx.shape, dtype=np.int16)
    res[full] = packed
    d0 = np.zeros(gidx.shape, dtype=np.int16)
    ns, nt = gidx.shape[-2:]
    for i in range(ns):
        for j in range(nt):
            a = d0[..., i, j - 1] if j else 0
            b = d0[..., i - 1, j] if i else 0
            c = d0[..., i - 1, j - 1] if i and j else 0
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            pred = np.where(c >= hi, lo, np.where(c <= lo, hi, a + b - c))
            d0[..., i, j] = np.where(full[..., i, j], (pred + res[..., i, j]) % 256, 0)
    return d0.astype(np.uint8)


def bundle_components(f: CompressedFields) -> list:
    """The bundle components of one compressed object, all zstd, all per object (slab null):
    the codebooks channel-planar (4, K, BU, BV, BS+1, BT+1), the index planes of every slab
    stacked (n_slabs, NBU, NBV, NBS, NBT) in slab order, the depth offsets of the non-empty
    blocks (``_pack_offsets``). One zstd frame for an object's six slabs compresses a third
    better than six: the slabs of one object look alike."""

    assert f.codebooks is not None
    z = {"encoding": "zstd", "level": ZSTD_LEVEL}
    slabs = [f.slabs[k] for k in sorted(f.slabs)]
    g = np.stack([np.asarray(s.geometry_index, dtype=np.uint16) for s in slabs])
    a = np.stack([np.asarray(s.ambient_index, dtype=np.uint16) for s in slabs])
    d = np.stack([np.asarray(s.depth_offset, dtype=np.uint8) for s in slabs])
    return [
        Component(C_GEOMETRY_BOOK, np.moveaxis(f.codebooks.geometry, -1, 0), None, **z),
        Component(C_AMBIENT_BOOK, np.moveaxis(f.codebooks.ambient, -1, 0), None, **z),
        Component(C_GEOMETRY_INDEX, g, None, **z),
        Component(C_AMBIENT_INDEX, a, None, **z),
        Component(C_DEPTH_OFFSET, _pack_offsets(d, g), None, **z),
        Component(C_DEPTH_RANGE, np.asarray(f.codebooks.geometry_range, dtype=np.uint8), None, **z),
    ]


def _hint(entry: dict) -> str:
    return f"re-bake with lightslab bake --objects {entry.get('name')} --vq"


def fields_from_components(
    entry: dict,
    arrays: Mapping[tuple[str | None, str], np.ndarray],
    where: str,
    decoded: dict[tuple, tuple] | None = None,
) -> CompressedFields:
    """Rebuild a compressed object from its manifest entry and loaded components, refusing
    (BundleError) codebooks and indices that do not fit each other.

    ``decoded`` (one dict over a bundle's objects): objects whose components are the very same
    arrays (identical parts, shared by read_bundle) get the very same codebooks and slab
    arrays too, so the VQ atlas, which keys by identity, stores them once."""
    vq = entry["vq"]
    block = tuple(vq["block"])
    bu, bv, bs, bt = block
    cshape = (bu, bv, bs + 1, bt + 1)
    gbook = np.moveaxis(arrays[(None, C_GEOMETRY_BOOK)], 0, -1)
    abook = np.moveaxis(arrays[(None, C_AMBIENT_BOOK)], 0, -1)
    if (
        vq.get("depth_ranges") != list(DEPTH_RANGES)
        or vq.get("depth_unit_texels") != DEPTH_UNIT_TEXELS
        or vq.get("depth_bits") != DEPTH_BITS
        or vq.get("range_bits") != RANGE_BITS
    ):
        raise BundleError(
            f"{where}: depth offsets of {vq.get('depth_bits')} bits in units of "
            f"{vq.get('depth_unit_texels')} texels, residual ranges {vq.get('depth_ranges')}; this "
            f"lightslab decodes {DEPTH_BITS} bits, {DEPTH_UNIT_TEXELS}, {list(DEPTH_RANGES)}: {_hint(entry)}"
        )
    for what, book, dtypes, kk in (
        ("geometry", gbook, component_dtypes(C_GEOMETRY_BOOK), vq["geometry_codewords"]),
        ("ambient", abook, component_dtypes(C_AMBIENT_BOOK), vq["ambient_codewords"]),
    ):
        if book.dtype not in dtypes or book.shape != (kk, *cshape, 4) or kk < 1:
            raise BundleError(
                f"{where}: {what} codebook is {book.dtype} {list(book.shape)}, expected "
                f"{np.dtype(dtypes[0])} {[kk, *cshape, 4]}: the codebook does not match the block shape: "
                + _hint(entry)
            )
    if np.any(gbook[0] != EMPTY_GEOMETRY):
        raise BundleError(
            f"{where}: geometry codeword 0 (the empty block) is not empty: corrupt codebook: {_hint(entry)}"
        )
    f = CompressedFields(
        name=entry["name"],
        mesh_hash=entry["mesh_hash"],
        box_center=np.array(entry["box_center"], dtype=np.float64),
        box_half=np.array(entry["box_half"], dtype=np.float64),
        uv=entry["uv"],
        st=entry["st"],
        supersample=entry["supersample"],
        bake_seconds=float(entry["bake_seconds"]),
        hull=hull_of_entry(entry),
        codebooks=VQCodebooks(block, gbook, abook, None, float(vq.get("train_seconds", 0.0))),
    )
    grid = [len(entry["slabs"]), *_grid((f.uv, f.uv, f.st, f.st), block)]
    g, a, d = (arrays[(None, c)] for c in SLAB_VQ_COMPONENTS)
    granges = arrays[(None, C_DEPTH_RANGE)]
    if granges.dtype != np.uint8 or granges.shape != (len(gbook),) or granges[0] != 0:
        raise BundleError(
            f"{where}: {C_DEPTH_RANGE} is {granges.dtype} {list(granges.shape)}, expected uint8 "
            f"[{len(gbook)}] (one per geometry codeword): corrupt: {_hint(entry)}"
        )
    if int(granges.max()) >= len(DEPTH_RANGES):
        raise BundleError(
            f"{where}: depth range class {int(granges.max())} out of range: corrupt: {_hint(entry)}"
        )
    f.codebooks.geometry_range = granges
    for c, arr in ((C_GEOMETRY_INDEX, g), (C_AMBIENT_INDEX, a)):
        if arr.dtype != np.uint16 or list(arr.shape) != grid:
            raise BundleError(
                f"{where}: {c} is {arr.dtype} {list(arr.shape)}, expected uint16 {grid} for "
                f"{grid[0]} slabs, uv={f.uv}, st={f.st}, block {list(block)}: {_hint(entry)}"
            )
    n_full = int(np.count_nonzero(g))
    if d.dtype != np.uint8 or d.shape != (n_full,):
        raise BundleError(
            f"{where}: {C_DEPTH_OFFSET} holds {d.size} values for {n_full} non-empty blocks: "
            f"indices and depth offsets do not match: {_hint(entry)}"
        )
    for what, idx, book in (("geometry", g, gbook), ("ambient", a, abook)):
        if idx.size and int(idx.max()) >= len(book):
            raise BundleError(
                f"{where}: {what} index {int(idx.max())} but the codebook has {len(book)} "
                f"codewords: indices and codebook do not match: {_hint(entry)}"
            )
    books_in = (arrays[(None, C_GEOMETRY_BOOK)], arrays[(None, C_AMBIENT_BOOK)])
    key = (*(id(x) for x in (*books_in, g, a, d, granges)), block, f.uv, f.st, tuple(entry["slabs"]))
    hit = None if decoded is None else decoded.get(key)
    if hit is not None:
        f.codebooks, views = hit
    else:
        d0 = _unpack_offsets(d, g)
        if d0.size and int(d0.max()) >= 1 << DEPTH_BITS:
            raise BundleError(
                f"{where}: depth offset {int(d0.max())} exceeds {DEPTH_BITS} bits: corrupt: {_hint(entry)}"
            )
        views = [(g[i], a[i], d0[i]) for i in range(len(entry["slabs"]))]
        if decoded is not None:
            decoded[key] = (f.codebooks, views)
    for i, name in enumerate(entry["slabs"]):
        k = SLAB_NAMES.index(name)
        f.slabs[k] = VQSlab(k, *views[i], owner=f)
    f.gpu_bytes = gpu_bytes(f)
    return f


# --------------------------------------------------------------------------- report


def vq_summary(fields: Mapping[str, CompressedFields], disk_bytes: Mapping[str, int]) -> str:
    """The bake's VQ table (the paper's Table 1): raw, GPU and disk bytes and the ratios."""
    head = (
        f"{'object':<14} {'codewords':>11} {'raw bytes':>13} {'GPU bytes':>11} {'GPU':>7} "
        f"{'disk bytes':>11} {'disk':>7} {'train s':>8}"
    )
    lines = [head, "-" * len(head)]
    tot = [0, 0, 0, 0.0]
    for name, f in fields.items():
        assert f.codebooks is not None
        raw, gpu, disk = f.raw_bytes, f.gpu_bytes, int(disk_bytes.get(name, 0))
        cw = f"{len(f.codebooks.geometry) - 1}+{len(f.codebooks.ambient) - 1}"
        lines.append(
            f"{name:<14} {cw:>11} {raw:>13,} {gpu:>11,} {raw / max(gpu, 1):>6.1f}:1 "
            f"{disk:>11,} {raw / max(disk, 1):>6.1f}:1 {f.codebooks.train_seconds:>8.1f}"
        )
        tot[0] += raw
        tot[1] += gpu
        tot[2] += disk
        tot[3] += f.codebooks.train_seconds
    lines.append("-" * len(head))
    lines.append(
        f"{'total':<14} {'':>11} {tot[0]:>13,} {tot[1]:>11,} {tot[0] / max(tot[1], 1):>6.1f}:1 "
        f"{tot[2]:>11,} {tot[0] / max(tot[2], 1):>6.1f}:1 {tot[3]:>8.1f}"
    )
    return "\n".join(lines)


def print_summary(fields: Mapping[str, CompressedFields], disk_bytes: Mapping[str, int]) -> None:
    sys.stderr.write(vq_summary(fields, disk_bytes) + "\n")
