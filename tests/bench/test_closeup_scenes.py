"""The generated meshes of bench/closeup_scenes.py: closed, thin where they should be, and the
same bytes on every write (a bake of them must be reproducible)."""

from __future__ import annotations

import numpy as np
import trimesh

from lightslab.bench import closeup_scenes as C


def test_meshes_are_closed_and_reproducible(tmp_path):
    first = C.write_meshes(tmp_path / "a")
    second = C.write_meshes(tmp_path / "b")
    for name, path in first.items():
        assert path.read_bytes() == second[name].read_bytes(), name
        m = trimesh.load(path, process=False)
        assert m.is_watertight, name


def test_thin_parts_are_thin():
    # The chair's legs and the fence's wires are what the close-up bench measures as thin parts.
    fence = C.fence_mesh()
    assert np.ptp(fence.vertices[:, 2]) <= 0.011
    legs = C.chair_mesh().vertices
    low = legs[legs[:, 1] < 0.1]
    assert np.ptp(low[np.abs(low[:, 0] - 0.2) < 0.02, 0]) <= 0.013


def test_scene_views(tmp_path):
    scene = C.closeup_scene(tmp_path)
    assert [o.name for o in scene.objects] == ["floor", "chair", "fence", "gear", "bracket"]
    assert set(C.VIEWS) >= {"overview", "closeup_gear", "closeup_chair", "closeup_fence"}
    frames = C.flyby(scene, frames=4)
    assert len({f.camera.position for f in frames}) == 4
