"""Shadows cast by the objects drawn as their meshes (close-ups, ``lf_meshes``).

Where an object's field texels span several pixels, its field's depth is too coarse for the
shadows it casts as well: a wire's shadow breaks into dots, a gear's teeth smear their own
shadows. So the lights get shadow maps of those objects' meshes (per texel: the nearest
caster's distance to the light and its mesh share), tiles of one atlas drawn before pass 2.
Inside such a caster's shadow volumes, pass 2 (``lf_occlude.frag``) tests the surface point P
against the light's map instead of looking the caster's field up, and pass 3
(``lf_shade.frag``) tests the caster's own pixels for its self shadow (``mesh_shadow.glsl``).

A caster's shadow at a pixel comes from its mesh where the 4x4 dither of ``lf_dither.glsl``
draws its mesh and from its field elsewhere, so an object dissolving into its mesh moves its
shadows over with it, no pixel shadowed twice or not at all. Only objects small enough as
seen from every light cast from their meshes (``mesh_casters``): a floor around the lights
keeps its field's shadows.

Each light's tile is fitted to its casters: one perspective frustum around their bounding
spheres when they fit a cone of ``FIT_HALF_ANGLE_DEG``, else the six faces of a cube. The
lights get tiles in the order they light the casters most, while the triangles drawn into
the tiles (each caster into the tiles it meets) stay within a budget, and at most
``MAX_MAPPED_LIGHTS``; the others keep the fields' shadows. Tiles shrink by halves until all
fit the atlas.

GL calls per frame: one instanced draw per distinct mesh part of the casters (instances:
each caster of that geometry in each tile it meets, placed by the scene's model block and
clipped to its tile by clip distances) and a clear, none when the maps of the last frame
still hold. The cost grows with the close objects' triangles times the tiles they meet.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import moderngl
import numpy as np

from lightslab.core.geometry import frustum_planes, look_at, perspective, spheres_in
from lightslab.core.scene import Scene
from lightslab.gl.resources import check_made
from lightslab.gl.shaders import ShaderCache
from lightslab.render.lf_common import (
    DRAW_WIDTH,
    DrawCounter,
    PassUnits,
    Unit,
    row_texture,
    runs,
    set_uniform,
)
from lightslab.render.lf_meshes import MeshPass
from lightslab.render.lf_tables import MOVED_SHARE
from lightslab.render.raster import CUBE_FACES

ATLAS = (4096, 2048)
"""The maps' texture (texels): two 16-bit channels and a 24-bit depth, 64 MiB."""
FIT = 2048
"""Texels per side of a fitted frustum's tile, before the atlas is shared out."""
FACE = 1024
"""Texels per side of each cube face's tile, likewise."""
MIN_TILE = 512
"""The smallest tile a light's casters get from their size on screen: a small object's
shadow edges on the floor stay within a pixel of the exact ones (the single triangle of
tests/core/test_degenerate_meshes.py), for a megabyte."""
SHARED_MIN_TILE = 128
"""The smallest tile when many lights share the atlas (16 cubes fit at 256)."""
SCREEN_DENSITY = 4.0
"""Map texels across a caster per pixel across it on screen (shadows fall stretched on
receivers at a slant: a margin over 1)."""
FIT_HALF_ANGLE_DEG = 60.0
"""Casters within this half angle of one axis from the light get a fitted frustum."""
SPLIT_DENSITY = 4.0
"""A light's casters that need within this factor of the most map texels per radian that any
of them needs may get a tile of their own (``near_split``)..."""
SPLIT_MOST = 8
"""... at most this many of them (the most that fit, ``SPLIT_GAIN``)..."""
SPLIT_GAIN = 2.0
"""... where they fit a frustum of at most half the angle of the light's whole one (a cube's
face: 45 degrees), in a tile at least twice as fine there."""
CASTER_HALF_ANGLE_DEG = 35.0
"""An object casts from its mesh only where its bounding sphere fits this half angle seen
from every light (a floor or a wall around the lights keeps its field's shadows: a plane's
field is exact), so the tiles stay sharp for the objects in front of the camera."""
FIELD_TEXELS = 2.0
"""Map texels a light's tiles must hold across each of its casters' field texels (their
median) once the atlas is shared, or the light keeps the fields' shadows: a map's lookup
gives up one to two of its texels (its normal offset and bias), so a map only as fine as the
field is the blurrier of the two."""
MAX_MAPPED_LIGHTS = 16
"""Lights with a tile at most (the lights past it cast through the fields)."""
TILE_ROWS = 6
"""vec4 rows per tile: view-projection columns, rect, (near, far, texel per unit distance,
light index)."""
MAX_TILES = 7 * MAX_MAPPED_LIGHTS
"""A cube's faces and a frustum of its finest casters (``near_split``) a light."""
BLOCK_LIGHTS = 64
"""Lights the block's per-light rows cover (the renderer's most: ``MAX_VISIBILITY`` x 4)."""
BLOCK_BYTES = MAX_TILES * TILE_ROWS * 16 + BLOCK_LIGHTS * 16
"""``MeshShadowBlock`` (mesh_shadow.glsl): 11.5 KiB, within GL's 16 KiB minimum block size."""
BLOCK_BINDING = 7
"""Its binding point, after the scene's blocks (``SceneTables.BLOCKS``)."""

