"""The viewer's view settings (renderer, comparison, debug output, resolution, markers, gizmo)
and the choices each takes."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

from lightslab.core.errors import LightslabError
from lightslab.render.lf_field_shadows import MODES as FIELD_MAP_MODES

__all__ = ["CHOICES", "COMPARE_MODES", "DEBUG_OUTPUTS", "GIZMO_MODES", "RANGES", "RENDERERS", "ViewSettings"]

RENDERERS = ("lightfield", "raster", "exact")
"""Renderers the viewer can show (docs/SCENE.md §3: lightfield, raster, truth = exact)."""
COMPARE_MODES = ("off", "split", "side")
"""One renderer; a split slider between two; two side by side."""
DEBUG_OUTPUTS = (None, "ambient", "diffuse", "shadow", "depth", "slab", "normal", "mesh")
"""The light-field renderer's debug outputs (``lightfield.DEBUG_MODES``)."""
GIZMO_MODES = ("translate", "rotate", "off")
"""What the gizmo does to the selection (lights only translate)."""

CHOICES = {
    "renderer": RENDERERS,
    "compare": COMPARE_MODES,
    "compare_renderer": RENDERERS,
    "debug": DEBUG_OUTPUTS,
    "field_maps": FIELD_MAP_MODES,
    "gizmo": GIZMO_MODES,
}
"""The settings that take one of a few values, and those values."""
RANGES = {
    "split": (0.0, 1.0),
    "debug_light": (0, math.inf),
    "field_map_mib": (0.0, math.inf),
    "render_scale": (0.1, 1.0),
    "target_ms": (1.0, math.inf),
}
"""The numeric settings' ranges (the panel's own bounds)."""


@dataclass
class ViewSettings:
    """How the scene is shown: not part of the document, not undone, not saved in the scene."""

    renderer: str = "lightfield"
    """Main renderer, one of RENDERERS."""
    compare: str = "off"
    """One of COMPARE_MODES."""
    compare_renderer: str = "exact"
    """Second renderer of a split or side-by-side view."""
    split: float = 0.5
    """Split slider position, fraction of the width from the left."""
    debug: str | None = None
    """Light-field debug output (None = the shaded image)."""
    debug_light: int = 0
    """Light whose shadow mask the "shadow" debug output shows."""
    mesh_closeups: bool = True
    """Draw objects whose field texels span several pixels as their meshes (the "mesh" debug
    output tints those pixels)."""
    mesh_thin_parts: bool = True
    """Objects whose fields are too coarse for their thin parts are drawn as their meshes at
    every distance."""
    mesh_shadows: bool = True
    """Objects drawn as their meshes cast their shadows from their meshes (shadow maps)."""
    field_maps: str = "auto"
    """Shadows between objects: "auto", "on" (the lights' shadow maps of the fields) or
    "off" (per-pair shadow volumes): ``LightFieldOptions.field_maps``."""
    field_map_mib: float = 0.0
    """The GPU memory those maps may take, MiB, 0 for what the lights need:
    ``LightFieldOptions.field_map_mib``."""
    heat_map: bool = False
    """Show the FLIP error map of the main renderer against the exact image (when computed)."""
    render_scale: float = 1.0
    """Fraction of the window resolution the 3D view renders at (upscaled when shown)."""
    adaptive: bool = True
    """Lower the render scale while the scene changes so a frame stays near ``target_ms``;
    render at ``render_scale`` again once it stops changing."""
    target_ms: float = 50.0
    """Frame-time goal of the adaptive scale."""
    markers: bool = True
    """Draw light markers and the selection outline."""
    gizmo: str = "translate"
    """One of GIZMO_MODES."""
    panels: bool = True
    """Show the GUI panels (F1 hides them)."""

    def update(self, changes: Mapping[str, object]) -> None:
        """Set the settings ``changes`` names (a script's or ``--view``'s), each checked
        against its type, its choices (``CHOICES``) or its range (``RANGES``) first, so that
        a bad one is refused by name and none is set."""
        kinds = {f.name: f.type for f in fields(self)}
        checked = {}
        for name, value in changes.items():
            if name not in kinds:
                raise LightslabError(f"unknown view setting {name!r}; expected one of {sorted(kinds)}")
            checked[name] = _checked(name, kinds[name], value)
        for name, value in checked.items():
            setattr(self, name, value)


def _checked(name: str, kind: str, value: object) -> object:
    """``value`` for the setting ``name`` of annotation ``kind``, or a ``LightslabError``
    saying what it takes."""
    if name in CHOICES:
        if value not in CHOICES[name] or isinstance(value, bool):
            choices = ", ".join("null" if c is None else repr(c) for c in CHOICES[name])
            raise LightslabError(f"view setting {name!r}: expected one of {choices}; got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise LightslabError(f"view setting {name!r}: expected true or false; got {value!r}")
        return value
    lo, hi = RANGES[name]
    whole = kind == "int"
    number = isinstance(value, int) if whole else isinstance(value, (int, float))
    if isinstance(value, bool) or not number or not lo <= value <= hi:
        what = "a whole number" if whole else "a number"
        to = "" if hi == math.inf else f" to {hi:g}"
        raise LightslabError(f"view setting {name!r}: expected {what} from {lo:g}{to}; got {value!r}")
    return int(value) if whole else float(value)
