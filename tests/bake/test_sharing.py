"""Instances (bake/sharing.py, docs/SCENE.md §3 Bundles): objects of one mesh in uniform
colours share one white bake with a tint each, objects of one textured mesh in any albedo
one bake with the albedo at 1; the bundle stores each distinct field once; a colour change
is a tint change; a bake tinted renders as the coloured bake."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from lightslab.bake import baker, bundle
from lightslab.bake.baker import bake_object, bake_scene
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_read import check_bundle_against_scene, read_bundle
from lightslab.bake.cache import mesh_hashes, open_bundle
from lightslab.bake.fields import unorm
from lightslab.bake.sharing import (
    INSTANCES_FEATURE,
    TINTED_PREFIX,
    WHITE_PREFIX,
    bake_identity,
    object_identity,
    uniform_color,
)
from lightslab.bench.crowd_scene import CROWD_COLORS, crowd_scene
from lightslab.core.color import srgb_decode
from lightslab.core.errors import BundleError
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import BakeSettings, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.image.metrics import compare
from lightslab.render.lightfield import LightFieldRenderer

TINY = BakeSettings(uv=4, st=16)


def _objects_bytes(bundle: Path) -> int:
    return sum(p.stat().st_size for p in (bundle / "objects").iterdir())


def _distinct(fields) -> int:
    return len({tuple(id(sf.ambient) for sf in f.slabs.values()) for f in fields.values()})


def test_a_crowd_of_1000_bakes_and_stores_its_4_meshes_once(ctx, tmp_path, monkeypatch) -> None:
    crowd = crowd_scene(1000, 1, floor=False, bake=TINY)
    assert len(crowd.objects) == 1000
    assert len({o.albedo for o in crowd.objects}) == len(CROWD_COLORS) == 8
    baked = []
    real = baker.bake_object

    def counting(*a, **k):
        baked.append(a[1].name)
        return real(*a, **k)

    monkeypatch.setattr(baker, "bake_object", counting)
    fields = bake_scene(crowd, ctx=ctx, supersample=1, progress=False)
    assert len(baked) == 4 and _distinct(fields) == 4
    for o in crowd.objects:
        assert fields[o.name].tint == pytest.approx(o.albedo, abs=1e-6)
        assert fields[o.name].mesh_hash.startswith(WHITE_PREFIX)

    path = tmp_path / "crowd.lsb"
    written = []
    real_write = bundle.write_new_file
    monkeypatch.setattr(
        bundle, "write_new_file", lambda f, pieces: (written.append(f.name), real_write(f, pieces))
    )
    manifest = write_bundle(path, fields)
    assert len(written) == 5  # 4 containers, then the manifest
    containers = {e["file"] for e in manifest["objects"]}
    assert len(containers) == 4 and len(list((path / "objects").iterdir())) == 4
    assert INSTANCES_FEATURE in manifest["features"]
    # each distinct field once: the containers are those of the four meshes baked alone
    alone = crowd_scene(4, 1, floor=False, bake=TINY)
    alone_path = tmp_path / "alone.lsb"
    write_bundle(alone_path, bake_scene(alone, ctx=ctx, supersample=1, progress=False))
    assert _objects_bytes(path) == _objects_bytes(alone_path)
    total = _objects_bytes(path) + (path / "manifest.json").stat().st_size
    print(f"crowd bundle: {total:,} bytes, manifest {(path / 'manifest.json').stat().st_size:,}")

    back = open_bundle(path, crowd)
    assert _distinct(back.objects) == 4
    for o in crowd.objects:
        assert back.objects[o.name].tint == pytest.approx(o.albedo, abs=1e-6)
    a = back.objects[crowd.objects[0].name]
    b = back.objects[crowd.objects[4].name]  # same mesh, another colour
    assert all(a.slabs[k].geometry is b.slabs[k].geometry for k in a.slabs)


def _ball(albedo=(0.8, 0.3, 0.2), radius=0.35) -> ObjectDesc:
    return ObjectDesc(
        "ball",
        primitive=Primitive("sphere", {"radius": radius, "subdivisions": 2}),
        albedo=albedo,
        translation=(0.0, radius, 0.0),
        bake=TINY,
    )


def _scene(*objects: ObjectDesc) -> Scene:
    return Scene(
        camera=Camera(position=(0.0, 1.0, 2.2), target=(0.0, 0.3, 0.0), fov_y_deg=45.0),
        objects=list(objects),
        lights=[Light("key", position=(1.0, 2.0, 1.0), intensity=5.0)],
    )


def test_uniform_colour_detection(assets_dir: Path) -> None:
    ball = load_object_mesh(_ball())
    assert uniform_color(ball) == pytest.approx((0.8, 0.3, 0.2))
    duck = load_object_mesh(ObjectDesc("duck", mesh=assets_dir / "Duck.glb"))
    assert uniform_color(duck) is None  # textured
    assert bake_identity(duck).hash == duck.content_hash and bake_identity(duck).tint == (1.0, 1.0, 1.0)
    other = load_object_mesh(_ball(albedo=(0.1, 0.9, 0.1)))
    assert bake_identity(ball).hash == bake_identity(other).hash != ball.content_hash
    assert object_identity(_ball()) == bake_identity(ball)
    # a textured object: baked with its albedo at 1, the albedo its tint
    ducks = [
        ObjectDesc("duck", mesh=assets_dir / "Duck.glb", albedo=a) for a in ((0.2, 0.5, 0.9), (1.0, 1.0, 1.0))
    ]
    red, white = map(object_identity, ducks)
    assert red.hash == white.hash == TINTED_PREFIX + duck_white_hash(assets_dir)
    assert red.tint == (0.2, 0.5, 0.9) and white.tint == (1.0, 1.0, 1.0)
    assert red.mesh.content_hash == red.hash
    assert all(
        np.array_equal(p.colors, q.colors)
        for p, q in zip(red.mesh.parts, load_object_mesh(ducks[1]).parts, strict=True)
    )


def duck_white_hash(assets_dir: Path) -> str:
    return load_object_mesh(
        ObjectDesc("duck", mesh=assets_dir / "Duck.glb", albedo=(1.0, 1.0, 1.0))
    ).content_hash


def _coloured_bake(ctx, scene: Scene, ss: int) -> dict:
    """Every object baked with its own colour (tint 1), as bake_object does for any mesh."""
    return {o.name: bake_object(ctx, o, load_object_mesh(o), supersample=ss) for o in scene.objects}


def test_white_bake_tinted_equals_the_coloured_bake(ctx) -> None:
    """Decoded albedo x tint of the white bake = the coloured bake's albedo on every texel
    that holds a colour (hits and their dilation rings), to 16-bit steps; coverage and
    geometry identical. Supersampled: silhouettes average hits only."""
    scene = _scene(_ball())
    white = bake_scene(scene, ctx=ctx, supersample=2, progress=False)["ball"]
    coloured = _coloured_bake(ctx, scene, 2)["ball"]
    tint = np.asarray(white.tint, dtype=np.float64)
    assert tint == pytest.approx((0.8, 0.3, 0.2))
    worst = 0.0
    for k, sw in white.slabs.items():
        sc = coloured.slabs[k]
        assert np.array_equal(sw.geometry, sc.geometry)
        assert np.array_equal(sw.ambient[..., 3], sc.ambient[..., 3])
        held = np.any(sc.ambient[..., :3] > 0, axis=-1)
        assert held.any()
        a = srgb_decode(unorm(sw.ambient[..., :3]).astype(np.float64))[held] * tint
        b = srgb_decode(unorm(sc.ambient[..., :3]).astype(np.float64))[held]
        worst = max(worst, float(np.abs(a - b).max()))
    print(f"largest albedo difference: {worst:.2e}")
    assert worst <= 1e-4  # 16-bit sRGB steps near 0.8: ~1.5e-5


def test_light_field_renders_of_both_bakes_agree(ctx) -> None:
    """The same scene rendered from the white bake with tints and from coloured bakes."""
    bunny = ObjectDesc(
        "bunny",
        mesh=Path(__file__).parents[2] / "lightslab" / "assets" / "bunny.ply",
        albedo=(0.2, 0.5, 0.9),
        translation=(0.5, -0.2, 0.0),
        scale=4.0,
        bake=TINY,
    )
    scene = _scene(_floor(), _ball(), bunny)
    tinted = bake_scene(scene, ctx=ctx, supersample=2, progress=False)
    assert all(f.tint != (1.0, 1.0, 1.0) for f in tinted.values())
    # measured FLIP 0, no pixel off on llvmpipe (the demo at 640x360: FLIP 1.7e-5, 2 pixels
    # of 230,400, where an edge test falls the other way in another atlas layout)
    _renders_agree(ctx, scene, tinted, (64, 48))


def _floor() -> ObjectDesc:
    return ObjectDesc(
        "floor",
        primitive=Primitive("box", {"extents": [2.0, 0.1, 2.0]}),
        translation=(0, -0.05, 0),
        bake=TINY,
    )


def _renders_agree(ctx, scene: Scene, tinted: dict, size: tuple[int, int]) -> None:
    """The light-field image of ``scene`` from the ``tinted`` bake and from each object's bake
    in its own colour: FLIP at most 1e-3, at most 0.1 % of the pixels off by more than 0.01."""
    coloured = _coloured_bake(ctx, scene, 2)
    images = []
    for fields in (tinted, coloured):
        r = LightFieldRenderer(ctx, fields, scene)
        try:
            images.append(r.render(scene, *size))
        finally:
            r.release()
    m = compare(images[1], images[0])
    off = float(np.mean(np.abs(images[0] - images[1]).max(axis=-1) > 1e-2))
    print(f"tinted vs coloured: FLIP {m['flip']:.5f}, pixels off by > 0.01: {off:.4%}")
    assert m["flip"] <= 1e-3 and off <= 1e-3


def _ducks(assets_dir: Path, albedos) -> list[ObjectDesc]:
    return [
        ObjectDesc(
            f"duck_{i}",
            mesh=assets_dir / "Duck.glb",
            albedo=a,
            scale=0.004,
            translation=(0.5 * i - 0.5, 0.0, 0.0),
            bake=TINY,
        )  # fmt: skip
        for i, a in enumerate(albedos)
    ]


def test_textured_objects_in_any_albedo_share_one_bake(ctx, tmp_path, assets_dir, monkeypatch) -> None:
    """Three ducks in three albedos: one bake with the albedo at 1, one container; its
    decoded albedo x each tint is the bake of that duck's own albedo, to 16-bit steps."""
    ducks = _ducks(assets_dir, ((0.9, 0.4, 0.3), (0.2, 0.6, 0.9), (1.0, 1.0, 1.0)))
    scene = _scene(*ducks)
    baked = []
    real = baker.bake_object
    monkeypatch.setattr(baker, "bake_object", lambda *a, **k: (baked.append(a[1].name), real(*a, **k))[1])
    fields = bake_scene(scene, ctx=ctx, supersample=1, progress=False)
    monkeypatch.setattr(baker, "bake_object", real)
    assert baked == ["duck_0"] and _distinct(fields) == 1
    for o in ducks:
        assert fields[o.name].tint == o.albedo and fields[o.name].mesh_hash.startswith(TINTED_PREFIX)
    manifest = write_bundle(tmp_path / "d.lsb", fields)
    assert len({e["file"] for e in manifest["objects"]}) == 1 and INSTANCES_FEATURE in manifest["features"]
    back = open_bundle(tmp_path / "d.lsb", scene)
    assert [back.objects[o.name].tint for o in ducks] == [o.albedo for o in ducks]
    coloured = _coloured_bake(ctx, scene, 1)
    worst = 0.0
    for o in ducks:
        for k, sw in fields[o.name].slabs.items():
            sc = coloured[o.name].slabs[k]
            assert np.array_equal(sw.geometry, sc.geometry)
            held = np.any(sc.ambient[..., :3] > 0, axis=-1)
            a = srgb_decode(unorm(sw.ambient[..., :3]).astype(np.float64))[held] * np.asarray(o.albedo)
            b = srgb_decode(unorm(sc.ambient[..., :3]).astype(np.float64))[held]
            worst = max(worst, float(np.abs(a - b).max()))
    print(f"largest albedo difference: {worst:.2e}")
    assert worst <= 1e-4


