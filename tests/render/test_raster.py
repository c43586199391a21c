"""The raster baseline against the exact renderer: shading, shadows, spots, textures, limits.

Every accuracy test prints its figures (``pytest -s``) and, where a threshold could be too
loose to mean anything, shows that a broken variant (no shadow map, a bias that disables it,
no texture, a point light instead of a spot) fails the same threshold.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scenes import refuse_allocations

from lightslab.core.errors import GLLimitError, LightslabError
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.gl.context import gl_limits
from lightslab.gl.gpu_mesh import GpuMeshCache
from lightslab.gl.shaders import ShaderCache, ShaderSource, default_source
from lightslab.image.metrics import flip, psnr
from lightslab.render.raster import RasterRenderer, ShadowBias
from lightslab.render.truth import TruthRenderer, range_window, spot_factor

W, H = 160, 120
TEST_SHADERS = Path(__file__).resolve().parents[1] / "shaders"


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def shaders(ctx):  # noqa: ANN001, ANN201
    """Programs shared by every renderer of this module (compiling dominates small renders)."""
    cache = ShaderCache(ctx)
    yield cache
    cache.release()


@pytest.fixture(scope="module")
def meshes(ctx):  # noqa: ANN001, ANN201
    cache = GpuMeshCache(ctx)
    yield cache
    cache.release()


@pytest.fixture(scope="module")
def raster(ctx, shaders, meshes):  # noqa: ANN001, ANN201
    r = RasterRenderer(ctx, shaders=shaders, meshes=meshes)
    yield r
    r.release()


@pytest.fixture(scope="module")
def truth() -> TruthRenderer:
    return TruthRenderer()


def _unit(v) -> tuple[float, float, float]:  # noqa: ANN001
    v = np.asarray(v, dtype=np.float64)
    return tuple(float(c) for c in v / np.linalg.norm(v))


def _floor(size: float = 8.0) -> ObjectDesc:
    return ObjectDesc("floor", primitive=Primitive("plane", {"size": size}))


def _ball_scene(**light_kw) -> Scene:
    light = {"name": "key", "position": (1.5, 3.0, 1.0), "intensity": 6.0, **light_kw}
    return Scene(
        camera=Camera(position=(0.0, 2.0, 4.0), target=(0.0, 0.5, 0.0)),
        objects=[
            _floor(),
            ObjectDesc(
                "ball",
                primitive=Primitive("sphere", {"radius": 0.5, "subdivisions": 3}),
                translation=(0.0, 0.8, 0.0),
                albedo=(0.8, 0.3, 0.2),
            ),
        ],
        lights=[Light(**light)],
    )


def _figures(name: str, ref: np.ndarray, img: np.ndarray) -> tuple[float, float]:
    p, f = psnr(ref, img), flip(ref, img)
    print(f"{name}: PSNR {p:.2f} dB, mean FLIP {f:.5f}")
    return p, f


def _within(figures: tuple[float, float], bounds: tuple[float, float]) -> bool:
    """(PSNR, FLIP) within (PSNR at least, FLIP at most)."""
    return figures[0] >= bounds[0] and figures[1] <= bounds[1]


# Bounds (PSNR at least [dB], mean FLIP at most) from the figures measured on llvmpipe (Mesa
# 22.3): PSNR 1.5 dB below, FLIP 1.3x.


# --------------------------------------------------------------------------- shading.glsl


def test_shading_glsl_matches_numpy(run_fragment) -> None:  # noqa: ANN001
    """spot_factor, range_window and light_geometry against the exact renderer's NumPy code."""
    w, h = 96, 24
    max_angle, max_dist = math.radians(40.0), 3.0
    inner, outer, rng_ = 12.0, 25.0, 2.5
    out = run_fragment(
        "shading_mirror.frag",
        {
            "u_max_angle": max_angle,
            "u_max_dist": max_dist,
            "u_cos_inner": math.cos(math.radians(inner)),
            "u_cos_outer": math.cos(math.radians(outer)),
            "u_range": rng_,
        },
        size=(w, h),
        source=ShaderSource(TEST_SHADERS, *default_source().roots),
    ).astype(np.float64)
    alpha = (np.arange(w) + 0.5) / w * max_angle
    dist = (np.arange(h) + 0.5) / h * max_dist
    omega = -np.stack([np.sin(alpha), -np.cos(alpha), np.zeros_like(alpha)], axis=1)
    light = Light(
        "s",
        type="spot",
        direction=(0.0, -1.0, 0.0),
        inner_cone_deg=inner,
        outer_cone_deg=outer,
        range=rng_,
    )
    s = spot_factor(light, omega)  # (w,)
    r = range_window(light, dist)  # (h,)
    ndotl = np.maximum(0.0, omega[:, 1])
    geo = s[None, :] * r[:, None] * ndotl[None, :] / dist[:, None] ** 2
    err_s = np.abs(out[..., 0] - s[None, :]).max()
    err_r = np.abs(out[..., 1] - r[:, None]).max()
    err_g = (np.abs(out[..., 2] - geo) / np.maximum(geo, 1.0)).max()
    print(f"shading.glsl vs NumPy: spot {err_s:.2e}, range {err_r:.2e}, geometry {err_g:.2e}")
    # The grid covers the inside, the blend and the outside of the cone.
    assert s.min() == 0.0 and s.max() == 1.0 and ((s > 0) & (s < 1)).sum() >= 20
    assert err_s < 2e-6 and err_r < 2e-7 and err_g < 2e-5  # measured 1.37e-6, 7.7e-8, 1.36e-5


