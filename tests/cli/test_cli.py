"""The command line (docs/SCENE.md §3): bad input is exit status 2 with one message naming the file
and key, nothing written; a real bake / render round trip works.

Every invalid scene of tests/core/test_scene.py's INVALID list goes through
``lightslab.cli.main(["render", ...])``; one run goes through the installed ``lightslab``
console script in a subprocess (the exit status a shell sees, and no traceback).
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import need
from scene_cases import BASE, INVALID, dump

from lightslab.cli import main

SIZE = "8x8"


def _render_truth(scene: Path, out: Path) -> int:
    return main(["render", str(scene), "-o", str(out), "--renderer", "truth", "--size", SIZE])


@pytest.fixture
def scene_dir(tmp_path: Path) -> Path:
    (tmp_path / "mesh.ply").write_bytes(b"not read by the loader, only checked to exist")
    return tmp_path


@pytest.mark.parametrize("case", INVALID, ids=[c[0] for c in INVALID])
def test_invalid_scene_exit_status_2(scene_dir: Path, capsys, case) -> None:
    """Exit status 2; stderr says "lightslab: error: FILE: KEY: ..." with the expectation; no
    output file (nor a temporary one) appears."""
    _, mutations, key, expected = case
    d = copy.deepcopy(BASE)
    for m in mutations:
        m(d)
    path = scene_dir / "scene.toml"
    path.write_text(dump(d))
    out_dir = scene_dir / "out"
    out_dir.mkdir()
    out = out_dir / "image.png"
    rc = _render_truth(path, out)
    err = capsys.readouterr().err
    print(f"exit {rc}: {err.strip()}")
    assert rc == 2
    assert f"lightslab: error: {path.resolve()}: {key}: " in err
    assert expected in err
    assert "Traceback" not in err
    assert list(out_dir.iterdir()) == []


def test_missing_and_unreadable_scene_files(tmp_path: Path, capsys) -> None:
    """A scene that does not exist, a folder, and a file that is not UTF-8: status 2 naming it."""
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00garbage")
    for name in ("absent.toml", "folder.toml", "binary.toml"):
        path = tmp_path / name
        out = tmp_path / f"{name}.png"
        rc = _render_truth(path, out)
        err = capsys.readouterr().err
        print(f"{name}: exit {rc}: {err.strip()}")
        assert rc == 2 and str(path.resolve()) in err and "Traceback" not in err
        assert not out.exists()


def test_bad_arguments_exit_status_2(scene_dir: Path, capsys) -> None:
    """argparse's own refusals (a bad --size, an unknown renderer) are status 2 as well."""
    path = scene_dir / "scene.toml"
    path.write_text(dump(BASE))
    for argv in (["render", str(path), "-o", "x.png", "--size", "0x7"],
                 ["render", str(path), "-o", "x.png", "--renderer", "pathtracer"],
                 ["render", str(path), "-o", "x.png", "--field-map-mib", "0"],
                 ["render", str(path), "-o", "x.png", "--time", "nan"],
                 ["bake", str(path), "--uv", "-3"]):  # fmt: skip
        rc = main(argv)
        err = capsys.readouterr().err
        print(f"{argv[2:]}: exit {rc}: {err.strip().splitlines()[-1]}")
        assert rc == 2 and "Traceback" not in err


