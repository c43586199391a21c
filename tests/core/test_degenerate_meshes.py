"""Degenerate meshes (issue: numerical stability on hard cases, and bad input, case 10).

Small PLY / OBJ files written into temporary folders: zero-area triangles, missing, zero and
inverted normals, NaN vertices (refused with a message naming the file, exit status 2 from
the CLI), a mesh that is not watertight, a single triangle. Each mesh that loads is baked
(uv 8, st 48), rendered over a floor with the light-field and the exact renderer at 160x120,
and must render finite, without holes inside the exact coverage, with FLIP and shadow-mask
agreement within its mesh's bounds (``BOUNDS``: a little beyond the figures measured on
llvmpipe, whose renders are deterministic). docs/HARD_CASES.md has the figures.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lightslab.bake.baker import bake_object
from lightslab.core.errors import MeshError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.image.metrics import compare, shadow_agreement
from lightslab.render.lightfield import LightFieldRenderer
from lightslab.render.truth import TruthRenderer

W, H = 160, 120

CUBE_V = [(x, y, z) for x in (-0.4, 0.4) for y in (0.2, 1.0) for z in (-0.4, 0.4)]
"""A cube standing on the floor, vertex i = (x, y, z) bits (4, 2, 1) of i."""
CUBE_QUADS = {
    "-x": (0, 1, 3, 2),
    "+x": (4, 6, 7, 5),
    "-y": (0, 4, 5, 1),
    "+y": (2, 3, 7, 6),
    "-z": (0, 2, 6, 4),
    "+z": (1, 5, 7, 3),
}
"""Counter-clockwise seen from outside."""


def cube_faces(skip: tuple[str, ...] = ()) -> list[tuple[int, int, int]]:
    out = []
    for name, (a, b, c, d) in CUBE_QUADS.items():
        if name not in skip:
            out += [(a, b, c), (a, c, d)]
    return out


def write_obj(path: Path, verts, faces, normals=None) -> Path:
    """OBJ with 0-based faces in, 1-based out; normals (one per vertex) as v//vn."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in verts]
    if normals is not None:
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in normals]
        lines += ["f " + " ".join(f"{i + 1}//{i + 1}" for i in f) for f in faces]
    else:
        lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply(path: Path, verts, faces) -> Path:
    head = ["ply", "format ascii 1.0", f"element vertex {len(verts)}", "property float x",
            "property float y", "property float z", f"element face {len(faces)}",
            "property list uchar int vertex_indices", "end_header"]  # fmt: skip
    body = [f"{x!r} {y!r} {z!r}" for x, y, z in verts] + [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(head + body) + "\n")
    return path


BOUNDS = {
    # mesh: (largest FLIP, least shadow agreement). Measured on llvmpipe, after each: FLIP and
    # agreement; the FLIP bounds are 1.3x the measured, the agreement bounds leave 1.3x the
    # measured disagreeing pixels.
    "cube": (0.021, 0.9954),  # 0.0160, 99.65% of 9427 px (the cube with or without normals)
    "open box": (0.046, 0.9828),  # 0.0355, 98.68% of 12323 px
    "open box, smooth normals": (0.057, 0.981),  # 0.0435, 98.54% of 11268 px
    "single triangle": (0.014, 0.9983),  # 0.0108, 99.87% of 9014 px
}

FLOOR = ObjectDesc(
    "floor", primitive=Primitive("box", {"extents": [3.0, 0.1, 3.0]}), translation=(0.0, -0.05, 0.0)
)


def scene_with(mesh_path: Path, camera: Camera | None = None) -> Scene:
    obj = ObjectDesc("thing", mesh=mesh_path, albedo=(0.7, 0.5, 0.3))
    return Scene(
        camera=camera or Camera(position=(1.3, 1.9, 2.4), target=(0.0, 0.5, 0.0)),
        ambient=Ambient(intensity=0.15),
        objects=[obj, FLOOR],
        lights=[Light("key", position=(1.5, 3.0, 1.0), intensity=12.0)],
    )


@pytest.fixture(scope="module")
def bake(ctx):
    cache: dict[tuple, object] = {}

    def get(obj: ObjectDesc):
        mesh = load_object_mesh(obj)
        key = (mesh.content_hash,)
        if key not in cache:
            cache[key] = bake_object(ctx, obj, mesh, uv=8, st=48, supersample=2)
        return dataclasses.replace(cache[key], name=obj.name)

    return get


def render_both(ctx, bake, scene: Scene):
    fields = {o.name: bake(o) for o in scene.objects}
    tb = TruthRenderer().render_buffers(scene, W, H)
    r = LightFieldRenderer(ctx, fields, scene)
    try:
        lb = r.render_buffers(scene, W, H)
    finally:
        r.release()
    assert ctx.error == "GL_NO_ERROR"
    return tb, lb