# --------------------------------------------------------------------------- accuracy


def test_sphere_over_plane_matches_truth(ctx, raster, shaders, meshes, truth) -> None:  # noqa: ANN001
    scene = _ball_scene()
    buffers = truth.render_buffers(scene, W, H, outputs=("color", "shadow", "object"))
    ref = buffers["color"]
    img = raster.render(scene, W, H)
    assert ctx.error == "GL_NO_ERROR"
    assert img.shape == (H, W, 3) and img.dtype == np.float32
    assert np.isfinite(img).all()
    p, f = _figures("sphere over plane", ref, img)

    # The cast shadow on the floor: where the exact renderer says V = 0.
    shadow = (buffers["shadow"][0] == 0) & (buffers["object"] == 0)
    lit_level = ref[(buffers["shadow"][0] == 1) & (buffers["object"] == 0)].mean()
    assert shadow.sum() > 300, "the scene must have a sizeable cast shadow"

    def agreement(image: np.ndarray) -> float:
        return float((np.abs(image - ref)[shadow].max(axis=1) < 0.02).mean())

    a = agreement(img)
    print(f"shadow pixels {int(shadow.sum())}, agreement {a:.4f}, lit floor level {lit_level:.3f}")
    bounds, min_agree = (54.8, 0.0002), 0.997  # measured 56.38 dB, 0.00015, agreement 0.9986
    assert _within((p, f), bounds) and a >= min_agree

    # The thresholds catch a missing or disabled shadow map.
    broken = [
        ("no shadows", RasterRenderer(ctx, shadows=False, shaders=shaders, meshes=meshes)),
        (
            "bias 1e5 texels",
            RasterRenderer(ctx, shadow_bias=ShadowBias(constant=1e5), shaders=shaders, meshes=meshes),
        ),
    ]
    for name, renderer in broken:
        try:
            bad = renderer.render(scene, W, H)
        finally:
            renderer.release()
        pb, fb = _figures(name, ref, bad)
        ab = agreement(bad)
        print(f"{name}: shadow agreement {ab:.4f}")
        assert not _within((pb, fb), bounds) and ab < min_agree