GL_CLIP_DISTANCE0 = 0x3000


def mesh_casters(lights: np.ndarray, share: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Per object, whether it casts its shadows from its mesh: drawn as its mesh in part
    (``share``), and small enough as seen from every light (``CASTER_HALF_ANGLE_DEG``)."""
    lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    d = np.linalg.norm(np.asarray(centres, dtype=np.float64)[None, :, :] - lights[:, None, :], axis=2)
    fits = np.asarray(radii, dtype=np.float64)[None, :] <= d * math.sin(math.radians(CASTER_HALF_ANGLE_DEG))
    return (np.asarray(share) > 0.0) & fits.all(axis=0)


def _padded(half: float | np.ndarray) -> float | np.ndarray:
    """A fitted frustum's half angle around casters spanning ``half`` (radians): a margin, so
    that no caster's edge falls on the tile's border."""
    return half * 1.02 + 1e-4


class TileGroup(NamedTuple):
    """A light's tiles for some of its casters: one fitted frustum or a cube's six faces."""

    faces: list[np.ndarray]
    """World -> clip matrices (``light_frustums``)."""
    near: float
    far: float
    tan_half: float
    meets: list[np.ndarray]
    """Per face, the casters its frustum meets (masks over the plan's casters)."""
    size: int
    """Texels per side of its tiles."""


def light_frustums(light: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> tuple[list[np.ndarray], float, float, float]:  # fmt: skip
    """A light's map around the casters' bounding spheres: (world -> clip matrices: one fitted
    frustum, or six cube faces in ``CUBE_FACES`` order; near; far; the tangent of the
    half angle of each frustum)."""
    light = np.asarray(light, dtype=np.float64)
    rel = np.asarray(centres, dtype=np.float64) - light
    d = np.linalg.norm(rel, axis=1)
    radii = np.asarray(radii, dtype=np.float64)
    far = float(np.max(d + radii)) * 1.01 + 1e-6
    closest = float(np.min(d - radii))
    if closest > 0.0:
        axis = (rel / d[:, None]).sum(axis=0)
        if np.linalg.norm(axis) > 1e-9:
            axis /= np.linalg.norm(axis)
            cos_c = np.clip((rel @ axis) / d, -1.0, 1.0)
            half = float(np.max(np.arccos(cos_c) + np.arcsin(np.clip(radii / d, 0.0, 1.0))))
            if half <= math.radians(FIT_HALF_ANGLE_DEG):
                half = _padded(half)
                up = (0.0, 1.0, 0.0) if abs(axis[1]) < 0.9 else (1.0, 0.0, 0.0)
                view = look_at(light, light + axis, up)
                near = 0.5 * closest
                return (
                    [perspective(math.degrees(2.0 * half), 1.0, near, far) @ view],
                    near,
                    far,
                    math.tan(half),
                )
    near = 0.5 * closest if closest > 0.0 else max(1e-4 * far, 1e-6)
    proj = perspective(90.0, 1.0, near, far)
    faces = [proj @ look_at(light, light + np.asarray(f, dtype=np.float64), u) for f, u in CUBE_FACES]
    return faces, near, far, 1.0


def pack_squares(sizes: list[int], atlas: tuple[int, int] = ATLAS) -> list[tuple[int, int]] | None:
    """Corners of squares of power-of-two ``sizes`` (each at most the atlas' height) packed
    into the atlas by halving free squares, in the given order (largest first packs whenever
    the areas fit); None when they do not fit."""
    side = atlas[1]
    free = [(x, 0, side) for x in range(0, atlas[0], side)]
    out = []
    for s in sizes:
        fits = [f for f in free if f[2] >= s]
        if not fits:
            return None
        best = min(fits, key=lambda f: (f[2], f[1], f[0]))
        free.remove(best)
        x, y, n = best
        while n > s:
            n //= 2
            free += [(x + n, y, n), (x, y + n, n), (x + n, y + n, n)]
        out.append((x, y))
    return out


@dataclass
class MeshShadowPlan:
    """A frame's tiles: which lights have one, and what the draws read."""

    mapped: np.ndarray
    """Per light, whether it has a tile (its mesh casters skip the field lookups)."""
    tiles: np.ndarray = field(default_factory=lambda: np.zeros((0, TILE_ROWS, 4), dtype=np.float32))
    light_tiles: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), dtype=np.float32))
    """Per light: (first tile, number of tiles: 0, 1 or 6) of its tile group, then those of
    its finest casters' own frustum where they have one (``near_split``; else 0, 0): each
    caster is in one group."""
    instances: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    """(caster, tile) of every caster drawn into a tile it meets."""
    triangles: int = 0
    """Triangles the maps draw."""

    def block(self) -> bytes:
        """``MeshShadowBlock``'s bytes (std140: the tiles' matrices, rects and ranges, then
        each light's first tile and number of tiles)."""
        n = len(self.tiles)
        vp = np.zeros((MAX_TILES, 4, 4), dtype=np.float32)
        rect = np.zeros((MAX_TILES, 4), dtype=np.float32)
        rng = np.zeros((MAX_TILES, 4), dtype=np.float32)
        vp[:n], rect[:n], rng[:n] = self.tiles[:, 0:4], self.tiles[:, 4], self.tiles[:, 5]
        lights = np.zeros((BLOCK_LIGHTS, 4), dtype=np.int32)
        lights[: len(self.light_tiles)] = self.light_tiles
        return vp.tobytes() + rect.tobytes() + rng.tobytes() + lights.tobytes()

    def bits(self) -> tuple[int, int]:
        """``mapped`` as the shaders' ``u_mesh_lights`` (lights 0-31, 32-63)."""
        v = sum(1 << int(i) for i in np.flatnonzero(self.mapped))
        return v & 0xFFFFFFFF, (v >> 32) & 0xFFFFFFFF


