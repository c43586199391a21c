"""VQ serialisation: a compressed object to and from its bundle components (see ``bake/vq.py``).

On disk, all per object and zstd-compressed: the codebooks channel-planar, the codewords' range
classes, the index planes of all slabs in one frame each, the depth offsets of non-empty blocks
as residuals of a median predictor. ``fields_from_components`` refuses parts that do not fit
each other.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from lightslab.bake.bundle_format import Component, component_dtypes, hull_of_entry
from lightslab.bake.vq_codec import (
    DEPTH_BITS,
    DEPTH_RANGES,
    DEPTH_UNIT_TEXELS,
    EMPTY_GEOMETRY,
    RANGE_BITS,
    CompressedFields,
    VQCodebooks,
    VQSlab,
    block_grid,
    gpu_bytes,
)
from lightslab.core.errors import BundleError
from lightslab.core.scene import SLAB_NAMES

__all__ = [
    "C_AMBIENT_BOOK",
    "C_AMBIENT_INDEX",
    "C_DEPTH_OFFSET",
    "C_DEPTH_RANGE",
    "C_GEOMETRY_BOOK",
    "C_GEOMETRY_INDEX",
    "VQ_FEATURE",
    "bundle_components",
    "fields_from_components",
    "vq_manifest_entry",
]

VQ_FEATURE = "vq"
"""The manifest feature a reader must understand to render compressed objects."""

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
    grid = [len(entry["slabs"]), *block_grid((f.uv, f.uv, f.st, f.st), block)]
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
