"""The shadow maps of the objects drawn as their meshes (render/lf_mesh_shadows.py): tiles
that fit the atlas, frustums that hold their casters, the choice of casters and lights."""

from __future__ import annotations

import numpy as np
import pytest

from lightslab.core.geometry import look_at, perspective
from lightslab.core.scene import Light, Scene
from lightslab.render import lf_mesh_shadows as M
from lightslab.render.lf_geometry import occluder_mask


def _overlap(a, b) -> bool:
    (ax, ay, s), (bx, by, t) = a, b
    return ax < bx + t and bx < ax + s and ay < by + t and by < ay + s


def test_squares_pack_without_overlap_or_refuse():
    sizes = [2048, 1024, 1024, 512, 512, 512, 512, 256, 256, 256, 256]
    corners = M.pack_squares(sizes)
    assert corners is not None
    squares = [(x, y, s) for (x, y), s in zip(corners, sizes, strict=True)]
    for i, a in enumerate(squares):
        assert a[0] + a[2] <= M.ATLAS[0] and a[1] + a[2] <= M.ATLAS[1]
        assert not any(_overlap(a, b) for b in squares[i + 1 :])
    assert M.pack_squares([2048, 2048]) is not None
    assert M.pack_squares([2048, 2048, 64]) is None  # more than the atlas' area


def _inside(vp: np.ndarray, points: np.ndarray) -> np.ndarray:
    clip = np.c_[points, np.ones(len(points))] @ vp.T
    ndc = clip[:, :3] / clip[:, 3:]
    return (clip[:, 3] > 0) & (np.abs(ndc) <= 1.0 + 1e-9).all(axis=1)


def test_a_fitted_frustum_holds_its_casters_and_a_cube_the_rest():
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.2], [-0.3, 0.4, 0.0]])
    radii = np.array([0.2, 0.1, 0.15])
    light = np.array([1.0, 3.0, 1.5])
    faces, near, far, tan_half = M.light_frustums(light, centres, radii)
    assert len(faces) == 1 and 0 < near < far and 0 < tan_half < np.tan(np.radians(M.FIT_HALF_ANGLE_DEG + 2))
    # every point of every bounding sphere projects into the one frustum
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    points = (centres[:, None, :] + radii[:, None, None] * dirs[None]).reshape(-1, 3)
    assert _inside(faces[0], points).all()
    # a light among the casters: the cube's six faces, each point in one of them at least
    faces, *_ = M.light_frustums(np.array([0.2, 0.0, 0.0]), centres, radii)
    assert len(faces) == 6
    far_points = points[np.linalg.norm(points - [0.2, 0.0, 0.0], axis=1) > 1e-3]
    assert np.logical_or.reduce([_inside(f, far_points) for f in faces]).all()


def test_casters_are_the_mesh_drawn_objects_small_from_every_light():
    lights = np.array([[0.0, 2.0, 0.0], [3.0, 1.0, 0.0]])
    centres = np.array([[0.0, 0.0, 0.0], [0.0, -0.5, 0.0], [1.0, 0.0, 0.0]])
    radii = np.array([0.3, 6.0, 0.3])  # a chair, a floor, a chair drawn from its field
    share = np.array([1.0, 1.0, 0.0])
    assert M.mesh_casters(lights, share, centres, radii).tolist() == [True, False, False]


def _scene(n_lights: int) -> Scene:
    lights = [
        Light(f"l{i}", position=(3.0 * np.cos(i), 2.0, 3.0 * np.sin(i)), intensity=1.0 + i)
        for i in range(n_lights)
    ]
    return Scene(objects=[], lights=lights)


SCREEN = np.array([400.0, 400.0])  # the casters' radii on screen, pixels


