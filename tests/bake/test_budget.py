"""``lightslab bake --budget MiB``: each object's focal-plane resolution chosen from its
geometry under a GPU-memory budget (bake/budget.py).

The parts are checked against independent definitions (a brute-force point-in-triangle test,
SciPy's morphology); the allocation on the close-up scene's meshes (a chair on wire legs, a
fence of 3 mm wires, a gear, a bracket, a floor), whose wires vanish from fields of too few
texels; and the whole path through the command line, with the bundle's bytes on the GPU.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy import ndimage

from lightslab.bake import budget as B
from lightslab.bake.baker import bake_scene
from lightslab.bench import closeup as CB
from lightslab.bench import closeup_scenes as C
from lightslab.cli import main
from lightslab.core.errors import LightslabError
from lightslab.core.mesh import MeshPart, ObjectMesh, load_object_mesh
from lightslab.core.scene import ObjectDesc, Primitive
from lightslab.core.scene_save import save_scene
from lightslab.image import detail
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return C.closeup_scene(tmp_path_factory.mktemp("meshes"))


def _at(scene, **bake):
    """The scene with every object's bake settings replaced."""
    return dataclasses.replace(
        scene,
        objects=[dataclasses.replace(o, bake=dataclasses.replace(o.bake, **bake)) for o in scene.objects],
    )


def _uniform_mib(scene, st: int) -> float:
    return sum(B.field_bytes(o.bake.uv, st, len(o.bake.slabs)) for o in scene.objects) / 2**20


def test_silhouette_is_the_pixel_centres_inside_the_triangles():
    rng = np.random.default_rng(3)
    tri = rng.random((400, 3, 2)) * [70.0, 50.0] - 5.0  # some reach past the edges
    tri[:40] = np.round(tri[:40]) + 0.5  # vertices on pixel centres: edges through them
    tri[40:45, 2] = tri[40:45, 1]  # degenerate: no area
    mask = B.silhouette(tri, 64, 48)
    y, x = np.mgrid[0:48, 0:64] + 0.5
    ref = np.zeros((48, 64), dtype=bool)
    for t in tri:
        e = [(t[b, 0] - t[a, 0]) * (y - t[a, 1]) - (t[b, 1] - t[a, 1]) * (x - t[a, 0])
             for a, b in ((0, 1), (1, 2), (2, 0))]  # fmt: skip
        area = (t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1])
        if area != 0:
            ref |= np.all([v >= 0 for v in e], axis=0) | np.all([v <= 0 for v in e], axis=0)
    assert ref.sum() > 1000
    assert np.array_equal(mask, ref)


@pytest.mark.parametrize("k", [2, 3, 4, 7, 8])
def test_opening_is_scipys(k):
    rng = np.random.default_rng(k)
    mask = ndimage.binary_dilation(rng.random((90, 80)) < 0.01, iterations=4) | (rng.random((90, 80)) < 0.05)
    square = np.ones((k, k), dtype=bool)
    opened = ndimage.binary_opening(np.pad(mask, k), structure=square)[k:-k, k:-k]
    closed = ndimage.binary_closing(np.pad(mask, 2 * k), structure=square)[2 * k : -2 * k, 2 * k : -2 * k]
    assert np.array_equal(B.opening(mask, k), opened)
    assert np.array_equal(~B.opening(~mask, k, outside=True), closed)
    assert (mask & ~opened).any() and (closed & ~mask).any()


def test_thin_parts_lose_more_than_round_shapes(scene):
    ball = ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 0.3}))
    loss = {o.name: B.silhouette_loss(load_object_mesh(o), range(6)) for o in [*scene.objects, ball]}
    for name, curve in loss.items():
        print(name, np.round(curve, 4))
        assert np.all(np.diff(curve) <= 0) and curve[-1] > 0, name
    at64 = B.ST_LEVELS.index(64)
    # a ball's (and the floor's) loss is its blurred rim alone: a quarter texel along the edge
    assert loss["ball"][at64] < 0.03 and loss["floor"][at64] < 0.03
    # at 64 texels the fence's 6 mm wires and the chair's 12 mm legs are under a texel wide
    assert loss["fence"][at64] > 10 * loss["ball"][at64]
    assert loss["chair"][at64] > 5 * loss["ball"][at64]
    # at the finest level every wire is wider than a texel: little but rims is left
    assert loss["fence"][-1] < loss["fence"][at64] / 20