def test_shadow_resolution_and_pcf(ctx, shaders, meshes, truth) -> None:  # noqa: ANN001
    """Finer maps get closer to the exact hard shadow; PCF stays close too."""
    scene = _ball_scene()
    ref = truth.render(scene, W, H)
    results = {}
    for size, pcf in ((256, 0), (2048, 0), (1024, 1)):
        r = RasterRenderer(ctx, shadow_size=size, pcf=pcf, shaders=shaders, meshes=meshes)
        try:
            img = r.render(scene, W, H)
            assert r.stats.shadow_map_bytes == 24 * size * size
        finally:
            r.release()
        results[(size, pcf)] = _figures(f"shadow_size {size}, pcf {pcf}", ref, img)
    assert results[(2048, 0)][1] <= results[(256, 0)][1]
    bounds = {
        (256, 0): (42.0, 0.0013),  # measured 43.57 dB, 0.00099
        (2048, 0): (53.3, 0.0002),  # measured 54.84 dB, 0.00015
        (1024, 1): (50.0, 0.00094),  # measured 51.54 dB, 0.00072
    }
    for key, figures in results.items():
        assert _within(figures, bounds[key]), (key, figures, bounds[key])
    assert not _within(results[(256, 0)], bounds[(2048, 0)])  # the finest map's bound sees 256
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.parametrize(
    ("outer", "aim", "bounds"),
    [
        (25.0, (0.4, 0.0, -0.3), (59.4, 0.00013)),  # measured 60.99 dB, 0.00010
        (60.0, (-1.5, 0.0, -1.0), (47.2, 0.00027)),  # measured 48.77 dB, 0.00021
    ],
    ids=["narrow-frustum", "wide-cube"],
)
def test_spot_cone_matches_truth(ctx, raster, truth, outer: float, aim, bounds) -> None:  # noqa: ANN001
    """A narrow spot uses one frustum, a wide one the cube: both match, a point light does not."""
    pos = (0.5, 3.0, 0.5)
    spot = {
        "type": "spot",
        "position": pos,
        "direction": _unit(np.asarray(aim) - np.asarray(pos)),
        "inner_cone_deg": outer - 10.0,
        "outer_cone_deg": outer,
        "intensity": 8.0,
    }
    scene = _ball_scene(**spot)
    ref = truth.render(scene, W, H)
    img = raster.render(scene, W, H)
    faces = raster.stats.per_light_faces[0]
    p, f = _figures(f"spot outer {outer}", ref, img)
    # One frustum for the narrow cone; the cube without the faces the wide cone cannot reach.
    assert faces == 1 if outer < 44 else 1 < faces < 6
    assert _within((p, f), bounds)
    # Without the spot factor the image is far off: the bounds see the cone.
    point = _ball_scene(position=pos, intensity=8.0)
    pp, fp = _figures("same light as a point", ref, raster.render(point, W, H))
    assert pp < bounds[0] and fp > bounds[1]
    assert ctx.error == "GL_NO_ERROR"


def test_range_window_matches_truth(ctx, raster, truth) -> None:  # noqa: ANN001
    scene = _ball_scene(position=(0.8, 1.6, 0.8), intensity=3.0, range=2.5)
    ref = truth.render(scene, W, H)
    p, f = _figures("range 2.5", ref, raster.render(scene, W, H))
    unlimited = _ball_scene(position=(0.8, 1.6, 0.8), intensity=3.0)
    pu, fu = _figures("same light, unlimited", ref, raster.render(unlimited, W, H))
    bounds = (61.5, 0.0002)  # measured 63.01 dB, 0.00015
    assert _within((p, f), bounds)
    assert pu < bounds[0] and fu > bounds[1]
    assert ctx.error == "GL_NO_ERROR"


