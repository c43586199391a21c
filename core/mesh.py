"""Meshes of rigid objects: built-in primitives and files loaded through trimesh.

Everything is brought into one form, ``ObjectMesh``: a list of ``MeshPart`` (one per
material), in the object's own frame (the file's node transforms applied, the scene's
placement not). Albedo at a surface point = interpolated ``colors`` × ``texture(uv)``;
``colors`` already holds the object albedo × vertex colour × material base colour, so every
renderer and the baker shade from the same numbers.

Primitive conventions (extending docs/SCENE.md): every primitive is centred at the origin;
capsule and cylinder stand along +y (``height`` is the capsule's distance between its cap
centres, as in trimesh, so its total height is ``height + 2 * radius``; the cylinder's
``height`` is its total height); the torus lies in the xz plane; the plane lies in xz at
y = 0 with its normal +y and ``size`` = [x, z] (or one number for a square).
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from lightslab.core.color import srgb_decode
from lightslab.core.errors import MeshError
from lightslab.core.gltf_import import load_gltf_node
from lightslab.core.scene import ObjectDesc, Primitive

_Y_UP = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])  # +z axis -> +y axis
_TRIMESH_DEFAULT_DIFFUSE = (102, 102, 102)


@dataclass
class MeshPart:
    positions: np.ndarray
    """(N, 3) float32, object space."""
    normals: np.ndarray
    """(N, 3) float32, unit shading normals."""
    uvs: np.ndarray | None
    """(N, 2) float32 texture coordinates, or None."""
    colors: np.ndarray
    """(N, 3) float32 linear albedo (object albedo × vertex colour × material colour)."""
    faces: np.ndarray
    """(M, 3) uint32."""
    texture: np.ndarray | None
    """(H, W, 3) float32 linear RGB, row 0 = v 0 (GL upload order, repeat wrap), or None."""


@dataclass
class ObjectMesh:
    name: str
    parts: list[MeshPart]
    bounds: np.ndarray
    """(2, 3) float64 min / max corner in object space."""

    @property
    def triangle_count(self) -> int:
        return int(sum(len(p.faces) for p in self.parts))

    @functools.cached_property
    def content_hash(self) -> str:
        """SHA-256 over geometry and material: a bundle is valid for a mesh iff this matches."""
        h = hashlib.sha256()
        for p in self.parts:
            for a in (p.positions, p.normals, p.uvs, p.colors, p.faces, p.texture):
                if a is None:
                    h.update(b"none")
                else:
                    a = np.ascontiguousarray(a)
                    h.update(str((a.dtype.str, a.shape)).encode())
                    h.update(a.tobytes())
        return h.hexdigest()

    def merged(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (N,3), faces (M,3), part index per face (M,)) over all parts."""
        pos, fac, pid, base = [], [], [], 0
        for i, p in enumerate(self.parts):
            pos.append(p.positions)
            fac.append(p.faces.astype(np.int64) + base)
            pid.append(np.full(len(p.faces), i, dtype=np.int32))
            base += len(p.positions)
        return np.concatenate(pos), np.concatenate(fac), np.concatenate(pid)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """Colours stored as sRGB (textures, vertex colours, glTF factors), decoded in float32."""
    return srgb_decode(np.asarray(c, dtype=np.float32))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return (v / np.where(n > 1e-20, n, 1.0)).astype(np.float32)