def test_the_budget_goes_where_the_detail_is(scene):
    small = _at(scene, uv=8)
    budget = _uniform_mib(small, 64)
    fitted, groups = B.fit_budget(small, budget)
    st = {o.name: o.bake.st for o in fitted.objects}
    print(B.budget_table(groups, budget))
    assert B.atlas_bytes(groups) <= budget * 2**20
    assert B.atlas_bytes(groups) >= 0.8 * budget * 2**20  # the budget is spent
    assert st["fence"] > st["gear"] and st["fence"] > st["floor"]
    assert st["chair"] > st["floor"] and st["chair"] >= st["bracket"]
    # the same scene gives the same choice
    assert [o.bake.st for o in B.fit_budget(small, budget)[0].objects] == list(st.values())
    # smaller budgets: no object gains, and each budget is spent, packed on the GPU
    for part in (0.5, 0.3, 0.15):
        less, groups = B.fit_budget(small, budget * part)
        assert all(o.bake.st <= st[o.name] for o in less.objects)
        assert 0.85 * budget * part * 2**20 <= B.atlas_bytes(groups) <= budget * part * 2**20, part


def test_instances_move_together_and_set_resolutions_stay(scene):
    small = _at(scene, uv=8)
    fence = next(o for o in small.objects if o.name == "fence")
    twin = dataclasses.replace(fence, name="fence2", albedo=(0.9, 0.1, 0.1), translation=(0.0, 0.0, 1.0))
    floor = next(o for o in small.objects if o.name == "floor")
    fixed = dataclasses.replace(floor, bake=dataclasses.replace(floor.bake, st=40, st_given=True))
    s = dataclasses.replace(small, objects=[fixed if o is floor else o for o in small.objects] + [twin])
    budget = _uniform_mib(small, 64)
    fitted, groups = B.fit_budget(s, budget)
    st = {o.name: o.bake.st for o in fitted.objects}
    assert st["fence2"] == st["fence"]  # one mesh in two uniform colours: one bake
    assert st["floor"] == 40
    assert sum(g.names == ["fence", "fence2"] for g in groups) == 1
    assert B.atlas_bytes(groups) <= budget * 2**20


def test_a_budget_too_small_says_what_it_needs(scene):
    with pytest.raises(
        LightslabError,
        match=r"--budget 1 MiB: the fields need at least [0-9.]+ MiB on the GPU \(floor at st 8",
    ):
        B.fit_budget(scene, 1)


def test_without_a_budget_settings_stay_unless_they_exceed_the_default(scene, monkeypatch):
    same, groups = B.fit_budget(scene, None)
    assert groups is None and same is scene
    monkeypatch.setattr(B, "DEFAULT_BUDGET_MIB", _uniform_mib(scene, 64) / 2)
    fitted, groups = B.fit_budget(scene, None)
    assert groups is not None and B.atlas_bytes(groups) <= B.DEFAULT_BUDGET_MIB * 2**20


def test_a_saved_scene_keeps_whether_st_was_set(scene, tmp_path):
    from lightslab.core.scene_load import load_scene

    floor = scene.objects[0]
    s = dataclasses.replace(
        scene, objects=[dataclasses.replace(floor, bake=dataclasses.replace(floor.bake, st=64, st_given=True))]
        + list(scene.objects[1:]),
    )  # fmt: skip
    save_scene(s, tmp_path / "s.toml")
    back = load_scene(tmp_path / "s.toml")
    assert [o.bake.st_given for o in back.objects] == [True] + [False] * (len(scene.objects) - 1)