def test_light_inside_closed_room(ctx, raster, truth) -> None:  # noqa: ANN001
    """A light inside a box's bounds (near plane falls back) with two-sided walls."""
    scene = Scene(
        camera=Camera(position=(0.0, 1.6, 2.8), target=(0.0, 0.5, 0.0)),
        ambient=Ambient(intensity=0.1),
        objects=[
            ObjectDesc("room", primitive=Primitive("box", {"extents": [6, 4, 6]}), translation=(0, 1.9, 0)),
            ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 0.4}), translation=(0.5, 0.5, 0)),
            ObjectDesc(
                "ring",
                primitive=Primitive("torus", {"major_radius": 0.4, "minor_radius": 0.12}),
                translation=(-0.8, 0.6, 0.3),
                rotation=_unit([1, 0, 0, 1]),
            ),
        ],
        lights=[Light("a", position=(0.0, 2.5, 0.5), intensity=2.0, color=(1.0, 0.9, 0.8))],
    )
    ref = truth.render(scene, W, H)
    img = raster.render(scene, W, H)
    p, f = _figures("light inside a room", ref, img)
    assert _within((p, f), (45.6, 0.0014))  # measured 47.15 dB, 0.00104
    assert ctx.error == "GL_NO_ERROR"


def test_every_cube_face(ctx, raster, truth) -> None:  # noqa: ANN001
    """An off-axis caster in each of the six cube faces, each seen on its own wall.

    A face mapped to the wrong tile, or with its right/up flipped, moves or mirrors the shadow
    on that wall only; one camera per wall sees each face's shadow.
    """
    axes = np.eye(3)
    objects = [ObjectDesc("room", primitive=Primitive("box", {"extents": [6, 6, 6]}))]
    views = []
    for k in range(6):
        axis = axes[k // 2] * (1 - 2 * (k % 2))
        side_a, side_b = axes[(k // 2 + 1) % 3], axes[(k // 2 + 2) % 3]
        center = 1.2 * axis + 0.35 * side_a + 0.15 * side_b
        objects.append(
            ObjectDesc(
                f"caster{k}",
                primitive=Primitive("sphere", {"radius": 0.3}),
                translation=tuple(float(c) for c in center),
            )
        )
        eye = -0.9 * side_a - 0.6 * side_b
        up = (0.0, 0.0, 1.0) if k // 2 == 1 else (0.0, 1.0, 0.0)
        camera = Camera(
            position=tuple(float(c) for c in eye),
            target=tuple(float(c) for c in eye + axis),
            up=up,
            fov_y_deg=80.0,
        )
        views.append(camera)
    scene = Scene(
        ambient=Ambient(intensity=0.05),
        objects=objects,
        lights=[Light("center", position=(0.0, 0.0, 0.0), intensity=4.0)],
    )
    for k, camera in enumerate(views):
        scene.camera = camera
        buffers = truth.render_buffers(scene, 64, 64, outputs=("color", "shadow", "object"))
        ref = buffers["color"]
        wall_shadow = (buffers["shadow"][0] == 0) & (buffers["object"] == 0)
        img = raster.render(scene, 64, 64)
        agree = float((np.abs(img - ref)[wall_shadow].max(axis=1) < 0.02).mean())
        p = psnr(ref, img)
        print(
            f"face {k}: shadow pixels on the wall {int(wall_shadow.sum())}, "
            f"agreement {agree:.4f}, PSNR {p:.2f} dB"
        )
        assert wall_shadow.sum() > 40, "the caster's shadow must be in view"
        assert agree >= 0.99 and p >= 42.3  # measured 1.0000 (294 pixels), 43.8 dB on every face
    assert ctx.error == "GL_NO_ERROR"


def test_sixteen_lights_finite_and_gl_clean(gl_clean, raster, truth, rng) -> None:  # noqa: ANN001
    """16 lights of every kind, one on the floor itself (d = 0 there): finite, close to truth."""
    lights = []
    for i in range(16):
        pos = rng.uniform([-2.5, 0.3, -2.5], [2.5, 3.0, 2.5])
        color = tuple(float(c) for c in rng.uniform(0.2, 1.0, 3))
        kind = ("point", "spot")[i % 2]
        kw = {"name": f"l{i}", "type": kind, "position": tuple(pos), "color": color, "intensity": 0.6}
        if kind == "spot":
            kw.update(
                direction=_unit(-pos + rng.normal(0, 0.3, 3)),
                inner_cone_deg=float(rng.uniform(5, 30)),
                outer_cone_deg=float(rng.uniform(31, 80)),
            )
        if i % 3 == 0:
            kw["range"] = float(rng.uniform(1.0, 5.0))
        lights.append(Light(**kw))
    lights[5].position = (1.0, 0.0, 1.0)  # on the floor
    scene = _ball_scene()
    scene.lights = lights
    ref = truth.render(scene, W, H)
    img = raster.render(scene, W, H)
    assert np.isfinite(img).all() and img.min() >= 0.0
    stats = raster.raster_stats()
    print(
        f"16 lights: {stats.lights_drawn} drawn, {stats.shadow_faces} shadow faces, "
        f"{stats.frame_seconds:.3f} s"
    )
    p, f = _figures("16 lights", ref, img)
    assert stats.lights_drawn >= 14
    assert _within((p, f), (56.5, 0.003))  # measured 58.03 dB, 0.00229


def test_duck_texture(ctx, raster, shaders, truth, assets_dir) -> None:  # noqa: ANN001
    """The Duck's base-colour texture shows; without it the same thresholds fail."""
    scene = Scene(
        camera=Camera(position=(0.0, 1.2, 2.5), target=(0.0, 0.5, 0.0)),
        objects=[
            _floor(),
            ObjectDesc(
                "duck",
                mesh=assets_dir / "Duck.glb",
                scale=0.6,
                translation=(-0.08, -0.06, 0.0),
                albedo=(1.0, 1.0, 1.0),
            ),
        ],
        lights=[Light("key", position=(1.0, 2.5, 1.5), intensity=5.0)],
    )
    ref = truth.render(scene, W, H)
    img = raster.render(scene, W, H)
    p, f = _figures("Duck", ref, img)
    bounds = (42.7, 0.0023)  # measured 44.21 dB, 0.00178
    assert _within((p, f), bounds)

    # The same renderer with the texture unbound: the shared white texture instead.
    cache = GpuMeshCache(ctx)
    untextured = RasterRenderer(ctx, shaders=shaders, meshes=cache)
    try:
        duck = cache.for_object(scene.objects[1])
        assert any(part.texture is not None for part in duck.parts)
        for part in duck.parts:
            if part.texture is not None:
                part.texture.release()
                part.texture = None
        pu, fu = _figures("Duck without texture", ref, untextured.render(scene, W, H))
    finally:
        untextured.release()
        cache.release()
    assert pu < bounds[0] and fu > bounds[1]
    assert ctx.error == "GL_NO_ERROR"


def test_row_zero_is_top(raster, truth) -> None:  # noqa: ANN001
    """A sphere above the view axis appears in the upper rows only."""
    scene = Scene(
        background=(0.0, 0.0, 0.0),
        camera=Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0)),
        ambient=Ambient(intensity=1.0),
        objects=[
            ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 0.4}), translation=(0.0, 0.8, 0.0))
        ],
    )
    img = raster.render(scene, W, H)
    ref = truth.render(scene, W, H)
    covered = img.max(axis=2) > 0
    rows = np.nonzero(covered.any(axis=1))[0]
    same = (covered == (ref.max(axis=2) > 0)).mean()
    print(f"covered rows {rows.min()}..{rows.max()} of {H}; coverage as exact on {same:.2%} of the pixels")
    assert rows.size > 10 and rows.max() < H // 2
    assert same >= 0.999  # measured 100.00 % on llvmpipe


