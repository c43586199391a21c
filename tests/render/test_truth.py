"""The exact renderer against closed forms of docs/SCENE.md §2 (planes, an analytic sphere, spots).

The plane figures are exact (the plane is two triangles, its normal is exact). The sphere is
an icosphere (subdivisions 5), so its silhouette and shadow differ from the analytic sphere by
the tessellation (depth of a facet below the sphere ≤ 3e-4 r, far below a pixel here): shadow
and coverage are compared away from a 2-pixel band around the analytic edges, and the sphere's
shading is compared with the closed form evaluated at the renderer's own hit point with the
analytic normal (p − c)/|p − c|, which for an icosphere whose vertex normals are its vertex
directions equals the interpolated normal exactly (p = Σ wᵢ vᵢ ⇒ p − c = r Σ wᵢ nᵢ).
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from lightslab.core.geometry import pixel_rays
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.core.scene_load import packaged_assets_dir
from lightslab.render.truth import TruthRenderer, sample_texture

ASSETS = packaged_assets_dir()

W, H = 160, 120
TOL = 2.5e-7
"""Largest |error| of a shaded colour against the closed form: float32 rounding; measured
1.9e-7 at the most (the sphere; the planes 0.4-1.0e-7) on this machine, bound 1.3x."""


@pytest.fixture(scope="module")
def renderer() -> TruthRenderer:
    return TruthRenderer()


def _plane(name: str = "floor", size: float = 6.0, albedo=(0.8, 0.6, 0.4), **kw) -> ObjectDesc:
    return ObjectDesc(name, primitive=Primitive("plane", {"size": size}), albedo=albedo, **kw)


def _rays(camera: Camera, w: int = W, h: int = H) -> tuple[np.ndarray, np.ndarray]:
    return pixel_rays(camera, w, h)


def _plane_hits(o: np.ndarray, d: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form hits of eye rays with the plane y = 0, |x|, |z| < half: (t, mask)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[..., 1] / d[..., 1]
    p = o + t[..., None] * d
    mask = (t > 0) & (np.abs(p[..., 0]) < half) & (np.abs(p[..., 2]) < half)
    return t, mask


def _spot_closed_form(light: Light, omega: np.ndarray) -> np.ndarray:
    if light.type != "spot":
        return np.ones(omega.shape[:-1])
    axis = np.asarray(light.direction, float) / np.linalg.norm(light.direction)
    cos_a = -(omega @ axis)
    co, ci = np.cos(np.radians(light.outer_cone_deg)), np.cos(np.radians(light.inner_cone_deg))
    return np.clip((cos_a - co) / (ci - co), 0, 1) ** 2


def _range_closed_form(light: Light, dist: np.ndarray) -> np.ndarray:
    if light.range == 0:
        return np.ones_like(dist)
    return np.clip(1 - (dist / light.range) ** 4, 0, 1) ** 2


def _lit(p, n, albedo, scene: Scene, vis=None) -> np.ndarray:
    """§2 at points p with normals n (closed form): ambient + Σ V S R a L max(0, n·ω)/d²."""
    a = np.asarray(albedo, float)
    c = a * np.asarray(scene.ambient.color) * scene.ambient.intensity
    c = np.broadcast_to(c, p.shape).copy()
    for li, light in enumerate(scene.lights):
        to = np.asarray(light.position) - p
        dist = np.linalg.norm(to, axis=-1)
        omega = to / dist[..., None]
        cos = np.maximum(0, np.sum(n * omega, axis=-1))
        v = 1.0 if vis is None else vis[li]
        g = v * _spot_closed_form(light, omega) * _range_closed_form(light, dist) * cos / dist**2
        c += a * np.asarray(light.color) * light.intensity * g[..., None]
    return c


def _clear(mask: np.ndarray, radius: int = 2) -> np.ndarray:
    """Pixels whose (2·radius + 1)² neighbourhood is constant in the boolean image."""
    pad = np.pad(mask, radius, mode="edge")
    same = np.ones_like(mask, dtype=bool)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            sh = pad[radius + dy : radius + dy + mask.shape[0], radius + dx : radius + dx + mask.shape[1]]
            same &= sh == mask
    return same


def _ray_sphere(o, d, c, r) -> np.ndarray:
    """Nearest positive t of unit rays with the analytic sphere; inf where missed."""
    oc = o - c
    b = np.sum(oc * d, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc > 0) & (t > 0), t, np.inf)


# -- 1. sphere over a plane, one point light ---------------------------------------------------


def test_sphere_over_plane_shading_and_shadow(renderer):
    c, r = np.array([0.0, 0.7, 0.0]), 0.5
    sphere = ObjectDesc(
        "ball",
        primitive=Primitive("sphere", {"radius": r, "subdivisions": 5}),
        albedo=(0.5, 0.7, 0.9),
        translation=tuple(c),
    )
    scene = Scene(
        background=(0.1, 0.2, 0.3),
        camera=Camera(position=(0.0, 2.2, 3.2), target=(0.0, 0.3, 0.0), fov_y_deg=50.0),
        ambient=Ambient((1.0, 1.0, 1.0), 0.1),
        objects=[_plane(), sphere],
        lights=[Light("key", position=(0.8, 2.5, 0.6), color=(1.0, 0.9, 0.8), intensity=5.0)],
    )
    b = renderer.render_buffers(scene, W, H)
    o, d = _rays(scene.camera)
    t_plane, on_plane = _plane_hits(o, d, 3.0)
    t_sph = _ray_sphere(o, d, c, r)
    plane_px = on_plane & (t_plane < t_sph)
    sphere_px = np.isfinite(t_sph)

    # Plane: closed-form shadow by the analytic sphere (segment p -> light meets the ball).
    p = o + t_plane[..., None] * d
    lpos = np.asarray(scene.lights[0].position)
    seg = lpos - p
    s = np.clip(np.sum((c - p) * seg, -1) / np.sum(seg * seg, -1), 0, 1)
    closest = p + s[..., None] * seg
    lit = np.linalg.norm(closest - c, axis=-1) > r
    clear = _clear(plane_px) & _clear(lit) & plane_px
    n_up = np.broadcast_to([0.0, 1.0, 0.0], p.shape)
    want = _lit(p, n_up, _plane().albedo, scene, vis=[lit.astype(float)])

    assert np.all(b["object"][clear] == 0)
    shadow_agree = np.mean(b["shadow"][0][clear] == lit[clear])
    err_plane = np.abs(b["color"][clear] - want[clear]).max()
    n_shadow = int(np.count_nonzero(~lit[clear]))
    print(
        f"\nplane: {clear.sum()} clear px ({n_shadow} in shadow), max |err| {err_plane:.2e}, "
        f"shadow agreement {shadow_agree:.4f}"
    )
    assert n_shadow > 200 and clear.sum() > 5000
    assert shadow_agree == 1.0
    assert err_plane < TOL

    # Shadow over all plane pixels, band included: the tessellation moves the edge < 1 px, and
    # no pixel centre falls between the two edges here (measured: none differs).
    on = plane_px & (b["object"] == 0)
    n_off = int(np.count_nonzero(b["shadow"][0][on] != lit[on]))
    print(f"plane shadow incl. edge band: {n_off} of {on.sum()} px differ from the analytic shadow")
    assert n_off == 0

    # Coverage: object ids away from the analytic silhouette.
    sil_clear = _clear(sphere_px)
    assert np.all(b["object"][sil_clear & sphere_px] == 1)
    assert np.all(b["object"][sil_clear & ~sphere_px & plane_px] == 0)

    # Sphere: hit points lie on the facets (within the tessellation depth) ...
    inner = sphere_px & sil_clear & (b["object"] == 1)
    pos = b["position"][inner].astype(float)
    rad = np.linalg.norm(pos - c, axis=-1)
    depth_err = np.abs(b["depth"][inner] - t_sph[inner]).max()
    print(
        f"sphere: radius range [{rad.min() / r:.6f}, {rad.max() / r:.6f}] r, "
        f"depth vs analytic max {depth_err:.2e}"
    )
    assert rad.min() > r * (1 - 3e-4) and rad.max() < r * (1 + 1e-6)
    assert depth_err < 7e-4 * r  # measured 5.2e-4 r; bound 1.35x
    # ... and are shaded by §2 with the analytic normal at that point (V = 1 facing the light:
    # a convex ball above the plane; V irrelevant facing away).
    n_an = (pos - c) / rad[:, None]
    omega = (lpos - pos) / np.linalg.norm(lpos - pos, axis=-1, keepdims=True)
    ndl = np.sum(n_an * omega, -1)
    keep = np.abs(ndl) > 0.05  # away from the terminator (facet vs smooth normal)
    want_s = _lit(pos[keep], n_an[keep], sphere.albedo, scene)
    err_sphere = np.abs(b["color"][inner][keep] - want_s).max()
    n_err = np.abs(b["normal"][inner].astype(float) - n_an).max()
    print(f"sphere: {keep.sum()} px, max |err| {err_sphere:.2e}, normal max |err| {n_err:.2e}")
    assert keep.sum() > 500
    assert err_sphere < TOL
    assert np.all(b["shadow"][0][inner][ndl > 0.05] == 1)

    # Background where nothing is hit.
    miss = ~on_plane & ~sphere_px
    assert miss.sum() > 100
    assert np.all(b["color"][miss & _clear(miss)] == np.float32(scene.background))
    assert np.all(b["object"][miss & _clear(miss)] == -1)
    assert np.all(np.isinf(b["depth"][miss & _clear(miss)]))


# -- 2. spot cone, 3. range window ------------------------------------------------------------


def _top_down(height: float = 5.0) -> Camera:
    return Camera(position=(0.0, height, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0), fov_y_deg=60.0)


def _check_plane_exact(renderer, scene: Scene, name: str) -> dict:
    b = renderer.render_buffers(scene, W, H)
    o, d = _rays(scene.camera)
    t, on = _plane_hits(o, d, scene.objects[0].primitive.params["size"] / 2)
    assert on.all()
    p = o + t[..., None] * d
    n = np.broadcast_to([0.0, np.sign(o[0, 0, 1]), 0.0], p.shape)
    want = _lit(p, n, scene.objects[0].albedo, scene)
    err = np.abs(b["color"] - want).max()
    derr = np.abs(b["depth"] - t).max()
    ulp = float(np.spacing(np.float32(t.max())))
    print(
        f"\n{name}: max |err| {err:.2e}, depth max |err| {derr:.2e} = {derr / ulp:.2f} float32 ulp of the farthest"
    )
    assert err < TOL
    assert derr <= 0.75 * ulp  # measured 0.5 ulp (the float32 rounding of the depth)
    assert np.all(b["shadow"] == 1)
    return b


def test_spot_cone_on_plane(renderer):
    spot = Light(
        "spot",
        type="spot",
        position=(0.5, 3.0, 0.2),
        direction=tuple(np.array([0.2, -1.0, 0.1]) / np.linalg.norm([0.2, -1.0, 0.1])),
        color=(1.0, 0.8, 0.6),
        intensity=9.0,
        inner_cone_deg=15.0,
        outer_cone_deg=30.0,
    )
    scene = Scene(
        camera=_top_down(),
        ambient=Ambient((0.2, 0.3, 0.4), 0.5),
        objects=[_plane(size=20.0)],
        lights=[spot],
    )
    b = _check_plane_exact(renderer, scene, "spot")
    o, d = _rays(scene.camera)
    t, _ = _plane_hits(o, d, 10.0)
    p = o + t[..., None] * d
    omega = np.asarray(spot.position) - p
    omega /= np.linalg.norm(omega, axis=-1, keepdims=True)
    s = _spot_closed_form(spot, omega)
    n_full, n_fall, n_out = int((s == 1).sum()), int(((s > 0) & (s < 1)).sum()), int((s == 0).sum())
    print(f"spot: {n_full} px inside inner cone, {n_fall} in the falloff, {n_out} outside")
    assert n_full > 200 and n_fall > 1000 and n_out > 1000
    assert np.all(b["diffuse"][0][s == 0] == 0)


def test_range_window(renderer):
    light = Light("near", position=(0.3, 1.0, -0.2), intensity=2.0, range=2.5)
    scene = Scene(
        camera=_top_down(),
        ambient=Ambient((1.0, 1.0, 1.0), 0.05),
        objects=[_plane(size=20.0)],
        lights=[light],
    )
    b = _check_plane_exact(renderer, scene, "range")
    o, d = _rays(scene.camera)
    t, _ = _plane_hits(o, d, 10.0)
    dist = np.linalg.norm(o + t[..., None] * d - np.asarray(light.position), axis=-1)
    window = _range_closed_form(light, dist)
    print(
        f"range: {(window == 0).sum()} px beyond range, {((window > 0) & (window < 0.5)).sum()} "
        f"px with 0 < R < 0.5"
    )
    assert (window == 0).sum() > 1000 and ((window > 0) & (window < 0.5)).sum() > 500
    assert np.all(b["diffuse"][0][window == 0] == 0)


def test_ambient_only_and_background(renderer):
    scene = Scene(
        background=(0.25, 0.5, 0.75),
        camera=_top_down(12.0),
        ambient=Ambient((0.9, 0.5, 0.2), 0.3),
        objects=[_plane(size=4.0)],
        lights=[],
    )
    b = renderer.render_buffers(scene, W, H)
    hit = b["object"] == 0
    want = np.float32(np.asarray(_plane().albedo) * np.asarray(scene.ambient.color) * 0.3)
    err = np.abs(b["color"][hit] - want).max()
    print(f"\nambient only: {hit.sum()} px, max |err| {err:.2e}")
    assert 1000 < hit.sum() < W * H - 1000
    assert err <= 3e-8  # two float32 ulp of the colour (0.2); measured 0
    assert np.all(b["color"][~hit] == np.float32(scene.background))
    assert b["shadow"].shape == (0, H, W) and b["diffuse"].shape == (0, H, W)
    # Nothing in the scene at all: all background.
    empty = renderer.render(Scene(background=(0.3, 0.2, 0.1), objects=[]), 32, 24)
    assert empty.shape == (24, 32, 3) and np.all(empty == np.float32((0.3, 0.2, 0.1)))


def test_two_sided_plane_seen_from_below(renderer):
    below = Light("below", position=(0.4, -1.5, 0.3), intensity=3.0)
    above = Light("above", position=(0.0, 2.0, 0.0), intensity=3.0)
    cam = Camera(position=(0.0, -5.0, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    scene = Scene(camera=cam, objects=[_plane(size=20.0)], lights=[below])
    b = _check_plane_exact(renderer, scene, "two-sided, light below")
    assert np.abs(b["normal"] - np.float32([0, -1, 0])).max() < 1e-6
    # Light on the far side of the plane: ambient only (n·ω < 0 after the turn to the eye).
    scene2 = Scene(camera=cam, objects=[_plane(size=20.0)], lights=[above])
    c2 = renderer.render(scene2, W, H)
    want = np.float32(np.asarray(_plane().albedo) * 0.15)
    assert np.abs(c2 - want).max() <= 1e-8  # measured 7.5e-9 (one float32 ulp of 0.12)


def test_scale_and_placement_no_acne(renderer):
    """A closed convex ball at scales 0.01 and 100, far from the origin: V = 1 facing the light,
    V = 0 facing away (the shadow ray enters the ball), and no self-shadowing speckle."""
    for scale, where in ((0.01, (3.0, -2.0, 1.0)), (100.0, (500.0, 200.0, -300.0))):
        c = np.asarray(where)
        ball = ObjectDesc(
            "ball",
            primitive=Primitive("sphere", {"radius": 1.0, "subdivisions": 4}),
            translation=where,
            scale=scale,
            rotation=(0.0, 0.38268343, 0.0, 0.92387953),
        )
        cam = Camera(
            position=tuple(c + scale * np.array([0.5, 1.0, 3.0])),
            target=where,
            near=0.01 * scale,
            far=100 * scale,
        )
        light = Light("k", position=tuple(c + scale * np.array([2.0, 2.5, 0.5])), intensity=10.0 * scale**2)
        b = renderer.render_buffers(Scene(camera=cam, objects=[ball], lights=[light]), W, H)
        hit = b["object"] == 0
        pos = b["position"][hit].astype(float)
        omega = np.asarray(light.position) - pos
        omega /= np.linalg.norm(omega, axis=-1, keepdims=True)
        ndl = np.sum(b["normal"][hit] * omega, -1)
        v = b["shadow"][0][hit]
        lit_ok = np.all(v[ndl > 0.1] == 1)
        dark_ok = np.all(v[ndl < -0.1] == 0)
        print(
            f"\nscale {scale}: {hit.sum()} px, lit {np.sum(ndl > 0.1)}, facing away "
            f"{np.sum(ndl < -0.1)}, V correct: {lit_ok} / {dark_ok}"
        )
        assert hit.sum() > 2000 and np.sum(ndl > 0.1) > 500 and np.sum(ndl < -0.1) > 200
        assert lit_ok and dark_ok
        assert np.all(np.isfinite(b["color"]))


# -- textures ---------------------------------------------------------------------------------


def test_sample_texture_bilinear_repeat():
    tex = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 1, 0], [0, 0, 1]]], dtype=np.float32)
    uv = np.array(
        [
            [0.25, 0.25],
            [0.75, 0.25],
            [0.25, 0.75],
            [0.75, 0.75],
            [0.0, 0.0],
            [1.25, -0.75],
            [0.5, 0.25],
        ]
    )
    got = sample_texture(tex, uv)
    want = np.array(
        [
            tex[0, 0],
            tex[0, 1],
            tex[1, 0],
            tex[1, 1],
            tex.mean(axis=(0, 1)),
            tex[0, 0],
            (tex[0, 0] + tex[0, 1]) / 2,
        ]
    )
    assert np.abs(got - want).max() < 1e-12


def test_textured_quad_orientation(renderer, tmp_path):
    """An OBJ quad with uv (0,0) bottom-left and a four-colour PNG: the image's quadrants show
    the texture's quadrants the right way up (row 0 of the file = top = v 1)."""
    colours = {"tl": (255, 0, 0), "tr": (0, 255, 0), "bl": (0, 0, 255), "br": (255, 255, 0)}
    img = np.zeros((8, 8, 3), np.uint8)
    img[:4, :4], img[:4, 4:] = colours["tl"], colours["tr"]
    img[4:, :4], img[4:, 4:] = colours["bl"], colours["br"]
    Image.fromarray(img).save(tmp_path / "quad.png")
    (tmp_path / "quad.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd quad.png\n")
    (tmp_path / "quad.obj").write_text(
        "mtllib quad.mtl\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
        "usemtl m\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
    )
    quad = ObjectDesc("quad", mesh=tmp_path / "quad.obj", albedo=(1.0, 1.0, 1.0))
    scene = Scene(camera=Camera(position=(0, 0, 3), target=(0, 0, 0)), objects=[quad], lights=[])
    b = renderer.render_buffers(scene, W, H)

    def lin(c):  # sRGB 8-bit -> linear, written out here rather than taken from bake.mesh
        c = np.float32(c) / 255
        return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)

    worst = 0.0
    for key, (x, y) in {
        "tl": (-0.5, 0.5),
        "tr": (0.5, 0.5),
        "bl": (-0.5, -0.5),
        "br": (0.5, -0.5),
    }.items():
        dist = np.linalg.norm(np.nan_to_num(b["position"], nan=9) - [x, y, 0], axis=-1)
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        worst = max(worst, float(np.abs(b["albedo"][i, j] - lin(colours[key])).max()))
    print(f"\ntextured quad: max |albedo err| at quadrant centres {worst:.2e}")
    assert worst <= 1e-7  # the texel's own value: measured 0