def test_bake_budget_on_the_command_line(scene, tmp_path, capsys):
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.gl.context import headless_context
    from lightslab.render.field_atlas import FieldAtlas

    path = tmp_path / "scene.toml"
    two = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name in ("fence", "bracket")])
    save_scene(two, path)
    out = tmp_path / "b.lsb"
    assert main(["bake", str(path), "-o", str(out), "--uv", "4", "--budget", "6"]) == 0
    err = capsys.readouterr().err
    print(err)
    assert "of a 6 MiB budget" in err
    manifest = json.loads((out / "manifest.json").read_text())
    st = {e["name"]: e["st"] for e in manifest["objects"]}
    assert st["fence"] > st["bracket"]
    atlas = FieldAtlas(headless_context(), read_bundle(out).objects)
    print(f"GPU: {atlas.gpu_bytes / 2**20:.2f} MiB")
    assert atlas.gpu_bytes <= 6 * 2**20
    atlas.release()
    for bad, says in (
        (["--budget", "6", "--st", "32"], "--budget and --st: give one"),
        (["--budget", "6", "--vq", "256", "--per-slab"], "--per-slab and --vq"),
    ):
        assert main(["bake", str(path), "-o", str(tmp_path / "x.lsb"), *bad]) == 2
        assert says in capsys.readouterr().err
    assert not (tmp_path / "x.lsb").exists()
    assert main(["bake", str(path), "--budget", "-3"]) == 2
    assert "expected a positive number" in capsys.readouterr().err


def test_a_vq_budget_bounds_the_compressed_fields_and_buys_resolution(scene, tmp_path, capsys):
    """``--budget MiB --vq``: the budget holds what the compressed fields take at most, so the
    same memory buys a finer focal plane; the bundle's VQ atlas on the GPU stays within it, and
    each object's compressed bytes within ``vq_field_bytes``."""
    from lightslab.bake import vq_codec
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.bake.vq_train import VQSettings
    from lightslab.gl.context import headless_context
    from lightslab.render.vq_atlas import VQAtlas

    path = tmp_path / "scene.toml"
    two = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name in ("fence", "bracket")])
    save_scene(two, path)
    plain_scene = B.fit_budget(two, 3, uv=4)[0]
    plain = {o.name: o.bake.st for o in plain_scene.objects}
    fitted, groups = B.fit_budget(two, 3, uv=4, vq=VQSettings(codewords=256))
    chosen = {o.name: o.bake.st for o in fitted.objects}
    print(plain, chosen)
    assert all(chosen[n] >= 4 * plain[n] for n in plain)  # uncompressed 32 and 24
    assert B.atlas_bytes(groups) <= 3 * 2**20
    out = tmp_path / "v.lsb"
    assert main(["bake", str(path), "-o", str(out), "--uv", "4", "--budget", "3", "--vq", "256"]) == 0
    err = capsys.readouterr().err
    print(err)
    assert "(VQ, at most)" in err and "of a 3 MiB budget" in err
    objects = read_bundle(out).objects
    assert {n: f.st for n, f in objects.items()} == chosen
    for n, f in objects.items():
        assert vq_codec.gpu_bytes(f) <= B.vq_field_bytes(4, f.st, len(f.slabs), VQSettings(codewords=256)), n
    ctx = headless_context()
    atlas = VQAtlas(ctx, objects)
    print(f"VQ atlas on the GPU: {atlas.gpu_bytes / 2**20:.2f} MiB")
    assert atlas.gpu_bytes <= B.atlas_bytes(groups) <= 3 * 2**20
    atlas.release()
    # what the resolution buys, against the exact image: the fence's wires seen from the
    # overview, drawn from the fields alone, compressed and uncompressed in the same budget
    s = C.view(fitted, "overview")
    gone = CB.without(s, "fence")
    truth = TruthRenderer()
    exact = detail.contrast(truth.render(s, *C.OVERVIEW), truth.render(gone, *C.OVERVIEW))
    index = [o.name for o in s.objects].index("fence")
    fence = truth.render_buffers(s, *C.OVERVIEW, outputs=("object",))["object"] == index
    thin = detail.thin_mask(fence)
    shown = {}
    plain_fields = bake_scene(plain_scene, ctx=ctx, uv=4, progress=False)
    for label, fields in (("vq", objects), ("uncompressed", plain_fields)):
        r = LightFieldRenderer(ctx, fields)
        r.options = LightFieldOptions(mesh_closeups=False, mesh_thin_parts=False)
        test = detail.contrast(r.render(s, *C.OVERVIEW), r.render(gone, *C.OVERVIEW))
        shown[label] = detail.thin_shown(test, exact, thin)[0]
        r.release()
    print(f"the fence's thin pixels shown of {int(thin.sum())}: {shown}")
    assert thin.sum() > 1000
    assert shown["vq"] >= 0.6 and shown["uncompressed"] < 0.3  # measured 0.748 and 0.094