def test_tiles_are_as_fine_as_the_casters_on_screen():
    r, d = np.array([0.3]), np.array([3.0])
    half = np.arcsin(0.1)  # one caster filling the frustum
    px = 1000.0 / M.SCREEN_DENSITY  # its radius on screen: 1,000 texels wanted across its radius
    assert M.tile_size(np.array([px]), r, d, np.tan(half), M.FIT) == 1024
    assert M.tile_size(np.array([30 * px]), r, d, np.tan(half), M.FIT) == M.FIT
    assert M.tile_size(np.array([0.01]), r, d, np.tan(half), M.FIT) == M.MIN_TILE
    # a small caster among others gets its share of the tile's texels
    assert M.tile_size(np.array([px / 4]), r, d, np.tan(half), M.FIT) == M.MIN_TILE
    assert M.tile_size(np.array([px / 4]), r, d, np.tan(4 * half), M.FIT) == 1024


def test_lights_get_tiles_brightest_first_within_the_triangle_budget():
    centres = np.array([[0.0, 0.3, 0.0], [0.5, 0.3, 0.0]])
    radii = np.array([0.3, 0.3])
    cast = np.array([True, True])
    tris = np.array([1000, 3000])
    scene = _scene(5)
    full = M.plan(scene, cast, centres, radii, tris, SCREEN, budget=10**9)
    assert full.mapped.all() and full.triangles == 5 * 4000
    assert len(full.instances) == 5 * 2  # fitted frustums: each caster once per light
    tight = M.plan(scene, cast, centres, radii, tris, SCREEN, budget=2 * 4000)
    assert tight.mapped.tolist() == [False, False, False, True, True]  # the two brightest
    none = M.plan(scene, cast, centres, radii, tris, SCREEN, budget=100)
    assert not none.mapped.any() and none.bits() == (0, 0)
    assert M.plan(scene, cast, centres, radii, tris, SCREEN).bits() == (0b11111, 0)
    # tiles: inside the atlas, no two overlapping
    rects = [tuple(int(v) for v in t[4][[0, 1, 2]]) for t in full.tiles]
    for i, a in enumerate(rects):
        assert not any(_overlap(a, b) for b in rects[i + 1 :])


def test_a_light_draws_every_caster_once_at_least():
    """Each of a light's tiles holds the casters its frustum meets, and every caster meets one
    at least, fitted frustum or cube (inside a caster's sphere too): a light costs at least all
    the casters' triangles, so ``plan`` maps no light when they exceed the budget."""
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(1, 12))
        centres = rng.normal(size=(n, 3)) * rng.uniform(0.2, 3.0)
        radii = rng.uniform(0.01, 0.5, n)
        light = rng.normal(size=3) * 2.0 if trial % 4 else centres[0] + 0.5 * radii[0] * rng.normal(size=3)
        faces, *_ = M.light_frustums(light, centres, radii)
        met = np.zeros(n, dtype=bool)
        for vp in faces:
            met |= M.spheres_in(vp, centres, radii)
        assert met.all(), trial


def test_many_lights_share_the_atlas_in_smaller_tiles():
    centres = np.array([[0.0, 0.3, 0.0]])
    p = M.plan(_scene(16), np.array([True]), centres, np.array([0.3]), np.array([10]), np.array([1000.0]))
    assert p.mapped.all()
    sizes = {int(t[4][2]) for t in p.tiles}
    assert max(sizes) < M.FIT and sum(s * s for s in sizes) <= M.ATLAS[0] * M.ATLAS[1]


@pytest.mark.parametrize("n", [33, 64])
def test_bits_name_lights_past_32(n):
    p = M.MeshShadowPlan(mapped=np.zeros(n, dtype=bool))
    p.mapped[n - 1] = True
    assert p.bits() == (0, 1 << (n - 33))


def test_sixteen_cubes_share_the_atlas():
    """Lights among the casters get cubes (six tiles each); sixteen of them fit at smaller
    tiles rather than being refused."""
    centres = np.array([[3.0 * np.cos(i), 2.0, 3.0 * np.sin(i)] for i in range(16)])  # at the lights
    n = len(centres)
    p = M.plan(_scene(16), np.ones(n, bool), centres, np.full(n, 0.3), np.full(n, 10), np.full(n, 500.0))
    assert p.mapped.all() and (p.light_tiles[:, 1] == 6).all()
    assert len(p.tiles) == 96 + p.light_tiles[:, 3].sum()  # (and their finest casters' where room is left)
    rects = [tuple(int(v) for v in t[4][[0, 1, 2]]) for t in p.tiles]
    cubes = [int(t) + k for t in p.light_tiles[:, 0] for k in range(6)]
    assert max(rects[t][2] for t in cubes) <= 256 and min(r[2] for r in rects) >= M.SHARED_MIN_TILE
    for i, a in enumerate(rects):
        assert a[0] + a[2] <= M.ATLAS[0] and a[1] + a[2] <= M.ATLAS[1]
        assert not any(_overlap(a, b) for b in rects[i + 1 :])


