"""The desktop viewer (``lightslab view``, ``lightslab demo``): one window, the project's own
renderers, ImGui panels that edit the scene.

Window and GUI come from imgui-bundle's runner (Hello ImGui on its bundled GLFW); a moderngl
context is attached to the runner's GL context in ``post_init``. Each frame:

1. ``pre_new_frame``: scripted input (tests, benchmarks) is injected into ImGui's input queue,
   exactly where the GLFW backend puts real events, and the cursor is warped there.
2. ``show_gui``: mouse and keys drive the camera (``camera_control``), picking
   (``picking``), the gizmo (ImGuizmo); the panels (``panels``) edit ``app_state``.
3. ``custom_background``: the same ``render_to`` the headless path calls draws the scene into
   a float render target; ``blit.frag`` shows it on the window with the sRGB encode of
   SCENE.md §2 (split slider, side by side, heat map). A frame whose inputs did not change
   is not rendered again, only shown.
4. ``before_swap``: a screenshot with the panels, if one was asked for.

The exact renderer runs in a worker thread, progressively (``background``). Errors (a bad
scene, a bundle that does not match, a shader that does not compile) go to the message panel
and the last good state stays on screen.
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle import check_bundle_against_scene, read_bundle, write_bundle
from lightslab.bake.cache import bundle_for_scene, cached_bundle, default_bundle_path
from lightslab.core.demo import DEMO, load_any_scene, load_demo_scene
from lightslab.core.errors import BundleError, GLUnavailableError, LightslabError
from lightslab.core.geometry import matrix_to_quat
from lightslab.core.scene import Scene
from lightslab.core.scene_load import find_assets_dir, save_scene
from lightslab.gl.context import gl_description, headless_context, window_context
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.shaders import ShaderCache, shader_folder
from lightslab.image.imageio import write_image
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.viewer import camera_control as cc
from lightslab.viewer.app_render import IDLE_REFINE_SECONDS, FrameDrawing, Slot
from lightslab.viewer.app_state import AppState, EditError, RecentFiles, Selection
from lightslab.viewer.background import ExactWorker
from lightslab.viewer.overlay import draw_overlay
from lightslab.viewer.panels import Panels
from lightslab.viewer.picking import Picker
from lightslab.viewer.scripting import SCRIPT_ENV, ScriptDriver, imgui_key, read_script

__all__ = ["ViewerOptions", "Viewer", "has_display", "run_demo", "run_viewer"]

SHADER_POLL_SECONDS = 1.0
"""How often the shader folder is checked for edits (hot reload during development)."""


def has_display() -> bool:
    """Whether a window can be opened (an X11 or Wayland display is named)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@dataclass
class ViewerOptions:
    """How ``run_viewer`` runs: window size, scripted input for tests and benchmarks."""

    size: tuple[int, int] = (1280, 720)
    """Window size in screen pixels."""
    script: Sequence[dict] | None = None
    """Scripted actions, applied frame by frame (see ``ScriptDriver``)."""
    exit_after_frames: int | None = None
    """Close the window after this many frames (None: when the user closes it)."""
    fixed_dt: float | None = None
    """Advance the animation by this many seconds per frame instead of wall time."""
    play: bool = False
    """Start playing the animation."""
    stats_out: str | None = None
    """Write the per-frame timings as JSON here on exit (``bench/viewer_fps.py``)."""
    recent: RecentFiles | None = None
    """Recent-files list (default: the user's, in ``$XDG_CONFIG_HOME/lightslab``)."""
    view: dict[str, Any] = field(default_factory=dict)
    """Initial ``ViewSettings`` values, e.g. {"adaptive": False}."""
    title: str = "lightslab"


# ============================================================================ the viewer