def test_a_vq_budget_keeps_each_bake_within_what_it_can_hold(scene, monkeypatch):
    from lightslab.bake.vq_train import VQSettings

    monkeypatch.setattr(B, "VQ_RAW_MIB", 8)
    fitted, groups = B.fit_budget(scene, 1000, uv=8, vq=VQSettings())
    for g in groups:
        assert (
            B.field_bytes(g.uv, g.st, g.slabs)
            <= 8 * 2**20
            < B.field_bytes(g.uv, B.ST_LEVELS[B.ST_LEVELS.index(g.st) + 1], g.slabs)
        ), g.names
    with pytest.raises(LightslabError, match="--per-slab and --vq"):
        B.fit_budget(scene, 100, vq=VQSettings(), per_slab=True)


def test_bake_budget_per_slab_on_the_command_line(scene, tmp_path, capsys):
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.gl.context import headless_context
    from lightslab.render.field_atlas import FieldAtlas

    path = tmp_path / "scene.toml"
    two = dataclasses.replace(scene, objects=[o for o in scene.objects if o.name in ("fence", "bracket")])
    save_scene(two, path)
    out = tmp_path / "b.lsb"
    assert main(["bake", str(path), "-o", str(out), "--uv", "4", "--budget", "10", "--per-slab"]) == 0
    err = capsys.readouterr().err
    print(err)
    assert "fence" in err and "+x -x" in err and "of a 10 MiB budget" in err
    bundle = read_bundle(out)
    fitted = B.fit_budget(two, 10, uv=4, per_slab=True)[0]
    for o in fitted.objects:  # the bundle holds what the allocation chose, slab by slab
        f = bundle.objects[o.name]
        assert {k: f.st_of(k) for k in f.slabs} == o.bake.resolutions()
    assert any(bundle.objects[n].slab_st for n in ("fence", "bracket"))
    atlas = FieldAtlas(headless_context(), bundle.objects)
    assert atlas.gpu_bytes <= 10 * 2**20
    atlas.release()
    assert main(["bake", str(path), "-o", str(tmp_path / "x.lsb"), "--per-slab"]) == 2
    assert "--per-slab: only meaningful with --budget MiB" in capsys.readouterr().err
    own = dataclasses.replace(
        two,
        objects=[
            dataclasses.replace(o, bake=dataclasses.replace(o.bake, slab_st=(("+x", 16),)))
            for o in two.objects
        ],
    )
    save_scene(own, path)
    assert main(["bake", str(path), "-o", str(tmp_path / "x.lsb"), "--vq", "256"]) == 2
    err = capsys.readouterr().err
    assert "--vq: object 'fence' sets slab_st in [objects.bake]" in err and "(give --st N, or" in err
    assert main(["bake", str(path), "-o", str(tmp_path / "x.lsb"), "--vq", "256", "--budget", "10"]) == 2
    err = capsys.readouterr().err
    assert "sets slab_st in [objects.bake]" in err and "(remove slab_st)" in err and "--st" not in err
    assert not (tmp_path / "x.lsb").exists()


