"""Scenes of thin parts and close-ups: a chair with wire legs, a wire fence, a gear with teeth
and a bore, an L-bracket with a thin rib, on a floor (docs/HARD_CASES.md, "Close-ups and thin
parts").

The meshes are generated here, from a few parameters, and written as binary PLY files into a
folder the caller names, so a bake of them is the same bytes on every machine: the vertices
are computed in float64 and stored in float32 in a fixed order.

Views: ``overview`` (640x480, every object), close-ups at 1280x720 (``closeup_gear`` fills
the frame with the gear, ``closeup_chair`` the chair's seat and legs, ``closeup_fence`` the
wires), and ``flyby`` (a slow sideways camera path past the fence and the chair).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import trimesh

from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.render.lf_geometry import model_matrices

OVERVIEW = (640, 480)
CLOSEUP = (1280, 720)


# --------------------------------------------------------------------------- meshes


def _cylinder(a: np.ndarray, b: np.ndarray, radius: float, sections: int = 12) -> trimesh.Trimesh:
    """A closed cylinder of ``radius`` from point a to point b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    z = np.array([0.0, 0.0, 1.0])
    d = axis / length
    rot = trimesh.geometry.align_vectors(z, d)
    rot[:3, 3] = (a + b) / 2
    m.apply_transform(rot)
    return m


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def chair_mesh() -> trimesh.Trimesh:
    """A 0.45 m seat on four wire legs (radius 6 mm), a back of two posts and three thin slats."""
    parts = [_box((-0.22, 0.43, -0.22), (0.22, 0.47, 0.22))]
    r = 0.006
    for x in (-0.2, 0.2):
        for z in (-0.2, 0.2):
            parts.append(_cylinder((x, 0.0, z), (x, 0.43, z), r))
        parts.append(_cylinder((x, 0.47, -0.2), (x, 0.95, -0.2), r))  # back posts
    for y in (0.62, 0.76, 0.9):
        parts.append(_cylinder((-0.2, y, -0.2), (0.2, y, -0.2), 0.004))  # slats
    parts.append(_cylinder((-0.2, 0.12, -0.2), (-0.2, 0.12, 0.2), 0.004))  # side stretchers
    parts.append(_cylinder((0.2, 0.12, -0.2), (0.2, 0.12, 0.2), 0.004))
    return trimesh.util.concatenate(parts)


def fence_mesh(wires: int = 14) -> trimesh.Trimesh:
    """A 1.3 m wide, 0.8 m high fence: vertical wires (radius 3 mm) between two rails (5 mm)."""
    parts = []
    xs = np.linspace(-0.65, 0.65, wires)
    for x in xs:
        parts.append(_cylinder((x, 0.0, 0.0), (x, 0.8, 0.0), 0.003, sections=8))
    for y in (0.15, 0.7):
        parts.append(_cylinder((-0.68, y, 0.0), (0.68, y, 0.0), 0.005, sections=8))
    return trimesh.util.concatenate(parts)


def gear_mesh(teeth: int = 24, outer: float = 0.3, root: float = 0.26, bore: float = 0.06,
              thickness: float = 0.06, samples_per_tooth: int = 16) -> trimesh.Trimesh:  # fmt: skip
    """A spur gear in the xy plane, z in [0, thickness]: trapezoid teeth between radii root and
    outer, a round bore; one closed surface (two faces, the rim, the bore)."""
    n = teeth * samples_per_tooth
    phase = (np.arange(n) % samples_per_tooth) / samples_per_tooth  # position within a tooth
    # Tooth profile: rise over 0.15, top over 0.35, fall over 0.15, root over 0.35 of a pitch.
    h = np.clip(np.minimum(phase / 0.15, (0.65 - phase) / 0.15), 0.0, 1.0)
    r_out = root + (outer - root) * h
    theta = 2 * math.pi * np.arange(n) / n
    outer_xy = np.stack([r_out * np.cos(theta), r_out * np.sin(theta)], axis=1)
    inner_xy = np.stack([bore * np.cos(theta), bore * np.sin(theta)], axis=1)
    verts = []
    for z in (0.0, thickness):
        verts.append(np.column_stack([outer_xy, np.full(n, z)]))
        verts.append(np.column_stack([inner_xy, np.full(n, z)]))
    v = np.concatenate(verts)  # rings: outer0, inner0, outer1, inner1
    o0, i0, o1, i1 = (k * n for k in range(4))
    i = np.arange(n)
    j = (i + 1) % n
    faces = []

    def quads(a, b, flip):
        t1 = np.stack([a + i, a + j, b + j], axis=1)
        t2 = np.stack([a + i, b + j, b + i], axis=1)
        f = np.concatenate([t1, t2])
        return f[:, ::-1] if flip else f

    faces.append(quads(o0, i0, True))  # bottom face (z = 0), facing -z
    faces.append(quads(o1, i1, False))  # top face, facing +z
    faces.append(quads(o0, o1, False))  # rim
    faces.append(quads(i0, i1, True))  # bore
    m = trimesh.Trimesh(v, np.concatenate(faces), process=False)
    trimesh.repair.fix_normals(m)
    return m


