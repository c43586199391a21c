"""Slabs of one object at their own focal-plane resolution (``[objects.bake] slab_st``,
``bake --budget --per-slab``): scene keys, bake, bundle, renderer and budget."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scenes import make_fields

from lightslab.bake import budget as B
from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle import MANIFEST, write_bundle
from lightslab.bake.bundle_read import read_bundle
from lightslab.bake.cluster import BakeOptions, _plan_one
from lightslab.bake.fields import SlabFields
from lightslab.bake.vq import compress_object
from lightslab.bench import closeup_scenes as C
from lightslab.core.errors import BundleError, LightslabError, SceneError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene_load import load_scene
from lightslab.core.scene_save import scene_to_toml
from lightslab.image.metrics import psnr
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

BALL = """
[camera]
position = [0.0, 0.5, 3.5]
target = [0.0, 0.5, 0.0]
fov_y_deg = 30.0

[ambient]
color = [1.0, 1.0, 1.0]
intensity = 0.3

[[lights]]
name = "key"
type = "point"
position = [1.5, 2.5, 2.0]
color = [1.0, 1.0, 1.0]
intensity = 8.0

[[objects]]
name = "ball"
primitive = { type = "sphere", radius = 0.5 }

[objects.bake]
uv = 4
st = 16
{extra}
"""


def _ball(extra: str, folder):
    path = folder / "ball.toml"
    path.write_text(BALL.replace("{extra}", extra))
    return load_scene(path)


def test_slab_st_is_read_written_and_checked(tmp_path):
    s = _ball('slab_st = { "-z" = 64, "+x" = 16 }', tmp_path)
    bake = s.objects[0].bake
    assert bake.slab_st == (("-z", 64),)  # one equal to st is no override
    assert bake.st_of("-z") == 64 and bake.st_of("+z") == 16
    assert bake.resolutions() == {0: 16, 1: 16, 2: 16, 3: 16, 4: 16, 5: 64}
    assert bake.resolutions(st=32) == dict.fromkeys(range(6), 32)  # bake --st overrides all
    (tmp_path / "again.toml").write_text(scene_to_toml(s, tmp_path / "again.toml"))
    again = load_scene(tmp_path / "again.toml")
    assert again.objects[0].bake.slab_st == bake.slab_st
    for extra, what in (
        ('slab_st = { "up" = 64 }', r"objects\[0\]\.bake\.slab_st: expected baked slab names"),
        (
            'slabs = ["+x"]\nslab_st = { "-z" = 64 }',
            r"objects\[0\]\.bake\.slab_st: expected baked slab names",
        ),
        ('slab_st = { "-z" = 1 }', r"objects\[0\]\.bake\.slab_st\.-z"),
        ("slab_st = 64", r"objects\[0\]\.bake\.slab_st: expected a table"),
    ):
        with pytest.raises(SceneError, match=what):
            _ball(extra, tmp_path)


@pytest.fixture(scope="module")
def ball_bakes(ctx, tmp_path_factory):
    """The ball baked at st 16, at st 16 with -z at 64, and at st 64 (uv 4)."""
    out = {}
    for label, extra in (("16", ""), ("mixed", 'slab_st = { "-z" = 64 }'), ("64", "")):
        s = _ball(extra, tmp_path_factory.mktemp(label))
        if label == "64":
            s = dataclasses.replace(
                s,
                objects=[dataclasses.replace(o, bake=dataclasses.replace(o.bake, st=64)) for o in s.objects],
            )
        out[label] = (s, bake_scene(s, ctx=ctx, progress=False)["ball"])
        assert ctx.error == "GL_NO_ERROR", label  # (a bake of two resolutions switches targets)
    return out


def test_a_slab_of_its_own_resolution_bakes_the_bytes_of_a_uniform_bake(ball_bakes):
    low, mixed, high = (ball_bakes[k][1] for k in ("16", "mixed", "64"))
    assert mixed.st == 16 and mixed.slab_st == {5: 64}
    assert mixed.ray_count == 5 * 4 * 4 * 16 * 16 + 4 * 4 * 64 * 64
    for k in range(6):
        want = high if k == 5 else low
        assert mixed.slabs[k].st == want.st
        for comp in ("ambient", "geometry"):
            np.testing.assert_array_equal(getattr(mixed.slabs[k], comp), getattr(want.slabs[k], comp))


def test_a_bundle_keeps_each_slabs_resolution_and_checks_it(tmp_path, ball_bakes):
    mixed = ball_bakes["mixed"][1]
    path = tmp_path / "ball.lsb"
    write_bundle(path, {"ball": mixed})
    entry = json.loads((path / MANIFEST).read_text())["objects"][0]
    assert entry["st"] == 16 and entry["slab_st"] == {"-z": 64} and entry["rays"] == mixed.ray_count
    assert "slab_st" in json.loads((path / MANIFEST).read_text())["features"]
    back = read_bundle(path).objects["ball"]
    assert back.slab_st == {5: 64} and back.slabs[5].ambient.shape == (4, 4, 64, 64, 4)
    uniform = tmp_path / "uniform.lsb"
    write_bundle(uniform, {"ball": ball_bakes["16"][1]})
    assert "slab_st" not in json.loads((uniform / MANIFEST).read_text())["objects"][0]
    assert "slab_st" not in json.loads((uniform / MANIFEST).read_text())["features"]

    def damaged(edit) -> str:
        m = json.loads((path / MANIFEST).read_text())
        edit(m["objects"][0])
        (path / MANIFEST).write_text(json.dumps(m))
        with pytest.raises(BundleError) as err:
            read_bundle(path)
        write_bundle(path, {"ball": mixed})
        return str(err.value)

    assert "slab -z ambient is <u2 [4, 4, 64, 64, 4], inconsistent with uv=4, st=16" in damaged(
        lambda e: e.pop("slab_st")
    )
    assert "slab_st: 'up' is not one of the baked slabs" in damaged(lambda e: e["slab_st"].update(up=64))
    assert "slab_st.-z: expected an integer >= 1 other than st = 16" in damaged(
        lambda e: e["slab_st"].update({"-z": 16})
    )
    m = json.loads((path / MANIFEST).read_text())
    m["features"].remove("slab_st")
    (path / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(BundleError, match="objects have slab_st but 'slab_st' is not listed"):
        read_bundle(path)


def test_vector_quantisation_refuses_slabs_of_their_own_resolution():
    f = make_fields("thing", 3, uv=3, st=4, slabs=(0, 1))
    rng = np.random.default_rng(0)
    shape = (3, 3, 8, 8, 4)
    f.slabs[1] = SlabFields(
        1, rng.integers(0, 65536, shape, dtype=np.uint16), rng.integers(0, 65536, shape, dtype=np.uint16)
    )
    with pytest.raises(LightslabError, match=r"vq: object 'thing' has slabs of their own st \(-x 8; st 4\)"):
        compress_object(f)


def test_the_cluster_plans_each_slabs_rays_and_keys_them(tmp_path):
    plain, mixed = _ball("", tmp_path), _ball('slab_st = { "-z" = 64 }', tmp_path)
    a, b = (_plan_one(s.objects[0], BakeOptions()) for s in (plain, mixed))
    assert (a.rays, b.rays) == (6 * 16 * 16 * 16, 5 * 16 * 16 * 16 + 16 * 64 * 64)
    assert a.key != b.key
    forced = _plan_one(mixed.objects[0], BakeOptions(st=16))  # --st overrides the slabs' own
    assert forced.key == a.key and forced.rays == a.rays


def test_the_renderer_reads_each_slabs_own_resolution(ctx, ball_bakes):
    """Seen along -z, the ball's eye rays are -z rays: a -z slab at st 64 among slabs at 16
    renders close to the ball baked at 64 everywhere, much closer than at 16."""
    scene = ball_bakes["16"][0]
    size = (320, 240)
    exact = TruthRenderer().render(scene, *size)
    got = {}
    for label, (s, f) in ball_bakes.items():
        r = LightFieldRenderer(ctx, {"ball": f})
        r.options = LightFieldOptions(mesh_closeups=False)
        got[label] = psnr(exact, r.render(s, *size))
        r.release()
    print({k: round(v, 2) for k, v in got.items()})
    assert got["64"] - got["16"] >= 2.0  # the resolution shows at this size
    assert got["mixed"] >= got["64"] - 0.3 * (got["64"] - got["16"])


def test_the_budget_per_slab_axis(tmp_path):
    scene = C.closeup_scene(tmp_path / "meshes")
    scene = dataclasses.replace(
        scene, objects=[dataclasses.replace(o, bake=dataclasses.replace(o.bake, uv=8)) for o in scene.objects]
    )
    budget = 100.0
    fitted, groups = B.fit_budget(scene, budget, per_slab=True)
    print(B.budget_table(groups, budget))
    assert len(groups) == 3 * len(scene.objects)  # one unit per slab axis
    assert 0.85 * budget * 2**20 <= B.atlas_bytes(groups) <= budget * 2**20
    chosen = B.resolutions(groups)
    for o in fitted.objects:
        assert o.bake.resolutions() == chosen[o.name]
        assert o.bake.st == max(chosen[o.name].values())
        assert chosen[o.name][0] == chosen[o.name][1]  # the two slabs of an axis move together
    assert any(o.bake.slab_st for o in fitted.objects)  # some object's axes differ
    # a per-slab allocation has at most the loss of the per-object one at the same budget
    whole = B._groups(scene, None, per_slab=False)
    B.allocate(whole, int(budget * 2**20))
    loss = {
        label: sum(g.loss[B.ST_LEVELS.index(g.st)] for g in gs)
        for label, gs in (("per slab", B._groups(scene, None, per_slab=True)), ("per object", whole))
        if label == "per object" or B.allocate(gs, int(budget * 2**20))
    }
    print(loss)
    assert loss["per slab"] <= loss["per object"] * 1.001
    # an object that sets slab_st keeps it
    fence = next(o for o in scene.objects if o.name == "fence")
    fixed = dataclasses.replace(fence, bake=dataclasses.replace(fence.bake, slab_st=(("+z", 24), ("-z", 24))))
    s = dataclasses.replace(scene, objects=[fixed if o is fence else o for o in scene.objects])
    kept = {o.name: o.bake for o in B.fit_budget(s, budget, per_slab=True)[0].objects}["fence"]
    assert kept.resolutions() == fixed.bake.resolutions()


def test_the_thin_part_check_judges_each_slab_axis_at_its_own_resolution(tmp_path):
    scene = C.closeup_scene(tmp_path / "meshes")
    fence = load_object_mesh(next(o for o in scene.objects if o.name == "fence"))
    need = B.thin_resolution(fence, range(6))
    axes = {a: B.thin_resolution(fence, (2 * a, 2 * a + 1)) for a in range(3)}
    print(need, axes)
    assert need == max(axes.values())
    assert min(axes.values()) < need  # the fence needs less along one axis
    fine = dict.fromkeys(range(6), need)
    assert not B.too_coarse_for_thin_parts(fence, range(6), fine)
    for a, at in axes.items():
        enough = {**fine, 2 * a: at, 2 * a + 1: at}  # the axis at its own need: no thin part lost
        assert not B.too_coarse_for_thin_parts(fence, range(6), enough), a
        half = {**fine, 2 * a + 1: at // 2}  # one slab of the axis coarser: lost
        assert B.too_coarse_for_thin_parts(fence, range(6), half), a
