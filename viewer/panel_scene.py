"""The viewer's Scene panel: the object and light tree, the inspector of the selection
(an object's placement; a light's type, position, colour, intensity, range and cone), the
camera, the ambient light and the background colour.

Every field calls an ``AppState`` method (validated as the scene loader validates a file,
undoable); a drag of a field is one undo step (``merge`` key = the field; ``end_interaction``
when the field is released).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from lightslab.viewer.edit_values import EditError, euler_deg_from_quat, quat_from_euler_deg

__all__ = ["ScenePanel"]


def _f3(v: Any) -> list[float]:
    return [float(x) for x in v]


class ScenePanel:
    """Draws the Scene window each frame for one ``Viewer``."""

    def __init__(self, viewer: Any) -> None:
        self.v = viewer

    def _edit(self, changed: bool, fn: Any, *args: Any, **kwargs: Any) -> None:
        """Apply an edit when a field changed; close the undo step when it is released."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        if changed:
            try:
                fn(*args, **kwargs)
            except EditError as exc:
                self.v.state.log("error", str(exc))
        if imgui.is_item_deactivated():
            self.v.state.end_interaction()

    def _rows(self, imgui, kind: str, items: list, label) -> None:
        """A selectable row per item (``label``: its text), the selected one highlighted; only
        the rows in view are submitted (a list clipper), so a crowd of 1,000 objects costs
        the GUI frame what a screenful does."""
        st = self.v.state
        chosen = st.selection.name if st.selection is not None and st.selection.kind == kind else None
        clipper = imgui.ListClipper()
        clipper.begin(len(items))
        while clipper.step():
            for item in items[clipper.display_start : clipper.display_end]:
                clicked, _ = imgui.selectable(label(item), item.name == chosen)
                if clicked:
                    st.select(kind, item.name)

    def draw(self, pos: tuple[float, float], size: tuple[float, float], place: int) -> None:
        """The window, placed at ``pos`` with ``size`` (pixels) under the ImGui condition
        ``place`` (``Panels.placement``)."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        st = self.v.state
        imgui.set_next_window_pos(ImVec2(*pos), place)
        imgui.set_next_window_size(ImVec2(*size), place)
        imgui.begin("Scene")
        scene = st.scene
        flags = imgui.TreeNodeFlags_.default_open
        if imgui.tree_node_ex(f"Objects ({len(scene.objects)})", flags):
            self._rows(imgui, "object", scene.objects, lambda o: f"{o.name}##obj")
            imgui.tree_pop()
        if imgui.tree_node_ex(f"Lights ({len(scene.lights)})", flags):
            self._rows(imgui, "light", scene.lights, lambda lt: f"{lt.name} ({lt.type})##light")
            if imgui.button("Add point"):
                st.add_light("point")
            imgui.same_line()
            if imgui.button("Add spot"):
                st.add_light("spot")
            imgui.tree_pop()
        imgui.separator()
        if st.selected_object() is not None:
            self._object_inspector(st.selected_object())
        elif st.selected_light() is not None:
            self._light_inspector(st.selected_light())
        else:
            imgui.text_disabled("Click an object or light to select it.")
        if imgui.collapsing_header("Camera"):
            self._camera_fields()
        if imgui.collapsing_header("Ambient and background"):
            amb = scene.ambient
            ch, col = imgui.color_edit3("ambient colour", _f3(amb.color), imgui.ColorEditFlags_.float)
            self._edit(ch, st.set_ambient, color=col, merge="ambient.color")
            ch, val = imgui.drag_float("ambient intensity", float(amb.intensity), 0.005, 0.0, 1e6, "%.3f")
            self._edit(ch, st.set_ambient, intensity=val, merge="ambient.intensity")
            ch, col = imgui.color_edit3("background", _f3(scene.background), imgui.ColorEditFlags_.float)
            self._edit(ch, st.set_background, col, merge="background")
        imgui.end()

    def _animated_note(self, name: str, props: set[str]) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec4, imgui

        st = self.v.state
        keyed = st.animated(name) & props
        if keyed and st.animate:
            imgui.text_colored(
                ImVec4(1.0, 0.75, 0.3, 1.0),
                f"key frames set {', '.join(sorted(keyed))}: untick Timeline > animate to edit them",
            )

    def _object_inspector(self, obj: Any) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        st = self.v.state
        imgui.separator_text(f"object {obj.name}")
        self._animated_note(obj.name, {"translation", "rotation"})
        dist = float(np.linalg.norm(np.subtract(st.scene.camera.position, st.scene.camera.target)))
        speed = max(dist * 0.002, 1e-5)
        ch, t = imgui.drag_float3("translation", _f3(obj.translation), speed, 0.0, 0.0, "%.4f")
        self._edit(ch, st.set_object, obj.name, translation=t, merge=("translation", obj.name))
        ch, e = imgui.drag_float3(
            "rotation (deg)", list(euler_deg_from_quat(obj.rotation)), 0.25, 0.0, 0.0, "%.2f"
        )
        self._edit(ch, st.set_object, obj.name, rotation=quat_from_euler_deg(e), merge=("rotation", obj.name))
        imgui.set_item_tooltip("angles about x, y, z; applied as yaw (y), then pitch (x), then roll (z)")
        ch, s = imgui.drag_float("scale", float(obj.scale), max(obj.scale * 0.002, 1e-6), 1e-6, 1e9, "%.5g")
        self._edit(ch, st.set_object, obj.name, scale=s, merge=("scale", obj.name))
        imgui.text_disabled("quaternion " + ", ".join(f"{c:.4f}" for c in obj.rotation))
        if imgui.button("Frame (F)"):
            self.v.frame_selected()
        imgui.same_line()
        if imgui.button("Delete object"):
            st.remove_object(obj.name)

    def _light_inspector(self, lt: Any) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        st = self.v.state
        imgui.separator_text(f"light {lt.name}")
        self._animated_note(lt.name, {"translation", "color", "intensity", "rotation"})
        kinds = ["point", "spot"]
        ch, idx = imgui.combo("type", kinds.index(lt.type), kinds)
        self._edit(ch, st.set_light, lt.name, type=kinds[idx])
        dist = float(np.linalg.norm(np.subtract(st.scene.camera.position, st.scene.camera.target)))
        ch, p = imgui.drag_float3("position", _f3(lt.position), max(dist * 0.002, 1e-5), 0.0, 0.0, "%.3f")
        self._edit(ch, st.set_light, lt.name, position=p, merge=("position", lt.name))
        ch, c = imgui.color_edit3("colour", _f3(lt.color), imgui.ColorEditFlags_.float)
        self._edit(ch, st.set_light, lt.name, color=c, merge=("color", lt.name))
        ch, i = imgui.drag_float(
            "intensity", float(lt.intensity), max(lt.intensity * 0.005, 0.01), 0.0, 1e9, "%.3f"
        )
        self._edit(ch, st.set_light, lt.name, intensity=i, merge=("intensity", lt.name))
        ch, r = imgui.drag_float(
            "range (0 = unlimited)", float(lt.range), max(dist * 0.005, 1e-4), 0.0, 1e9, "%.3f"
        )
        self._edit(ch, st.set_light, lt.name, range=r, merge=("range", lt.name))
        if lt.type == "spot":
            ch, d = imgui.drag_float3("direction", _f3(lt.direction), 0.005, -1.0, 1.0, "%.3f")
            self._edit(ch, st.set_light, lt.name, direction=d, merge=("direction", lt.name))
            ch, outer = imgui.slider_float("outer cone (deg)", float(lt.outer_cone_deg), 0.5, 90.0, "%.1f")
            self._edit(
                ch,
                st.set_light,
                lt.name,
                outer_cone_deg=outer,
                inner_cone_deg=min(lt.inner_cone_deg, outer),
                merge=("outer", lt.name),
            )
            ch, inner = imgui.slider_float(
                "inner cone (deg)", float(lt.inner_cone_deg), 0.0, float(lt.outer_cone_deg), "%.1f"
            )
            self._edit(ch, st.set_light, lt.name, inner_cone_deg=inner, merge=("inner", lt.name))
        if imgui.button("Duplicate (Ctrl+D)"):
            st.duplicate_light(lt.name)
        imgui.same_line()
        if imgui.button("Delete light"):
            st.remove_light(lt.name)

    def _camera_fields(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        st = self.v.state
        cam = st.scene.camera
        ch, fov = imgui.slider_float("fov y (deg)", float(cam.fov_y_deg), 5.0, 120.0, "%.1f")
        self._edit(
            ch, st.set_camera, dataclasses.replace(cam, fov_y_deg=fov), record=True, merge="camera.fov"
        )
        ch, near = imgui.drag_float("near", float(cam.near), max(cam.near * 0.01, 1e-6), 1e-6, 1e9, "%.4g")
        self._edit(ch, st.set_camera, dataclasses.replace(cam, near=near), record=True, merge="camera.near")
        ch, far = imgui.drag_float("far", float(cam.far), max(cam.far * 0.01, 1e-4), 1e-5, 1e12, "%.4g")
        self._edit(ch, st.set_camera, dataclasses.replace(cam, far=far), record=True, merge="camera.far")
        dist = float(np.linalg.norm(np.subtract(cam.position, cam.target)))
        ch, p = imgui.drag_float3(
            "position##cam", _f3(cam.position), max(dist * 0.002, 1e-5), 0.0, 0.0, "%.3f"
        )
        self._edit(
            ch,
            st.set_camera,
            dataclasses.replace(cam, position=tuple(p)),
            record=True,
            merge="camera.position",
        )
        ch, t = imgui.drag_float3("target##cam", _f3(cam.target), max(dist * 0.002, 1e-5), 0.0, 0.0, "%.3f")
        self._edit(
            ch, st.set_camera, dataclasses.replace(cam, target=tuple(t)), record=True, merge="camera.target"
        )
        if imgui.button("Frame all (H)"):
            self.v.frame_all()
        imgui.same_line()
        if imgui.button("Frame selection (F)"):
            self.v.frame_selected()
