"""The viewer's ImGui panels: menu bar, the Scene panel (tree, inspector, camera, ambient:
``panel_scene``), render mode, stats, timeline, messages, the status line and the path prompt.

Panels never change the scene themselves: every field calls an ``AppState`` method (validated,
undoable) or a ``Viewer`` action. A drag of a field is one undo step (``merge`` key = the
field; ``end_interaction`` when the field is released).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lightslab.viewer.panel_scene import ScenePanel
from lightslab.viewer.view_settings import COMPARE_MODES, DEBUG_OUTPUTS, RENDERERS

__all__ = ["Panels"]

LEFT_W = 290.0
RIGHT_W = 300.0
TIMELINE_H = 64.0
LAYOUT_PREF = "panels_placed_for"
"""The user preference (hello_imgui's, in the viewer's ini) that holds the layout key the
saved panel layout was placed for (``Panels.placement``)."""
MENU_H = 22.0
_RENDERER_LABELS = {"lightfield": "light field", "raster": "raster", "exact": "exact (ray traced)"}
_COMPARE_LABELS = {"off": "single view", "split": "split slider", "side": "side by side"}


MESH_SWITCHES = (
    (
        "mesh_closeups",
        "meshes for close-ups",
        "Objects whose field texels span more than 2 pixels dissolve into their meshes\n"
        "(lighting stays the fields'); debug output 'mesh' tints them.",
    ),
    (
        "mesh_thin_parts",
        "meshes for thin parts",
        "Objects whose wires or legs are thinner than a texel of their fields are drawn\n"
        "as their meshes at every distance, so thin parts never vanish.",
    ),
    (
        "mesh_shadows",
        "their shadows from their meshes",
        "Objects drawn as their meshes cast their shadows through shadow maps of the\n"
        "lights (sharp wires, gear teeth); off: from their fields.",
    ),
)
"""The light field's close-up switches: view setting, checkbox label, tooltip."""

FIELD_MAP_MODES = (("auto", "auto"), ("on", "shadow maps"), ("off", "shadow volumes"))
"""The choices of shadows between objects: ``LightFieldOptions.field_maps``, label."""


