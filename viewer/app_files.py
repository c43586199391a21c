"""The viewer's file actions (``FileActions``, a base class of ``app.Viewer``): meshes and
bundles onto the GPU, open and save a scene, open a bundle, bake now, and the shaders'
reload, by hand (F5) and by itself when a file in the shader folder changes.

Every action that can fail says why in the message panel and leaves the current state as it
was: a scene that does not load keeps the edited one, a bundle that does not match keeps the
light fields there were (or the raster renderer when there were none).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bake.baker import bake_scene
from lightslab.bake.budget import fit_budget
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_read import check_bundle_against_scene, read_bundle
from lightslab.bake.cache import cached_bundle, default_bundle_path
from lightslab.core.demo import load_any_scene
from lightslab.core.errors import LightslabError
from lightslab.core.scene import Scene
from lightslab.core.scene_load import find_assets_dir
from lightslab.core.scene_save import save_scene
from lightslab.gl.shaders import shader_folder
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer

__all__ = ["SHADER_POLL_SECONDS", "FileActions"]

SHADER_POLL_SECONDS = 1.0
"""How often the shader folder is checked for edits (hot reload during development)."""


class FileActions:
    """Scene, bundle and shader files of ``Viewer`` (the attributes annotated here are set up
    there)."""

    ctx: Any
    state: Any
    spec: str | None
    bundle: Any
    lf: Any
    lf_error: str | None
    meshes: Any
    shaders: Any
    recent: Any
    set_renderer: Callable[[str], None]

    def __init__(self) -> None:
        super().__init__()
        self.object_bounds: dict[str, np.ndarray] = {}
        """Object-space bounds of each object's mesh, by name (outlines)."""
        self.shader_stamp: tuple = ()
        """Names and modification times of the shader files last compiled."""
        self.shader_blocked: tuple | None = None
        """The ``shader_stamp`` whose shaders failed to compile (None: none failed)."""
        self._shader_checked = 0.0

    # ------------------------------------------------------------------ meshes and bundles
    def load_meshes(self, scene: Scene) -> dict[str, str]:
        """Upload every object's mesh (picking, raster, outlines); name -> content hash."""
        hashes = {}
        for obj in scene.objects:
            gpu = self.meshes.for_object(obj)
            hashes[obj.name] = gpu.content_hash
            self.object_bounds[obj.name] = gpu.bounds
        return hashes

    def attach_bundle(self, bundle: Any, scene: Scene) -> bool:
        """Use ``bundle`` for the light-field renderer if it fits ``scene``; else say why and
        keep what was there."""

        try:
            hashes = self.load_meshes(scene)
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

    # ------------------------------------------------------------------ scene files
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
            self.load_meshes(scene)
        except LightslabError as exc:
            self.state.log("error", f"cannot open {path}: {exc}")
            return False

        bundle, why = cached_bundle(path, scene)
        if bundle is None:
            why += " (or Render > Bake now)"
        self.state.replace_scene(scene, None if path == "@demo" else scene.path)
        self.spec = path
        self.object_bounds = {}
        self.load_meshes(scene)
        if path != "@demo":
            self.recent.add(path)
        if bundle is None or not self.attach_bundle(bundle, scene):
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
        return self.attach_bundle(bundle, self.state.scene)

    def bake_now(self) -> None:
        """Bake the current scene on the window's context (blocks the window meanwhile)."""

        spec = self.spec or "@scene"
        path = default_bundle_path(spec)
        write_bundle(path, bake_scene(fit_budget(self.state.scene, None)[0], ctx=self.ctx))
        if self.attach_bundle(read_bundle(path), self.state.scene):
            self.state.log("info", f"baked {path}")
            self.set_renderer("lightfield")

    # ------------------------------------------------------------------ shaders
    def reload_shaders(self) -> None:
        for cache in self._shader_caches():
            cache.invalidate()
        self.shader_blocked = None
        self.state.view_changed()
        self.state.log("info", "shaders reloaded")

    def _shader_caches(self) -> list[Any]:
        caches = [self.shaders]
        if self.lf is not None:
            caches.append(self.lf.shaders)
        return caches

    @staticmethod
    def shader_signature() -> tuple:
        """Names and modification times of the files in the shader folder."""
        root = shader_folder()
        return tuple(
            sorted(
                (p.name, p.stat().st_mtime_ns)
                for p in root.iterdir()
                if p.suffix in (".glsl", ".vert", ".frag")
            )
        )

    def poll_shaders(self) -> None:
        """Hot reload: a shader file changed on disk -> recompile on the next frame."""
        now = time.perf_counter()
        if now - self._shader_checked < SHADER_POLL_SECONDS:
            return
        self._shader_checked = now
        stamp = self.shader_signature()
        if stamp != self.shader_stamp:
            self.shader_stamp = stamp
            for cache in self._shader_caches():
                cache.invalidate()
            self.shader_blocked = None
            self.state.view_changed()