def _view(position, target, aspect=16 / 9):
    return perspective(40.0, aspect, 0.05, 100.0) @ look_at(np.array(position, float), np.array(target, float),
                                                            np.array([0.0, 1.0, 0.0]))  # fmt: skip


@pytest.mark.parametrize("boxed", [False, True])
def test_a_shadow_seen_is_never_culled(boxed):
    """``shadows_seen`` is conservative: a sphere whose shadow (points on rays from the light
    through it, beyond it, and within the receivers' box where one is given) has a point in
    the camera's frustum is kept; and it culls, the more with the box."""
    rng = np.random.default_rng(11)
    culled = 0
    for trial in range(300):
        vp = _view(rng.normal(size=3) * 3.0, rng.normal(size=3))
        n = 6
        centres = rng.normal(size=(n, 3)) * 3.0
        radii = rng.uniform(0.05, 0.6, n)
        lights = rng.normal(size=(2, 3)) * 3.0
        box = None
        if boxed:  # around the spheres' centres, less or more
            lo, hi = centres.min(axis=0), centres.max(axis=0)
            grow = rng.uniform(-0.3, 1.0, size=3) * (hi - lo)
            box = np.stack([lo - grow, hi + grow])
        seen = M.shadows_seen(vp, lights, centres, radii, box)
        culled += int((~seen).sum())
        for li, light in enumerate(lights):
            for j in range(n):
                if seen[li, j]:
                    continue
                # points of the sphere, then along the ray from the light through each
                q = centres[j] + radii[j] * rng.uniform(0, 1, size=(200, 1)) ** (1 / 3) * _unit(rng, 200)
                u = (q - light) / np.linalg.norm(q - light, axis=1, keepdims=True)
                steps = np.geomspace(1e-3, 200.0, 40)
                pts = (q[:, None, :] + u[:, None, :] * steps[None, :, None]).reshape(-1, 3)
                pts = np.concatenate([q, pts])
                if box is not None:
                    pts = pts[((pts >= box[0]) & (pts <= box[1])).all(axis=1)]
                clip = np.c_[pts, np.ones(len(pts))] @ vp.T
                inside = (np.abs(clip[:, :3]) <= clip[:, 3:4]).all(axis=1) & (clip[:, 3] > 0)
                assert not inside.any(), (trial, li, j)
    assert culled > (300 if boxed else 100)


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_maps_hold_only_the_casters_whose_shadows_are_in_view():
    """With the camera's matrix a light's tiles hold the casters whose shadows may fall in view
    (the map fitted to them); a light all of whose casters' shadows fall out of view is
    mapped with no tile."""
    centres = np.array([[0.0, 0.3, 0.0], [0.0, 0.3, 8.0]])
    radii = np.array([0.3, 0.3])
    lights = [
        Light("front", position=(0.0, 2.0, 1.0)),
        Light("behind", position=(0.0, 0.3, 6.0), intensity=0.1),
    ]
    scene = Scene(objects=[], lights=lights)
    cast, tris = np.array([True, True]), np.array([1000, 3000])

    def casters_of(p, light):
        return sorted(p.instances[p.tiles[p.instances[:, 1], 5, 3] == light, 0].tolist())

    everything = M.plan(scene, cast, centres, radii, tris, SCREEN)
    assert everything.mapped.all() and all(casters_of(everything, li) == [0, 1] for li in (0, 1))
    # looking down -z at the first caster: the second lies behind the camera, its shadows
    # from both lights falling further behind; the first's fall in view
    toward = M.plan(
        scene, cast, centres, radii, tris, SCREEN, view_proj=_view((0.0, 1.0, 3.0), (0.0, 0.3, 0.0))
    )
    assert toward.mapped.all() and all(casters_of(toward, li) == [0] for li in (0, 1))
    assert toward.triangles == 2 * 1000 < everything.triangles
    # turned round (+z): the first one's shadows fall behind, the second is in view
    away = _view((0.0, 1.0, 3.0), (0.0, 1.0, 4.0))
    turned = M.plan(scene, cast, centres, radii, tris, SCREEN, view_proj=away)
    assert turned.mapped.all() and all(casters_of(turned, li) == [1] for li in (0, 1))
    # the first caster alone, seen from there: mapped, no tile, nothing drawn
    alone = M.plan(scene, cast[:1], centres[:1], radii[:1], tris[:1], SCREEN[:1], view_proj=away)
    assert alone.mapped.all() and len(alone.tiles) == 0 and len(alone.instances) == 0
    assert alone.block()[-64 * 16 :] == bytes(64 * 16)  # (every light: first tile 0, count 0)


