"""Orbit / pan / zoom / frame math of the viewer's camera: pure NumPy, no window, no GL.

The viewer navigates around a target point, the way 3D editors do: a left drag turns the
camera about the target (yaw about the scene's up axis, pitch about the camera's right axis),
a middle or shift drag slides camera and target in the image plane, the wheel moves the
camera toward or away from the target. The scene's ``Camera`` (position, target, up) stays
the one source of truth: every operation takes a ``Camera`` and returns a new one, so the
state machine (``app_state``) can store, undo and save it, and the headless renderers see
exactly what the window shows.

Pixel arguments are window pixels (x right, y down), the same as ImGui's mouse position.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np

from lightslab.core.geometry import look_at, normalize, perspective
from lightslab.core.scene import Camera

__all__ = [
    "MAX_PITCH_DEG",
    "ORBIT_DEG_PER_PIXEL",
    "ZOOM_PER_STEP",
    "camera_basis",
    "frame_distance",
    "frame_sphere",
    "orbit",
    "pan",
    "project",
    "sphere_of_boxes",
    "view_proj",
    "zoom",
]

ORBIT_DEG_PER_PIXEL = 0.3
"""Degrees of yaw / pitch per pixel of drag."""
ZOOM_PER_STEP = 0.85
"""Distance factor per wheel step toward the target (its inverse away from it)."""
MAX_PITCH_DEG = 89.0
"""The camera never passes over the pole: look_at's up vector would flip."""
MIN_DISTANCE = 1e-6
"""Zooming never comes closer to the target than this (nor than the near plane)."""


def _vec(v: Iterable[float]) -> np.ndarray:
    return np.asarray(tuple(v), dtype=np.float64)


def _tuple3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def camera_basis(cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors of the camera in world space (look_at's frame)."""
    view = look_at(cam.position, cam.target, cam.up)
    return view[0, :3].copy(), view[1, :3].copy(), -view[2, :3].copy()


def view_proj(cam: Camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(view, projection) 4x4 matrices of the renderers for a width x height viewport."""
    view = look_at(cam.position, cam.target, cam.up)
    proj = perspective(cam.fov_y_deg, width / max(height, 1), cam.near, cam.far)
    return view, proj


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of ``v`` about the unit ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * float(np.dot(axis, v)) * (1.0 - c)


def orbit(cam: Camera, dx_px: float, dy_px: float, deg_per_px: float = ORBIT_DEG_PER_PIXEL) -> Camera:
    """Turn the camera about its target: dragging right turns the scene right, dragging up
    tilts it toward the viewer (the camera goes down). Distance and target are kept; the
    pitch stays within ``MAX_PITCH_DEG`` of the horizon of ``cam.up``."""
    up = normalize(_vec(cam.up))
    target = _vec(cam.target)
    offset = _vec(cam.position) - target
    dist = float(np.linalg.norm(offset))
    # Yaw about the world up axis (through the target).
    offset = _rotate(offset, up, -math.radians(dx_px * deg_per_px))
    # Pitch about the camera's right axis, clamped so the view never aligns with up.
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, float(np.dot(offset, up)) / dist))))
    wanted = max(-MAX_PITCH_DEG, min(MAX_PITCH_DEG, elevation + dy_px * deg_per_px))
    horizontal = offset - up * float(np.dot(offset, up))
    h_len = float(np.linalg.norm(horizontal))
    if h_len < 1e-12:  # looking straight along up: pick any horizontal direction
        helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        horizontal = normalize(np.cross(up, helper))
    else:
        horizontal = horizontal / h_len
    e = math.radians(wanted)
    offset = dist * (horizontal * math.cos(e) + up * math.sin(e))
    return dataclasses.replace(cam, position=_tuple3(target + offset))


def pan(cam: Camera, dx_px: float, dy_px: float, viewport_height: int) -> Camera:
    """Slide camera and target in the image plane so that the point under the cursor at the
    target's depth follows the cursor (drag right: the scene moves right)."""
    right, up, _ = camera_basis(cam)
    dist = float(np.linalg.norm(_vec(cam.position) - _vec(cam.target)))
    world_per_px = 2.0 * dist * math.tan(math.radians(cam.fov_y_deg) / 2) / max(viewport_height, 1)
    shift = (-dx_px * right + dy_px * up) * world_per_px
    return dataclasses.replace(
        cam,
        position=_tuple3(_vec(cam.position) + shift),
        target=_tuple3(_vec(cam.target) + shift),
    )


def zoom(cam: Camera, steps: float, factor: float = ZOOM_PER_STEP) -> Camera:
    """Move toward the target (``steps`` > 0, wheel up) or away from it; the target stays.

    Each step scales the distance by ``factor``; it stops at the near plane's distance, so
    the target never disappears behind the near plane."""
    target = _vec(cam.target)
    offset = _vec(cam.position) - target
    dist = float(np.linalg.norm(offset))
    new_dist = max(dist * factor ** float(steps), cam.near, MIN_DISTANCE)
    return dataclasses.replace(cam, position=_tuple3(target + offset * (new_dist / dist)))


def frame_distance(radius: float, fov_y_deg: float, aspect: float, margin: float = 1.1) -> float:
    """Distance at which a sphere of ``radius`` fits the narrower of the two fields of view."""
    half_y = math.radians(fov_y_deg) / 2
    half_x = math.atan(math.tan(half_y) * aspect)
    half = min(half_y, half_x)
    return margin * radius / math.sin(half)


def frame_sphere(cam: Camera, center: Iterable[float], radius: float, aspect: float) -> Camera:
    """Look at ``center`` from the current direction, from far enough to see the whole sphere.

    Near and far planes are widened when the sphere would not fit between them (they are
    never narrowed: a user's near/far choice survives framing a small object)."""
    c = _vec(center)
    radius = max(float(radius), 1e-9)
    _, _, forward = camera_basis(cam)
    dist = frame_distance(radius, cam.fov_y_deg, aspect)
    position = c - forward * dist
    near = min(cam.near, max((dist - radius) * 0.5, dist * 1e-4))
    far = max(cam.far, (dist + radius) * 1.5)
    return dataclasses.replace(cam, position=_tuple3(position), target=_tuple3(c), near=near, far=far)


def sphere_of_boxes(boxes: Iterable[np.ndarray]) -> tuple[np.ndarray, float] | None:
    """Bounding sphere (centre, radius) of world AABBs ((2, 3) arrays); None for none."""
    arr = [np.asarray(b, dtype=np.float64) for b in boxes]
    if not arr:
        return None
    lo = np.min([b[0] for b in arr], axis=0)
    hi = np.max([b[1] for b in arr], axis=0)
    center = (lo + hi) / 2
    return center, float(np.linalg.norm(hi - lo) / 2)


def project(points: np.ndarray, cam: Camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Window pixel coordinates (N, 2) (x right, y down) of world points (N, 3), and a mask
    of the points in front of the camera (beyond the near plane)."""
    view, proj = view_proj(cam, width, height)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    clip = np.c_[p, np.ones(len(p))] @ (proj @ view).T
    w = clip[:, 3]
    front = w > cam.near * 0.5
    safe = np.where(front, w, 1.0)
    ndc = clip[:, :2] / safe[:, None]
    xy = np.stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height], axis=1)
    return xy, front
