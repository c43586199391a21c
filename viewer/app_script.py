"""Scripted sessions of the viewer (``ScriptedSession``, a base class of ``app.Viewer``): the
actions of ``scripting.ScriptDriver`` played frame by frame, for the tests, the benchmark
and demos (docs/VIEWER.md, Scripting).

Mouse and key events go into ImGui's input queue in ``pre_new_frame``, exactly where the GLFW
backend puts real events, and the cursor is warped there, so a scripted drag goes through
the same code as a user's. The other actions (edits, view settings, files, screenshots, state
dumps) run at the start of the next GUI frame; ``wait_exact`` and ``wait_idle`` hold the
script until the background work is done.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lightslab.core.errors import LightslabError
from lightslab.viewer.edit_values import EditError
from lightslab.viewer.scripting import imgui_key

__all__ = ["ScriptedSession"]


class ScriptedSession:
    """Script playback of ``Viewer`` (the attributes annotated here are set up there)."""

    script: Any
    state: Any
    worker: Any
    slots: dict[str, Any]
    lf: Any
    frame: int
    internal_errors: list[str]
    request_screenshot: Callable[..., None]
    save_scene: Callable[..., bool]
    open_scene: Callable[[str], bool]
    open_bundle: Callable[[str], bool]
    compute_heat_map: Callable[[], None]
    quit: Callable[[], None]

    def __init__(self) -> None:
        super().__init__()
        self._pending_calls: list[tuple] = []
        self._wait_exact: int | None = None
        self._wait_kind = "wait_exact"

    def pre_new_frame(self) -> None:
        """Runner callback before ImGui's frame: this frame's scripted input events."""
        if self.script is None:
            return
        # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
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
            # glfw after imgui_bundle, and only with the GUI
            import glfw

            # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
            from imgui_bundle.glfw_utils import glfw_window_hello_imgui

            glfw.set_cursor_pos(glfw_window_hello_imgui(), float(x), float(y))
        except Exception:  # no GLFW window (another backend): the event alone must do
            pass

    def run_script_calls(self) -> None:
        """Run the actions queued by ``pre_new_frame`` that are not input events."""
        calls, self._pending_calls = self._pending_calls, []
        for ev in calls:
            a = ev[1]
            try:
                if "edit" in a:
                    getattr(self.state, a["edit"])(*a.get("args", []), **a.get("kwargs", {}))
                elif "view" in a:
                    self.state.view.update(a["view"])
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
            except LightslabError as exc:  # (a bad view setting, an unknown action)
                self.state.log("error", str(exc))
                self.internal_errors.append(f"script action failed: {exc}")

    def step_script_wait(self) -> None:
        """After a frame: end a ``wait_exact`` / ``wait_idle`` when the background work is
        done, or when its frames ran out (an error: the work did not finish in time)."""
        if self._wait_exact is None:
            return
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
                self.internal_errors.append(f"{self._wait_kind}: the background work did not finish in time")
            self._wait_exact = None
        else:
            time.sleep(0.01)

    def script_finished(self) -> bool:
        """A script was given and everything in it has run."""
        return (
            self.script is not None
            and self.script.done
            and not self._pending_calls
            and self._wait_exact is None
        )

    def dump_state(self, path: str | os.PathLike[str]) -> None:
        """Write what a test needs to know about the state as JSON (script action)."""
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
            "compare": st.view.compare,
            "lightfield": self.lf is not None,
            "field_bytes": int(self.lf.atlas.gpu_bytes) if self.lf is not None else 0,
            "gpu_bytes": self.gpu_total(),
            "lightfield_stats": {
                k: v
                for k, v in (self.lf.last_stats if self.lf is not None else {}).items()
                if type(v) in (int, float)
            },
            "dirty": st.dirty,
            "path": None if st.path is None else str(st.path),
        }
        Path(path).write_text(json.dumps(out, indent=1))
