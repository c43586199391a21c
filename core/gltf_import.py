"""A glTF 2.0 scene (.glb / .gltf) as a lightslab scene: one rigid object per mesh node.

Why: glTF files are where real multi-part scenes come from (a truck and its wheels); each
node is a natural rigid object with its own light fields, placed by its world transform.

Node references. An object built from node ``n`` of ``truck.glb`` has
``mesh = "truck.glb#<ref>"``, where ``<ref>`` is the node's ``name`` when that is unique in
the file, else the node's index (``"3"``) — the same frame name trimesh gives the node in its
scene graph. ``load_gltf_node(file, ref)`` returns *only that node's own geometry* (its mesh's
primitives, not its children's), in the node's local frame, so that ``model_matrix()`` of
the imported object reproduces the node's world placement.

Scale. An object's scale is uniform (docs/SCENE.md), a glTF node's world transform need not be.
The world linear part L is split by polar decomposition L = R · s · K (R a rotation, s > 0
uniform, K symmetric with det 1, times a mirror when det L < 0). R and s go to the object; a
non-identity K (non-uniform scale, shear or mirror) is applied to the node geometry by
``load_gltf_node``, so the placement stays exact and the object stays rigid.

Lights (KHR_lights_punctual, read from the JSON chunk ourselves since trimesh drops them):
point and spot become ``Light``s (direction = the node's -z); a directional light becomes a
far point light with the same illuminance at the scene centre (a warning says so). With no
lights a default key light is added; with no perspective camera the bounds are framed.
Warnings go to stderr.
"""

from __future__ import annotations

import copy
import io
import json
import math
import re
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from lightslab.core.errors import MeshError, SceneError
from lightslab.core.geometry import matrix_to_quat, normalize, quat_to_matrix
from lightslab.core.scene import Camera, Light, ObjectDesc, Scene

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_RESIDUAL_TOL = 1e-6


class GltfError(MeshError):
    """A glTF file cannot be read, or a node reference names no node."""

    def __init__(self, message: str, node_missing: bool = False) -> None:
        super().__init__(message)
        self.node_missing = node_missing


@dataclass
class GltfFile:
    path: Path
    header: dict
    """The parsed JSON."""
    binary: bytes | None
    """The GLB BIN chunk (None for .gltf)."""

    @property
    def nodes(self) -> list[dict]:
        return self.header.get("nodes", [])