@pytest.mark.parametrize("texel", [1.0, 0.05, 0.02, 1e-4])
def test_a_light_keeps_its_tiles_where_they_are_finer_than_the_fields(texel):
    """With the casters' field texels, a light whose shared tiles would hold fewer than
    ``FIELD_TEXELS`` map texels per field texel at its casters keeps the fields' shadows,
    the least bright first, and its share of the atlas goes to the others."""
    centres = np.array([[3.0 * np.cos(i), 2.0, 3.0 * np.sin(i)] for i in range(16)])  # at the lights: cubes
    n = len(centres)
    args = (_scene(16), np.ones(n, bool), centres, np.full(n, 0.3), np.full(n, 10), np.full(n, 500.0))
    p = M.plan(*args, texels=np.full(n, texel))
    lights = np.array([lt.position for lt in _scene(16).lights])
    for li in np.flatnonzero(p.mapped):
        first, count = (int(v) for v in p.light_tiles[li, :2])
        assert count == 6
        size = p.tiles[first, 4, 2]
        dist = np.linalg.norm(centres - lights[li], axis=1)
        assert size >= M.FIELD_TEXELS * np.median(2.0 * dist / texel)
    kept = int(p.mapped.sum())
    assert kept == 16 if texel == 1.0 else kept == 0 if texel == 1e-4 else 0 < kept < 16
    if 0 < kept < 16:  # the brightest kept (intensity 1 + i), each with larger tiles than 16 share
        assert p.mapped.tolist() == [False] * (16 - kept) + [True] * kept
        assert p.tiles[0, 4, 2] > M.plan(*args).tiles[0, 4, 2]


def test_the_receivers_box_bounds_the_shadows_seen():
    """Shadows end where the receivers' box does: a row of casters under a high light, seen
    from above one end of it, maps the casters near what the view shows, not the whole row
    (whose shadows' rays, unbounded, would all cross the frustum below them)."""
    xs = np.linspace(-20.0, 20.0, 81)
    centres = np.c_[xs, np.full_like(xs, 0.3), np.zeros_like(xs)]
    n = len(xs)
    scene = Scene(objects=[], lights=[Light("sun", position=(0.0, 30.0, 0.0))])
    args = (scene, np.ones(n, bool), centres, np.full(n, 0.2), np.full(n, 10), np.full(n, 50.0))
    view = _view((15.0, 6.0, 1.0), (15.0, 0.3, 0.0))
    box = np.array([[-20.5, 0.0, -0.5], [20.5, 0.6, 0.5]])
    unbounded = M.plan(*args, view_proj=view)
    bounded = M.plan(*args, view_proj=view, box=box)
    near = set(np.flatnonzero(np.abs(xs - 15.0) < 2.0).tolist())
    held = set(bounded.instances[:, 0].tolist())
    assert near <= held and len(held) < n // 4 < len(set(unbounded.instances[:, 0].tolist()))


