"""Instances: objects that share light fields (docs/METHOD.md §4, docs/SCENE.md §3 Bundles).

The fields of an object depend on its mesh's geometry, its albedo and the bake settings. Two
kinds of sharing follow:

- **Uniform colour.** A mesh whose albedo is one colour everywhere (no texture, every vertex
  of every part the same colour: the scene's ``albedo`` × the material's base colour) is baked
  white, and the colour becomes the object's ``tint``, a linear factor the renderer applies to
  the decoded albedo. Its fields are keyed by the geometry alone (``geometry_hash``), so all
  objects of one mesh in any uniform colours share one bake, one container in the bundle and
  one copy on the GPU; changing such an object's colour changes its tint, not its fields. Baked
  white, the stored albedo is exactly 1 on every hit texel (supersampled silhouettes average
  hits only, and dilation spreads hit values), so tint × decoded albedo is the colour to the
  16-bit quantisation of the coloured bake.
- **Same geometry, own albedo.** A textured or vertex-coloured object keeps its own ambient
  field (tint 1); its geometry arrays are shared with any other bake of the same geometry and
  settings whose geometry came out identical (``share_equal_geometry``), in memory.

The identity of a white-baked field is ``geometry_hash`` (prefixed ``white-``, so it never
equals an ``ObjectMesh.content_hash``); ``entry_tint`` tells whether a bundle entry with such
a hash fits a scene object and with which tint.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from lightslab.bake.fields import ObjectFields
from lightslab.core.mesh import MeshPart, ObjectMesh, load_object_mesh
from lightslab.core.scene import ObjectDesc

__all__ = [
    "INSTANCES_FEATURE",
    "WHITE",
    "WHITE_PREFIX",
    "BakeIdentity",
    "bake_identity",
    "entry_tint",
    "geometry_hash",
    "instance_features",
    "share_containers",
    "share_equal_geometry",
    "uniform_color",
]

WHITE_PREFIX = "white-"
"""Prefix of the mesh hash of fields baked white (tinted per object)."""

WHITE = (1.0, 1.0, 1.0)

INSTANCES_FEATURE = "instances"
"""Manifest feature: some object has a tint other than 1, or uses another object's container."""


def uniform_color(mesh: ObjectMesh) -> tuple[float, float, float] | None:
    """The mesh's albedo when it is one linear colour everywhere, else None (a texture, or
    colours that differ between vertices or parts)."""
    colour = None
    for p in mesh.parts:
        if p.texture is not None or len(p.colors) == 0:
            return None
        c = p.colors[0]
        if not np.all(p.colors == c):
            return None
        if colour is None:
            colour = c
        elif not np.array_equal(colour, c):
            return None
    return None if colour is None else tuple(float(x) for x in colour)


def geometry_hash(mesh: ObjectMesh) -> str:
    """SHA-256 over the parts' positions, normals and faces (not colours, texture coordinates
    or textures), prefixed ``WHITE_PREFIX``: the identity of the mesh's white bake."""
    h = hashlib.sha256(b"lightslab geometry\0")
    for p in mesh.parts:
        for a in (p.positions, p.normals, p.faces):
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
    return WHITE_PREFIX + h.hexdigest()


@dataclass(frozen=True)
class BakeIdentity:
    hash: str
    """What the fields are keyed by (``ObjectFields.mesh_hash``)."""
    tint: tuple[float, float, float]
    """The object's tint over those fields."""
    mesh: ObjectMesh
    """The mesh to bake: white for a uniform colour, else the object's own."""
    geometry: str
    """``geometry_hash`` of the mesh (shared geometry arrays are looked up by it)."""


_IDENTITIES: dict[str, BakeIdentity] = {}


def _white(mesh: ObjectMesh, key: str) -> ObjectMesh:
    parts = [
        MeshPart(
            positions=p.positions,
            normals=p.normals,
            uvs=None,
            colors=np.ones_like(p.colors),
            faces=p.faces,
            texture=None,
        )
        for p in mesh.parts
    ]
    white = ObjectMesh(name=mesh.name, parts=parts, bounds=mesh.bounds)
    white.__dict__["content_hash"] = key  # its identity: what bake_object records as mesh_hash
    return white


def bake_identity(mesh: ObjectMesh) -> BakeIdentity:
    """How ``mesh`` is baked and keyed (memoised by ``mesh.content_hash``)."""
    found = _IDENTITIES.get(mesh.content_hash)
    if found is not None:
        return found
    geo = geometry_hash(mesh)
    colour = uniform_color(mesh)
    if colour is None:
        ident = BakeIdentity(mesh.content_hash, WHITE, mesh, geo)
    else:
        ident = BakeIdentity(geo, colour, _white(mesh, geo), geo)
    if len(_IDENTITIES) >= 1024:
        _IDENTITIES.pop(next(iter(_IDENTITIES)))
    _IDENTITIES[mesh.content_hash] = ident
    return ident


def entry_tint(mesh_hash: str, obj: ObjectDesc) -> tuple[float, float, float] | None:
    """The tint under which fields baked white with ``mesh_hash`` render scene object ``obj``,
    or None when they do not fit it (another geometry, or a colour that is not uniform)."""
    if not mesh_hash.startswith(WHITE_PREFIX):
        return None
    ident = bake_identity(load_object_mesh(obj))
    return ident.tint if ident.hash == mesh_hash else None


def share_equal_geometry(fields: ObjectFields, earlier: ObjectFields | None) -> None:
    """Give ``fields`` the geometry arrays of an earlier bake of the same geometry and
    settings, slab by slab, wherever they are identical (in place)."""
    if earlier is None or earlier is fields:
        return
    for k, sf in fields.slabs.items():
        old = earlier.slabs.get(k)
        if old is not None and old.geometry is not sf.geometry and np.array_equal(old.geometry, sf.geometry):
            fields.slabs[k] = replace(sf, geometry=old.geometry)


# --------------------------------------------------------------------------- bundles


def share_containers(prepared: list, existing: Mapping[str, str] | None = None) -> None:
    """Store each distinct container once: an object whose content digest equals an earlier
    one's (or that of a container in ``existing``, digest -> file of the bundle being updated)
    names that file, and its ``pieces`` become None (nothing to write). ``prepared`` are
    ``bundle._Prepared``; the digest is the second part of ``entry["file"]``."""
    owners: dict[str, str] = dict(existing or {})
    for p in prepared:
        digest = p.entry["file"].rsplit(".", 2)[-2]
        if digest in owners:
            p.entry["file"] = owners[digest]
            p.pieces = None
        else:
            owners[digest] = p.entry["file"]


def instance_features(entries: list[dict]) -> list[str]:
    """``[INSTANCES_FEATURE]`` when a reader that ignores tints or shared containers would
    render the bundle wrongly, else []."""
    for e in entries:
        own = e["file"].split("/", 1)[-1].rsplit(".", 2)[0] == e["name"]
        if not own or tuple(e.get("tint", WHITE)) != WHITE:
            return [INSTANCES_FEATURE]
    return []
