"""glTF scenes as lightslab scenes: one object per mesh node, placements equal to the file's
scene graph, KHR_lights_punctual lights, the first camera, and ``file#node`` references."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from lightslab.core.errors import SceneError
from lightslab.core.gltf_import import (
    import_gltf_scene,
    load_gltf_node,
    read_gltf,
    scene_nodes,
    split_placement,
)
from lightslab.core.scene_load import load_scene
from lightslab.core.scene_save import save_scene


def _ref(obj) -> str:
    return str(obj.mesh).rsplit("#", 1)[1]


def _node_vertices(scene: trimesh.Scene) -> np.ndarray:
    """World-space vertices of every geometry node of a trimesh scene."""
    out = []
    for n in scene.graph.nodes_geometry:
        transform, g = scene.graph[n]
        out.append(trimesh.transformations.transform_points(scene.geometry[g].vertices, transform))
    return np.concatenate(out)


def _faces(scene: trimesh.Scene) -> int:
    return sum(len(scene.geometry[scene.graph[n][1]].faces) for n in scene.graph.nodes_geometry)


def test_truck(assets_dir: Path, capsys) -> None:
    path = assets_dir / "CesiumMilkTruck.glb"
    scene = import_gltf_scene(path)
    err = capsys.readouterr().err
    gltf = read_gltf(path)
    mesh_nodes = [i for i in scene_nodes(gltf) if "mesh" in gltf.nodes[i]]
    full = trimesh.load(str(path), force="scene")
    print("objects:", [(o.name, _ref(o)) for o in scene.objects])
    print("trimesh geometry nodes:", full.graph.nodes_geometry)
    # 3 mesh nodes (body with 3 primitives, two wheel pairs) = 5 trimesh geometry nodes
    assert len(scene.objects) == len(mesh_nodes) == 3
    assert len(full.graph.nodes_geometry) == 5
    assert len({o.name for o in scene.objects}) == 3
    worst = 0.0
    total_faces = 0
    for obj in scene.objects:
        want = full.graph.get(_ref(obj))[0]  # trimesh's world transform of that node
        worst = max(worst, float(np.abs(obj.model_matrix() - want).max()))
        node = load_gltf_node(path, _ref(obj))
        total_faces += _faces(node)
        # geometry in the node frame, placed by the object = the file's world geometry
        placed = trimesh.transformations.transform_points(_node_vertices(node), obj.model_matrix())
        assert np.isfinite(placed).all()
    print(f"worst placement difference vs trimesh: {worst:.3g}; faces {total_faces}")
    assert worst < 1e-9
    assert total_faces == sum(len(full.geometry[full.graph[n][1]].faces) for n in full.graph.nodes_geometry)
    assert [_faces(load_gltf_node(path, r)) for r in ("0", "2", "4")] == [1744 + 56 + 288, 768, 768]
    # every placed vertex set together equals the file's world geometry (same bounds)
    placed_all = np.concatenate(
        [
            trimesh.transformations.transform_points(
                _node_vertices(load_gltf_node(path, _ref(o))), o.model_matrix()
            )
            for o in scene.objects
        ]
    )
    world = _node_vertices(full)
    assert len(placed_all) == len(world)
    assert np.abs(np.sort(placed_all, axis=0) - np.sort(world, axis=0)).max() < 1e-6
    # no lights in the file: one default key light, with a warning
    assert [lt.name for lt in scene.lights] == ["key"] and "default point light" in err
    cam = scene.camera
    lo, hi = full.bounds
    # framed on the bounds from the accessors' min/max (boxes of rotated nodes: a bit larger)
    off = np.linalg.norm(np.subtract(cam.target, (lo + hi) / 2)) / np.linalg.norm(hi - lo)
    print(f"camera target off the trimesh bounds centre by {off:.4f} of the diagonal")
    assert off < 0.05


def test_duck_camera_and_scale(assets_dir: Path) -> None:
    path = assets_dir / "Duck.glb"
    scene = import_gltf_scene(path)
    (duck,) = scene.objects
    assert duck.scale == pytest.approx(0.01, rel=1e-6)
    cam = scene.camera
    print("duck camera", cam)
    assert cam.fov_y_deg == pytest.approx(math.degrees(0.6605925559997559))
    # camera node matrix (child of the 0.01-scaled root): translation 0.01 * (400.113, 463.264, -431.078)
    assert cam.position == pytest.approx((4.00113, 4.63264, -4.31078), abs=1e-4)
    view = np.subtract(cam.target, cam.position)
    # the node's -z axis is the third column of its matrix, negated
    forward = -np.array([0.5364750623703003, 0.6211478114128113, -0.571287989616394])
    assert np.dot(view / np.linalg.norm(view), forward / np.linalg.norm(forward)) == pytest.approx(1.0)


def _tetra_gltf(tmp_path: Path) -> tuple[Path, np.ndarray, dict]:
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.uint16)
    blob = verts.tobytes() + faces.tobytes()
    rot30 = Rotation.from_euler("y", 30, degrees=True).as_quat().tolist()  # x y z w
    down = Rotation.from_euler("x", -90, degrees=True).as_quat().tolist()
    header = {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_lights_punctual"],
        "extensions": {
            "KHR_lights_punctual": {
                "lights": [
                    {"type": "spot", "name": "spot lamp", "color": [1, 0.5, 0.25], "intensity": 7,
                     "spot": {"innerConeAngle": math.radians(10), "outerConeAngle": math.radians(40)}},
                    {"type": "point", "intensity": 3, "range": 10},
                    {"type": "directional", "intensity": 2},
                ]
            }
        },
        "scene": 0,
        "scenes": [{"nodes": [0, 4, 5, 6]}],
        "nodes": [
            {"name": "root part", "mesh": 0, "children": [1, 2, 3], "translation": [1, 2, 3],
             "rotation": rot30, "scale": [2, 1, 0.5]},
            {"name": "child", "mesh": 0, "translation": [0, 1, 0], "scale": [-1, 1, 1]},
            {"name": "child", "mesh": 0, "translation": [0, -1, 0]},
            {"translation": [0, 5, 0], "rotation": down,
             "extensions": {"KHR_lights_punctual": {"light": 0}}},
            {"name": "bulb", "translation": [3, 3, 3],
             "extensions": {"KHR_lights_punctual": {"light": 1}}},
            {"name": "sun", "rotation": down, "extensions": {"KHR_lights_punctual": {"light": 2}}},
            {"name": "cam", "camera": 0, "translation": [0, 1, 10]},
        ],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1, "zfar": 50}}],
        "meshes": [{"name": "tet", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 1]},
            {"bufferView": 1, "componentType": 5123, "count": 12, "type": "SCALAR"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 48},
            {"buffer": 0, "byteOffset": 48, "byteLength": 24},
        ],
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
    }  # fmt: skip
    path = tmp_path / "tet.gltf"
    path.write_text(json.dumps(header))
    return path, verts.astype(np.float64), header


def _trs(node: dict) -> np.ndarray:
    """Independent of the module: scipy for the rotation."""
    m = np.eye(4)
    r = Rotation.from_quat(node.get("rotation", [0, 0, 0, 1])).as_matrix()
    m[:3, :3] = r @ np.diag(node.get("scale", [1, 1, 1]))
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def test_synthetic_gltf_nonuniform_lights_camera(tmp_path: Path, capsys) -> None:
    path, verts, header = _tetra_gltf(tmp_path)
    scene = import_gltf_scene(path)
    err = capsys.readouterr().err
    print(err)
    nodes = header["nodes"]
    worlds = {0: _trs(nodes[0])}
    worlds[1] = worlds[0] @ _trs(nodes[1])
    worlds[2] = worlds[0] @ _trs(nodes[2])
    worlds[3] = worlds[0] @ _trs(nodes[3])
    assert [o.name for o in scene.objects] == ["root_part", "child", "child_2"]
    assert [_ref(o) for o in scene.objects] == ["root part", "1", "2"]  # duplicate names: index
    assert "non-uniform" in err and "directional" in err
    worst = 0.0
    for obj, idx in zip(scene.objects, (0, 1, 2), strict=True):
        node = load_gltf_node(path, _ref(obj))
        got = trimesh.transformations.transform_points(_node_vertices(node), obj.model_matrix())
        want = trimesh.transformations.transform_points(verts, worlds[idx])
        worst = max(worst, float(np.abs(np.sort(got, axis=0) - np.sort(want, axis=0)).max()))
        assert obj.scale == pytest.approx(abs(np.linalg.det(worlds[idx][:3, :3])) ** (1 / 3))
        assert np.linalg.norm(obj.rotation) == pytest.approx(1.0)
    print(f"worst world-vertex error with non-uniform/mirrored nodes: {worst:.3g}")
    assert worst < 1e-6

    spot, bulb, sun = scene.lights
    assert spot.name == "spot_lamp" and spot.type == "spot"
    assert spot.position == pytest.approx(tuple(worlds[3][:3, 3]))
    d = worlds[3][:3, :3] @ [0, 0, -1]
    assert spot.direction == pytest.approx(tuple(d / np.linalg.norm(d)))
    assert (spot.inner_cone_deg, spot.outer_cone_deg) == pytest.approx((10.0, 40.0))
    assert spot.color == (1.0, 0.5, 0.25) and spot.intensity == 7.0
    assert bulb.name == "bulb" and bulb.type == "point" and bulb.range == 10.0
    assert bulb.position == (3.0, 3.0, 3.0)
    assert sun.type == "point" and sun.position[1] > 10  # far above, shining down
    cam = scene.camera
    assert cam.position == (0.0, 1.0, 10.0) and cam.fov_y_deg == pytest.approx(math.degrees(0.8))
    assert (cam.near, cam.far) == (0.1, 50.0)
    assert cam.target[2] < cam.position[2] and cam.target[:2] == pytest.approx((0.0, 1.0))

    # the imported scene is a valid scene file: save it and read it back
    out = tmp_path / "imported.toml"
    save_scene(scene, out)
    back = load_scene(out)
    assert [str(o.mesh) for o in back.objects] == [str(o.mesh) for o in scene.objects]
    assert back.lights == scene.lights and back.objects == scene.objects


def test_split_placement_uniform_is_exact() -> None:
    m = _trs({"translation": [1, 2, 3], "rotation": [0.1, 0.2, 0.3, 0.9274], "scale": [2, 2, 2]})
    m[:3, :3] = Rotation.from_matrix(m[:3, :3] / 2).as_matrix() * 2  # exactly orthogonal * 2
    t, q, s, k = split_placement(m)
    assert k is None and s == pytest.approx(2.0) and t.tolist() == [1, 2, 3]
    assert np.allclose(Rotation.from_quat(q).as_matrix() * s, m[:3, :3], atol=1e-12)


def test_truck_scene_round_trip_and_node_refs(assets_dir: Path, tmp_path: Path) -> None:
    scene = import_gltf_scene(assets_dir / "CesiumMilkTruck.glb")
    out = tmp_path / "truck.toml"
    save_scene(scene, out)
    text = out.read_text()
    assert "CesiumMilkTruck.glb#4" in text and 'mesh = "../' in text  # relative path
    back = load_scene(out)
    assert back.objects == scene.objects


def test_import_refuses_unusable_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\x10\x00\x00\x00junk")
    with pytest.raises(SceneError) as info:
        import_gltf_scene(bad)
    print(info.value)
    assert info.value.file == str(bad.resolve())


MALFORMED = [
    ({"nodes": [{"mesh": 5}]}, "node 0 names mesh 5; the file has 0"),
    ({"nodes": [{"mesh": "0"}], "meshes": [{"primitives": []}]}, "node 0 names mesh '0'; the file has 1"),
    ({"nodes": [{"mesh": 0, "matrix": [1, 2]}], "meshes": [{"primitives": []}]}, "malformed: ValueError"),
    (
        {"scenes": [{"nodes": [3]}], "nodes": [{"mesh": 0}], "meshes": [{"primitives": []}]},
        "malformed: IndexError",
    ),
]


@pytest.mark.parametrize("parts, said", MALFORMED)
def test_import_refuses_a_malformed_file_by_name(tmp_path: Path, parts: dict, said: str) -> None:
    """A glTF whose references or arrays do not fit its own lists (a mesh index past its
    meshes, a matrix of 2 numbers, a scene naming a node it lacks) is a ``SceneError`` naming
    the file, not an IndexError from the import."""
    header = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "scene": 0, **parts}
    path = tmp_path / "malformed.gltf"
    path.write_text(json.dumps(header))
    with pytest.raises(SceneError, match=re.escape(said)) as info:
        import_gltf_scene(path)
    assert info.value.file == str(path.resolve())


def test_mesh_loader_uses_node_own_geometry(assets_dir: Path) -> None:
    from lightslab.core.mesh import load_object_mesh

    scene = import_gltf_scene(assets_dir / "CesiumMilkTruck.glb")
    counts = [load_object_mesh(o).triangle_count for o in scene.objects]
    print("triangles per imported truck object:", counts)
    assert counts == [1744 + 56 + 288, 768, 768]
