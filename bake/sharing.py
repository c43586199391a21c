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
- **Textures and vertex colours, any albedo.** The albedo of a textured or vertex-coloured
  object is its ``albedo`` key × texture × vertex colour, linear in the key. Such a mesh is
  baked with the key at 1 (``load_object_mesh(obj, WHITE)``), and the key becomes the tint:
  objects of one textured mesh in any albedo share one bake (``object_identity``). Its
  geometry arrays are shared with any other bake of the same geometry and settings whose
  geometry came out identical (``share_equal_geometry``), in memory: a vertex-coloured mesh
  and the uniform one of its geometry bake their ambient fields apart, their geometry once.

The identity of a white-baked field is ``geometry_hash`` (prefixed ``white-``), that of a
textured or vertex-coloured one the content hash of its mesh with the key at 1 (prefixed
``tinted-``), so neither equals an ``ObjectMesh.content_hash``; ``entry_tint`` tells whether
a bundle entry with such a hash fits a scene object and with which tint.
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
    "TINTED_PREFIX",
    "WHITE",
    "WHITE_PREFIX",
    "BakeIdentity",
    "bake_identity",
    "entry_tint",
    "geometry_hash",
    "instance_features",
    "object_identity",
    "share_containers",
    "share_equal_geometry",
    "uniform_color",
]

WHITE_PREFIX = "white-"
"""Prefix of the mesh hash of fields baked white (tinted per object)."""

TINTED_PREFIX = "tinted-"
"""Prefix of the mesh hash of a textured or vertex-coloured mesh's fields baked with the
object's ``albedo`` key at 1 (tinted per object by that key)."""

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


def _keyed(mesh: ObjectMesh, key: str) -> ObjectMesh:
    """``mesh``'s parts under another identity: what ``bake_object`` records as its mesh_hash."""
    keyed = ObjectMesh(name=mesh.name, parts=mesh.parts, bounds=mesh.bounds)
    keyed.__dict__["content_hash"] = key
    return keyed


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
    return _keyed(ObjectMesh(name=mesh.name, parts=parts, bounds=mesh.bounds), key)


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


def object_identity(obj: ObjectDesc) -> BakeIdentity:
    """How scene object ``obj`` is baked and keyed: a uniform colour baked white, the colour
    its tint (``bake_identity``); a textured or vertex-coloured mesh baked with its ``albedo``
    key at 1, the key its tint, so that its objects in any albedo share one bake."""
    mesh = load_object_mesh(obj)
    ident = bake_identity(mesh)
    if ident.hash != mesh.content_hash:
        return ident  # (a uniform colour)
    plain = load_object_mesh(obj, WHITE)
    key = TINTED_PREFIX + plain.content_hash
    found = _IDENTITIES.get(key)
    if found is None:
        found = BakeIdentity(key, WHITE, _keyed(plain, key), ident.geometry)
        if len(_IDENTITIES) >= 1024:
            _IDENTITIES.pop(next(iter(_IDENTITIES)))
        _IDENTITIES[key] = found
    return replace(found, tint=tuple(float(a) for a in obj.albedo))


def entry_tint(mesh_hash: str, obj: ObjectDesc) -> tuple[float, float, float] | None:
    """The tint under which fields baked white or with the albedo key at 1 (``mesh_hash``)
    render scene object ``obj``, or None when they do not fit it (another geometry, another
    texture or vertex colours, or one and not the other)."""
    if not mesh_hash.startswith((WHITE_PREFIX, TINTED_PREFIX)):
        return None
    ident = object_identity(obj)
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
