"""The scene model of docs/SCENE.md §1: typed dataclasses, and (in ``scene_load``) the TOML loader.

Every renderer, the baker and the viewer consume these objects. Placement (translation,
rotation, scale) never affects the light fields: a bundle depends only on ``ObjectDesc``'s
mesh/primitive and albedo (see ``ObjectMesh.content_hash`` in mesh.py).
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightslab.core.errors import SceneError
from lightslab.core.geometry import trs_matrix

_EDITS = [0]
"""Attribute sets on any ``ObjectDesc`` or ``Light`` in this process (``scene_edits``). Each
item also keeps the count of its own last set as ``_edit``: its version. ``Scene.copy`` gives
each copy its original's, so two items of one version hold the same values
(``SeenList.changed``)."""
_STAMP = operator.attrgetter("_edit")


def _copied(item):
    """A copy of an ``ObjectDesc`` or ``Light``, of its version."""
    out = dataclasses.replace(item)
    object.__setattr__(out, "_edit", item._edit)
    return out


def _plain(names: frozenset[str], name: str, value: object) -> object:
    """``value`` as stored: a NumPy array set on one of the vector fields ``names`` becomes a
    tuple of Python floats, so that items compare by value (``SeenList``, dataclass equality)
    whatever array a script assigns each frame."""
    if name in names and isinstance(value, np.ndarray):
        return tuple(np.asarray(value, dtype=np.float64).reshape(-1).tolist())
    return value


_OBJECT_VECTORS = frozenset({"albedo", "translation", "rotation"})
_LIGHT_VECTORS = frozenset({"position", "color", "direction"})


def scene_edits() -> int:
    """A count of the attribute sets on every ``ObjectDesc`` and ``Light`` in this process
    (their construction included). Equal at two calls: no object or light was edited between
    them, so a caller that also finds a scene's list holding the same items may keep what it
    derived from them."""
    return _EDITS[0]


def versions(items: list) -> np.ndarray:
    """(len(items),) int64: each item's version (``_edit``), in one pass in C over the list."""
    return np.fromiter(map(_STAMP, items), dtype=np.int64, count=len(items))


def refreshed(last: tuple, items: list, rows: list[int], derive) -> tuple[tuple, list[int]]:
    """``last`` (a value ``derive``d from each item) with the values of the items at ``rows``
    (``SeenList.changed``) derived again, and those of the rows whose value differs from
    ``last``'s: what was derived from a list, kept up to date from the few items that
    changed."""
    fresh = [derive(items[j]) for j in rows]
    differ = [j for value, j in zip(fresh, rows, strict=True) if value != last[j]]
    if not differ:
        return last, []
    out = list(last)
    for value, j in zip(fresh, rows, strict=True):
        out[j] = value
    return tuple(out), differ