def test_a_spots_tiles_hold_the_casters_in_its_cone():
    """With the occluders' mask (range and cone), a spot's tiles are fitted to the casters in
    its cone: a caster behind the spot, which would make it a cube, is left out."""
    centres = np.array([[0.0, 0.3, 0.0], [0.0, 0.3, 6.0]])
    radii = np.array([0.3, 0.3])
    spot = Light(
        "spot", type="spot", position=(0.0, 2.0, 3.0), direction=(0.0, -2.0, -3.0), outer_cone_deg=25.0
    )
    scene = Scene(objects=[], lights=[spot])
    args = (scene, np.array([True, True]), centres, radii, np.array([100, 100]), np.full(2, 400.0))
    everything = M.plan(*args)
    view = _view((0.0, 3.0, 9.0), (0.0, 0.3, 3.0))  # (both casters' shadows may fall in view)
    assert M.plan(*args, view_proj=view).light_tiles[0, 1] == 6
    coned = M.plan(*args, may_cast=occluder_mask(scene.lights, centres, radii), view_proj=view)
    assert int(everything.light_tiles[0, 1]) == 6 and int(coned.light_tiles[0, 1]) == 1
    assert coned.instances[:, 0].tolist() == [0] and coned.triangles == 100


def _near_and_crowd():
    """A light over a near caster large on screen and a ring of small far ones around it
    (a wide frustum): (scene, casts, centres, radii, triangles, screen radii)."""
    ring = [
        [4.0 * np.cos(a), 0.3, 4.0 * np.sin(a)] for a in np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    ]
    centres = np.array([[0.5, 0.3, 0.5], *ring])
    n = len(centres)
    radii = np.full(n, 0.3)
    screen = np.r_[1500.0, np.full(n - 1, 20.0)]
    scene = Scene(objects=[], lights=[Light("sun", position=(0.0, 3.0, 0.0))])
    return scene, np.ones(n, bool), centres, radii, np.full(n, 100), screen


def test_the_finest_casters_get_a_tile_of_their_own_where_the_atlas_has_room(monkeypatch):
    """A near caster needing far finer texels than the crowd around it gets a fitted frustum
    of its own (``near_split``), at least ``SPLIT_GAIN`` times as fine there, drawn into that
    tile alone; the others keep their tile's size on a frustum of theirs; nothing is drawn
    twice, and without the split the plan is the whole one."""
    args = _near_and_crowd()
    whole = M.plan(*args)
    monkeypatch.setattr(M, "SPLIT_MOST", 0)
    off = M.plan(*args)
    assert off.light_tiles[0].tolist()[2:] == [0, 0]
    first, count, fine, fines = (int(v) for v in whole.light_tiles[0])
    assert fines == 1 and count == int(off.light_tiles[0, 1])
    held = whole.instances[whole.instances[:, 1] == fine, 0].tolist()
    assert held == [0] and 0 not in whole.instances[whole.instances[:, 1] != fine, 0]
    light = np.array(args[0].lights[0].position)
    d0 = np.linalg.norm(args[2][0] - light)
    texel = lambda p, t: p.tiles[t, 5, 2] * d0  # noqa: E731 (a map texel's width at the caster)
    was = [t for t in range(len(off.tiles)) if 0 in off.instances[off.instances[:, 1] == t, 0]]
    assert texel(whole, fine) * M.SPLIT_GAIN <= min(texel(off, t) for t in was)
    assert [int(s) for s in whole.tiles[first : first + count, 4, 2]] == [int(s) for s in off.tiles[:, 4, 2]]
    assert whole.triangles <= off.triangles and len(np.unique(whole.instances, axis=0)) == len(
        whole.instances
    )
    rects = [tuple(int(v) for v in t[4][[0, 1, 2]]) for t in whole.tiles]
    for i, a in enumerate(rects):
        assert not any(_overlap(a, b) for b in rects[i + 1 :])


