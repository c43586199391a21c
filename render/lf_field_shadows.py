"""Shadows between objects through the lights' shadow maps of the fields.

Pass 2's shadow volumes cost a draw's vertices per (light, occluder) pair and a lookup per
pixel a volume covers, so their cost grows with the occluders: a crowd of a thousand objects
under sixteen lights covers the screen many times over. A light's shadow map of the fields
costs the same for any number of objects: every object's box is drawn into the cube of six
tiles around the light, and each texel runs the G-buffer's eye-ray lookup with the eye at the
light (``lf_field_map.frag``, the paper's eye at the light), keeping the nearest surface the
fields hold along its ray: its distance and its object. The lighting pass then tests each
surface point against each mapped light's map, four texels (percentage-closer), once per
pixel and light (``field_shadow.glsl``); a texel of the point's own object casts nothing
there, as the object's own shadow is its field's.

The maps depend on the lights and on where the objects are, not on the camera: they are
drawn again only when a light or an object moves (``kept``), so a camera moving through a
still crowd pays the test per pixel alone, and then only the tiles whose content changed
(``tile_keys``).

Which lights get a map (``choose``): with ``"auto"``, every light once the frame has
``MAPS_FROM`` (light, occluder) pairs after pass 2's culling (the crossover measured on the
crowd bench, docs/METHOD.md §5), so small scenes keep the volumes' softer, per-pair shadows;
``"on"`` every light, ``"off"`` none. A light inside an object's box keeps the volumes (its
cube would have to see that box from inside). With ``"auto"``, an object near the camera,
where a map texel spans several pixels, casts through pass 2's volumes instead, dissolving
from the maps to them with the 4x4 dither (``volume_shares``); ``"on"`` keeps the maps alone.

GL calls when the maps are drawn: a clear (of the whole atlas, or one draw of a quad per
changed tile) and one draw, whatever the numbers of objects and lights (the instances, every
object in every face of every mapped light its bounding sphere meets, are one vertex stream
of boxes); none when they are kept.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass, field

import moderngl
import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.core.scene import Scene
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.render import lf_geometry
from lightslab.render.lf_common import (
    DRAW_WIDTH,
    BoxStream,
    DrawCounter,
    PassUnits,
    ProgramVaos,
    Unit,
    row_texture,
    set_uniform,
)
from lightslab.render.lf_tables import MOVED_SHARE, ObjectTable, Placed

MAPS_FROM = 64
"""(light, occluder) pairs a frame needs, after culling, for ``"auto"`` to give its lights
maps: where the maps, drawn again every frame, cost what the volumes do on the crowd bench
(docs/METHOD.md §5; kept still, they cost less from a few pairs on). Drawing them costs
the same for any number of objects (their texels are ``MAP_TEXELS`` in all up to 16 lights,
``KEEP_FACE`` a face each past that), the volumes a draw's vertices and fragments per pair."""
MAP_TEXELS = 4096 * 1536
"""Texels the maps share while their faces are larger than ``KEEP_FACE`` (up to 16 lights):
48 MiB with their depth (two 16-bit floats and a 24-bit depth each)."""
MAX_FACE = 512
"""Texels per side of a cube face at most (one or a few lights)."""
KEEP_FACE = 256
"""... and at least while the device's texture size allows: past the lights that fit
``MAP_TEXELS`` at this size, the atlas grows by a light's six faces (3 MiB) a light instead
of every light's shadows coarsening, as a shadow's size on screen does not depend on how
many other lights there are (docs/METHOD.md §5)."""
MIN_FACE = 64
"""... and at least; more lights than fit at this size keep the volumes."""
FACE_STEP = 8
"""Faces are the largest multiple of this many texels with which every light fits: one more
light makes every face a little smaller, not half the size at a power of two."""
ATLAS_WIDTH = 4096
MAP_TEXEL_BYTES = 8
"""GPU bytes of an atlas texel: two 16-bit floats and a depth (24 bits, kept in 4 bytes)."""
BLOCK_LIGHTS = 64
"""Rows of ``FieldMapBlock`` (field_shadow.glsl): the renderer's most lights."""
BLOCK_BINDING = 8
"""Its binding point, after the mesh shadows' (``lf_mesh_shadows.BLOCK_BINDING``)."""
CLEAR_DISTANCE = 60000.0
"""A cleared texel's distance (below the 16-bit float's largest): nothing there."""
VOLUME_FROM = 4.0
"""Screen pixels a map texel spans at an object from which its shadows start to come from
pass 2's volumes (``volume_shares``)..."""
VOLUME_FULL = 8.0
"""... and from which they come from the volumes alone."""
VOLUME_PAIRS = 4096
"""Volumes the near objects' shares may draw in a frame (``volume_shares``): the cost of pass 2
stays bounded whatever the lights, as the maps' does."""

MODES = ("auto", "on", "off")
LIGHTING_DEFINES = frozenset(
    {
        "NUM_LIGHTS",
        "HAS_SPOT",
        "SHADOWS",
        "NORMAL_FIELD",
        "SOFT_SHADOWS",
        "MESH_SHADOWS",
        "FIELD_MAPS",
        "DEBUG_MODE",
    }
)

GL_CLIP_DISTANCE0 = 0x3000
GL_DEPTH_CLAMP = 0x864F

_SQRT2 = math.sqrt(2.0)