def _flat(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unshared vertices with face normals: hard edges (boxes, planes)."""
    v = m.vertices[m.faces].reshape(-1, 3)
    n = np.repeat(m.face_normals, 3, axis=0)
    f = np.arange(len(v)).reshape(-1, 3)
    return v, n, f


def primitive_mesh(prim: Primitive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, normals, faces) of a built-in primitive (conventions in the module doc)."""
    p = prim.params
    t = prim.type
    if t == "box":
        return _flat(trimesh.creation.box(extents=[float(x) for x in p["extents"]]))
    if t == "plane":
        size = p["size"]
        sx, sz = (float(size), float(size)) if np.isscalar(size) else (float(size[0]), float(size[1]))
        v = np.array([[-sx, 0, -sz], [sx, 0, -sz], [sx, 0, sz], [-sx, 0, sz]]) / 2
        f = np.array([[0, 2, 1], [0, 3, 2]])
        return v, np.tile([0.0, 1.0, 0.0], (4, 1)), f
    if t == "sphere":
        m = trimesh.creation.icosphere(subdivisions=int(p.get("subdivisions", 3)), radius=float(p["radius"]))
        return m.vertices, m.vertices / float(p["radius"]), m.faces
    if t == "capsule":
        m = trimesh.creation.capsule(height=float(p["height"]), radius=float(p["radius"]), count=[32, 32])
        m.apply_transform(_Y_UP)
        return m.vertices, m.vertex_normals, m.faces
    if t == "cylinder":
        m = trimesh.creation.cylinder(radius=float(p["radius"]), height=float(p["height"]), sections=48)
        m.apply_transform(_Y_UP)
        m = trimesh.graph.smooth_shade(m, angle=np.radians(30))
        return m.vertices, m.vertex_normals, m.faces
    if t == "torus":
        m = trimesh.creation.torus(
            major_radius=float(p["major_radius"]),
            minor_radius=float(p["minor_radius"]),
            major_sections=64,
            minor_sections=32,
        )
        m.apply_transform(_Y_UP)
        return m.vertices, m.vertex_normals, m.faces
    raise MeshError(f"unknown primitive type {t!r}")


def _image_to_texture(img) -> np.ndarray | None:
    if img is None:
        return None
    a = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    if a.shape[0] <= 2 and a.shape[1] <= 2:  # trimesh's placeholder for "uv but no image"
        return None
    return np.ascontiguousarray(srgb_to_linear(a)[::-1])


def _part_from_trimesh(m: trimesh.Trimesh, transform: np.ndarray, albedo, where: str) -> MeshPart | None:
    if len(m.faces) == 0:
        return None
    v = np.asarray(m.vertices, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(v), axis=1)))
        raise MeshError(f"{where}: {bad} vertices are NaN or infinite")
    normals = np.asarray(m.vertex_normals, dtype=np.float64)
    bad_n = ~np.all(np.isfinite(normals), axis=1) | (np.linalg.norm(normals, axis=1) < 1e-12)
    if bad_n.any():  # missing or degenerate normals: fall back to the area-weighted ones
        normals = normals.copy()
        # the normals trimesh computes for a mesh without any (angle-weighted face normals)
        computed = trimesh.Trimesh(m.vertices, m.faces, process=False).vertex_normals
        normals[bad_n] = computed[bad_n]
        still = np.linalg.norm(normals, axis=1) < 1e-12  # a vertex of zero-area faces only
        normals[still] = [0.0, 1.0, 0.0]
    v = trimesh.transformations.transform_points(v, transform)
    normals = normals @ np.linalg.inv(transform[:3, :3])  # inverse-transpose, row vectors
    n = len(v)
    colors = np.ones((n, 3), dtype=np.float32)
    uvs = None
    texture = None
    vis = m.visual
    if isinstance(vis, trimesh.visual.ColorVisuals):
        if vis.kind == "vertex":
            colors = srgb_to_linear(np.asarray(vis.vertex_colors)[:, :3] / 255.0)
        elif vis.kind == "face":
            # Face colours: give each face its own vertices so the colour stays per face.
            fc = srgb_to_linear(np.asarray(vis.face_colors)[:, :3] / 255.0)
            idx = m.faces.reshape(-1)
            v, normals = v[idx], normals[idx]
            colors = np.repeat(fc, 3, axis=0)
            faces = np.arange(len(idx)).reshape(-1, 3)
            return _finish(v, normals, None, colors, faces, None, albedo)
    elif isinstance(vis, trimesh.visual.TextureVisuals):
        mat = vis.material
        if vis.uv is not None and len(vis.uv) == n:
            uvs = np.asarray(vis.uv, dtype=np.float32)
        factor = np.ones(3, dtype=np.float32)
        if isinstance(mat, trimesh.visual.material.PBRMaterial):
            texture = _image_to_texture(mat.baseColorTexture)
            if mat.baseColorFactor is not None:
                # glTF base colour factors are linear already
                factor = np.asarray(mat.baseColorFactor[:3], dtype=np.float32) / 255.0
        elif isinstance(mat, trimesh.visual.material.SimpleMaterial):
            texture = _image_to_texture(getattr(mat, "image", None))
            d = getattr(mat, "diffuse", None)
            if d is not None and (texture is not None or tuple(d[:3]) != _TRIMESH_DEFAULT_DIFFUSE):
                factor = srgb_to_linear(np.asarray(d[:3], dtype=np.float32) / 255.0)
        if uvs is None:
            texture = None
        colors = np.tile(factor, (n, 1))
    return _finish(v, normals, uvs, colors, np.asarray(m.faces), texture, albedo)


def _finish(v, normals, uvs, colors, faces, texture, albedo) -> MeshPart:
    return MeshPart(
        positions=np.ascontiguousarray(v, dtype=np.float32),
        normals=_unit(np.asarray(normals, dtype=np.float64)),
        uvs=None if uvs is None else np.ascontiguousarray(uvs, dtype=np.float32),
        colors=np.ascontiguousarray(colors * np.asarray(albedo, dtype=np.float32), dtype=np.float32),
        faces=np.ascontiguousarray(faces, dtype=np.uint32),
        texture=texture,
    )