def bracket_mesh() -> trimesh.Trimesh:
    """An L-bracket: two 4 mm plates at right angles and a 3 mm triangular rib between them."""
    base = _box((0.0, 0.0, -0.1), (0.3, 0.004, 0.1))
    wall = _box((0.0, 0.0, -0.1), (0.004, 0.3, 0.1))
    rib = trimesh.Trimesh(
        vertices=[
            (0.004, 0.004, -0.0015),
            (0.2, 0.004, -0.0015),
            (0.004, 0.2, -0.0015),
            (0.004, 0.004, 0.0015),
            (0.2, 0.004, 0.0015),
            (0.004, 0.2, 0.0015),
        ],  # fmt: skip
        faces=[(0, 2, 1), (3, 4, 5), (0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (2, 0, 3), (2, 3, 5)],
    )
    return trimesh.util.concatenate([base, wall, rib])


MESHES = {"chair": chair_mesh, "fence": fence_mesh, "gear": gear_mesh, "bracket": bracket_mesh}


def write_meshes(folder: Path) -> dict[str, Path]:
    """Write every mesh of ``MESHES`` as ``folder/<name>.ply`` (unchanged files are left alone)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, make in MESHES.items():
        m = make()
        data = trimesh.exchange.ply.export_ply(
            trimesh.Trimesh(m.vertices.astype(np.float32), m.faces, process=False), encoding="binary"
        )
        path = folder / f"{name}.ply"
        if not path.exists() or path.read_bytes() != data:
            path.write_bytes(data)
        paths[name] = path
    return paths


# --------------------------------------------------------------------------- scenes


def _rot_y(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg) / 2
    return (0.0, math.sin(a), 0.0, math.cos(a))


def closeup_scene(folder: Path) -> Scene:
    """The four meshes on a 4 m floor under a point light and a spot light (default bakes)."""
    p = write_meshes(Path(folder))
    objects = [
        ObjectDesc("floor", primitive=Primitive("plane", {"size": 4.0}), albedo=(0.75, 0.72, 0.68)),
        ObjectDesc(
            "chair",
            mesh=p["chair"],
            albedo=(0.55, 0.32, 0.18),
            translation=(-0.55, 0.0, 0.1),
            rotation=_rot_y(20.0),
        ),  # fmt: skip
        ObjectDesc("fence", mesh=p["fence"], albedo=(0.25, 0.3, 0.35), translation=(0.35, 0.0, -0.55)),
        ObjectDesc(
            "gear",
            mesh=p["gear"],
            albedo=(0.8, 0.62, 0.2),
            translation=(0.45, 0.3, 0.35),
            rotation=_rot_y(-25.0),
        ),  # fmt: skip
        ObjectDesc(
            "bracket",
            mesh=p["bracket"],
            albedo=(0.35, 0.55, 0.7),
            translation=(-0.1, 0.0, 0.6),
            rotation=_rot_y(35.0),
        ),  # fmt: skip
    ]
    lights = [
        Light("key", position=(1.2, 2.4, 1.6), intensity=6.0, color=(1.0, 0.96, 0.9)),
        Light(
            "spot",
            type="spot",
            position=(-1.6, 2.0, 1.2),
            intensity=5.0,
            color=(0.85, 0.9, 1.0),
            direction=tuple(np.array([1.2, -1.9, -1.0]) / np.linalg.norm([1.2, -1.9, -1.0])),
            inner_cone_deg=25.0,
            outer_cone_deg=40.0,
        ),  # fmt: skip
    ]
    return Scene(
        objects=objects,
        lights=lights,
        ambient=Ambient(intensity=0.2),
        background=(0.05, 0.06, 0.08),
        camera=VIEWS["overview"],
    )


VIEWS: dict[str, Camera] = {
    "overview": Camera(position=(0.0, 1.5, 2.6), target=(0.0, 0.35, 0.0), fov_y_deg=45.0),
    "closeup_gear": Camera(position=(0.7, 0.36, 1.0), target=(0.45, 0.3, 0.35), fov_y_deg=40.0),
    "closeup_chair": Camera(position=(-0.1, 0.55, 0.95), target=(-0.55, 0.25, 0.1), fov_y_deg=40.0),
    "closeup_fence": Camera(position=(0.45, 0.45, 0.25), target=(0.35, 0.4, -0.55), fov_y_deg=40.0),
}
"""Camera of each named view; overview at OVERVIEW size, close-ups at CLOSEUP size."""


def view(scene: Scene, name: str) -> Scene:
    return dataclasses.replace(scene, camera=VIEWS[name])


def flyby(scene: Scene, frames: int = 24) -> list[Scene]:
    """A slow sideways camera path (1.2 cm a frame) past the fence and the chair."""
    out = []
    for k in range(frames):
        x = -0.15 + 0.012 * k
        cam = Camera(position=(x, 0.9, 1.6), target=(x - 0.05, 0.35, -0.2), fov_y_deg=45.0)
        out.append(dataclasses.replace(scene, camera=cam))
    return out


def far_crowd(scene: Scene, rows: int = 8, spacing: float = 2.0, seed: int = 1) -> Scene:
    """``rows`` x ``rows`` copies of the chair, the fence, the gear and the bracket of
    ``closeup_scene``, in turn, in uniform colours, on a jittered grid over a floor five times
    as large, under the key light four times as far (and 16 times as bright), seen from
    ``FAR_DISTANCE``: the objects span 10 to 25 pixels at 640x480, the wires a fraction of one."""
    rng = np.random.default_rng(seed)
    proto = {o.name: o for o in scene.objects}
    objects = [dataclasses.replace(proto["floor"], scale=5.0)]
    kinds = ("chair", "fence", "gear", "bracket")
    half = (rows - 1) * spacing / 2
    for k in range(rows * rows):
        p = proto[kinds[k % len(kinds)]]
        i, j = divmod(k, rows)
        x, z = -half + spacing * i + rng.uniform(-0.3, 0.3), -half + spacing * j + rng.uniform(-0.3, 0.3)
        colour = tuple(float(c) for c in rng.uniform(0.2, 0.9, 3))
        objects.append(
            dataclasses.replace(p, name=f"{p.name}{k}", translation=(x, p.translation[1], z), albedo=colour)
        )
    key = scene.lights[0]
    light = dataclasses.replace(
        key, position=tuple(4.0 * np.asarray(key.position)), intensity=16.0 * key.intensity
    )
    return dataclasses.replace(scene, objects=objects, lights=[light], camera=far_camera(0))


FAR_DISTANCE = 25.0


def far_camera(frame: int) -> Camera:
    """The far crowd's camera, moving sideways 2.5 cm a frame (about a pixel at the crowd)."""
    x = -0.5 + 0.025 * frame
    return Camera(position=(x, 0.35 * FAR_DISTANCE, FAR_DISTANCE), target=(x, 0.0, 0.0), fov_y_deg=30.0)


def far_flyby(scene: Scene, frames: int = 10) -> list[Scene]:
    return [dataclasses.replace(scene, camera=far_camera(k)) for k in range(frames)]


OBJECT_VIEWS = ((0.6, 0.5, 1.0), (2.4, 0.3, 0.5))
"""Close-ups of one object (``object_closeup``): (azimuth, elevation in radians, share of the
frame's height its bounding sphere fills): from the front and above, filling the frame; from
behind and lower, at half of it."""


def object_closeup(scene: Scene, name: str, view: int = 0) -> Scene:
    """``scene`` seen up close on the object ``name`` at 1280x720 (``OBJECT_VIEWS[view]``): the
    camera looks at the centre of its world box, at the distance where its bounding sphere
    fills the given share of a 45° field of view."""
    azimuth, elevation, fill = OBJECT_VIEWS[view]
    index = [o.name for o in scene.objects].index(name)
    lo, hi = load_object_mesh(scene.objects[index]).bounds
    corners = np.array(
        [[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    world = (model_matrices([scene.objects[index]])[0] @ corners.T).T[:, :3]
    centre = world.mean(axis=0)
    radius = float(np.linalg.norm(world - centre, axis=1).max())
    distance = radius / fill / math.tan(math.radians(22.5))
    direction = np.array(
        [
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
            math.cos(elevation) * math.cos(azimuth),
        ]
    )
    eye = centre + distance * direction
    camera = Camera(position=tuple(map(float, eye)), target=tuple(map(float, centre)), fov_y_deg=45.0,
                    near=0.01, far=50.0)  # fmt: skip
    return dataclasses.replace(scene, camera=camera)