def read_gltf(path: str | Path) -> GltfFile:
    """Parse the JSON of a .glb (header + chunks, per the glTF 2.0 spec) or a .gltf file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise GltfError(f"{path}: cannot read ({e.strerror})") from None
    binary = None
    try:
        if data[:4] == b"glTF":
            magic, version, length = struct.unpack_from("<III", data, 0)
            if version != 2:
                raise GltfError(f"{path}: glTF version {version}, expected 2")
            offset, chunks = 12, {}
            while offset + 8 <= min(length, len(data)):
                clen, ctype = struct.unpack_from("<II", data, offset)
                chunks.setdefault(ctype, data[offset + 8 : offset + 8 + clen])
                offset += 8 + clen
            if _CHUNK_JSON not in chunks:
                raise GltfError(f"{path}: GLB without a JSON chunk")
            header = json.loads(chunks[_CHUNK_JSON].decode("utf-8"))
            binary = chunks.get(_CHUNK_BIN)
        else:
            header = json.loads(data.decode("utf-8"))
    except (struct.error, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GltfError(f"{path}: not a readable glTF 2.0 file ({e})") from None
    if not isinstance(header, dict):
        raise GltfError(f"{path}: not a glTF 2.0 file (JSON is not an object)")
    return GltfFile(path=path, header=header, binary=binary)


def node_ref(gltf: GltfFile, index: int) -> str:
    """The reference written after '#' for node ``index``: its unique name, else its index."""
    name = gltf.nodes[index].get("name")
    if isinstance(name, str) and name and "#" not in name:
        if sum(1 for n in gltf.nodes if n.get("name") == name) == 1:
            if _resolve(gltf, name) == index:
                return name
    ref = str(index)
    if _resolve(gltf, ref) != index:  # another node is named like this index
        raise GltfError(f"{gltf.path}: node {index} cannot be referenced unambiguously")
    return ref


def _resolve(gltf: GltfFile, ref: str) -> int | None:
    named = [i for i, n in enumerate(gltf.nodes) if n.get("name") == ref]
    if len(named) == 1:
        return named[0]
    if ref.isdigit() and int(ref) < len(gltf.nodes):
        return int(ref)
    return None


def resolve_node(path: str | Path, ref: str) -> int:
    """Index of the node ``ref`` (a unique node name, or an index) in a glTF file."""
    gltf = read_gltf(path)
    index = _resolve(gltf, ref)
    if index is None:
        raise GltfError(f"{path}: no node {ref!r}", node_missing=True)
    return index


def gltf_node_names(path: str | Path) -> list[str]:
    """References of the nodes that hold a mesh (for error messages)."""
    gltf = read_gltf(path)
    return [node_ref(gltf, i) for i, n in enumerate(gltf.nodes) if "mesh" in n]


def local_matrix(node: dict) -> np.ndarray:
    """A node's parent -> node matrix: ``matrix`` or T · R · S (glTF 2.0 §5.25)."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(node.get("rotation", [0, 0, 0, 1])) * np.asarray(
        node.get("scale", [1, 1, 1]), dtype=np.float64
    )
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def world_matrices(gltf: GltfFile) -> dict[int, np.ndarray]:
    """World matrix of every node, through its parent chain (nodes form a forest)."""
    parent: dict[int, int] = {}
    for i, n in enumerate(gltf.nodes):
        for c in n.get("children", []):
            parent[c] = i
    out: dict[int, np.ndarray] = {}

    def world(i: int, depth: int = 0) -> np.ndarray:
        if i in out:
            return out[i]
        if depth > len(gltf.nodes):
            raise GltfError(f"{gltf.path}: node hierarchy has a cycle")
        m = local_matrix(gltf.nodes[i])
        if i in parent:
            m = world(parent[i], depth + 1) @ m
        out[i] = m
        return m

    for i in range(len(gltf.nodes)):
        world(i)
    return out


def scene_nodes(gltf: GltfFile) -> list[int]:
    """Nodes of the default scene in depth-first order (all nodes if no scene is declared)."""
    scenes = gltf.header.get("scenes")
    if not scenes:
        return list(range(len(gltf.nodes)))
    roots = scenes[gltf.header.get("scene", 0)].get("nodes", [])
    order: list[int] = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        if i in order:
            continue
        order.append(i)
        stack.extend(reversed(gltf.nodes[i].get("children", [])))
    return order


