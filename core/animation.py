"""Key-frame animation of docs/SCENE.md §1: the scene at time t.

Objects are rigid and their light fields do not depend on placement, so animating a scene
only moves objects and lights; the bundle is reused as it is (the paper's dynamic scenes).

Rules: keys of one target are sorted by time; each property (translation, rotation, colour,
intensity) is interpolated only among the keys that set it — translation, colour and
intensity linearly, rotation by slerp; before the first and after the last of those keys the
end key holds. A target property with no key keeps the scene file's value.

On a light, ``translation`` sets its position and ``rotation`` turns the file's spot
``direction`` (a light has no orientation of its own in docs/SCENE.md).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.core.geometry import quat_slerp, quat_to_matrix
from lightslab.core.scene import AnimationKey, Scene

_PROPS = ("translation", "rotation", "color", "intensity")


def animation_duration(scene: Scene) -> float:
    """Time of the last key (0 when the scene is not animated)."""
    return max((k.time for k in scene.animation), default=0.0)


def _tracks(scene: Scene) -> dict[tuple[str, str], list[AnimationKey]]:
    """(target, property) -> keys setting it, sorted by time (stable: file order breaks ties)."""
    tracks: dict[tuple[str, str], list[AnimationKey]] = {}
    for key in scene.animation:
        for prop in _PROPS:
            if getattr(key, prop) is not None:
                tracks.setdefault((key.target, prop), []).append(key)
    for keys in tracks.values():
        keys.sort(key=lambda k: k.time)
    return tracks


def _sample(keys: list[AnimationKey], prop: str, t: float):
    times = [k.time for k in keys]
    if t <= times[0]:
        return getattr(keys[0], prop)
    if t >= times[-1]:
        return getattr(keys[-1], prop)
    i = bisect.bisect_right(times, t) - 1  # times[i] <= t < times[i + 1]
    k0, k1 = keys[i], keys[i + 1]
    u = (t - k0.time) / (k1.time - k0.time)
    v0, v1 = getattr(k0, prop), getattr(k1, prop)
    if prop == "rotation":
        return tuple(float(c) for c in quat_slerp(v0, v1, u))
    if prop == "intensity":
        return float(v0 + (v1 - v0) * u)
    return tuple(float(a + (b - a) * u) for a, b in zip(v0, v1, strict=True))


def scene_at(scene: Scene, t: float) -> Scene:
    """A copy of ``scene`` with every animated property set to its value at time ``t``.

    Always apply to the scene as loaded (not to an earlier ``scene_at`` result): a light's
    rotation key turns the loaded direction.
    """
    t = float(t)
    if not math.isfinite(t):
        raise LightslabError(f"animation time must be a finite number of seconds, got {t}")
    out = scene.copy()
    if not scene.animation:
        return out
    tracks = _tracks(scene)
    objects = {o.name: o for o in out.objects}
    lights = {lt.name: lt for lt in out.lights}
    for (target, prop), keys in tracks.items():
        value = _sample(keys, prop, t)
        if target in objects:
            obj = objects[target]
            if prop == "translation":
                obj.translation = value
            elif prop == "rotation":
                obj.rotation = value
        elif target in lights:
            light = lights[target]
            if prop == "translation":
                light.position = value
            elif prop == "rotation":
                d = quat_to_matrix(np.asarray(value)) @ np.asarray(light.direction, dtype=np.float64)
                light.direction = tuple(float(c) for c in d)
            elif prop == "color":
                light.color = value
            elif prop == "intensity":
                light.intensity = value
        # keys naming nothing are refused by load_scene; a scene built in code may have them
    return out