def test_a_bundle_that_cannot_be_written_there_is_refused(scene_dir: Path, capsys) -> None:
    """``lightslab bake -o`` (or ``bench --out``) into a path under a file (no folder can be
    made there), or with ``--objects`` naming no object: status 2 and the path or the flag
    named, no traceback, nothing left beside the file."""
    path = scene_dir / "scene.toml"
    path.write_text(
        "[ambient]\ncolor = [1.0, 1.0, 1.0]\nintensity = 0.2\n"
        "[camera]\nposition = [0.0, 1.0, 3.0]\ntarget = [0.0, 0.0, 0.0]\nfov_y_deg = 45.0\n"
        '[[objects]]\nname = "ball"\nprimitive = { type = "sphere", radius = 0.5 }\n'
    )
    blocker = scene_dir / "a_file"
    blocker.write_text("not a folder")
    for argv, said in (
        (["bake", str(path), "-o", str(blocker / "x.lsb")], f"{blocker / 'x.lsb'}: cannot write the bundle there (Not a directory"),
        (["bake", str(path), "-o", str(scene_dir / "y.lsb"), "--objects", ","], "--objects: no names given (objects: ball)"),
        (["bench", "--quick", "--out", str(blocker / "results")], f"--out {blocker / 'results'}: cannot make the folder there"),
    ):  # fmt: skip
        rc = main(argv)
        err = capsys.readouterr().err
        print(f"{argv[2:]}: exit {rc}: {err.strip().splitlines()[-1]}")
        assert rc == 2 and said in err and "Traceback" not in err
    assert sorted(p.name for p in scene_dir.iterdir()) == ["a_file", "mesh.ply", "scene.toml"]


def test_console_script_subprocess(scene_dir: Path) -> None:
    """The installed ``lightslab`` command on an invalid scene: the shell sees exit status 2,
    the message on stderr, no traceback, no image."""
    exe = Path(sys.executable).with_name("lightslab")
    if not exe.is_file():
        need("the lightslab console script", f"no {exe} (install the package: pip install -e .)")
    d = copy.deepcopy(BASE)
    d["lights"][0]["intensity"] = -1.0
    path = scene_dir / "scene.toml"
    path.write_text(dump(d))
    out = scene_dir / "image.png"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    proc = subprocess.run(
        [str(exe), "render", str(path), "-o", str(out), "--renderer", "truth", "--size", SIZE],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    print(f"exit {proc.returncode}: {proc.stderr.strip()}")
    assert proc.returncode == 2
    assert f"{path.resolve()}: lights[0].intensity: " in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not out.exists()


# --------------------------------------------------------------------------- bake and render

TINY = {
    "background": [0.05, 0.05, 0.08],
    "camera": {"position": [0.0, 1.2, 2.6], "target": [0.0, 0.3, 0.0], "fov_y_deg": 45.0},
    "ambient": {"color": [1.0, 1.0, 1.0], "intensity": 0.2},
    "objects": [
        {"name": "floor", "primitive": {"type": "box", "extents": [2.0, 0.1, 2.0]}, "translation": [0.0, -0.05, 0.0]},
        {"name": "ball", "primitive": {"type": "sphere", "radius": 0.35}, "translation": [0.0, 0.35, 0.0],
         "albedo": [0.8, 0.3, 0.2]},
    ],
    "lights": [{"name": "key", "type": "point", "position": [1.0, 2.0, 1.0], "color": [1.0, 1.0, 1.0],
                "intensity": 5.0}],
}  # fmt: skip


@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory, ctx) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("cli")
    scene = root / "tiny.toml"
    scene.write_text(dump(TINY))
    bundle = root / "tiny.lsb"
    rc = main(["bake", str(scene), "-o", str(bundle), "--uv", "8", "--st", "32"])
    assert rc == 0 and (bundle / "manifest.json").is_file()
    return scene, bundle


def test_bake_render_round_trip(tiny_bundle, tmp_path: Path) -> None:
    """bake -> render --bundle (light field) and render --renderer truth, 64x48 float images
    close to each other; the PNG output is the light-field image too."""
    from lightslab.image.imageio import read_png8, to_png8
    from lightslab.image.metrics import compare

    scene, bundle = tiny_bundle
    lf, exact, png = tmp_path / "lf.npy", tmp_path / "exact.npy", tmp_path / "lf.png"
    assert main(["render", str(scene), "-o", str(lf), "--bundle", str(bundle), "--size", "64x48"]) == 0
    assert main(["render", str(scene), "-o", str(exact), "--renderer", "truth", "--size", "64x48"]) == 0
    assert main(["render", str(scene), "-o", str(png), "--bundle", str(bundle), "--size", "64x48"]) == 0
    a, b = np.load(exact), np.load(lf)
    m = compare(a, b)
    print(f"round trip: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}; PNG {png.stat().st_size} bytes")
    assert a.shape == b.shape == (48, 64, 3)
    assert m["psnr"] >= 30.6 and m["flip"] <= 0.029  # measured 32.16 dB, 0.0228 on llvmpipe
    assert np.array_equal(read_png8(png), to_png8(b))


