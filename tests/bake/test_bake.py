"""The GL bake: coverage proof against ray casting, closed forms for a sphere, GL limits."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import moderngl
import numpy as np
import pytest
import trimesh
from scenes import refuse_allocations
from trimesh.ray.ray_pyembree import RayMeshIntersector

from lightslab.bake import baker
from lightslab.bake.baker import bake_object, bake_scene, resolve_supersamples
from lightslab.bake.fields import ObjectFields, unorm
from lightslab.core import slab as S
from lightslab.core.color import srgb_encode
from lightslab.core.errors import GLLimitError, LightslabError, SceneError
from lightslab.core.mesh import ObjectMesh, load_object_mesh
from lightslab.core.scene import SLAB_NAMES, BakeSettings, ObjectDesc, Primitive, Scene
from lightslab.gl.context import gl_limits
from lightslab.gl.shaders import ShaderCache

N_UV, N_ST = 8, 64
RAYS = 3000
JUMP_TEXELS = 3.0
"""A ray is a silhouette ray when a bilinear corner is not fully covered or the corners'
depths span more than this many focal-plane texels (a depth jump)."""

CASES = ("sphere", "box", "capsule", "bunny", "duck", "knot")
SUPERSAMPLED = ("bunny", "duck", "knot")
"""Also checked at supersample 2 (bake_scene's default): the front-cluster depth. A prefiltered
depth is the mean over the texel's area, not the depth of its centre ray, so on the bunny's fine
relief (0.15 units under 64 texels) some interior rays land beyond one texel."""
WITHIN_ONE_TEXEL = {1: 0.99, 2: 0.988}
"""Share of interior rays whose baked depth is within one focal-plane texel of the exact hit,
per supersampling: measured on llvmpipe 99.30 % (bunny) to 100 % at 1, 99.24 % (bunny) to
99.77 % at 2; bounds at 1.5x the misses."""


def _desc(name: str, assets: Path) -> ObjectDesc:
    bake = BakeSettings(uv=N_UV, st=N_ST)
    prims = {
        "sphere": Primitive("sphere", {"radius": 0.5, "subdivisions": 4}),
        "box": Primitive("box", {"extents": [2.0, 0.6, 1.2]}),
        "capsule": Primitive("capsule", {"radius": 0.05, "height": 0.22}),  # the demo's arm
    }
    files = {"bunny": "bunny.ply", "duck": "Duck.glb", "knot": "quadknot.obj"}
    if name in prims:
        return ObjectDesc(name=name, primitive=prims[name], bake=bake)
    return ObjectDesc(name=name, mesh=assets / files[name], bake=bake)


_BAKED: dict[tuple[str, int], tuple[ObjectDesc, ObjectMesh, ObjectFields]] = {}


@pytest.fixture
def baked(gl_clean, assets_dir):
    """(name, ss) -> (desc, mesh, fields), baked once per session at uv 8, st 64."""

    def get(name: str, ss: int = 1):
        if (name, ss) not in _BAKED:
            obj = _desc(name, assets_dir)
            mesh = load_object_mesh(obj)
            start = time.perf_counter()
            fields = bake_object(gl_clean, obj, mesh, supersample=ss)
            secs = time.perf_counter() - start
            print(
                f"bake {name} (supersample {ss}): {mesh.triangle_count} triangles, "
                f"{fields.ray_count:,} rays, {fields.raw_bytes / 2**20:.1f} MiB, {secs:.2f} s"
            )
            _BAKED[name, ss] = (obj, mesh, fields)
        return _BAKED[name, ss]

    return get


def _trimesh(mesh: ObjectMesh) -> trimesh.Trimesh:
    pos, faces, _ = mesh.merged()
    return trimesh.Trimesh(pos.astype(np.float64), faces, process=False)


def _lookup(fields: ObjectFields, k: np.ndarray, iu, iv, s, t):
    """Nearest and bilinear focal-plane lookups at uv sample (iu, iv) of slab k (per ray)."""
    n = fields.st
    # every camera-plane sample has its own tight window (slab.windows with its slopes)
    wb, we = S.windows(fields.box_half, k, S.uv_value(iu, fields.uv), S.uv_value(iv, fields.uv))
    fs, ft = S.st_texel(s, wb, n), S.st_texel(t, we, n)
    js = np.clip(np.round(fs).astype(int), 0, n - 1)
    jt = np.clip(np.round(ft).astype(int), 0, n - 1)
    cov = np.zeros(len(k))
    amb = np.zeros((len(k), 4))
    zc = np.zeros((len(k), 4))
    covc = np.zeros((len(k), 4))
    s0, t0 = np.floor(fs).astype(int), np.floor(ft).astype(int)
    ws, wt = fs - s0, ft - t0
    for slab in np.unique(k):
        m = k == slab
        sf = fields.slabs[int(slab)]
        a = unorm(sf.ambient[iu[m], iv[m], js[m], jt[m]])
        amb[m] = a * 255  # sRGB8 units
        cov[m] = a[:, 3]
        for c, (ds, dt) in enumerate(((0, 0), (1, 0), (0, 1), (1, 1))):
            cs = np.clip(s0[m] + ds, 0, n - 1)
            ct = np.clip(t0[m] + dt, 0, n - 1)
            covc[m, c] = unorm(sf.ambient[iu[m], iv[m], cs, ct, 3])
            zc[m, c] = S.unorm16_to_zn(sf.geometry[iu[m], iv[m], cs, ct, 0])
    w = np.stack([(1 - ws) * (1 - wt), ws * (1 - wt), (1 - ws) * wt, ws * wt], axis=1)
    return cov, amb, covc, zc, (zc * w).sum(axis=1)


def _albedo_at_hits(mesh: ObjectMesh, tri: np.ndarray, loc: np.ndarray) -> np.ndarray:
    """Exact linear albedo (colors × nearest texel of the texture) at ray hits."""
    _, faces, part_of = mesh.merged()
    starts = np.cumsum([0] + [len(p.faces) for p in mesh.parts])
    out = np.zeros((len(tri), 3))
    pos = np.concatenate([p.positions for p in mesh.parts]).astype(np.float64)
    bary = trimesh.triangles.points_to_barycentric(pos[faces[tri]], loc)
    for i, part in enumerate(mesh.parts):
        m = part_of[tri] == i
        f = part.faces[tri[m] - starts[i]]
        b = bary[m][:, :, None]
        col = (part.colors[f] * b).sum(axis=1)
        if part.texture is not None and part.uvs is not None:
            uv = (part.uvs[f] * b).sum(axis=1)
            h, w = part.texture.shape[:2]
            x = np.floor(np.mod(uv[:, 0], 1.0) * w).astype(int) % w
            y = np.floor(np.mod(uv[:, 1], 1.0) * h).astype(int) % h
            col = col * part.texture[y, x]
        out[m] = col
    return out


@pytest.mark.parametrize(("name", "ss"), [(n, 1) for n in CASES] + [(n, 2) for n in SUPERSAMPLED])
def test_coverage_and_depth_against_ray_casting(name, ss, baked, rng) -> None:
    obj, mesh, fields = baked(name, ss)
    center, half = fields.box_center, fields.box_half
    tm = _trimesh(mesh)
    caster = RayMeshIntersector(tm)
    far = 4.0 * float(np.linalg.norm(half))
    p, _ = trimesh.sample.sample_surface(tm, RAYS, seed=int(rng.integers(1 << 31)))
    d = rng.normal(size=(RAYS, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    # 1. The slab chosen for any ray through the object holds it: slopes and window.
    k = S.slab_of(d)
    uvst = S.ray_to_uvst(k, p - far * d, d, center, half)
    wb, we = S.windows(half, k, uvst[:, 0], uvst[:, 1])  # the tight windows of each ray's slope
    assert np.abs(uvst[:, :2]).max() <= 1.0 + 1e-12
    assert np.all(np.abs(uvst[:, 2]) <= wb + 1e-9) and np.all(np.abs(uvst[:, 3]) <= we + 1e-9)

    # 2. Snap each ray to its nearest camera-plane sample (through the same surface point) and
    #    compare the baked fields with the exact first hit.
    n_uv = fields.uv
    iu = np.round(S.uv_index(uvst[:, 0], n_uv)).astype(int)
    iv = np.round(S.uv_index(uvst[:, 1], n_uv)).astype(int)
    slope = np.stack([np.ones(RAYS), S.uv_value(iu, n_uv), S.uv_value(iv, n_uv)], axis=1)
    d2 = S.slab_object_dir(k, slope / np.linalg.norm(slope, axis=1, keepdims=True))
    o2 = p - far * d2
    loc, ray_idx, tri = caster.intersects_location(o2, d2, multiple_hits=False)
    hit = np.zeros((RAYS, 3))
    hit_tri = np.full(RAYS, -1)
    hit[ray_idx], hit_tri[ray_idx] = loc, tri
    ok = hit_tri >= 0  # embree may slip through a shared edge now and then
    k, iu, iv, o2, d2, hit, hit_tri = (x[ok] for x in (k, iu, iv, o2, d2, hit, hit_tri))
    uvst2 = S.ray_to_uvst(k, o2, d2, center, half)
    cov, amb, covc, zc, zn = _lookup(fields, k, iu, iv, uvst2[:, 2], uvst2[:, 3])

    footprint = S.texel_footprint(half, k, fields.st)
    h_a = S.slab_depth_half(k, half)
    spread = (zc.max(axis=1) - zc.min(axis=1)) * h_a
    # partly covered texels (supersampling) are silhouette texels too
    interior = (covc.min(axis=1) == 1) & (spread <= JUMP_TEXELS * footprint)
    point = S.slab_point(k, uvst2, zn * h_a, center)
    err = np.linalg.norm(point - hit, axis=1) / footprint
    within = err[interior] <= 1.0
    held_all = (cov > 0).mean()
    held_interior = (cov[interior] > 0).mean()
    line = (
        f"{name} ss{ss}: {ok.sum()} hit rays, {interior.mean():.1%} away from silhouettes; "
        f"field holds a hit for {held_all:.2%} (all) / {held_interior:.2%} (interior); "
        f"depth error / texel: median {np.median(err[interior]):.3f}, "
        f"p99 {np.quantile(err[interior], 0.99):.3f}, within 1 texel {within.mean():.2%}"
    )
    textured = any(part.texture is not None for part in mesh.parts)
    if (textured or name == "bunny") and ss == 1:  # texture or vertex colours: check the ambient field too
        want = np.round(
            srgb_encode(np.clip(np.asarray(_albedo_at_hits(mesh, hit_tri, hit), dtype=np.float64), 0.0, 1.0))
            * 255
        )
        diff = np.abs(amb[:, :3] - want).max(axis=1)[interior & (cov == 1)]
        line += f"; albedo |Δ| sRGB8 median {np.median(diff):.1f}, p90 {np.quantile(diff, 0.9):.1f}"
        assert np.median(diff) <= 0.6  # measured 0.1 (bunny), 0.4 (duck)
    print(line)
    assert interior.mean() > 0.3
    assert held_interior >= 0.999
    assert within.mean() >= WITHIN_ONE_TEXEL[ss]
    assert np.median(err[interior]) < 0.05  # measured 0.000-0.034; a half-texel misregistration is 0.5


def _texel_rays(fields: ObjectFields, k: int):
    """(focal points, unit directions, (u, v, s, t)) of every texel of slab k: (uv, uv, st, st)."""
    n_uv, n_st = fields.uv, fields.st
    u = S.uv_samples(n_uv)
    uu, vv, js, jt = np.meshgrid(u, u, np.arange(n_st), np.arange(n_st), indexing="ij")
    wb, we = S.windows(fields.box_half, k, uu, vv)  # each sample's tight window
    ss, tt = S.st_value(js, wb, n_st), S.st_value(jt, we, n_st)
    p, d = S.uvst_to_ray(k, uu, vv, ss, tt, fields.box_center)
    return p, d, np.stack([uu, vv, ss, tt], axis=-1)


def test_sphere_closed_form(gl_clean) -> None:
    r, albedo = 0.7, (0.8, 0.5, 0.2)
    obj = ObjectDesc(
        name="ball",
        primitive=Primitive("sphere", {"radius": r, "subdivisions": 6}),
        albedo=albedo,
        bake=BakeSettings(uv=N_UV, st=N_ST),
    )
    mesh = load_object_mesh(obj)
    fields = bake_object(gl_clean, obj, mesh)
    want_rgb = srgb_encode(np.clip(np.array(albedo, dtype=np.float64), 0.0, 1.0))
    worst = {"rgb": 0.0, "D": 0.0, "depth": 0.0, "normal_deg": 0.0}
    texels = 0
    for k, sf in fields.slabs.items():
        p0, d, _ = _texel_rays(fields, k)
        b = np.sum(p0 * d, axis=-1)
        disc = b * b - (np.sum(p0 * p0, axis=-1) - r * r)
        lam = -b - np.sqrt(np.maximum(disc, 0))
        x = p0 + lam[..., None] * d
        n = x / r
        cos = np.sum(n * -d, axis=-1)
        sel = (disc > 0) & (cos > 0.3)
        texels += int(sel.sum())
        amb, geo = unorm(sf.ambient[sel]), sf.geometry[sel].astype(float)
        assert np.all(amb[:, 3] == 1.0)
        worst["rgb"] = max(worst["rgb"], np.abs(amb[:, :3] - want_rgb).max())
        worst["D"] = max(worst["D"], np.abs(geo[:, 3] / 65535 - cos[sel]).max())
        a_true = S.slab_local(k, x[sel], fields.box_center)[:, 0]
        a_got = S.unorm16_to_zn(geo[:, 0]) * S.slab_depth_half(k, fields.box_half)
        worst["depth"] = max(worst["depth"], np.abs(a_got - a_true).max() / r)
        n_got = S.oct_decode(geo[:, 1:3] / 65535 * 2 - 1)
        ang = np.degrees(np.arccos(np.clip(np.sum(n_got * n[sel], axis=-1), -1, 1)))
        worst["normal_deg"] = max(worst["normal_deg"], ang.max())
        # rays that pass the sphere by more than a texel miss, with the documented values
        footprint = S.texel_footprint(fields.box_half, k, fields.st)
        miss = np.sqrt(np.maximum(np.sum(p0 * p0, axis=-1) - b * b, 0)) > r + footprint
        assert np.all(sf.ambient[miss][:, 3] == 0)
        assert np.all(sf.geometry[miss] == np.array([65535, 32768, 32768, 0]))
    print(
        f"sphere closed form over {texels:,} texels (cos θ > 0.3): max |Δ sRGB| {worst['rgb']:.1e}, "
        f"max |ΔD| {worst['D']:.2e}, max |Δdepth| {worst['depth']:.2e} r, "
        f"max normal error {worst['normal_deg']:.3f}°; bake {fields.bake_seconds:.2f} s"
    )
    assert worst["rgb"] <= 1 / 65535  # 16-bit quantisation
    # icosphere subdivision 6: faces lie within 1.2e-4 r of the sphere (chord sag); measured
    # on llvmpipe |ΔD| 2.14e-4, |Δdepth| 2.18e-4 r, normals 0.014°
    assert worst["D"] < 3e-4
    assert worst["depth"] < 3e-4
    assert worst["normal_deg"] < 0.02


def test_supersampled_coverage_is_the_projected_area(gl_clean) -> None:
    r = 0.7
    obj = ObjectDesc(name="ball", primitive=Primitive("sphere", {"radius": r, "subdivisions": 6}))
    mesh = load_object_mesh(obj)
    fields = bake_object(gl_clean, obj, mesh, uv=4, st=32, slabs=["+x", "-z"], supersample=3)
    errors = []
    partial = 0
    for k, sf in fields.slabs.items():
        cov = unorm(sf.ambient[..., 3])
        partial += int(((cov > 0) & (cov < 1)).sum())
        u = S.uv_samples(fields.uv)
        uu, vv = np.meshgrid(u, u, indexing="ij")
        wb, we = S.windows(fields.box_half, k, uu, vv)
        texel_area = (2 * wb / fields.st) * (2 * we / fields.st)
        want = np.pi * r * r * np.sqrt(1 + uu**2 + vv**2)  # the sphere's shadow along (1, u, v)
        errors.append(np.abs(cov.sum(axis=(2, 3)) * texel_area / want - 1).max())
    print(f"supersample 3: coverage area error max {max(errors):.2%}, {partial} partial texels")
    assert partial > 0
    assert max(errors) < 0.005  # measured 0.36 % on llvmpipe


def test_resolve_shader_matches_numpy(gl_clean, rng) -> None:
    ss, n = 3, 8
    size = n * ss
    hit = rng.random((size, size)) < 0.6
    albedo = np.concatenate([rng.random((size, size, 3)), hit[..., None]], axis=-1)
    zn = rng.uniform(-0.9, 0.9, (size, size))
    zn[:, : size // 2] = np.where(rng.random((size, size // 2)) < 0.5, -0.5, 0.4)  # depth jumps
    nrm = rng.normal(size=(size, size, 3))
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    geometry = np.concatenate([zn[..., None], rng.random((size, size, 1)), S.oct_encode(nrm)], -1)
    albedo, geometry = albedo.astype(np.float32), geometry.astype(np.float32)
    cache = ShaderCache(gl_clean)
    previous = gl_clean.fbo
    objs = []
    try:
        prog = cache.program("fullscreen_triangle.vert", "bake_resolve.frag")
        tex = [gl_clean.texture((size, size), 4, a.tobytes(), dtype="f4") for a in (albedo, geometry)]
        outs = [gl_clean.texture((n, n), 4, dtype="f4") for _ in range(2)]
        fbo = gl_clean.framebuffer(outs)
        vao = gl_clean.vertex_array(prog, [])
        objs = [*tex, *outs, fbo, vao]
        for i, t in enumerate(tex):
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            t.use(location=i)
        prog["u_albedo"].value, prog["u_geometry"].value = 0, 1
        prog["u_ss"].value, prog["u_cluster_zn"].value = ss, 0.05
        fbo.use()
        fbo.viewport = (0, 0, n, n)
        gl_clean.enable_only(moderngl.NOTHING)
        vao.render(moderngl.TRIANGLES, vertices=3)
        got = [
            np.frombuffer(fbo.read(components=4, dtype="f4", attachment=i), np.float32).reshape(n, n, 4)
            for i in range(2)
        ]
    finally:
        for o in objs:
            o.release()
        cache.release()
        previous.use()
    want = resolve_supersamples(albedo, geometry, ss, 0.05)
    err = {
        "albedo": np.abs(got[0][..., :3] - want.albedo).max(),
        "coverage": np.abs(got[0][..., 3] - want.coverage).max(),
        "zn": np.abs(got[1][..., 0] - want.zn).max(),
        "D": np.abs(got[1][..., 1] - want.diffuse).max(),
        "oct": np.abs(got[1][..., 2:4] - want.octa).max(),
    }
    print("resolve GLSL vs NumPy:", ", ".join(f"{k} {v:.1e}" for k, v in err.items()))
    assert max(err.values()) < 3e-7  # measured 1.8e-7 (oct) on llvmpipe: float32 rounding
    # the depth jump: front cluster only, never the mean of both surfaces
    assert np.all(np.isin(np.round(want.zn[:, : n // 2][want.coverage[:, : n // 2] > 0], 4), [-0.5, 0.4]))


def test_front_cluster_and_hit_means() -> None:
    albedo = np.array([[[1, 0, 0, 1], [0, 1, 0, 1]], [[0, 0, 1, 1], [0, 0, 0, 0]]], np.float32)
    octz = S.oct_encode(np.array([0.0, 0.0, 1.0]))
    geo = np.zeros((2, 2, 4), np.float32)
    geo[..., 0] = [[-0.5, -0.49], [0.5, 1.0]]
    geo[..., 1] = [[0.2, 0.4], [0.6, 0.0]]
    geo[..., 2:4] = octz
    r = resolve_supersamples(albedo[None], geo[None], 2, 0.05)
    assert r.coverage[0, 0, 0] == pytest.approx(0.75)
    assert r.zn[0, 0, 0] == pytest.approx(-0.495)  # the front pair, not the far 0.5
    np.testing.assert_allclose(r.albedo[0, 0, 0], [1 / 3] * 3)  # mean over hits only
    assert r.diffuse[0, 0, 0] == pytest.approx(0.4)


def test_dilation_fills_two_rings_only() -> None:
    albedo = np.zeros((1, 9, 9, 3))
    cov = np.zeros((1, 9, 9))
    albedo[0, 4, 4] = [1.0, 0.5, 0.25]
    cov[0, 4, 4] = 1.0
    baker.dilate_albedo(albedo, cov, rings=2)
    filled = np.any(albedo[0] > 0, axis=-1)
    assert filled[2:7, 2:7].all() and filled.sum() == 25
    np.testing.assert_allclose(albedo[0, 2, 6], [1.0, 0.5, 0.25])
    assert cov.sum() == 1.0


def test_gl_limits_are_enforced(gl_clean, monkeypatch) -> None:
    obj = ObjectDesc(name="ball", primitive=Primitive("sphere", {"radius": 1.0, "subdivisions": 2}))
    mesh = load_object_mesh(obj)
    real = gl_limits(gl_clean)
    monkeypatch.setattr(baker, "gl_limits", lambda ctx: dataclasses.replace(real, max_texture_size=32))
    with pytest.raises(GLLimitError, match="GL_MAX_TEXTURE_SIZE = 32"):
        bake_object(gl_clean, obj, mesh, uv=4, st=64)
    with pytest.raises(GLLimitError, match="GL_MAX_TEXTURE_SIZE"):
        bake_object(gl_clean, obj, mesh, uv=4, st=16, supersample=4)
    small_rb = dataclasses.replace(real, max_renderbuffer_size=16)
    monkeypatch.setattr(baker, "gl_limits", lambda ctx: small_rb)
    with pytest.raises(GLLimitError, match="GL_MAX_RENDERBUFFER_SIZE = 16"):
        bake_object(gl_clean, obj, mesh, uv=4, st=32)
    one_target = dataclasses.replace(real, max_draw_buffers=1)
    monkeypatch.setattr(baker, "gl_limits", lambda ctx: one_target)
    with pytest.raises(GLLimitError, match="GL_MAX_DRAW_BUFFERS"):
        bake_object(gl_clean, obj, mesh, uv=4, st=16)
    for bad in ({"uv": 1}, {"st": 0}, {"supersample": 0}):
        with pytest.raises(LightslabError, match=next(iter(bad))):
            bake_object(gl_clean, obj, mesh, **{"uv": 4, "st": 16, **bad})


def test_an_allocation_the_device_refuses_is_named(gl_clean, monkeypatch) -> None:
    """A driver out of memory for the bake's sample atlas: the bake is refused with the
    atlas's size, its MiB and how to ask for less, what it made is released, and the next
    bake gives the same fields as one before."""
    obj = ObjectDesc(name="ball", primitive=Primitive("sphere", {"radius": 1.0, "subdivisions": 2}))
    mesh = load_object_mesh(obj)
    kw = dict(uv=4, st=16, slabs=["+y"], supersample=2)
    before = bake_object(gl_clean, obj, mesh, **kw)
    refused = refuse_allocations(monkeypatch, lambda method, size, dtype: method == "depth_renderbuffer")
    with pytest.raises(
        GLLimitError,
        match=r"the bake's \d+x\d+ sample atlas: .* MiB \(GL_OUT_OF_MEMORY\); bake with a smaller --st",
    ):
        bake_object(gl_clean, obj, mesh, **kw)
    monkeypatch.undo()
    assert len(refused) == 1
    after = bake_object(gl_clean, obj, mesh, **kw)
    for k, slab in before.slabs.items():
        assert np.array_equal(slab.ambient, after.slabs[k].ambient)
        assert np.array_equal(slab.geometry, after.slabs[k].geometry)


def test_batches_and_atlases_give_the_same_fields(gl_clean, monkeypatch) -> None:
    obj = ObjectDesc(name="duckish", primitive=Primitive("capsule", {"radius": 0.3, "height": 0.5}))
    mesh = load_object_mesh(obj)
    kw = dict(uv=5, st=16, slabs=["+y", "-x"], supersample=2)
    one = bake_object(gl_clean, obj, mesh, **kw)
    real = gl_limits(gl_clean)
    monkeypatch.setattr(baker, "gl_limits", lambda ctx: dataclasses.replace(real, max_texture_size=64))
    calls: list[tuple[str, int, int]] = []
    split = bake_object(gl_clean, obj, mesh, progress=lambda *a: calls.append(a), **kw)
    tiny = bake_object(gl_clean, obj, mesh, memory_budget=1, **kw)
    print(f"atlas 64 texels: {len(calls)} batches for 2 slabs of 25 uv samples")
    assert [c for c in calls if c[1] == c[2]] == [("-x", 25, 25), ("+y", 25, 25)]
    assert len(calls) == 2 * 7  # 2x2 tiles of 32 texels per 64-texel atlas: 7 batches per slab
    for k in one.slabs:
        for other in (split, tiny):
            # the same samples; only float32 rounding of the atlas positions differs
            a0, a1 = (f.slabs[k].ambient.astype(int) for f in (one, other))
            g0, g1 = (f.slabs[k].geometry.astype(int) for f in (one, other))
            assert np.abs(a0 - a1).max() <= 1 and np.abs(g0 - g1).max() <= 8
            assert np.array_equal(a0[..., 3], a1[..., 3])


def test_bake_scene_shares_identical_objects(gl_clean, capsys) -> None:
    arm = Primitive("capsule", {"radius": 0.05, "height": 0.22})
    bake = BakeSettings(uv=3, st=8, slabs=("+x", "-y"))
    scene = Scene(
        objects=[
            ObjectDesc(name="arm_l", primitive=arm, bake=bake, translation=(0.3, 1, 0)),
            ObjectDesc(name="arm_r", primitive=arm, bake=bake, translation=(-0.3, 1, 0)),
            ObjectDesc(name="head", primitive=Primitive("sphere", {"radius": 0.1}), bake=bake),
        ]
    )
    out = bake_scene(scene, ctx=gl_clean, supersample=1)
    err = capsys.readouterr().err
    print(err)
    assert set(out) == {"arm_l", "arm_r", "head"}
    assert out["arm_r"].name == "arm_r"
    assert out["arm_r"].slabs[0].ambient is out["arm_l"].slabs[0].ambient
    assert sorted(out["head"].slabs) == [0, 3]
    assert "shared" in err and "total" in err and "arm_r" in err
    only = bake_scene(scene, objects=["head"], uv=2, st=4, ctx=gl_clean, progress=False)
    assert list(only) == ["head"] and only["head"].uv == 2 and only["head"].supersample == 2
    assert capsys.readouterr().err == ""
    with pytest.raises(SceneError, match="nose"):
        bake_scene(scene, objects=["nose"], ctx=gl_clean)
    assert SLAB_NAMES[3] == "-y"