def face_masks(lights: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(L, 6, n): whether the sphere at each of ``centres`` ((n, 3)) of radius ``radii`` meets
    each cube face's pyramid of each of ``lights`` ((L, 3)), a light's faces in turn (+x,
    -x, +y, -y, +z, -z): the face's axis component of the centre less the light is at least
    each other component's magnitude, within the radius. Found a component at a time over
    (L, n) planes, written where the maps' tile order wants them."""
    lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    slack = -np.asarray(radii, dtype=np.float64) * _SQRT2
    rel = [centres[:, a][None, :] - lights[:, a][:, None] for a in range(3)]
    size = [np.abs(r) for r in rel]
    out = np.empty((len(lights), 6, len(centres)), dtype=bool)
    for a in range(3):
        # the axis component less the larger other magnitude: the smaller of the two
        # differences the test asks of each, exactly; -x's, -(x + others), compared negated
        others = np.maximum(size[(a + 1) % 3], size[(a + 2) % 3])
        np.greater_equal(rel[a] - others, slack, out=out[:, 2 * a])
        np.less_equal(rel[a] + others, -slack, out=out[:, 2 * a + 1])
    return out


@dataclass
class PlanInputs:
    """What a ``FieldMapPlan`` was made of, for ``plan`` to update it to the next frame."""

    asked: np.ndarray
    """Per light, whether it was asked for a map (before the atlas' fit)."""
    lights: np.ndarray
    max_size: int
    rows: int | None
    """The cap on the atlas's rows (``map_rows``)."""
    centres: np.ndarray
    radii: np.ndarray
    include: np.ndarray
    """(mapped lights, n) the include mask of the mapped lights."""
    model: np.ndarray
    fields: np.ndarray | None
    hashes: np.ndarray
    """Per object, its ``object_hashes``."""
    farthest: np.ndarray
    """Per mapped light, the farthest reach of its objects' spheres (-inf: none) ..."""
    arg_far: np.ndarray
    """... the object that gives it ..."""
    nearest: np.ndarray
    """... the nearest ..."""
    arg_near: np.ndarray
    """... and the object that gives that."""


@dataclass
class FieldMapPlan:
    """A frame's maps: which lights have one, their tiles, and the instances drawn."""

    mapped: np.ndarray
    """Per light, whether it has a map (pass 2 draws no volumes for it)."""
    rows: np.ndarray = field(default_factory=lambda: np.zeros((BLOCK_LIGHTS, 4), dtype=np.float32))
    """``FieldMapBlock``: per light (first tile or -1, texels per side, near, far)."""
    order: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Every box drawn into a face, as tile * objects + object, ascending: by tile, then
    object, so a tile's instances are one run (tiles do not overlap, so the order between
    tiles draws the same texels)."""
    light_rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 8), dtype=np.float32))
    """Per mapped light in tile order: its position, index, and its ``rows`` row."""
    face: int = 0
    cols: int = 1
    """Tiles per row of the atlas."""
    height: int = 0
    """Texel rows of the atlas the tiles use."""
    objects: int = 0
    """The objects it was planned for."""
    sums: np.ndarray | None = None
    """Per tile, the wrapping sum of its instances' words (``instance_words``): ``tile_keys``
    without the light rows. None when planned without the objects' matrices."""
    made_of: PlanInputs | None = None
    """What it was made of (None when planned without the matrices)."""

    @property
    def tiles(self) -> np.ndarray:
        """Each instance's tile, as integers."""
        return self.order // max(self.objects, 1)

    @property
    def instances(self) -> np.ndarray:
        """(object, light, face, tile) of every instance (``instance_rows``)."""
        return self.instance_rows(self.order)

    def instance_rows(self, order: np.ndarray) -> np.ndarray:
        """(object, light, face, tile) float32 rows of the instances of these ``order`` keys."""
        n = max(self.objects, 1)
        return _instances(np.flatnonzero(self.mapped), order // n, order % n)

    def runs(self, tiles: np.ndarray) -> np.ndarray:
        """The rows of the instances of these ``tiles`` (ascending), in their order."""
        n = max(self.objects, 1)
        tiles = np.asarray(tiles, dtype=np.int64)
        first = np.searchsorted(self.order, tiles * n)
        last = np.searchsorted(self.order, (tiles + 1) * n)
        length = last - first
        start = np.cumsum(length) - length
        return np.arange(int(length.sum())) + np.repeat(first - start, length)


def choose(mode: str, may: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Per light, whether it gets a map: ``mode`` (``MODES``) given the (light, object)
    occluders left by culling (``may``) and whether the light lies in some object's box."""
    if mode not in MODES:
        raise LightslabError(f"unknown field maps {mode!r}; expected one of {', '.join(MODES)}")
    if mode == "off":
        return np.zeros(len(may), dtype=bool)
    if mode == "on":
        return ~inside
    return np.full(len(may), int(may.sum()) >= MAPS_FROM) & ~inside


def map_rows(mib: float | None, max_size: int) -> int:
    """Rows of atlas texels the maps may take: those that fit ``mib`` MiB of GPU memory
    (``LightFieldOptions.field_map_mib``; None: no cap), within the device's ``max_size``."""
    if mib is None:
        return int(max_size)
    width = min(ATLAS_WIDTH, int(max_size))
    return min(int(mib * 2**20) // (width * MAP_TEXEL_BYTES), int(max_size))


def atlas_height(n_lights: int, max_size: int, rows: int | None = None) -> int:
    """Rows of texels the maps of ``n_lights`` may take: ``MAP_TEXELS``' rows, or as many as
    give every light ``KEEP_FACE`` texels a face, within the device's ``max_size`` and
    ``rows`` (``map_rows``: a cap on their memory)."""
    width = min(ATLAS_WIDTH, int(max_size))
    top = int(max_size) if rows is None else min(int(rows), int(max_size))
    keep = -(-6 * n_lights // max(width // KEEP_FACE, 1)) * KEEP_FACE
    return min(max(MAP_TEXELS // width, keep), top)


@functools.lru_cache(maxsize=128)
def face_size(n_lights: int, max_size: int, rows: int | None = None) -> tuple[int, int, int]:
    """(texels per face side, tiles per atlas row, lights that fit) for ``n_lights`` maps:
    the largest face from ``MAX_FACE`` down, ``FACE_STEP`` texels at a time, whose tiles fit
    ``atlas_height`` rows (``rows``: its cap) and the device's ``max_size`` columns; at least
    ``MIN_FACE``, at which fewer lights may fit (none below ``MIN_FACE`` rows)."""
    width = min(ATLAS_WIDTH, int(max_size))
    height_max = atlas_height(n_lights, max_size, rows)
    face = MAX_FACE
    while True:
        cols = max(width // face, 1)
        fits = (height_max // face) * cols // 6
        if face <= MIN_FACE or fits >= n_lights:
            return face, cols, fits
        face = max(face - FACE_STEP, MIN_FACE)


def column_medians(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=0)`` of a (k >= 1, m) array without NaNs, the same values, in a
    few calls (a frame asks it of a column or two)."""
    half = a.shape[0] // 2
    if a.shape[0] % 2:
        return np.partition(a, half, axis=0)[half]
    p = np.partition(a, (half - 1, half), axis=0)
    return (p[half - 1] + p[half]) / 2.0


def light_distances(lights: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Per object, its median distance from the ``lights`` (positions; 0 with none)."""
    if not len(lights):
        return np.zeros(len(centres))
    return column_medians(lf_geometry.distances(lights, centres))


VIEW_MARGIN = 2.0
"""How many times its bounding radius an object may lie outside the view and keep part of its
volume share (``view_weight``): its shadow may reach into the image."""


def view_weight(camera, aspect: float, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(n,) per bounding sphere, 1 where it meets the cone around the camera's view frustum
    (through its corners; no far plane), 0 where even grown ``VIEW_MARGIN`` times it misses
    it, and a ramp in the angle between, so a share it scales changes smoothly as the camera
    turns."""
    eye = np.asarray(camera.position, dtype=np.float64)
    ahead = np.asarray(camera.target, dtype=np.float64) - eye
    ahead /= max(float(np.linalg.norm(ahead)), 1e-30)
    half = math.atan(math.tan(math.radians(camera.fov_y_deg) / 2.0) * math.sqrt(1.0 + aspect * aspect))
    rel = np.asarray(centres, dtype=np.float64) - eye
    dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", rel, rel)), 1e-30)
    r = np.asarray(radii, dtype=np.float64)
    angle = np.arccos(np.clip(rel @ ahead / dist, -1.0, 1.0))
    own = np.arcsin(np.clip(r / dist, 0.0, 1.0))
    grown = np.arcsin(np.clip(VIEW_MARGIN * r / dist, 0.0, 1.0))
    past = angle - own - half  # how far the sphere lies outside the cone (<= 0: it meets it)
    weight = np.clip(1.0 - past / np.maximum(grown - own, 1e-9), 0.0, 1.0)
    return np.where(dist <= VIEW_MARGIN * r, 1.0, weight)


def map_pixels(far: np.ndarray, centres: np.ndarray, radii: np.ndarray, face: int, camera: np.ndarray,
               pixel: float) -> np.ndarray:  # fmt: skip
    """(n,) screen pixels a map texel spans at each object (``volume_shares``' arguments)."""
    rel = centres - camera
    near = np.maximum(np.sqrt(np.einsum("ij,ij->i", rel, rel)) - radii, 1e-6)
    return (2.0 * far / face) / (near * pixel)


def volume_shares(far: np.ndarray, centres: np.ndarray, radii: np.ndarray, face: int, camera: np.ndarray,
                  pixel: float, pairs: np.ndarray | None = None, budget: int | None = None,
                  pixels: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Per object, the share of pixels where its shadows come from pass 2's volumes rather
    than from the lights' maps: 0 while a map texel at the object (``face`` texels a
    90-degree face, at ``far``, its median distance from the lights) spans at most
    ``VOLUME_FROM`` pixels on screen (``pixel``: a pixel's width per unit of distance from
    the ``camera``, at the object's nearest point), 1 from ``VOLUME_FULL`` on, a ramp
    between, so an object coming near dissolves its shadows from the maps to the volumes
    (the 4x4 dither of lf_dither.glsl) instead of switching in one frame.

    ``pairs``: per object, the volumes it would draw (its mapped lights); ``budget``: the most
    of them a frame draws. Past it the ramp moves up, to start at the footprint of the first
    object (the largest footprints first) that would exceed the budget, and keeps its ratio,
    so the nearest objects keep their volumes and the shares stay continuous in the camera.
    ``pixels``: ``map_pixels`` of these arguments, when found."""
    if pixels is None:
        pixels = map_pixels(far, centres, radii, face, camera, pixel)
    start = VOLUME_FROM
    if pairs is not None and budget is not None and len(pixels):
        # only objects past VOLUME_FROM can move the start: the budget's count over them,
        # the largest footprints first, is the whole count's up to where it could
        past = np.flatnonzero(pixels > VOLUME_FROM)
        order = past[np.argsort(-pixels[past], kind="stable")]
        over = np.flatnonzero(np.cumsum(np.asarray(pairs)[order]) > budget)
        if len(over):
            start = max(start, float(pixels[order[over[0]]]))
    ratio = VOLUME_FULL / VOLUME_FROM
    return np.clip((pixels / start - 1.0) / (ratio - 1.0), 0.0, 1.0).astype(np.float32)


def _within(dist: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Whether each light lies in each sphere, at ``dist`` from its centre, grown by a margin
    for rounding."""
    return dist <= radii * (1.0 + 1e-6) + 1e-9


class PairGeometry:
    """Per (light, object) pair, the distance from the light to the object's centre and the
    cube faces of the light its bounding sphere meets (``face_masks``), and per object its
    median distance from a set of lights (``light_distances``). Kept while the lights stay:
    a frame in which a few objects moved (at most one in ``MOVED_SHARE``) finds their columns
    alone, the values that finding every pair gives (each pair's arithmetic is its own)."""

    def __init__(self) -> None:
        self._lights: bytes | None = None
        self.centres = np.zeros((0, 3))
        self.radii = np.zeros(0)
        self.dist = np.zeros((0, 0))
        """(L, n) distances."""
        self.faces = np.zeros((0, 6, 0), dtype=bool)
        """(L, 6, n) faces met (``face_masks``, a light's faces in turn: the maps' tile order)."""
        self.within = np.zeros((0, 0), dtype=bool)
        """(L, n) whether the light lies in the sphere (grown by rounding's margin) ..."""
        self.any_within = np.zeros(0, dtype=bool)
        """... and per object, whether one does."""
        self._median: tuple[bytes, np.ndarray, np.ndarray] | None = None
        """(lights asked, medians, columns moved since)."""

    def update(self, lights: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> PairGeometry:
        """The pairs of ``lights`` ((L, 3) positions) and the spheres (``centres``, ``radii``)."""
        lights = np.ascontiguousarray(lights, dtype=np.float64).reshape(-1, 3)
        key = lights.tobytes()
        n = len(centres)
        if key == self._lights and len(self.centres) == n:
            moved = np.flatnonzero((centres != self.centres).any(axis=1) | (radii != self.radii))
            if not len(moved):
                return self
            if len(moved) * MOVED_SHARE <= n:
                self.centres[moved], self.radii[moved] = centres[moved], radii[moved]
                self.dist[:, moved] = lf_geometry.distances(lights, centres[moved])
                self.faces[:, :, moved] = face_masks(lights, centres[moved], radii[moved])
                self.within[:, moved] = _within(self.dist[:, moved], self.radii[moved])
                self.any_within[moved] = self.within[:, moved].any(axis=0)
                if self._median is not None:
                    self._median[2][moved] = True
                return self
        self._lights = key
        self.centres, self.radii = np.array(centres, dtype=np.float64), np.array(radii, dtype=np.float64)
        self.dist = lf_geometry.distances(lights, centres)
        self.faces = face_masks(lights, self.centres, self.radii)
        self.within = _within(self.dist, self.radii)
        self.any_within = self.within.any(axis=0)
        self._median = None
        return self

    def lights_within(self) -> tuple[np.ndarray, np.ndarray]:
        """(lights, objects) of the pairs whose light lies in the object's sphere (``within``),
        as ``np.nonzero`` of the mask gives them: looked for in the objects with one alone."""
        cols = np.flatnonzero(self.any_within)
        lk, at = np.nonzero(self.within[:, cols])
        return lk, cols[at]

    def light_distances(self, which: np.ndarray) -> np.ndarray:
        """``light_distances`` of the lights ``which`` flags: per object, its median distance
        from them."""
        which = np.asarray(which, dtype=bool)
        kept = self._median
        if kept is None or kept[0] != which.tobytes():
            out = column_medians(self.dist[which]) if which.any() else np.zeros(self.dist.shape[1])
            self._median = (which.tobytes(), out, np.zeros(len(out), dtype=bool))
            return out
        moved = np.flatnonzero(kept[2])
        if len(moved) and which.any():
            kept[1][moved] = column_medians(self.dist[:, moved][which])
            kept[2][:] = False
        return kept[1]


def _light_rows(out: FieldMapPlan, ks: np.ndarray, li: np.ndarray, lights: np.ndarray, farthest: np.ndarray,
                nearest: np.ndarray) -> None:  # fmt: skip
    """Mapped lights ``ks``' rows of ``out`` (scene lights ``li[ks]``): their tiles and their
    near and far from their objects' spheres' reach (``farthest`` -inf: none), all at once."""
    ks = np.asarray(ks, dtype=np.int64)
    rows = li[ks]
    reach, least = farthest[ks], nearest[ks]
    has = reach > -np.inf
    far = np.where(has, reach * 1.01 + 1e-6, 1.0)
    near = np.maximum(0.5 * np.where(has, least, far), 1e-4 * far)
    # on a ladder of quarter octaves, so an object moving a little keeps the other tiles
    near, far = 2.0 ** (np.floor(4 * np.log2(near)) / 4), 2.0 ** (np.ceil(4 * np.log2(far)) / 4)
    out.rows[rows, 0], out.rows[rows, 1], out.rows[rows, 2], out.rows[rows, 3] = 6 * ks, out.face, near, far
    out.light_rows[ks, :3] = lights[rows]
    out.light_rows[ks, 3] = rows
    out.light_rows[ks, 4:] = out.rows[rows]


def object_hashes(model: np.ndarray, objects: int, fields: np.ndarray | None = None) -> np.ndarray:
    """(k,) uint64: a 64-bit hash of each object's field row (``fields``, ``ObjectTable.field_of``;
    none: 0) and matrix (``model``, (k, 4, 4), as float32): what a map texel of it depends on,
    of a scene of these many ``objects``."""
    words = (
        np.ascontiguousarray(model, dtype=np.float32)
        .reshape(len(model), 16)
        .view(np.uint32)
        .astype(np.uint64)
    )
    obj = np.full(len(model), np.uint64(objects), dtype=np.uint64)
    if fields is not None:
        obj = _mix(obj, np.asarray(fields, dtype=np.int64).astype(np.uint64))
    for k in range(16):
        obj = _mix(obj, words[:, k])
    return obj


def instance_words(hashes: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """(k,) uint64: the words of instances of these ``objects`` (their ``object_hashes``)."""
    return _mix(hashes[objects], objects.astype(np.uint64))


def tile_sums(tiles: np.ndarray, words: np.ndarray, n_tiles: int) -> np.ndarray:
    """Per tile, the wrapping 64-bit sum of its instances' ``words``, the instances' ``tiles``
    non-decreasing (a plan's order is by tile): one ``reduceat`` over each tile's run, in
    uint64, where NumPy's sums wrap."""
    out = np.zeros(n_tiles, dtype=np.uint64)
    if len(tiles):
        starts = np.flatnonzero(np.concatenate(([True], tiles[1:] != tiles[:-1])))
        out[tiles[starts]] = np.add.reduceat(np.asarray(words, dtype=np.uint64), starts)
    return out


def plan(lights: np.ndarray, mapped: np.ndarray, include: np.ndarray, centres: np.ndarray, radii: np.ndarray,
         max_size: int, pairs: PairGeometry | None = None, model: np.ndarray | None = None,
         last: FieldMapPlan | None = None, fields: np.ndarray | None = None,
         rows: int | None = None) -> FieldMapPlan:  # fmt: skip
    """The maps of the ``mapped`` lights (``lights``: their positions) holding, per light, the
    objects ``include`` flags ((L, n)), each drawn into the faces its bounding sphere meets;
    faces as large as all fit ``MAP_TEXELS`` and the device's ``max_size`` (``face_size``;
    ``rows``: the cap on the atlas's rows), lights past the first ones that fit at ``MIN_FACE``
    left to the volumes.
    ``pairs``: the lights' and the spheres' ``PairGeometry``, when kept. ``model``: the
    objects' matrices, and ``fields`` their field rows, for the tiles' ``sums``. ``last``: the
    plan of the frame before, which is updated where the lights are the same and at most one
    object in ``MOVED_SHARE`` changed (moved, turned, took another field, or came into or out
    of a light's include): the same plan as planning it whole."""
    mapped = np.asarray(mapped, dtype=bool)
    if pairs is None:
        pairs = PairGeometry().update(lights, centres, radii)
    if last is not None and model is not None:
        out = _update(last, lights, mapped, include, centres, radii, max_size, pairs, model, fields, rows)
        if out is not None:
            return out
    out = FieldMapPlan(mapped=mapped.copy())
    face, cols, fits = face_size(int(mapped.sum()), max_size, rows)
    on = out.mapped
    if fits < 1:
        on[:] = False
    on[np.flatnonzero(on)[fits:]] = False
    out.face, out.cols, out.objects = face, cols, len(centres)
    out.rows[:, 0] = -1.0
    li = np.flatnonzero(on)
    if not len(li):
        out.sums = None if model is None else np.zeros(0, dtype=np.uint64)
        return out
    every = len(li) == len(lights)  # (no copies of the pairs' arrays)
    dist = pairs.dist if every else pairs.dist[li]
    inc = include if every else include[li]
    farthest, arg_far, nearest, arg_near = _extremes(inc, dist, radii)
    out.light_rows = np.zeros((len(li), 8), dtype=np.float32)
    _light_rows(out, np.arange(len(li)), li, lights, farthest, nearest)
    faces = pairs.faces if every else pairs.faces[li]
    n = len(centres)
    out.order = np.flatnonzero(faces & inc[:, None, :])  # tile (6 per light), then object
    tiles, objects = out.order // n, out.order % n
    out.height = -(-6 * len(li) // cols) * face
    if model is not None:
        hashes = object_hashes(model, n, fields)
        out.sums = tile_sums(tiles, instance_words(hashes, objects), 6 * len(li))
        out.made_of = PlanInputs(
            mapped.copy(), np.array(lights, dtype=np.float64), max_size, rows,
            np.array(centres, dtype=np.float64), np.array(radii, dtype=np.float64), np.array(inc, dtype=bool),
            np.array(model), None if fields is None else np.array(fields), hashes, farthest, arg_far,
            nearest, arg_near,
        )  # fmt: skip
    return out


def _extremes(inc: np.ndarray, dist: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per row (a light) of the (k, m) ``inc`` mask and the distances ``dist`` from it to the
    spheres of ``radii``: the farthest reach of its spheres (-inf: none) and the column that
    gives it, the nearest (inf: none) and its column."""
    far_of = np.where(inc, dist + radii, -np.inf)
    near_of = np.where(inc, dist - radii, np.inf)
    arg_far, arg_near = far_of.argmax(axis=1), near_of.argmin(axis=1)
    rows = np.arange(len(inc))
    return far_of[rows, arg_far], arg_far, near_of[rows, arg_near], arg_near


def _instances(li: np.ndarray, tiles: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """(object, light, face, tile) rows of these instances (``li``: the mapped lights)."""
    out = np.empty((len(tiles), 4), dtype=np.float32)
    out[:, 0] = objects
    out[:, 1] = np.take(li, tiles // 6)
    out[:, 2] = tiles % 6
    out[:, 3] = tiles
    return out


def _update(last: FieldMapPlan, lights: np.ndarray, mapped: np.ndarray, include: np.ndarray, centres: np.ndarray,
            radii: np.ndarray, max_size: int, pairs: PairGeometry, model: np.ndarray,
            fields: np.ndarray | None = None, rows: int | None = None) -> FieldMapPlan | None:  # fmt: skip
    """``last`` updated to this frame (``plan``), or None where it must be planned whole: the
    changed objects' instances taken out and put in again at their place in the order, their
    words out of and into the tiles' sums, and the lights' near and far found again where a
    changed object was or is their farthest or nearest."""
    was = last.made_of
    n = len(centres)
    if (
        was is None
        or n != last.objects
        or max_size != was.max_size
        or rows != was.rows
        or not np.array_equal(was.asked, mapped)
        or not np.array_equal(was.lights, lights)
        or (was.fields is None) != (fields is None)
    ):
        return None
    li = np.flatnonzero(last.mapped)
    if not len(li):
        return None
    inc = include if len(li) == len(lights) else include[li]
    changed = (centres != was.centres).any(axis=1) | (radii != was.radii) | (inc != was.include).any(axis=0)
    changed |= (model != was.model).reshape(n, -1).any(axis=1)
    if fields is not None:
        changed |= fields != was.fields
    moved = np.flatnonzero(changed)
    if len(moved) * MOVED_SHARE > n:
        return None
    out = FieldMapPlan(mapped=last.mapped, face=last.face, cols=last.cols, height=last.height, objects=n)
    out.rows, out.light_rows = last.rows.copy(), last.light_rows.copy()
    farthest, arg_far, nearest, arg_near = (
        a.copy() for a in (was.farthest, was.arg_far, was.nearest, was.arg_near)
    )
    hashes = was.hashes.copy()
    if len(moved):
        hashes[moved] = object_hashes(model[moved], n, None if fields is None else fields[moved])
        # the changed objects' instances out (found again from where they were: each pair's
        # faces are its own arithmetic), and in again where they now fall
        before = face_masks(lights[li], was.centres[moved], was.radii[moved]) & was.include[:, None, moved]
        tile, col = np.nonzero(before.reshape(6 * len(li), len(moved)))
        out_order = np.sort(tile * n + moved[col])
        at = np.searchsorted(last.order, out_order)
        if len(out_order) and (at.max() >= len(last.order) or not np.array_equal(last.order[at], out_order)):
            return None
        sums = last.sums.copy()
        np.subtract.at(sums, out_order // n, instance_words(was.hashes, out_order % n))
        faces = pairs.faces[:, :, moved][li]
        tile, col = np.nonzero((faces & inc[:, None, moved]).reshape(6 * len(li), len(moved)))
        objects = moved[col]
        new_order = tile * n + objects
        np.add.at(sums, tile, instance_words(hashes, objects))
        kept_order = np.delete(last.order, at)
        out.order = _merge(kept_order, np.searchsorted(kept_order, new_order), new_order)
        out.sums = sums
        # the lights whose extreme object changed: their whole rows again; the others: the
        # changed objects against their extremes
        again = np.flatnonzero(changed[arg_far] | changed[arg_near])
        if len(again):
            farthest[again], arg_far[again], nearest[again], arg_near[again] = _extremes(
                inc[again], pairs.dist[li[again]], radii
            )
        rest = np.ones(len(li), dtype=bool)
        rest[again] = False
        far_new, best_far, near_new, best_near = _extremes(
            inc[:, moved], pairs.dist[:, moved][li], radii[moved]
        )
        up = rest & (far_new > farthest)
        farthest[up], arg_far[up] = far_new[up], moved[best_far[up]]
        down = rest & (near_new < nearest)
        nearest[down], arg_near[down] = near_new[down], moved[best_near[down]]
        _light_rows(out, np.flatnonzero((farthest != was.farthest) | (nearest != was.nearest)), li, lights,
                    farthest, nearest)  # fmt: skip
    else:
        out.order, out.sums = last.order, last.sums
    out.made_of = PlanInputs(
        was.asked, was.lights, max_size, rows, np.array(centres, dtype=np.float64),
        np.array(radii, dtype=np.float64), np.array(inc, dtype=bool), np.array(model),
        None if fields is None else np.array(fields), hashes, farthest, arg_far, nearest, arg_near,
    )  # fmt: skip
    return out


def _merge(kept: np.ndarray, at: np.ndarray, new: np.ndarray) -> np.ndarray:
    """``kept`` with ``new`` put in before the positions ``at`` (non-decreasing; several at one
    position in their order)."""
    out = np.empty(len(kept) + len(new), dtype=kept.dtype)
    place = at + np.arange(len(new))
    rest = np.ones(len(out), dtype=bool)
    rest[place] = False
    out[place] = new
    out[rest] = kept
    return out


_MIX = np.uint64(0x9E3779B97F4A7C15)


def _mix(h: np.ndarray, words: np.ndarray) -> np.ndarray:
    """A 64-bit hash of ``words`` folded into ``h`` (both uint64 arrays, not scalars: NumPy
    wraps integer arrays' overflow without a check)."""
    h = (h ^ words) * _MIX
    return h ^ (h >> np.uint64(29))


def tile_keys(
    p: FieldMapPlan, model: np.ndarray | None = None, fields: np.ndarray | None = None
) -> np.ndarray:
    """Per tile of plan ``p``, a 64-bit key of what it holds: its light's row (position in the
    scene's light block is the light's own; its near, far and face size) and the objects drawn
    into it with their field rows and matrices (``fields``, ``model``; without, those ``p``
    was planned with: its ``sums``). Equal keys: the tile's texels are the same."""
    n_tiles = 6 * int(p.mapped.sum())
    if model is None and p.sums is not None:
        sums = p.sums
    else:
        objects = p.order % max(p.objects, 1)
        sums = tile_sums(p.tiles, instance_words(object_hashes(model, len(model), fields), objects), n_tiles)
    light_rows = np.ascontiguousarray(p.light_rows, dtype=np.float32).view(np.uint32).astype(np.uint64)
    per_light = np.zeros(len(light_rows), dtype=np.uint64)
    for k in range(light_rows.shape[1]):
        per_light = _mix(per_light, light_rows[:, k])
    return _mix(sums, np.repeat(per_light, 6)[:n_tiles])


@dataclass
class _FrameInputs:
    """What ``FieldShadowPass.frame`` was last given, and the key that stands for it."""

    placed: Placed
    may: np.ndarray
    """The frame's arrays (the same objects are passed again while nothing moves) ..."""
    mode: str
    lights: np.ndarray
    excluded: np.ndarray
    model: np.ndarray
    may_values: np.ndarray
    """... and copies of their values."""
    table: ObjectTable
    key: bytes

    def holds(
        self, placed: Placed, may: np.ndarray, mode: str, lights: np.ndarray, excluded: np.ndarray
    ) -> bool:
        """Whether these inputs have the values kept: the same arrays, or equal ones."""
        if (
            mode != self.mode
            or not np.array_equal(self.lights, lights)
            or not np.array_equal(self.excluded, excluded)
        ):
            return False
        if placed is self.placed and may is self.may:
            return True
        return (
            placed.table is self.table
            and np.array_equal(self.model, placed.model)
            and np.array_equal(self.may_values, may)
        )


class FieldShadowPass:
    """The atlas of the lights' maps of the fields, their block and their draw."""

    def __init__(self, ctx: moderngl.Context, max_objects: int) -> None:
        self.ctx = ctx
        self.max_objects = max_objects
        """``FieldMapBlock``'s object rows (the scene tables' capacity: MAX_OBJECTS)."""
        self._mapped: tuple | None = None
        """(key, mapped lights, each object's median distance from them, the pairs'
        geometry or None) of the last placements (``frame``)."""
        self.geometry = PairGeometry()
        """The (light, object) pairs' geometry of the last placements the maps were asked of."""
        self.shaders = ShaderCache(ctx)
        """Its own programs: the bench's fetch counter counts screen pixels, and the maps'
        texels are none."""
        self._plan: tuple[bytes, FieldMapPlan] | None = None
        self._inputs: _FrameInputs | None = None
        self._inputs_seen = 0
        """Counts the distinct inputs ``frame`` was given: their keys."""
        self._pairs: tuple | None = None
        """(digest, casts-nothing mask, per object its mapped pairs) of the last frame."""
        self.map: moderngl.Texture | None = None
        self._depth: moderngl.Renderbuffer | None = None
        self._fbo: moderngl.Framebuffer | None = None
        self._block = ctx.buffer(reserve=BLOCK_LIGHTS * 16 + -(-max_objects // 4) * 16)
        self._draws: moderngl.Texture | None = None
        self._boxes = BoxStream(ctx)
        """The boxes' vertex stream (as pass 2's box volumes)."""
        self._key: bytes | None = None
        self._placeholder: moderngl.Texture | None = None
        self.kept = False
        """Whether the last frame kept the maps of the one before."""
        self.redrawn = 0
        """Tiles the last frame cleared and drew again."""
        self._tiles: tuple | None = None
        """(layout, per-tile keys) of what the atlas holds (``tile_keys``)."""
        self._clears: moderngl.Texture | None = None
        self._clear_vao: ProgramVaos | None = None
        self.max_size = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 4096))
        self.rows = self.max_size
        """The rows the atlas may take (``map_rows``: the device's size, or the cap on the
        maps' memory the last frame asked for)."""

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        """The map program: the fields' and the tables' defines of ``defines``, not the
        lighting's."""
        keep = {k: v for k, v in defines.items() if k not in LIGHTING_DEFINES}
        keep["CONSERVATIVE_DEPTH"] = int("GL_ARB_conservative_depth" in self.ctx.extensions)
        return self.shaders.program(vertex="lf_field_map.vert", fragment="lf_field_map.frag", defines=keep)

    def frame(self, scene: Scene, placed, may: np.ndarray, mode: str, excluded: np.ndarray,
              size: tuple[int, int], quiet: np.ndarray, lights: np.ndarray,
              memory_mib: float | None = None) -> tuple[FieldMapPlan, bytes, np.ndarray]:  # fmt: skip
        """This frame's plan, the key of what its maps hold, and each object's volume share
        (``volume_shares``, scaled by ``view_weight`` for the camera at this image ``size``).
        The lights ``choose`` gives a map (``may``: pass 2's (light, object) occluders; ``placed``: the objects where the frame puts them) hold their occluders
        but those that cast nothing onto the others (``quiet``: ``SceneTables.casts_nothing``,
        which draw no volume either), those ``excluded`` ((L, n): cast from
        their meshes' maps alone) and those that cast from their volumes alone. Kept from the
        last frame when the lights and the objects are where they were. ``lights``: their
        positions (``SceneTables.light_positions``). ``memory_mib``: the cap on the maps' GPU
        memory (``map_rows``; None: as the lights need)."""
        memo = self._inputs
        if memo is not None and memo.holds(placed, may, mode, lights, excluded):
            memo.placed, memo.may = placed, may  # (the next frame's arrays may be these)
        else:
            self._inputs_seen += 1
            memo = self._inputs = _FrameInputs(
                placed, may, mode, np.array(lights), np.array(excluded, dtype=bool), np.array(placed.model),
                np.array(may, dtype=bool), placed.table, self._inputs_seen.to_bytes(8, "little"),
            )  # fmt: skip
        first = memo.key
        if self._mapped is None or self._mapped[0] != first:
            inside = np.zeros(len(lights), dtype=bool)
            geometry = None
            if mode != "off" and len(lights) and len(placed.inverse):
                geometry = self.geometry.update(lights, placed.centres_w, placed.radii_w)
                # a light in an object's box lies in the sphere around the box (its radius is
                # the box's half diagonal): only those pairs are tested in the object's space
                lk, oj = geometry.lights_within()
                if len(lk):
                    p_obj = lf_geometry.in_object_spaces(lights[lk], placed.inverse[oj], paired=True)
                    box = np.abs(p_obj - placed.table.centres[oj]) <= placed.table.halves[oj]
                    inside[lk[box.all(axis=1)]] = True
            mapped = choose(mode, may, inside)
            if geometry is None:
                far = light_distances(lights[mapped], placed.centres_w)
            else:
                far = geometry.light_distances(mapped)
            self._mapped = (first, mapped, far, geometry)
        mapped, far, geometry = self._mapped[1:]
        self.rows = map_rows(memory_mib, self.max_size)
        if self.map is not None and self.map.height > self.rows:
            self._drop_target()  # (a cap below what it holds: given back at once)
        face, _, _ = face_size(int(mapped.sum()), self.max_size, self.rows)
        volume = np.zeros(len(placed.centres_w), dtype=np.float32)
        if mode == "auto":  # ("on": the maps alone)
            if self._pairs is None or self._pairs[0] != first or self._pairs[1] is not quiet:
                self._pairs = (first, quiet, (may & ~excluded & ~quiet)[mapped].sum(axis=0))
            pairs = self._pairs[2]  # (``quiet`` is the same array while its inputs stay)
            cam = scene.camera
            pixel = 2.0 * math.tan(math.radians(cam.fov_y_deg) / 2.0) / size[1]
            eye = np.asarray(cam.position, dtype=np.float64)
            pixels = map_pixels(far, placed.centres_w, placed.radii_w, face, eye, pixel)
            # the objects at most VOLUME_FROM have no share whatever they see: the view's
            # weight (and with it, whether their pairs count) is found for the others alone
            near = np.flatnonzero(pixels > VOLUME_FROM)
            seen = np.zeros(len(pixels))
            seen[near] = view_weight(cam, size[0] / size[1], placed.centres_w[near], placed.radii_w[near])
            volume = volume_shares(far, placed.centres_w, placed.radii_w, face, eye, pixel, pairs * (seen > 0),
                                   VOLUME_PAIRS, pixels)  # fmt: skip
            volume = (volume * seen).astype(np.float32)
        second = hashlib.sha256(first + self.rows.to_bytes(8, "little") + (volume < 1.0).tobytes()).digest()
        if self._plan is not None and self._plan[0] == second:
            return self._plan[1], second, volume
        include = may & ~excluded & (volume < 1.0)[None, :]
        include &= ~quiet
        last = self._plan[1] if self._plan is not None else None
        p = plan(lights, mapped, include, placed.centres_w, placed.radii_w, self.max_size, geometry,
                 placed.model, last, placed.table.field_of, self.rows)  # fmt: skip
        self._plan = (second, p)  # (what the plan is made from is its key)
        return p, second, volume

    def _target(self, height: int) -> moderngl.Framebuffer:
        """The atlas's framebuffer, ``height`` rows of texels (the plan's) or ``MAP_TEXELS``'
        rows where those are more (within ``rows``); made again, its tiles to be drawn whole,
        when that changes (lights past 16 that keep ``KEEP_FACE``: ``atlas_height``; a cap on
        the maps' memory). An atlas the device has no memory for is refused, naming the cap
        that would fit it (``check_made``)."""
        width = min(ATLAS_WIDTH, self.max_size)
        height = max(min(MAP_TEXELS // width, self.rows), height)
        if self._fbo is not None and self.map.height != height:
            self._drop_target()
        if self._fbo is None:
            size = (width, height)
            atlas, depth = self.ctx.texture(size, 2, dtype="f2"), self.ctx.depth_renderbuffer(size)
            check_made(
                self.ctx,
                f"the shadow maps of the fields' {width}x{height} atlas",
                (atlas, depth),
                "; cap their memory (LightFieldOptions.field_map_mib, lightslab render "
                "--field-map-mib) and their faces shrink to fit",
            )
            atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self.map, self._depth = atlas, depth
            self._fbo = self.ctx.framebuffer([atlas], depth)
        return self._fbo

    def _drop_target(self) -> None:
        """Release the atlas (its tiles to be drawn whole in the next one)."""
        for x in (self._fbo, self.map, self._depth):
            x.release()
        self._fbo = self.map = self._depth = None
        self._tiles = None

    def draw(self, p: FieldMapPlan, key: bytes, volume: np.ndarray, prog: moderngl.Program, topology: np.ndarray,
             rows: int, n_fields: int, units: PassUnits, textures: dict, counter: DrawCounter) -> None:  # fmt: skip
        """The maps of plan ``p`` into the atlas, its block bound for the lighting pass
        (``bind``); kept from the last frame when ``key`` (what they depend on) is the same.
        Otherwise only the tiles whose content changed (``tile_keys``: their lights, and the
        objects in them with the matrices it was planned with) are cleared and drawn again: an object
        moving through a still crowd redraws the faces it leaves and enters, not the maps.
        ``topology``: the boxes' triangles (indices into a box's ``rows`` distinct rows in the
        bound meshes, after the ``n_fields`` k-DOPs); ``textures``: the fields and the bound
        meshes by unit; ``volume``: each object's volume share, for the block."""
        shares = np.zeros(-(-self.max_objects // 4) * 4, dtype=np.float32)
        shares[: len(volume)] = volume
        self._block.write(p.rows.tobytes() + shares.tobytes())
        self._block.bind_to_uniform_block(BLOCK_BINDING)
        self.kept = key == self._key and self._fbo is not None
        self.redrawn = 0
        if self.kept or not p.mapped.any():
            return
        fbo = self._target(p.height)
        keys = tile_keys(p)
        layout = (p.face, p.cols, len(keys))
        whole = self._tiles is None or self._tiles[0] != layout
        dirty = np.ones(len(keys), dtype=bool) if whole else keys != self._tiles[1]
        whole = whole or dirty.sum() * 2 > len(keys)
        instances = p.instance_rows(p.order if whole else p.order[p.runs(np.flatnonzero(dirty))])
        self.redrawn = int(dirty.sum())
        fbo.use()
        self.ctx.viewport = (0, 0, self.map.width, self.map.height)
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        self.ctx.enable_direct(GL_DEPTH_CLAMP)
        if whole:
            fbo.clear(CLEAR_DISTANCE, -1.0, 0.0, 0.0, depth=1.0, viewport=(0, 0, self.map.width, p.height))
        elif dirty.any():
            self._clear_tiles(np.flatnonzero(dirty), p, units)
        counter.add()
        if len(instances):
            self._draws = row_texture(self.ctx, self._draws, instances, DRAW_WIDTH)
            vao = self._boxes.vao(prog, topology, rows, len(instances))
            prog["FieldMapBlock"].binding = BLOCK_BINDING
            set_uniform(prog, "u_draws", Unit.FIELD_SHADOW_DRAWS)
            set_uniform(prog, "u_box_rows", rows)
            set_uniform(prog, "u_volume_verts", rows)
            set_uniform(prog, "u_volumes", Unit.VOLUMES)
            set_uniform(prog, "u_mesh_offset", n_fields)
            set_uniform(prog, "u_atlas_size", (float(self.map.width), float(self.map.height)))
            set_uniform(prog, "u_field_map_cols", p.cols)
            self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
            self.ctx.front_face = "ccw"
            self.ctx.cull_face = "back"
            self.ctx.depth_func = "<"
            for i in range(4):
                self.ctx.enable_direct(GL_CLIP_DISTANCE0 + i)  # each instance inside its tile
            units.use((prog,), {**textures, Unit.FIELD_SHADOW_DRAWS: self._draws})
            vao.render(moderngl.TRIANGLES, vertices=len(instances) * len(topology))
            counter.add()
            for i in range(4):
                self.ctx.disable_direct(GL_CLIP_DISTANCE0 + i)
        self.ctx.disable_direct(GL_DEPTH_CLAMP)
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.depth_func = "<="
        self._key = key
        self._tiles = (layout, keys)

    def _clear_tiles(self, tiles: np.ndarray, p: FieldMapPlan, units: PassUnits) -> None:
        """Clear these tiles (distance and depth) with one draw of a quad each."""
        prog = self.shaders.program(vertex="field_map_clear.vert", fragment="field_map_clear.frag")
        texels = np.zeros((len(tiles), 4), dtype=np.float32)
        texels[:, 0] = tiles
        self._clears = row_texture(self.ctx, self._clears, texels, DRAW_WIDTH)
        set_uniform(prog, "u_tiles", Unit.FIELD_SHADOW_DRAWS)
        set_uniform(prog, "u_cols", p.cols)
        set_uniform(prog, "u_face", float(p.face))
        set_uniform(prog, "u_atlas_size", (float(self.map.width), float(self.map.height)))
        set_uniform(prog, "u_clear_distance", CLEAR_DISTANCE)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.depth_func = "1"  # always: the quads write the cleared depth
        units.use((prog,), {Unit.FIELD_SHADOW_DRAWS: self._clears})
        if self._clear_vao is None:
            self._clear_vao = ProgramVaos(self.ctx)
        self._clear_vao.get(prog).render(moderngl.TRIANGLES, vertices=6 * len(tiles))

    def bind(self, progs, cols: int) -> dict[int, moderngl.Texture]:
        """Point the lighting programs' tests at the maps' block and unit; returns the atlas by
        unit (a 1x1 placeholder before the first map, so the sampler has a texture)."""
        for prog in progs:
            if "FieldMapBlock" in prog:
                prog["FieldMapBlock"].binding = BLOCK_BINDING
            set_uniform(prog, "u_field_map", Unit.FIELD_SHADOW)
            set_uniform(prog, "u_field_map_cols", cols)
        if self.map is None and self._placeholder is None:
            self._placeholder = self.ctx.texture((1, 1), 2, dtype="f2")
        return {Unit.FIELD_SHADOW: self.map if self.map is not None else self._placeholder}

    def drop(self, glos: set[int]) -> None:
        self._boxes.drop(glos)
        if self._clear_vao is not None:
            self._clear_vao.drop(glos)

    def release(self) -> None:
        for x in (self._fbo, self.map, self._depth, self._draws, self._block, self._placeholder, self._clears,
                  self._clear_vao):  # fmt: skip
            if x is not None:
                x.release()
        self._boxes.release()
        self._fbo = self.map = self._depth = self._draws = self._block = self._placeholder = None
        self._clears = self._clear_vao = None
        self._key = self._tiles = None
        self._plan = self._mapped = self._inputs = self._pairs = None
        self.geometry = PairGeometry()
        self.shaders.release()
