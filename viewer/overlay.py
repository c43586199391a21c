"""Light markers and the selection outline, drawn with ImGui's background draw list.

They are drawn after the 3D view and before the panels, and never into the render targets:
a viewport screenshot (what the renderers produced) has none of them, and they cost no GL
pass. Geometry comes from ``camera_control.project``.
"""

from __future__ import annotations

import numpy as np

from lightslab.core.scene import Scene
from lightslab.viewer.app_state import Selection
from lightslab.viewer.camera_control import project

__all__ = ["box_edges", "draw_overlay"]

_BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]


def box_edges(bounds: np.ndarray, model: np.ndarray) -> np.ndarray:
    """(12, 2, 3) world segments of the box ``bounds`` (object space (2, 3)) under ``model``."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
    world = corners @ model[:3, :3].T + model[:3, 3]
    return np.array([[world[a], world[b]] for a, b in _BOX_EDGES])


def _col(r: int, g: int, b: int, a: int = 255) -> int:
    return (a << 24) | (b << 16) | (g << 8) | r


def draw_overlay(
    draw_list,  # noqa: ANN001 (imgui.ImDrawList)
    scene: Scene,
    width: int,
    height: int,
    selection: Selection | None,
    object_bounds: dict[str, np.ndarray],
) -> None:
    """Markers of every light (a ring; spots get their direction), and the selected object's
    oriented bounding box. ``object_bounds``: object name -> object-space (2, 3) bounds."""
    # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
    from imgui_bundle import ImVec2

    cam = scene.camera
    if selection is not None and selection.kind == "object":
        obj = next((o for o in scene.objects if o.name == selection.name), None)
        if obj is not None and obj.name in object_bounds:
            segs = box_edges(object_bounds[obj.name], obj.model_matrix())
            xy, front = project(segs.reshape(-1, 3), cam, width, height)
            xy, front = xy.reshape(-1, 2, 2), front.reshape(-1, 2)
            for (a, b), ok in zip(xy, front, strict=True):
                if ok.all():
                    draw_list.add_line(ImVec2(*a), ImVec2(*b), _col(255, 200, 40), 1.5)
    if not scene.lights:
        return
    pos = np.array([lt.position for lt in scene.lights], dtype=np.float64)
    xy, front = project(pos, cam, width, height)
    for light, p, ok in zip(scene.lights, xy, front, strict=True):
        if not ok:
            continue
        selected = selection == Selection("light", light.name)
        c = np.clip(np.asarray(light.color, dtype=np.float64), 0, 1)
        col = _col(*(int(40 + 215 * v) for v in c))
        ring = _col(255, 200, 40) if selected else _col(20, 20, 20, 200)
        center = ImVec2(float(p[0]), float(p[1]))
        draw_list.add_circle_filled(center, 6.0, col)
        draw_list.add_circle(center, 8.0, ring, 0, 2.5 if selected else 1.5)
        if light.type == "spot":
            tip = np.asarray(light.position) + 0.4 * np.asarray(light.direction) * _scale(scene)
            t, t_ok = project(tip[None], cam, width, height)
            if t_ok[0]:
                draw_list.add_line(center, ImVec2(float(t[0, 0]), float(t[0, 1])), ring, 1.5)
        draw_list.add_text(ImVec2(center.x + 10, center.y - 7), _col(230, 230, 230), light.name)


def _scale(scene: Scene) -> float:
    cam = scene.camera
    return float(np.linalg.norm(np.subtract(cam.position, cam.target))) * 0.25
