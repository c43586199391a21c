"""Vector quantisation of the light fields (bake/vq*.py, render/vq_atlas.py, shaders/lf_vq.glsl).

Small scene (a ball on a floor, uv 8, st 32) for the fast tests: encoder errors, bundle round
trip and refusals, the shader decode against the CPU decode and against the uncompressed
fields. The demo scene's figures (the issue's six numbers, frame time, training time) come
from ``bench/vq_bench.py``; ``test_demo_scene_figures`` (slow) runs it and checks them.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scenes import ball_on_floor

from lightslab.bake import vq, vq_codec, vq_io, vq_train
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_read import read_bundle
from lightslab.core import slab as S
from lightslab.core.errors import BundleError, LightslabError
from lightslab.core.packing import pack_rects
from lightslab.core.scene import Scene
from lightslab.gl.context import gl_limits
from lightslab.image.metrics import compare
from lightslab.render.lightfield import LightFieldRenderer

W, H = 160, 120


def small_scene() -> Scene:
    return ball_on_floor(spot=False)


SETTINGS = vq_train.VQSettings(
    codewords=2048, blocks_per_codeword=8.0, reference_distortion=0.0, sample=20_000, iterations=6
)


@pytest.fixture(scope="module")
def small(ctx):
    """(scene, plain fields, compressed fields) of the small scene."""
    from lightslab.bake.baker import bake_object
    from lightslab.core.mesh import load_object_mesh

    scene = small_scene()
    plain = {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=8, st=32, supersample=2) for o in scene.objects
    }
    return scene, plain, vq.compress_fields(plain, settings=SETTINGS)


# --------------------------------------------------------------------------- encoder


def test_patches_hold_the_next_blocks_first_texels(rng):
    a = rng.normal(size=(4, 4, 8, 8, 2)).astype(np.float32)
    p = vq_codec._patches(a, (2, 2, 2, 2))
    assert p.shape == (2, 2, 4, 4, 2, 2, 3, 3, 2)
    # block (bs=1, bt=2) of camera sample (3, 0): texels s 2..4, t 4..6
    np.testing.assert_array_equal(p[1, 0, 1, 2, 1, 0], a[3, 0, 2:5, 4:7])
    # the last block's overlap texel repeats the edge
    np.testing.assert_array_equal(p[0, 0, 3, 3, 0, 0, 2, 2], a[0, 0, 7, 7])
    w = vq_codec.texel_weights((1, 1, 4, 4)) ** 2
    assert w.shape == (5, 5) and np.isclose(w.sum(), 16.0)  # a block's worth of lookups


@pytest.mark.parametrize(
    "text,want", [("2x2x2x2", (2, 2, 2, 2)), ("1x1x4x4", (1, 1, 4, 4)), ((1, 2, 3, 4), (1, 2, 3, 4))]
)
def test_parse_block(text, want):
    assert vq_codec.parse_block(text) == want


@pytest.mark.parametrize("bad", ["2x2x2", "0x1x1x1", "9x1x1x1", "axbxcxd", (1, 1, 1, True)])
def test_parse_block_refuses(bad):
    with pytest.raises(LightslabError, match="--block"):
        vq_codec.parse_block(bad)


def test_settings_refuse_bad_codewords():
    with pytest.raises(LightslabError, match="--vq"):
        vq_train.VQSettings(codewords=70000)


def test_encoder_errors_are_small(small):
    """Decoded fields against the baked ones on hit rays: coverage, depth (focal-plane texels),
    normal angle, albedo. A uniform albedo is kept exactly, in exactly one codeword."""
    _, plain, comp = small
    for name in plain:
        f, c = plain[name], comp[name]
        cov_agree, dz, ang, alb = [], [], [], []
        for k, sf in f.slabs.items():
            c0, z0, o0, rgb0 = vq_codec.slab_channels(sf, f.box_half)
            c1, z1, o1, rgb1 = vq_codec.decode_channels(c, c.slabs[k])
            tau = vq_codec.tile_texels(f, k)[:, :, None, None]
            hit = c0 > 0.99
            cov_agree.append(np.mean((c0 > 0.5) == (c1 > 0.5)))
            dz.append((np.abs(z1 - z0) / tau)[hit])
            n0, n1 = S.oct_decode(o0[hit]), S.oct_decode(o1[hit])
            ang.append(np.degrees(np.arccos(np.clip(np.sum(n0 * n1, -1), -1, 1))))
            alb.append(np.abs(rgb1 - rgb0)[hit])
        dz, ang, alb = (np.concatenate(x) for x in (dz, ang, alb))
        print(
            f"{name}: {len(c.codebooks.geometry) - 1} geometry + {len(c.codebooks.ambient) - 1} ambient "
            f"codewords; coverage agreement {100 * np.mean(cov_agree):.2f}%, depth error mean "
            f"{dz.mean():.3f} / p99 {np.percentile(dz, 99):.2f} texels, normal mean {ang.mean():.2f}° / "
            f"p99 {np.percentile(ang, 99):.1f}°, albedo max {alb.max() * 65535:.1f}/65535"
        )
        # Measured on llvmpipe (Mesa 22.3.6), worst of ball and floor: coverage agreement 99.62 %,
        # depth error mean 0.045 / p99 0.31 texels, normal mean 1.26° / p99 6.5°; bounds ~1.35x
        # (disagreement, errors).
        assert np.mean(cov_agree) > 0.9949
        assert dz.mean() < 0.06 and np.percentile(dz, 99) < 0.42
        assert ang.mean() < 1.7 and np.percentile(ang, 99) < 8.8
        assert alb.max() == 0.0  # uniform albedo: the codeword is the baked 16-bit value
        assert len(c.codebooks.ambient) == 2  # the empty codeword 0 and the albedo's one


def test_identical_blocks_share_one_codeword(rng):
    """Blocks that are the same vector take one codeword, however many are allowed; blocks
    that store as the same codeword (here: a grid of 0.01) end up in one codeword too."""
    base = np.round(rng.normal(size=(5, 12)) * 100).astype(np.float32) / 100
    x = base[rng.integers(0, 5, 4000)]
    settings = vq_train.VQSettings(sample=1000, iterations=4)
    cent, assign = vq_train.kmeans(x, 64, settings, np.random.default_rng(1), lambda c: (c, c))
    assert len(cent) == 5
    np.testing.assert_array_equal(cent[assign], x)

    def grid(c):
        q = np.round(c * 100)
        return q, (q / 100).astype(np.float32)

    y = x + rng.uniform(-0.002, 0.002, x.shape).astype(np.float32)  # 4000 distinct vectors
    cent, assign = vq_train.kmeans(y, 64, settings, np.random.default_rng(1), grid)
    assert len(cent) == 5
    np.testing.assert_array_equal(grid(cent)[1][assign], x)
    # 40 variants of one ambient block a few float32 steps apart (a uniform albedo after float
    # rounding), as many codewords allowed as the ambient codebook has: one codeword, although
    # a float32 search may split the rows among the identical stored codewords.
    v = np.round(rng.uniform(0, 1, 75) * 100).astype(np.float32) / 100
    variants = v + rng.integers(-3, 4, (40, 75)).astype(np.float32) * np.float32(1e-7)
    z = variants[rng.integers(0, 40, 20000)]
    cent, assign = vq_train.kmeans(z, 1023, vq_train.VQSettings(), np.random.default_rng(1), grid)
    assert len(cent) == 1 and np.all(grid(cent)[1] == v)


def test_empty_blocks_cost_the_shared_code(small):
    _, plain, comp = small
    for name, c in comp.items():
        for k, s in c.slabs.items():
            cov = plain[name].slabs[k].ambient[..., 3]
            empty = ~vq_codec._patches(cov[..., None] > 0, c.block).reshape(*s.geometry_index.shape, -1).any(
                -1
            )
            assert np.all(s.geometry_index[empty] == 0) and np.all(s.geometry_index[~empty] > 0)
            assert np.all(s.depth_offset[empty] == 0) and np.all(s.depth_range[empty] == 0)
            assert s.depth_offset.max() < 1 << vq_codec.DEPTH_BITS and s.depth_range.max() < len(
                vq_codec.DEPTH_RANGES
            )


def test_identical_objects_share_one_compression(small):
    _, plain, _ = small
    ball = plain["ball"]
    twin = dataclasses.replace(ball, name="twin", slabs=dict(ball.slabs))  # as bake_scene shares
    out = vq.compress_fields({"ball": ball, "twin": twin}, settings=SETTINGS)
    assert out["twin"].codebooks is out["ball"].codebooks and out["twin"].name == "twin"


def test_depth_offsets_pack_exactly(rng):
    g = rng.integers(0, 3, (2, 3, 5, 7)).astype(np.uint16)
    d0 = np.where(g > 0, rng.integers(0, 256, g.shape), 0).astype(np.uint8)
    packed = vq_io._pack_offsets(d0, g)
    assert packed.shape == (np.count_nonzero(g),)
    np.testing.assert_array_equal(vq_io._unpack_offsets(packed, g), d0)
    # A ramp along t: the corner is predicted from zeros, the first row from its left
    # neighbour (a step of 3), every other block exactly.
    smooth = np.broadcast_to((np.arange(7) * 3 + 40).astype(np.uint8), (2, 3, 5, 7))
    res = vq_io._pack_offsets(smooth, np.ones_like(g)).astype(np.int8).reshape(smooth.shape)
    assert np.all(res[..., 0, 0] == 40) and np.all(res[..., 0, 1:] == 3) and np.all(res[..., 1:, :] == 0)


def test_raw_decode_is_the_bundle_layout(small):
    _, plain, comp = small
    f = vq_codec.decompress_object(comp["ball"])
    for k, s in f.slabs.items():
        a, g = plain["ball"].slabs[k].ambient, plain["ball"].slabs[k].geometry
        assert s.ambient.dtype == a.dtype and s.ambient.shape == a.shape
        assert s.geometry.dtype == g.dtype and s.geometry.shape == g.shape
        miss = s.ambient[..., 3] == 0
        assert np.all(s.geometry[miss][:, 0] == 65535) and np.all(s.geometry[miss][:, 3] == 0)
        hit = (a[..., 3] == 65535) & (s.ambient[..., 3] == 65535)
        # D recomputed from the decoded normal: close to the baked headlight term
        err = np.mean(np.abs(s.geometry[hit][:, 3].astype(float) - g[hit][:, 3]) / 65535)
        print(f"slab {k}: mean D error {err:.5f}")
        assert err < 0.013  # measured 0.0097 on every slab on llvmpipe (Mesa 22.3.6); bound ~1.35x


# --------------------------------------------------------------------------- bundle


def test_bundle_round_trip_and_sizes(tmp_path, small):
    _, plain, comp = small
    path = tmp_path / "vq.lsb"
    manifest = write_bundle(path, comp)
    assert manifest["features"] == ["vq"]
    b = read_bundle(path)
    for name, c in comp.items():
        got = b.objects[name]
        assert isinstance(got, vq_codec.CompressedFields)
        np.testing.assert_array_equal(got.codebooks.geometry, c.codebooks.geometry)
        np.testing.assert_array_equal(got.codebooks.ambient, c.codebooks.ambient)
        for k, s in c.slabs.items():
            for a in ("geometry_index", "ambient_index", "depth_offset", "depth_range"):
                np.testing.assert_array_equal(getattr(got.slabs[k], a), getattr(s, a))
        e = b.entry(name)
        raw, disk = plain[name].raw_bytes, e["file_bytes"]
        assert e["raw_bytes"] == raw and got.raw_bytes == raw
        print(
            f"{name}: raw {raw:,} B, GPU {c.gpu_bytes:,} B ({raw / c.gpu_bytes:.1f}:1), disk {disk:,} B ({raw / disk:.1f}:1)"
        )
        # measured on llvmpipe (Mesa 22.3.6): GPU 21.2:1 (ball) and 20.3:1 (floor), disk 64.9:1
        # and 123.2:1; bounds ~1.3x below the smaller
        assert raw / c.gpu_bytes > 15.5 and raw / disk > 50


def _edit(path, fn):
    m = json.loads((path / "manifest.json").read_text())
    fn(m)
    (path / "manifest.json").write_text(json.dumps(m))


def test_damaged_or_mismatched_codebooks_are_refused(tmp_path, small):
    _, _, comp = small
    path = tmp_path / "vq.lsb"
    write_bundle(path, {"ball": comp["ball"]})
    pristine = (path / "manifest.json").read_text()

    def entry(m):
        return m["objects"][0]

    cases = {
        "codebook count": (lambda m: entry(m)["vq"].update(geometry_codewords=3), "vq_geometry_codebook is"),
        "block": (lambda m: entry(m)["vq"].update(block=[2, 2, 2, 2]), "expected"),
        "no feature": (lambda m: m.update(features=[]), "'vq' is not listed"),
        "depth bits": (lambda m: entry(m)["vq"].update(depth_bits=8), "depth offsets of 8 bits"),
        "depth unit": (lambda m: entry(m)["vq"].update(depth_unit_texels=0.25), "in units of 0.25 texels"),
        "depth ranges": (lambda m: entry(m)["vq"].update(depth_ranges=[8, 16]), r"residual ranges \[8, 16\]"),
    }
    for label, (fn, msg) in cases.items():
        (path / "manifest.json").write_text(pristine)
        _edit(path, fn)
        with pytest.raises(BundleError, match=msg) as err:
            read_bundle(path)
        print(f"{label}: {err.value}")
    (path / "manifest.json").write_text(pristine)
    # A flipped byte in the stored codebook: caught by the component checksum.
    e = json.loads(pristine)["objects"][0]
    c = next(c for c in e["components"] if c["name"] == "vq_geometry_codebook")
    blob = bytearray((path / e["file"]).read_bytes())
    blob[c["offset"] + c["nbytes"] // 2] ^= 0x40
    (path / e["file"]).write_bytes(bytes(blob))
    with pytest.raises(BundleError, match="vq_geometry_codebook.*checksum mismatch"):
        read_bundle(path)


def test_indices_and_codebooks_that_disagree_are_refused(small):
    _, _, comp = small
    c = comp["ball"]
    comps = {(None, x.name): np.asarray(x.array) for x in vq_io.bundle_components(c)}
    assert all(x.slab is None for x in vq_io.bundle_components(c))
    entry = {"name": "ball", "mesh_hash": "h", "box_center": list(c.box_center), "box_half": list(c.box_half),
             "uv": c.uv, "st": c.st, "supersample": 2, "bake_seconds": 0.0,
             "slabs": [S_NAME(k) for k in sorted(c.slabs)], "vq": vq_io.vq_manifest_entry(c)}  # fmt: skip
    vq_io.fields_from_components(entry, comps, "ball")  # as written: fine
    k0 = (None, vq_io.C_GEOMETRY_INDEX)
    bad = dict(comps)
    g = bad[k0].copy()
    g.flat[np.argmax(g)] = len(c.codebooks.geometry)
    bad[k0] = g
    with pytest.raises(BundleError, match="geometry index .* codebook has"):
        vq_io.fields_from_components(entry, bad, "ball")
    bad = dict(comps)
    g = bad[k0].copy()
    g[g > 0] = 0  # fewer non-empty blocks than stored depth offsets
    bad[k0] = g
    with pytest.raises(BundleError, match="values for 0 non-empty blocks"):
        vq_io.fields_from_components(entry, bad, "ball")
    bad = dict(comps)
    book = bad[(None, vq_io.C_GEOMETRY_BOOK)].copy()
    book[:, 0] = 7  # the reserved empty codeword is no longer empty
    bad[(None, vq_io.C_GEOMETRY_BOOK)] = book
    with pytest.raises(BundleError, match="codeword 0"):
        vq_io.fields_from_components(entry, bad, "ball")


def S_NAME(k: int) -> str:
    from lightslab.core.scene import SLAB_NAMES

    return SLAB_NAMES[k]


# --------------------------------------------------------------------------- shader decode


def _render(ctx, fields, scene, **kw):
    r = LightFieldRenderer(ctx, fields, scene)
    try:
        return r.render(scene, W, H), r.atlas.gpu_bytes
    finally:
        r.release()


def test_shader_decode(gl_clean, small):
    """GPU decode against the CPU decode (rendered through the uncompressed atlas) and against
    the uncompressed fields: same image up to the overlap texels and the VQ error."""
    scene, plain, comp = small
    img_plain, gpu_plain = _render(gl_clean, plain, scene)
    img_cpu, _ = _render(gl_clean, {n: vq_codec.decompress_object(c) for n, c in comp.items()}, scene)
    img_gpu, gpu_vq = _render(gl_clean, comp, scene)
    m_cpu = compare(img_cpu, img_gpu)
    m_plain = compare(img_plain, img_gpu)
    print(
        f"GPU decode vs CPU decode: PSNR {m_cpu['psnr']:.2f} dB, FLIP {m_cpu['flip']:.4f}; vs uncompressed: "
        f"PSNR {m_plain['psnr']:.2f} dB, FLIP {m_plain['flip']:.4f}; GPU bytes {gpu_plain:,} -> {gpu_vq:,}"
    )
    # Measured on llvmpipe (Mesa 22.3.6): against the CPU decode (seams of the overlap texels)
    # 50.4 dB, FLIP 0.0026; against the uncompressed fields 38.7 dB, FLIP 0.0049; GPU bytes
    # 18.7:1. Bounds: 3 dB below, FLIP and bytes ~1.3x.
    assert m_cpu["psnr"] > 47.4 and m_cpu["flip"] < 0.0034
    assert m_plain["psnr"] > 35.7 and m_plain["flip"] < 0.0063
    assert gpu_vq * 14.5 < gpu_plain


def test_8_bit_ambient_codebooks_from_before_still_render(gl_clean, small, tmp_path):
    """A VQ bundle written before 16-bit ambient (uint8 ambient codebook) reads, and renders as
    its codebook converted to 16 bits exactly (× 257) does."""
    from lightslab.bake.fields import unorm

    scene, _, comp = small
    old = {}
    for name, c in comp.items():
        books = dataclasses.replace(
            c.codebooks, ambient=np.round(unorm(c.codebooks.ambient) * 255).astype(np.uint8)
        )
        old[name] = dataclasses.replace(c, codebooks=books)
    write_bundle(tmp_path / "old.lsb", old)
    back = read_bundle(tmp_path / "old.lsb").objects
    assert all(f.codebooks.ambient.dtype == np.uint8 for f in back.values())
    wide = {}
    for name, c in back.items():
        books = dataclasses.replace(c.codebooks, ambient=c.codebooks.ambient.astype(np.uint16) * 257)
        wide[name] = dataclasses.replace(c, codebooks=books)
    img_old, _ = _render(gl_clean, back, scene)
    img_wide, _ = _render(gl_clean, wide, scene)
    print(f"brightest value {img_old.max():.4f}")
    assert np.isfinite(img_old).all() and img_old.max() > 1.0  # lit: measured 1.41 (linear) on llvmpipe
    np.testing.assert_array_equal(img_old, img_wide)


def test_mixed_bundle_refused(gl_clean, small):
    scene, plain, comp = small
    with pytest.raises(BundleError, match="mixes vector-quantised objects"):
        LightFieldRenderer(gl_clean, {"ball": comp["ball"], "floor": plain["floor"]}, scene)


def test_atlas_layout_and_sharing(gl_clean, small):
    from lightslab.render.vq_atlas import VQAtlas

    _, _, comp = small
    twin = dataclasses.replace(comp["ball"], name="twin")
    atlas = VQAtlas(gl_clean, {**comp, "twin": twin})
    try:
        assert atlas.place("twin", 0) is atlas.place("ball", 0)
        per_object = sum(atlas.bytes_by_object[n] for n in comp)
        print(f"atlas {atlas.gpu_bytes:,} B allocated for {per_object:,} B of indices and codebooks")
        # measured 1.156x (packing slack) on the small scene; bound ~1.2x that
        assert per_object <= atlas.gpu_bytes <= 1.4 * per_object
        d = atlas.defines()
        assert (
            d["COMPRESSED"] == 1 and d["VQ_GEOMETRY_BITS"] + d["VQ_AMBIENT_BITS"] + vq_codec.DEPTH_BITS <= 32
        )
    finally:
        atlas.release()


def test_identical_parts_share_the_atlas_after_a_bundle_round_trip(gl_clean, small, tmp_path):
    """Read back from a bundle, two identical parts get the very same decoded arrays and
    codebooks, so the VQ atlas stores them once (it did not: every object decoded its own
    views, and the demo's atlas held 14 objects instead of 10, 15.3 MB instead of 14.1 MB)."""
    from lightslab.bake.bundle import write_bundle
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.render.vq_atlas import VQAtlas

    _, plain, _ = small
    ball = plain["ball"]
    twin = dataclasses.replace(ball, name="twin", slabs=dict(ball.slabs))
    write_bundle(tmp_path / "t.lsb", vq.compress_fields({"ball": ball, "twin": twin}, settings=SETTINGS))
    back = read_bundle(tmp_path / "t.lsb").objects
    assert back["twin"].codebooks is back["ball"].codebooks
    for k, s in back["ball"].slabs.items():
        assert back["twin"].slabs[k].depth_offset is s.depth_offset
    single = VQAtlas(gl_clean, {"ball": back["ball"]})
    both = VQAtlas(gl_clean, back)
    try:
        assert both.place("twin", 0) is both.place("ball", 0)
        assert both.gpu_bytes == single.gpu_bytes
    finally:
        single.release()
        both.release()


def test_vq_bench_reuses_codebooks_trained_in_the_run(gl_clean, small, tmp_path, monkeypatch):
    """``lightslab bench`` hands the VQ bench the codebooks its matrix trained: they are not
    trained again, their training time is the one reported, and fields of other objects are
    refused."""
    from types import SimpleNamespace

    from lightslab.bench import vq_bench

    scene, plain, comp = small
    bundle = SimpleNamespace(objects=dict(plain))  # run reads only the objects

    def trains(*a, **k):
        raise AssertionError("trained again")

    monkeypatch.setattr(vq, "compress_fields", trains)
    report = vq_bench.run(
        gl_clean, (scene, bundle), tmp_path, sizes=[(W, H)], frames=1, compressed=(comp, 12.5, 20.0)
    )
    assert report["totals"]["train_seconds"] == 12.5 and report["totals"]["train_cpu_seconds"] == 20.0
    print(f"GPU ratio {report['totals']['gpu_ratio']:.2f}")
    # measured 17.98 (the atlas's real allocation) on llvmpipe (Mesa 22.3.6); bound ~1.33x below
    assert report["totals"]["gpu_ratio"] > 13.5 and len(report["images"]) == len(vq_bench.POSES)
    with pytest.raises(ValueError, match="not the bundle's"):
        vq_bench.run(gl_clean, (scene, bundle), tmp_path, sizes=[(W, H)], frames=1, compressed=({}, 1.0, 1.0))


# --------------------------------------------------------------------------- the demo scene


@pytest.mark.slow
def test_demo_scene_figures(ctx, demo_bundle, tmp_path):
    """The issue's acceptance figures on the demo scene (minutes: trains every codebook)."""
    from lightslab.bench.vq_bench import run, write_report

    report = run(ctx, demo_bundle, tmp_path, sizes=[(640, 480)])
    write_report(report, tmp_path)
    print((tmp_path / "vq.md").read_text())
    t = report["totals"]
    assert t["gpu_ratio"] >= 25.0 and t["disk_ratio"] >= 100.0
    for row in report["images"]:
        assert row["psnr_drop_db"] <= 1.0 and row["flip_rise"] <= 0.01
    assert report["frame"]["ratio"] <= 1.5


# --------------------------------------------------------------------------- command line


def test_cli_bake_vq_then_render(tmp_path, capsys):
    """``lightslab bake --vq`` writes a compressed bundle and prints the Table 1 summary; the
    renderer takes the compressed bundle as any other."""
    from lightslab.cli import main
    from lightslab.core.scene_save import save_scene

    scene_path = tmp_path / "small.toml"
    save_scene(small_scene(), scene_path)
    out = tmp_path / "small.lsb"
    rc = main(
        [
            "bake",
            str(scene_path),
            "-o",
            str(out),
            "--uv",
            "6",
            "--st",
            "16",
            "--vq",
            "256",
            "--block",
            "1x1x4x4",
        ]
    )
    err = capsys.readouterr().err
    print(err[-900:])
    assert rc == 0
    assert "GPU bytes" in err and "disk bytes" in err and "total" in err
    # uniform colours are tints of white bakes (docs/SCENE.md §3, Instances)
    assert set(read_bundle(out).manifest["features"]) == {"vq", "instances"}
    png = tmp_path / "small.png"
    assert main(["render", str(scene_path), "--bundle", str(out), "--size", "80x60", "-o", str(png)]) == 0
    assert png.stat().st_size > 0
    assert main(["bake", str(scene_path), "-o", str(out), "--block", "2x2x2x2"]) == 2
    assert "--block: only meaningful with --vq" in capsys.readouterr().err
    assert main(["bake", str(scene_path), "-o", str(out), "--vq", "256", "--block", "3x3"]) == 2


def test_block_word_images_taller_than_wide_fit_their_layer(gl_clean):
    """Non-square blocks (--block 1x1x4x2) make word images taller than wide: the packer must
    pick square layers that hold their height too, not only their width."""
    limits = gl_limits(gl_clean)
    rects = [(256, 512)] * 6
    places, (w, h, layers) = pack_rects(rects, limits.max_texture_size, limits.max_array_layers)
    for (layer, x0, y0), (rw, rh) in zip(places, rects, strict=True):
        assert layer < layers and x0 + rw <= w and y0 + rh <= h, (layer, x0, y0, w, h)