class SeenList:
    """Whether a list of objects or lights is the one last seen (``see``): the same items (or
    equal ones) in the same order, with none edited since (``scene_edits``), so what was
    derived from them still holds. The check costs a list comparison (identity first), not a
    look at each item's fields. ``track``: ``see`` also keeps the items' versions, for
    ``changed``."""

    def __init__(self, track: bool = True) -> None:
        self._last: tuple[int, list] | None = None
        self._versions: np.ndarray | None = None
        self._track = track
        self._read: tuple[list, int, np.ndarray] | None = None
        """(list, edit count, its versions) the last ``same`` read and found other."""

    def same(self, items: list) -> bool:
        self._read = None  # (kept only from one call to the caller's next look)
        last = self._last
        if last is None or last[0] != _EDITS[0] or len(last[1]) != len(items):
            return False
        seen = last[1]
        if not items or seen[0] is items[0]:
            return seen == items  # (the same items: compared by identity, in C)
        # Other items, as a script's ``Scene.copy`` each frame gives: of the same versions,
        # they hold the same values (a pass in C); else compared field by field. Equal ones
        # are kept in place of the last, so that the next frame's check is by identity.
        now = versions(items) if self._track else None
        if not ((now is not None and np.array_equal(now, self._versions)) or seen == items):
            self._read = None if now is None else (items, _EDITS[0], now)
            return False
        self.see(items, now)
        return True

    def versions(self, items: list) -> np.ndarray:
        """``versions(items)``: those the last ``same`` read of this very list, where it
        found it other with no edit since (the caller's look that follows), else read now."""
        read = self._read
        if read is not None and read[0] is items and read[1] == _EDITS[0] and len(read[2]) == len(items):
            return read[2]
        return versions(items)

    def look(self, items: list, share: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
        """The caller's look at a list ``same`` found other: (the items' ``versions``, the
        indices of those ``changed``), the indices None where no list was seen, one of another
        length, or more than one item in ``share`` changed (the caller then reads them all)."""
        now = self.versions(items)
        changed = self.changed(items, now)
        if changed is not None and len(changed) * share > len(items):
            changed = None
        return now, changed

    def see(self, items: list, now: np.ndarray | None = None) -> None:
        """``items`` seen; ``now``: their ``versions``, where the caller read them (for
        ``changed``) with no edit since."""
        self._last = (_EDITS[0], list(items))
        if self._track:
            self._versions = versions(items) if now is None else now

    def changed(self, items: list, now: np.ndarray | None = None) -> np.ndarray | None:
        """The indices of the items whose version (``versions``; ``now``, where the caller read
        them) is not that of the item last seen at their place: edited since, or another item
        that is not an unedited copy of it (``Scene.copy``); None when no list was seen, or one
        of another length. A pass in C over the list, so that a caller can look at the few that
        changed."""
        if not self._track:
            raise ValueError("SeenList.changed: this list was made with track=False")
        last = self._last
        if last is None or len(last[1]) != len(items):
            return None
        return np.flatnonzero((versions(items) if now is None else now) != self._versions)


SLAB_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
"""Directions of travel that can get a slab; index in this tuple = slab index."""


@dataclass
class Camera:
    position: tuple[float, float, float] = (0.0, 1.2, 4.0)
    """Eye position, world space."""
    target: tuple[float, float, float] = (0.0, 0.8, 0.0)
    """Point looked at."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Up hint; default +y."""
    fov_y_deg: float = 45.0
    """Vertical field of view in degrees."""
    near: float = 0.05
    """Near clip distance (GL renderers)."""
    far: float = 100.0
    """Far clip distance (GL renderers)."""


def camera_problem(cam: Camera) -> tuple[str, str] | None:
    """The first thing about ``cam`` that no renderer can draw from, as (its key, what is
    expected), or None: a non-finite vector or number, a target at the eye, an up along the
    view, a field of view outside (0, 180) degrees, a near plane not past the eye or a far
    plane not past it."""
    for key in ("position", "target", "up"):
        if not _numbers(getattr(cam, key), 3):
            return f"camera.{key}", f"expected 3 finite numbers, got {list(getattr(cam, key))}"
    for key in ("fov_y_deg", "near", "far"):
        if not _numbers((getattr(cam, key),), 1):
            return f"camera.{key}", f"expected a finite number, got {getattr(cam, key)}"
    view = [t - p for t, p in zip(cam.target, cam.position, strict=True)]
    view_len = math.sqrt(sum(v * v for v in view))
    if view_len < 1e-9:
        return "camera.target", f"expected a target different from position {list(cam.position)}"
    up_len = math.sqrt(sum(u * u for u in cam.up))
    cross = (
        view[1] * cam.up[2] - view[2] * cam.up[1],
        view[2] * cam.up[0] - view[0] * cam.up[2],
        view[0] * cam.up[1] - view[1] * cam.up[0],
    )
    if math.sqrt(sum(x * x for x in cross)) < 1e-6 * view_len * up_len:
        return "camera.up", "expected an up vector not parallel to the view direction"
    if not 0 < cam.fov_y_deg < 180:
        return "camera.fov_y_deg", f"expected degrees in (0, 180), got {cam.fov_y_deg}"
    if cam.near <= 0:
        return "camera.near", f"expected a distance > 0, got {cam.near}"
    if cam.far <= cam.near:
        return "camera.far", f"expected far > near ({cam.near}), got {cam.far}"
    return None


def check_camera(cam: Camera, where: str = "the scene") -> None:
    """Raise a ``SceneError`` naming ``camera_problem``'s key, for a camera set in code (the
    loader checks a file's): a renderer refuses it rather than draw a black image."""
    problem = camera_problem(cam)
    if problem is not None:
        raise SceneError(where, *problem)


def _numbers(v: object, n: int) -> bool:
    """Whether ``v`` is ``n`` finite numbers."""
    try:
        return len(v) == n and all(math.isfinite(float(x)) for x in v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _colour(v: object) -> bool:
    return _numbers(v, 3) and min(float(x) for x in v) >= 0  # type: ignore[union-attr]


def _amount(v: object) -> bool:
    """Whether ``v`` is a finite number >= 0."""
    return _numbers((v,), 1) and float(v) >= 0  # type: ignore[arg-type]


COLOUR = "expected a linear RGB colour of 3 finite numbers >= 0"
AMOUNT = "expected a finite number >= 0"


def light_problem(light: Light) -> tuple[str, str] | None:
    """The first value of ``light`` that no renderer can light with, as (its key, what is
    expected), or None: the rules of a scene file's lights (docs/SCENE.md), for a light set
    in code and for the loader's cones."""
    if light.type not in ("point", "spot"):
        return "type", f'expected "point" or "spot", got {light.type!r}'
    if not _numbers(light.position, 3):
        return "position", f"expected 3 finite numbers, got {light.position!r}"
    for key, ok, expected in (
        ("color", _colour, COLOUR),
        ("intensity", _amount, AMOUNT),
        ("range", _amount, AMOUNT),
    ):
        if not ok(getattr(light, key)):
            return key, f"{expected}, got {getattr(light, key)!r}"
    if light.type == "spot":
        d = light.direction
        if not _numbers(d, 3) or math.sqrt(sum(float(c) ** 2 for c in d)) < 1e-9:
            return "direction", f"expected a non-zero direction of 3 finite numbers, got {d!r}"
        outer, inner = light.outer_cone_deg, light.inner_cone_deg
        if not (_numbers((outer,), 1) and 0 < outer <= 90):
            return "outer_cone_deg", f"expected degrees in (0, 90], got {outer}"
        if not (_numbers((inner,), 1) and 0 <= inner <= outer):
            return "inner_cone_deg", (
                f"expected degrees in [0, outer_cone_deg = {outer}]: the inner cone must not be "
                f"wider than the outer, got {inner}"
            )
    return None


def check_lights(lights: list, rows: Iterable[int] | None = None, where: str = "the scene") -> None:
    """Raise a ``SceneError`` naming the first light (of ``rows``; None: all) with a
    ``light_problem``."""
    for i in range(len(lights)) if rows is None else rows:
        problem = light_problem(lights[i])
        if problem is not None:
            raise SceneError(where, f"lights[{i}] ({lights[i].name!r}).{problem[0]}", problem[1])


def check_looks(scene: Scene, where: str = "the scene") -> None:
    """Raise a ``SceneError`` where the ambient light or the background is not a colour (and
    an intensity) a renderer can draw with."""
    amb = scene.ambient
    for key, value, ok, expected in (
        ("ambient.color", amb.color, _colour, COLOUR),
        ("ambient.intensity", amb.intensity, _amount, AMOUNT),
        ("background", scene.background, _colour, COLOUR),
    ):
        if not ok(value):
            raise SceneError(where, key, f"{expected}, got {value!r}")


def check_objects(objects: list, rows: Iterable[int] | None = None, where: str = "the scene") -> None:
    """Raise a ``SceneError`` naming the first object (of ``rows``; None: all) whose placement
    (3, 4 and 1 finite numbers, a non-zero rotation, a scale > 0) or albedo (a colour) no
    renderer can draw."""
    for i in range(len(objects)) if rows is None else rows:
        ob = objects[i]
        at = f"objects[{i}] ({ob.name!r})"
        if not _numbers(ob.translation, 3):
            raise SceneError(where, f"{at}.translation", f"expected 3 finite numbers, got {ob.translation!r}")
        if not _numbers(ob.rotation, 4) or not any(float(c) for c in ob.rotation):
            raise SceneError(
                where, f"{at}.rotation", f"expected a quaternion of 4 finite numbers, got {ob.rotation!r}"
            )
        if not (_numbers((ob.scale,), 1) and float(ob.scale) > 0):
            raise SceneError(where, f"{at}.scale", f"expected a finite number > 0, got {ob.scale!r}")
        if not _colour(ob.albedo):
            raise SceneError(where, f"{at}.albedo", f"{COLOUR}, got {ob.albedo!r}")


class SceneChecks:
    """The checks of the values a renderer draws from, frame by frame: the camera, ambient
    light and background every frame (``check_camera``, ``check_looks``); the lights and,
    with ``objects``, the objects that changed since the last frame (``check_lights``,
    ``check_objects``), found by their versions, so that a still scene costs a list
    comparison."""

    def __init__(self, objects: bool = True) -> None:
        self._lights = SeenList()
        self._objects = SeenList() if objects else None

    def check(self, scene: Scene) -> None:
        check_camera(scene.camera)
        check_looks(scene)
        _check_changed(self._lights, scene.lights, check_lights)
        if self._objects is not None:
            _check_changed(self._objects, scene.objects, check_objects)


def _check_changed(seen: SeenList, items: list, check) -> None:
    """``check(items, rows)`` of the rows of ``items`` that changed since ``seen`` saw them
    (all where it saw none, or a list of another length); then seen."""
    if seen.same(items):
        return
    now, changed = seen.look(items)
    check(items, None if changed is None else changed.tolist())
    seen.see(items, now)


@dataclass
class Ambient:
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Linear RGB."""
    intensity: float = 0.15
    """Scalar multiplier of ``color``."""


@dataclass
class BakeSettings:
    uv: int = 16
    """Camera-plane samples per side."""
    st: int = 64
    """Focal-plane samples per side."""
    st_given: bool = field(default=False, compare=False)
    """Whether the scene file sets ``st`` (``lightslab bake --budget`` chooses it otherwise)."""
    slabs: tuple[str, ...] = SLAB_NAMES
    """Directions of travel (from ``SLAB_NAMES``) that get a slab."""
    slab_st: tuple[tuple[str, int], ...] = ()
    """Per-slab focal-plane resolutions that differ from ``st`` ((slab name, st) in
    ``SLAB_NAMES`` order); ``lightslab bake --budget`` chooses them per slab axis."""

    def st_of(self, slab: str) -> int:
        """The focal-plane resolution of the slab named ``slab``."""
        return dict(self.slab_st).get(slab, self.st)

    def resolutions(self, st: int | None = None) -> dict[int, int]:
        """Slab index -> focal-plane resolution of every baked slab; ``st`` (``bake --st``)
        overrides them all."""
        return {SLAB_NAMES.index(s): self.st_of(s) if st is None else st for s in self.slabs}


@dataclass
class Primitive:
    type: str
    """box, sphere, capsule, cylinder, torus or plane."""
    params: dict[str, object] = field(default_factory=dict)
    """The primitive's keys (extents, radius, subdivisions, height, major_radius, minor_radius, size)."""


@dataclass
class ObjectDesc:
    name: str
    """Unique, [A-Za-z0-9_-]+."""
    mesh: Path | None = None
    """Absolute path of the mesh file (resolved against the scene file), or None for a primitive."""
    primitive: Primitive | None = None
    """Built-in primitive, when ``mesh`` is None."""
    albedo: tuple[float, float, float] = (0.8, 0.8, 0.8)
    """Linear RGB; multiplies texture / vertex colours."""
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """Unit quaternion x y z w."""
    scale: float = 1.0
    """Uniform scale."""
    bake: BakeSettings = field(default_factory=BakeSettings)

    def __setattr__(self, name: str, value: object) -> None:
        object.__setattr__(self, name, _plain(_OBJECT_VECTORS, name, value))
        _EDITS[0] += 1
        object.__setattr__(self, "_edit", _EDITS[0])

    def model_matrix(self) -> np.ndarray:
        """Object space -> world space."""
        return trs_matrix(self.translation, self.rotation, self.scale)


@dataclass
class Light:
    name: str
    type: str = "point"
    """"point" or "spot"."""
    position: tuple[float, float, float] = (0.0, 3.0, 0.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    range: float = 0.0
    """0 = unlimited."""
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    """Spot only: unit direction the spot points to."""
    inner_cone_deg: float = 20.0
    outer_cone_deg: float = 30.0

    def __setattr__(self, name: str, value: object) -> None:
        object.__setattr__(self, name, _plain(_LIGHT_VECTORS, name, value))
        _EDITS[0] += 1
        object.__setattr__(self, "_edit", _EDITS[0])


@dataclass
class AnimationKey:
    target: str
    """An object or light name."""
    time: float
    translation: tuple[float, float, float] | None = None
    rotation: tuple[float, float, float, float] | None = None
    color: tuple[float, float, float] | None = None
    """Lights only."""
    intensity: float | None = None
    """Lights only."""


@dataclass
class Scene:
    path: Path | None = None
    """The TOML file the scene came from (None when built in code)."""
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera: Camera = field(default_factory=Camera)
    ambient: Ambient = field(default_factory=Ambient)
    objects: list[ObjectDesc] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    animation: list[AnimationKey] = field(default_factory=list)

    def copy(self) -> Scene:
        """A copy whose lists, objects and lights can be edited apart from this scene's (its
        objects and lights of their originals' versions: ``SeenList.changed``)."""
        return dataclasses.replace(
            self,
            camera=dataclasses.replace(self.camera),
            ambient=dataclasses.replace(self.ambient),
            objects=[_copied(o) for o in self.objects],
            lights=[_copied(lt) for lt in self.lights],
            animation=list(self.animation),
        )

    def object(self, name: str) -> ObjectDesc:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)