def _split_node(mesh_path: Path) -> tuple[Path, str | None]:
    s = str(mesh_path)
    if "#" in s:
        file, node = s.rsplit("#", 1)
        return Path(file), node
    return mesh_path, None


@functools.lru_cache(maxsize=16)
def _read_scene(path: str, mtime: float) -> trimesh.Scene:
    """The file as trimesh reads it, parsed once for every node and albedo taken from it (the
    parts copy what they use)."""
    # trimesh's processing silently drops NaN vertices (and their faces): look at the raw file
    # first, so that such a mesh is refused instead of rendered with holes.
    raw = trimesh.load(path, force="scene", process=False)
    for gname, geom in raw.geometry.items():
        v = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))), dtype=np.float64)
        if v.size and not np.all(np.isfinite(v)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(v), axis=1)))
            raise MeshError(f"{path}: {bad} vertices of {gname!r} are NaN or infinite")
    return trimesh.load(path, force="scene")


@functools.lru_cache(maxsize=64)
def _load_file_cached(path: str, mtime: float, node: str | None, albedo: tuple) -> list[MeshPart]:
    where = path if node is None else f"{path}#{node}"
    try:
        if node is not None and path.lower().endswith((".glb", ".gltf")):
            # Only the node's own geometry, in its own frame (its children are other objects).

            loaded = load_gltf_node(path, node)
        else:
            loaded = _read_scene(path, mtime)
    except MeshError:
        raise
    except Exception as e:  # trimesh raises many types for unreadable files
        raise MeshError(f"{where}: cannot read mesh ({type(e).__name__}: {e})") from None
    parts: list[MeshPart] = []
    graph = loaded.graph
    names = list(graph.nodes_geometry)
    base_inv = np.eye(4)
    if node is not None and not path.lower().endswith((".glb", ".gltf")):
        if node not in graph.nodes:
            raise MeshError(f"{where}: no node named {node!r} (nodes with geometry: {names})")
        base_inv = np.linalg.inv(graph.get(node)[0])
        below = set(graph.transforms.successors(node)) | {node}
        names = [n for n in names if n in below]
    for nname in names:
        transform, gname = graph[nname]
        geom = loaded.geometry[gname]
        if not isinstance(geom, trimesh.Trimesh):
            continue  # point clouds and paths have no surface
        part = _part_from_trimesh(geom, base_inv @ transform, albedo, where)
        if part is not None:
            parts.append(part)
    if not parts:
        raise MeshError(f"{where}: the file holds no triangles")
    return parts


def _mesh_key(obj: ObjectDesc, albedo: tuple[float, float, float] | None = None) -> tuple:
    albedo = tuple(float(a) for a in (obj.albedo if albedo is None else albedo))
    if obj.mesh is not None:
        file, node = _split_node(Path(obj.mesh))
        if not file.is_file():
            raise MeshError(f"{obj.name}: mesh file {file} does not exist")
        return ("file", str(file.resolve()), os.path.getmtime(file), node, albedo)
    if obj.primitive is not None:
        return ("primitive", obj.primitive.type, repr(sorted(obj.primitive.params.items())), albedo)
    raise MeshError(f"{obj.name}: neither a mesh nor a primitive")


_MESH_CACHE: dict[tuple, ObjectMesh] = {}


def _load_uncached(key: tuple, prim: Primitive | None) -> ObjectMesh:
    if key[0] == "file":
        _, path, mtime, node, albedo = key
        parts = _load_file_cached(path, mtime, node, albedo)
    else:
        v, n, f = primitive_mesh(prim)
        ones = np.ones((len(v), 3), dtype=np.float32)
        parts = [_finish(v, n, None, ones, f, None, key[3])]
    allpos = np.concatenate([p.positions for p in parts])
    bounds = np.stack([allpos.min(axis=0), allpos.max(axis=0)]).astype(np.float64)
    if not np.all(np.isfinite(bounds)):
        raise MeshError(f"{key[1]}: non-finite vertex positions")
    return ObjectMesh(name=str(key[1]), parts=list(parts), bounds=bounds)


def load_object_mesh(obj: ObjectDesc, albedo: tuple[float, float, float] | None = None) -> ObjectMesh:
    """The object's mesh in its own frame (``albedo``: in place of the object's, when given).

    Cached per file (path, mtime, node) or primitive, and albedo: every renderer calls this
    every frame, and the same ``ObjectMesh`` (treat it as read-only) comes back, so its
    ``content_hash`` is computed once.
    """
    key = _mesh_key(obj, albedo)
    mesh = _MESH_CACHE.get(key)
    if mesh is None:
        if len(_MESH_CACHE) >= 128:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
        mesh = _load_uncached(key, obj.primitive if key[0] == "primitive" else None)
        _MESH_CACHE[key] = mesh
    return mesh
