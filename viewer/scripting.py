"""Scripted input for the viewer: tests, benchmarks and demos drive the real window.

A script is a list of actions (``ScriptDriver``). Input actions become the events GLFW's
backend would send (ImGui's input queue, plus a warp of the real cursor, which the backend
polls), so a scripted drag goes through the same camera, picking and gizmo code as a user's;
edit actions call ``AppState`` methods as the panels do.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from lightslab.core.errors import LightslabError

__all__ = ["SCRIPT_ENV", "ScriptDriver", "imgui_key", "read_script"]

SCRIPT_ENV = "LIGHTSLAB_VIEWER_SCRIPT"
"""A JSON file of scripted actions (``ScriptDriver``) that ``run_viewer`` plays when set."""

_BUTTONS = {"left": 0, "right": 1, "middle": 2}


def _mod(name: str, down: bool) -> list[tuple]:
    """A modifier as the GLFW backend sends it: the key and ImGui's modifier flag (which is
    what ``io.key_ctrl`` / ``io.key_shift`` read)."""
    return [("key", f"left_{name}", down), ("key", f"mod_{name}", down)]


class ScriptDriver:
    """Turns a list of scripted actions into per-frame input events and calls.

    Actions (dicts; all JSON-able except ``call``):

    - ``{"wait": n}``: n frames with no input.
    - ``{"move": [x, y]}``: cursor to window pixel (x, y).
    - ``{"drag": [x0, y0, x1, y1], "button": "left"|"middle"|"right", "steps": 8,
      "shift": false}``: press at the start, move in ``steps`` frames, release.
    - ``{"click": [x, y], "button": "left"}``.
    - ``{"wheel": [x, y, steps]}``: scroll at (x, y) (positive: toward the scene).
    - ``{"key": "f", "ctrl": false, "shift": false}``: press and release a key (ImGui key
      name: "f", "delete", "space", "f12", "z", ...).
    - ``{"edit": "method", "args": [...], "kwargs": {...}}``: call ``AppState.method`` (what
      a panel field does).
    - ``{"view": {"renderer": "raster", ...}}``: set view settings (``ViewSettings.update``: a
      bad one is refused by name, and none of the action's is set).
    - ``{"call": fn}``: ``fn(viewer)`` on the GUI thread.
    - ``{"screenshot": "out.png", "gui": false}``: viewport only (default) or with panels.
    - ``{"save_scene": "out.toml"}``, ``{"open_scene": path}``, ``{"open_bundle": path}``,
      ``{"dump_state": "state.json"}`` (``Viewer.dump_state``), ``{"heat_map": true}``.
    - ``{"wait_exact": max_frames}``: until every exact view shows its full-resolution frame;
      ``{"wait_idle": max_frames}``: until the background worker is idle (heat map done).
    - ``{"exit": true}``.
    """

    def __init__(self, actions: Sequence[dict]) -> None:
        self._frames: Iterator[list[tuple]] = self._expand(list(actions))
        self.done = False
        self._waiting: tuple[str, int] | None = None

    def _expand(self, actions: list[dict]) -> Iterator[list[tuple]]:
        for a in actions:
            if "wait" in a:
                for _ in range(int(a["wait"])):
                    yield []
            elif "move" in a:
                yield [("pos", *a["move"])]
            elif "drag" in a:
                x0, y0, x1, y1 = (float(v) for v in a["drag"])
                b = _BUTTONS[a.get("button", "left")]
                steps = max(int(a.get("steps", 8)), 1)
                shift = bool(a.get("shift", False))
                yield [("pos", x0, y0)] + (_mod("shift", True) if shift else [])
                yield [("pos", x0, y0), ("button", b, True)]
                for i in range(1, steps + 1):
                    u = i / steps
                    yield [("pos", x0 + (x1 - x0) * u, y0 + (y1 - y0) * u)]
                yield [("pos", x1, y1), ("button", b, False)] + (_mod("shift", False) if shift else [])
                yield []
            elif "click" in a:
                x, y = (float(v) for v in a["click"])
                b = _BUTTONS[a.get("button", "left")]
                yield [("pos", x, y)]
                yield [("pos", x, y), ("button", b, True)]
                yield [("pos", x, y), ("button", b, False)]
                yield []
            elif "wheel" in a:
                x, y, steps = (float(v) for v in a["wheel"])
                yield [("pos", x, y)]
                yield [("pos", x, y), ("wheel", steps)]
                yield []
            elif "key" in a:
                mods = [m for m in ("ctrl", "shift") if a.get(m)]
                yield [e for m in mods for e in _mod(m, True)] + [("key", a["key"], True)]
                yield [("key", a["key"], False)] + [e for m in mods for e in _mod(m, False)]
                yield []
            elif "wait_exact" in a:
                yield [("wait_exact", int(a["wait_exact"]))]
            elif "wait_idle" in a:
                yield [("wait_idle", int(a["wait_idle"]))]
            else:
                yield [("action", a)]
        self.done = True

    def next_frame(self) -> list[tuple]:
        """Events of the coming frame ([] once the script is over)."""
        if self.done:
            return []
        try:
            return next(self._frames)
        except StopIteration:
            self.done = True
            return []


def imgui_key(name: str) -> Any:
    """The ``imgui.Key`` of a script key name ("f", "delete", "1", "left_ctrl"...)."""
    # imgui-bundle loads only with the GUI (heavy; it brings its own GLFW)
    from imgui_bundle import imgui

    n = str(name).lower()
    if len(n) == 1 and n.isdigit():
        n = "_" + n
    try:
        return getattr(imgui.Key, n)
    except AttributeError:
        raise LightslabError(f"script: unknown key {name!r}") from None


def read_script(path: str) -> list[dict]:
    """A JSON list of actions (or {"actions": [...]}) from a file."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise LightslabError(f"{path}: cannot read the viewer script: {exc}") from None
    if isinstance(data, dict):
        data = data.get("actions", [])
    if not isinstance(data, list) or not all(isinstance(a, dict) for a in data):
        raise LightslabError(f"{path}: expected a JSON list of action objects")
    return data
