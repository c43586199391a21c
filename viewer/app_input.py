"""The viewer's input (``InputHandling``, a base class of ``app.Viewer``): the mouse drives the
camera (``camera_control``: orbit, pan, zoom) and picking (``picking``: a click selects what
is under the cursor), the gizmo (ImGuizmo) moves or turns the selection, keys run the
shortcuts of docs/VIEWER.md, and "frame" fits the camera to the selection or the scene.

Only input that no panel takes reaches the 3D view: it arrives through an invisible
full-window ImGui window (``viewport_window``), where the overlays and the gizmo draw too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lightslab.core.geometry import matrix_to_quat
from lightslab.core.scene import Scene
from lightslab.viewer import camera_control as cc
from lightslab.viewer.app_state import Selection
from lightslab.viewer.edit_values import EditError
from lightslab.viewer.overlay import draw_overlay

__all__ = ["DRAG_THRESHOLD_PX", "InputHandling"]

DRAG_THRESHOLD_PX = 2.0
"""Mouse travel (|dx| + |dy|, pixels) below which a press and release is a click (picking),
not a drag."""


class InputHandling:
    """Mouse, keys, gizmo, picking and framing of ``Viewer`` (the attributes annotated here
    are set up there)."""

    state: Any
    ui_size: tuple[int, int]
    picker: Any
    meshes: Any
    panels: Any
    object_bounds: dict[str, np.ndarray]
    save_scene: Callable[..., bool]
    reload_shaders: Callable[[], None]
    request_screenshot: Callable[..., None]
    set_renderer: Callable[[str], None]

    def __init__(self) -> None:
        super().__init__()
        self._drag: dict[str, Any] | None = None
        self._gizmo_was_using = False

    @property
    def dragging(self) -> bool:
        """A mouse drag on the 3D view is under way."""
        return self._drag is not None

    def viewport_window(self) -> None:
        """An invisible full-window ImGui window: overlays and the gizmo draw in it, and mouse
        input that no panel takes drives the camera and picking."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        w, h = self.ui_size
        flags = (
            imgui.WindowFlags_.no_decoration
            | imgui.WindowFlags_.no_background
            | imgui.WindowFlags_.no_inputs
            | imgui.WindowFlags_.no_nav
            | imgui.WindowFlags_.no_bring_to_front_on_focus
            | imgui.WindowFlags_.no_saved_settings
            | imgui.WindowFlags_.no_focus_on_appearing
        )
        imgui.set_next_window_pos(ImVec2(0, 0))
        imgui.set_next_window_size(ImVec2(float(w), float(h)))
        imgui.push_style_var(imgui.StyleVar_.window_padding, ImVec2(0, 0))
        imgui.begin("##viewport3d", None, flags)
        imgui.pop_style_var()
        scene = self.state.display_scene()
        vw, vh = self.view_rect()[2:]
        if self.state.view.markers:
            draw_overlay(
                imgui.get_window_draw_list(), scene, vw, vh, self.state.selection, self.object_bounds
            )
        gizmo_busy = self._gizmo(scene, vw, vh)
        self._mouse(scene, vw, vh, gizmo_busy)
        imgui.end()

    def view_rect(self) -> tuple[int, int, int, int]:
        """(x, y, w, h) of the view the camera, picking and gizmo refer to (the left half in
        side-by-side mode), in ImGui's units (``ui_size``), as the mouse's."""
        w, h = self.ui_size
        if self.state.view.compare == "side":
            return (0, 0, max(1, w // 2), h)
        return (0, 0, w, h)

    def _gizmo(self, scene: Scene, vw: int, vh: int) -> bool:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imguizmo

        gizmo = imguizmo.im_guizmo
        st = self.state
        sel = st.selection
        using = False
        if sel is not None and st.view.gizmo != "off":
            item = next(
                (x for x in (scene.objects if sel.kind == "object" else scene.lights) if x.name == sel.name),
                None,
            )
            animated = st.animate and bool(st.animated(sel.name) & {"translation", "rotation"})
            if item is not None and not animated:
                view, proj = cc.view_proj(scene.camera, vw, vh)
                if sel.kind == "object":
                    model = item.model_matrix()
                    op = gizmo.OPERATION.rotate if st.view.gizmo == "rotate" else gizmo.OPERATION.translate
                else:
                    model = np.eye(4)
                    model[:3, 3] = item.position
                    op = gizmo.OPERATION.translate
                gizmo.set_drawlist()
                gizmo.allow_axis_flip(False)  # handles stay where a script (or a user) expects them
                gizmo.set_rect(0.0, 0.0, float(vw), float(vh))
                m16 = gizmo.Matrix16(_col_major(model))
                changed = gizmo.manipulate(
                    gizmo.Matrix16(_col_major(view)),
                    gizmo.Matrix16(_col_major(proj)),
                    op,
                    gizmo.MODE.world,
                    m16,
                )
                if changed:
                    new = np.asarray(m16.values, dtype=np.float64).reshape(4, 4).T
                    try:
                        self._apply_gizmo(sel, item, new, st.view.gizmo == "rotate")
                    except EditError as exc:
                        st.log("error", str(exc))
                using = bool(gizmo.is_using() or gizmo.is_over())
        if self._gizmo_was_using and not using:
            st.end_interaction()
        self._gizmo_was_using = using
        return using

    def _apply_gizmo(self, sel: Selection, item: Any, new: np.ndarray, rotate: bool) -> None:
        """Take only what the gizmo's operation changes, at float64: ImGuizmo works in
        float32, and the untouched parts (and unmoved coordinates) must stay exactly as
        they were, or a saved scene fills with 0.30000001192092896."""
        st = self.state
        merge = ("gizmo", sel.name)
        if sel.kind == "light":
            st.set_light(sel.name, position=_keep_unmoved(item.position, new[:3, 3]), merge=merge)
        elif rotate:
            cols = np.linalg.norm(new[:3, :3], axis=0)

            q = matrix_to_quat(new[:3, :3] / cols)
            st.set_object(sel.name, rotation=_keep_unmoved(item.rotation, q, 1e-6), merge=merge)
        else:
            st.set_object(sel.name, translation=_keep_unmoved(item.translation, new[:3, 3]), merge=merge)

    def _mouse(self, scene: Scene, vw: int, vh: int, gizmo_busy: bool) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        io = imgui.get_io()
        st = self.state
        over_gui = io.want_capture_mouse
        pos = (float(io.mouse_pos.x), float(io.mouse_pos.y))
        if self._drag is None and not over_gui and not gizmo_busy:
            for button in (0, 2, 1):
                if imgui.is_mouse_clicked(button):
                    self._drag = {"button": button, "start": pos, "moved": 0.0, "shift": io.key_shift}
                    break
            if io.mouse_wheel != 0.0 and 0 <= pos[0] < vw:
                st.set_camera(cc.zoom(scene.camera, io.mouse_wheel))
        if self._drag is None:
            return
        d = self._drag
        dx, dy = float(io.mouse_delta.x), float(io.mouse_delta.y)
        if not math.isfinite(dx) or not math.isfinite(dy):
            dx = dy = 0.0
        d["moved"] += abs(dx) + abs(dy)
        if (dx or dy) and d["moved"] > DRAG_THRESHOLD_PX:
            cam = scene.camera
            if d["button"] == 2 or (d["button"] == 0 and d["shift"]):
                st.set_camera(cc.pan(cam, dx, dy, vh))
            elif d["button"] == 0:
                st.set_camera(cc.orbit(cam, dx, dy))
        if not imgui.is_mouse_down(d["button"]):
            if d["button"] == 0 and d["moved"] <= DRAG_THRESHOLD_PX:
                self.pick(*d["start"])
            self._drag = None

    def pick(self, x: float, y: float) -> Selection | None:
        """Select what is under window pixel (x, y) (nothing: clear the selection)."""
        vx, vy, vw, vh = self.view_rect()
        if not (0 <= x - vx < vw and 0 <= y - vy < vh):
            return None
        pid = self.picker.pick(self.state.display_scene(), vw, vh, x - vx, y - vy)
        return self.state.select_pick(pid)

    def handle_keys(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        io = imgui.get_io()
        if io.want_text_input:
            return
        K = imgui.Key
        st = self.state
        ctrl, shift = io.key_ctrl, io.key_shift

        def pressed(k: Any) -> bool:
            return imgui.is_key_pressed(k, False)

        if ctrl:
            if pressed(K.z):
                (st.redo if shift else st.undo)()
            elif pressed(K.y):
                st.redo()
            elif pressed(K.d):
                if (lt := st.selected_light()) is not None:
                    st.duplicate_light(lt.name)
            elif pressed(K.s):
                if shift or st.path is None:
                    self.panels.open_path_popup("save")
                else:
                    self.save_scene(st.path)
            elif pressed(K.o):
                self.panels.open_path_popup("open")
            elif pressed(K.f12):
                self.request_screenshot(None, gui=True)
            return
        if pressed(K.f):
            self.frame_all() if shift else self.frame_selected()
        elif pressed(K.h) or pressed(K.home):
            self.frame_all()
        elif pressed(K.delete):
            st.delete_selection()
        elif pressed(K.escape):
            st.select(None)
        elif pressed(K.space):
            st.toggle_play()
        elif pressed(K.w):
            st.view.gizmo = "translate"
        elif pressed(K.e):
            st.view.gizmo = "rotate"
        elif pressed(K.q):
            st.view.gizmo = "off"
        elif pressed(K.f12) or pressed(K.p):
            self.request_screenshot(None, gui=False)
        elif pressed(K.f1):
            st.view.panels = not st.view.panels
        elif pressed(K.f5):
            self.reload_shaders()
        else:
            for key, name in ((K._1, "lightfield"), (K._2, "raster"), (K._3, "exact")):
                if pressed(key):
                    self.set_renderer(name)

    def _world_boxes(self, scene: Scene, names: set[str] | None = None) -> list[np.ndarray]:
        out = []
        for obj in scene.objects:
            if names is not None and obj.name not in names:
                continue
            gpu = self.meshes.for_object(obj)
            out.append(gpu.world_bounds(obj.model_matrix()))
        return out

    def frame_all(self) -> None:
        scene = self.state.display_scene()
        sphere = cc.sphere_of_boxes(self._world_boxes(scene))
        if sphere is not None:
            self._frame(sphere)

    def frame_selected(self) -> None:
        st = self.state
        scene = st.display_scene()
        sel = st.selection
        if sel is None:
            self.frame_all()
            return
        if sel.kind == "object":
            sphere = cc.sphere_of_boxes(self._world_boxes(scene, {sel.name}))
        else:
            lt = next(x for x in scene.lights if x.name == sel.name)
            dist = float(np.linalg.norm(np.subtract(scene.camera.position, scene.camera.target)))
            sphere = (np.asarray(lt.position, dtype=np.float64), 0.15 * dist)
        if sphere is not None:
            self._frame(sphere)

    def _frame(self, sphere: tuple[np.ndarray, float]) -> None:
        _, _, vw, vh = self.view_rect()
        self.state.set_camera(cc.frame_sphere(self.state.scene.camera, sphere[0], sphere[1], vw / vh))


def _keep_unmoved(old: Sequence[float], new: Sequence[float], tol: float = 1e-5) -> tuple[float, ...]:
    """``new`` with the components that moved less than float32 noise set back to ``old``."""
    out = []
    for a, b in zip(old, new, strict=True):
        a, b = float(a), float(b)
        out.append(a if abs(a - b) <= tol * max(1.0, abs(a)) else b)
    return tuple(out)


def _col_major(m: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(m, dtype=np.float64).T.reshape(16)]
