"""The viewer's view settings (renderer, comparison, debug output, resolution, markers, gizmo)
and the choices each takes."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["COMPARE_MODES", "DEBUG_OUTPUTS", "GIZMO_MODES", "RENDERERS", "ViewSettings"]

RENDERERS = ("lightfield", "raster", "exact")
"""Renderers the viewer can show (docs/SCENE.md §3: lightfield, raster, truth = exact)."""
COMPARE_MODES = ("off", "split", "side")
"""One renderer; a split slider between two; two side by side."""
DEBUG_OUTPUTS = (None, "ambient", "diffuse", "shadow", "depth", "slab", "normal", "mesh")
"""The light-field renderer's debug outputs (``lightfield.DEBUG_MODES``)."""
GIZMO_MODES = ("translate", "rotate", "off")
"""What the gizmo does to the selection (lights only translate)."""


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
