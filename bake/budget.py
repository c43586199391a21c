"""Resolution where the detail is: each object's focal-plane resolution chosen from its geometry
under a GPU-memory budget (``lightslab bake --budget MiB``, docs/METHOD.md §4).

A field blurs what is smaller than its focal-plane texel, and a part narrower than a texel
vanishes (a wire leg, a fence, a gear's teeth). How much an object loses at a resolution is
measured from its mesh alone, before any ray is baked:

- **Views.** For each baked slab axis the mesh is projected onto the slab's focal plane along
  five slopes (head-on and four diagonals at slope 1/2), over each slope's tight window
  (``core.slab.windows``): the rays the field stores. Each projection is rasterised at
  ``GRID``² pixel centres in float64 NumPy, so the result is the same on every machine.
- **Loss at N_st.** With a texel of k = ``GRID`` / N_st pixels: the pixels an opening with a
  k x k square removes (parts thinner than a texel) plus those a closing adds (gaps and holes
  narrower than a texel), weighted by ``THIN_WEIGHT``; plus a quarter texel along the
  silhouette's length (the band an edge is blurred over). Each view's loss is a fraction of
  its silhouette's area: a user frames what they look at, so an object is judged at its own
  size on screen, and a floor's soft rim does not outweigh a chair's vanished legs. The
  views' mean is summed over the objects that share the mesh's fields.
- **Texture detail.** A textured part adds the share of its texture's luminance variance
  (from its power spectrum) finer than what a texel resolves, a texel spanning so many
  texture pixels as the part's surface and texture-coordinate areas say, weighted by the
  part's share of the surface (``texture_loss``).
- **Allocation.** Every object starts at the lowest level of ``ST_LEVELS``; the step with the
  largest loss saved per byte is taken while it fits the budget. Objects that share fields
  move together; an object whose ``[objects.bake]`` sets ``st`` (or ``slab_st``) keeps it and
  its bytes count first. The camera-plane resolution ``uv`` stays as set. With ``per_slab``
  (``--per-slab``) each slab axis of an object is a unit of its own, with its views' loss.

With VQ (``--budget MiB --vq CODEWORDS``) a unit costs what its compressed fields can take at
most on the GPU (``vq_field_bytes``: a 32-bit word per block, the union tiles, and the largest
codebooks the settings allow), so the same budget buys a finer focal plane; the bake holds
each object's uncompressed fields while it compresses them, so a level is taken only while
they stay within ``VQ_RAW_MIB``.

Without ``--budget``, objects keep their settings while the scene's fields fit
``DEFAULT_BUDGET_MIB``; a larger scene is fitted to it, and the command says so.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lightslab.bake.sharing import bake_identity, object_identity
from lightslab.bake.vq_codec import block_grid, codeword_tile, texture_bytes
from lightslab.bake.vq_train import VQSettings, ambient_cap
from lightslab.core import slab as S
from lightslab.core.errors import LightslabError
from lightslab.core.mesh import ObjectMesh
from lightslab.core.packing import ATLAS_BYTES_PER_TEXEL, book_layout, pack_layers, pack_rects
from lightslab.core.scene import SLAB_NAMES, Scene

__all__ = [
    "DEFAULT_BUDGET_MIB",
    "GRID",
    "ST_LEVELS",
    "Allocation",
    "allocate",
    "atlas_bytes",
    "budget_table",
    "field_bytes",
    "fit_budget",
    "refuse_slab_st_for_vq",
    "resolutions",
    "silhouette",
    "silhouette_loss",
    "texture_loss",
    "thin_resolution",
    "too_coarse_for_thin_parts",
    "vq_field_bytes",
]

ST_LEVELS = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384)
"""Focal-plane resolutions the budget chooses from (about √2 apart)."""

GRID = 384
"""Pixels per side of each projection; a texel of the finest level spans one pixel."""

SLOPES = ((0.0, 0.0), (0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5))
"""Slopes (u, v) of the views of each slab axis."""

THIN_WEIGHT = 4.0
"""Weight of a part that vanishes (or a gap that closes) against the same area of blurred
edge: a missing leg changes what the object is, a soft edge only how sharp it looks."""

EDGE_BAND = 0.25
"""Mean width, in texels, of the band along a silhouette that a texel-sized blur gets wrong."""

DEFAULT_BUDGET_MIB = 4096
"""The budget a bake without ``--budget`` fits a scene into when its settings exceed it."""


VQ_RAW_MIB = 2048
"""Largest uncompressed fields of one object the budget lets a VQ bake hold (the bake holds
them while it compresses them; at uv 16 and three slabs, st 384 is 1.7 GiB)."""

ATLAS_LIMITS = (16384, 2048)
"""GL_MAX_TEXTURE_SIZE and GL_MAX_ARRAY_TEXTURE_LAYERS the budget packs the atlas for: what
desktop GPUs of the last decade report (the renderer packs for the device's own)."""


def atlas_bytes(groups: list[Allocation]) -> int:
    """GPU bytes of the atlas that holds the groups' fields, packed as ``render/field_atlas.py``
    packs them (its layers waste some texels between squares of different sizes), or with VQ
    as ``render/vq_atlas.py`` does (``vq_atlas_bytes``)."""
    if any(g.vq is not None for g in groups):
        return vq_atlas_bytes(groups)
    sides = []
    for g in groups:
        sides += [g.uv * g.st] * g.slabs + [g.st] * g.slabs
    sides.sort(reverse=True)
    size, _, layers, height = pack_layers(sides, *ATLAS_LIMITS)
    return size * height * layers * ATLAS_BYTES_PER_TEXEL


def field_bytes(uv: int, st: int, slabs: int) -> int:
    """GPU bytes of one object's fields: per slab the uv² tiles of st² texels and the union tile
    (``render/field_atlas.py``), before the atlas packs them into layers."""
    return slabs * (uv * uv + 1) * st * st * ATLAS_BYTES_PER_TEXEL


def _vq_counts(uv: int, st: int, slabs: int, vq: VQSettings) -> tuple[int, int, int]:
    """(blocks, most geometry codewords, most ambient codewords) of one object's VQ fields."""
    blocks = slabs * math.prod(block_grid((uv, uv, st, st), vq.block))
    return blocks, min(vq.codewords, blocks + 1), min(ambient_cap(vq) + 1, blocks + 1)


def vq_field_bytes(uv: int, st: int, slabs: int, vq: VQSettings) -> int:
    """Most GPU bytes one object's VQ fields can take: ``bake.vq_codec.texture_bytes`` with the
    largest codebooks ``vq`` allows."""
    blocks, geometry, ambient = _vq_counts(uv, st, slabs, vq)
    return texture_bytes(blocks, slabs * st * st, vq.block, geometry, ambient)


def vq_atlas_bytes(groups: list[Allocation]) -> int:
    """GPU bytes of the VQ atlas of the groups' fields at their largest codebooks, packed as
    ``render/vq_atlas.py`` packs them: the word images and the union tiles shelf-packed, the
    codebooks of every group in rows."""
    words, unions, kg, ka = [], [], 0, 0
    vq = next(g.vq for g in groups if g.vq is not None)
    for g in groups:
        nu, nv, ns, nt = block_grid((g.uv, g.uv, g.st, g.st), vq.block)
        words += [(nu * ns, nv * nt)] * g.slabs
        unions += [(g.st, g.st)] * g.slabs
        _, g_kg, g_ka = _vq_counts(g.uv, g.st, g.slabs, vq)
        kg, ka = kg + g_kg, ka + g_ka
    total = 0
    for rects, texel in ((words, 4), (unions, 1)):
        rects = sorted(rects, key=lambda r: -r[1])
        packed = pack_rects(rects, *ATLAS_LIMITS)
        if packed is None:
            return 2**62  # (more than any budget: the device could not hold it)
        w, h, n = packed[1]
        total += w * h * n * texel
    for count, texel in ((kg, 4), (ka, 8)):
        w, h, n = book_layout(count, codeword_tile(vq.block), ATLAS_LIMITS[0])[2]
        total += w * h * n * texel
    return total


def silhouette(tri: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width) bool: pixel centres (i + 0.5, j + 0.5) inside or on any of the 2D
    triangles ``tri`` (T, 3, 2), given in pixel units. Each triangle covers, in each pixel row
    it spans, one run of pixels: the row's centre line cut by its three edges, in float64."""
    tri = np.asarray(tri, dtype=np.float64)
    x, y = tri[..., 0], tri[..., 1]
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    keep = area != 0.0
    x, y, sign = x[keep], y[keep], np.sign(area[keep])
    r0 = np.maximum(np.ceil(y.min(axis=1) - 0.5), 0).astype(np.int64)
    r1 = np.minimum(np.floor(y.max(axis=1) - 0.5), height - 1).astype(np.int64)
    rows = np.maximum(r1 - r0 + 1, 0)
    idx = np.repeat(np.arange(len(rows)), rows)
    row = r0[idx] + np.arange(int(rows.sum())) - np.repeat(np.cumsum(rows) - rows, rows)
    yc = row + 0.5
    lo = np.full(len(idx), -np.inf)
    hi = np.full(len(idx), np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        # inside: sign * ((xb - xa) (y - ya) - (yb - ya) (x - xa)) >= 0, linear in x
        xa, ya, xb, yb = x[idx, a], y[idx, a], x[idx, b], y[idx, b]
        slope = -(yb - ya) * sign[idx]
        const = ((xb - xa) * (yc - ya) + (yb - ya) * xa) * sign[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            cut = -const / slope
        lo = np.where(slope > 0, np.maximum(lo, cut), lo)
        hi = np.where(slope < 0, np.minimum(hi, cut), hi)
        empty = (slope == 0) & (const < 0)
        hi = np.where(empty, -np.inf, hi)
    c0 = np.maximum(np.ceil(lo - 0.5), 0)
    c1 = np.minimum(np.floor(hi - 0.5), width - 1)
    run = c1 >= c0
    row, c0, c1 = row[run], c0[run].astype(np.int64), c1[run].astype(np.int64)
    starts = np.zeros((height, width + 1), dtype=np.int32)
    np.add.at(starts, (row, c0), 1)
    np.add.at(starts, (row, c1 + 1), -1)
    return np.cumsum(starts, axis=1)[:, :width] > 0


def _views(mesh: ObjectMesh, slabs: Iterable[int]) -> list[np.ndarray]:
    """The silhouette mask of each view of the baked slab axes, over the view's window."""
    center, half = S.padded_box(mesh.bounds)
    pos, faces, _ = mesh.merged()
    pos = np.asarray(pos, dtype=np.float64)
    out = []
    for axis in sorted({k // 2 for k in slabs}):
        slab = 2 * axis
        loc = S.slab_local(slab, pos, center)
        for u, v in SLOPES:
            wb, we = S.windows(half, slab, u, v)
            s = loc[:, 1] - u * loc[:, 0]
            t = loc[:, 2] - v * loc[:, 0]
            xy = np.stack([(s + wb) / (2 * wb) * GRID, (t + we) / (2 * we) * GRID], axis=-1)
            mask = silhouette(xy[faces], GRID, GRID)
            out.append(mask)
    return out


def opening(mask: np.ndarray, k: int, outside: bool = False) -> np.ndarray:
    """The union of the k x k squares that fit inside ``mask``; beyond its edges ``mask`` is
    taken to be ``outside``. (An erosion then a dilation, the dilation's window reflected.)"""
    pad = np.pad(mask, k, constant_values=outside).view(np.uint8)
    eroded = ndimage.minimum_filter(pad, size=k, mode="constant", cval=int(outside))
    origin = -1 if k % 2 == 0 else 0
    opened = ndimage.maximum_filter(eroded, size=k, mode="constant", cval=0, origin=origin)
    return opened[k:-k, k:-k].astype(bool)


def silhouette_loss(mesh: ObjectMesh, slabs: Iterable[int], levels=ST_LEVELS) -> np.ndarray:
    """(len(levels),) the mesh's estimated loss at each focal-plane resolution, as a fraction
    of its silhouette's area, averaged over the views (see the module doc)."""
    loss = np.zeros(len(levels))
    views = 0
    for mask in _views(mesh, slabs):
        area = np.count_nonzero(mask)
        if area == 0:
            continue  # seen edge on: the other views measure it
        views += 1
        inner = mask & ~ndimage.binary_erosion(mask, border_value=0)
        length = float(np.count_nonzero(inner))  # silhouette length, in pixels
        for i, st in enumerate(levels):
            k = GRID / st
            side = int(round(k))
            lost = 0
            if side >= 2:
                lost = np.count_nonzero(mask & ~opening(mask, side))  # thinner than a texel
                lost += np.count_nonzero(~opening(~mask, side, outside=True) & ~mask)  # gaps
            loss[i] += (THIN_WEIGHT * lost + EDGE_BAND * k * length) / area
    return loss / max(views, 1)


TEXTURE_WEIGHT = 1.0
"""Weight of texture detail lost (as a share of the texture's luminance variance, over the
textured share of the surface) against the silhouette's losses."""

TEXTURE_SIDE = 1024
"""Textures larger than this are box-filtered to it before their spectrum is taken."""


def _triangle_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    if p.shape[-1] == 2:
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def texture_loss(mesh: ObjectMesh, slabs: Iterable[int], levels=ST_LEVELS) -> np.ndarray:
    """(len(levels),) the share of the mesh's texture detail finer than a focal-plane texel at
    each resolution: per textured part, the luminance variance (its power spectrum) above the
    frequency a texel resolves, where a texel spans (its object-space size) / (the object-space
    size of a texture pixel, from the part's surface and texture-coordinate areas) texture
    pixels; weighted by the part's share of the surface, times ``TEXTURE_WEIGHT``. Zero for an
    untextured mesh."""
    loss = np.zeros(len(levels))
    center, half = S.padded_box(mesh.bounds)
    axes = sorted({k // 2 for k in slabs})
    if not axes:
        return loss
    windows = np.mean([2.0 * max(S.windows(half, 2 * a, 0.0, 0.0)) for a in axes])
    surface = sum(float(_triangle_areas(p.positions, p.faces).sum()) for p in mesh.parts)
    for p in mesh.parts:
        if p.texture is None or p.uvs is None or not len(p.faces) or not surface > 0:
            continue
        area = float(_triangle_areas(p.positions, p.faces).sum())
        uv_area = float(_triangle_areas(p.uvs, p.faces).sum())
        lum = np.asarray(p.texture, dtype=np.float64)[..., :3].mean(axis=-1)
        h, w = lum.shape
        if not (area > 0 and uv_area > 0) or h < 2 or w < 2:
            continue
        pixel = math.sqrt(area / (uv_area * w * h))  # object units per texture pixel
        b = max(1, math.ceil(max(h, w) / TEXTURE_SIDE))
        if b > 1:
            lum = lum[: h // b * b, : w // b * b].reshape(h // b, b, w // b, b).mean(axis=(1, 3))
            pixel *= b
        power = np.abs(np.fft.fft2(lum - lum.mean())) ** 2
        fy, fx = np.meshgrid(np.fft.fftfreq(lum.shape[0]), np.fft.fftfreq(lum.shape[1]), indexing="ij")
        freq = np.hypot(fx, fy)  # cycles per texture pixel
        total = float(power.sum())
        if not total > 0:
            continue
        for i, st in enumerate(levels):
            span = (windows / st) / pixel  # texture pixels per focal-plane texel
            loss[i] += area / surface * float(power[freq > 0.5 / span].sum()) / total
    return TEXTURE_WEIGHT * loss


THIN_SHARE = 0.02
"""Share of a view's silhouette that a part must make up to count as the mesh's thin part."""

_THIN_SIDES = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
_thin_cache: dict[tuple, int] = {}
_coarse_cache: dict[tuple, bool] = {}


def _thin_key(mesh: ObjectMesh, slabs: Iterable[int]) -> tuple:
    return (bake_identity(mesh).hash, tuple(sorted({k // 2 for k in slabs})))


def _removes_thin(mask: np.ndarray, k: int) -> bool:
    """Whether an opening with a k x k square removes ``THIN_SHARE`` of the silhouette."""
    area = np.count_nonzero(mask)
    return bool(area) and np.count_nonzero(mask & ~opening(mask, k)) >= THIN_SHARE * area


def thin_resolution(mesh: ObjectMesh, slabs: Iterable[int]) -> int:
    """The focal-plane resolution below which the mesh's thinnest parts are narrower than a
    texel: GRID / k for the least square side k whose opening removes ``THIN_SHARE`` of some
    view's silhouette (0 when no square up to ``GRID`` / 8 does). A field baked coarser loses
    those parts (a wire, a chair's legs) at any distance. Kept per mesh geometry."""
    key = _thin_key(mesh, slabs)
    if key not in _thin_cache:
        least = None
        for mask in _views(mesh, slabs):
            for k in _THIN_SIDES:
                if least is not None and k >= least:
                    break
                if _removes_thin(mask, k):
                    least = k
                    break
        _thin_cache[key] = 0 if least is None else GRID // least
    return _thin_cache[key]


def too_coarse_for_thin_parts(mesh: ObjectMesh, slabs: Iterable[int], st: int | Mapping[int, int]) -> bool:
    """``st < thin_resolution(mesh, slabs)``, with one opening per view: the largest side k
    of ``_THIN_SIDES`` with GRID // k > st (an opening removes the more the larger its
    square). ``st`` may give each slab its own (slab index -> st): then each slab axis is
    judged at the coarsest of its slabs. Kept per mesh geometry, slab axis and resolution."""
    slabs = sorted(set(slabs))
    per = st if isinstance(st, Mapping) else dict.fromkeys(slabs, st)
    for axis in sorted({k // 2 for k in slabs}):
        axis_slabs = [k for k in slabs if k // 2 == axis]
        coarsest = int(min(per[k] for k in axis_slabs))
        key = (*_thin_key(mesh, axis_slabs), coarsest)
        if key not in _coarse_cache:
            sides = [k for k in _THIN_SIDES if GRID // k > coarsest]
            views = _views(mesh, axis_slabs)
            _coarse_cache[key] = bool(sides) and any(_removes_thin(m, sides[-1]) for m in views)
        if _coarse_cache[key]:
            return True
    return False


@dataclass
class Allocation:
    """One unit of the allocation: the slabs of one slab axis (or all slabs) of a group of
    objects that share fields, with its settings, loss curve and chosen level."""

    names: list[str]
    uv: int
    slabs: int
    loss: np.ndarray | None
    """Loss per level of ``ST_LEVELS`` (None: the resolution is fixed)."""
    st: int
    fixed: bool
    slab_ids: tuple[int, ...] = ()
    """The slabs (indices into ``SLAB_NAMES``) that take this unit's ``st``."""
    vq: VQSettings | None = None
    """The VQ the fields will be compressed with (their bytes are ``vq_field_bytes``)."""

    def bytes_at(self, st: int) -> int:
        if self.vq is None:
            return field_bytes(self.uv, st, self.slabs)
        return vq_field_bytes(self.uv, st, self.slabs, self.vq)

    def bakes_at(self, st: int) -> bool:
        """Whether the bake can hold the fields at ``st`` (with VQ: ``VQ_RAW_MIB`` a unit)."""
        return self.vq is None or field_bytes(self.uv, st, self.slabs) <= VQ_RAW_MIB * 2**20

    @property
    def bytes(self) -> int:
        return self.bytes_at(self.st)

    @property
    def label(self) -> str:
        return " ".join(SLAB_NAMES[k] for k in self.slab_ids)


def allocate(groups: list[Allocation], budget: int) -> bool:
    """Choose each free group's ``st`` from ``ST_LEVELS`` in place: greedy by loss saved per
    byte, within ``budget`` bytes of fields (the fixed groups' counted first). Ties go to the
    group listed first, so the result depends on the scene alone. False when even the lowest
    level does not fit (the groups are left there)."""
    level = {}
    used = 0
    for i, g in enumerate(groups):
        if not g.fixed:
            g.st, level[i] = ST_LEVELS[0], 0
        used += g.bytes
    if used > budget:
        return False

    def step(i: int) -> tuple[float, int, int] | None:
        g, n = groups[i], level[i]
        if n + 1 >= len(ST_LEVELS) or not g.bakes_at(ST_LEVELS[n + 1]):
            return None
        extra = g.bytes_at(ST_LEVELS[n + 1]) - g.bytes
        gain = (g.loss[n] - g.loss[n + 1]) / extra
        return (-gain, i, extra) if gain > 0 else None

    # A step that does not fit now never will (the bytes used only grow): it is dropped.
    heap = [s for s in map(step, level) if s is not None]
    heapq.heapify(heap)
    while heap:
        _, i, extra = heapq.heappop(heap)
        if used + extra > budget:
            continue
        used += extra
        level[i] += 1
        groups[i].st = ST_LEVELS[level[i]]
        nxt = step(i)
        if nxt is not None:
            heapq.heappush(heap, nxt)
    return True


def _groups(
    scene: Scene, uv: int | None, per_slab: bool = False, vq: VQSettings | None = None
) -> list[Allocation]:
    """The scene's allocation units in scene order, with their loss: per group of objects that
    share fields, one per slab axis (``per_slab``) or one for all its slabs. An object whose
    ``[objects.bake]`` sets ``st`` or ``slab_st`` keeps them: a fixed unit per resolution.
    ``vq``: the units' fields are compressed so."""
    groups: dict[tuple, list[Allocation]] = {}
    meshes: dict[tuple, tuple[ObjectMesh, list[int]]] = {}
    weight: dict[tuple, float] = {}
    for obj in scene.objects:
        ident = object_identity(obj)
        n_uv = obj.bake.uv if uv is None else uv
        slabs = sorted({SLAB_NAMES.index(s) for s in obj.bake.slabs})
        fixed = obj.bake.st_given or bool(obj.bake.slab_st)
        given = tuple(sorted(obj.bake.resolutions().items())) if fixed else None
        key = (ident.hash, n_uv, tuple(slabs), given)
        if key not in groups:
            if fixed:  # one unit per resolution the object sets
                per = obj.bake.resolutions()
                parts = [
                    (tuple(k for k in slabs if per[k] == st), st)
                    for st in dict.fromkeys(per[k] for k in slabs)
                ]
            elif per_slab:
                axes = sorted({k // 2 for k in slabs})
                parts = [(tuple(k for k in slabs if k // 2 == a), obj.bake.st) for a in axes]
            else:
                parts = [(tuple(slabs), obj.bake.st)]
            groups[key] = [Allocation([], n_uv, len(ids), None, st, fixed, ids, vq) for ids, st in parts]
            meshes[key] = (ident.mesh, slabs)
            weight[key] = 0.0
        for g in groups[key]:
            g.names.append(obj.name)
        weight[key] += 1.0  # each instance can be seen as closely as the others
    for key, units in groups.items():
        mesh, slabs = meshes[key]
        axes = len({k // 2 for k in slabs})
        for g in units:
            if not g.fixed:
                share = len({k // 2 for k in g.slab_ids}) / axes  # of the object's mean over views
                loss = silhouette_loss(mesh, g.slab_ids) + texture_loss(mesh, g.slab_ids)
                g.loss = loss * share * weight[key]
    return [g for units in groups.values() for g in units]


def resolutions(groups: list[Allocation]) -> dict[str, dict[int, int]]:
    """Object name -> slab index -> the focal-plane resolution the allocation chose."""
    out: dict[str, dict[int, int]] = {}
    for g in groups:
        for n in g.names:
            out.setdefault(n, {}).update(dict.fromkeys(g.slab_ids, g.st))
    return out


def refuse_slab_st_for_vq(scene: Scene, hint: str) -> None:
    """Refuse VQ for a scene whose objects set their own slabs' st (``slab_st``): it needs
    one st for all of an object's slabs. ``hint``: what the message tells the user to do."""
    own = [o.name for o in scene.objects if o.bake.slab_st]
    if own:
        raise LightslabError(
            f"--vq: object {own[0]!r} sets slab_st in [objects.bake]; vector quantisation needs one "
            f"st for all of an object's slabs ({hint})"
        )


def fit_budget(
    scene: Scene,
    budget_mib: float | None,
    *,
    uv: int | None = None,
    per_slab: bool = False,
    vq: VQSettings | None = None,
) -> tuple[Scene, list[Allocation] | None]:
    """``scene`` with each object's focal-plane resolutions chosen under ``budget_mib`` (the
    module doc), per slab axis (``per_slab``) or one per object, and the allocation (None
    when nothing was chosen: no budget given and the settings fit ``DEFAULT_BUDGET_MIB``).
    An object's ``st`` becomes the largest of its slabs', ``slab_st`` the others. With ``vq``
    the budget holds the compressed fields, one ``st`` per object."""
    if budget_mib is not None and not budget_mib > 0:
        raise LightslabError(f"--budget: expected a number of MiB > 0, got {budget_mib}")
    if vq is not None:
        if per_slab:
            raise LightslabError(
                "--per-slab and --vq: vector quantisation needs one st for all of an object's slabs"
            )
        if budget_mib is None:
            raise LightslabError("fit_budget: a VQ budget needs its MiB")
        refuse_slab_st_for_vq(scene, "remove slab_st")
    if budget_mib is None:
        total, seen = 0, set()
        for obj in scene.objects:
            n_uv = obj.bake.uv if uv is None else uv
            per = obj.bake.resolutions()
            key = (object_identity(obj).hash, n_uv, tuple(per.items()))
            if key not in seen:
                seen.add(key)
                total += sum(field_bytes(n_uv, st, 1) for st in per.values())
        if total <= DEFAULT_BUDGET_MIB * 2**20:
            return scene, None
        budget_mib = DEFAULT_BUDGET_MIB
    groups = _groups(scene, uv, per_slab, vq)
    budget = int(budget_mib * 2**20)
    target = budget
    # The packed atlas is larger than the fields: aim the fields lower until it fits, by the
    # excess or at least 1/64 of the budget a step.
    for _ in range(48):
        fits = allocate(groups, target)
        packed = atlas_bytes(groups)
        if packed <= budget or not fits:  # not fits: every group at its lowest level
            break
        target -= max(packed - budget, budget // 64)
    else:
        allocate(groups, 0)  # the lowest levels
        packed = atlas_bytes(groups)
    if packed > budget:
        lowest = ", ".join(dict.fromkeys(f"{g.names[0]} at st {g.st}" for g in groups))
        raise LightslabError(
            f"--budget {budget_mib:,g} MiB: the fields need at least {packed / 2**20:,.1f} MiB "
            f"on the GPU ({lowest}); raise the budget, lower --uv, or bake fewer slabs"
        )
    chosen = resolutions(groups)
    objects = []
    for o in scene.objects:
        per = chosen[o.name]
        st = max(per.values())
        slab_st = tuple((SLAB_NAMES[k], v) for k, v in sorted(per.items()) if v != st)
        objects.append(dataclasses.replace(o, bake=dataclasses.replace(o.bake, st=st, slab_st=slab_st)))
    return dataclasses.replace(scene, objects=objects), groups


def budget_table(groups: list[Allocation], budget_mib: float) -> str:
    """What the budget chose: per unit (objects, slabs), uv, st, MiB (with VQ: at most); and
    the total."""
    vq = any(g.vq is not None for g in groups)
    head = f"{'objects':<32} {'slabs':<17} {'uv':>4} {'st':>5} {'MiB':>9}" + (" (VQ, at most)" if vq else "")
    lines = [head, "-" * len(head)]
    for g in groups:
        names = ", ".join(g.names)
        names = names if len(names) <= 32 else names[:29] + "..."
        mark = " (set)" if g.fixed else ""
        lines.append(f"{names:<32} {g.label:<17} {g.uv:>4} {g.st:>5} {g.bytes / 2**20:>9.1f}{mark}")
    total = sum(g.bytes for g in groups) / 2**20
    lines.append(
        f"{'total':<32} {'':<17} {'':>4} {'':>5} {total:>9.1f}, {atlas_bytes(groups) / 2**20:.1f} packed on "
        f"the GPU, of a {budget_mib:,g} MiB budget"
    )
    return "\n".join(lines)
