"""Values the viewer's edits take: checks that refuse what the scene loader refuses (with the
loader's rule and a message naming the field), and the Euler-angle fields of a rotation.

Every check raises ``EditError``; the GUI shows the message and nothing changes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from lightslab.core.errors import LightslabError
from lightslab.core.geometry import normalize, quat_mul, quat_to_matrix
from lightslab.core.scene import Camera, Light

__all__ = [
    "LIGHT_FIELDS",
    "EditError",
    "check_cones",
    "checked_camera",
    "checked_light",
    "color",
    "direction",
    "euler_deg_from_quat",
    "finite",
    "number",
    "quat_from_euler_deg",
    "unit_quat",
]

LIGHT_FIELDS = (
    "type",
    "position",
    "color",
    "intensity",
    "range",
    "direction",
    "inner_cone_deg",
    "outer_cone_deg",
)
"""The light properties an edit may change."""


class EditError(LightslabError):
    """An edit the scene contract does not allow (the GUI shows the message, nothing changes)."""


# --------------------------------------------------------------------------- single values


def finite(values: Iterable[float], what: str, n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise EditError(f"{what}: expected {n} numbers") from None
    if len(out) != n:
        raise EditError(f"{what}: expected {n} numbers, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise EditError(f"{what}: expected finite numbers, got {list(out)}")
    return out


def number(value: float, what: str, lo: float | None = None, lo_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EditError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise EditError(f"{what}: expected a finite number, got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise EditError(f"{what}: expected a number {'>' if lo_open else '>='} {lo}, got {v}")
    return v


def color(value: Iterable[float], what: str) -> tuple[float, float, float]:
    c = finite(value, what, 3)
    if min(c) < 0:
        raise EditError(f"{what}: expected non-negative linear RGB, got {list(c)}")
    return c  # type: ignore[return-value]


def unit_quat(value: Iterable[float], what: str) -> tuple[float, float, float, float]:
    q = np.asarray(finite(value, what, 4))
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise EditError(f"{what}: expected a unit quaternion (x, y, z, w), got a zero vector")
    q = q / n  # drift from editing is renormalised here; the file rule (1e-3) then holds
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def direction(value: Iterable[float], what: str) -> tuple[float, float, float]:
    d = np.asarray(finite(value, what, 3))
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        raise EditError(f"{what}: expected a non-zero direction, got {d.tolist()}")
    d = d / n
    return (float(d[0]), float(d[1]), float(d[2]))


def check_cones(inner: float, outer: float, what: str) -> None:
    if not 0 < outer <= 90:
        raise EditError(f"{what}.outer_cone_deg: expected degrees in (0, 90], got {outer}")
    if not 0 <= inner <= outer:
        raise EditError(
            f"{what}.inner_cone_deg: expected degrees in [0, outer_cone_deg = {outer}] "
            f"(the inner cone must not be wider than the outer), got {inner}"
        )


# --------------------------------------------------------------------------- whole items


def checked_light(light: Light, values: Mapping[str, object]) -> Light:
    """A copy of ``light`` with ``values`` (any of ``LIGHT_FIELDS``) set, validated as the
    scene loader does: intensity and range >= 0, 0 <= inner <= outer <= 90, outer > 0."""
    name = light.name
    unknown = set(values) - set(LIGHT_FIELDS)
    if unknown:
        raise EditError(f"{name}: unknown light properties {sorted(unknown)}")
    new = dataclasses.replace(light)
    for key, v in values.items():
        what = f"{name}.{key}"
        if key == "type":
            if v not in ("point", "spot"):
                raise EditError(f'{what}: expected "point" or "spot", got {v!r}')
            new.type = str(v)
        elif key == "position":
            new.position = finite(v, what, 3)  # type: ignore[arg-type,assignment]
        elif key == "color":
            new.color = color(v, what)  # type: ignore[arg-type]
        elif key in ("intensity", "range"):
            setattr(new, key, number(v, what, 0.0))  # type: ignore[arg-type]
        elif key == "direction":
            new.direction = direction(v, what)  # type: ignore[arg-type]
        else:
            setattr(new, key, number(v, what))  # type: ignore[arg-type]
    if new.type == "spot":
        check_cones(new.inner_cone_deg, new.outer_cone_deg, name)
    return new


def checked_camera(camera: Camera) -> Camera:
    """``camera`` with its values checked as the scene loader does (finite, a field of view in
    (0, 180), 0 < near < far, a target off the position, an up vector off the view axis)."""
    cam = dataclasses.replace(
        camera,
        position=finite(camera.position, "camera.position", 3),  # type: ignore[arg-type]
        target=finite(camera.target, "camera.target", 3),  # type: ignore[arg-type]
        up=direction(camera.up, "camera.up"),
        fov_y_deg=number(camera.fov_y_deg, "camera.fov_y_deg", 0.0, lo_open=True),
        near=number(camera.near, "camera.near", 0.0, lo_open=True),
        far=number(camera.far, "camera.far", 0.0, lo_open=True),
    )
    if not cam.fov_y_deg < 180:
        raise EditError(f"camera.fov_y_deg: expected degrees in (0, 180), got {cam.fov_y_deg}")
    if not cam.far > cam.near:
        raise EditError(f"camera.far: expected more than near = {cam.near}, got {cam.far}")
    view = np.subtract(cam.target, cam.position)
    if float(np.linalg.norm(view)) < 1e-9:
        raise EditError("camera.target: expected a target different from the position")
    if float(np.linalg.norm(np.cross(normalize(view), cam.up))) < 1e-6:
        raise EditError("camera.up: expected an up vector not parallel to the view direction")
    return cam


# --------------------------------------------------------------------------- rotations


def quat_from_euler_deg(angles: Sequence[float]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of the angles (x, y, z) in degrees, composed as
    R = Ry(y) · Rx(x) · Rz(z): yaw about +y (up), then pitch, then roll. With +y up a turn
    on the floor is the y angle alone, which is what an editor's fields should show."""
    ax, ay, az = (math.radians(float(a)) for a in angles)

    def q(axis: int, a: float) -> np.ndarray:
        v = np.zeros(4)
        v[axis] = math.sin(a / 2)
        v[3] = math.cos(a / 2)
        return v

    r = normalize(quat_mul(q(1, ay), quat_mul(q(0, ax), q(2, az))))
    if r[3] < 0:
        r = -r
    return (float(r[0]), float(r[1]), float(r[2]), float(r[3]))


def euler_deg_from_quat(rotation: Sequence[float]) -> tuple[float, float, float]:
    """Inverse of ``quat_from_euler_deg``: (x, y, z) degrees with x (pitch) in [-90, 90],
    y and z in (-180, 180]."""
    m = quat_to_matrix(np.asarray(rotation, dtype=np.float64))
    sx = -m[1, 2]
    ax = math.asin(max(-1.0, min(1.0, sx)))
    if abs(sx) < 1 - 1e-9:
        ay = math.atan2(m[0, 2], m[2, 2])
        az = math.atan2(m[1, 0], m[1, 1])
    else:  # gimbal lock (pitch +-90): put the remaining turn in y
        ay = math.atan2(-m[2, 0], m[0, 0])
        az = 0.0
    return (math.degrees(ax), math.degrees(ay), math.degrees(az))
