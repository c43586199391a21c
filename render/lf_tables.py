"""The scene as the light-field shaders read it: uniform blocks of ``lf_scene.glsl``, sized from
the device's GL_MAX_UNIFORM_BLOCK_SIZE (``Capacity``).

- per object instance: ``InverseBlock`` (world -> object), ``ModelBlock`` (object -> world),
  ``InstanceBlock`` (tint, field index);
- per distinct field (objects that share a mesh's fields share one row): ``FieldBlock`` (box,
  slab records, resolutions) and ``SlabBlock`` (each slab's place in the atlas);
- ``LightBlock``.

What never moves (fields, slab records) is built once per set of objects; each frame writes
the placements and the lights, one buffer write each.
"""

from __future__ import annotations

import operator
import weakref
from dataclasses import dataclass
from functools import cached_property
from itertools import chain

import moderngl
import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.core import slab as S
from lightslab.core.errors import LightslabError
from lightslab.core.geometry import trs_and_inverses
from lightslab.core.scene import Scene, SeenList, check_objects
from lightslab.gl.resources import check_made
from lightslab.render import lf_geometry
from lightslab.render.field_atlas import FieldAtlas
from lightslab.render.vq_atlas import VQAtlas

MAX_OBJECTS = 1024
"""Objects the renderer draws at most: the instance blocks' rows at 64 KiB of uniform block
(64 bytes a matrix); a device with smaller blocks allows fewer (``Capacity``)."""
MAX_LIGHTS = 64
"""Lights the renderer lights with at most; the device may allow fewer (``Capacity``)."""

LIGHT_DTYPE = np.dtype(
    [
        ("position_type", "<f4", (4,)),
        ("radiance_range", "<f4", (4,)),
        ("spot_dir_outer", "<f4", (4,)),
        ("spot_inner", "<f4", (4,)),
    ]
)
SLAB_RECORD_BYTES = 32
FIELD_ROW_BYTES = 64  # FieldBlock: centre, half extent, slab records 0..3, 4..5 and resolutions
MATRIX_BYTES = 64


@dataclass(frozen=True)
class Capacity:
    """How many rows each block holds on this device (``capacity``)."""

    objects: int
    fields: int
    slabs: int
    lights: int
    block_bytes: int
    """GL_MAX_UNIFORM_BLOCK_SIZE."""

    def defines(self) -> dict[str, int]:
        return {
            "MAX_OBJECTS": self.objects,
            "MAX_FIELDS": self.fields,
            "MAX_SLABS": self.slabs,
            "MAX_LIGHTS": self.lights,
        }


def capacity(ctx: moderngl.Context) -> Capacity:
    """Rows of each uniform block on this device (``capacity_for`` its
    GL_MAX_UNIFORM_BLOCK_SIZE)."""
    return capacity_for(int(ctx.info.get("GL_MAX_UNIFORM_BLOCK_SIZE", 16384)))