def test_a_full_atlas_keeps_one_tile_group_a_light(monkeypatch):
    """Where the lights' tiles fill the atlas (two fitted frustums of ``FIT`` texels), no light
    splits: the plan is the one without splits (the atlas' texels are not taken from the
    other casters)."""
    grid = [[x, 0.3, z] for x in (-1.5, -0.5, 0.5, 1.5) for z in (-1.5, 0.0, 1.5)]
    centres = np.array([[0.2, 0.3, 0.2], *grid])
    n = len(centres)
    screen = np.r_[3000.0, np.full(n - 1, 400.0)]
    scene = Scene(objects=[], lights=[Light(f"l{i}", position=(0.5 * i, 4.0, 0.0)) for i in range(2)])
    args = (scene, np.ones(n, bool), centres, np.full(n, 0.3), np.full(n, 100), screen)
    p = M.plan(*args)
    monkeypatch.setattr(M, "SPLIT_MOST", 0)
    off = M.plan(*args)
    assert [int(t[4][2]) for t in off.tiles] == [M.FIT, M.FIT] and p.mapped.all()
    assert np.array_equal(p.tiles, off.tiles) and np.array_equal(p.instances, off.instances)
    assert np.array_equal(p.light_tiles, off.light_tiles)


def test_random_splits_keep_every_caster_once_and_the_tiles_apart(monkeypatch):
    """Over random crowds, lights and screen sizes: each light's casters are each in one of
    its groups (a caster's instances of one light all in one group's tiles), every tile lies
    in the atlas apart from the others, no tile of the plan without splits is smaller with
    them, and a light that splits gives its finest casters a tile at least ``SPLIT_GAIN``
    times as fine as before."""
    rng = np.random.default_rng(11)
    split_seen = 0
    for trial in range(60):
        n = int(rng.integers(2, 30))
        centres = np.c_[rng.uniform(-4, 4, n), rng.uniform(0.1, 1.0, n), rng.uniform(-4, 4, n)]
        radii = rng.uniform(0.05, 0.5, n)
        screen = rng.uniform(5.0, 3000.0, n) ** rng.uniform(0.5, 1.0)
        lights = [Light(f"l{i}", position=(*rng.uniform(-3, 3, 1), 3.0 + i * 0.1, *rng.uniform(-3, 3, 1)))
                  for i in range(int(rng.integers(1, 6)))]  # fmt: skip
        args = (Scene(objects=[], lights=lights), np.ones(n, bool), centres, radii, np.full(n, 50), screen)
        p = M.plan(*args)
        with monkeypatch.context() as m:
            m.setattr(M, "SPLIT_MOST", 0)
            off = M.plan(*args)
        assert np.array_equal(p.mapped, off.mapped), trial
        rects = [tuple(int(v) for v in t[4][[0, 1, 2]]) for t in p.tiles]
        for i, a in enumerate(rects):
            assert a[0] + a[2] <= M.ATLAS[0] and a[1] + a[2] <= M.ATLAS[1], trial
            assert not any(_overlap(a, b) for b in rects[i + 1 :]), trial
        for li in np.flatnonzero(p.mapped):
            first, count, fine, fines = (int(v) for v in p.light_tiles[li])
            o_first, o_count = (int(v) for v in off.light_tiles[li, :2])
            assert count == o_count and p.tiles[first, 4, 2] >= off.tiles[o_first, 4, 2], trial
            assert p.tiles[first, 5, 2] <= off.tiles[o_first, 5, 2] * (1 + 1e-6), trial  # (no coarser)
            of_light = p.instances[
                np.isin(p.instances[:, 1], np.r_[first : first + count, fine : fine + fines])
            ]
            where = {}
            for j, t in of_light.tolist():
                in_fine = fines > 0 and fine <= t < fine + fines
                assert where.setdefault(j, in_fine) == in_fine, trial  # (one group a caster)
            if fines:
                split_seen += 1
                light = np.array(lights[li].position)
                for j in of_light[of_light[:, 1] == fine, 0]:
                    d = np.linalg.norm(centres[j] - light)
                    was = off.tiles[o_first, 5, 2] * d
                    assert p.tiles[fine, 5, 2] * d * M.SPLIT_GAIN <= was * (1 + 1e-6), trial
    assert split_seen >= 5
