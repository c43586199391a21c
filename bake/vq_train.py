"""VQ training: deterministic k-means on an exact integer lattice (see ``bake/vq.py``).

``kmeans`` trains one codebook against what the GPU stores, ``_nearest`` finds the nearest
codeword of every vector with faiss and exact integer distances, ``probe_difficulty`` and
``codebook_size`` size the codebooks, ``pca_order`` orders them for the disk. ``VQSettings``
holds the parameters of the whole encoder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lightslab.bake.vq_codec import (
    DEFAULT_BLOCK,
    DEFAULT_CODEWORDS,
    DEPTH_BITS,
    INDEX_BITS,
    RANGE_BITS,
    parse_block,
)
from lightslab.core.errors import LightslabError

__all__ = [
    "MIN_CODEWORDS",
    "NEAREST_CANDIDATES",
    "VQSettings",
    "ambient_cap",
    "codebook_size",
    "kmeans",
    "pca_order",
    "probe_difficulty",
    "reorder",
]

MIN_CODEWORDS = 64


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
    # faiss (heavy) loads only when codebooks train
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


def kmeans(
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


def pca_order(book: np.ndarray) -> np.ndarray:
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


def reorder(book: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``pca_order`` of codewords 1.. (0, the reserved one, stays first), indices remapped."""
    perm = np.r_[0, pca_order(book[1:]) + 1]
    inverse = np.empty(len(perm), dtype=np.int64)
    inverse[perm] = np.arange(len(perm))
    return book[perm], inverse[idx]


def codebook_size(n: int, per: float, cap: int) -> int:
    return int(max(1, min(cap, max(MIN_CODEWORDS, math.ceil(n / per)))))


PROBE_CODEWORDS = 256


def probe_difficulty(x: np.ndarray, settings: VQSettings, rng: np.random.Generator) -> float:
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