def test_background_and_render_to(ctx, raster) -> None:  # noqa: ANN001
    """Empty pixels show the background; render_to into a caller's FBO gives the same image."""
    scene = _ball_scene()
    scene.background = (0.1, 0.2, 0.3)
    img = raster.render(scene, W, H)
    assert np.allclose(img[0, 0], scene.background, atol=1e-6)  # top corner: sky
    color = ctx.texture((W, H), 4, dtype="f4")
    depth = ctx.depth_renderbuffer((W, H))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    try:
        raster.render_to(scene, fbo, W, H, timed=True)
        data = np.frombuffer(fbo.read(components=3, dtype="f4"), np.float32)
        again = data.reshape(H, W, 3)[::-1]
        assert raster.stats.frame_seconds is not None and raster.stats.frame_seconds > 0
    finally:
        for obj in (fbo, depth, color):
            obj.release()
    assert np.array_equal(img, again)
    assert ctx.error == "GL_NO_ERROR"


def test_stats_and_mesh_sharing(ctx, shaders) -> None:  # noqa: ANN001
    """Two objects with the same mesh are uploaded once; triangle counts add up."""
    cache = GpuMeshCache(ctx)
    r = RasterRenderer(ctx, shadow_size=256, shaders=shaders, meshes=cache)
    try:
        scene = _ball_scene()
        second = ObjectDesc(
            "ball2",
            primitive=Primitive("sphere", {"radius": 0.5, "subdivisions": 3}),
            translation=(1.2, 0.8, 0.0),
            albedo=(0.8, 0.3, 0.2),
        )
        scene.objects.append(second)
        r.render(scene, W, H)
        stats = r.raster_stats()
        assert len(cache) == 2  # floor + one sphere
        ball = cache.for_object(second).triangle_count
        floor = cache.for_object(scene.objects[0]).triangle_count
        print(f"stats: {stats}")
        # ambient pass + one light pass over every object
        assert stats.triangles == 2 * (floor + 2 * ball)
        assert stats.shadow_triangles > 0 and stats.shadow_faces >= 1
        assert stats.shadow_map_bytes == 24 * 256 * 256
        assert stats.frame_seconds is not None
    finally:
        r.release()
        cache.release()