def test_bake_unknown_objects_exit_status_2(tiny_bundle, tmp_path: Path, capsys) -> None:
    """--objects naming an object the scene lacks: status 2 naming it (and the scene), no bundle."""
    scene, _ = tiny_bundle
    out = tmp_path / "new.lsb"
    rc = main(["bake", str(scene), "-o", str(out), "--objects", "ball,ghost"])
    err = capsys.readouterr().err
    print(f"exit {rc}: {err.strip()}")
    assert rc == 2 and "ghost" in err and str(scene) in err and "Traceback" not in err
    assert not out.exists()


def test_render_with_a_bundle_of_another_scene(tiny_bundle, tmp_path: Path, capsys) -> None:
    """A scene whose object the bundle does not hold, and one whose object was baked from
    another mesh: status 2 naming the object, no image."""
    _, bundle = tiny_bundle
    for label, change in (
        ("renamed", ("name", "globe")),
        ("other mesh", ("primitive", {"type": "sphere", "radius": 0.3})),
    ):
        d = copy.deepcopy(TINY)
        d["objects"][1][change[0]] = change[1]
        scene = tmp_path / f"{label.replace(' ', '_')}.toml"
        scene.write_text(dump(d))
        out = tmp_path / f"{label.replace(' ', '_')}.png"
        rc = main(["render", str(scene), "-o", str(out), "--bundle", str(bundle), "--size", SIZE])
        err = capsys.readouterr().err
        print(f"{label}: exit {rc}: {err.strip()}")
        assert rc == 2 and ("globe" in err or "ball" in err) and str(bundle) in err
        assert "Traceback" not in err and not out.exists()


def test_no_mesh_closeups_draws_every_object_from_its_fields(tiny_bundle, tmp_path: Path) -> None:
    """--debug mesh tints the pixels of objects drawn as meshes (the floor, seen from close, is
    one); with --no-mesh-closeups none is, and the image is the plain field render's."""
    scene, bundle = tiny_bundle
    out = {}
    for label, extra in (
        ("marked", ["--debug", "mesh"]),
        ("field_marked", ["--debug", "mesh", "--no-mesh-closeups"]),
        ("field", ["--no-mesh-closeups"]),
        ("default", []),
    ):
        path = tmp_path / f"{label}.npy"
        argv = ["render", str(scene), "-o", str(path), "--bundle", str(bundle), "--size", "160x120", *extra]
        assert main(argv) == 0
        out[label] = np.load(path)
    assert np.array_equal(out["field_marked"], out["field"])
    tinted = np.any(np.abs(out["marked"] - out["default"]) > 1e-3, axis=-1)
    print(f"{tinted.mean():.3f} of the pixels drawn as meshes")
    assert tinted.mean() > 0.1


def _cli_and_direct(scene, bundle, tmp_path: Path, size: str, variants: dict, options):
    """Each variant's image through ``lightslab render`` (label -> extra flags), and the image
    that ``options`` give when rendered directly from the bundle."""
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.scene_load import load_scene
    from lightslab.gl.context import headless_context
    from lightslab.render.lightfield import LightFieldRenderer

    out = {}
    for label, extra in variants.items():
        npy = tmp_path / f"{label}.npy"
        argv = ["render", str(scene), "-o", str(npy), "--bundle", str(bundle), "--size", size, *extra]
        assert main(argv) == 0
        out[label] = np.load(npy)
    w, h = (int(x) for x in size.split("x"))
    r = LightFieldRenderer(headless_context(), read_bundle(bundle), options=options)
    try:
        direct = r.render(load_scene(scene), w, h)
    finally:
        r.release()
    return out, direct


