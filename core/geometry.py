"""Small linear-algebra helpers shared by every renderer: quaternions, placements, cameras.

Conventions (docs/SCENE.md): right-handed, +y up, quaternions are (x, y, z, w), matrices are
4x4 float64 NumPy arrays acting on column vectors (``M @ [x, y, z, 1]``). To upload a
matrix to GLSL (column-major) use ``gl_bytes(M)``.
"""

from __future__ import annotations

import math

import numpy as np


def normalize(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def quat_to_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of n quaternions (x, y, z, w), each normalised first."""
    x, y, z, w = normalize(np.asarray(q, dtype=np.float64).reshape(-1, 4)).T
    r = np.empty((len(x), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    r[:, 1, 0], r[:, 1, 1], r[:, 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    r[:, 2, 0], r[:, 2, 1], r[:, 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return r


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    return quat_to_matrices(q)[0]


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix."""
    m = np.asarray(m, dtype=np.float64)[:3, :3]
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = normalize(np.array(q))
    return q if q[3] >= 0 else -q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (x, y, z, w) quaternions (rotation b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc."""
    q0 = normalize(np.asarray(q0, dtype=np.float64))
    q1 = normalize(np.asarray(q1, dtype=np.float64))
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        return normalize(q0 + t * (q1 - q0))
    theta = np.arccos(d)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def trs_matrices(translations, rotations, scales) -> np.ndarray:
    """(n, 4, 4) model matrices T * R * S (uniform scale) of n placements at once: object
    space -> world space (the renderers place every object every frame)."""
    return _trs(translations, quat_to_matrices(rotations), scales)


def trs_and_inverses(translations, rotations, scales) -> tuple[np.ndarray, np.ndarray]:
    """``trs_matrices`` of n placements and their inverses (world space -> object space), the
    latter in closed form, S^-1 * R^T * T^-1 (a rotation's inverse is its transpose), from
    one conversion of the quaternions. Scales must be nonzero."""
    r = quat_to_matrices(rotations)
    s = np.asarray(scales, dtype=np.float64).reshape(-1, 1, 1)
    inverse = np.zeros((len(r), 4, 4))
    inverse[:, :3, :3] = r.transpose(0, 2, 1) / s
    inverse[:, :3, 3] = -np.einsum(
        "nij,nj->ni", inverse[:, :3, :3], np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    )
    inverse[:, 3, 3] = 1.0
    return _trs(translations, r, scales), inverse


def _trs(translations, r: np.ndarray, scales) -> np.ndarray:
    """T * R * S of the (n, 3, 3) rotation matrices ``r``."""
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    m = np.zeros((len(t), 4, 4))
    m[:, :3, :3] = r * np.asarray(scales, dtype=np.float64).reshape(-1, 1, 1)
    m[:, :3, 3] = t
    m[:, 3, 3] = 1.0
    return m


def trs_matrix(translation, rotation, scale: float) -> np.ndarray:
    """Model matrix T * R * S (uniform scale): object space -> world space."""
    return trs_matrices([translation], [rotation], [scale])[0]


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def look_at(eye, target, up) -> np.ndarray:
    """World -> view matrix (camera looks down -z, +y up). Computed on Python floats: it runs
    every frame, on three vectors, where NumPy's cost per call would be most of its time."""
    ex, ey, ez = (float(c) for c in eye)
    tx, ty, tz = (float(c) for c in target)
    ux, uy, uz = (float(c) for c in up)
    fx, fy, fz = _unit(tx - ex, ty - ey, tz - ez)
    sx, sy, sz = _unit(fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux)
    ux, uy, uz = sy * fz - sz * fy, sz * fx - sx * fz, sx * fy - sy * fx
    return np.array(
        [
            [sx, sy, sz, -(sx * ex + sy * ey + sz * ez)],
            [ux, uy, uz, -(ux * ex + uy * ey + uz * ez)],
            [-fx, -fy, -fz, fx * ex + fy * ey + fz * ez],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _unit(x: float, y: float, z: float) -> tuple[float, float, float]:
    """(x, y, z) scaled to length 1 (as ``normalize``: a zero vector stays zero)."""
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n) if n > 0 else (x, y, z)


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL clip matrix (view -> clip)."""
    f = 1.0 / np.tan(np.radians(fov_y_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def pixel_rays(camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """World-space rays through every pixel centre (docs/SCENE.md §2).

    Pixel (i, j), row 0 at the top, looks through normalised image coordinates
    ((j + 0.5) / W, (i + 0.5) / H). Returns (origins (H, W, 3), unit directions (H, W, 3)).
    """
    view = look_at(camera.position, camera.target, camera.up)
    cam_to_world = np.linalg.inv(view)
    tan_y = np.tan(np.radians(camera.fov_y_deg) / 2)
    tan_x = tan_y * width / height
    x = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_x
    y = (1 - (np.arange(height) + 0.5) / height * 2) * tan_y
    xx, yy = np.meshgrid(x, y)
    d_cam = np.stack([xx, yy, -np.ones_like(xx)], axis=-1)
    d = normalize(d_cam @ cam_to_world[:3, :3].T)
    o = np.broadcast_to(cam_to_world[:3, 3], d.shape).copy()
    return o, d


def gl_bytes(m: np.ndarray) -> bytes:
    """Bytes of a 4x4 (or 3x3) matrix in GLSL's column-major order, float32."""
    return np.ascontiguousarray(np.asarray(m, dtype=np.float32).T).tobytes()


def frustum_planes(view_proj: np.ndarray) -> np.ndarray:
    """(6, 4) inward planes (unit normal n, offset w: n·x + w >= 0 inside) of a world -> clip
    matrix (Gribb & Hartmann): left, right, bottom, top, near, far."""
    m = np.asarray(view_proj, dtype=np.float64)
    planes = np.array([m[3] + m[0], m[3] - m[0], m[3] + m[1], m[3] - m[1], m[3] + m[2], m[3] - m[2]])
    return planes / np.linalg.norm(planes[:, :3], axis=1, keepdims=True)


NO_NEAR = np.array([0, 1, 2, 3, 5])
"""The planes of ``frustum_planes`` but the near one: the frustum of a draw with depth
clamping, which draws what lies in front of the near plane at depth 0."""


def spheres_in(view_proj: np.ndarray, centres: np.ndarray, radii: np.ndarray, planes: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Per sphere, whether it meets the frustum of ``view_proj`` (conservative: inside or
    across each plane), or its ``planes`` alone (indices into ``frustum_planes``')."""
    p = frustum_planes(view_proj)
    if planes is not None:
        p = p[planes]
    dist = np.asarray(centres, dtype=np.float64).reshape(-1, 3) @ p[:, :3].T + p[:, 3]
    return (dist >= -np.asarray(radii, dtype=np.float64).reshape(-1)[:, None]).all(axis=1)
