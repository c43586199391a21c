"""What the benchmark measures: scenes, poses and the configurations of each renderer.

One axis at a time around the default (a full Cartesian product would not fit the 30-minute
budget on llvmpipe and says little more), plus the paper's own configuration:

- light field: bake resolution (camera plane ``uv`` and focal plane ``st``, as factors of each
  object's own ``[objects.bake]`` settings), plain vs depth-corrected interpolation, the
  paper's diffuse field vs the normal field, single vs soft visibility, uncompressed vs VQ
  codebook sizes, and shadows off / self shadows only (where the time goes);
- raster baseline: cube shadow maps of 256 to 4096 texels per face, and no shadows;
- geometry sweep: the demo scene with the bunny midpoint-subdivided from 16 k to over 2 M
  triangles (``bench/subdivide.py``), the same surface at every level, in the demo's poses;
  the light-field side bakes every level anew as the scene bakes the bunny.

Scenes: the demo (``core/data/demo.toml``) and a scene of the real meshes
shipped in ``lightslab/assets`` (seven meshes of wildly different scales, placed and scaled here). Poses:
the scene as baked (the file's placement) and moved poses: animation times that move the
figure's limbs and the key light, objects moved and turned, the camera orbited and raised.
The light fields never change between poses (docs/SCENE.md §3): that is the point.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lightslab.core.animation import scene_at
from lightslab.core.demo import stage
from lightslab.core.geometry import quat_mul, quat_to_matrix
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import BakeSettings, Camera, Light, ObjectDesc, Scene

__all__ = [
    "ASSET_LAYOUT",
    "LFConfig",
    "Pose",
    "RasterConfig",
    "Settings",
    "SweepSettings",
    "asset_poses",
    "asset_scene",
    "demo_poses",
    "lf_configs",
    "orbit",
    "raster_configs",
    "settings",
    "with_mesh",
]


# --------------------------------------------------------------------------- configurations


@dataclass(frozen=True)
class LFConfig:
    """One light-field configuration: how the fields are baked and how the shader reads them."""

    name: str
    axis: str
    """Which axis of the matrix this configuration varies ("default", "resolution",
    "interpolation", "diffuse", "visibility", "shadows", "vq", "paper", "closeups")."""
    uv_scale: float = 1.0
    """Camera-plane samples = round(object's uv x this) (at least 2)."""
    st_scale: float = 1.0
    """Focal-plane samples = round(object's st x this) (at least 4)."""
    supersample: int = 2
    """Bake prefiltering, samples per side per focal texel (``bake_scene``'s default)."""
    depth_correction: bool = True
    normal_field: bool = True
    soft_shadows: bool = True
    shadows: int = 2
    mesh_closeups: bool = False
    """Draw objects whose field texels span several pixels as their meshes (the renderer's
    default). Off in every configuration but "meshes": the matrix measures the fields."""
    vq: int | None = None
    """VQ codebook size (largest geometry codebook per object), None = uncompressed."""
    uv_override: int | None = None
    """Fixed camera-plane samples for every object (quick mode), instead of the scale."""
    st_override: int | None = None
    poses: int | None = None
    """Measure only the first this many poses (diagnostic rows), None = all."""

    @property
    def bake_key(self) -> tuple:
        """Configurations with equal keys share one bake."""
        return (self.uv_scale, self.st_scale, self.supersample, self.uv_override, self.st_override)

    def options(self) -> dict[str, object]:
        """Keyword arguments of ``LightFieldOptions``."""
        return {
            "depth_correction": self.depth_correction,
            "normal_field": self.normal_field,
            "soft_shadows": self.soft_shadows,
            "shadows": self.shadows,
            "mesh_closeups": self.mesh_closeups,
        }

    def resolution(self, bake: BakeSettings) -> tuple[int, int]:
        """(uv, st) this configuration bakes an object with ``[objects.bake]`` = ``bake`` at."""
        uv = self.uv_override or max(2, round(bake.uv * self.uv_scale))
        st = self.st_override or max(4, round(bake.st * self.st_scale))
        return uv, st

    def describe(self) -> str:
        parts = []
        if self.uv_override or self.st_override:
            parts.append(f"uv {self.uv_override} st {self.st_override}")
        elif (self.uv_scale, self.st_scale) != (1.0, 1.0):
            parts.append(f"uv x{self.uv_scale:g} st x{self.st_scale:g}")
        else:
            parts.append("scene resolution")
        parts.append("depth-corrected" if self.depth_correction else "plain interpolation")
        parts.append("normal field" if self.normal_field else "paper diffuse field")
        parts.append("soft visibility" if self.soft_shadows else "single visibility")
        parts.append({0: "no shadows", 1: "self shadows only", 2: "all shadows"}[self.shadows])
        parts.append(f"VQ {self.vq}" if self.vq else "uncompressed")
        return ", ".join(parts)


@dataclass(frozen=True)
class RasterConfig:
    name: str
    shadow_size: int = 1024
    pcf: int = 0
    shadows: bool = True

    def describe(self) -> str:
        if not self.shadows:
            return "no shadows"
        return f"cube shadow maps {self.shadow_size}²" + (f", PCF {self.pcf}" if self.pcf else "")


def lf_configs(quick: bool) -> list[LFConfig]:
    """The light-field matrix of the demo scene (vary one axis around the default)."""
    if quick:
        q = {"uv_override": 4, "st_override": 16, "supersample": 1}
        return [
            LFConfig("default", "default", **q),
            LFConfig("paper", "paper", depth_correction=False, normal_field=False, soft_shadows=False, **q),
            LFConfig("vq_1024", "vq", vq=1024, poses=1, **q),
            LFConfig("meshes", "closeups", mesh_closeups=True, poses=1, **q),
        ]
    return [
        LFConfig("default", "default"),
        LFConfig("meshes", "closeups", mesh_closeups=True),
        LFConfig("uv_x0.5", "resolution", uv_scale=0.5),
        LFConfig("uv_x1.5", "resolution", uv_scale=1.5),
        LFConfig("st_x0.5", "resolution", st_scale=0.5),
        LFConfig("st_x1.5", "resolution", st_scale=1.5),
        LFConfig("plain_interpolation", "interpolation", depth_correction=False),
        LFConfig("paper_diffuse_field", "diffuse", normal_field=False),
        LFConfig("single_visibility", "visibility", soft_shadows=False),
        LFConfig("self_shadows_only", "shadows", shadows=1, poses=1),
        LFConfig("no_shadows", "shadows", shadows=0, poses=1),
        LFConfig("vq_1024", "vq", vq=1024),
        LFConfig("vq_16384", "vq", vq=16384),
        LFConfig("paper", "paper", depth_correction=False, normal_field=False, soft_shadows=False),
        LFConfig(
            "paper_vq_16384",
            "paper",
            depth_correction=False,
            normal_field=False,
            soft_shadows=False,
            vq=16384,
        ),
    ]


def asset_lf_configs(quick: bool) -> list[LFConfig]:
    """The smaller light-field matrix of the asset scene (its bake is the expensive part)."""
    allc = {c.name: c for c in lf_configs(quick)}
    names = ["default"] if quick else ["default", "plain_interpolation", "paper"]
    return [allc[n] for n in names]


def raster_configs(quick: bool) -> list[RasterConfig]:
    sizes = (256, 1024) if quick else (256, 512, 1024, 2048, 4096)
    out = [RasterConfig(f"shadow_{s}", shadow_size=s) for s in sizes]
    if not quick:
        out.append(RasterConfig("no_shadows", shadows=False))
    return out


@dataclass(frozen=True)
class SweepSettings:
    """The geometry sweep: the demo's bunny at growing triangle counts."""

    object: str = "bunny"
    min_triangles: int = 2_000_000
    """Subdivide until a level has at least this many triangles."""
    uv: int | None = None
    st: int | None = None
    supersample: int | None = None
    """Bake of every level; None: as the scene bakes the object (its ``[objects.bake]`` uv and
    st, ``bake_scene``'s supersampling), so the first level is the demo's own light field and
    the FLIP comparison with raster is the one the scene's user gets. The rest of the scene
    keeps the default bake. The bake's cost is triangles x uv² x slabs (it draws the whole mesh
    for every camera-plane sample): the 2.3 M-triangle level takes minutes."""
    slabs: tuple[str, ...] = ("+x", "-x", "-y", "+z", "-z")
    """No "+y" slab: in the demo's poses every eye and light ray that reaches the bunny travels
    downward (camera and lights above it), so it is never read."""
    raster: tuple[int, ...] = (256,)
    """Shadow-map sizes timed at every level: 256, the least accurate and cheapest raster
    configuration, is the fairest opponent for "faster at equal or lower FLIP" (at millions of
    triangles the map size hardly changes the raster time: it is the triangles)."""
    raster_top: tuple[int, ...] = ()
    """More sizes timed at the last (largest) level."""


@dataclass(frozen=True)
class Settings:
    """Size of one benchmark run."""

    quick: bool
    width: int
    height: int
    frames: int
    warmup: int
    sweep: SweepSettings
    asset_scene: bool = True
    poses: int = 3
    """Poses per scene (the baked pose first)."""


def settings(quick: bool) -> Settings:
    if quick:
        return Settings(
            quick=True,
            width=160,
            height=120,
            frames=3,
            warmup=1,
            sweep=SweepSettings(
                min_triangles=60_000, uv=4, st=16, supersample=1, raster=(256,), raster_top=()
            ),
            poses=2,
        )
    return Settings(quick=False, width=640, height=480, frames=30, warmup=3, sweep=SweepSettings())


# --------------------------------------------------------------------------- poses


@dataclass
class Pose:
    name: str
    scene: Scene
    note: str = ""


def orbit(camera: Camera, degrees: float, raise_by: float = 0.0) -> Camera:
    """The camera turned about the vertical axis through its target (and raised)."""
    pos = np.asarray(camera.position, dtype=np.float64)
    tgt = np.asarray(camera.target, dtype=np.float64)
    a = math.radians(degrees)
    off = pos - tgt
    x = off[0] * math.cos(a) + off[2] * math.sin(a)
    z = -off[0] * math.sin(a) + off[2] * math.cos(a)
    new = tgt + np.array([x, off[1] + raise_by, z])
    return dataclasses.replace(camera, position=tuple(float(v) for v in new))


def demo_poses(scene: Scene, count: int = 3) -> list[Pose]:
    """The baked pose, then the figure mid-stride with the key light moved, then another time
    seen from an orbited, raised camera."""
    poses = [Pose("baked", scene_at(scene, 0.0), "the scene file's placement (t = 0)")]
    moved = scene_at(scene, 1.3)
    poses.append(Pose("walk_t1.3", moved, "t = 1.3 s: limbs swung, key light moved"))
    orbited = scene_at(scene, 2.6)
    orbited.camera = orbit(orbited.camera, 65.0, 0.8)
    poses.append(Pose("orbit_t2.6", orbited, "t = 2.6 s, camera orbited 65° and raised 0.8"))
    return poses[:count]


def asset_poses(scene: Scene, count: int = 3) -> list[Pose]:
    """The baked pose, then every object moved and turned with the lights moved, then the
    camera orbited."""
    poses = [Pose("baked", scene.copy(), "as built")]
    moved = scene.copy()
    for i, obj in enumerate(moved.objects):
        if obj.name == "floor":
            continue
        yaw = 0.7 + 0.45 * i
        q = np.array([0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)])
        r0 = np.asarray(obj.rotation, dtype=np.float64)
        rot = quat_mul(q, r0)
        # A yaw keeps the object standing on the floor; slide it toward the centre too.
        t = np.asarray(obj.translation) * 0.8 + np.array([0.15, 0.0, 0.1 * (i % 3)])
        obj.translation = tuple(float(v) for v in t)
        obj.rotation = tuple(float(v) for v in rot / np.linalg.norm(rot))
    for lt in moved.lights:
        p = np.asarray(lt.position, dtype=np.float64)
        lt.position = (float(-p[2] * 0.8), float(p[1]), float(p[0] * 0.8 + 0.5))
        if lt.type == "spot":
            lt.direction = tuple(float(v) for v in (np.array([0.0, 0.2, 0.0]) - np.asarray(lt.position)))
    poses.append(Pose("moved", moved, "objects moved and turned, lights moved"))
    orbited = moved.copy()
    orbited.camera = orbit(orbited.camera, -70.0, 1.0)
    poses.append(Pose("moved_orbit", orbited, "moved, camera orbited -70° and raised 1.0"))
    return poses[:count]