def test_light_field_renders_of_textured_instances_agree(ctx, assets_dir) -> None:
    """Ducks in two albedos rendered from their shared bake with tints and from bakes of
    their own albedos."""
    scene = _scene(_floor(), *_ducks(assets_dir, ((0.9, 0.4, 0.3), (0.2, 0.6, 0.9))))
    tinted = bake_scene(scene, ctx=ctx, supersample=2, progress=False)
    assert all(sf.ambient is tinted["duck_1"].slabs[k].ambient for k, sf in tinted["duck_0"].slabs.items())
    _renders_agree(ctx, scene, tinted, (96, 72))


def test_a_colour_change_is_a_tint_change_not_a_bake(ctx, tmp_path, assets_dir) -> None:
    duck = ObjectDesc("duck", mesh=assets_dir / "Duck.glb", scale=0.004, bake=TINY)
    scene = _scene(_ball(), duck)
    path = tmp_path / "b.lsb"
    write_bundle(path, bake_scene(scene, ctx=ctx, supersample=1, progress=False))
    recoloured = scene.copy()
    recoloured.objects[0].albedo = (0.1, 0.9, 0.1)
    recoloured.objects[1].albedo = (0.5, 0.25, 1.0)
    b = open_bundle(path, recoloured)
    assert b.objects["ball"].tint == pytest.approx((0.1, 0.9, 0.1))
    assert b.objects["duck"].tint == (0.5, 0.25, 1.0)  # textured: its albedo is its tint too
    for other_mesh in (
        lambda s: s.objects.__setitem__(0, _ball(radius=0.3)),  # another geometry
        lambda s: s.objects.__setitem__(1, dataclasses.replace(s.objects[1], mesh=assets_dir / "fuze.obj")),
    ):
        other = scene.copy()
        other_mesh(other)
        with pytest.raises(BundleError, match="another mesh or albedo"):
            check_bundle_against_scene(read_bundle(path), other, mesh_hashes(other))


