"""The lights' shadow maps of the fields (render/lf_field_shadows.py): which faces a sphere
meets, which objects cast nothing, the atlas' faces for any number of lights, the automatic
choice, and the shadows themselves against the exact renderer and against the volumes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightslab.bake.baker import bake_scene
from lightslab.bench.crowd_scene import crowd_scene
from lightslab.core.scene import Ambient, BakeSettings, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.image.metrics import compare
from lightslab.render import lf_field_shadows as F
from lightslab.render import lf_geometry
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

W, H = 256, 192
FIELDS_ALONE = LightFieldOptions(mesh_closeups=False)


def test_face_masks_hold_every_point_of_each_sphere():
    """Every point of a sphere lies in a face (the major axis of its direction from the light)
    that ``face_masks`` gives the sphere; spheres far off a face's pyramid are not given it."""
    rng = np.random.default_rng(3)
    lights, centres = rng.normal(size=(2, 3)), rng.normal(size=(40, 3)) * 3.0
    rel = centres[None] - lights[:, None]
    radii = rng.uniform(0.05, 1.0, size=40)
    masks = F.face_masks(lights, centres, radii).transpose(0, 2, 1)
    dirs = rng.normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for li in range(2):
        for j in range(40):
            pts = rel[li, j] + radii[j] * dirs
            axis = np.abs(pts).argmax(axis=1)
            face = 2 * axis + (np.take_along_axis(pts, axis[:, None], axis=1)[:, 0] < 0)
            assert masks[li, j, np.unique(face)].all()
    # a small sphere straight along +x meets +x alone
    one = F.face_masks(np.array([[1.0, 2.0, 3.0]]), np.array([[6.0, 2.0, 3.0]]), np.array([0.1]))
    assert one[0, :, 0].tolist() == [True, False, False, False, False, False]


def test_pair_geometry_kept_through_moves_is_found_again():
    """``PairGeometry`` updated through moves of a few objects, of most, and a change of the
    lights (and of the number of objects) holds, value for value, what finding every pair
    again gives: the distances (those of ``np.linalg.norm``), the faces met (``face_masks``)
    and the median distances from a set of lights; and a plan made from it is the plan made
    without it."""
    rng = np.random.default_rng(7)
    lights = rng.uniform(-3.0, 3.0, (9, 3))
    centres, radii = rng.uniform(-2.0, 2.0, (40, 3)), rng.uniform(0.05, 0.4, 40)
    which = np.arange(9) % 3 != 0
    kept = F.PairGeometry().update(lights, centres, radii)
    kept.light_distances(which)
    for moved in ([4], [0, 17, 39], list(range(0, 40, 2)), None):
        if moved is None:
            lights = lights + 0.25
        else:
            centres[moved] += rng.normal(0.0, 0.2, (len(moved), 3))
            radii[moved[:1]] *= 1.5
        kept.update(lights, centres, radii)
        whole = F.PairGeometry().update(lights, centres, radii)
        assert np.array_equal(kept.dist, np.linalg.norm(centres[None] - lights[:, None], axis=2))
        assert np.array_equal(kept.faces, F.face_masks(lights, centres, radii))
        assert np.array_equal(kept.dist, whole.dist) and np.array_equal(kept.faces, whole.faces)
        assert np.array_equal(kept.light_distances(which), F.light_distances(lights[which], centres))
    for count in (25, 40):  # fewer objects and back: its work planes take the new shape
        kept.update(lights, centres[:count], radii[:count])
        assert np.array_equal(kept.dist, np.linalg.norm(centres[None, :count] - lights[:, None], axis=2))
        assert np.array_equal(kept.faces, F.face_masks(lights, centres[:count], radii[:count]))
    include = rng.random((9, 40)) < 0.7
    for mapped in (np.ones(9, dtype=bool), which):
        a = F.plan(lights, mapped, include, centres, radii, 16384, kept)
        b = F.plan(lights, mapped, include, centres, radii, 16384)
        assert np.array_equal(a.rows, b.rows) and np.array_equal(a.instances, b.instances)
        assert len(a.instances) >= include[mapped].sum()  # every included sphere meets a face


