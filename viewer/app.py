"""The desktop viewer (``lightslab view``, ``lightslab demo``): one window, the project's own
renderers, ImGui panels that edit the scene.

Window and GUI come from imgui-bundle's runner (Hello ImGui on its bundled GLFW; started by
``launch``); a moderngl context is attached to the runner's GL context in ``post_init``.
``Viewer`` holds the state and the runner's callbacks, one base class per concern. Each frame:

1. ``pre_new_frame``: scripted input (tests, benchmarks) is injected into ImGui's input queue,
   exactly where the GLFW backend puts real events (``app_script.ScriptedSession``).
2. ``show_gui``: mouse and keys drive the camera, picking and the gizmo
   (``app_input.InputHandling``); the panels (``panels``) edit ``app_state``; files are
   opened and saved, and shaders reloaded, by ``app_files.FileActions``.
3. ``custom_background``: the same ``render_to`` the headless path calls draws the scene into
   a float render target; ``blit.frag`` shows it on the window with the sRGB encode of
   docs/SCENE.md §2 (split slider, side by side, heat map). A frame whose inputs did not change
   is not rendered again, only shown (``app_render.FrameDrawing``).
4. ``before_swap``: a screenshot with the panels, if one was asked for.

The exact renderer runs in a worker thread, progressively (``background``). Errors (a bad
scene, a bundle that does not match, a shader that does not compile) go to the message panel
and the last good state stays on screen.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from lightslab.core.errors import LightslabError
from lightslab.core.scene import Scene
from lightslab.gl.context import window_context
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.shaders import ShaderCache
from lightslab.render.raster import RasterRenderer
from lightslab.viewer.app_files import FileActions
from lightslab.viewer.app_input import InputHandling
from lightslab.viewer.app_render import IDLE_REFINE_SECONDS, FrameDrawing
from lightslab.viewer.app_script import ScriptedSession
from lightslab.viewer.app_state import AppState
from lightslab.viewer.background import ExactWorker
from lightslab.viewer.panels import Panels
from lightslab.viewer.picking import Picker
from lightslab.viewer.recent import RecentFiles
from lightslab.viewer.scripting import ScriptDriver

__all__ = ["Viewer", "ViewerOptions"]


@dataclass
class ViewerOptions:
    """How the viewer runs: window size, scripted input for tests and benchmarks."""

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


class Viewer(ScriptedSession, InputHandling, FileActions, FrameDrawing):
    """The running viewer: state, renderers and the runner's callbacks. One per window."""

    def __init__(
        self,
        scene: Scene,
        *,
        spec: str | None = None,
        bundle: Any = None,
        bundle_error: str | None = None,
        options: ViewerOptions | None = None,
    ) -> None:
        super().__init__()
        self.options = options or ViewerOptions()
        self.spec = spec
        self.state = AppState(scene, None if spec == "@demo" else scene.path)
        self.state.view.update(self.options.view)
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
        self.worker: Any = None
        self.panels: Any = None
        self.gui_seconds = 0.0
        """Seconds the last ``show_gui`` took (frame statistics)."""
        self.fb_size = self.options.size
        """The window's framebuffer, pixels: what the renderers draw and screenshots read."""
        self.ui_size = self.options.size
        """The window in ImGui's units (points where the framebuffer is denser, macOS's
        Retina screens; pixels elsewhere): what the panels, overlays, gizmo and mouse use."""

    # ------------------------------------------------------------------ errors
    def guard(self, fn: Callable[[], None], where: str) -> Callable[[], None]:
        """``fn`` for the runner: errors go to the message panel, never into the runner."""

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

    # ------------------------------------------------------------------ start and exit
    def post_init(self) -> None:
        """Runner callback once the window's GL context exists: renderers, meshes, panels."""
        self.ctx = window_context()
        self.shaders = ShaderCache(self.ctx)
        self.meshes = GpuMeshCache(self.ctx)
        self.raster = RasterRenderer(self.ctx, meshes=self.meshes, shaders=self.shaders)
        self.picker = Picker(self.ctx, self.meshes, self.shaders)
        self.load_meshes(self.state.scene)
        if self.bundle is not None:
            self.attach_bundle(self.bundle, self.state.scene)
        if self.lf is None and self.state.view.renderer == "lightfield":
            self.state.view.renderer = "raster"

        self.worker = ExactWorker()

        self.panels = Panels(self)
        self.shader_stamp = self.shader_signature()
        print(
            f"viewer: GL {self.ctx.info.get('GL_RENDERER')} ({self.ctx.info.get('GL_VERSION')})",
            file=sys.stderr,
        )

    def before_exit(self) -> None:
        """Runner callback as the window closes: stop the worker, free the GL objects, write
        the frame statistics if asked for."""
        if self.worker is not None:
            self.worker.close()
        self.release_frames()
        for r in (self.lf, self.raster, self.picker):
            if r is not None:
                r.release()
        if self.meshes is not None:
            self.meshes.release()
        if self.shaders is not None:
            self.shaders.release()
        if self.options.stats_out:
            self.write_stats(self.options.stats_out)

    # ------------------------------------------------------------------ per frame
    def show_gui(self) -> None:
        """Runner callback: input, animation, background results, panels."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui

        t0 = time.perf_counter()
        stack = imgui.internal.ErrorRecoveryState()
        imgui.internal.error_recovery_store_state(stack)
        try:
            self._show_gui()
        except Exception:
            # an error inside a window (a panel's bug): close what it left open, so that the
            # frame ends and the guard reports it instead of ImGui's "Missing End()" abort
            io = imgui.get_io()
            asserts, io.config_error_recovery_enable_assert = io.config_error_recovery_enable_assert, False
            try:
                imgui.internal.error_recovery_try_to_recover_state(stack)
            finally:
                io.config_error_recovery_enable_assert = asserts
            raise
        finally:
            self.gui_seconds = time.perf_counter() - t0

    def _show_gui(self) -> None:
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import imgui, imguizmo

        gizmo = imguizmo.im_guizmo
        io = imgui.get_io()
        scale = io.display_framebuffer_scale
        self.fb_size = (
            max(1, int(round(io.display_size.x * scale.x))),
            max(1, int(round(io.display_size.y * scale.y))),
        )
        self.ui_size = (max(1, int(round(io.display_size.x))), max(1, int(round(io.display_size.y))))
        gizmo.begin_frame()
        self.run_script_calls()
        dt = self.options.fixed_dt if self.options.fixed_dt is not None else io.delta_time
        self.state.tick(dt)
        self.poll_worker()
        self.poll_shaders()
        self.viewport_window()
        if self.state.view.panels:
            self.panels.draw()
        else:
            self.panels.draw_minimal()
        self.handle_keys()
        self._update_idling()

    def _update_idling(self) -> None:
        """Let the runner sleep between events only when nothing moves on its own."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import hello_imgui

        busy = (
            self.state.playing
            or (self.worker is not None and self.worker.busy)
            or self.script is not None
            or self.dragging
            or self.seconds_since_change() < IDLE_REFINE_SECONDS * 2
        )
        hello_imgui.get_runner_params().fps_idling.enable_idling = not busy

    def after_swap(self) -> None:
        """Runner callback after a frame is shown: count it, advance the script, close when
        the frames or the script ran out."""
        self.frame += 1
        self.step_script_wait()
        ex = self.options.exit_after_frames
        if (ex is not None and self.frame >= ex) or (ex is None and self.script_finished()):
            self.quit()

    # ------------------------------------------------------------------ actions
    def set_renderer(self, name: str) -> None:
        """Show ``name`` in the main view (the light field only when there is a bundle)."""
        if name == "lightfield" and self.lf is None:
            self.state.log(
                "error", f"the light-field renderer is unavailable: {self.lf_error or 'no bundle'}"
            )
            return
        self.state.view.renderer = name
        self.state.view_changed()

    def quit(self) -> None:
        """Close the window after this frame."""
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
        from imgui_bundle import hello_imgui

        hello_imgui.get_runner_params().app_shall_exit = True