def _framed(obj: ObjectDesc, lights_rel=((1.5, 2.0, 1.2), (-1.5, 1.0, 1.5)), power=1.0) -> Scene:
    """A camera and lights placed relative to the object's world bounds (any scale)."""
    mesh = load_object_mesh(obj)
    m = obj.model_matrix()
    lo, hi = (mesh.bounds @ m[:3, :3].T) + m[:3, 3]
    centre, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    cam = Camera(
        position=tuple(centre + size * np.array([0.3, 0.35, 1.3])),
        target=tuple(centre),
        near=0.01 * size,
        far=10 * size,
    )
    lights = [
        Light(f"l{i}", position=tuple(centre + size * np.asarray(r)), intensity=power * size**2 * 2.0)
        for i, r in enumerate(lights_rel)
    ]
    return Scene(camera=cam, objects=[obj], lights=lights)


def _check_lit(renderer, obj: ObjectDesc, name: str) -> dict:
    b = renderer.render_buffers(_framed(obj), W, H)
    hit = b["object"] == 0
    lum = b["color"][hit].mean(axis=-1)
    lit = np.mean(b["diffuse"][:, hit].max(axis=0) > 0)
    print(f"\n{name}: {hit.sum()} px hit, mean linear {lum.mean():.3f}, lit fraction {lit:.2f}")
    assert np.all(np.isfinite(b["position"][hit])) and np.all(np.isfinite(b["normal"][hit]))
    assert np.all(np.isfinite(b["color"])) and np.all(np.isfinite(b["depth"][hit]))
    assert not np.any(np.isnan(b["shadow"][:, hit]))
    assert hit.sum() > 1500 and lum.mean() > 0.05 and lit > 0.5
    return b


