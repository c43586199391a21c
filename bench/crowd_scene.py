"""The crowd scene: a floor of many small objects under a ring of point lights.

``crowd_scene(n, lights)`` places ``n`` objects of four meshes (the bunny, Suzanne, the teapot
and a sphere) in eight uniform colours on a jittered grid over a square floor, under ``lights``
point lights on a ring above it. The objects are scaled with ``1 / sqrt(n)`` so that any ``n``
covers the same fraction of the floor: 16 large objects and 1,000 small ones shade the same
number of pixels, and a frame-time ratio between them measures the cost of the object count,
not of the covered area. Everything is deterministic from ``seed``.

Objects of one mesh differ only in placement and colour, so their light fields are baked once
per mesh (docs/METHOD.md §4); the floor is one more object (``floor=False`` leaves it out).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lightslab.core.geometry import quat_mul, quat_to_matrix
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Ambient, BakeSettings, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.core.scene_load import find_assets_dir

__all__ = ["CROWD_COLORS", "CROWD_MESHES", "FILL", "crowd_scene"]

_UPRIGHT = (0.0, 0.0, 0.0, 1.0)
_Z_UP_TO_Y_UP = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))

CROWD_MESHES: tuple[tuple[str, str | None, tuple[float, float, float, float]], ...] = (
    # name, file in the assets folder (None: a primitive sphere), up-fix quaternion
    ("bunny", "bunny.ply", _UPRIGHT),
    ("suzanne", "suzanne.ply", _UPRIGHT),
    ("teapot", "teapot.stl", _Z_UP_TO_Y_UP),
    ("sphere", None, _UPRIGHT),
)
"""The four meshes, in the order objects cycle through them."""

CROWD_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.80, 0.20, 0.15),
    (0.90, 0.60, 0.10),
    (0.85, 0.85, 0.20),
    (0.25, 0.70, 0.25),
    (0.15, 0.55, 0.80),
    (0.35, 0.25, 0.75),
    (0.80, 0.35, 0.65),
    (0.85, 0.85, 0.85),
)
"""The eight uniform linear albedos."""

FILL = 0.55
"""Largest side of an object as a fraction of ``area / sqrt(n)``: n objects cover the same
share of the floor for every n (about FILL² of it in bounding squares)."""

_SPHERE = Primitive("sphere", {"radius": 0.5, "subdivisions": 3})


def _mesh_desc(name: str, file: str | None, assets: Path) -> ObjectDesc:
    if file is None:
        return ObjectDesc(name=name, primitive=_SPHERE)
    return ObjectDesc(name=name, mesh=assets / file)


def _unit_placement(desc: ObjectDesc, up) -> tuple[float, np.ndarray, float]:
    """(scale giving largest side 1, offset putting the upright base centre at the origin, lift)."""
    bounds = load_object_mesh(desc).bounds
    rot = quat_to_matrix(np.asarray(up, dtype=np.float64))
    corners = np.array(
        [[bounds[i, 0], bounds[j, 1], bounds[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    turned = corners @ rot.T
    lo, hi = turned.min(axis=0), turned.max(axis=0)
    scale = 1.0 / float(np.max(hi - lo))
    centre = (lo + hi) / 2 * scale
    return scale, centre, float(-lo[1] * scale)


def crowd_scene(
    n_objects: int,
    n_lights: int,
    *,
    area: float = 8.0,
    seed: int = 0,
    floor: bool = True,
    bake: BakeSettings | None = None,
    assets_dir: str | Path | None = None,
) -> Scene:
    """A floor of side ``area`` with ``n_objects`` small objects and ``n_lights`` point lights.

    Object ``i`` is mesh ``i % 4`` of ``CROWD_MESHES`` in colour ``(i // 4) % 8`` of
    ``CROWD_COLORS`` (32 mesh-colour pairs), in a random cell of a ``g × g`` grid
    (``g = ceil(sqrt(n))``), jittered inside it and turned by a random yaw. Objects are named
    ``<mesh>_<i>`` (four digits), the floor ``floor``. ``bake`` (default uv 8, st 32) is every
    object's ``[objects.bake]``.
    """
    if n_objects < 1 or n_lights < 1:
        raise ValueError(f"crowd_scene: need at least one object and one light, got {n_objects}, {n_lights}")
    if not area > 0:
        raise ValueError(f"crowd_scene: area must be positive, got {area}")
    rng = np.random.default_rng(seed)
    assets = find_assets_dir(assets_dir)
    bake = bake or BakeSettings(uv=8, st=32)
    scene = Scene(
        background=(0.02, 0.025, 0.035),
        camera=Camera(
            position=(0.0, 0.95 * area, 0.95 * area),
            target=(0.0, 0.0, 0.02 * area),
            fov_y_deg=45.0,
            near=0.05,
            far=10.0 * area,
        ),
        ambient=Ambient(color=(1.0, 1.0, 1.0), intensity=0.15),
    )
    if floor:
        scene.objects.append(
            ObjectDesc(
                name="floor",
                primitive=Primitive("box", {"extents": [area, 0.1, area]}),
                albedo=(0.6, 0.6, 0.6),
                translation=(0.0, -0.05, 0.0),
                bake=BakeSettings(uv=bake.uv, st=bake.st, slabs=bake.slabs),
            )
        )
    units = []
    for name, file, up in CROWD_MESHES:
        desc = _mesh_desc(name, file, assets)
        units.append((desc, up, *_unit_placement(desc, up)))
    g = math.ceil(math.sqrt(n_objects))
    cell = area / g
    size = FILL * area / math.sqrt(n_objects)
    slack = max(0.0, cell - size * math.sqrt(2.0)) / 2  # a turned footprint stays in its cell
    cells = rng.permutation(g * g)[:n_objects]
    yaws = rng.uniform(0.0, 2 * math.pi, n_objects)
    jitter = rng.uniform(-slack, slack, (n_objects, 2))
    for i in range(n_objects):
        desc, up, unit, centre, lift = units[i % len(units)]
        row, col = divmod(int(cells[i]), g)
        x = -area / 2 + (col + 0.5) * cell + jitter[i, 0]
        z = -area / 2 + (row + 0.5) * cell + jitter[i, 1]
        yaw = float(yaws[i])
        q_yaw = np.array([0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)])
        q = quat_mul(q_yaw, np.asarray(up, dtype=np.float64))
        q = q / np.linalg.norm(q)
        s = unit * size
        # the upright mesh's base centre, turned by the yaw, lands on (x, 0, z)
        c = quat_to_matrix(q_yaw) @ (np.array([centre[0], 0.0, centre[2]]) * size)
        scene.objects.append(
            ObjectDesc(
                name=f"{desc.name}_{i:04d}",
                mesh=desc.mesh,
                primitive=desc.primitive,
                albedo=CROWD_COLORS[(i // len(units)) % len(CROWD_COLORS)],
                translation=(float(x - c[0]), float(lift * size), float(z - c[2])),
                rotation=tuple(float(v) for v in q),
                scale=float(s),
                bake=BakeSettings(uv=bake.uv, st=bake.st, slabs=bake.slabs),
            )
        )
    radius, height = 0.3 * area, 0.45 * area
    total = 2.0 * (radius * radius + height * height)  # the floor's centre gets the same light for any count
    for k in range(n_lights):
        a = 2 * math.pi * (k + 0.5) / n_lights
        warm = k % 2 == 0
        scene.lights.append(
            Light(
                name=f"light_{k:02d}",
                type="point",
                position=(radius * math.cos(a), height, radius * math.sin(a)),
                color=(1.0, 0.92, 0.82) if warm else (0.85, 0.92, 1.0),
                intensity=total / n_lights,
            )
        )
    return scene