class Panels:
    """Draws every panel each frame for one ``Viewer``."""

    def __init__(self, viewer: Any) -> None:
        self.v = viewer
        self.scene_panel = ScenePanel(viewer)
        self._popup: str | None = None
        self._popup_open_pending = False
        self._path_text = ""
        self._show_messages = False
        self._seen_messages = 0
        self._saved_layout: str | None = None
        """The layout key (``_layout_key``) the saved layout (the viewer's ini) was placed for:
        a window not placed since the viewer opened keeps its saved place where the key is
        the window's now."""
        self._placed: dict[str, str] = {}
        """Per docked window, the layout key it was last placed for."""

    # ------------------------------------------------------------------ helpers
    def open_path_popup(self, what: str) -> None:
        """Ask for a path: "open" (scene), "bundle", "save" (scene as), "screenshot"."""
        st = self.v.state
        self._popup = what
        self._popup_open_pending = True
        if what == "save":
            self._path_text = str(st.path) if st.path is not None else "scene.toml"
        elif what == "screenshot":
            self._path_text = "screenshot.png"
        else:
            self._path_text = ""

    def _layout_key(self) -> str:
        """What the docked panels' places follow: the window's size, and whether the scene has
        a timeline."""
        w, h = self.v.ui_size
        return f"{w}x{h}" + (" timeline" if self.v.state.scene.animation else "")

    def placement(self, window: str) -> int:
        """The ImGui condition that places the docked ``window`` this frame: always where the
        window's size (or the timeline) differs from what it was placed for, since the viewer
        opened or in the saved layout (``LAYOUT_PREF``), so that no panel is left off the
        window or over another; else on first use alone, so that the user's moves stay."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import hello_imgui, imgui

        if self._saved_layout is None:
            self._saved_layout = hello_imgui.load_user_pref(LAYOUT_PREF)
        key = self._layout_key()
        if self._placed.get(window, self._saved_layout) == key:
            return imgui.Cond_.first_use_ever
        if key not in self._placed.values():
            hello_imgui.save_user_pref(LAYOUT_PREF, key)
        self._placed[window] = key
        return imgui.Cond_.always

    def _panel_height(self) -> float:
        h = self.v.ui_size[1]
        return h - MENU_H - (TIMELINE_H if self.v.state.scene.animation else 0.0)

    # ------------------------------------------------------------------ frame
    def draw(self) -> None:
        self._menu_bar()
        self.scene_panel.draw((0.0, MENU_H), (LEFT_W, self._panel_height()), self.placement("Scene"))
        self._render_window()
        self._timeline_window()
        self._messages_window()
        self._status()
        self._path_popup()

    def draw_minimal(self) -> None:
        """Panels hidden (F1): only the status line and a pending path prompt."""
        self._status()
        self._path_popup()

    # ------------------------------------------------------------------ menu bar
    def _menu_bar(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        v, st = self.v, self.v.state
        if not imgui.begin_main_menu_bar():
            return
        if imgui.begin_menu("File"):
            if imgui.menu_item_simple("Open scene...", "Ctrl+O"):
                self.open_path_popup("open")
            if imgui.menu_item_simple("Open demo scene"):
                v.open_scene("@demo")
            if imgui.begin_menu("Open recent", bool(v.recent.items)):
                for p in list(v.recent.items):
                    if imgui.menu_item_simple(p):
                        v.open_scene(p)
                imgui.separator()
                if imgui.menu_item_simple("Clear list"):
                    for p in list(v.recent.items):
                        v.recent.remove(p)
                imgui.end_menu()
            if imgui.menu_item_simple("Open bundle..."):
                self.open_path_popup("bundle")
            imgui.separator()
            if imgui.menu_item_simple("Save", "Ctrl+S", False, st.path is not None):
                v.save_scene(st.path)
            if imgui.menu_item_simple("Save as...", "Ctrl+Shift+S"):
                self.open_path_popup("save")
            imgui.separator()
            if imgui.menu_item_simple("Screenshot (3D view)", "F12"):
                v.request_screenshot(None, gui=False)
            if imgui.menu_item_simple("Screenshot with panels", "Ctrl+F12"):
                v.request_screenshot(None, gui=True)
            if imgui.menu_item_simple("Screenshot as..."):
                self.open_path_popup("screenshot")
            imgui.separator()
            if imgui.menu_item_simple("Reload shaders", "F5"):
                v.reload_shaders()
            if imgui.menu_item_simple("Quit"):
                v.quit()
            imgui.end_menu()
        if imgui.begin_menu("Edit"):
            if imgui.menu_item_simple(
                f"Undo {st.undo_label or ''}", "Ctrl+Z", False, st.undo_label is not None
            ):
                st.undo()
            if imgui.menu_item_simple(
                f"Redo {st.redo_label or ''}", "Ctrl+Y", False, st.redo_label is not None
            ):
                st.redo()
            imgui.separator()
            if imgui.menu_item_simple("Add point light"):
                st.add_light("point")
            if imgui.menu_item_simple("Add spot light"):
                st.add_light("spot")
            light = st.selected_light()
            if imgui.menu_item_simple("Duplicate light", "Ctrl+D", False, light is not None):
                st.duplicate_light(light.name)
            if imgui.menu_item_simple("Delete selection", "Delete", False, st.selection is not None):
                st.delete_selection()
            imgui.end_menu()
        if imgui.begin_menu("View"):
            if imgui.menu_item_simple("Frame all", "H"):
                v.frame_all()
            if imgui.menu_item_simple("Frame selection", "F"):
                v.frame_selected()
            imgui.separator()
            for i, name in enumerate(RENDERERS):
                enabled = name != "lightfield" or v.lf is not None
                if imgui.menu_item_simple(
                    _RENDERER_LABELS[name], str(i + 1), st.view.renderer == name, enabled
                ):
                    v.set_renderer(name)
            imgui.separator()
            _, st.view.markers = imgui.menu_item("Light markers", "", st.view.markers)
            _, st.view.panels = imgui.menu_item("Panels", "F1", st.view.panels)
            for mode, key in (("translate", "W"), ("rotate", "E"), ("off", "Q")):
                if imgui.menu_item_simple(f"Gizmo: {mode}", key, st.view.gizmo == mode):
                    st.view.gizmo = mode
            imgui.end_menu()
        title = (st.path.name if st.path is not None else (v.spec or "scene")) + (" *" if st.dirty else "")
        imgui.same_line(imgui.get_window_width() - imgui.calc_text_size(title).x - 12)
        imgui.text_disabled(title)
        imgui.end_main_menu_bar()

    # ------------------------------------------------------------------ render + stats
    def _render_window(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, ImVec4, imgui

        v, st = self.v, self.v.state
        view = st.view
        w = v.ui_size[0]
        place = self.placement("Render")
        imgui.set_next_window_pos(ImVec2(w - RIGHT_W, MENU_H), place)
        imgui.set_next_window_size(ImVec2(RIGHT_W, self._panel_height()), place)
        imgui.begin("Render")
        imgui.separator_text("renderer")
        for i, name in enumerate(RENDERERS):
            disabled = name == "lightfield" and v.lf is None
            imgui.begin_disabled(disabled)
            if imgui.radio_button(f"{_RENDERER_LABELS[name]} ({i + 1})", view.renderer == name):
                v.set_renderer(name)
            imgui.end_disabled()
            if disabled:
                imgui.set_item_tooltip(v.lf_error or "no bundle")
        if v.lf is None:
            imgui.text_colored(ImVec4(1.0, 0.5, 0.4, 1.0), "no light fields for this scene")
            if imgui.button("Bake now (blocks the window)"):
                v.bake_now()
        modes = list(COMPARE_MODES)
        ch, idx = imgui.combo("compare", modes.index(view.compare), [_COMPARE_LABELS[m] for m in modes])
        if ch:
            view.compare = modes[idx]
            st.view_changed()
        if view.compare != "off":
            names = list(RENDERERS)
            ch, idx = imgui.combo(
                "with", names.index(view.compare_renderer), [_RENDERER_LABELS[n] for n in names]
            )
            if ch:
                view.compare_renderer = names[idx]
                st.view_changed()
            if view.compare == "split":
                ch, view.split = imgui.slider_float("split", float(view.split), 0.0, 1.0, "%.2f")
        if view.renderer == "lightfield":
            labels = ["shaded"] + [str(d) for d in DEBUG_OUTPUTS[1:]]
            ch, idx = imgui.combo("debug output", DEBUG_OUTPUTS.index(view.debug), labels)
            if ch:
                view.debug = DEBUG_OUTPUTS[idx]
                st.view_changed()
            if view.debug == "shadow" and st.scene.lights:
                ch, view.debug_light = imgui.slider_int(
                    "light", int(view.debug_light), 0, len(st.scene.lights) - 1
                )
                if ch:
                    st.view_changed()
            for attr, label, tip in MESH_SWITCHES:
                ch, value = imgui.checkbox(label, bool(getattr(view, attr)))
                if ch:
                    setattr(view, attr, value)
                    st.view_changed()
                if imgui.is_item_hovered():
                    imgui.set_tooltip(tip)
            modes = [m for m, _ in FIELD_MAP_MODES]
            ch, idx = imgui.combo(
                "shadows between objects", modes.index(view.field_maps), [lb for _, lb in FIELD_MAP_MODES]
            )
            if ch:
                view.field_maps = modes[idx]
                st.view_changed()
            if imgui.is_item_hovered():
                imgui.set_tooltip(
                    "shadow maps: each light's map of the fields, a cost per pixel (crowds);\n"
                    "shadow volumes: per (light, occluder) pair, softer; auto: maps for many pairs."
                )
            ch, cap = imgui.input_float("maps' MiB", float(view.field_map_mib), 16.0, 64.0, "%.0f")
            if ch:
                view.field_map_mib = max(0.0, cap)
                st.view_changed()
            if imgui.is_item_hovered():
                imgui.set_tooltip(
                    "GPU memory the lights' shadow maps may take (0: what the lights need,\n"
                    "48 MiB to 16 lights, 3 MiB more a light); under it their faces shrink.\n"
                    "The stats panel shows what they take."
                )
        ch, view.render_scale = imgui.slider_float("resolution", float(view.render_scale), 0.1, 1.0, "%.2f")
        ch2, view.adaptive = imgui.checkbox("lower it while moving", view.adaptive)
        if ch or ch2:
            st.view_changed()
        imgui.separator_text("error heat map")
        if imgui.button("Compute vs exact"):
            v.compute_heat_map()
        if v.heat is not None:
            imgui.same_line()
            ch, view.heat_map = imgui.checkbox("show", view.heat_map)
            fresh = v.heat["key"] == v.slots["a"].key
            imgui.text(f"mean FLIP {v.heat['mean']:.4f} ({v.heat['label']})" + ("" if fresh else " (stale)"))
        self._stats()
        imgui.end()

    def _stats(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        v = self.v
        imgui.separator_text("stats")
        s = v.stats()
        times = np.asarray(list(v.frame_times), dtype=np.float32) * 1000.0
        if s["frame_ms"] is not None:
            imgui.text(f"frame {s['frame_ms']:.1f} ms   {s['fps']:.1f} fps")
        if len(times):
            imgui.plot_lines(
                "##frametimes",
                times,
                overlay_text=f"frame time (ms), max {times.max():.0f}",
                scale_min=0.0,
                graph_size=ImVec2(RIGHT_W - 24, 60),
            )
        if s["render_ms"] is not None:
            gpu = f", timer query {s['gpu_ms']:.1f} ms" if s["gpu_ms"] is not None else ""
            imgui.text(f"render {s['render_ms']:.1f} ms (GPU-synchronous{gpu})")
        imgui.text(f"render size {s['size'][0]} x {s['size'][1]}")
        imgui.text(f"light fields on the GPU: {s['field_bytes'] / 2**20:.1f} MiB")
        if s.get("gpu_bytes") is not None:
            imgui.text(f"GPU memory in all: {s['gpu_bytes'] / 2**20:.1f} MiB")
            if s.get("field_map_bytes"):
                imgui.text(f"of it the lights' shadow maps: {s['field_map_bytes'] / 2**20:.1f} MiB")
        imgui.text(f"rays/frame: {s['eye_rays']:,} eye + {s['shadow_rays']:,} shadow")
        if v.ctx is not None:
            imgui.text_disabled(str(v.ctx.info.get("GL_RENDERER", "")))

    # ------------------------------------------------------------------ timeline
    def _timeline_window(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        v, st = self.v, self.v.state
        w, h = v.ui_size
        if not st.scene.animation:
            return
        place = self.placement("Timeline")
        imgui.set_next_window_pos(ImVec2(0, h - TIMELINE_H), place)
        imgui.set_next_window_size(ImVec2(w, TIMELINE_H), place)
        imgui.begin("Timeline")
        if imgui.button("Pause" if st.playing else "Play", ImVec2(60, 0)):
            st.toggle_play()
        imgui.same_line()
        imgui.set_next_item_width(max(w - 520, 100))
        ch, t = imgui.slider_float("##time", float(st.time), 0.0, float(st.duration), "%.3f s")
        if ch:
            st.playing = False
            st.set_time(t)
        imgui.same_line()
        imgui.set_next_item_width(90)
        _, st.speed = imgui.drag_float("speed", float(st.speed), 0.01, 0.0, 10.0, "%.2fx")
        imgui.same_line()
        _, st.loop = imgui.checkbox("loop", st.loop)
        imgui.same_line()
        ch, st.animate = imgui.checkbox("animate", st.animate)
        if ch:
            st.view_changed()
        imgui.end()

    # ------------------------------------------------------------------ messages, status
    def _messages_window(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, ImVec4, imgui

        st = self.v.state
        if len(st.messages) > self._seen_messages:
            if any(m.level in ("error", "warning") for m in st.messages[self._seen_messages :]):
                self._show_messages = True
            self._seen_messages = len(st.messages)
        if not st.messages or not self._show_messages:
            return
        w, h = self.v.ui_size
        bottom = h - (TIMELINE_H if st.scene.animation else 0)
        place = self.placement("Messages")
        imgui.set_next_window_pos(ImVec2(LEFT_W + 10, bottom - 120), place)
        imgui.set_next_window_size(ImVec2(max(w - LEFT_W - RIGHT_W - 20, 200), 110), place)
        _, keep = imgui.begin("Messages", True)
        colors = {"error": ImVec4(1.0, 0.45, 0.4, 1.0), "warning": ImVec4(1.0, 0.8, 0.3, 1.0)}
        for m in st.messages[-12:][::-1]:
            imgui.push_text_wrap_pos(0.0)
            imgui.text_colored(colors.get(m.level, ImVec4(0.8, 0.8, 0.8, 1.0)), f"[{m.level}] {m.text}")
            imgui.pop_text_wrap_pos()
        if imgui.button("Clear"):
            st.messages.clear()
            self._seen_messages = 0
        imgui.end()
        if keep is False:
            self._show_messages = False

    def _status(self) -> None:
        """One line over the 3D view: progressive exact renders, reduced scale, shader errors."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        v = self.v
        parts = []
        for name, slot in v.slots.items():
            if name == "b" and v.state.view.compare == "off":
                continue
            if slot.renderer == "exact":
                if slot.image_key != slot.key or slot.image_divisor != 1:
                    div = slot.image_divisor
                    parts.append(
                        "exact: rendering..." + (f" (showing 1/{div} resolution)" if div > 1 else "")
                    )
        front = v.slots["a"].front
        if front is not None and v.slots["a"].renderer != "exact":
            full = v.slot_rects()["a"][2]  # (pixels, as the target's)
            if front.size[0] < full:
                parts.append(f"resolution {100 * front.size[0] / full:.0f} %")
        if v.shader_error:
            parts.append("shader error: showing the last good frame (see Messages)")
        if not parts:
            return
        text = "   ".join(parts)
        dl = imgui.get_foreground_draw_list()
        size = imgui.calc_text_size(text)
        x = (v.ui_size[0] - size.x) / 2
        y = MENU_H + 8
        dl.add_rect_filled(ImVec2(x - 6, y - 3), ImVec2(x + size.x + 6, y + size.y + 3), 0xB0000000)
        dl.add_text(ImVec2(x, y), 0xFF40D0FF, text)

    def _path_popup(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import ImVec2, imgui

        if self._popup is None:
            return
        title = {
            "open": "Open scene",
            "bundle": "Open bundle",
            "save": "Save scene as",
            "screenshot": "Screenshot as",
        }[self._popup]
        if self._popup_open_pending:
            imgui.open_popup("path##io")
            self._popup_open_pending = False
        imgui.set_next_window_size(ImVec2(520, 0))
        opened, _ = imgui.begin_popup_modal("path##io", None, imgui.WindowFlags_.always_auto_resize)
        if not opened:
            self._popup = None
            return
        imgui.text(title)
        if imgui.is_window_appearing():
            imgui.set_keyboard_focus_here()
        imgui.set_next_item_width(500)
        entered, self._path_text = imgui.input_text(
            "##path", self._path_text, imgui.InputTextFlags_.enter_returns_true
        )
        ok = imgui.button("OK") or entered
        imgui.same_line()
        cancel = imgui.button("Cancel")
        if ok and self._path_text.strip():
            path, what = self._path_text.strip(), self._popup
            if what == "open":
                self.v.open_scene(path)
            elif what == "bundle":
                self.v.open_bundle(path)
            elif what == "save":
                self.v.save_scene(path)
            else:
                self.v.request_screenshot(path, gui=False)
            cancel = True
        if cancel:
            imgui.close_current_popup()
            self._popup = None
        imgui.end_popup()