def test_duck_texture(renderer):
    b = _check_lit(renderer, ObjectDesc("duck", mesh=ASSETS / "Duck.glb"), "duck")
    alb = b["albedo"][b["object"] == 0]
    spread = float(alb.std(axis=0).max())
    distinct = len(np.unique(np.round(alb, 4), axis=0))
    print(f"duck albedo: std {spread:.3f}, {distinct} distinct values")
    assert spread > 0.02 and distinct > 100


def test_truck_parts(renderer):
    b = _check_lit(renderer, ObjectDesc("truck", mesh=ASSETS / "CesiumMilkTruck.glb"), "truck")
    parts = np.unique(b["part"][b["object"] == 0])
    print(f"truck: parts seen {parts.tolist()}")
    assert len(parts) >= 3


@pytest.mark.parametrize(("mesh", "scale"), [("bunny.ply", 400.0), ("teapot.stl", 0.001)])
def test_tiny_and_large_scales(renderer, mesh, scale):
    """A mesh scaled by 400 or by 0.001 with the camera and lights placed relative to its size
    (``_framed``: intensity by the size squared) is the unscaled image: every pixel within 1e-6
    (measured: identical images on this machine), the same object coverage."""
    one = _check_lit(renderer, ObjectDesc(mesh, mesh=ASSETS / mesh), f"{mesh} × 1")
    big = _check_lit(renderer, ObjectDesc(mesh, mesh=ASSETS / mesh, scale=scale), f"{mesh} × {scale}")
    diff = float(np.abs(big["color"] - one["color"]).max())
    print(f"{mesh} × {scale} against × 1: largest difference {diff:.3g}")
    assert np.array_equal(big["object"], one["object"])
    assert diff <= 1e-6


