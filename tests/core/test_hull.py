"""The convex bounds of the shadow volumes (core/hull.py), their volume meshes
(render/lightfield.py) and their place in the bundle."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scenes import make_fields

from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_format import MANIFEST
from lightslab.bake.bundle_read import read_bundle
from lightslab.bake.fields import ObjectFields
from lightslab.core.errors import BundleError, MeshError
from lightslab.core.hull import DOP_DIRECTIONS, dop_extents, dop_polytope
from lightslab.core.slab import padded_box
from lightslab.render.lf_geometry import hull_polytope, volume_mesh


def _mesh(points, tri) -> trimesh.Trimesh:
    return trimesh.Trimesh(points, tri, process=False)


def test_box_and_ball_polytopes():
    """A box's k-DOP is the box; a ball's holds it within 15 %, its box 91 % more."""
    box = trimesh.creation.box((2.0, 0.1, 3.0))
    p = _mesh(*dop_polytope(dop_extents(box.vertices)))
    assert p.is_watertight and p.is_winding_consistent
    assert p.volume == pytest.approx(box.volume, rel=1e-9)
    np.testing.assert_allclose(p.bounds, box.bounds, atol=1e-12)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    e = dop_extents(ball.vertices)
    p = _mesh(*dop_polytope(e))
    assert p.is_watertight and p.volume > 0  # outward: positive signed volume
    assert p.volume < 1.15 * ball.volume
    # every vertex of the mesh inside (the planes' signed distances)
    d = ball.vertices @ DOP_DIRECTIONS.T
    assert np.all(d >= e[:, 0] - 1e-12) and np.all(d <= e[:, 1] + 1e-12)
    assert np.all(p.contains(ball.vertices * 0.999))


def test_shrink_keeps_a_flat_mesh_thin_not_empty():
    quad = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    pts, tri = dop_polytope(dop_extents(quad), shrink=1e-4)
    p = _mesh(pts, tri)
    assert p.is_watertight and p.volume > 0
    lo, hi = p.bounds
    assert 0.0 < hi[1] - lo[1] <= 2e-6 * np.sqrt(2.0)
    # a hair inside (1e-4 of the diagonal, a little more where a diagonal face cuts)
    assert 1e-4 * np.sqrt(2.0) <= lo[0] <= 3e-4 and 1.0 - 3e-4 <= hi[0] <= 1.0 - 1e-4 * np.sqrt(2.0)


def test_bad_extents_are_refused():
    e = dop_extents(np.eye(3))
    with pytest.raises(MeshError, match="expected finite"):
        dop_polytope(np.where(np.arange(26).reshape(13, 2) == 3, np.nan, e))
    with pytest.raises(MeshError, match=r"expected finite \(min, max\) pairs"):
        dop_polytope(e[:, ::-1])
    # consistent slabs that leave nothing: a diagonal slab far outside the box's corners
    bad = e.copy()
    bad[12] = (50.0, 60.0)
    with pytest.raises(MeshError, match="the polytope is empty"):
        dop_polytope(bad)
    with pytest.raises(MeshError, match="at least one"):
        dop_extents(np.zeros((0, 3)))


def _extrude(rows: np.ndarray, light: np.ndarray, far: float) -> np.ndarray:
    """lf_occlude.vert on the CPU, with a far distance instead of w = 0."""
    p, n = rows[:, :3].astype(np.float64), rows[:, 3:].astype(np.float64)
    away = p - light
    pushed = np.einsum("ij,ij->i", n, away) > 0
    out = p.copy()
    out[pushed] = light + away[pushed] * (far / np.linalg.norm(away[pushed], axis=1, keepdims=True))
    return out


@pytest.mark.parametrize("light", [(0.3, 5.0, -0.2), (4.0, 0.1, 0.0), (-2.0, -3.0, 2.5)])
def test_volume_mesh_closes_whichever_faces_are_pushed(light):
    """The polytope's triangles plus the degenerate quads of its edges: at rest the quads have
    no area and the mesh is the polytope; extruded from a light it is a closed, consistently
    wound volume holding the polytope."""
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    pts, tri = dop_polytope(dop_extents(ball.vertices))
    rows = volume_mesh(pts, tri)
    rest = rows[:, :3].astype(np.float64).reshape(-1, 3, 3)
    area = np.linalg.norm(np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]), axis=1)
    assert np.all(area[len(tri) :] < 1e-6)
    assert _mesh(*dop_polytope(dop_extents(ball.vertices))).volume == pytest.approx(
        trimesh.Trimesh(rest.reshape(-1, 3), np.arange(len(rows)).reshape(-1, 3)).volume, rel=1e-5
    )
    v = _extrude(rows, np.asarray(light, dtype=np.float64), far=20.0)
    vol = trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3))
    vol.merge_vertices(digits_vertex=5)
    vol.update_faces(vol.nondegenerate_faces(height=1e-7))
    assert vol.is_watertight and vol.is_winding_consistent
    assert vol.volume > _mesh(pts, tri).volume
    assert np.all(vol.contains(pts * 0.99))


def test_hull_volume_falls_back_to_the_bounds():
    """Without a hull (a bundle from before) the volume is built on the mesh bounds inside the
    padded box; with one it is tighter."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    c, h = padded_box(ball.bounds)
    f = ObjectFields(name="ball", mesh_hash="x", box_center=c, box_half=h, uv=2, st=2)
    box_rows = volume_mesh(*hull_polytope(f))
    lo, hi = box_rows[:, :3].min(axis=0), box_rows[:, :3].max(axis=0)
    np.testing.assert_allclose(
        hi - lo, (ball.bounds[1] - ball.bounds[0]) * (1 - 2e-4 * np.sqrt(3)), rtol=1e-5
    )
    f.hull = dop_extents(ball.vertices)
    rows = volume_mesh(*hull_polytope(f))

    def volume(r):
        t = r[:, :3].astype(np.float64).reshape(-1, 3, 3)
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    assert volume(rows) < 0.62 * volume(box_rows)
    assert volume(rows) > ball.volume * 0.99


def test_hull_travels_in_the_bundle(tmp_path):
    f = make_fields("bunny", 1)
    f.hull = dop_extents(np.random.default_rng(3).normal(size=(50, 3)))
    write_bundle(tmp_path / "b.lsb", {"bunny": f, "duck": make_fields("duck", 2)})
    back = read_bundle(tmp_path / "b.lsb")
    np.testing.assert_array_equal(back.objects["bunny"].hull, f.hull)
    assert back.objects["duck"].hull is None  # none given: the bounds serve
    path = tmp_path / "b.lsb" / MANIFEST
    m = json.loads(path.read_text())
    m["objects"][0]["hull"] = m["objects"][0]["hull"][:12]
    path.write_text(json.dumps(m))
    with pytest.raises(BundleError, match=r"object 'bunny'.hull: expected 13 \(min, max\) pairs"):
        read_bundle(tmp_path / "b.lsb")
    bad = make_fields("bunny", 1)
    bad.hull = np.zeros((13, 2))
    bad.hull[4] = (1.0, 0.0)
    with pytest.raises(ValueError, match=r"object 'bunny': hull: expected 13 \(min, max\) pairs"):
        write_bundle(tmp_path / "c.lsb", {"bunny": bad})
    assert not (tmp_path / "c.lsb").exists()
