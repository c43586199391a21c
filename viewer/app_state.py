"""The viewer's state machine: the edited scene, the selection, undo / redo, animation time and
the view settings (``view_settings``). Pure Python (no window, no GL), so every edit the GUI can make is
unit-tested without a display (``tests/viewer/test_app_state.py``).

The scene being edited is the *document*: what File > Save writes and what every renderer
draws (through ``display_scene``, which applies the animation at the current time). Edits are
methods here, never direct assignments from the GUI, so that each one is validated the way
the scene loader validates a file (a value ``load_scene`` would refuse is refused with the
same rule, by the checks of ``edit_values``), recorded for undo, and bumps ``version`` (what the renderers compare to skip
re-rendering an unchanged frame).

Undo keeps whole-scene snapshots (a scene is a few dozen small dataclasses). A continuous
interaction — a gizmo drag, a slider drag — passes a ``merge`` key: consecutive edits with the
same key while the interaction is open become one undo step; ``end_interaction`` closes it.
Camera navigation (orbit, pan, zoom) is not recorded: undo is for the scene's content.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lightslab.core.animation import animation_duration, scene_at
from lightslab.core.geometry import matrix_to_quat, normalize
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Scene
from lightslab.viewer import edit_values as ev
from lightslab.viewer.edit_values import EditError, checked_camera, checked_light
from lightslab.viewer.view_settings import ViewSettings

__all__ = ["UNDO_DEPTH", "AppState", "Message", "Selection", "pick_id_of"]

UNDO_DEPTH = 200
"""Undo steps kept; the oldest are dropped."""
_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True)
class Selection:
    kind: str
    """"object" or "light"."""
    name: str


@dataclass
class Message:
    level: str
    """"error", "warning" or "info"."""
    text: str
    time: float = field(default_factory=time.time)


def pick_id_of(scene: Scene, selection: Selection | None) -> int:
    """The ID-buffer value of a scene item (``picking``): objects i + 1, lights -(j + 1)."""
    if selection is None:
        return 0
    items = scene.objects if selection.kind == "object" else scene.lights
    for i, item in enumerate(items):
        if item.name == selection.name:
            return i + 1 if selection.kind == "object" else -(i + 1)
    return 0


# --------------------------------------------------------------------------- the state


@dataclass
class _UndoEntry:
    label: str
    scene: Scene
    selection: Selection | None


REPEATS = 8
"""Recent messages an error is not added again after (``AppState.log``)."""


class AppState:
    """Everything the viewer edits, with undo. ``scene`` is the document (unanimated)."""

    def __init__(self, scene: Scene, path: str | os.PathLike[str] | None = None) -> None:
        self.scene = scene.copy()
        self.path: Path | None = Path(path) if path is not None else scene.path
        """Where File > Save writes (None: Save asks for a path)."""
        self.selection: Selection | None = None
        self.view = ViewSettings()
        self.messages: list[Message] = []
        self.version = 0
        """Bumped by every change of what a renderer would draw (edits, camera, time)."""
        self.saved_version = 0
        self._content_version = 0
        self.time = 0.0
        """Animation time, seconds."""
        self.playing = False
        self.loop = True
        self.speed = 1.0
        self.animate = True
        """Apply the scene's key frames (off: show and edit the file's rest placement)."""
        self._undo: list[_UndoEntry] = []
        self._redo: list[_UndoEntry] = []
        self._open_merge: object | None = None
        self._display: tuple[tuple[int, float, bool], Scene] | None = None

    # ------------------------------------------------------------------ document
    @property
    def dirty(self) -> bool:
        """Edited since the last load or save."""
        return self._content_version != self.saved_version

    @property
    def duration(self) -> float:
        return animation_duration(self.scene)

    def display_scene(self) -> Scene:
        """The scene the renderers draw: the document with its animation at ``time``.

        Cached per (version, time): the renderers may call it several times a frame. Treat the
        result as read-only.
        """
        key = (self.version, self.time, self.animate)
        if self._display is not None and self._display[0] == key:
            return self._display[1]
        scene = scene_at(self.scene, self.time) if (self.animate and self.scene.animation) else self.scene
        self._display = (key, scene)
        return scene

    def animated(self, name: str) -> set[str]:
        """Properties of object or light ``name`` that key frames set (edits of those are
        overridden while ``animate`` is on; the GUI says so)."""
        return {
            p
            for k in self.scene.animation
            if k.target == name
            for p in ("translation", "rotation", "color", "intensity")
            if getattr(k, p) is not None
        }

    def replace_scene(self, scene: Scene, path: str | os.PathLike[str] | None = None) -> None:
        """A newly opened scene: history, selection and time start over."""
        self.scene = scene.copy()
        self.path = Path(path) if path is not None else scene.path
        self.selection = None
        self._undo.clear()
        self._redo.clear()
        self._open_merge = None
        self.time = 0.0
        self._changed()
        self.mark_saved()

    def mark_saved(self, path: str | os.PathLike[str] | None = None) -> None:
        if path is not None:
            self.path = Path(path)
        self.saved_version = self._content_version

    def _changed(self, content: bool = True) -> None:
        self.version += 1
        if content:
            self._content_version = self.version

    def log(self, level: str, text: str) -> None:
        """Add a message for the GUI's message panel (errors stay until dismissed); one that
        repeats the last, or an error one of the last ``REPEATS`` (a frame refused again each
        frame, with another message between), is not added again."""
        recent = self.messages[-REPEATS:] if level == "error" else self.messages[-1:]
        if any((m.level, m.text) == (level, text) for m in recent):
            return
        self.messages.append(Message(level, text))
        del self.messages[:-50]

    # ------------------------------------------------------------------ undo
    def checkpoint(self, label: str, merge: object | None = None) -> None:
        """Remember the scene before an edit. With ``merge`` equal to the open interaction's
        key, the edit joins the previous undo step (a drag is one step)."""
        if merge is not None and merge == self._open_merge and self._undo:
            return
        self._undo.append(_UndoEntry(label, self.scene.copy(), self.selection))
        del self._undo[:-UNDO_DEPTH]
        self._redo.clear()
        self._open_merge = merge

    def end_interaction(self) -> None:
        """Close the open merge (mouse released, field deactivated): the next edit is a new step."""
        self._open_merge = None

    @property
    def undo_label(self) -> str | None:
        return self._undo[-1].label if self._undo else None

    @property
    def redo_label(self) -> str | None:
        return self._redo[-1].label if self._redo else None

    def undo(self) -> bool:
        """Restore the scene before the last edit; False when there is nothing to undo."""
        if not self._undo:
            return False
        entry = self._undo.pop()
        self._redo.append(_UndoEntry(entry.label, self.scene.copy(), self.selection))
        self._restore(entry)
        return True

    def redo(self) -> bool:
        if not self._redo:
            return False
        entry = self._redo.pop()
        self._undo.append(_UndoEntry(entry.label, self.scene.copy(), self.selection))
        self._restore(entry)
        return True

    def _restore(self, entry: _UndoEntry) -> None:
        self.scene = entry.scene.copy()
        self.selection = entry.selection if self._exists(entry.selection) else None
        self._open_merge = None
        self._changed()

    # ------------------------------------------------------------------ selection
    def _exists(self, sel: Selection | None) -> bool:
        if sel is None:
            return False
        items = self.scene.objects if sel.kind == "object" else self.scene.lights
        return any(x.name == sel.name for x in items)

    def select(self, kind: str | None, name: str | None = None) -> None:
        """Select an object or light by name; ``select(None)`` clears the selection."""
        if kind is None:
            self.selection = None
            return
        if kind not in ("object", "light"):
            raise EditError(f"selection kind: expected 'object' or 'light', got {kind!r}")
        sel = Selection(kind, str(name))
        if not self._exists(sel):
            raise EditError(f"no {kind} named {name!r} in the scene")
        self.selection = sel

    def select_pick(self, pick_id: int) -> Selection | None:
        """Select what the ID buffer shows (``picking``): objects i + 1, lights -(j + 1), 0
        clears."""
        sel: Selection | None = None
        if pick_id > 0 and pick_id <= len(self.scene.objects):
            sel = Selection("object", self.scene.objects[pick_id - 1].name)
        elif pick_id < 0 and -pick_id <= len(self.scene.lights):
            sel = Selection("light", self.scene.lights[-pick_id - 1].name)
        self.selection = sel
        return sel

    def selected_object(self) -> ObjectDesc | None:
        if self.selection is None or self.selection.kind != "object":
            return None
        return self._object(self.selection.name)

    def selected_light(self) -> Light | None:
        if self.selection is None or self.selection.kind != "light":
            return None
        return self._light(self.selection.name)

    def _object(self, name: str) -> ObjectDesc:
        for o in self.scene.objects:
            if o.name == name:
                return o
        raise EditError(f"no object named {name!r} in the scene")

    def _light(self, name: str) -> Light:
        for lt in self.scene.lights:
            if lt.name == name:
                return lt
        raise EditError(f"no light named {name!r} in the scene")

    def _names(self) -> set[str]:
        return {o.name for o in self.scene.objects} | {lt.name for lt in self.scene.lights}

    def unique_name(self, base: str) -> str:
        """``base``, or ``base_2``, ``base_3``... whichever is free (objects and lights share
        one namespace, docs/SCENE.md §1)."""
        base = "".join(c if _NAME_RE.fullmatch(c) else "_" for c in base) or "light"
        names = self._names()
        if base not in names:
            return base
        stem = re.sub(r"_\d+$", "", base)
        i = 2
        while f"{stem}_{i}" in names:
            i += 1
        return f"{stem}_{i}"

    # ------------------------------------------------------------------ object edits
    def set_object(
        self,
        name: str,
        *,
        translation: Sequence[float] | None = None,
        rotation: Sequence[float] | None = None,
        scale: float | None = None,
        merge: object | None = None,
    ) -> None:
        """Move, turn or scale an object (validated as ``load_scene`` would; rotation is
        renormalised, scale uniform and > 0)."""
        obj = self._object(name)
        t = ev.finite(translation, f"{name}.translation", 3) if translation is not None else obj.translation
        r = ev.unit_quat(rotation, f"{name}.rotation") if rotation is not None else obj.rotation
        s = ev.number(scale, f"{name}.scale", 0.0, lo_open=True) if scale is not None else obj.scale
        if (t, r, s) == (obj.translation, obj.rotation, obj.scale):
            return
        self.checkpoint(f"transform {name}", merge)
        obj = self._object(name)
        obj.translation, obj.rotation, obj.scale = t, r, s  # type: ignore[assignment]
        self._changed()

    def set_object_matrix(self, name: str, model: np.ndarray, merge: object | None = None) -> None:
        """Set an object's placement from a 4x4 model matrix (a gizmo's output): translation,
        rotation and a uniform scale (the mean of the column lengths; objects are rigid)."""
        m = np.asarray(model, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise EditError(f"{name}: expected a finite 4x4 model matrix")
        cols = np.linalg.norm(m[:3, :3], axis=0)
        scale = float(np.mean(cols))
        if scale <= 0:
            raise EditError(f"{name}: the model matrix has no scale")
        rot = m[:3, :3] / cols  # columns normalised; re-orthonormalise through a quaternion
        q = matrix_to_quat(rot)
        self.set_object(name, translation=m[:3, 3], rotation=q, scale=scale, merge=merge)

    def remove_object(self, name: str) -> None:
        """Delete an object and its key frames (a saved scene must not name it)."""
        self._object(name)
        self.checkpoint(f"delete {name}")
        self.scene.objects = [o for o in self.scene.objects if o.name != name]
        self.scene.animation = [k for k in self.scene.animation if k.target != name]
        if self.selection == Selection("object", name):
            self.selection = None
        self._changed()

    # ------------------------------------------------------------------ light edits
    def set_light(self, name: str, *, merge: object | None = None, **values: object) -> None:
        """Change light properties (any of ``edit_values.LIGHT_FIELDS``), validated as the
        scene loader does: intensity and range >= 0, 0 <= inner <= outer <= 90, outer > 0."""
        light = self._light(name)
        new = checked_light(light, values)
        if new == light:
            return
        self.checkpoint(f"edit light {name}", merge)
        self.scene.lights = [new if lt.name == name else lt for lt in self.scene.lights]
        self._changed()

    def _default_light_position(self) -> tuple[float, float, float]:
        cam = self.scene.camera
        target = np.asarray(cam.target, dtype=np.float64)
        dist = float(np.linalg.norm(np.asarray(cam.position) - target))
        up = normalize(np.asarray(cam.up, dtype=np.float64))
        p = target + up * 0.6 * dist
        return (float(p[0]), float(p[1]), float(p[2]))

    def add_light(
        self,
        type: str = "point",
        *,
        name: str | None = None,
        position: Sequence[float] | None = None,
        intensity: float | None = None,
    ) -> Light:
        """Add a point or spot light and select it. By default it hangs above the camera
        target, at an intensity that gives the target an irradiance of about 1 (d² · 1), and
        a spot aims at the target."""
        if type not in ("point", "spot"):
            raise EditError(f'light type: expected "point" or "spot", got {type!r}')
        pos = (
            ev.finite(position, "light.position", 3)
            if position is not None
            else self._default_light_position()
        )
        target = np.asarray(self.scene.camera.target, dtype=np.float64)
        d2 = float(np.sum((np.asarray(pos) - target) ** 2))
        light = Light(
            name=self.unique_name(name or type),
            type=type,
            position=pos,  # type: ignore[arg-type]
            intensity=ev.number(intensity, "light.intensity", 0.0)
            if intensity is not None
            else max(d2, 1e-3),
        )
        if type == "spot":
            light.direction = (
                ev.direction(target - np.asarray(pos), "light.direction") if d2 > 0 else (0.0, -1.0, 0.0)
            )
        self.checkpoint(f"add light {light.name}")
        self.scene.lights.append(light)
        self.selection = Selection("light", light.name)
        self._changed()
        return light

    def duplicate_light(self, name: str) -> Light:
        """A copy of the light beside it (moved along the camera's right axis), selected."""
        src = self._light(name)
        cam = self.scene.camera
        offset = np.asarray(cam.position, dtype=np.float64) - np.asarray(cam.target, dtype=np.float64)
        right = normalize(np.cross(-offset, np.asarray(cam.up, dtype=np.float64)))
        step = 0.1 * float(np.linalg.norm(offset))
        p = np.asarray(src.position, dtype=np.float64) + right * step
        copy = dataclasses.replace(
            src, name=self.unique_name(name), position=(float(p[0]), float(p[1]), float(p[2]))
        )
        self.checkpoint(f"duplicate light {name}")
        self.scene.lights.append(copy)
        self.selection = Selection("light", copy.name)
        self._changed()
        return copy

    def remove_light(self, name: str) -> None:
        """Delete a light and its key frames."""
        self._light(name)
        self.checkpoint(f"delete light {name}")
        self.scene.lights = [lt for lt in self.scene.lights if lt.name != name]
        self.scene.animation = [k for k in self.scene.animation if k.target != name]
        if self.selection == Selection("light", name):
            self.selection = None
        self._changed()

    def delete_selection(self) -> bool:
        """Delete the selected light or object; False when nothing is selected."""
        sel = self.selection
        if sel is None:
            return False
        if sel.kind == "light":
            self.remove_light(sel.name)
        else:
            self.remove_object(sel.name)
        return True

    def translate_selection(self, delta: Sequence[float], merge: object | None = None) -> None:
        """Move the selected object or light by ``delta`` (world units)."""
        d = np.asarray(ev.finite(delta, "delta", 3))
        if (obj := self.selected_object()) is not None:
            self.set_object(obj.name, translation=np.asarray(obj.translation) + d, merge=merge)
        elif (light := self.selected_light()) is not None:
            p = np.asarray(light.position) + d
            self.set_light(light.name, position=(float(p[0]), float(p[1]), float(p[2])), merge=merge)

    # ------------------------------------------------------------------ camera, ambient
    def set_camera(self, camera: Camera, *, record: bool = False, merge: object | None = None) -> None:
        """Replace the camera. Navigation passes ``record=False`` (not undone, but it is part
        of the document and saved); panel edits pass ``record=True``."""
        cam = checked_camera(camera)
        if cam == self.scene.camera:
            return
        if record:
            self.checkpoint("camera", merge)
        self.scene.camera = cam
        self._changed()

    def set_ambient(
        self,
        color: Sequence[float] | None = None,
        intensity: float | None = None,
        merge: object | None = None,
    ) -> None:
        amb = Ambient(
            color=ev.color(color, "ambient.color") if color is not None else self.scene.ambient.color,
            intensity=ev.number(intensity, "ambient.intensity", 0.0)
            if intensity is not None
            else self.scene.ambient.intensity,
        )
        if amb == self.scene.ambient:
            return
        self.checkpoint("ambient", merge)
        self.scene.ambient = amb
        self._changed()

    def set_background(self, color: Sequence[float], merge: object | None = None) -> None:
        c = ev.color(color, "background")
        if c == tuple(self.scene.background):
            return
        self.checkpoint("background", merge)
        self.scene.background = c
        self._changed()

    # ------------------------------------------------------------------ animation
    def set_time(self, t: float) -> None:
        """Scrub: clamp to [0, duration]."""
        t = min(max(ev.number(t, "time"), 0.0), self.duration)
        if t != self.time:
            self.time = t
            self._changed(content=False)

    def tick(self, dt: float) -> None:
        """Advance the animation by ``dt`` seconds of wall time when playing (loops or stops
        at the end)."""
        if not self.playing or not self.scene.animation:
            return
        dur = self.duration
        if dur <= 0:
            self.playing = False
            return
        t = self.time + max(float(dt), 0.0) * self.speed
        if t > dur:
            if self.loop:
                t = math.fmod(t, dur)
            else:
                t, self.playing = dur, False
        self.time = t
        self._changed(content=False)

    def toggle_play(self) -> None:
        if not self.scene.animation:
            self.log("info", "this scene has no key frames to play")
            return
        if not self.playing and self.time >= self.duration and not self.loop:
            self.time = 0.0
        self.playing = not self.playing
        self._changed(content=False)

    def view_changed(self) -> None:
        """A view setting changed (renderer, debug output...): the frame must be redrawn."""
        self._changed(content=False)