# --------------------------------------------------------------------------- limits


def test_shadow_size_over_limit(ctx) -> None:  # noqa: ANN001
    limit = gl_limits(ctx).max_texture_size
    with pytest.raises(GLLimitError, match="GL_MAX_TEXTURE_SIZE"):
        RasterRenderer(ctx, shadow_size=limit)
    with pytest.raises(LightslabError, match="shadow_size"):
        RasterRenderer(ctx, shadow_size=8)
    with pytest.raises(LightslabError, match="pcf"):
        RasterRenderer(ctx, pcf=-1)
    assert ctx.error == "GL_NO_ERROR"


def test_an_allocation_the_device_refuses_is_named(gl_clean, monkeypatch) -> None:  # noqa: ANN001
    """A driver out of memory for the shadow atlas, then for the image at a new size: each
    frame is refused with what it made, its MiB and how to ask for less, nothing half-made is
    kept, and the next frame is a fresh renderer's."""
    scene = _ball_scene()
    r = RasterRenderer(gl_clean, shadow_size=256)
    fresh = RasterRenderer(gl_clean, shadow_size=256)
    try:
        refused = refuse_allocations(monkeypatch, lambda method, size, dtype: size == (768, 512))
        with pytest.raises(
            GLLimitError, match=r"768x512 shadow atlas: .* 1\.5 MiB \(GL_OUT_OF_MEMORY\); .*--shadow-size"
        ):
            r.render(scene, W, H)
        monkeypatch.undo()
        assert refused == [("depth_texture", (768, 512))] and r._atlas is None
        assert np.array_equal(r.render(scene, W, H), fresh.render(scene, W, H))
        wide = (W + 8, H)
        refuse_allocations(monkeypatch, lambda method, size, dtype: size == wide and method == "texture")
        with pytest.raises(GLLimitError, match=rf"{wide[0]}x{H} image: .*MiB \(GL_OUT_OF_MEMORY\); .*--size"):
            r.render(scene, *wide)
        monkeypatch.undo()
        assert r._target is None
        assert np.array_equal(r.render(scene, *wide), fresh.render(scene, *wide))
    finally:
        r.release()
        fresh.release()


def test_release_frees_everything(ctx) -> None:  # noqa: ANN001
    r = RasterRenderer(ctx, shadow_size=256)
    r.render(_ball_scene(), 32, 24)
    r.release()
    assert r._atlas is None and r._target is None
    assert ctx.error == "GL_NO_ERROR"