def capacity_for(size: int) -> Capacity:
    """Rows of each uniform block of ``size`` bytes at most, at most MAX_OBJECTS objects and
    MAX_LIGHTS lights."""
    return Capacity(
        objects=min(MAX_OBJECTS, size // MATRIX_BYTES),
        fields=min(MAX_OBJECTS, size // FIELD_ROW_BYTES),
        slabs=min(6 * MAX_OBJECTS, size // SLAB_RECORD_BYTES),
        lights=min(MAX_LIGHTS, size // LIGHT_DTYPE.itemsize),
        block_bytes=size,
    )


def field_key(f: ObjectFields, atlas: FieldAtlas | VQAtlas, name: str) -> tuple:
    """What makes two objects' fields one row of FieldBlock: the same slabs in the atlas, the
    same box, resolutions and bound (the tint is the instance's)."""
    places = []
    for k in range(6):
        p = atlas.place(name, k)
        places.append(
            None
            if p is None
            else (
                p.layer,
                p.x0,
                p.y0,
                # w: the slab's own st (lf_slab_st); vector-quantised fields have one st for
                # the object (FieldBlock) and hold their codebook base here
                p.geometry_base if isinstance(atlas, VQAtlas) else f.st_of(k),
                p.union_layer,
                p.union_x0,
                p.union_y0,
                getattr(p, "ambient_base", 0),
            )
        )
    hull = None if f.hull is None else np.asarray(f.hull, dtype=np.float64).tobytes()
    return (tuple(places), tuple(map(float, f.box_center)), tuple(map(float, f.box_half)), f.uv, f.st, hull)


@dataclass
class ObjectTable:
    """The objects' rows of the GPU tables that do not move (``SceneTables.object_table``)."""

    field_of: np.ndarray
    """(n,) each object's row in FieldBlock (its distinct field)."""
    field_names: list[str]
    """Per distinct field, the name that stands for it (``SceneTables.field_rep``)."""
    instances: np.ndarray
    """(capacity, 4) float32 InstanceBlock rows: tint, field index."""
    fields: bytes
    """FieldBlock."""
    slabs: bytes
    """SlabBlock."""
    centres: np.ndarray
    """(n, 3) padded box centres, object space."""
    halves: np.ndarray
    """(n, 3) padded box half extents."""
    radii: np.ndarray
    """(n,) radius of each box's bounding sphere, object space."""
    n_st: np.ndarray
    """(n,) focal-plane resolution, the coarsest of the object's slabs."""
    texels: np.ndarray
    """(n,) widest focal-plane texel of each object's field, object space (``field_texel``)."""
    names: tuple[str, ...] = ()
    """The objects' names (what the table is cached by)."""
    codes: np.ndarray | None = None
    """(n,) ``lf_geometry.primitive_codes`` of the objects, found by the first
    ``upload_objects`` of these names (objects of these names have these fields, baked from
    these primitives)."""


_NAME = operator.attrgetter("name")
_TRANSLATION = operator.attrgetter("translation")
_ROTATION = operator.attrgetter("rotation")
_SCALE = operator.attrgetter("scale")


def poses(scene_objects: list, rows: list[int] | None = None) -> np.ndarray:
    """(n, 8) float64: per object (of ``rows``; None: all) its translation, rotation (x, y,
    z, w) and scale, read a field at a time over the list in C (no Python loop per object).
    The first object whose placement is not 3, 4 and 1 finite numbers, whose rotation is 0
    or whose scale is not > 0 is refused by ``check_objects`` (its index in the scene, name,
    field and value)."""
    objects = scene_objects if rows is None else [scene_objects[j] for j in rows]
    n = len(objects)
    out = np.full((n, 8), np.nan)
    try:
        t, q = list(map(_TRANSLATION, objects)), list(map(_ROTATION, objects))
        if (np.fromiter(map(len, t), np.intp, n) == 3).all() and (
            np.fromiter(map(len, q), np.intp, n) == 4
        ).all():
            out[:, :3] = np.fromiter(chain.from_iterable(t), np.float64, 3 * n).reshape(n, 3)
            out[:, 3:7] = np.fromiter(chain.from_iterable(q), np.float64, 4 * n).reshape(n, 4)
            out[:, 7] = np.fromiter(map(_SCALE, objects), np.float64, n)
    except (TypeError, ValueError):
        pass
    if not np.isfinite(out).all():  # a placement that is not numbers: which
        for i, ob in enumerate(objects):
            try:
                out[i, :3] = np.asarray(ob.translation, dtype=np.float64).reshape(3)
                out[i, 3:7] = np.asarray(ob.rotation, dtype=np.float64).reshape(4)
                out[i, 7] = float(ob.scale)
            except (TypeError, ValueError):
                out[i] = np.nan
    bad = np.flatnonzero(~np.isfinite(out).all(axis=1) | ~(out[:, 7] > 0) | ~out[:, 3:7].any(axis=1))
    if len(bad):
        check_objects(scene_objects, [int(bad[0]) if rows is None else rows[int(bad[0])]])  # (the same rules)
        ob = objects[int(bad[0])]
        raise LightslabError(f"object {ob.name!r}: a placement no renderer can draw")
    return out


def field_texel(f: ObjectFields) -> float:
    """The widest focal-plane texel of an object's baked slabs, in object units."""
    return max(float(np.max(S.texel_footprint(f.box_half, k, f.st_of(k)))) for k in f.slabs)


@dataclass
class Placed:
    """The scene's objects where this frame puts them (``SceneTables.upload_objects``)."""

    table: ObjectTable
    model: np.ndarray
    """(n, 4, 4) object -> world matrices."""
    inverse: np.ndarray
    """(n, 4, 4) world -> object matrices."""
    centres_w: np.ndarray
    """(n, 3) box centres, world space."""
    radii_w: np.ndarray
    """(n,) bounding-sphere radii, world space."""
    halves_w: np.ndarray
    """(n, 3) half extents of the world boxes around the objects' boxes."""
    texels_w: np.ndarray
    """(n,) widest field texel of each object, world units."""
    poses: np.ndarray
    """(n, 8) what they were placed from (``poses``)."""

    @cached_property
    def box(self) -> np.ndarray:
        """(2, 3) the box every receiver lies in (``lf_geometry.scene_box``), found once per
        placement (a still scene's frames share theirs)."""
        return lf_geometry.scene_box(self.centres_w, self.halves_w)


MOVED_SHARE = 4
"""A frame in which at most one object in this many moved places those alone (``_moved``),
and finds their (light, object) pairs alone (``lf_field_shadows.PairGeometry``)."""


_PLACED = ("model", "inverse", "centres_w", "radii_w", "halves_w", "texels_w", "poses")
"""``Placed``'s arrays, one row per object."""


def _placed(table: ObjectTable, at: np.ndarray, rows: np.ndarray | None = None) -> Placed:
    """The objects (those of ``table``, or of its ``rows``) placed at ``at`` (``poses``)."""
    if rows is None:
        rows = slice(None)
    scales = at[:, 7]
    model, inverse = trs_and_inverses(at[:, :3], at[:, 3:7], scales)
    return Placed(
        table,
        model,
        inverse,
        np.einsum("nij,nj->ni", model[:, :3, :3], table.centres[rows]) + model[:, :3, 3],
        table.radii[rows] * scales,
        np.einsum("nij,nj->ni", np.abs(model[:, :3, :3]), table.halves[rows]),
        table.texels[rows] * scales,
        at,
    )


def _moved(last: Placed, at: np.ndarray, rows: np.ndarray) -> Placed:
    """``last`` with the objects at ``rows`` placed at ``at`` again: the same values as
    placing every object (each row's arithmetic is its own)."""
    out = Placed(last.table, *(np.array(getattr(last, name)) for name in _PLACED))
    sub = _placed(last.table, at, rows)
    for name in _PLACED:
        getattr(out, name)[rows] = getattr(sub, name)
    return out


class SceneTables:
    """The uniform blocks and the cache of the objects' static rows."""

    BLOCKS = (
        "InverseBlock",
        "ModelBlock",
        "InstanceBlock",
        "FieldBlock",
        "SlabBlock",
        "LightBlock",
        "MeshBlock",
    )

    def __init__(self, ctx: moderngl.Context, fields: dict[str, ObjectFields], atlas: FieldAtlas | VQAtlas):
        self.fields, self.atlas = fields, atlas
        self.capacity = cap = capacity(ctx)
        """Rows of each block on this device."""
        self.inverse = ctx.buffer(reserve=cap.objects * MATRIX_BYTES)
        self.model = ctx.buffer(reserve=cap.objects * MATRIX_BYTES)
        self.instances = ctx.buffer(reserve=cap.objects * 16)
        self.field_rows = ctx.buffer(reserve=cap.fields * FIELD_ROW_BYTES)
        self.slabs = ctx.buffer(reserve=cap.slabs * SLAB_RECORD_BYTES)
        self.lights = ctx.buffer(reserve=cap.lights * LIGHT_DTYPE.itemsize)
        self.mesh_share = ctx.buffer(reserve=-(-cap.objects // 4) * 16)
        """MeshBlock: per object, the share of its pixels drawn as its mesh (``lf_meshes``)."""
        self._buffers = (
            self.inverse, self.model, self.instances, self.field_rows, self.slabs, self.lights, self.mesh_share
        )  # fmt: skip
        check_made(ctx, f"the scene's tables ({cap.objects:,} objects, {cap.lights} lights)", self._buffers)
        self.field_keys = {name: field_key(f, atlas, name) for name, f in fields.items()}
        self.field_rep: dict[tuple, str] = {}
        """Per distinct field, the first name in ``fields`` that has it (its bound meshes')."""
        for name, key in self.field_keys.items():
            self.field_rep.setdefault(key, name)
        self._tables: dict[tuple[str, ...], ObjectTable] = {}
        self._static_names: tuple[str, ...] | None = None
        self._placed: Placed | None = None
        self._unmoved = SeenList()
        self._unlit = SeenList(track=False)  # (the lights' upload_lights last wrote)
        self._occluders: tuple | None = None
        """The last frame's placements and what they gave (``upload_objects``)."""
        self._lights: tuple | None = None
        """The last frame's lights and their rows (``upload_lights``)."""
        self.light_positions = np.zeros((0, 3))
        """(n_lights, 3) float64 world positions of the lights ``upload_lights`` wrote last, the
        same (read-only) array while they stay."""
        self._bound_programs: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
        """Programs whose blocks ``bind_blocks`` has bound, by GL name."""

    def check(self, n_objects: int, n_lights: int) -> None:
        """Refuse a scene beyond the blocks' rows, naming the limit."""
        cap = self.capacity
        if n_objects > cap.objects:
            raise LightslabError(
                f"the light-field renderer draws at most {cap.objects} objects on this device "
                f"(GL_MAX_UNIFORM_BLOCK_SIZE {cap.block_bytes} bytes, {MATRIX_BYTES} a matrix; the "
                f"renderer's own limit is {MAX_OBJECTS}); the scene has {n_objects}"
            )
        if n_lights > cap.lights:
            raise LightslabError(
                f"the light-field renderer supports at most {cap.lights} lights on this device "
                f"(GL_MAX_UNIFORM_BLOCK_SIZE {cap.block_bytes} bytes; the renderer's own limit is "
                f"{MAX_LIGHTS}); the scene has {n_lights}"
            )

    def object_table(self, names: tuple[str, ...]) -> ObjectTable:
        """What the GPU tables hold of the objects that does not move: per distinct field its
        box, slab records and resolutions, per object its tint and field (cached by the
        scene's object names; the atlas never changes)."""
        table = self._tables.get(names)
        if table is not None:
            return table
        cap = self.capacity
        n = len(names)
        rows: dict[tuple, int] = {}
        field_of = np.zeros(n, dtype=np.int64)
        field_names: list[str] = []
        for i, name in enumerate(names):
            key = self.field_keys[name]
            if key not in rows:
                rows[key] = len(field_names)
                field_names.append(self.field_rep[key])
            field_of[i] = rows[key]
        n_slabs = sum(sum(p is not None for p in self.field_keys[name][0]) for name in field_names)
        if len(field_names) > cap.fields or n_slabs > cap.slabs:
            raise LightslabError(
                f"the light-field renderer holds at most {cap.fields} distinct fields and "
                f"{cap.slabs} slabs on this device (GL_MAX_UNIFORM_BLOCK_SIZE {cap.block_bytes} "
                f"bytes); the scene's objects have {len(field_names)} fields of {n_slabs} slabs"
            )
        centre = np.zeros((cap.fields, 4), dtype=np.float32)
        half = np.zeros((cap.fields, 4), dtype=np.float32)
        recs = np.full((cap.fields, 8), -1, dtype=np.int32)
        slabs = np.zeros((cap.slabs, 8), dtype=np.int32)
        n_rec = 0
        for r, name in enumerate(field_names):
            f = self.fields[name]
            centre[r, :3] = f.box_center
            half[r, :3] = f.box_half
            for k, place in enumerate(self.field_keys[name][0]):
                if place is not None:
                    slabs[n_rec] = place
                    recs[r, k] = n_rec
                    n_rec += 1
            recs[r, 6:] = [f.uv, f.st]
        instances = np.zeros((cap.objects, 4), dtype=np.float32)
        if n:
            instances[:n, :3] = [self.fields[name].tint for name in names]
            instances[:n, 3] = field_of
        centres = np.array([self.fields[name].box_center for name in names], dtype=np.float64).reshape(n, 3)
        halves = np.array([self.fields[name].box_half for name in names], dtype=np.float64).reshape(n, 3)
        table = ObjectTable(
            names=names,
            field_of=field_of,
            field_names=field_names,
            instances=instances,
            fields=centre.tobytes() + half.tobytes() + recs.reshape(-1, 2, 4).transpose(1, 0, 2).tobytes(),
            slabs=slabs.tobytes(),
            centres=centres,
            halves=halves,
            radii=np.linalg.norm(halves, axis=1),
            n_st=np.array(
                [min(map(self.fields[name].st_of, self.fields[name].slabs), default=1) for name in names]
            ),
            texels=np.array([field_texel(self.fields[name]) for name in names], dtype=np.float64),
        )
        if len(self._tables) >= 8:
            self._tables.clear()
        self._tables[names] = table
        return table

    def upload_objects(self, scene: Scene) -> Placed:
        """The object tables (all the G-buffer pass reads of the scene). A frame whose objects
        stand where the last one's did keeps the last one's matrices (a still scene seen from
        a moving camera); one in which at most one object in ``MOVED_SHARE`` moved places
        those alone and writes their rows of the matrix blocks."""
        last = self._placed
        if last is not None and self._unmoved.same(scene.objects):
            return last  # (the blocks hold its tables and matrices)
        now, changed = self._unmoved.look(scene.objects, MOVED_SHARE)
        few = self._few_changed(scene, changed) if last is not None and changed is not None else None
        if few is not None:
            moved, at = few
        else:
            names = tuple(map(_NAME, scene.objects))
            table = self.object_table(names)
            if table.codes is None:
                table.codes = lf_geometry.primitive_codes(scene.objects)
            if names != self._static_names:
                self.field_rows.write(table.fields)
                self.slabs.write(table.slabs)
                self.instances.write(table.instances.tobytes())
                self._static_names = names
            every = poses(scene.objects)
            moved = None
            if last is not None and last.table is table:  # the same objects: those that moved
                moved = np.flatnonzero((every != last.poses).any(axis=1))
                at = every[moved]
        if moved is not None and not len(moved):
            placed = last
        elif moved is not None and len(moved) * MOVED_SHARE <= len(scene.objects):
            placed = _moved(last, at, moved)
            self._write_matrices(placed, int(moved.min()), int(moved.max()) + 1)
        else:
            placed = _placed(table, every)
            self._write_matrices(placed, 0, len(every))
        self._placed = placed
        self._unmoved.see(scene.objects, now)
        return placed

    def _few_changed(self, scene: Scene, changed: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The rows that moved of the objects last placed, of the few that ``changed``
        (``SeenList.look``) where none changed its name, and their ``poses``, found from those
        alone; None where every object is read."""
        last = self._placed
        rows = changed.tolist()
        names = last.table.names
        if any(scene.objects[j].name != names[j] for j in rows):
            return None  # (a name: the table changes)
        at = poses(scene.objects, rows)
        differ = (at != last.poses[changed]).any(axis=1)
        return changed[differ], at[differ]

    def _write_matrices(self, placed: Placed, first: int, end: int) -> None:
        """Rows ``first`` to ``end`` of the matrix blocks (column-major mat4 rows of std140
        arrays)."""
        if end > first:
            offset = first * MATRIX_BYTES
            self.inverse.write(
                placed.inverse[first:end].transpose(0, 2, 1).astype(np.float32).tobytes(), offset
            )
            self.model.write(placed.model[first:end].transpose(0, 2, 1).astype(np.float32).tobytes(), offset)

    def occluders(self, scene: Scene, placed: Placed, lights: np.ndarray) -> np.ndarray:
        """``lf_geometry.occluder_mask`` of the frame: (light, object) pairs that may cast,
        kept while the objects (``placed``, kept while they stand still) and the lights (the
        rows ``upload_lights`` returned, the same array while they stay) stay."""
        return self._light_pairs(scene, placed, lights)[2]

    def casts_nothing(self, scene: Scene, placed: Placed, lights: np.ndarray) -> np.ndarray:
        """``lf_geometry.casts_nothing`` of the frame: (light, object) pairs whose object casts
        onto no other (a floor under its lights), on the boxes around the meshes' bounds; kept
        with ``occluders``."""
        return self._light_pairs(scene, placed, lights)[3]

    def _light_pairs(self, scene: Scene, placed: Placed, lights: np.ndarray) -> tuple:
        """(placed, lights, occluders, casts nothing): both (light, object) masks, found
        together once per placement and set of lights."""
        memo = self._occluders
        if memo is None or memo[0] is not placed or memo[1] is not lights:
            positions = self.light_positions
            halves = lf_geometry.mesh_halves_w(placed.model, placed.table.halves)
            memo = self._occluders = (
                placed,
                lights,
                lf_geometry.occluder_mask(scene.lights, placed.centres_w, placed.radii_w),
                lf_geometry.casts_nothing(positions, placed.centres_w, halves, placed.radii_w),
            )
        return memo

    def upload_lights(self, scene: Scene) -> np.ndarray:
        """The light table: position and type, radiance and range, spot cone. Returns the
        rows written ((n_lights,) LIGHT_DTYPE); a frame whose lights are the last one's keeps
        them."""
        if self._lights is not None and self._unlit.same(scene.lights):
            return self._lights[1]
        n = len(scene.lights)
        key = np.array(
            [(lt.type == "spot", *lt.position, *lt.color, lt.intensity, lt.range, *lt.direction,
              lt.outer_cone_deg, lt.inner_cone_deg) for lt in scene.lights],
            dtype=np.float64,
        ).reshape(n, 14)  # fmt: skip
        if self._lights is not None and np.array_equal(self._lights[0], key):
            self._unlit.see(scene.lights)
            return self._lights[1]
        positions = np.ascontiguousarray(key[:, 1:4]).reshape(n, 3)
        positions.flags.writeable = False
        self.light_positions = positions
        lights = np.zeros(n, dtype=LIGHT_DTYPE)
        if n:
            spot, pos, rad = key[:, 0], key[:, 1:4], key[:, 4:7] * key[:, 7:8]
            rng, d = key[:, 8], key[:, 9:12]
            d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
            outer, inner = np.cos(np.radians(key[:, 12])), np.cos(np.radians(key[:, 13]))
            lights["position_type"] = np.column_stack([pos, spot])
            lights["radiance_range"] = np.column_stack([rad, rng])
            lights["spot_dir_outer"] = np.column_stack([d, outer])
            lights["spot_inner"][:, 0] = inner
            self.lights.write(lights.tobytes())
        self._lights = (key, lights)
        self._unlit.see(scene.lights)
        return lights

    def upload_mesh_share(self, share: np.ndarray, mesh_cast: np.ndarray | None = None) -> None:
        """MeshBlock: each object's share of pixels drawn as its mesh, four floats a row,
        negated where ``mesh_cast`` is False (it casts from its field: ``lf_mesh_shadows``)."""
        rows = np.zeros(-(-max(len(share), 1) // 4) * 4, dtype=np.float32)
        rows[: len(share)] = share if mesh_cast is None else np.where(mesh_cast, share, -share)
        self.mesh_share.write(rows.tobytes())

    def bind_blocks(self, prog: moderngl.Program) -> None:
        """Bind ``prog``'s blocks to the tables' binding points (once per program: a program
        keeps its blocks' bindings; ``bind_buffers`` puts the tables there)."""
        if self._bound_programs.get(prog.glo) is not prog:
            for binding, name in enumerate(self.BLOCKS):
                block = prog.get(name, None)  # (`name in prog` walks every member)
                if block is not None:
                    block.binding = binding
            self._bound_programs[prog.glo] = prog

    def bind_buffers(self) -> None:
        """Bind the tables' buffers to their binding points: once a frame, before its first
        draw (other code may have bound others there since the last one; nothing of the
        frame binds any there)."""
        for binding, buf in enumerate(self._buffers):
            buf.bind_to_uniform_block(binding)

    def release(self) -> None:
        for b in self._buffers:
            b.release()