# --------------------------------------------------------------------------- the asset scene

ASSET_LAYOUT: tuple[
    tuple[str, str, float, tuple[float, float], float, tuple[float, float, float, float]], ...
] = (
    # name, file, largest side after scaling, (x, z) on the floor, yaw, up-fix quaternion
    ("bunny", "bunny.ply", 0.7, (-1.6, 0.2), 0.4, (0.0, 0.0, 0.0, 1.0)),
    ("duck", "Duck.glb", 0.7, (-0.75, -0.5), -0.6, (0.0, 0.0, 0.0, 1.0)),
    ("truck", "CesiumMilkTruck.glb", 1.1, (0.35, -0.9), 0.5, (0.0, 0.0, 0.0, 1.0)),
    ("fuze", "fuze.obj", 0.55, (1.45, -0.25), 0.0, (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))),
    ("suzanne", "suzanne.ply", 0.6, (0.0, 0.55), 0.2, (0.0, 0.0, 0.0, 1.0)),
    ("teapot", "teapot.stl", 0.75, (1.1, 0.75), -0.9, (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))),
    ("quadknot", "quadknot.obj", 0.6, (-0.95, 0.95), 0.0, (0.0, 0.0, 0.0, 1.0)),
)
"""The seven real meshes, each scaled to a common size and stood on the floor."""


