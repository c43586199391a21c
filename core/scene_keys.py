"""The vocabulary of scene files (docs/SCENE.md §1): the keys each table may hold and the bounds
of their values, shared by the reader (``scene_load``) and the writer (``scene_save``)."""

from __future__ import annotations

import re

NAME_RE = re.compile(r"[A-Za-z0-9_-]+")
ASSETS_PREFIX = "@assets/"
QUAT_TOLERANCE = 1e-3
MAX_MAGNITUDE = 1e15
"""Largest magnitude of any number (positions, colours, intensities): beyond it the float32
of the GL renderers and the float64 of the exact one lose the scene (a camera at 1e300)."""
MIN_POSITIVE = 1e-9
"""Smallest positive size (radius, extents, scale...): smaller ones underflow in float32."""
UV_RANGE = (1, 256)
ST_RANGE = (2, 1024)
SUBDIVISIONS_RANGE = (1, 7)
DEFAULT_SUBDIVISIONS = 3

TOP_KEYS = {"background", "camera", "ambient", "objects", "lights", "animation"}
CAMERA_KEYS = {"position", "target", "up", "fov_y_deg", "near", "far"}
AMBIENT_KEYS = {"color", "intensity"}
OBJECT_KEYS = {"name", "mesh", "primitive", "albedo", "translation", "rotation", "scale", "bake"}
BAKE_KEYS = {"uv", "st", "slabs", "slab_st"}
LIGHT_KEYS = {"name", "type", "position", "color", "intensity", "range"}
SPOT_KEYS = {"direction", "inner_cone_deg", "outer_cone_deg"}
ANIM_KEYS = {"target", "time", "translation", "rotation", "color", "intensity"}
ANIM_PROPS = ("translation", "rotation", "color", "intensity")

# Primitive parameters: name -> (kind, required). Kinds: "pos" positive number, "vec3+" three
# positive numbers, "size" positive number or two positive numbers [x, z], "subdiv" integer.
PRIMITIVES: dict[str, dict[str, tuple[str, bool]]] = {
    "box": {"extents": ("vec3+", True)},
    "sphere": {"radius": ("pos", True), "subdivisions": ("subdiv", False)},
    "capsule": {"radius": ("pos", True), "height": ("pos", True)},
    "cylinder": {"radius": ("pos", True), "height": ("pos", True)},
    "torus": {"major_radius": ("pos", True), "minor_radius": ("pos", True)},
    "plane": {"size": ("size", True)},
}
