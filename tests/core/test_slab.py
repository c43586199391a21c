"""Slab math: the NumPy mirror (bake.slab) against itself and against shaders/slab.glsl."""

from __future__ import annotations

from pathlib import Path

import moderngl
import numpy as np
import pytest

from lightslab.core import slab as S
from lightslab.core.errors import MeshError
from lightslab.gl.shaders import ShaderSource, default_source

TEST_SHADERS = Path(__file__).resolve().parents[1] / "shaders"
CENTER = np.array([0.3, -1.2, 0.7])
HALF = np.array([1.5, 0.4, 2.5])
N_UV, N_ST = 16, 64
TIES = np.array(
    [
        [1, 1, 0],
        [-1, 1, 0],
        [0, 1, 1],
        [0, -1, 1],
        [1, 1, 1],
        [-1, -1, -1],
        [0, 0, -1],
        [1, 0, 0],
        [0, -1, 0],
        [0.5, -0.5, 0.5],
    ],
    dtype=np.float64,
)
TIES_SLAB = [0, 1, 2, 3, 0, 1, 5, 0, 3, 0]


def random_rays(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    o = CENTER + rng.uniform(-3, 3, (n, 3)) * HALF
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


# --------------------------------------------------------------------------- NumPy only


def test_slab_of_ties_and_signs() -> None:
    assert S.slab_of(TIES).tolist() == TIES_SLAB
    for k in range(6):
        axis, sign = k // 2, 1.0 if k % 2 == 0 else -1.0
        d = np.zeros(3)
        d[axis] = sign
        assert int(S.slab_of(d)) == k
        assert S.slab_local_dir(k, d)[0] == 1.0  # A grows along travel


def test_transverse_axes_and_windows() -> None:
    # (b, e) = (y, z) for x, (z, x) for y, (x, y) for z; W = h_b + h_a, W_e = h_e + h_a.
    p = CENTER + np.array([1.0, 2.0, 3.0])
    assert S.slab_local(0, p, CENTER).tolist() == [1.0, 2.0, 3.0]
    assert S.slab_local(1, p, CENTER).tolist() == [-1.0, 2.0, 3.0]
    assert S.slab_local(2, p, CENTER).tolist() == [2.0, 3.0, 1.0]
    assert S.slab_local(5, p, CENTER).tolist() == [-3.0, 1.0, 2.0]
    wb, we = S.windows(HALF, np.arange(6))
    np.testing.assert_allclose(wb, [0.4 + 1.5] * 2 + [2.5 + 0.4] * 2 + [1.5 + 2.5] * 2)
    np.testing.assert_allclose(we, [2.5 + 1.5] * 2 + [1.5 + 0.4] * 2 + [0.4 + 2.5] * 2)
    np.testing.assert_allclose(S.slab_depth_half(np.arange(6), HALF), np.repeat(HALF, 2))


def test_padded_box_and_flat_meshes() -> None:
    c, h = S.padded_box(np.array([[-2.0, 0.0, -1.0], [2.0, 0.0, 1.0]]))  # a plane in xz
    diag = np.sqrt(4**2 + 2**2)
    np.testing.assert_allclose(c, [0, 0, 0])
    np.testing.assert_allclose(h, np.array([2, 0, 1]) + 0.01 * diag)
    assert h[1] > 0
    with pytest.raises(MeshError, match="one point"):
        S.padded_box(np.zeros((2, 3)))


def test_uvst_round_trip_and_ray_identity(rng: np.random.Generator) -> None:
    o, d = random_rays(rng, 5000)
    k = S.slab_of(d)
    uvst = S.ray_to_uvst(k, o, d, CENTER, HALF)
    assert np.abs(uvst[:, :2]).max() <= 1.0
    p, dd = S.uvst_to_ray(k, *uvst.T, CENTER, HALF)
    np.testing.assert_allclose(dd, d, atol=1e-12)
    # the focal-plane point lies on the original line, on the plane A = 0
    err = np.linalg.norm(np.cross(p - o, d), axis=1)
    print(f"uvst -> ray: max distance of the focal point from the ray {err.max():.2e}")
    assert err.max() < 1e-12
    assert np.abs(S.slab_local(k, p, CENTER)[:, 0]).max() < 1e-12
    a = rng.uniform(-1, 1, len(k)) * S.slab_depth_half(k, HALF)
    q = S.slab_point(k, uvst, a, CENTER)
    assert np.abs(S.slab_local(k, q, CENTER)[:, 0] - a).max() < 1e-12
    assert np.linalg.norm(np.cross(q - o, d), axis=1).max() < 1e-12


def test_every_ray_meeting_the_box_is_inside_its_window(rng: np.random.Generator) -> None:
    # Lines through random points of the box (corners included): |s| <= W_b, |t| <= W_e.
    corners = CENTER + HALF * np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    inside = CENTER + rng.uniform(-1, 1, (20000, 3)) * HALF
    pts = np.concatenate([inside, np.repeat(corners, 500, axis=0)])
    d = rng.normal(size=pts.shape)
    o = pts - 10.0 * np.linalg.norm(HALF) * d / np.linalg.norm(d, axis=1, keepdims=True)
    k = S.slab_of(d)
    uvst = S.ray_to_uvst(k, o, d, CENTER, HALF)
    wb, we = S.windows(HALF, k)
    margin = np.minimum(wb - np.abs(uvst[:, 2]), we - np.abs(uvst[:, 3]))
    print(f"window coverage: {len(k)} rays, smallest margin {margin.min():.3e}")
    assert margin.min() >= -1e-9
    assert np.abs(uvst[:, :2]).max() <= 1.0 + 1e-12


def test_sample_positions_and_continuous_indices() -> None:
    u = S.uv_samples(5)
    np.testing.assert_allclose(u, [-1, -0.5, 0, 0.5, 1])
    np.testing.assert_allclose(S.uv_index(u, 5), np.arange(5))
    np.testing.assert_allclose(S.uv_value(np.arange(5), 5), u)
    s = S.st_samples(4, 2.0)
    np.testing.assert_allclose(s, [-1.5, -0.5, 0.5, 1.5])
    np.testing.assert_allclose(S.st_texel(s, 2.0, 4), np.arange(4))
    np.testing.assert_allclose(S.st_texel(np.array([-2.0, 2.0]), 2.0, 4), [-0.5, 3.5])
    np.testing.assert_allclose(S.st_value(S.st_texel(0.3, 2.0, 4), 2.0, 4), 0.3)
    with pytest.raises(ValueError):
        S.uv_samples(1)


def test_oct_round_trip(rng: np.random.Generator) -> None:
    n = rng.normal(size=(20000, 3))
    n = np.concatenate([n, np.eye(3), -np.eye(3), TIES])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = S.oct_encode(n)
    assert np.abs(p).max() <= 1.0
    err = np.linalg.norm(S.oct_decode(p) - n, axis=1).max()
    # through the stored 16-bit unorm
    q = np.round((p + 1) / 2 * 65535) / 65535 * 2 - 1
    err16 = np.degrees(np.arccos(np.clip(np.sum(S.oct_decode(q) * n, axis=1), -1, 1))).max()
    print(f"octahedral: round trip {err:.1e}, through unorm16 {err16:.4f} deg")
    assert err < 1e-12
    assert err16 < 0.01


def test_slab_frame_codes_match_decode_rotate_encode(rng: np.random.Generator) -> None:
    """The fast float32 re-encode used at upload equals the float64 composition it replaces."""
    n = rng.normal(size=(20000, 3))
    n = np.concatenate([n, np.eye(3), -np.eye(3), TIES])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    codes = np.round((S.oct_encode(n) + 1) / 2 * 65535).astype(np.uint16)
    codes = np.concatenate([codes, np.array([[0, 0], [65535, 65535], [0, 65535], [32768, 0]], np.uint16)])
    for k in range(6):
        loc = S.slab_local_dir(k, S.oct_decode(codes / 65535.0 * 2.0 - 1.0))
        want = S.oct_encode(np.stack([loc[:, 1], loc[:, 2], -loc[:, 0]], axis=-1))
        cx, cy = S.slab_frame_codes(codes, k)
        assert cx.dtype == np.float32
        err = np.abs(np.stack([cx, cy], axis=-1) - want).max()
        assert err < 1e-6, f"slab {k}: {err:.2e}"


def test_depth_unorm_round_trip() -> None:
    zn = np.linspace(-1, 1, 1001)
    back = S.unorm16_to_zn(S.zn_to_unorm16(zn))
    assert np.abs(back - zn).max() <= 1.0 / 65535 + 1e-12
    assert S.zn_to_unorm16(np.array(1.0)) == 65535


# --------------------------------------------------------------------------- GLSL mirror


def _run_mirror(ctx: moderngl.Context, run_fragment, mode: int, o: np.ndarray, d: np.ndarray):
    h, w = o.shape[:2]
    tex_o = ctx.texture((w, h), 4, np.ascontiguousarray(o, np.float32).tobytes(), dtype="f4")
    tex_d = ctx.texture((w, h), 4, np.ascontiguousarray(d, np.float32).tobytes(), dtype="f4")
    try:
        for t in (tex_o, tex_d):
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        every = {"u_center": tuple(CENTER), "u_half": tuple(HALF), "u_n_uv": N_UV, "u_n_st": N_ST}
        return run_fragment(
            "slab_mirror.frag",
            every,
            size=(w, h),
            defines={"MODE": mode},
            textures={"u_origins": tex_o, "u_dirs": tex_d},
            source=ShaderSource(TEST_SHADERS, *default_source().roots),
        ).astype(np.float64)
    finally:
        tex_o.release()
        tex_d.release()


def test_glsl_matches_numpy(ctx, run_fragment, rng: np.random.Generator) -> None:
    side = 64
    o, d = random_rays(rng, side * side - len(TIES))
    d = np.concatenate([d, TIES / np.linalg.norm(TIES, axis=1, keepdims=True)])
    o = np.concatenate([o, CENTER + rng.uniform(-3, 3, (len(TIES), 3)) * HALF])
    o4 = np.zeros((side * side, 4))
    o4[:, :3] = o
    d4 = np.zeros((side * side, 4))
    d4[:, :3] = d
    k0 = S.slab_of(d)
    o4[:, 3] = rng.uniform(-1, 1, len(o)) * S.slab_depth_half(k0, HALF)
    # NumPy sees exactly the float32 values the shader reads
    o4 = o4.astype(np.float32).astype(np.float64)
    d4 = d4.astype(np.float32).astype(np.float64)
    o, d, a = o4[:, :3], d4[:, :3], o4[:, 3]
    o_img, d_img = o4.reshape(side, side, 4), d4.reshape(side, side, 4)

    k = S.slab_of(d)
    uvst = S.ray_to_uvst(k, o, d, CENTER, HALF)
    wb, we = S.windows(HALF, k)
    w = np.stack([wb, wb, wb, we], axis=1)  # scale of each uvst column: 1 for slopes
    w[:, :2] = 1.0
    p, dd = S.uvst_to_ray(k, *uvst.T, CENTER, HALF)

    got = {m: _run_mirror(ctx, run_fragment, m, o_img, d_img).reshape(-1, 4) for m in range(9)}
    assert got[1][:, 0].astype(int).tolist() == k.tolist()
    assert got[1][-len(TIES) :, 0].astype(int).tolist() == TIES_SLAB
    figures = {}

    def check(name: str, g: np.ndarray, want: np.ndarray, scale) -> None:
        rel = np.abs(g - want) / scale
        figures[name] = rel.max()
        assert rel.max() < 1e-5, f"{name}: GLSL differs from NumPy by {rel.max():.2e} (relative)"

    check("ray_to_uvst", got[0], uvst, w)
    check("uv_index", got[1][:, 1], S.uv_index(uvst[:, 0], N_UV), N_UV - 1)
    check("st_texel s", got[1][:, 2], S.st_texel(uvst[:, 2], wb, N_ST), N_ST)
    check("st_texel t", got[1][:, 3], S.st_texel(uvst[:, 3], we, N_ST), N_ST)
    scale3 = np.maximum(wb, we)[:, None]
    check("uvst_to_ray point", got[2][:, :3], p, scale3)
    check("uvst_to_ray dir", got[3][:, :3], dd, 1.0)
    check("slab_depth_half", got[3][:, 3], S.slab_depth_half(k, HALF), scale3[:, 0])
    check("slab_point", got[4][:, :3], S.slab_point(k, uvst, a, CENTER), scale3)
    check("slab_windows", got[5][:, :2], np.stack([wb, we], axis=1), scale3)
    check("uv_index v", got[5][:, 2], S.uv_index(uvst[:, 1], N_UV), N_UV - 1)
    assert got[5][:, 3].astype(int).tolist() == (k // 2).tolist()
    check("oct_encode", got[6][:, :2], S.oct_encode(d), 1.0)
    check("oct_decode", got[7][:, :3], S.oct_decode(S.oct_encode(d)), 1.0)
    check("slab_frame", got[8][:, :3], 0.0, scale3)
    print("GLSL vs NumPy, max error relative to the window:")
    for name, value in figures.items():
        print(f"  {name:<20} {value:.2e}")


def test_box_interval_glsl_matches_numpy(ctx, run_fragment, rng: np.random.Generator) -> None:
    """slab.glsl box_interval against its NumPy mirror, with rays parallel to faces (zero
    direction components) and origins on faces among them: defined results, no inf or NaN."""
    side = 64
    n = side * side
    f32 = np.float32
    lo = (CENTER.astype(f32) - HALF.astype(f32)).astype(np.float64)
    hi = (CENTER.astype(f32) + HALF.astype(f32)).astype(np.float64)
    o = CENTER + rng.uniform(-2, 2, (n, 3)) * HALF
    d = rng.normal(size=(n, 3))
    rows = np.arange(n)
    one = rows % 4 == 1  # one component zero
    two = rows % 8 == 2  # two components zero
    axis = rng.integers(0, 3, n)
    d[one, axis[one]] = 0.0
    d[two, axis[two]] = 0.0
    d[two, (axis[two] + 1) % 3] = 0.0
    on_face = rows % 3 == 0  # origin exactly on a face plane of the axis it is parallel to
    pick = on_face & (one | two)
    o[pick, axis[pick]] = np.where(rng.random(int(pick.sum())) < 0.5, lo[axis[pick]], hi[axis[pick]])
    o4 = np.zeros((n, 4))
    o4[:, :3] = o
    d4 = np.zeros((n, 4))
    d4[:, :3] = d
    o4 = o4.astype(f32).astype(np.float64)
    d4 = d4.astype(f32).astype(np.float64)
    got = _run_mirror(ctx, run_fragment, 9, o4.reshape(side, side, 4), d4.reshape(side, side, 4)).reshape(
        -1, 4
    )
    want = S.box_interval(lo, hi, o4[:, :3], d4[:, :3])
    assert np.isfinite(got).all()
    assert int(pick.sum()) > 100 and int((one | two).sum()) > 1000
    hit_want = want[:, 0] < want[:, 1]
    hit_got = got[:, 0] < got[:, 1]
    clear = np.abs(want[:, 0] - want[:, 1]) > 1e-4 * np.maximum(1.0, np.abs(want).min(axis=1))
    assert (hit_got == hit_want)[clear].all(), (
        f"{int((hit_got != hit_want)[clear].sum())} rays disagree on hit"
    )
    both = hit_want & clear
    for c in range(2):
        w, g = want[both, c], got[both, c]
        bounded = np.abs(w) < 1e29
        assert np.array_equal(np.abs(g) >= 1e29, ~bounded)
        rel = np.abs(g[bounded] - w[bounded]) / np.maximum(1.0, np.abs(w[bounded]))
        assert rel.max() < 1e-5, f"t{c}: GLSL differs from NumPy by {rel.max():.2e}"
