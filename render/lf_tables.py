"""The scene as the light-field shaders read it: the object, slab and light tables in
uniform blocks (``ObjectBlock``, ``SlabBlock``, ``LightBlock`` of ``lf_scene.glsl``).

What never moves (boxes, slab records into the atlas, resolutions) is built once per set of
objects; each frame writes the placements and the lights.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.core.scene import Scene
from lightslab.render.field_atlas import FieldAtlas
from lightslab.render.lf_geometry import model_matrices
from lightslab.render.vq_atlas import VQAtlas

MAX_OBJECTS = 64
MAX_LIGHTS = 16

OBJECT_DTYPE = np.dtype(
    [
        ("world_to_obj", "<f4", (16,)),
        ("obj_to_world", "<f4", (16,)),
        ("center_scale", "<f4", (4,)),
        ("half_extent", "<f4", (4,)),
        ("slab_rec03", "<i4", (4,)),
        ("slab_rec45", "<i4", (4,)),
    ]
)
LIGHT_DTYPE = np.dtype(
    [
        ("position_type", "<f4", (4,)),
        ("radiance_range", "<f4", (4,)),
        ("spot_dir_outer", "<f4", (4,)),
        ("spot_inner", "<f4", (4,)),
    ]
)


@dataclass
class ObjectTable:
    """The objects' rows of the GPU tables that do not move (``SceneTables.object_table``)."""

    objs: np.ndarray
    """ObjectBlock rows with the half extents and slab records filled in."""
    slabs: bytes
    """SlabBlock."""
    centres: np.ndarray
    """(n, 3) padded box centres, object space."""
    halves: np.ndarray
    """(n, 3) padded box half extents."""
    radii: np.ndarray
    """(n,) radius of each box's bounding sphere, object space."""
    n_st: np.ndarray
    """(n,) focal-plane resolution."""


@dataclass
class Placed:
    """The scene's objects where this frame puts them (``SceneTables.upload_objects``)."""

    table: ObjectTable
    inverse: np.ndarray
    """(n, 4, 4) world -> object matrices."""
    centres_w: np.ndarray
    """(n, 3) box centres, world space."""
    radii_w: np.ndarray
    """(n,) bounding-sphere radii, world space."""
    halves_w: np.ndarray
    """(n, 3) half extents of the world boxes around the objects' boxes."""


class SceneTables:
    """The three uniform blocks and the cache of the objects' static rows."""

    def __init__(self, ctx: moderngl.Context, fields: dict[str, ObjectFields], atlas: FieldAtlas | VQAtlas):
        self.fields, self.atlas = fields, atlas
        self.objects = ctx.buffer(reserve=MAX_OBJECTS * OBJECT_DTYPE.itemsize)
        self.slabs = ctx.buffer(reserve=MAX_OBJECTS * 6 * 32)
        self.lights = ctx.buffer(reserve=MAX_LIGHTS * LIGHT_DTYPE.itemsize)
        self._tables: dict[tuple[str, ...], ObjectTable] = {}
        self._slab_names: tuple[str, ...] | None = None

    def object_table(self, names: tuple[str, ...]) -> ObjectTable:
        """What the GPU tables hold of the objects that does not move: boxes, slab records,
        resolutions (cached by the scene's object names; the atlas never changes)."""
        table = self._tables.get(names)
        if table is not None:
            return table
        n = len(names)
        objs = np.zeros(MAX_OBJECTS, dtype=OBJECT_DTYPE)
        slabs = np.zeros((MAX_OBJECTS * 6, 8), dtype=np.int32)
        n_rec = 0
        for i, name in enumerate(names):
            f = self.fields[name]
            objs[i]["center_scale"][:3] = f.box_center  # (w, the scale, is the frame's)
            objs[i]["half_extent"] = [*f.box_half, 0.0]
            rec = [-1] * 6
            for k in range(6):
                place = self.atlas.place(name, k)
                if place is not None:
                    slabs[n_rec] = [
                        place.layer,
                        place.x0,
                        place.y0,
                        getattr(place, "geometry_base", 0),  # VQ: first codeword of the object
                        place.union_layer,
                        place.union_x0,
                        place.union_y0,
                        getattr(place, "ambient_base", 0),
                    ]
                    rec[k] = n_rec
                    n_rec += 1
            objs[i]["slab_rec03"] = rec[:4]
            objs[i]["slab_rec45"] = [rec[4], rec[5], f.uv, f.st]
        centres = np.array([self.fields[name].box_center for name in names], dtype=np.float64).reshape(n, 3)
        halves = np.array([self.fields[name].box_half for name in names], dtype=np.float64).reshape(n, 3)
        table = ObjectTable(
            objs=objs,
            slabs=slabs.tobytes(),
            centres=centres,
            halves=halves,
            radii=np.linalg.norm(halves, axis=1),
            n_st=np.array([self.fields[name].st for name in names]),
        )
        if len(self._tables) >= 8:
            self._tables.clear()
        self._tables[names] = table
        return table

    def upload_objects(self, scene: Scene) -> Placed:
        """The object and slab tables (all the G-buffer pass reads of the scene)."""
        names = tuple(o.name for o in scene.objects)
        table = self.object_table(names)
        if names != self._slab_names:
            self.slabs.write(table.slabs)
            self._slab_names = names
        n = len(names)
        model = model_matrices(scene.objects)
        inverse = np.linalg.inv(model) if n else np.zeros((0, 4, 4))
        objs = table.objs.copy()
        if n:
            scales = np.array([ob.scale for ob in scene.objects], dtype=np.float64)
            objs["world_to_obj"][:n] = inverse.transpose(0, 2, 1).reshape(n, 16)
            objs["obj_to_world"][:n] = model.transpose(0, 2, 1).reshape(n, 16)
            objs["center_scale"][:n, 3] = scales
            centres_w = np.einsum("nij,nj->ni", model[:, :3, :3], table.centres) + model[:, :3, 3]
            radii_w = table.radii * scales
            halves_w = np.einsum("nij,nj->ni", np.abs(model[:, :3, :3]), table.halves)
        else:
            centres_w, radii_w, halves_w = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        self.objects.write(objs.tobytes())
        return Placed(table, inverse, centres_w, radii_w, halves_w)

    def upload_lights(self, scene: Scene) -> None:
        """The light table: position and type, radiance and range, spot cone."""
        lights = np.zeros(MAX_LIGHTS, dtype=LIGHT_DTYPE)
        for i, lt in enumerate(scene.lights):
            d = np.asarray(lt.direction, dtype=np.float64)
            d = d / max(np.linalg.norm(d), 1e-30)
            lights[i] = (
                (*lt.position, 1.0 if lt.type == "spot" else 0.0),
                (*(np.asarray(lt.color) * lt.intensity), lt.range),
                (*d, np.cos(np.radians(lt.outer_cone_deg))),
                (np.cos(np.radians(lt.inner_cone_deg)), 0, 0, 0),
            )
        self.lights.write(lights.tobytes())

    def bind_blocks(self, prog: moderngl.Program) -> None:
        blocks = (("ObjectBlock", self.objects), ("SlabBlock", self.slabs), ("LightBlock", self.lights))
        for binding, (name, buf) in enumerate(blocks):
            if name in prog:
                prog[name].binding = binding
            buf.bind_to_uniform_block(binding)

    def release(self) -> None:
        for b in (self.objects, self.slabs, self.lights):
            b.release()