class Viewer(FrameDrawing):
    """The running viewer: state, renderers, input handling, panels. One per window (the
    drawing itself is ``app_render.FrameDrawing``)."""

    def __init__(
        self,
        scene: Scene,
        *,
        spec: str | None = None,
        bundle: Any = None,
        bundle_error: str | None = None,
        options: ViewerOptions | None = None,
    ) -> None:
        self.options = options or ViewerOptions()
        self.spec = spec
        self.state = AppState(scene, None if spec == "@demo" else scene.path)
        for k, v in self.options.view.items():
            if not hasattr(self.state.view, k):
                raise LightslabError(f"unknown view setting {k!r}")
            setattr(self.state.view, k, v)
        self.state.playing = bool(self.options.play and scene.animation)
        self.bundle = bundle
        self.recent = self.options.recent if self.options.recent is not None else RecentFiles()
        if scene.path is not None and spec != "@demo":
            self.recent.add(scene.path)
        if bundle_error:
            self.state.log("error", bundle_error)
        self.script = ScriptDriver(self.options.script) if self.options.script else None
        self.frame = 0
        self.internal_errors: list[str] = []
        # GL side, made in post_init
        self.ctx: Any = None
        self.lf: Any = None
        self.lf_error: str | None = bundle_error
        self.raster: Any = None
        self.picker: Any = None
        self.meshes: Any = None
        self.shaders: Any = None
        self.slots = {"a": Slot(), "b": Slot()}
        self.heat: dict[str, Any] | None = None
        self.worker: Any = None
        self._blit_vao: Any = None
        self._blit_prog: Any = None
        self._object_bounds: dict[str, np.ndarray] = {}
        # per-frame bookkeeping
        self.frame_times: deque[float] = deque(maxlen=240)
        self.render_times: deque[float] = deque(maxlen=240)
        self.gpu_times: deque[float] = deque(maxlen=240)
        self.frame_log: list[dict] = []
        self._last_frame_t: float | None = None
        self._rendered_this_frame: dict[str, Any] = {}
        self._drag: dict[str, Any] | None = None
        self._gizmo_was_using = False
        self._pending_screens: list[tuple[str, bool]] = []
        self._pending_calls: list[tuple] = []
        self._wait_exact: int | None = None
        self._wait_kind = "wait_exact"
        self._shader_stamp: tuple = ()
        self._shader_checked = 0.0
        self._shader_blocked: tuple | None = None
        self.shader_error: str | None = None
        self._dyn_scale = 1.0
        self._gui_seconds = 0.0
        self._last_change = time.perf_counter()
        self._last_version: object = None
        self.panels: Any = None
        self.fb_size = self.options.size

    # ------------------------------------------------------------------ errors
    def _guard(self, fn: Callable[[], None], where: str) -> Callable[[], None]:
        """Callbacks never raise into the runner: errors go to the message panel."""

        def wrapped() -> None:
            try:
                fn()
            except LightslabError as exc:
                self.state.log("error", str(exc))
            except Exception as exc:  # an internal error: keep the window alive, say so
                text = f"internal error in {where}: {type(exc).__name__}: {exc}"
                traceback.print_exc()
                self.internal_errors.append(text)
                self.state.log("error", text)

        return wrapped

    # ------------------------------------------------------------------ GL setup
    def post_init(self) -> None:

        self.ctx = window_context()
        self.shaders = ShaderCache(self.ctx)
        self.meshes = GpuMeshCache(self.ctx)
        self.raster = RasterRenderer(self.ctx, meshes=self.meshes, shaders=self.shaders)
        self.picker = Picker(self.ctx, self.meshes, self.shaders)
        self._blit_vao = None
        self._load_meshes(self.state.scene)
        if self.bundle is not None:
            self._attach_bundle(self.bundle, self.state.scene)
        if self.lf is None and self.state.view.renderer == "lightfield":
            self.state.view.renderer = "raster"

        self.worker = ExactWorker()

        self.panels = Panels(self)
        self._shader_stamp = self._shader_signature()
        print(
            f"viewer: GL {self.ctx.info.get('GL_RENDERER')} ({self.ctx.info.get('GL_VERSION')})",
            file=sys.stderr,
        )

    def _load_meshes(self, scene: Scene) -> dict[str, str]:
        """Upload every object's mesh (picking, raster, outlines); name -> content hash."""
        hashes = {}
        for obj in scene.objects:
            gpu = self.meshes.for_object(obj)
            hashes[obj.name] = gpu.content_hash
            self._object_bounds[obj.name] = gpu.bounds
        return hashes

    def _attach_bundle(self, bundle: Any, scene: Scene) -> bool:
        """Use ``bundle`` for the light-field renderer if it fits ``scene``; else say why and
        keep what was there."""

        try:
            hashes = self._load_meshes(scene)
            notes = check_bundle_against_scene(bundle, scene, hashes)
            lf = LightFieldRenderer(self.ctx, bundle, scene, options=LightFieldOptions())
        except LightslabError as exc:
            self.state.log("error", f"light fields unavailable: {exc}")
            self.lf_error = str(exc)
            return False
        for n in notes:
            self.state.log("info", n)
        if self.lf is not None:
            self.lf.release()
        self.lf, self.bundle, self.lf_error = lf, bundle, None
        return True

    def before_exit(self) -> None:
        if self.worker is not None:
            self.worker.close()
        for slot in self.slots.values():
            slot.release()
        if self.heat is not None and self.heat.get("texture") is not None:
            self.heat["texture"].release()
        for r in (self.lf, self.raster, self.picker):
            if r is not None:
                r.release()
        if self._blit_vao is not None:
            self._blit_vao.release()
        if self.meshes is not None:
            self.meshes.release()
        if self.shaders is not None:
            self.shaders.release()
        if self.options.stats_out:
            self._write_stats(self.options.stats_out)

    # ------------------------------------------------------------------ per frame: input
    def pre_new_frame(self) -> None:
        if self.script is None:
            return
        from imgui_bundle import imgui

        io = imgui.get_io()
        if self._wait_exact is not None:
            return  # the script pauses until the background work is done
        for ev in self.script.next_frame():
            kind = ev[0]
            if kind == "pos":
                self._warp(ev[1], ev[2])
                io.add_mouse_pos_event(float(ev[1]), float(ev[2]))
            elif kind == "button":
                io.add_mouse_button_event(int(ev[1]), bool(ev[2]))
            elif kind == "wheel":
                io.add_mouse_wheel_event(0.0, float(ev[1]))
            elif kind == "key":
                io.add_key_event(imgui_key(ev[1]), bool(ev[2]))
            elif kind in ("wait_exact", "wait_idle"):
                self._wait_exact = ev[1]
                self._wait_kind = kind
            else:
                self._pending_calls.append(ev)

    @staticmethod
    def _warp(x: float, y: float) -> None:
        """Move the real cursor too: GLFW's backend polls it and would override the event."""
        try:
            import glfw
            from imgui_bundle.glfw_utils import glfw_window_hello_imgui

            glfw.set_cursor_pos(glfw_window_hello_imgui(), float(x), float(y))
        except Exception:  # no GLFW window (another backend): the event alone must do
            pass

    def show_gui(self) -> None:
        t0 = time.perf_counter()
        try:
            self._show_gui()
        finally:
            self._gui_seconds = time.perf_counter() - t0

    def _show_gui(self) -> None:
        from imgui_bundle import imgui, imguizmo

        gizmo = imguizmo.im_guizmo
        io = imgui.get_io()
        scale = io.display_framebuffer_scale
        self.fb_size = (
            max(1, int(round(io.display_size.x * scale.x))),
            max(1, int(round(io.display_size.y * scale.y))),
        )
        gizmo.begin_frame()
        self._run_script_calls()
        dt = self.options.fixed_dt if self.options.fixed_dt is not None else io.delta_time
        self.state.tick(dt)
        self._poll_worker()
        self._poll_shaders()
        self._viewport_window()
        if self.state.view.panels:
            self.panels.draw()
        else:
            self.panels.draw_minimal()
        self._handle_keys()
        self._update_idling()

    def _run_script_calls(self) -> None:
        calls, self._pending_calls = self._pending_calls, []
        for ev in calls:
            a = ev[1]
            try:
                if "edit" in a:
                    getattr(self.state, a["edit"])(*a.get("args", []), **a.get("kwargs", {}))
                elif "view" in a:
                    for k, v in a["view"].items():
                        setattr(self.state.view, k, v)
                    self.state.view_changed()
                elif "call" in a:
                    a["call"](self)
                elif "screenshot" in a:
                    self.request_screenshot(a["screenshot"], gui=bool(a.get("gui", False)))
                elif "save_scene" in a:
                    self.save_scene(a["save_scene"])
                elif "open_scene" in a:
                    self.open_scene(str(a["open_scene"]))
                elif "open_bundle" in a:
                    self.open_bundle(str(a["open_bundle"]))
                elif "heat_map" in a:
                    self.compute_heat_map()
                elif "dump_state" in a:
                    self.dump_state(a["dump_state"])
                elif "exit" in a:
                    self.quit()
                else:
                    raise LightslabError(f"unknown script action {a!r}")
            except EditError as exc:
                self.state.log("error", str(exc))
                self.internal_errors.append(f"script edit failed: {exc}")

    def _viewport_window(self) -> None:
        """An invisible full-window ImGui window: overlays and the gizmo draw in it, and mouse
        input that no panel takes drives the camera and picking."""
        from imgui_bundle import ImVec2, imgui

        w, h = self.fb_size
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
                imgui.get_window_draw_list(), scene, vw, vh, self.state.selection, self._object_bounds
            )
        gizmo_busy = self._gizmo(scene, vw, vh)
        self._mouse(scene, vw, vh, gizmo_busy)
        imgui.end()

    def view_rect(self) -> tuple[int, int, int, int]:
        """(x, y, w, h) of the view the camera, picking and gizmo refer to (the left half in
        side-by-side mode), window pixels."""
        w, h = self.fb_size
        if self.state.view.compare == "side":
            return (0, 0, max(1, w // 2), h)
        return (0, 0, w, h)

    def _gizmo(self, scene: Scene, vw: int, vh: int) -> bool:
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
        if (dx or dy) and d["moved"] > 2.0:
            cam = scene.camera
            if d["button"] == 2 or (d["button"] == 0 and d["shift"]):
                st.set_camera(cc.pan(cam, dx, dy, vh))
            elif d["button"] == 0:
                st.set_camera(cc.orbit(cam, dx, dy))
        if not imgui.is_mouse_down(d["button"]):
            if d["button"] == 0 and d["moved"] <= 2.0:
                self.pick(*d["start"])
            self._drag = None

    def pick(self, x: float, y: float) -> Selection | None:
        """Select what is under window pixel (x, y) (nothing: clear the selection)."""
        vx, vy, vw, vh = self.view_rect()
        if not (0 <= x - vx < vw and 0 <= y - vy < vh):
            return None
        pid = self.picker.pick(self.state.display_scene(), vw, vh, x - vx, y - vy)
        return self.state.select_pick(pid)

    def _handle_keys(self) -> None:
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

    # ------------------------------------------------------------------ actions
    def set_renderer(self, name: str) -> None:
        if name == "lightfield" and self.lf is None:
            self.state.log(
                "error", f"the light-field renderer is unavailable: {self.lf_error or 'no bundle'}"
            )
            return
        self.state.view.renderer = name
        self.state.view_changed()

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

    def request_screenshot(self, path: str | os.PathLike[str] | None, gui: bool = False) -> None:
        """Save the next frame as PNG: the 3D view only, or with the panels (``gui``)."""
        if path is None:
            path = Path.cwd() / time.strftime("lightslab-%Y%m%d-%H%M%S.png")
        self._pending_screens.append((str(path), gui))

    def save_scene(self, path: str | os.PathLike[str]) -> bool:
        """Write the edited scene as TOML (it loads again to the same scene)."""

        dest = Path(path).expanduser()
        try:
            assets = find_assets_dir() if self.spec == "@demo" else None
            save_scene(self.state.scene, dest, assets_dir=assets, header="saved by the lightslab viewer")
        except LightslabError as exc:
            self.state.log("error", f"cannot save: {exc}")
            return False
        self.state.mark_saved(dest.resolve())
        self.spec = str(dest.resolve())
        self.recent.add(dest)
        self.state.log("info", f"saved {dest}")
        return True

    def open_scene(self, path: str) -> bool:
        """Open another scene; a bad file leaves the current scene as it is."""

        try:
            scene = load_any_scene(path)
            self._load_meshes(scene)
        except LightslabError as exc:
            self.state.log("error", f"cannot open {path}: {exc}")
            return False

        bundle, why = cached_bundle(path, scene)
        if bundle is None:
            why += " (or Render > Bake now)"
        self.state.replace_scene(scene, None if path == "@demo" else scene.path)
        self.spec = path
        self._object_bounds = {}
        self._load_meshes(scene)
        if path != "@demo":
            self.recent.add(path)
        if bundle is None or not self._attach_bundle(bundle, scene):
            if self.lf is not None:
                self.lf.release()
                self.lf = None
            self.lf_error = why if bundle is None else self.lf_error
            if bundle is None:
                self.state.log("warning", why)
            if self.state.view.renderer == "lightfield":
                self.state.view.renderer = "raster"
        self.state.log("info", f"opened {path}")
        return True

    def open_bundle(self, path: str) -> bool:
        """Use another bundle for the current scene; one that does not match is refused."""

        try:
            bundle = read_bundle(path)
        except LightslabError as exc:
            self.state.log("error", f"cannot open bundle {path}: {exc}")
            return False
        return self._attach_bundle(bundle, self.state.scene)

    def bake_now(self) -> None:
        """Bake the current scene on the window's context (blocks the window meanwhile)."""

        spec = self.spec or "@scene"
        path = default_bundle_path(spec)
        write_bundle(path, bake_scene(self.state.scene, ctx=self.ctx))
        if self._attach_bundle(read_bundle(path), self.state.scene):
            self.state.log("info", f"baked {path}")
            self.set_renderer("lightfield")

    def reload_shaders(self) -> None:
        for cache in self._shader_caches():
            cache.invalidate()
        self._shader_blocked = None
        self.state.view_changed()
        self.state.log("info", "shaders reloaded")

    def quit(self) -> None:
        from imgui_bundle import hello_imgui

        hello_imgui.get_runner_params().app_shall_exit = True

    def _shader_caches(self) -> list[Any]:
        caches = [self.shaders]
        if self.lf is not None:
            caches.append(self.lf.shaders)
        return caches

    @staticmethod
    def _shader_signature() -> tuple:

        root = shader_folder()
        return tuple(
            sorted(
                (p.name, p.stat().st_mtime_ns)
                for p in root.iterdir()
                if p.suffix in (".glsl", ".vert", ".frag")
            )
        )

    def _poll_shaders(self) -> None:
        """Hot reload: a shader file changed on disk -> recompile on the next frame."""
        now = time.perf_counter()
        if now - self._shader_checked < SHADER_POLL_SECONDS:
            return
        self._shader_checked = now
        stamp = self._shader_signature()
        if stamp != self._shader_stamp:
            self._shader_stamp = stamp
            for cache in self._shader_caches():
                cache.invalidate()
            self._shader_blocked = None
            self.state.view_changed()

    def _update_idling(self) -> None:
        from imgui_bundle import hello_imgui

        busy = (
            self.state.playing
            or (self.worker is not None and self.worker.busy)
            or self.script is not None
            or self._drag is not None
            or time.perf_counter() - self._last_change < IDLE_REFINE_SECONDS * 2
        )
        hello_imgui.get_runner_params().fps_idling.enable_idling = not busy

    # ------------------------------------------------------------------ per frame: after drawing
    def before_swap(self) -> None:
        shots = [s for s in self._pending_screens if s[1]]
        self._pending_screens = [s for s in self._pending_screens if not s[1]]
        w, h = self.fb_size
        for path, _ in shots:
            self._save_screen(path, (0, 0, w, h))

    def after_swap(self) -> None:
        self.frame += 1
        if self._wait_exact is not None:
            self._wait_exact -= 1
            if self._wait_kind == "wait_idle":
                done = not self.worker.busy
            else:
                done = all(
                    s.renderer != "exact" or (s.image_key == s.key and s.image_divisor == 1)
                    for name, s in self.slots.items()
                    if name == "a" or self.state.view.compare != "off"
                )
            if done or self._wait_exact <= 0:
                if not done:
                    self.internal_errors.append(
                        f"{self._wait_kind}: the background work did not finish in time"
                    )
                self._wait_exact = None
            else:
                time.sleep(0.01)
        ex = self.options.exit_after_frames
        if (ex is not None and self.frame >= ex) or (
            self.script is not None
            and self.script.done
            and not self._pending_calls
            and self._wait_exact is None
            and ex is None
        ):
            self.quit()

    def _write_stats(self, path: str) -> None:
        import json

        out = {
            "gl": gl_description(self.ctx) if self.ctx is not None else None,
            "window": list(self.fb_size),
            "frames": self.frame_log,
            "field_bytes": self.stats()["field_bytes"],
        }
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(out, indent=1))

    def dump_state(self, path: str | os.PathLike[str]) -> None:
        """Write what a test needs to know about the state as JSON (script action)."""
        import json

        st = self.state
        scene = st.scene
        cam = scene.camera
        out = {
            "frame": self.frame,
            "selection": None if st.selection is None else [st.selection.kind, st.selection.name],
            "camera": {
                "position": list(cam.position),
                "target": list(cam.target),
                "up": list(cam.up),
                "fov_y_deg": cam.fov_y_deg,
                "near": cam.near,
                "far": cam.far,
            },
            "objects": {
                o.name: {"translation": list(o.translation), "rotation": list(o.rotation), "scale": o.scale}
                for o in scene.objects
            },
            "lights": [
                {"name": lt.name, "type": lt.type, "position": list(lt.position), "intensity": lt.intensity}
                for lt in scene.lights
            ],
            "messages": [[m.level, m.text] for m in st.messages],
            "undo_label": st.undo_label,
            "renderer": st.view.renderer,
            "lightfield": self.lf is not None,
            "dirty": st.dirty,
            "path": None if st.path is None else str(st.path),
        }
        Path(path).write_text(json.dumps(out, indent=1))


def _keep_unmoved(old: Sequence[float], new: Sequence[float], tol: float = 1e-5) -> tuple[float, ...]:
    """``new`` with the components that moved less than float32 noise set back to ``old``."""
    out = []
    for a, b in zip(old, new, strict=True):
        a, b = float(a), float(b)
        out.append(a if abs(a - b) <= tol * max(1.0, abs(a)) else b)
    return tuple(out)


def _col_major(m: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(m, dtype=np.float64).T.reshape(16)]


# ============================================================================ entry points


def _load_bundle_for(spec: str, scene: Scene, bundle: str | None) -> tuple[Any, str | None]:
    """The bundle to view ``scene`` with: --bundle, else the per-scene cache (baked now when
    missing or stale). A bundle that cannot be used comes back as an error text for the GUI."""

    try:
        return bundle_for_scene(spec, scene, bundle), None
    except BundleError as exc:
        return None, f"cannot use the bundle: {exc}"


def run_viewer(
    scene_spec: str,
    bundle: str | None = None,
    *,
    options: ViewerOptions | None = None,
    **kwargs: Any,
) -> int:
    """Open the viewer on a scene (.toml, .glb/.gltf or ``@demo``). Returns the exit status.

    A scene that cannot be loaded raises (there is nothing to show); a bundle that cannot
    be used opens the viewer with the raster renderer and the reason in the message panel.
    ``kwargs`` are ``ViewerOptions`` fields.
    """
    import imgui_bundle  # noqa: F401  (before glfw: it bundles the GLFW the runner uses)

    opts = options or ViewerOptions(**kwargs)
    env_script = os.environ.get(SCRIPT_ENV)
    if env_script and opts.script is None:
        opts.script = read_script(env_script)
    if not has_display():
        raise GLUnavailableError(
            "no display: the viewer needs an X11 or Wayland session (or run it under xvfb-run); "
            "`lightslab demo --headless OUT.png` and `lightslab render` work without one"
        )
    scene = load_any_scene(scene_spec)
    fields, error = _load_bundle_for(scene_spec, scene, bundle)
    viewer = Viewer(scene, spec=scene_spec, bundle=fields, bundle_error=error, options=opts)
    return _run(viewer)


def _run(viewer: Viewer) -> int:
    from imgui_bundle import hello_imgui, immapp

    rp = hello_imgui.RunnerParams()
    rp.app_window_params.window_title = viewer.options.title
    rp.app_window_params.window_geometry.size = tuple(viewer.options.size)
    rp.imgui_window_params.default_imgui_window_type = hello_imgui.DefaultImGuiWindowType.no_default_window
    # Window layout persists in the user's config folder (~/.config/lightslab/viewer.ini on
    # Linux, the platform's equivalent elsewhere), never in the current folder.
    rp.ini_folder_type = hello_imgui.IniFolderType.app_user_config_folder
    rp.ini_filename = "lightslab/viewer.ini"
    config = Path(hello_imgui.ini_folder_location(rp.ini_folder_type)) / "lightslab"
    config.mkdir(parents=True, exist_ok=True)
    rp.fps_idling.enable_idling = False
    cb = rp.callbacks
    cb.post_init = viewer._guard(viewer.post_init, "startup")
    cb.pre_new_frame = viewer._guard(viewer.pre_new_frame, "input")
    cb.show_gui = viewer._guard(viewer.show_gui, "gui")
    cb.custom_background = viewer._guard(viewer.custom_background, "render")
    cb.before_swap = viewer._guard(viewer.before_swap, "screenshot")
    cb.after_swap = viewer._guard(viewer.after_swap, "frame")
    cb.before_exit = viewer._guard(viewer.before_exit, "exit")
    immapp.run(rp)
    if viewer.ctx is None:
        raise LightslabError(
            "the viewer could not start: " + "; ".join(m.text for m in viewer.state.messages)
        )
    for text in viewer.internal_errors:
        print(f"viewer: {text}", file=sys.stderr)
    return 1 if viewer.internal_errors else 0


def run_demo(headless_output: str | None = None, **kwargs: Any) -> int:
    """``lightslab demo``: bake the shipped demo scene if no bundle is cached, then open it
    playing. Without a display, or with ``headless_output``, render it headless with the
    light-field renderer to ``headless_output`` (default ``demo.png``) instead."""

    if headless_output is None and has_display():
        kwargs.setdefault("play", True)
        return run_viewer(DEMO, None, **kwargs)

    scene = load_demo_scene()
    fields, error = _load_bundle_for(DEMO, scene, None)
    if fields is None:
        raise BundleError(error or "the demo bundle cannot be read")
    out = headless_output or "demo.png"
    renderer = LightFieldRenderer(headless_context(), fields, scene)
    try:
        image = renderer.render(scene, 1280, 720)
    finally:
        renderer.release()
    write_image(out, image)
    why = "" if headless_output else " (no display)"
    print(f"demo rendered headless{why} to {Path(out).resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m lightslab.viewer.app SCENE [--bundle B] [--script S.json] ...``: the viewer
    with the scripting and timing options the tests and the benchmark use."""
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m lightslab.viewer.app", description=main.__doc__)
    p.add_argument("scene", help="scene .toml, .glb/.gltf, or @demo")
    p.add_argument("--bundle", help="light fields to view (default: the per-scene cache, baked when missing)")
    p.add_argument("--script", help="JSON list of scripted actions (docs/VIEWER.md, Scripting)")
    p.add_argument("--size", default="1280x720", help="window size WxH (default 1280x720)")
    p.add_argument("--exit-after", type=int, help="close after this many frames")
    p.add_argument("--fixed-dt", type=float, help="animation seconds per frame")
    p.add_argument("--play", action="store_true", help="start with the animation playing")
    p.add_argument("--stats-out", help="per-frame timings (JSON)")
    p.add_argument("--view", default="{}", help="initial view settings as JSON, e.g. '{\"adaptive\": false}'")
    p.add_argument("--recent", help="recent-files list to use (default: the user's)")
    args = p.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))
    opts = ViewerOptions(
        size=(w, h),
        script=read_script(args.script) if args.script else None,
        exit_after_frames=args.exit_after,
        fixed_dt=args.fixed_dt,
        play=args.play,
        stats_out=args.stats_out,
        view=json.loads(args.view),
        recent=RecentFiles(args.recent) if args.recent else None,
    )
    try:
        return run_viewer(args.scene, args.bundle, options=opts)
    except LightslabError as exc:
        print(f"lightslab viewer: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
