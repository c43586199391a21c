"""Vector quantisation of the light fields (docs/METHOD.md §6, the paper's §3.4).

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
float32 rounding could change it (see ``bake/vq_train.py``). Codebook size adapts to the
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
import sys
import time
from collections.abc import Mapping
from typing import TextIO

import numpy as np

from lightslab.bake.fields import ObjectFields, unorm
from lightslab.bake.vq_codec import (
    DEFAULT_BLOCK,
    DEFAULT_CODEWORDS,
    EMPTY_GEOMETRY,
    CompressedFields,
    VQCodebooks,
    VQSlab,
    geometry_from_u8,
    geometry_to_u8,
    gpu_bytes,
    parse_block,
    range_classes,
    slab_blocks,
    texel_weights,
)
from lightslab.bake.vq_train import (
    VQSettings,
    ambient_cap,
    codebook_size,
    kmeans,
    pca_order,
    probe_difficulty,
    reorder,
)
from lightslab.core.errors import LightslabError
from lightslab.core.scene import SLAB_NAMES

__all__ = [
    "compress_fields",
    "compress_object",
    "print_summary",
    "vq_summary",
]


def compress_object(f: ObjectFields, settings: VQSettings | None = None) -> CompressedFields:
    """Vector-quantise one object's fields (see the module docstring)."""
    settings = settings or VQSettings()
    if f.slab_st:
        per = ", ".join(f"{SLAB_NAMES[k]} {v}" for k, v in f.slab_st.items())
        raise LightslabError(
            f"vq: object {f.name!r} has slabs of their own st ({per}; st {f.st}); vector "
            "quantisation needs one st for all of an object's slabs"
        )
    start = time.perf_counter()
    block = parse_block(settings.block)
    tw = texel_weights(block)
    blocks = [slab_blocks(f, k, block, tw) for k in sorted(f.slabs)]
    bu, bv, bs, bt = block
    cshape = (bu, bv, bs + 1, bt + 1)
    geo = np.concatenate([b.geo for b in blocks]) if blocks else np.zeros((0, *cshape, 4), np.float32)
    rgb = np.concatenate([b.rgb for b in blocks]) if blocks else np.zeros((0, *cshape, 3), np.float32)
    n = len(geo)
    rng = np.random.default_rng(settings.seed)

    # Geometry, scaled so that squared distance measures image cost (c·r in texels). Each
    # codeword then gets the smallest depth range that holds it (``range_classes``): smooth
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
        difficulty = probe_difficulty(x, settings, rng)
        kg = codebook_size(n, settings.blocks_per_codeword / difficulty, settings.codewords - 1)

        def store_geometry(cent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v = cent.reshape(-1, *cshape, 4) / scale
            cls = range_classes(v)
            q = geometry_to_u8(v, cls)
            return q, (geometry_from_u8(q, cls) * scale).reshape(len(q), -1)

        cent, gidx = kmeans(x, kg, settings, rng, store_geometry)
        v = cent.reshape(-1, *cshape, 4) / scale
        cls = range_classes(v)
        stored = geometry_to_u8(v, cls)
        perm = pca_order(stored)
        inverse = np.empty(len(perm), dtype=np.int64)
        inverse[perm] = np.arange(len(perm))
        gidx = inverse[gidx] + 1
        gbook = np.concatenate([gbook, stored[perm]])
        granges = np.concatenate([granges, cls[perm]])

        y = (rgb * tw[..., None]).reshape(n, -1)
        ka = codebook_size(n, settings.ambient_blocks_per_codeword, ambient_cap(settings))

        def store_ambient(cent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            q = np.clip(np.round(cent.reshape(-1, *cshape, 3) / tw[..., None] * 65535.0), 0, 65535)
            q = q.astype(np.uint16)
            return q, (unorm(q) * tw[..., None]).reshape(len(q), -1)

        acent, aidx = kmeans(y, ka, settings, rng, store_ambient)
        arg, _ = store_ambient(acent)
        aidx = aidx + 1
        full = np.full((len(arg), *cshape, 4), 65535, dtype=np.uint16)
        full[..., :3] = arg
        ambook = np.concatenate([ambook, full])

    ambook, aidx = reorder(ambook, aidx)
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
        tint=f.tint,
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
            out[name] = dataclasses.replace(done[key], name=f.name, bake_seconds=0.0, tint=f.tint)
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