def test_no_mesh_shadows_renders_the_fields_shadows(tiny_bundle, tmp_path: Path) -> None:
    """--no-mesh-shadows gives the image of LightFieldOptions(mesh_shadows=False): the objects
    drawn as meshes cast through their fields; the ball, seen from near, casts from its mesh
    by default, so the two images differ in its shadow."""
    from lightslab.render.lightfield import LightFieldOptions

    scene, bundle = tiny_bundle
    out, direct = _cli_and_direct(
        scene, bundle, tmp_path, "160x120", {"maps": [], "fields": ["--no-mesh-shadows"]},
        LightFieldOptions(mesh_shadows=False),
    )  # fmt: skip
    changed = np.any(np.abs(out["maps"] - out["fields"]) > 1e-3, axis=-1).mean()
    print(f"{changed:.4f} of the pixels change with the mesh shadows")
    assert np.abs(out["fields"] - direct).max() < 1e-6
    assert changed > 0.001


def test_field_maps_switch_the_shadows_between_objects(tiny_bundle, tmp_path: Path) -> None:
    """--field-maps on gives the image of LightFieldOptions(field_maps="on"): the shadows
    between objects through the lights' maps of the fields, which differ from the default's
    volumes (the tiny scene is below the automatic crossover) where the shadows fall;
    --field-maps off is the default here; --field-map-mib gives ``field_map_mib``'s image."""
    from lightslab.render.lightfield import LightFieldOptions

    scene, bundle = tiny_bundle
    out, direct = _cli_and_direct(
        scene, bundle, tmp_path, "160x120",
        {"default": [], "on": ["--field-maps", "on"], "off": ["--field-maps", "off"]},
        LightFieldOptions(field_maps="on"),
    )  # fmt: skip
    changed = np.any(np.abs(out["on"] - out["default"]) > 1e-3, axis=-1).mean()
    print(f"{changed:.4f} of the pixels change with the field maps")
    assert np.abs(out["on"] - direct).max() < 1e-6
    assert np.array_equal(out["off"], out["default"])
    assert changed > 0.001
    # --field-map-mib: the maps' faces shrink to the cap's 64 rows of texels
    capped, direct = _cli_and_direct(
        scene, bundle, tmp_path, "160x120", {"capped": ["--field-maps", "on", "--field-map-mib", "2"]},
        LightFieldOptions(field_maps="on", field_map_mib=2),
    )  # fmt: skip
    assert np.abs(capped["capped"] - direct).max() < 1e-6
    assert not np.array_equal(capped["capped"], out["on"])


def test_a_new_uniform_colour_needs_no_new_bake(tiny_bundle, tmp_path: Path) -> None:
    """The ball's fields are baked white with its colour as a tint (docs/SCENE.md §3,
    Instances): the same bundle renders it in another colour as a bake of that colour does."""
    _, bundle = tiny_bundle
    d = copy.deepcopy(TINY)
    d["objects"][1]["albedo"] = [0.1, 0.9, 0.1]
    scene = tmp_path / "green.toml"
    scene.write_text(dump(d))
    reused, fresh = tmp_path / "reused.npy", tmp_path / "fresh.npy"
    assert main(["render", str(scene), "-o", str(reused), "--bundle", str(bundle), "--size", SIZE]) == 0
    own = tmp_path / "green.lsb"
    assert main(["bake", str(scene), "-o", str(own), "--uv", "8", "--st", "32"]) == 0
    assert main(["render", str(scene), "-o", str(fresh), "--bundle", str(own), "--size", SIZE]) == 0
    a, b = np.load(reused), np.load(fresh)
    print(f"max difference {np.abs(a - b).max():.2e}")
    assert np.abs(a - b).max() < 1e-3
    green = a[..., 1] > 2 * a[..., 0] + 0.05
    assert green.sum() > 0.05 * green.size  # the ball is green, not the bundle's red