def test_at_equal_memory_the_budget_shows_more_of_the_wires(scene, ctx):
    """The close-up scene at uv 8, rendered from its fields alone (no meshes for close
    objects): the fence's thin pixels in the overview, and the overview's PSNR, for a
    uniform bake at st 64 and for ``--budget`` of the same GPU memory."""
    from lightslab.bake.baker import bake_scene
    from lightslab.bench import closeup as CB
    from lightslab.image import detail
    from lightslab.image.metrics import psnr
    from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
    from lightslab.render.truth import TruthRenderer

    small = C.view(_at(scene, uv=8), "overview")
    uniform = _at(small, st=64)
    fitted, groups = B.fit_budget(small, _uniform_mib(small, 64))
    print(B.budget_table(groups, _uniform_mib(small, 64)))
    truth = TruthRenderer()
    size = C.OVERVIEW
    gone = CB.without(small, "fence")
    exact = truth.render(small, *size)
    fence = truth.render_buffers(small, *size, outputs=("object",))["object"] == [
        o.name for o in small.objects
    ].index("fence")
    thin = detail.thin_mask(fence)
    exact_c = detail.contrast(exact, truth.render(gone, *size))
    shown, gpu = {}, {}
    for label, s in (("uniform", uniform), ("budget", fitted)):
        r = LightFieldRenderer(ctx, bake_scene(s, ctx=ctx, progress=False))
        r.options = LightFieldOptions(mesh_closeups=False)
        img = r.render(s, *size)
        test_c = detail.contrast(img, r.render(CB.without(s, "fence"), *size))
        shown[label] = (detail.thin_shown(test_c, exact_c, thin)[0], psnr(exact, img))
        gpu[label] = r.atlas.gpu_bytes / 2**20
        r.release()
    print({k: f"{a:.3f} of the thin pixels, {p:.2f} dB, {gpu[k]:.1f} MiB" for k, (a, p) in shown.items()})
    # measured on llvmpipe: 0.266 / 27.79 dB / 123.0 MiB uniform, 0.335 / 27.63 dB / 119.6 MiB
    # with the budget (the fence at st 96, the floor and the bracket at 32)
    assert gpu["budget"] <= gpu["uniform"]
    assert shown["budget"][0] >= shown["uniform"][0] + 0.04
    assert shown["budget"][1] >= shown["uniform"][1] - 0.3


def test_the_renderers_quick_thin_check_is_thin_resolution(scene):
    """``too_coarse_for_thin_parts`` (one opening per view, what the renderer asks once per
    mesh) says ``st < thin_resolution`` for every mesh and resolution."""
    seen = []
    for o in scene.objects:
        mesh = load_object_mesh(o)
        need = B.thin_resolution(mesh, range(6))
        seen.append((o.name, need))
        for st in (8, 16, 24, 32, 48, 64, 96, 128, 192, 256):
            assert B.too_coarse_for_thin_parts(mesh, range(6), st) == (st < need), (o.name, st)
    print(seen)
    assert dict(seen) == {"floor": 0, "chair": 128, "fence": 192, "gear": 16, "bracket": 64}


def _quad(texture: np.ndarray | None) -> ObjectMesh:
    """A unit square in the xy plane, its texture over it once."""

    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32)
    part = MeshPart(
        positions=pos,
        normals=np.tile(np.float32([0, 0, 1]), (4, 1)),
        uvs=None if texture is None else pos[:, :2].copy(),
        colors=np.ones((4, 3), dtype=np.float32),
        faces=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
        texture=texture,
    )
    return ObjectMesh(name="quad", parts=[part], bounds=np.array([[0, 0, 0], [1, 1, 0]], dtype=np.float64))


def test_texture_detail_asks_for_texels():
    """A checkerboard of 4-pixel squares over a 512² texture loses most of its detail below
    st 128 and none from 512 on; a smooth gradient loses little; no texture, nothing."""
    j, i = np.mgrid[0:512, 0:512]
    checker = np.repeat((((i // 4) + (j // 4)) % 2).astype(np.float32)[..., None], 3, axis=-1)
    gradient = np.repeat((i / 511.0).astype(np.float32)[..., None], 3, axis=-1)
    fine = B.texture_loss(_quad(checker), range(6))
    smooth = B.texture_loss(_quad(gradient), range(6))
    print(np.round(fine, 3), np.round(smooth, 3))
    assert np.all(np.diff(fine) <= 1e-12) and np.all(np.diff(smooth) <= 1e-12)
    at = B.ST_LEVELS.index
    assert fine[at(64)] > 0.5 and fine[at(384)] < fine[at(64)] / 2
    assert smooth[at(64)] < 0.05
    assert not B.texture_loss(_quad(None), range(6)).any()