def split_placement(world: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
    """World matrix -> (translation, quaternion xyzw, uniform scale, residual K or None).

    world[:3, :3] = R · s · K with R a rotation, s = |det|^(1/3); K is None when it is the
    identity (the node's scale is uniform and not mirrored).
    """
    lin = np.asarray(world, dtype=np.float64)[:3, :3]
    det = float(np.linalg.det(lin))
    if not math.isfinite(det) or abs(det) < 1e-30:
        raise GltfError("degenerate node transform (zero scale)")
    mirror = np.diag([1.0, 1.0, -1.0]) if det < 0 else np.eye(3)
    u, sigma, vt = np.linalg.svd(lin @ mirror)
    rot = u @ vt
    if np.linalg.det(rot) < 0:  # cannot happen for det(lin @ mirror) > 0, but stay safe
        u[:, -1] *= -1
        rot = u @ vt
    p = vt.T @ np.diag(sigma) @ vt
    s = abs(det) ** (1.0 / 3.0)
    residual = p @ mirror / s
    if np.max(np.abs(residual - np.eye(3))) < _RESIDUAL_TOL:
        residual = None
    return world[:3, 3].copy(), matrix_to_quat(rot), s, residual


def _sanitize(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")


def _unique(base: str, used: set[str]) -> str:
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    used.add(name)
    return name


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


def _mesh_bounds(gltf: GltfFile, mesh_index: int) -> np.ndarray | None:
    """Object-space AABB of a mesh from its POSITION accessors' min/max (required by glTF)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    accessors = gltf.header.get("accessors", [])
    for prim in gltf.header["meshes"][mesh_index].get("primitives", []):
        a = prim.get("attributes", {}).get("POSITION")
        if a is None or "min" not in accessors[a] or "max" not in accessors[a]:
            return None
        lo = np.minimum(lo, accessors[a]["min"][:3])
        hi = np.maximum(hi, accessors[a]["max"][:3])
    return np.stack([lo, hi]) if np.all(np.isfinite(lo)) else None


def _world_bounds(corners_bounds: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    pts = []
    for b, m in corners_bounds:
        corners = np.array([[b[i][0], b[j][1], b[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        pts.append(corners @ m[:3, :3].T + m[:3, 3])
    if not pts:
        return None
    allp = np.concatenate(pts)
    return np.stack([allp.min(axis=0), allp.max(axis=0)])


def import_gltf_scene(path: str | Path) -> Scene:
    """Read a .glb/.gltf scene: one ``ObjectDesc`` per mesh node, its lights and camera.

    Objects get albedo 1 (the file's materials are the colour) and the default bake settings.
    Raises ``SceneError`` when the file is unusable.
    """
    path = Path(path).expanduser().resolve()
    try:
        return _import(path)
    except GltfError as e:
        why = str(e).removeprefix(f"{path}: ")
        raise SceneError(str(path), "(glTF)", f"expected a usable glTF 2.0 scene ({why})") from None
    except (IndexError, KeyError, TypeError, ValueError, AttributeError) as e:  # a file's own structure
        raise SceneError(
            str(path), "(glTF)", f"expected a usable glTF 2.0 scene (malformed: {type(e).__name__}: {e})"
        ) from None


def _import(path: Path) -> Scene:
    gltf = read_gltf(path)
    worlds = world_matrices(gltf)
    order = scene_nodes(gltf)
    scene = Scene(path=None)
    used: set[str] = set()
    placed_bounds: list[tuple[np.ndarray, np.ndarray]] = []
    meshes = gltf.header.get("meshes", [])
    for i in order:
        node = gltf.nodes[i]
        if "mesh" not in node:
            continue
        mesh_index = node["mesh"]
        if (
            isinstance(mesh_index, bool)
            or not isinstance(mesh_index, int)
            or not 0 <= mesh_index < len(meshes)
        ):
            raise GltfError(f"node {i} names mesh {mesh_index!r}; the file has {len(meshes)}")
        try:
            t, q, s, residual = split_placement(worlds[i])
        except GltfError:
            _warn(f"{path}: node {i} has a zero scale; skipped")
            continue
        base = _sanitize(node.get("name") or meshes[mesh_index].get("name") or "") or f"node{i}"
        obj = ObjectDesc(
            name=_unique(base, used),
            mesh=Path(f"{path}#{node_ref(gltf, i)}"),
            albedo=(1.0, 1.0, 1.0),
            translation=tuple(float(x) for x in t),  # type: ignore[arg-type]
            rotation=tuple(float(x) for x in q),  # type: ignore[arg-type]
            scale=float(s),
        )
        if residual is not None:
            _warn(
                f"{path}: node {i} ({obj.name}) has a non-uniform or mirrored scale; it is "
                "kept in the node's geometry (objects are rigid)"
            )
        scene.objects.append(obj)
        b = _mesh_bounds(gltf, mesh_index)
        if b is not None:
            placed_bounds.append((b, worlds[i]))
    if not scene.objects:
        raise GltfError("no node holds a mesh")

    bounds = _world_bounds(placed_bounds)
    if bounds is None:
        bounds = np.asarray(trimesh.load(str(path), force="scene").bounds, dtype=np.float64)
    centre = bounds.mean(axis=0)
    radius = max(float(np.linalg.norm(bounds[1] - bounds[0])) / 2, 1e-6)

    scene.lights = _lights(gltf, order, worlds, used, centre, radius)
    if not scene.lights:
        pos = centre + radius * np.array([1.2, 2.4, 2.0])
        d2 = float(np.sum((pos - centre) ** 2))
        scene.lights.append(
            Light(
                name=_unique("key", used),
                type="point",
                position=tuple(float(x) for x in pos),  # type: ignore[arg-type]
                intensity=d2,  # irradiance 1 at the scene centre
            )
        )
        _warn(f"{path}: no KHR_lights_punctual lights; added a default point light 'key'")
    scene.camera = _camera(gltf, order, worlds, centre, radius, path)
    return scene


def _lights(gltf, order, worlds, used, centre, radius) -> list[Light]:
    ext = gltf.header.get("extensions", {}).get("KHR_lights_punctual", {})
    defs = ext.get("lights", [])
    out: list[Light] = []
    for i in order:
        node = gltf.nodes[i]
        li = node.get("extensions", {}).get("KHR_lights_punctual", {}).get("light")
        if li is None or not 0 <= li < len(defs):
            continue
        d = defs[li]
        w = worlds[i]
        pos = w[:3, 3]
        direction = normalize(w[:3, :3] @ np.array([0.0, 0.0, -1.0]))
        base = _sanitize(d.get("name") or node.get("name") or "") or f"light{li}"
        light = Light(
            name=_unique(base, used),
            color=tuple(float(c) for c in d.get("color", [1.0, 1.0, 1.0])),  # type: ignore[arg-type]
            intensity=float(d.get("intensity", 1.0)),
            range=float(d.get("range", 0.0)),
        )
        kind = d.get("type")
        if kind == "directional":
            dist = 20.0 * radius
            light.position = tuple(float(x) for x in centre - direction * dist)  # type: ignore[assignment]
            light.intensity *= dist * dist
            light.range = 0.0
            _warn(f"{gltf.path}: directional light {light.name!r} became a far point light")
        elif kind in ("point", "spot"):
            light.type = kind
            light.position = tuple(float(x) for x in pos)  # type: ignore[assignment]
            if kind == "spot":
                spot = d.get("spot", {})
                light.direction = tuple(float(x) for x in direction)  # type: ignore[assignment]
                outer = math.degrees(float(spot.get("outerConeAngle", math.pi / 4)))
                inner = math.degrees(float(spot.get("innerConeAngle", 0.0)))
                light.outer_cone_deg = min(max(outer, 1e-3), 90.0)
                light.inner_cone_deg = min(max(inner, 0.0), light.outer_cone_deg)
        else:
            _warn(f"{gltf.path}: light {li} of unknown type {kind!r}; skipped")
            used.discard(light.name)
            continue
        out.append(light)
    return out


def _camera(gltf, order, worlds, centre, radius, path) -> Camera:
    cams = gltf.header.get("cameras", [])
    for i in order:
        ci = gltf.nodes[i].get("camera")
        if ci is None or not 0 <= ci < len(cams):
            continue
        c = cams[ci]
        if c.get("type") != "perspective" or "perspective" not in c:
            _warn(f"{path}: camera {ci} is not perspective; framing the bounds instead")
            break
        p = c["perspective"]
        w = worlds[i]
        pos = w[:3, 3]
        forward = normalize(w[:3, :3] @ np.array([0.0, 0.0, -1.0]))
        up = normalize(w[:3, :3] @ np.array([0.0, 1.0, 0.0]))
        dist = max(float(np.dot(centre - pos, forward)), radius * 0.1, 1e-6)
        near = float(p.get("znear", 0.05))
        far = float(p.get("zfar", 0.0)) or max(1000.0 * near, 10 * (dist + radius))
        return Camera(
            position=tuple(float(x) for x in pos),  # type: ignore[arg-type]
            target=tuple(float(x) for x in pos + forward * dist),  # type: ignore[arg-type]
            up=tuple(float(x) for x in up),  # type: ignore[arg-type]
            fov_y_deg=math.degrees(float(p["yfov"])),
            near=near,
            far=far if far > near else near * 1000.0,
        )
    fov = 45.0
    dist = radius / math.sin(math.radians(fov) / 2) * 1.1
    view = normalize(np.array([0.0, 0.35, 1.0]))
    pos = centre + view * dist
    return Camera(
        position=tuple(float(x) for x in pos),  # type: ignore[arg-type]
        target=tuple(float(x) for x in centre),  # type: ignore[arg-type]
        fov_y_deg=fov,
        near=max(dist - radius, 1e-3) * 0.1,
        far=(dist + radius) * 2.0,
    )


def _node_only_gltf(gltf: GltfFile, index: int) -> dict:
    """A copy of the JSON whose one scene holds node ``index`` alone, untransformed, childless."""
    header = copy.deepcopy(gltf.header)
    node = header["nodes"][index]
    keep = {k: node[k] for k in ("name", "mesh", "extras") if k in node}
    header["nodes"][index] = keep
    header["scenes"] = [{"nodes": [index]}]
    header["scene"] = 0
    header.pop("animations", None)  # they may target transforms we just removed
    return header


def _pack_glb(header: dict, binary: bytes | None) -> bytes:
    js = json.dumps(header, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    out = [struct.pack("<II", len(js), _CHUNK_JSON), js]
    if binary is not None:
        binary = binary + b"\0" * (-len(binary) % 4)
        out += [struct.pack("<II", len(binary), _CHUNK_BIN), binary]
    body = b"".join(out)
    return struct.pack("<III", _GLB_MAGIC, 2, 12 + len(body)) + body


def load_gltf_node(path: str | Path, ref: str):
    """Only node ``ref``'s own geometry (no children), in its local frame, as a trimesh.Scene.

    When the node's world scale is non-uniform (or mirrored) the residual K of
    ``split_placement`` is applied, so ``ObjectDesc.model_matrix() @ geometry`` equals the
    node's world-space geometry. Materials and textures come through trimesh unchanged.
    """

    path = Path(path)
    gltf = read_gltf(path)
    index = _resolve(gltf, ref)
    if index is None:
        raise GltfError(f"{path}: no node {ref!r}", node_missing=True)
    if "mesh" not in gltf.nodes[index]:
        raise GltfError(f"{path}#{ref}: node holds no mesh")
    header = _node_only_gltf(gltf, index)
    try:
        if gltf.binary is not None or path.suffix.lower() == ".glb":
            loaded = trimesh.load(io.BytesIO(_pack_glb(header, gltf.binary)), file_type="glb", force="scene")
        else:
            resolver = trimesh.resolvers.FilePathResolver(str(path.parent))
            loaded = trimesh.load(
                io.BytesIO(json.dumps(header).encode("utf-8")),
                file_type="gltf",
                resolver=resolver,
                force="scene",
            )
    except Exception as e:  # trimesh raises many types for unreadable files
        raise GltfError(f"{path}#{ref}: cannot read ({type(e).__name__}: {e})") from None
    used = {loaded.graph[n][1] for n in loaded.graph.nodes_geometry}
    unused = [g for g in loaded.geometry if g not in used]  # trimesh loads every mesh of the file
    if unused:
        loaded.delete_geometry(unused)
    try:
        _, _, _, residual = split_placement(world_matrices(gltf)[index])
    except GltfError:
        residual = None
    if residual is not None:
        k = np.eye(4)
        k[:3, :3] = residual
        loaded.apply_transform(k)
    return loaded