def test_geometry_is_shared_when_only_the_colours_differ(ctx, tmp_path) -> None:
    """A vertex-coloured mesh bakes its own ambient field (with its albedo at 1, the albedo
    its tint) but shares the geometry arrays of the uniform one of the same geometry."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    plain, painted = tmp_path / "plain.ply", tmp_path / "painted.ply"
    m.export(plain)
    colours = np.zeros((len(m.vertices), 4), dtype=np.uint8)
    colours[:, 0] = np.linspace(0, 255, len(m.vertices))
    colours[:, 1:] = 200
    trimesh.Trimesh(m.vertices, m.faces, vertex_colors=colours, process=False).export(painted)
    scene = _scene(ObjectDesc("plain", mesh=plain, bake=TINY), ObjectDesc("painted", mesh=painted, bake=TINY))
    a, b = load_object_mesh(scene.objects[0]), load_object_mesh(scene.objects[1])
    assert uniform_color(b) is None and np.array_equal(a.parts[0].positions, b.parts[0].positions)
    fields = bake_scene(scene, ctx=ctx, supersample=1, progress=False)
    fa, fb = fields["plain"], fields["painted"]
    assert fb.tint == pytest.approx((0.8, 0.8, 0.8)) and fa.tint == pytest.approx((0.8, 0.8, 0.8))
    assert fb.mesh_hash.startswith(TINTED_PREFIX) and fa.mesh_hash.startswith(WHITE_PREFIX)
    for k in fa.slabs:
        assert fa.slabs[k].geometry is fb.slabs[k].geometry
        assert fa.slabs[k].ambient is not fb.slabs[k].ambient


def test_the_bake_total_counts_the_distinct_bakes(tmp_path, capsys) -> None:
    """``lightslab bake``'s total line says how many distinct bakes its objects took."""
    from lightslab.bake.cluster import bake_bundle

    balls = [
        dataclasses.replace(_ball(albedo=c), name=f"ball_{i}")
        for i, c in enumerate(((0.8, 0.3, 0.2), (0.2, 0.3, 0.8), (0.8, 0.3, 0.2)))
    ]
    bake_bundle(_scene(*balls), tmp_path / "balls.lsb")
    total = next(x for x in capsys.readouterr().err.splitlines() if x.startswith("bake total:"))
    assert total.startswith("bake total: 3 baked in this process (1 distinct bake), 0 kept"), total


def test_a_bundle_without_tints_reads_as_tint_1(ctx, tmp_path) -> None:
    scene = _scene(_ball())
    path = tmp_path / "old.lsb"
    write_bundle(path, _coloured_bake(ctx, scene, 1))  # a bake from before tints
    manifest = json.loads((path / "manifest.json").read_text())
    for e in manifest["objects"]:
        del e["tint"]
    assert manifest["features"] == []
    (path / "manifest.json").write_text(json.dumps(manifest))
    b = open_bundle(path, scene)
    assert b.objects["ball"].tint == (1.0, 1.0, 1.0)


def test_a_tint_in_the_manifest_is_checked(ctx, tmp_path) -> None:
    scene = _scene(_ball())
    path = tmp_path / "t.lsb"
    write_bundle(path, bake_scene(scene, ctx=ctx, supersample=1, progress=False))
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["objects"][0]["tint"] = [1.0, -0.5, 1.0]
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="tint"):
        read_bundle(path)
