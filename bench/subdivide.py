"""Meshes of growing triangle count for the cost-against-geometry sweep.

The claim under test (docs/METHOD.md §5, last line): the light-field renderer's cost per pixel
does not grow with triangle counts, the raster baseline's does. To show it the same object is
drawn at several triangle counts with the *same surface*: midpoint subdivision
(``trimesh.remesh.subdivide``) splits every triangle into four coplanar ones and interpolates
the vertex normals, so the shape, the shading and therefore the exact image stay the same
while the raster renderer has four times the triangles to draw per step. Each level is
written to a PLY file (with normals), which any renderer of the project loads like any other
mesh, and which the baker bakes anew (bake cost grows, render cost should not).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from lightslab.core.errors import MeshError
from lightslab.image.imageio import atomic_write

__all__ = [
    "SubdividedMesh",
    "centroid_split",
    "level_plan",
    "load_base",
    "subdivide_once",
    "sweep_levels",
]


@dataclass(frozen=True)
class SubdividedMesh:
    path: Path
    """PLY file holding the level (positions, faces, unit vertex normals)."""
    triangles: int
    """Face count of the level."""
    level: int
    """Number of midpoint subdivisions applied to the base mesh (0 = the base itself)."""


def load_base(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 3) f64, faces (M, 3) i64, unit vertex normals (N, 3) f64) of one mesh file.

    Multi-part files are merged (node transforms applied): the sweep needs one triangle soup.
    """
    try:
        loaded = trimesh.load(str(path), force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path}: the file holds no triangles")
    v = np.asarray(loaded.vertices, dtype=np.float64)
    f = np.asarray(loaded.faces, dtype=np.int64)
    n = np.asarray(loaded.vertex_normals, dtype=np.float64).copy()
    # Degenerate normals (the bunny has 22, around zero-area faces) get +y, as core/mesh.py
    # gives them, so level 0 shades like the original file.
    bad = ~np.all(np.isfinite(n), axis=1) | (np.linalg.norm(n, axis=1) < 1e-12)
    n[bad] = [0.0, 1.0, 0.0]
    return v, f, n / np.linalg.norm(n, axis=1, keepdims=True)


def subdivide_once(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One midpoint subdivision: 4x the faces, same surface, normals interpolated and renormalised."""
    v, f, attrs = _subdivide(vertices, faces, normals)
    n = attrs["normal"]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.where(length > 1e-20, length, 1.0)
    return v, f, n


def _subdivide(vertices, faces, normals):
    out = trimesh.remesh.subdivide(vertices, faces, vertex_attributes={"normal": normals})
    v, f, attrs = out
    return np.asarray(v), np.asarray(f, dtype=np.int64), attrs


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> None:
    """Binary PLY with normals, written atomically (temp file in the same folder, then rename)."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, process=False)
    data = mesh.export(file_type="ply", vertex_normal=True, encoding="binary")
    atomic_write(path, data)


def centroid_split(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-to-3 split at every face centroid: 3x the faces, same surface, no T-junctions.

    With midpoint subdivision (4x) it reaches counts between powers of four (16 k x 4² x 3² =
    2.35 M) without a 4 M level that would cost the raster and bake sides twice as much.
    """
    n_v = len(vertices)
    centres = vertices[faces].mean(axis=1)
    cn = normals[faces].sum(axis=1)
    length = np.linalg.norm(cn, axis=1, keepdims=True)
    cn = cn / np.where(length > 1e-20, length, 1.0)
    c = np.arange(n_v, n_v + len(faces))
    a, b, d = faces[:, 0], faces[:, 1], faces[:, 2]
    new_faces = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1), np.stack([d, a, c], 1)])
    return np.concatenate([vertices, centres]), new_faces, np.concatenate([normals, cn])


def level_plan(base_triangles: int, min_triangles: int) -> list[tuple[int, ...]]:
    """Split sequences (4 = midpoint, 3 = centroid) of the sweep's levels, by growing count.

    The last level is the smallest base x 4^a x 3^b >= ``min_triangles``; before it come the
    base and its powers-of-four levels below that count.
    """
    if base_triangles >= min_triangles:
        return [()]
    best: tuple[int, tuple[int, ...]] | None = None
    for a in range(12):
        for b in range(8):
            count = base_triangles * 4**a * 3**b
            if count >= min_triangles and (best is None or count < best[0]):
                best = (count, (4,) * a + (3,) * b)
    assert best is not None
    plan: list[tuple[int, ...]] = [()]
    k = 1
    while base_triangles * 4**k < best[0]:
        plan.append((4,) * k)
        k += 1
    plan.append(best[1])
    return plan


def sweep_levels(base: Path, min_triangles: int, out_dir: Path) -> list[SubdividedMesh]:
    """The sweep's meshes from ``level_plan``: PLY files ``<stem>_<splits>.ply`` in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    v0, f0, n0 = load_base(Path(base))
    made: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {(): (v0, f0, n0)}
    levels: list[SubdividedMesh] = []
    for plan in level_plan(len(f0), min_triangles):
        for i in range(1, len(plan) + 1):
            key = plan[:i]
            if key not in made:
                split = subdivide_once if key[-1] == 4 else centroid_split
                made[key] = split(*made[key[:-1]])
        v, f, n = made[plan]
        name = "x".join(str(s) for s in plan) or "base"
        path = out_dir / f"{Path(base).stem}_{name}.ply"
        _write_ply(path, v, f, n)
        levels.append(SubdividedMesh(path=path, triangles=int(len(f)), level=len(plan)))
    return levels