def tile_size(screen_radius: np.ndarray, radii: np.ndarray, distance: np.ndarray, tan_half: float,
              base: int) -> int:  # fmt: skip
    """Texels per side of a tile whose frustum (half angle atan ``tan_half``) gives each of its
    casters at least ``SCREEN_DENSITY`` times the texels across it that the screen gives it
    (``screen_radius`` in pixels; the casters' ``radii`` at ``distance`` from the light), as a
    power of two within [MIN_TILE, base]."""
    angle = np.arcsin(np.clip(radii / np.maximum(distance, 1e-12), 0.0, 1.0))  # each one's half angle
    need = float(np.max(SCREEN_DENSITY * screen_radius * math.atan(tan_half) / np.maximum(angle, 1e-9)))
    return int(min(base, max(MIN_TILE, 2 ** math.ceil(math.log2(max(need, 1.0))))))


def shadows_seen(
    view_proj: np.ndarray,
    lights: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    box: np.ndarray | None = None,
) -> np.ndarray:
    """(lights, spheres): whether the shadow the sphere casts from each light may fall in the
    frustum of ``view_proj`` (conservative). A sphere's shadow lies on the rays from the light
    through it (each one's direction within the sphere's half angle of its centre's), beyond
    its first point, and, with ``box`` ((2, 3): the box every receiver lies in), within the
    box. It misses the frustum where, for one of its planes, the sphere lies outside and
    every such ray leaves the plane further; or where the part of that cone the rays can
    cross before they leave the box (up to an axial distance bounded by the box's faces the
    whole cone moves toward) lies outside."""
    planes = frustum_planes(view_proj)
    centres = np.asarray(centres, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    light = np.asarray(lights, dtype=np.float64).reshape(-1, 1, 3)
    rel = centres[None, :, :] - light
    d = np.linalg.norm(rel, axis=2)
    sin_t = np.clip(radii[None, :] / np.maximum(d, 1e-30), 0.0, 1.0)
    cos_t = np.sqrt(1.0 - sin_t**2)
    axis = rel / np.maximum(d, 1e-30)[..., None]
    na = axis @ planes[:, :3].T  # (lights, spheres, planes): cos of the axis' angle to each normal
    reach = na * cos_t[..., None] + np.sqrt(np.maximum(1.0 - na**2, 0.0)) * sin_t[..., None]
    outside = (centres @ planes[:, :3].T + planes[:, 3]) < -radii[:, None]
    missed = (outside[None] & (reach <= 0.0)).any(axis=2)
    if box is not None:
        lo, hi = np.asarray(box, dtype=np.float64)
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        # the farthest a ray can be from the light within the box: past its farthest corner,
        # or past where the whole cone has crossed a face it moves toward
        far = np.linalg.norm(corners[None, :, :] - light[:, 0:1, :], axis=2).max(axis=1)
        reach_end = np.repeat(far[:, None], d.shape[1], axis=1)
        off = np.sqrt(np.maximum(1.0 - axis**2, 0.0)) * sin_t[..., None]
        for sign, face in ((1.0, hi), (-1.0, lo)):
            least = sign * axis * cos_t[..., None] - off  # the least speed of the cone toward each face
            room = sign * (face[None, None, :] - light)  # (lights, 1, 3): the light's distance to that face
            with np.errstate(divide="ignore", invalid="ignore"):
                end = np.where(least > 0.0, np.maximum(room, 0.0) / np.where(least > 0.0, least, 1.0), np.inf)
            reach_end = np.minimum(reach_end, end.min(axis=2))
        tan_t = sin_t / np.maximum(cos_t, 1e-30)
        t0 = np.maximum(d - radii[None, :], 0.0) * cos_t  # the axial distances the shadow spans
        t1 = reach_end
        ends = []
        for t in (t0, t1):  # a ball at each end, of the cone's radius there, holds the cone between
            at = light + axis * t[..., None]
            ends.append(at @ planes[:, :3].T + planes[:, 3] + (t * tan_t)[..., None])
        missed |= (np.maximum(ends[0], ends[1]) < 0.0).any(axis=2) | (t1 < t0)
    return ~missed | (d <= radii[None, :])


def plan(scene: Scene, cast: np.ndarray, centres: np.ndarray, radii: np.ndarray, triangles: np.ndarray,
         screen_radius: np.ndarray, budget: int = 2_000_000, view_proj: np.ndarray | None = None,
         texels: np.ndarray | None = None, box: np.ndarray | None = None,
         may_cast: np.ndarray | None = None) -> MeshShadowPlan:  # fmt: skip
    """The tiles of a frame: lights in the order they light the casters (``cast``) most, a
    fitted frustum or a cube each, while the casters' ``triangles`` drawn into the tiles they
    meet stay within ``budget`` (at most ``MAX_MAPPED_LIGHTS`` lights); each tile as fine as
    its casters are on screen (``screen_radius``: each object's bounding sphere's radius in
    pixels, ``tile_size``), all shrunk by halves until they share the atlas (the least bright
    lights left out when even ``SHARED_MIN_TILE`` does not fit). Lights past the budget keep
    the fields' shadows.

    With ``view_proj`` (the camera's world -> clip matrix) a light's map holds only the
    casters whose shadows may fall in view (``shadows_seen``, within the receivers' ``box``
    where it is given): a close-up's maps are fitted
    to what it shows, and a light whose casters' shadows all fall out of view has no tile
    yet counts as mapped (nothing it shows is shadowed by them). ``may_cast`` ((lights,
    objects), ``lf_geometry.occluder_mask``: within range and the spots' cones) leaves out
    the casters a light does not reach, so a spot's map is fitted to its cone.

    With ``texels`` (per object, its fields' texel in world units) a light keeps its tiles
    only where, once the atlas is shared, its tiles hold ``FIELD_TEXELS`` map texels across
    each of its casters' field texels (their median): coarser, the fields' shadows are the
    sharper, and the light keeps them (its tiles go to the others, the least bright such
    light first)."""
    n_l = len(scene.lights)
    casters = np.flatnonzero(cast)
    out = MeshShadowPlan(mapped=np.zeros(n_l, dtype=bool), light_tiles=np.zeros((n_l, 4), dtype=np.float32))
    if not len(casters) or not n_l:
        return out
    c, r = centres[casters], radii[casters]
    tri = np.asarray(triangles, dtype=np.int64)[casters]
    pos = np.array([lt.position for lt in scene.lights], dtype=np.float64)
    seen = np.ones((n_l, len(casters)), dtype=bool)
    if may_cast is not None:
        seen &= np.asarray(may_cast, dtype=bool)[:, casters]
    if view_proj is not None:
        seen &= shadows_seen(view_proj, pos, c, r, box)
    if int((tri * seen).sum(axis=1).min()) > budget:
        return out  # (every caster seen meets one of its light's tiles at least: no light fits)
    on_screen = np.asarray(screen_radius, dtype=np.float64)[casters]
    power = np.array([lt.intensity * max(lt.color) for lt in scene.lights], dtype=np.float64)
    d2 = np.maximum(((pos[:, None, :] - c[None, :, :]) ** 2).sum(axis=2), 1e-12)
    unseen = np.flatnonzero(~seen.any(axis=1))
    field_texel = None if texels is None else np.asarray(texels, dtype=np.float64)[casters]
    chosen, frusta, spent, fine_from = [], [], 0, {}
    for li in np.argsort(-(seen * power[:, None] / d2).sum(axis=1), kind="stable"):
        if not seen[li].any():
            continue
        m_seen = seen[li]
        faces, near, far, tan_half = light_frustums(pos[li], c[m_seen], r[m_seen])
        meets = [spheres_in(vp, c, r) & m_seen for vp in faces]
        cost = int(sum(tri[m].sum() for m in meets))
        if spent + cost > budget or len(chosen) == MAX_MAPPED_LIGHTS:
            break
        spent += cost
        chosen.append(int(li))
        dist = np.linalg.norm(c[m_seen] - pos[li], axis=1)
        base = FIT if len(faces) == 1 else FACE
        size = tile_size(on_screen[m_seen], r[m_seen], dist, tan_half, base)
        frusta.append(TileGroup(faces, near, far, tan_half, meets, size))
        if field_texel is not None:  # the tile size whose texel at the casters is their fields'
            fine_from[int(li)] = float(
                np.median(2.0 * tan_half * dist / np.maximum(field_texel[m_seen], 1e-12))
            )
    # share the atlas: every tile halved until all fit, down to SHARED_MIN_TILE; past that the
    # least bright lights give their tiles up
    while chosen:
        order = np.argsort(chosen, kind="stable")  # tiles in light order
        lights_in, frusta_in = [chosen[i] for i in order], [frusta[i] for i in order]
        scale = 1
        while True:
            sizes = []
            for g in frusta_in:
                sizes += [max(SHARED_MIN_TILE, g.size // scale)] * len(g.faces)
            rank = np.argsort(-np.array(sizes), kind="stable")
            corners = pack_squares([sizes[i] for i in rank])
            if corners is not None or max(sizes) <= SHARED_MIN_TILE:
                break
            scale *= 2
        drop = len(chosen) - 1
        if corners is not None:
            first = np.r_[0, np.cumsum([len(g.faces) for g in frusta_in])]
            coarse = [
                li
                for li, t in zip(lights_in, first, strict=False)
                if sizes[t] < FIELD_TEXELS * fine_from.get(li, 0.0)
            ]
            if not coarse:
                break
            drop = max(chosen.index(li) for li in coarse)  # the least bright of them
        spent -= int(sum(tri[m].sum() for m in frusta[drop].meets))
        chosen, frusta = chosen[:drop] + chosen[drop + 1 :], frusta[:drop] + frusta[drop + 1 :]
    out.mapped[unseen] = True  # (no tile: light_tiles' count stays 0)
    if not chosen:
        return out
    brightest = list(chosen)
    chosen, frusta = lights_in, frusta_in
    groups, t = {}, 0  # per light its tile groups, at their shared sizes
    for li, g in zip(chosen, frusta, strict=True):
        groups[li] = [g._replace(size=sizes[t])]
        t += len(g.faces)
    split_any = False
    for li in brightest:  # the finest casters' own tiles, where the atlas has room left
        split = near_split(pos[li], c, r, on_screen, seen[li], groups[li][0], sizes)
        if split is not None:
            groups[li], sizes = split
            split_any = True
    if split_any:  # (else the tiles are those the sharing packed)
        sizes = [g.size for li in chosen for g in groups[li] for _ in g.faces]
        rank = np.argsort(-np.array(sizes), kind="stable")
        corners = pack_squares([sizes[i] for i in rank])
    place = [(0, 0)] * len(sizes)
    for k, i in enumerate(rank):
        place[i] = corners[k]
    tiles = np.zeros((len(sizes), TILE_ROWS, 4), dtype=np.float32)
    instances = []
    t = 0
    for li in chosen:
        row = []
        for faces, near, far, tan_half, meets, s in groups[li]:
            row += [t, len(faces)]
            for vp, m in zip(faces, meets, strict=True):
                tiles[t, 0:4] = np.asarray(vp, dtype=np.float64).T  # columns
                tiles[t, 4] = (*place[t], s, s)
                tiles[t, 5] = (near, far, 2.0 * tan_half / s, li)
                instances += [(int(j), t) for j in casters[m]]
                t += 1
        out.light_tiles[li] = (row + [0, 0])[:4]
    out.mapped[chosen] = True
    out.tiles = tiles
    out.instances = np.array(instances, dtype=np.int64).reshape(-1, 2)
    out.triangles = int(sum(tri[m].sum() for li in chosen for g in groups[li] for m in g.meets))
    return out


def near_split(light: np.ndarray, centres: np.ndarray, radii: np.ndarray, screen_radius: np.ndarray,
               members: np.ndarray, whole: TileGroup, sizes: list[int]) -> tuple[list[TileGroup], list[int]] | None:  # fmt: skip
    """A light's tile group ``whole`` over its casters ``members`` split in two where that is
    finer for its finest casters and coarser for none: (the two groups, the atlas' tile
    sizes with the new tile's), else None. The casters are ranked by the map texels per
    radian they need (``SCREEN_DENSITY`` texels per pixel they span on screen); of the first
    of them, within ``SPLIT_DENSITY`` of the first's need and at most ``SPLIT_MOST``, the
    most that fit a frustum of at most 1 / ``SPLIT_GAIN`` of the whole one's angle get a
    tile of their own, at least ``SPLIT_GAIN`` times as fine as the whole one there, where
    it fits in what the atlas' ``sizes`` leave free; the others keep the whole one's
    texels, on a frustum fitted to them alone where that is one of as many faces and no
    wider. A close-up's near object gets a tile of its own, its texels many times finer,
    while the crowd around it keeps its share. The prefixes' half angles are found at once,
    by ``light_frustums``' fit."""
    faces, near, far, tan_half, _, size = whole
    held = np.flatnonzero(members)
    if len(held) < 2:
        return None
    light = np.asarray(light, dtype=np.float64)
    d = np.linalg.norm(centres[held] - light, axis=1)
    angle = np.arcsin(np.clip(radii[held] / np.maximum(d, 1e-12), 0.0, 1.0))
    density = screen_radius[held] / np.maximum(angle, 1e-9)
    rank = np.argsort(-density, kind="stable")
    first = min(int((density * SPLIT_DENSITY >= density.max()).sum()), SPLIT_MOST, len(held) - 1)
    free = ATLAS[0] * ATLAS[1] - sum(t * t for t in sizes)
    if first < 1 or free < SHARED_MIN_TILE**2:
        return None
    # the half angle of ``light_frustums``' fitted frustum around each first k of them, at once
    top = held[rank[:first]]
    u = (centres[top] - light) / d[rank[:first], None]
    axes = np.cumsum(u, axis=0)
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-300)
    spread = np.arccos(np.clip(axes @ u.T, -1.0, 1.0)) + angle[rank[:first]]
    half = np.max(np.where(np.tri(first, dtype=bool), spread, -np.inf), axis=1)
    clear = np.minimum.accumulate(d[rank[:first]] - radii[top]) > 0.0  # (no light inside a sphere)
    fits = clear & (half <= math.radians(FIT_HALF_ANGLE_DEG))
    fits &= SPLIT_GAIN * _padded(half) <= math.atan(tan_half)
    if not fits.any():
        return None
    k = int(np.flatnonzero(fits)[-1])  # (the most that fit)
    # the fewest texels a side as fine as asked there (its half angle is ``_padded(half[k])``)
    least = max(SPLIT_GAIN * size * _padded(half[k]) / math.atan(tan_half), SHARED_MIN_TILE)
    if (2 ** math.ceil(math.log2(least))) ** 2 > free:
        return None  # (no such tile fits in what is left)
    fine = np.zeros(len(members), dtype=bool)
    fine[top[: k + 1]] = True
    f_faces, f_near, f_far, f_tan = light_frustums(light, centres[fine], radii[fine])
    if len(f_faces) != 1:
        return None  # (the same fit, for that prefix alone: it differs at most by rounding)
    dist = np.linalg.norm(centres[fine] - light, axis=1)
    s = tile_size(screen_radius[fine], radii[fine], dist, f_tan, FIT)
    while s >= least:
        grown = [*sizes, s]
        if s * s <= free and pack_squares(sorted(grown, reverse=True)) is not None:
            rest = members & ~fine
            r_faces, r_near, r_far, r_tan = light_frustums(light, centres[rest], radii[rest])
            if len(r_faces) != len(faces) or r_tan > tan_half:  # (the whole one's holds them too)
                r_faces, r_near, r_far, r_tan = faces, near, far, tan_half
            r_meets = [spheres_in(vp, centres, radii) & rest for vp in r_faces]
            f_meets = [spheres_in(f_faces[0], centres, radii) & fine]
            return [TileGroup(r_faces, r_near, r_far, r_tan, r_meets, size),
                    TileGroup(f_faces, f_near, f_far, f_tan, f_meets, s)], grown  # fmt: skip
        s //= 2
    return None


class MeshShadowPass:
    """The atlas of the lights' maps of the mesh-drawn casters, and the block of their tiles."""

    def __init__(self, ctx: moderngl.Context, mesh_pass: MeshPass) -> None:
        self.ctx, self.mesh_pass = ctx, mesh_pass
        """The mesh pass, whose meshes the casters draw (``MeshPass.mesh_index``)."""
        self.shaders = ShaderCache(ctx)
        """Its own programs (as ``MeshPass``: they fetch no fields)."""
        self.map: moderngl.Texture | None = None
        self._depth: moderngl.Renderbuffer | None = None
        self._fbo: moderngl.Framebuffer | None = None
        self._block = ctx.buffer(reserve=BLOCK_BYTES)
        self._key: bytes | None = None
        """What the atlas holds (``draw``)."""
        self._drawn_triangles = 0
        self._placeholder: moderngl.Texture | None = None
        self.kept = False
        """Whether the last frame kept the maps of the one before."""
        self._draws: moderngl.Texture | None = None
        self._casters: tuple | None = None
        self._plan: tuple | None = None
        """(inputs, what they gave) of the last ``casters`` and ``planned``."""

    def casters(
        self, lights: np.ndarray, share: np.ndarray, centres: np.ndarray, radii: np.ndarray
    ) -> np.ndarray:
        """``mesh_casters`` of these, kept while the same ``lights``, ``centres`` and ``radii``
        arrays come with equal shares (a still scene: the scene tables keep their arrays),
        and found for the objects that changed alone where they are at most one in
        ``MOVED_SHARE`` (each object's test is its own)."""
        kept = self._casters
        share = np.asarray(share)
        out = None
        if kept is not None and kept[0] is lights and len(kept[1]) == len(centres):
            if kept[1] is centres and kept[2] is radii and np.array_equal(kept[3], share):
                return kept[4]
            changed = np.flatnonzero(
                (centres != kept[1]).any(axis=1) | (radii != kept[2]) | (share != kept[3])
            )
            if len(changed) * MOVED_SHARE <= len(centres):
                out = kept[4].copy()
                out[changed] = mesh_casters(lights, share[changed], centres[changed], radii[changed])
        if out is None:
            out = mesh_casters(lights, share, centres, radii)
        out.flags.writeable = False  # (handed out again while kept)
        self._casters = (lights, centres, radii, np.array(share), out)
        return out

    def planned(self, scene: Scene, lights: np.ndarray, cast: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                triangles: np.ndarray, screen_radius: np.ndarray, budget: int,
                view_proj: np.ndarray, texels: np.ndarray, box: np.ndarray | None = None,
                may_cast: np.ndarray | None = None) -> MeshShadowPlan:  # fmt: skip
        """``plan`` of these, its maps fitted to what the camera's ``view_proj`` shows, kept
        while the same ``lights`` (the light table's rows, the same array while the lights
        stay), ``centres``, ``radii``, ``texels`` and ``may_cast`` arrays come with equal casts,
        triangles, screen radii, budget and, where any object casts, view: a still scene seen
        from a still camera."""
        kept = self._plan
        view = np.asarray(view_proj, dtype=np.float64) if cast.any() else np.zeros((4, 4))
        same = (lights, centres, radii, texels, may_cast)  # (kept arrays: compared by identity)
        equal = (cast, triangles, screen_radius, view)
        if (
            kept is not None
            and all(a is b for a, b in zip(kept[0], same, strict=True))
            and kept[1] == budget
            and all(np.array_equal(a, b) for a, b in zip(kept[2], equal, strict=True))
        ):
            return kept[3]
        out = plan(scene, cast, centres, radii, triangles, screen_radius, budget, view_proj=view, texels=texels,
                   box=box, may_cast=may_cast)  # fmt: skip
        self._plan = (same, budget, tuple(np.array(a) for a in equal), out)
        return out

    def program(self, defines: dict[str, object]) -> moderngl.Program:
        """The map program (the scene blocks sized by ``defines``' MAX_ values)."""
        keep = {k: v for k, v in defines.items() if k.startswith("MAX_")}
        return self.shaders.program(
            vertex="mesh_shadow_map.vert", fragment="mesh_shadow_map.frag", defines=keep
        )

    def _target(self) -> moderngl.Framebuffer:
        if self._fbo is None:
            atlas, depth = self.ctx.texture(ATLAS, 2, dtype="nu2"), self.ctx.depth_renderbuffer(ATLAS)
            check_made(self.ctx, "the meshes' shadow maps", (atlas, depth), "; --no-mesh-shadows draws none")
            atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self.map, self._depth = atlas, depth
            self._fbo = self.ctx.framebuffer([atlas], depth)
        return self._fbo

    def draw(self, scene: Scene, p: MeshShadowPlan, share: np.ndarray, model: np.ndarray,
             map_prog: moderngl.Program, bind_blocks, units: PassUnits, counter: DrawCounter) -> int:  # fmt: skip
        """The maps of plan ``p`` (``share``, ``model``: the objects' mesh shares and object ->
        world matrices), and its block bound for the lookups of passes 2 and 3 (``bind``).
        The maps are kept from the last frame when these, the tiles and the instances are the
        same (a still scene seen from a moving camera: ``kept``). ``bind_blocks``: binds the
        scene's uniform blocks to a program. Returns the triangles the maps hold."""
        block = p.block()
        self._block.write(block)
        self._block.bind_to_uniform_block(BLOCK_BINDING)
        self.kept = False
        if not len(p.instances):  # (no light, or no caster whose shadow is in view)
            return 0
        bind_blocks(map_prog)
        map_prog["MeshShadowBlock"].binding = BLOCK_BINDING
        # one draw per distinct geometry (objects of one mesh in other colours share it: only
        # positions are drawn), its instances every (caster, tile) of that geometry
        caster = p.instances[:, 0].astype(np.int64)
        casters = np.unique(caster)
        # per instance its caster's mesh (the casters' meshes load: ``usable``), and the rank
        # of that mesh's geometry among the casters' (the draws in the order of their names)
        mesh = self.mesh_pass.mesh_index(scene, casters)[np.searchsorted(casters, caster)]
        rows = np.unique(mesh)
        names = sorted({self.mesh_pass.geometry[r] for r in rows})
        rank = np.zeros(len(self.mesh_pass.gpus), dtype=np.int64)
        rank[rows] = [names.index(self.mesh_pass.geometry[r]) for r in rows]
        geometry = rank[mesh]
        order = np.lexsort((np.arange(len(caster)), geometry))
        instances = np.column_stack([p.instances[order], np.zeros((len(order), 2))])
        starts, counts = runs(geometry[order])
        draws = [
            (names[geometry[order[s]]], self.mesh_pass.gpus[mesh[order[s]]], int(s), int(c))
            for s, c in zip(starts, counts, strict=True)
        ]
        key = hashlib.sha256(
            block + p.instances.tobytes() + model[casters].tobytes() + share[casters].tobytes()
            + repr([d[0] for d in draws]).encode()
        ).digest()  # fmt: skip
        self.kept = key == self._key and self._fbo is not None
        if not self.kept:
            self._draws = row_texture(self.ctx, self._draws, instances.astype(np.float32), DRAW_WIDTH)
            set_uniform(map_prog, "u_draws", Unit.MESH_SHADOW_DRAWS)
            set_uniform(map_prog, "u_atlas_size", tuple(float(x) for x in ATLAS))
            self._drawn_triangles = self._draw_maps(p, map_prog, draws, units, counter)
            self._key = key
        return self._drawn_triangles

    def bind(self, progs) -> dict[int, moderngl.Texture]:
        """Point the lookups of ``progs`` (the occlusion and lighting programs) at the maps'
        block (bound by ``draw``) and unit; returns the map by unit (a 1x1 placeholder before the first map, so
        that the programs' sampler has a texture of its type)."""
        for prog in progs:
            if "MeshShadowBlock" in prog:
                prog["MeshShadowBlock"].binding = BLOCK_BINDING
            set_uniform(prog, "u_mesh_map", Unit.MESH_SHADOW)
        if self.map is None and self._placeholder is None:
            self._placeholder = self.ctx.texture((1, 1), 2, dtype="nu2")
        return {Unit.MESH_SHADOW: self.map if self.map is not None else self._placeholder}

    def _draw_maps(self, p: MeshShadowPlan, map_prog: moderngl.Program, draws: list, units: PassUnits,
                   counter: DrawCounter) -> int:  # fmt: skip
        """Clear the tiles' part of the atlas and draw every (caster, tile) instance into it."""
        fbo = self._target()
        fbo.use()
        self.ctx.viewport = (0, 0, *ATLAS)
        used = (p.tiles[:, 4, 0] + p.tiles[:, 4, 2]).max(), (p.tiles[:, 4, 1] + p.tiles[:, 4, 3]).max()
        fbo.clear(
            1.0, 0.0, 0.0, 0.0, depth=1.0, viewport=(0, 0, int(used[0]), int(used[1]))
        )  # far, no caster
        counter.add(mesh=True)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)  # two-sided casters
        self.ctx.depth_func = "<"
        for i in range(4):
            self.ctx.enable_direct(GL_CLIP_DISTANCE0 + i)  # each instance inside its tile
        units.use((map_prog,), {Unit.MESH_SHADOW_DRAWS: self._draws})
        triangles = 0
        for _, gpu, first, count in draws:
            set_uniform(map_prog, "u_draw_base", first)
            for part in gpu.parts:
                part.vertex_array(self.ctx, map_prog).render(moderngl.TRIANGLES, instances=count)
                counter.add(mesh=True)
            triangles += gpu.triangle_count * count
        for i in range(4):
            self.ctx.disable_direct(GL_CLIP_DISTANCE0 + i)
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.ctx.depth_func = "<="
        return triangles

    def release(self) -> None:
        for x in (self._fbo, self.map, self._depth, self._draws, self._block, self._placeholder):
            if x is not None:
                x.release()
        self._fbo = self.map = self._depth = self._draws = self._block = self._placeholder = None
        self._key = self._casters = self._plan = None
        self.shaders.release()