def test_a_cached_bake_with_8_bit_ambient_is_baked_again(tiny_bundle, tmp_path: Path, monkeypatch, capsys):
    """The cache holds a bake from before 16-bit ambient fields: rendering without --bundle
    says so and bakes again (a bundle named with --bundle is used as it is)."""
    import dataclasses

    from lightslab.bake.bundle import write_bundle
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.bake.cache import default_bundle_path
    from lightslab.bake.fields import unorm

    scene, bundle = tiny_bundle
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    old = {}
    for name, f in read_bundle(bundle).objects.items():
        slabs = {
            k: dataclasses.replace(sf, ambient=np.round(unorm(sf.ambient) * 255).astype(np.uint8))
            for k, sf in f.slabs.items()
        }
        old[name] = dataclasses.replace(f, slabs=slabs)
    cache = default_bundle_path(str(scene))
    write_bundle(cache, old)
    out = tmp_path / "a.npy"
    assert main(["render", str(scene), "-o", str(out), "--size", SIZE, "--bundle", str(cache)]) == 0
    assert "baking" not in capsys.readouterr().err
    assert main(["render", str(scene), "-o", str(out), "--size", SIZE]) == 0
    err = capsys.readouterr().err
    assert "the cached bake has 8-bit ambient fields" in err and "baking" in err
    for f in read_bundle(cache).objects.values():
        assert all(sf.ambient.dtype == np.uint16 for sf in f.slabs.values())
    assert main(["render", str(scene), "-o", str(out), "--size", SIZE]) == 0
    assert "using the cached bake" in capsys.readouterr().err


def test_bake_zstd_renders_as_the_raw_bundle(tiny_bundle, tmp_path: Path) -> None:
    """--zstd: every slab component is zstd on disk, the bundle is smaller and renders the
    same image as the raw one."""
    import json

    scene, raw = tiny_bundle
    packed = tmp_path / "tiny-z.lsb"
    assert main(["bake", str(scene), "-o", str(packed), "--uv", "8", "--st", "32", "--zstd"]) == 0
    entries = json.loads((packed / "manifest.json").read_text())["objects"]
    assert all(c["encoding"] == "zstd" for e in entries for c in e["components"])

    def size(p: Path) -> int:
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())

    print(f"tiny bundle: raw {size(raw):,} bytes, zstd {size(packed):,}")
    assert size(packed) < size(raw)
    a, b = tmp_path / "raw.npy", tmp_path / "z.npy"
    assert main(["render", str(scene), "-o", str(a), "--bundle", str(raw), "--size", "64x48"]) == 0
    assert main(["render", str(scene), "-o", str(b), "--bundle", str(packed), "--size", "64x48"]) == 0
    np.testing.assert_array_equal(np.load(a), np.load(b))


def test_no_mesh_thin_parts_leaves_far_wires_to_their_fields(tmp_path: Path) -> None:
    """A fence of 3 mm wires seen from afar, baked at st 64 (its wires need 192): by default it
    is drawn from its mesh; --no-mesh-thin-parts gives the image of
    LightFieldOptions(mesh_thin_parts=False), the wires from the field, and --debug mesh
    shows which pixels the mesh drew."""
    import dataclasses

    from lightslab.bench import closeup_scenes as C
    from lightslab.core.scene import Camera
    from lightslab.core.scene_save import save_scene
    from lightslab.render.lightfield import LightFieldOptions

    base = C.closeup_scene(tmp_path / "meshes")
    far = Camera(position=(0.35, 3.0, 8.0), target=(0.35, 0.3, -0.55), fov_y_deg=30.0)
    scene = dataclasses.replace(
        base, objects=[o for o in base.objects if o.name in ("floor", "fence")], camera=far
    )
    path, bundle = tmp_path / "fence.toml", tmp_path / "fence.lsb"
    save_scene(scene, path)
    assert main(["bake", str(path), "-o", str(bundle), "--uv", "4", "--st", "64"]) == 0
    variants = {"default": [], "fields": ["--no-mesh-thin-parts"], "marked": ["--debug", "mesh"]}
    out, direct = _cli_and_direct(
        path, bundle, tmp_path, "320x240", variants, LightFieldOptions(mesh_thin_parts=False)
    )
    assert np.abs(out["fields"] - direct).max() < 1e-6
    changed = np.any(np.abs(out["default"] - out["fields"]) > 1e-3, axis=-1).mean()
    tinted = np.any(np.abs(out["marked"] - out["default"]) > 1e-3, axis=-1).mean()
    print(f"{changed:.4f} of the pixels change, {tinted:.4f} drawn as meshes (the fence, the near floor)")
    assert changed > 0.002 and tinted > 0.002