def _placed(name: str, path: Path, size: float, at: tuple[float, float], yaw: float, up) -> ObjectDesc:
    """``path`` scaled so its largest side is ``size``, turned upright by ``up`` then by
    ``yaw`` about +y, standing on y = 0 at (x, z) = ``at``."""
    probe = ObjectDesc(name=name, mesh=path, albedo=(0.85, 0.85, 0.85))
    bounds = load_object_mesh(probe).bounds
    q_yaw = np.array([0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)])
    q = quat_mul(q_yaw, np.asarray(up, dtype=np.float64))
    q = q / np.linalg.norm(q)
    rot = quat_to_matrix(q)
    corners = np.array(
        [[bounds[i, 0], bounds[j, 1], bounds[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    turned = corners @ rot.T
    extent = turned.max(axis=0) - turned.min(axis=0)
    scale = size / float(np.max(extent))
    lo, hi = turned.min(axis=0) * scale, turned.max(axis=0) * scale
    translation = np.array([at[0] - (lo[0] + hi[0]) / 2, -lo[1], at[1] - (lo[2] + hi[2]) / 2])
    return dataclasses.replace(
        probe,
        translation=tuple(float(v) for v in translation),
        rotation=tuple(float(v) for v in q),
        scale=float(scale),
        bake=BakeSettings(uv=16, st=64),
    )


def asset_scene(assets_dir: Path) -> Scene:
    """Floor, the seven real meshes of ``ASSET_LAYOUT``, a point key light and a spot."""
    scene = stage(Camera(position=(0.0, 1.9, 4.4), target=(0.0, 0.3, 0.0), fov_y_deg=42.0))
    for name, file, size, at, yaw, up in ASSET_LAYOUT:
        scene.objects.append(_placed(name, Path(assets_dir) / file, size, at, yaw, up))
    scene.lights = [
        Light(name="key", type="point", position=(1.8, 3.0, 2.4), intensity=8.0),
        Light(
            name="spot",
            type="spot",
            position=(-2.2, 3.6, 1.6),
            color=(1.0, 0.9, 0.75),
            intensity=7.0,
            direction=(2.2, -3.4, -1.6),
            inner_cone_deg=22.0,
            outer_cone_deg=34.0,
        ),
    ]
    return scene


def with_mesh(scene: Scene, name: str, mesh: Path) -> Scene:
    """A copy of ``scene`` with object ``name`` drawn from another mesh file (same placement)."""
    out = scene.copy()
    i = [o.name for o in out.objects].index(name)
    out.objects[i] = dataclasses.replace(out.objects[i], mesh=Path(mesh), primitive=None)
    return out