def check_against_exact(ctx, bake, scene: Scene, label: str, bounds: str) -> dict[str, float]:
    """Finite, no holes inside the (eroded) exact coverage, FLIP and shadow agreement within
    ``BOUNDS[bounds]``."""
    tb, lb = render_both(ctx, bake, scene)
    assert np.isfinite(tb["color"]).all(), "exact image not finite"
    assert np.isfinite(lb["color"]).all() and lb["color"].min() >= 0.0
    inner = ndimage.binary_erosion(tb["object"] >= 0, np.ones((3, 3), bool))
    holes = int(np.count_nonzero(inner & (lb["object"] < 0)))
    m = compare(tb["color"], lb["color"])
    agree, n = shadow_agreement(tb, lb["shadow"], lb["object"], [lt.position for lt in scene.lights])
    thing = int(np.count_nonzero(tb["object"] == 0))
    print(f"{label}: {thing} px of the mesh, holes {holes}, PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}, "
          f"shadow agreement {100 * agree:.3f}% of {n} px ({round((1 - agree) * n)} off)")  # fmt: skip
    max_flip, min_agree = BOUNDS[bounds]
    assert thing > 300, "the mesh is barely in view"
    assert holes == 0
    assert m["flip"] <= max_flip
    assert agree >= min_agree
    return {"flip": m["flip"], "psnr": m["psnr"], "agree": agree}


# --------------------------------------------------------------------------- meshes that load


def test_zero_area_triangles(gl_clean, bake, tmp_path):
    """The cube plus degenerate triangles: a repeated vertex, three collinear vertices (a
    vertex in the middle of an edge), all three at one point."""
    verts = list(CUBE_V) + [(0.0, 1.0, 0.4)]  # 8: middle of the edge 3-7
    faces = cube_faces() + [(0, 0, 1), (3, 8, 7), (5, 5, 5), (2, 2, 6)]
    path = write_obj(tmp_path / "degenerate.obj", verts, faces)
    check_against_exact(gl_clean, bake, scene_with(path), "zero-area triangles", "cube")


def test_missing_normals(gl_clean, bake, tmp_path):
    """A PLY and an OBJ without normals (the loader computes them)."""
    for path in (write_ply(tmp_path / "cube.ply", CUBE_V, cube_faces()),
                 write_obj(tmp_path / "cube.obj", CUBE_V, cube_faces())):  # fmt: skip
        check_against_exact(gl_clean, bake, scene_with(path), f"no normals ({path.suffix})", "cube")


