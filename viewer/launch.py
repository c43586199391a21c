"""Starting the viewer: ``run_viewer`` (``lightslab view``) opens a scene in a window, and
``run_demo`` (``lightslab demo``) opens the shipped demo, or renders it headless when there is
no display.

The window is imgui-bundle's runner (Hello ImGui on its bundled GLFW); the ``Viewer``'s
methods are its callbacks, each guarded so that an error goes to the message panel instead
of ending the runner.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from lightslab.bake.cache import bundle_for_scene
from lightslab.core.demo import DEMO, load_any_scene, load_demo_scene
from lightslab.core.errors import BundleError, GLUnavailableError, LightslabError
from lightslab.core.scene import Scene
from lightslab.gl.context import headless_context
from lightslab.image.imageio import write_image
from lightslab.render.lightfield import LightFieldRenderer
from lightslab.viewer.app import Viewer, ViewerOptions
from lightslab.viewer.scripting import SCRIPT_ENV, read_script

__all__ = ["has_display", "run_demo", "run_viewer"]


def has_display() -> bool:
    """Whether a window can be opened (an X11 or Wayland display is named)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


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
    """Run the window until it closes; 1 when an internal error happened, else 0."""
    # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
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
    cb.post_init = viewer.guard(viewer.post_init, "startup")
    cb.pre_new_frame = viewer.guard(viewer.pre_new_frame, "input")
    cb.show_gui = viewer.guard(viewer.show_gui, "gui")
    cb.custom_background = viewer.guard(viewer.custom_background, "render")
    cb.before_swap = viewer.guard(viewer.before_swap, "screenshot")
    cb.after_swap = viewer.guard(viewer.after_swap, "frame")
    cb.before_exit = viewer.guard(viewer.before_exit, "exit")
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