def test_plans_updated_through_changes_are_planned_whole():
    """A plan updated from the frame before's (``plan``'s ``last``) through objects moving,
    turning, taking another field, and coming into or out of a light's include, a few at a
    time or many, is value for value the plan made whole: its rows, instances, tile sums and
    keys."""
    rng = np.random.default_rng(5)
    updated = 0

    def matrices(c):
        m = np.tile(np.eye(4), (len(c), 1, 1))
        m[:, :3, 3] = c
        return m

    for trial in range(30):
        n_l, n = int(rng.integers(1, 12)), int(rng.integers(8, 60))
        lights = rng.uniform(-3.0, 3.0, (n_l, 3))
        centres, radii = rng.uniform(-2.0, 2.0, (n, 3)), rng.uniform(0.05, 0.4, n)
        model = matrices(centres)
        fields = rng.integers(0, 3, n)
        mapped = rng.random(n_l) < 0.8
        include = rng.random((n_l, n)) < 0.7
        geometry = F.PairGeometry().update(lights, centres, radii)
        last = F.plan(lights, mapped, include, centres, radii, 16384, geometry, model, fields=fields)
        for step in range(12):
            kind = int(rng.integers(0, 6))
            if kind == 0:  # a few move
                m = rng.choice(n, size=max(1, n // 8), replace=False)
                centres[m] += rng.normal(0.0, 0.3, (len(m), 3))
                model = matrices(centres)
            elif kind == 1:  # one turns in place
                model = model.copy()
                model[rng.integers(n), 0, 1] += 0.1
            elif kind == 2:  # one leaves or joins some lights' maps
                include = include.copy()
                include[:, rng.integers(n)] = rng.random(n_l) < 0.5
            elif kind == 3:  # the farthest object of a light comes near it
                j = int(np.where(include[0], geometry.dist[0] + radii, -np.inf).argmax())
                centres[j] = lights[0] + 0.3
                model = matrices(centres)
            elif kind == 4:  # one takes another field where it stands
                fields = fields.copy()
                fields[rng.integers(n)] += 1
            else:  # half of them move
                centres[rng.choice(n, size=n // 2, replace=False)] += 0.01
                model = matrices(centres)
            geometry.update(lights, centres, radii)
            a = F.plan(lights, mapped, include, centres, radii, 16384, geometry, model, last, fields)
            b = F.plan(lights, mapped, include, centres, radii, 16384, None, model, fields=fields)
            again = F._update(last, lights, mapped, include, centres, radii, 16384, geometry, model, fields)
            updated += again is not None
            for name in ("mapped", "rows", "light_rows", "order", "instances", "sums"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (trial, step, name)
            assert (a.face, a.cols, a.height, a.objects) == (b.face, b.cols, b.height, b.objects)
            assert np.array_equal(F.tile_keys(a), F.tile_keys(b, model, fields))
            assert np.array_equal(
                a.instance_rows(a.order[a.runs([1, 2])]), a.instances[np.isin(a.tiles, [1, 2])]
            )
            last = a
    assert updated > 150  # (most steps were updates, not whole plans)


def test_occluders_culled_per_light_in_a_mixed_set():
    """``occluder_mask`` of point lights of unlimited range, of limited range and of spots,
    mixed: each light's row is what it gets alone (its range and cone cull; the others keep
    every object)."""
    rng = np.random.default_rng(3)
    centres, radii = rng.uniform(-4.0, 4.0, (30, 3)), rng.uniform(0.1, 0.5, 30)
    lights = [
        Light(name="a", position=(0.0, 3.0, 0.0)),
        Light(name="b", position=(1.0, 2.0, 0.0), range=2.5),
        Light(
            name="c", type="spot", position=(0.0, 4.0, 1.0), direction=(0.0, -1.0, 0.0), outer_cone_deg=25.0
        ),
        Light(name="d", position=(-2.0, 1.0, 0.0)),
    ]
    mixed = lf_geometry.occluder_mask(lights, centres, radii)
    for i, light in enumerate(lights):
        assert np.array_equal(mixed[i], lf_geometry.occluder_mask([light], centres, radii)[0]), light.name
    assert mixed[[0, 3]].all() and not mixed[1].all() and not mixed[2].all()


def test_a_floor_casts_nothing_onto_what_stands_on_it():
    """The floor under lights and objects above it is left out of the maps; a roof over an
    object is not, nor is the floor for a light beneath it."""
    centres = np.array([[0.0, -0.05, 0.0], [0.0, 0.5, 0.0], [1.0, 0.3, 0.0], [0.0, 2.0, 0.0]])
    halves = np.array([[4.0, 0.05, 4.0], [0.5, 0.5, 0.5], [0.3, 0.3, 0.3], [1.0, 0.05, 1.0]])
    radii = np.linalg.norm(halves, axis=1)
    lights = np.array([[0.0, 3.0, 0.0], [0.0, -2.0, 0.0]])
    out = lf_geometry.casts_nothing(lights, centres, halves, radii)
    assert out[0].tolist() == [True, False, False, False]  # the roof (object 3) shades object 1
    assert not out[1, 0]  # a light under the floor: the floor shades everything above it
    # an object sunk into the floor by more than RESTS_ON of its half height keeps the floor
    sunk = centres.copy()
    sunk[1, 1] = 0.5 - 0.1
    assert not lf_geometry.casts_nothing(lights, sunk, halves, radii)[0, 0]


def test_casts_nothing_is_the_test_of_every_box():
    """``casts_nothing``, which decides most faces from the others' extreme side, gives what
    testing every other box against every face of the widest objects gives: random scenes,
    half of them a floor with objects resting on it, some at the tolerance exactly."""
    rng = np.random.default_rng(11)

    def every_box(lights, centres, halves, radii):
        out = np.zeros((len(lights), len(centres)), dtype=bool)
        for j in np.argsort(-radii, kind="stable")[: lf_geometry.WIDE_OBJECTS]:
            others = np.arange(len(centres)) != j
            for a in range(3):
                for s in (1.0, -1.0):
                    plane = centres[j, a] + s * halves[j, a]
                    beyond = s * (centres[others, a] - plane) - halves[others, a]
                    if np.all(beyond >= -lf_geometry.RESTS_ON * halves[others, a]):
                        out[:, j] |= s * (lights[:, a] - plane) > 0.0
        return out

    found = 0
    for t in range(400):
        n = int(rng.integers(2, 30))
        centres, halves = rng.uniform(-3.0, 3.0, (n, 3)), rng.uniform(0.05, 1.0, (n, 3))
        if t % 2 == 0:
            centres[0], halves[0] = (0.0, -0.05, 0.0), (5.0, 0.05, 5.0)
            sink = rng.choice([1.0, 0.99, 0.97, 1.0 - lf_geometry.RESTS_ON], n - 1)
            centres[1:, 1] = halves[1:, 1] * sink
        lights = rng.uniform(-4.0, 4.0, (int(rng.integers(1, 6)), 3))
        radii = np.linalg.norm(halves, axis=1)
        want = every_box(lights, centres, halves, radii)
        assert np.array_equal(lf_geometry.casts_nothing(lights, centres, halves, radii), want), t
        found += int(want.any())
    assert found > 50  # (scenes where some object casts nothing)


def test_tile_sums_wrap_per_tile():
    """``tile_sums`` of sorted tiles (some empty, some with one instance) and large words is,
    per tile, the sum of its words modulo 2**64."""
    rng = np.random.default_rng(11)
    for n_tiles, count in ((1, 1), (6, 40), (384, 20000)):
        tiles = np.sort(rng.integers(0, n_tiles, count))
        tiles = tiles[tiles != n_tiles // 2] if n_tiles > 1 else tiles
        words = rng.integers(0, 2**64 - 1, len(tiles), dtype=np.uint64, endpoint=True)
        want = [0] * n_tiles
        for t, w in zip(tiles.tolist(), words.tolist(), strict=True):
            want[t] = (want[t] + w) % 2**64
        assert F.tile_sums(tiles, words, n_tiles).tolist() == want
    assert F.tile_sums(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint64), 3).tolist() == [0, 0, 0]


def test_faces_shrink_so_that_every_light_fits():
    """One light gets MAX_FACE texels a face; up to 16 lights share MAP_TEXELS, each count
    with the largest face (by FACE_STEP) that fits, so faces shrink a little with each light
    rather than by halves; from 16 lights on every light keeps KEEP_FACE and the atlas grows
    (``atlas_height``) while the device's texture size allows; past that the faces shrink
    again, and past what MIN_FACE allows, the last lights keep the volumes."""
    width = F.ATLAS_WIDTH
    for max_size in (16384, 4096):
        for n in range(1, 65):
            rows = F.atlas_height(n, max_size)
            assert rows == max(F.MAP_TEXELS // width, -(-6 * n // (width // F.KEEP_FACE)) * F.KEEP_FACE) or (
                rows == max_size
            )
            face, cols, fits = F.face_size(n, max_size)
            assert face % F.FACE_STEP == 0 and cols == width // face and fits >= n
            assert 6 * n <= (width // face) * (rows // face) and rows <= max_size
            bigger = face + F.FACE_STEP
            assert face == F.MAX_FACE or (width // bigger) * (rows // bigger) < 6 * n, n
            if max_size == 16384:
                assert face >= F.KEEP_FACE and (n <= 16 or face == F.KEEP_FACE)
                assert rows == F.MAP_TEXELS // width if n <= 16 else rows > F.MAP_TEXELS // width
    assert F.face_size(64, 4096)[0] < F.KEEP_FACE  # (the device's texture size first)
    lights = np.array([[0.0, 3.0, 0.0]] * 64)
    centres, radii = np.array([[0.0, 0.0, 0.0]]), np.array([0.5])
    for n, face in ((1, F.MAX_FACE), (8, 336), (16, 256), (20, 256), (64, 256)):
        mapped = np.arange(64) < n
        p = F.plan(lights, mapped, np.ones((64, 1), dtype=bool), centres, radii, 16384)
        assert p.face == face and p.mapped.sum() == n
        assert p.height == -(-6 * n // p.cols) * face <= F.atlas_height(n, 16384)
        first = p.rows[mapped, 0]
        assert sorted(first.tolist()) == list(range(0, 6 * n, 6))
        assert (p.instances[:, 3] == p.rows[p.instances[:, 1].astype(int), 0] + p.instances[:, 2]).all()
    small = F.plan(lights, np.ones(64, dtype=bool), np.ones((64, 1), dtype=bool), centres, radii, 1024)
    assert small.face == F.MIN_FACE and small.mapped.sum() == (1024 // F.MIN_FACE) ** 2 // 6
    assert small.rows[~small.mapped, 0].max() == -1


def test_a_cap_on_the_maps_memory_bounds_their_rows():
    """``map_rows``: the rows of atlas texels (``MAP_TEXEL_BYTES`` each) a cap in MiB holds,
    within the device's size; ``face_size`` under it keeps every light that fits at
    ``MIN_FACE``, on the largest faces the rows hold, and none below ``MIN_FACE`` rows; a plan
    made under one cap is not updated to another (``plan``'s ``last``)."""
    width = F.ATLAS_WIDTH
    assert F.map_rows(None, 16384) == 16384 and F.map_rows(10**6, 4096) == 4096
    for mib in (1, 8, 24, 48, 64, 100):
        rows = F.map_rows(mib, 16384)
        assert rows * width * F.MAP_TEXEL_BYTES <= mib * 2**20 < (rows + 1) * width * F.MAP_TEXEL_BYTES
        for n in (1, 16, 64):
            face, cols, fits = F.face_size(n, 16384, rows)
            top = F.atlas_height(n, 16384, rows)
            assert top == min(F.atlas_height(n, 16384), rows)
            assert fits == (top // face) * cols // 6 and (fits >= n or face == F.MIN_FACE), (mib, n)
            assert face <= F.face_size(n, 16384)[0]
            if rows < F.MIN_FACE:
                assert fits == 0
    lights = np.array([[0.0, 3.0, 0.0]] * 64)
    centres, radii, model = np.array([[0.0, 0.0, 0.0]]), np.array([0.5]), np.eye(4)[None]
    every, include = np.ones(64, dtype=bool), np.ones((64, 1), dtype=bool)
    free = F.plan(lights, every, include, centres, radii, 16384, model=model)
    capped = F.plan(
        lights, every, include, centres, radii, 16384, model=model, last=free, rows=F.map_rows(24, 16384)
    )
    alone = F.plan(lights, every, include, centres, radii, 16384, model=model, rows=F.map_rows(24, 16384))
    assert capped.face == alone.face < free.face and capped.height == alone.height <= F.map_rows(24, 16384)


def _scene(light_at=(1.5, 3.0, 0.5), spot=False) -> Scene:
    scene = Scene(
        background=(0.02, 0.02, 0.03),
        camera=Camera(position=(0.0, 3.2, 4.2), target=(0.0, 0.3, 0.0), fov_y_deg=40.0, near=0.05, far=30.0),
        ambient=Ambient(color=(1.0, 1.0, 1.0), intensity=0.1),
    )
    scene.objects.append(
        ObjectDesc(
            name="floor",
            primitive=Primitive("box", {"extents": [5.0, 0.1, 5.0]}),
            translation=(0.0, -0.05, 0.0),
            bake=BakeSettings(uv=8, st=64),
        )
    )
    for i, (x, z) in enumerate(((-0.7, 0.0), (0.5, -0.4), (0.2, 0.8))):
        scene.objects.append(
            ObjectDesc(
                name=f"ball{i}",
                primitive=Primitive("sphere", {"radius": 0.35, "subdivisions": 3}),
                albedo=(0.8, 0.3 + 0.2 * i, 0.2),
                translation=(x, 0.6, z),
                bake=BakeSettings(uv=8, st=32),
            )
        )
    light = Light(name="key", type="spot" if spot else "point", position=light_at, intensity=14.0)
    if spot:
        light = dataclasses.replace(
            light, direction=(-0.4, -1.0, -0.1), outer_cone_deg=25.0, inner_cone_deg=15.0
        )
    scene.lights.append(light)
    return scene


@pytest.fixture(scope="module")
def balls(ctx):
    scene = _scene()
    return scene, dict(getattr(b := bake_scene(scene, ctx=ctx, progress=False), "objects", b))


def _render(ctx, fields, scene, mode: str):
    r = LightFieldRenderer(ctx, fields, scene, dataclasses.replace(FIELDS_ALONE, field_maps=mode))
    try:
        return r.render(scene, W, H), dict(r.last_stats)
    finally:
        r.release()


@pytest.mark.parametrize("spot", [False, True])
def test_maps_agree_with_the_exact_shadows(gl_clean, balls, spot):
    """Balls floating over a floor under a point light and a spot light: the maps' image is as
    close to the exact one as the volumes' (FLIP within 0.005 of theirs), and its shadowed
    floor pixels (below half the floor's value without the balls) agree with the exact
    image's on >= 90 % of them; without shadows between objects (the negative control) they
    are gone."""
    scene, fields = balls
    if spot:
        scene = _scene(spot=True)
    exact = TruthRenderer().render(scene, W, H)
    maps, stats = _render(gl_clean, fields, scene, "on")
    volumes, vstats = _render(gl_clean, fields, scene, "off")
    assert stats["field_map_lights"] == 1 and vstats["field_map_lights"] == 0 and stats["shadow_volumes"] == 0
    fm, fv = compare(exact, maps)["flip"], compare(exact, volumes)["flip"]
    print(f"spot={spot}: FLIP maps {fm:.4f}, volumes {fv:.4f}")
    assert fm <= fv + 0.005 and fm <= 0.03
    # the floor's shadowed pixels: below half the floor's exact value without the balls,
    # where no ball is drawn
    lum = lambda im: im[..., :3].mean(axis=-1)  # noqa: E731
    truth = TruthRenderer()
    floor = lum(truth.render(dataclasses.replace(scene, objects=scene.objects[:1]), W, H))
    balls = lum(truth.render(dataclasses.replace(scene, objects=scene.objects[1:]), W, H))
    on_floor = (floor > 0.1) & (balls < 0.05)

    def shadowed(im):
        return on_floor & (lum(im) < 0.5 * floor)

    def agree(im):
        a, b = shadowed(exact), shadowed(im)
        return (a & b).sum() / max(a.sum(), b.sum())

    print(
        f"shadowed floor pixels: exact {shadowed(exact).sum()}, maps {shadowed(maps).sum()}, agree {agree(maps):.3f}"
    )
    assert shadowed(exact).sum() > 300 and agree(maps) >= 0.9
    # the negative control: without shadows between objects they disagree
    r = LightFieldRenderer(
        gl_clean, fields, scene, dataclasses.replace(FIELDS_ALONE, field_maps="on", shadows=1)
    )
    try:
        assert agree(r.render(scene, W, H)) < 0.5
    finally:
        r.release()


def test_maps_are_kept_while_only_the_camera_moves(gl_clean, balls):
    """A moved camera keeps the maps (no draw); a moved ball draws the tiles it left and
    entered again, and the frame is the same as a fresh renderer's of the moved scene (all of
    its maps drawn), byte for byte."""
    scene, fields = balls
    r = LightFieldRenderer(gl_clean, fields, scene, dataclasses.replace(FIELDS_ALONE, field_maps="on"))
    try:
        r.render(scene, W, H)
        assert r.last_stats["field_maps_kept"] == 0
        cam = dataclasses.replace(scene.camera, position=(0.5, 3.0, 4.4))
        moved_cam = dataclasses.replace(scene, camera=cam)
        r.render(moved_cam, W, H)
        assert r.last_stats["field_maps_kept"] == 1
        objects = list(scene.objects)
        objects[1] = dataclasses.replace(objects[1], translation=(-0.2, 0.6, 0.3))
        moved = dataclasses.replace(scene, objects=objects)
        again = r.render(moved, W, H)
        assert r.last_stats["field_maps_kept"] == 0
        drawn = r.last_stats["field_map_tiles_drawn"]
        assert 0 < drawn < 6, f"{drawn} of the 6 tiles drawn again"  # the faces the ball left and entered
    finally:
        r.release()
    fresh, _ = _render(gl_clean, fields, moved, "on")
    assert np.array_equal(again, fresh)


def test_a_light_inside_a_box_keeps_the_volumes(gl_clean, balls):
    """A light inside a ball's box has no map (its cube would see the box from inside): the
    frame draws that light's volumes, with ``field_maps="on"`` too."""
    scene, fields = balls
    inside = dataclasses.replace(
        scene, lights=[dataclasses.replace(scene.lights[0], position=(-0.7, 0.6, 0.0))]
    )
    _, stats = _render(gl_clean, fields, inside, "on")
    assert stats["field_map_lights"] == 0 and stats["shadow_volumes"] > 0


def test_auto_maps_crowds_not_small_scenes(gl_clean, ctx):
    """``"auto"`` keeps the volumes below MAPS_FROM pairs (4 balls under one light) and maps
    every light of a crowd past it (63 objects under 8 lights: 512 pairs)."""
    scene = crowd_scene(63, 8, bake=BakeSettings(uv=4, st=8))
    fields = dict(getattr(b := bake_scene(scene, ctx=ctx, progress=False), "objects", b))
    _, stats = _render(gl_clean, fields, scene, "auto")
    assert stats["field_map_lights"] == 8 and stats["shadow_volumes"] == 0
    # one object moved through the crowd: the tiles it left and entered are drawn again, and
    # the frame is a fresh renderer's
    moved = scene.copy()
    o = moved.objects[5]
    moved.objects[5] = dataclasses.replace(o, translation=(o.translation[0] + 0.3, *o.translation[1:]))
    r = LightFieldRenderer(gl_clean, fields, scene, FIELDS_ALONE)
    try:
        r.render(scene, W, H)
        again = r.render(moved, W, H)
        drawn = r.last_stats["field_map_tiles_drawn"]
    finally:
        r.release()
    print(f"{drawn} of 48 tiles drawn again")
    assert 0 < drawn <= 16
    assert np.array_equal(again, _render(gl_clean, fields, moved, "auto")[0])
    small = crowd_scene(3, 1, bake=BakeSettings(uv=4, st=8))
    _, stats = _render(gl_clean, {o.name: fields[o.name] for o in small.objects}, small, "auto")
    assert stats["field_map_lights"] == 0 and stats["shadow_volumes"] > 0


def test_volume_shares_ramp_with_the_map_texels_on_screen():
    """0 where a map texel spans at most VOLUME_FROM pixels at the object, 1 from VOLUME_FULL
    on, linear between: near objects cast through the volumes, far ones through the maps."""
    lights = np.array([[0.0, 4.0, 0.0]])
    centres = np.array([[0.0, 0.0, d] for d in (1.0, 2.0, 4.0, 40.0)])
    radii = np.zeros(4)
    face, pixel = 256, 0.003  # a map texel 2 * 4 / 256 = 3.1 cm wide at 4 m from the light
    v = F.volume_shares(F.light_distances(lights, centres), centres, radii, face, np.zeros(3), pixel)
    q = (2 * np.linalg.norm(centres - lights, axis=1) / face) / (np.linalg.norm(centres, axis=1) * pixel)
    expect = np.clip((q - F.VOLUME_FROM) / (F.VOLUME_FULL - F.VOLUME_FROM), 0, 1)
    np.testing.assert_allclose(v, expect, rtol=1e-6)
    assert v[0] == 1.0 and v[-1] == 0.0


def test_volume_shares_keep_to_the_budget():
    """With a budget of volumes, the ramp starts at the footprint of the first object (largest
    footprints first) whose pairs would exceed it: the shares' objects draw at most the
    budget, the nearest keep theirs, and a small camera move changes every share a little.
    A budget nothing reaches leaves the shares as they are."""
    rng = np.random.default_rng(3)
    lights = rng.uniform(-4, 4, (64, 3)) + [0, 6, 0]
    centres = np.column_stack([rng.uniform(-3, 3, 400), np.zeros(400), rng.uniform(-3, 3, 400)])
    radii = np.full(400, 0.07)
    pairs = rng.integers(1, 65, 400)
    far = F.light_distances(lights, centres)
    camera = np.array([0.0, 0.6, 3.5])
    face, pixel = 128, 2 * np.tan(np.radians(25)) / 480
    free = F.volume_shares(far, centres, radii, face, camera, pixel)
    v = F.volume_shares(far, centres, radii, face, camera, pixel, pairs, 512)
    assert int(pairs[free > 0].sum()) > 2 * 512  # (the budget binds)
    assert 0 < int(pairs[v > 0].sum()) <= 512
    near = np.linalg.norm(centres - camera, axis=1) - radii
    nearest = np.argmax((2 * far / face) / (near * pixel))  # the largest footprint
    assert v[nearest] > 0 and (v <= free).all()
    np.testing.assert_array_equal(
        F.volume_shares(far, centres, radii, face, camera, pixel, pairs, 10**9), free
    )
    moved = F.volume_shares(far, centres, radii, face, camera + [1e-3, 0, 0], pixel, pairs, 512)
    assert np.abs(moved - v).max() < 0.05


def test_objects_out_of_view_cast_from_the_maps():
    """``view_weight``: 1 for a sphere ahead of the camera and for one holding the camera;
    between 0 and 1 for one just past the frustum's corner cone by less than its grown
    radius, falling as it moves out; 0 behind the camera and far to the side (their shares
    are 0: their volumes would be drawn for no pixel of the image, or would cover it)."""
    cam = Camera(position=(0.0, 1.0, 4.0), target=(0.0, 1.0, 0.0), fov_y_deg=40.0)
    half = np.arctan(np.tan(np.radians(20.0)) * np.sqrt(1 + (4 / 3) ** 2))
    edge = 4.0 * np.tan(half)  # the corner cone's radius 4 m ahead
    centres = np.array([[0.0, 1.0, 0.0], [edge + 0.15, 1.0, 0.0], [0.0, 1.0, 4.05], [0.0, 1.0, 6.0],
                        [edge + 2.0, 1.0, 0.0]])  # fmt: skip
    radii = np.full(5, 0.1)
    w = F.view_weight(cam, 4 / 3, centres, radii)
    assert w[0] == 1 and w[2] == 1 and w[3] == 0 and w[4] == 0 and 0 < w[1] < 1
    further = F.view_weight(cam, 4 / 3, centres[1:2] + [0.02, 0, 0], radii[:1])
    assert 0 < further[0] < w[1]


def test_volumes_keep_to_the_budget_under_many_lights(gl_clean, balls, monkeypatch):
    """Under many lights the near objects' shadows draw at most ``VOLUME_PAIRS`` volumes for
    the mapped lights, whatever the lights (here a budget of 12, the balls near enough for
    volumes under all 8 lights)."""
    scene, fields = balls
    scene = dataclasses.replace(scene, lights=[dataclasses.replace(scene.lights[0], name=f"l{i}",
                                position=(0.3 * i - 1.0, 2.0, 0.5)) for i in range(8)])  # fmt: skip
    monkeypatch.setattr(F, "MAPS_FROM", 1)
    monkeypatch.setattr(F, "VOLUME_FROM", 0.01)  # every ball near enough for its volumes
    monkeypatch.setattr(F, "VOLUME_FULL", 0.02)
    drawn = {}
    for budget in (10**6, 12):
        monkeypatch.setattr(F, "VOLUME_PAIRS", budget)
        _, stats = _render(gl_clean, fields, scene, "auto")
        assert stats["field_map_lights"] == 8
        drawn[budget] = stats["shadow_volumes"]
    print(f"volumes drawn with and without the budget: {drawn}")
    assert drawn[10**6] > 12 and 0 < drawn[12] <= 12


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_shadows_dissolve_between_maps_and_volumes(gl_clean, balls, monkeypatch, share):
    """Balls casting half from the maps and half from the volumes (the 4x4 dither), or from
    the volumes alone, shadow the floor as the exact image does (>= 90 % of its shadowed
    pixels alike): every pixel takes each ball's shadow from one of the two. The negative
    control: the volumes' half left out leaves the dither's holes (< 70 %)."""
    scene, fields = balls
    monkeypatch.setattr(F, "volume_shares", lambda far, centres, *a: np.full(len(centres), share, np.float32))
    # every ball's map texels large on screen: the frame weighs each share by its view
    monkeypatch.setattr(F, "map_pixels", lambda far, centres, *a: np.full(len(centres), 1e9))
    monkeypatch.setattr(F, "MAPS_FROM", 1)  # "auto" maps the light of these few balls
    lum = lambda im: im[..., :3].mean(axis=-1)  # noqa: E731
    truth = TruthRenderer()
    floor = lum(truth.render(dataclasses.replace(scene, objects=scene.objects[:1]), W, H))
    balls_only = lum(truth.render(dataclasses.replace(scene, objects=scene.objects[1:]), W, H))
    on_floor = (floor > 0.1) & (balls_only < 0.05)
    exact = on_floor & (lum(truth.render(scene, W, H)) < 0.5 * floor)

    def agree(mode: str, skip_volumes: bool = False) -> float:
        r = LightFieldRenderer(gl_clean, fields, scene, dataclasses.replace(FIELDS_ALONE, field_maps=mode))
        if skip_volumes:  # pass 2 draws no volume for the mapped light: its pixels keep no shadow
            list_pairs = r.occlusion.list_pairs

            def maps_alone(*a, **k):
                k["map_only"] = np.ones_like(k["map_only"])
                return list_pairs(*a, **k)

            monkeypatch.setattr(r.occlusion, "list_pairs", maps_alone)
        try:
            dark = on_floor & (lum(r.render(scene, W, H)) < 0.5 * floor)
            stats = dict(r.last_stats)
        finally:
            r.release()
        assert stats["field_map_lights"] == 1
        return (exact & dark).sum() / max(exact.sum(), dark.sum())

    a = agree("auto")
    print(f"volume share {share}: agree {a:.3f}")
    assert a >= 0.9
    if share == 0.5:
        holes = agree("auto", skip_volumes=True)
        print(f"without the volumes: {holes:.3f}")
        assert holes < 0.7


def test_an_unknown_mode_is_refused():
    """A field-maps mode other than auto, on or off is refused, naming the modes."""
    from lightslab.core.errors import LightslabError

    with pytest.raises(LightslabError, match="unknown field maps 'maybe'; expected one of auto, on, off"):
        F.choose("maybe", np.ones((1, 2), dtype=bool), np.zeros(1, dtype=bool))
    may = np.ones((2, 300), dtype=bool)
    assert F.choose("auto", may, np.array([False, True])).tolist() == [
        True,
        False,
    ]  # 600 pairs; one light in a box
    assert not F.choose("auto", may[:, : F.MAPS_FROM // 2 - 1], np.zeros(2, dtype=bool)).any()  # below
    assert F.choose("on", may[:, :1], np.zeros(2, dtype=bool)).all()


def test_column_medians_are_numpy_s():
    """``column_medians``: np.median over axis 0, value for value (odd and even counts, ties,
    one row, one column, scales from 1e-3 to 1e3)."""
    rng = np.random.default_rng(5)
    for trial in range(300):
        k, m = int(rng.integers(1, 70)), int(rng.integers(1, 40))
        a = rng.uniform(0.0, 10.0, (k, m)) * 10.0 ** rng.uniform(-3, 3)
        if trial % 3 == 0:
            a = np.round(a, 1)  # ties
        assert np.array_equal(F.column_medians(a), np.median(a, axis=0)), (k, m)