def test_zero_length_normals_fall_back_to_computed_ones(gl_clean, tmp_path):
    """An OBJ whose vertex normals are all (0, 0, 0) renders like the same mesh without
    normals (computed ones), not with an arbitrary fixed direction: identical exact images
    (the loader computes the same normals for both)."""
    verts = [(0.0, 0.2, 0.0), (0.8, 0.2, 0.0), (0.0, 1.0, 0.0), (0.0, 0.2, 0.8)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    zero = write_obj(tmp_path / "zero_normals.obj", verts, faces, normals=[(0.0, 0.0, 0.0)] * 4)
    plain = write_obj(tmp_path / "plain.obj", verts, faces)
    m0, m1 = load_object_mesh(ObjectDesc("a", mesh=zero)), load_object_mesh(ObjectDesc("b", mesh=plain))
    a = TruthRenderer().render(scene_with(zero), W, H)
    b = TruthRenderer().render(scene_with(plain), W, H)
    diff = float(np.abs(a - b).max())
    print(f"zero-length normals: loaded normals {np.round(m0.parts[0].normals[:2], 3).tolist()} "
          f"(computed: {np.round(m1.parts[0].normals[:2], 3).tolist()}); largest image difference {diff:.4f}")  # fmt: skip
    assert np.isfinite(a).all()
    assert np.array_equal(m0.parts[0].normals, m1.parts[0].normals)
    assert diff == 0.0


def test_inverted_normals(gl_clean, bake, tmp_path):
    """The cube wound clockwise with inward normals renders as the cube (two-sided shading,
    docs/SCENE.md §2): against exact, and the light-field image within 1/255 of the outward cube's
    on all but one pixel (measured: one of 19,200 on llvmpipe)."""
    out_n = [tuple(float(c) for c in np.sign(np.subtract(v, (0.0, 0.6, 0.0)))) for v in CUBE_V]
    normal = write_obj(tmp_path / "cube_out.obj", CUBE_V, cube_faces(), normals=out_n)
    inverted = write_obj(tmp_path / "cube_in.obj", CUBE_V, [f[::-1] for f in cube_faces()],
                         normals=[tuple(-c for c in n) for n in out_n])  # fmt: skip
    check_against_exact(gl_clean, bake, scene_with(inverted), "inverted normals", "cube")
    images = []
    for path in (normal, inverted):
        _, lb = render_both(gl_clean, bake, scene_with(path))
        images.append(lb["color"])
    off = int(np.count_nonzero(np.abs(images[0] - images[1]).max(axis=-1) > 1.0 / 255.0))
    print(f"inverted normals: {off} of {W * H} pixels beyond 1/255 of the outward cube")
    assert off <= 1


def flat_obj(path: Path, faces) -> Path:
    """The cube's faces with vertices of their own and face normals (hard edges)."""
    verts, flat, normals = [], [], []
    for f in faces:
        v = [np.asarray(CUBE_V[i], dtype=np.float64) for i in f]
        n = np.cross(v[1] - v[0], v[2] - v[0])
        n /= np.linalg.norm(n)
        flat.append(tuple(range(len(verts), len(verts) + 3)))
        verts += [tuple(float(c) for c in x) for x in v]
        normals += [tuple(float(c) for c in n)] * 3
    return write_obj(path, verts, flat, normals=normals)


_OPEN_CAMERA = Camera(position=(0.9, 2.4, 1.6), target=(0.0, 0.5, 0.0))


def test_not_watertight(gl_clean, bake, tmp_path):
    """An open box (the cube without its top, face normals) seen from above, lit from above:
    its inside shows and shadows itself."""
    path = flat_obj(tmp_path / "open_box.obj", cube_faces(skip=("+y",)))
    check_against_exact(gl_clean, bake, scene_with(path, _OPEN_CAMERA), "open box", "open box")


def test_open_mesh_with_smooth_normals_seen_from_inside(gl_clean, bake, tmp_path):
    """The same open box without normals in the file: the loader averages them over the
    corners (54.7 degrees off each face), and the walls are seen from inside, where such a
    shading normal can face away from the eye although its face is seen. The exact renderer
    keeps it on the seen side of the geometric normal (render/truth.py's convention, which
    "other renderers must match"); the light field must too."""
    path = write_obj(tmp_path / "open_box_smooth.obj", CUBE_V, cube_faces(skip=("+y",)))
    check_against_exact(gl_clean, bake, scene_with(path, _OPEN_CAMERA), "open box, smooth normals",
                        "open box, smooth normals")  # fmt: skip


def test_single_triangle(gl_clean, bake, tmp_path):
    """One triangle tilted over the floor (its box is the padding only along its normal)."""
    verts = [(-0.6, 0.4, -0.3), (0.6, 0.5, -0.4), (0.0, 1.1, 0.5)]
    for path in (write_obj(tmp_path / "tri.obj", verts, [(0, 1, 2)]),
                 write_ply(tmp_path / "tri.ply", verts, [(0, 1, 2)])):  # fmt: skip
        check_against_exact(
            gl_clean, bake, scene_with(path), f"single triangle ({path.suffix})", "single triangle"
        )


# --------------------------------------------------------------------------- meshes refused


def _nan_meshes(tmp_path: Path) -> list[Path]:
    verts = list(CUBE_V) + [(float("nan"), 0.5, 0.0)]
    faces = cube_faces() + [(0, 1, 8)]
    return [write_obj(tmp_path / "nan.obj", verts, faces), write_ply(tmp_path / "nan.ply", verts, faces)]


def test_nan_vertices_are_refused(tmp_path):
    """A vertex with a NaN coordinate, used by a face: MeshError naming the file and the NaN,
    not a mesh with that face silently dropped."""
    for path in _nan_meshes(tmp_path):
        try:
            mesh = load_object_mesh(ObjectDesc("thing", mesh=path))
        except MeshError as e:
            print(f"{path.name}: refused: {e}")
            assert str(path) in str(e) and "NaN" in str(e)
            continue
        pytest.fail(f"{path.name} loaded with {mesh.triangle_count} triangles: the NaN vertex went unnoticed")


def test_nan_vertices_cli_exit_status_2(tmp_path, capsys):
    """Through the command line: exit status 2, the file named on stderr, no traceback, no image."""
    from lightslab.cli import main

    for path in _nan_meshes(tmp_path):
        scene = tmp_path / f"scene_{path.suffix[1:]}.toml"
        scene.write_text(
            "[camera]\nposition = [0.0, 1.5, 3.0]\ntarget = [0.0, 0.5, 0.0]\nfov_y_deg = 45.0\n"
            "[ambient]\ncolor = [1.0, 1.0, 1.0]\nintensity = 0.2\n"
            f'[[objects]]\nname = "thing"\nmesh = "{path.name}"\n'
        )
        out = tmp_path / f"out_{path.suffix[1:]}.npy"
        rc = main(["render", str(scene), "-o", str(out), "--renderer", "truth", "--size", "8x8"])
        err = capsys.readouterr().err
        print(f"{path.name}: exit {rc}: {err.strip()}")
        assert rc == 2
        assert path.name in err and "Traceback" not in err
        assert not out.exists()
