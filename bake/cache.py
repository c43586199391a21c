"""Where bakes land when the user names no bundle, and how a bundle is matched to a scene.

``lightslab render --renderer lightfield``, ``lightslab view`` and ``lightslab demo`` without
``--bundle`` use a per-scene cache folder. A cached bake is used only when it still matches
the scene's meshes and materials (``bundle_read.check_bundle_against_scene``); otherwise it is
baked again, and stderr says which happened.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

from lightslab.bake.baker import bake_scene
from lightslab.bake.budget import fit_budget
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_format import SLAB_COMPONENTS
from lightslab.bake.bundle_read import Bundle, check_bundle_against_scene, read_bundle
from lightslab.bake.vq_codec import CompressedFields
from lightslab.core.demo import DEMO
from lightslab.core.errors import BundleError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Scene

"""Scene spec of the shipped demo scene."""


def default_bundle_path(spec: str) -> Path:
    """The cache path of a scene spec (a file path or ``@demo``)."""
    root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "lightslab" / "bundles"
    key = spec if spec == DEMO else str(Path(spec).resolve())
    stem = "demo" if spec == DEMO else Path(spec).stem
    return root / f"{stem}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.lsb"


def mesh_hashes(scene: Scene) -> dict[str, str]:
    return {o.name: load_object_mesh(o).content_hash for o in scene.objects}


def open_bundle(path: str | Path, scene: Scene) -> Bundle:
    """A bundle checked against the scene: BundleError naming the object and why when not."""
    bundle = read_bundle(path)
    check_bundle_against_scene(bundle, scene, mesh_hashes(scene))
    return bundle


def cached_bundle(spec: str, scene: Scene) -> tuple[Bundle | None, str]:
    """The usable cached bake of a scene, or (None, why not) — nothing is baked here."""
    path = default_bundle_path(spec)
    if not path.exists():
        return None, f"no baked light fields for {spec} (cache {path}): run `lightslab bake {spec}`"
    try:
        found = open_bundle(path, scene)
    except BundleError as e:
        return None, f"the cached bake does not match the scene ({e})"
    older = sorted(n for n, f in found.objects.items() if _older_ambient(f))
    if older:  # a bundle given by name is used as it is; the cache is brought up to date
        return None, f"the cached bake has 8-bit ambient fields ({', '.join(older)}), baked before 16-bit"
    return found, f"using the cached bake {path}"


def _older_ambient(f) -> bool:
    """Uncompressed fields baked before 16-bit ambient (the cache holds ``bake_scene``'s
    uncompressed bakes only; a VQ bundle is always named by the user)."""
    if isinstance(f, CompressedFields):
        return False
    return any(sf.ambient.dtype != SLAB_COMPONENTS["ambient"] for sf in f.slabs.values())


def bundle_for_scene(spec: str, scene: Scene, bundle: str | Path | None = None, *, ctx=None) -> Bundle:
    """``bundle`` (checked against the scene), else the cached bake, baked now when missing or
    stale. What happened is said on stderr."""
    if bundle is not None:
        return open_bundle(bundle, scene)
    found, why = cached_bundle(spec, scene)
    if found is not None:
        print(f"no --bundle given: {why}", file=sys.stderr)
        return found
    path = default_bundle_path(spec)
    print(f"{why}; baking {spec} into the cache {path}", file=sys.stderr)

    write_bundle(path, bake_scene(fit_budget(scene, None)[0], ctx=ctx))
    return open_bundle(path, scene)