def test_640x480_samples_pixel_centres(renderer):
    """docs/SCENE.md §2's one sample through each pixel centre, at a large size: the 640x480 image of
    a 16 k-triangle scene with two lights, sampled at every fifth pixel from (2, 2), is the
    128x96 image (pixel centre (5 j + 2.5) / 640 = (j + 0.5) / 128): identical values."""
    bunny = ObjectDesc("bunny", mesh=ASSETS / "bunny.ply", scale=10.0, translation=(0.0, -0.33, 0.0))
    scene = Scene(
        camera=Camera(position=(0.0, 1.5, 3.0), target=(0.0, 0.8, 0.0)),
        objects=[bunny, _plane(size=6.0)],
        lights=[
            Light("a", position=(2.0, 3.0, 2.0), intensity=20.0),
            Light(
                "b",
                type="spot",
                position=(-2.0, 3.0, 1.0),
                direction=(0.5, -0.8, -0.33),
                intensity=20.0,
            ),
        ],
    )
    tris = load_object_mesh(bunny).triangle_count + 2
    img = renderer.render(scene, 640, 480)
    small = renderer.render(scene, 128, 96)
    diff = float(np.abs(img[2::5, 2::5] - small).max())
    print(
        f"\n640x480, {tris} triangles, 2 lights: every fifth pixel against 128x96: largest difference {diff:.3g}"
    )
    assert img.shape == (480, 640, 3) and np.all(np.isfinite(img))
    assert diff == 0.0
