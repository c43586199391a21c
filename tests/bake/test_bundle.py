"""The bundle format (bake/bundle.py): round trips, every refusal, atomic writes and updates."""

from __future__ import annotations

import json
import mmap
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hst
from scenes import make_fields

from lightslab.bake import bundle as bundle_mod
from lightslab.bake import bundle_read as bundle_read_mod
from lightslab.bake.bundle import (
    FORMAT_VERSION,
    MANIFEST,
    Component,
    update_bundle,
    write_bundle,
)
from lightslab.bake.bundle_read import bundle_summary, check_bundle_against_scene, read_bundle
from lightslab.bake.fields import ObjectFields
from lightslab.core.errors import BundleError
from lightslab.core.scene import SLAB_NAMES, BakeSettings, ObjectDesc, Scene


def assert_fields_equal(a: ObjectFields, b: ObjectFields) -> None:
    assert a.name == b.name and a.mesh_hash == b.mesh_hash
    assert (a.uv, a.st, a.supersample, a.bake_seconds) == (
        b.uv,
        b.st,
        b.supersample,
        b.bake_seconds,
    )
    np.testing.assert_array_equal(a.box_center, b.box_center)
    np.testing.assert_array_equal(a.box_half, b.box_half)
    assert sorted(a.slabs) == sorted(b.slabs)
    for k in a.slabs:
        assert a.slabs[k].slab == b.slabs[k].slab == k
        for comp in ("ambient", "geometry"):
            x, y = getattr(a.slabs[k], comp), getattr(b.slabs[k], comp)
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)


def two_objects() -> dict[str, ObjectFields]:
    return {
        "bunny": make_fields("bunny", 1),
        "duck": make_fields("duck", 2, uv=2, st=5, slabs=(2, 3, 5)),
    }


def container(path: Path, name: str) -> Path:
    entry = next(e for e in json.loads((path / MANIFEST).read_text())["objects"] if e["name"] == name)
    return path / entry["file"]


def edit_manifest(path: Path, edit) -> None:
    m = json.loads((path / MANIFEST).read_text())
    edit(m)
    (path / MANIFEST).write_text(json.dumps(m))


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under root (relative path -> bytes), hidden ones included."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def mapped(a: np.ndarray) -> bool:
    """Whether an array's memory is a file mapping (frombuffer keeps a memoryview of it)."""
    while isinstance(a, np.ndarray):
        a = a.base
    if isinstance(a, memoryview):
        a = a.obj
    return isinstance(a, mmap.mmap)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("encoding", ["raw", "zstd"])
def test_round_trip(tmp_path, encoding):
    fields = two_objects()
    path = tmp_path / "scene.lsb"
    manifest = write_bundle(path, fields, encoding=encoding)
    assert manifest["version"] == FORMAT_VERSION
    b = read_bundle(path)
    assert list(b.objects) == ["bunny", "duck"]
    for name in fields:
        assert_fields_equal(fields[name], b.objects[name])
    amb = b.objects["bunny"].slabs[0].ambient
    assert not amb.flags.writeable
    assert mapped(amb) == (encoding == "raw")  # raw: no copy, straight from the mmap
    rows = bundle_summary(b)
    print(encoding, [(r["object"], r["rays"], r["raw_bytes"], r["disk_bytes"]) for r in rows])
    assert [r["rays"] for r in rows] == [3 * 3 * 3 * 4 * 4, 3 * 2 * 2 * 5 * 5]
    assert [r["raw_bytes"] for r in rows] == [f.raw_bytes for f in fields.values()]
    for r in rows:
        assert r["disk_bytes"] == container(path, r["object"]).stat().st_size
        if encoding == "raw":  # header + alignment only
            assert r["raw_bytes"] < r["disk_bytes"] <= r["raw_bytes"] + 64 * 7
    # The file offsets are 64-byte aligned, so the mapped arrays are too.
    for comps in b.components.values():
        for a in comps.values():
            if mapped(a):
                assert a.ctypes.data % 64 == 0


def test_zstd_compresses_redundant_fields(tmp_path):
    f = make_fields("floor", 0, uv=4, st=16)
    for s in f.slabs.values():  # mostly missed rays, as in a real bake
        s.ambient[...] = 0
        s.geometry[...] = (65535, 32768, 32768, 0)
    write_bundle(tmp_path / "a.lsb", {"floor": f}, encoding="zstd")
    row = bundle_summary(read_bundle(tmp_path / "a.lsb"))[0]
    ratio = row["raw_bytes"] / row["disk_bytes"]
    print(f"zstd ratio on uniform fields: {ratio:.1f}:1")
    assert ratio > 20


def test_extra_components_round_trip(tmp_path):
    """Per-object and per-slab arrays beyond the slab fields (a future VQ codebook/indices)."""
    f = make_fields("bunny", 3)
    rng = np.random.default_rng(7)
    codebook = rng.normal(size=(16, 80)).astype(np.float32)
    indices = rng.integers(0, 16, size=(2, 2, 2, 2), dtype=np.uint16)
    extras = {
        "bunny": [
            Component("codebook", codebook, None, "zstd"),
            Component("indices", indices, 4, "raw"),
        ]
    }
    write_bundle(tmp_path / "a.lsb", {"bunny": f}, extra_components=extras)
    b = read_bundle(tmp_path / "a.lsb")
    np.testing.assert_array_equal(b.components["bunny"][(None, "codebook")], codebook)
    np.testing.assert_array_equal(b.components["bunny"][("+z", "indices")], indices)
    assert_fields_equal(f, b.objects["bunny"])
    layout = b.entry("bunny")["components"]
    print([(c["slab"], c["name"], c["dtype"], c["encoding"]) for c in layout])
    assert {(c["name"], c["dtype"]) for c in layout} >= {("codebook", "<f4"), ("indices", "<u2")}


def test_read_subset_of_objects(tmp_path):
    write_bundle(tmp_path / "a.lsb", two_objects())
    b = read_bundle(tmp_path / "a.lsb", objects=["duck"])
    assert list(b.objects) == ["duck"]
    with pytest.raises(BundleError, match=r"object 'cow' is not in the bundle \(it holds bunny"):
        read_bundle(tmp_path / "a.lsb", objects=["cow"])


def test_bundles_with_8_bit_ambient_still_read(tmp_path):
    """Bundles baked before 16-bit ambient hold uint8 there (same meaning: ``unorm``)."""
    old = {"bunny": make_fields("bunny", 1, ambient=np.uint8), "duck": make_fields("duck", 2)}
    write_bundle(tmp_path / "a.lsb", old)
    b = read_bundle(tmp_path / "a.lsb", verify=True)
    for name, f in old.items():
        for k, sf in f.slabs.items():
            got = b.objects[name].slabs[k].ambient
            assert got.dtype == sf.ambient.dtype and np.array_equal(got, sf.ambient)
    assert b.entry("bunny")["raw_bytes"] == old["bunny"].ray_count * 12
    assert b.entry("duck")["raw_bytes"] == old["duck"].ray_count * 16
    mixed = make_fields("bunny", 1)
    mixed.slabs[1].ambient = make_fields("bunny", 1, ambient=np.uint8).slabs[1].ambient
    with pytest.raises(ValueError, match=r"ambient arrays mix dtypes \['<u2', '\|u1'\]"):
        write_bundle(tmp_path / "b.lsb", {"bunny": mixed})


def test_invalid_fields_are_a_bug_not_a_bundle(tmp_path):
    f = make_fields("bunny", 1)
    f.slabs[0].geometry = f.slabs[0].geometry.astype(np.uint8)
    with pytest.raises(ValueError, match=r"slab \+x geometry: expected uint16 \(3, 3, 4, 4, 4\)"):
        write_bundle(tmp_path / "a.lsb", {"bunny": f})
    with pytest.raises(ValueError, match="differs from ObjectFields.name"):
        write_bundle(tmp_path / "a.lsb", {"cow": make_fields("bunny", 1)})
    assert not (tmp_path / "a.lsb").exists()


# --------------------------------------------------------------------------- refusals


def test_missing_bundle_and_manifest(tmp_path):
    with pytest.raises(BundleError, match=r"nope.lsb: no bundle here"):
        read_bundle(tmp_path / "nope.lsb")
    (tmp_path / "empty.lsb").mkdir()
    with pytest.raises(BundleError, match=r"empty.lsb: missing manifest.json"):
        read_bundle(tmp_path / "empty.lsb")
    (tmp_path / "file.lsb").write_bytes(b"x")
    with pytest.raises(BundleError, match="not a bundle directory"):
        read_bundle(tmp_path / "file.lsb")


def test_unknown_format_and_versions(tmp_path):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    edit_manifest(path, lambda m: m.update(version=3))
    with pytest.raises(BundleError) as err:
        read_bundle(path)
    print(err.value)
    assert f"a.lsb: bundle format 3, this lightslab reads {FORMAT_VERSION}: re-bake" in str(err.value)
    edit_manifest(path, lambda m: m.update(version=0))
    with pytest.raises(BundleError, match=f"bundle format 0, this lightslab reads {FORMAT_VERSION}: re-bake"):
        read_bundle(path)
    edit_manifest(path, lambda m: m.update(version=FORMAT_VERSION, features=["holograms"]))
    with pytest.raises(BundleError, match=r"features \['holograms'\] that this lightslab does not read"):
        read_bundle(path)
    edit_manifest(path, lambda m: m.update(format="something-else"))
    with pytest.raises(BundleError, match="not a lightslab bundle .*'something-else'"):
        read_bundle(path)
    (path / MANIFEST).write_bytes(b'{"format": "lightslab-bun')
    with pytest.raises(BundleError, match="manifest.json is not valid JSON"):
        read_bundle(path)


def test_truncated_container(tmp_path):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    f = container(path, "duck")
    size = f.stat().st_size
    os.truncate(f, size - 10)
    with pytest.raises(BundleError) as err:
        read_bundle(path, verify=False)  # sizes are checked even without checksums
    print(err.value)
    msg = str(err.value)
    assert "a.lsb: object 'duck'" in msg and "is truncated" in msg and f"says {size}" in msg
    assert "re-bake with lightslab bake --objects duck" in msg


def test_flipped_byte_names_object_and_component(tmp_path):
    path = tmp_path / "a.lsb"
    fields = two_objects()
    write_bundle(path, fields)
    entry = next(e for e in json.loads((path / MANIFEST).read_text())["objects"] if e["name"] == "bunny")
    comp = next(c for c in entry["components"] if c["slab"] == "-x" and c["name"] == "geometry")
    f = container(path, "bunny")
    data = bytearray(f.read_bytes())
    data[comp["offset"] + 17] ^= 0x10
    f.write_bytes(bytes(data))
    with pytest.raises(BundleError) as err:
        read_bundle(path)
    print(err.value)
    msg = str(err.value)
    assert "object 'bunny': component -x/geometry" in msg and "checksum mismatch" in msg
    # The hot-reload path skips checksums: it loads, with the damaged value.
    b = read_bundle(path, verify=False)
    assert not np.array_equal(b.objects["bunny"].slabs[1].geometry, fields["bunny"].slabs[1].geometry)


@pytest.mark.parametrize("where", ["header", "padding"])
def test_damage_outside_arrays_is_caught(tmp_path, where):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    f = container(path, "duck")
    data = bytearray(f.read_bytes())
    entry = next(e for e in json.loads((path / MANIFEST).read_text())["objects"] if e["name"] == "duck")
    c0 = entry["components"][0]
    pos = 3 if where == "header" else c0["offset"] + c0["nbytes"]  # first padding byte
    assert where == "header" or entry["components"][1]["offset"] > pos
    data[pos] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(BundleError, match=f"object 'duck'.*{'header' if where == 'header' else 'padding'}"):
        read_bundle(path)


def test_missing_container(tmp_path):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    container(path, "bunny").unlink()
    with pytest.raises(BundleError, match=r"object 'bunny': objects/bunny\.[0-9a-f]{16}\.lsf is missing"):
        read_bundle(path)


def test_shape_inconsistent_with_uv_st(tmp_path):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())

    def edit(m):
        m["objects"][0]["uv"] = 4

    edit_manifest(path, edit)
    with pytest.raises(BundleError) as err:
        read_bundle(path)
    print(err.value)
    assert "object 'bunny': slab +x ambient is <u2 [3, 3, 4, 4, 4], inconsistent with uv=4" in str(err.value)

    def edit_dtype(m):
        m["objects"][0]["uv"] = 3
        c = m["objects"][0]["components"][1]
        c["dtype"], c["raw_nbytes"], c["nbytes"] = "<u4", c["raw_nbytes"] * 2, c["nbytes"] * 2

    edit_manifest(path, edit_dtype)
    with pytest.raises(BundleError, match="object 'bunny'"):
        read_bundle(path)


BAKED_SLABS = {"bunny": ("+x", "-x", "+z"), "duck": ("+y", "-y", "-z")}


def scene_of(*names: str) -> Scene:
    return Scene(
        objects=[ObjectDesc(name=n, bake=BakeSettings(slabs=BAKED_SLABS.get(n, SLAB_NAMES))) for n in names]
    )


def test_check_against_scene(tmp_path):
    path = tmp_path / "a.lsb"
    fields = two_objects()
    write_bundle(path, fields)
    b = read_bundle(path)
    hashes = {n: f.mesh_hash for n, f in fields.items()}
    assert check_bundle_against_scene(b, scene_of("bunny", "duck"), hashes) == []
    notes = check_bundle_against_scene(b, scene_of("duck"), {"duck": hashes["duck"]})
    assert notes == ["object 'bunny' of the bundle is not in the scene"]
    scene = scene_of("duck")
    scene.objects[0].bake.slabs = ("+x", "+y")
    notes = check_bundle_against_scene(b, scene, hashes)
    assert notes[0] == "object 'duck': slabs ['+x'] are not baked"

    with pytest.raises(BundleError) as err:
        check_bundle_against_scene(b, scene_of("bunny"), {"bunny": "another-hash"})
    print(err.value)
    assert str(err.value) == (
        f"{path}: object 'bunny' was baked from another mesh or albedo: "
        "re-bake with lightslab bake --objects bunny"
    )
    with pytest.raises(BundleError) as err:
        check_bundle_against_scene(b, scene_of("bunny", "cow"), {**hashes, "cow": "h"})
    print(err.value)
    assert str(err.value) == (
        f"{path}: object 'cow' is not in the bundle (it holds bunny, duck): "
        "bake it with lightslab bake --objects cow"
    )


# --------------------------------------------------------------------------- atomicity


class Interrupt(RuntimeError):
    pass


def interrupt_write(monkeypatch, at_call: int) -> None:
    """Make the at_call-th file write stop halfway (a full disk, a kill) by raising."""
    real = bundle_mod.write_new_file
    calls = {"n": 0}

    def flaky(path, pieces):
        calls["n"] += 1
        if calls["n"] < at_call:
            return real(path, pieces)
        pieces = list(pieces)
        with open(path, "xb") as f:
            for p in pieces[: max(1, len(pieces) // 2)]:
                f.write(p)
        raise Interrupt(f"interrupted writing {path}")

    monkeypatch.setattr(bundle_mod, "write_new_file", flaky)


@pytest.mark.parametrize("at_call", [1, 2, 3])  # 1st container, 2nd container, manifest
def test_interrupted_first_write_leaves_nothing(tmp_path, monkeypatch, at_call):
    interrupt_write(monkeypatch, at_call)
    with pytest.raises(Interrupt):
        write_bundle(tmp_path / "a.lsb", two_objects())
    assert list(tmp_path.iterdir()) == []  # neither the bundle nor a staging directory


@pytest.mark.parametrize("at_call", [1, 2, 3])
@pytest.mark.parametrize("mode", ["rewrite", "update"])
def test_interrupted_rewrite_keeps_previous_bundle(tmp_path, monkeypatch, at_call, mode):
    path = tmp_path / "a.lsb"
    old = two_objects()
    write_bundle(path, old)
    before = snapshot(tmp_path)
    new = {"bunny": make_fields("bunny", 11), "duck": make_fields("duck", 12)}
    interrupt_write(monkeypatch, at_call)
    with pytest.raises(Interrupt):
        if mode == "rewrite":
            write_bundle(path, new)
        else:
            update_bundle(path, new)
    assert snapshot(tmp_path) == before  # byte-identical, no temp litter
    b = read_bundle(path)
    for name in old:
        assert_fields_equal(old[name], b.objects[name])


def test_update_keeps_other_objects_files(tmp_path):
    path = tmp_path / "a.lsb"
    fields = two_objects()
    write_bundle(path, fields)
    duck = container(path, "duck")
    bunny_old = container(path, "bunny")
    st0 = duck.stat()
    duck_bytes = duck.read_bytes()
    time.sleep(0.01)
    new_bunny = make_fields("bunny", 21, uv=4, st=3, slabs=(0,))
    update_bundle(path, {"bunny": new_bunny, "cow": make_fields("cow", 22)})
    st1 = duck.stat()
    assert (st1.st_ino, st1.st_mtime_ns, st1.st_size) == (st0.st_ino, st0.st_mtime_ns, st0.st_size)
    assert duck.read_bytes() == duck_bytes
    assert not bunny_old.exists()  # the replaced container is gone
    b = read_bundle(path)
    assert list(b.objects) == ["bunny", "duck", "cow"]
    assert_fields_equal(new_bunny, b.objects["bunny"])
    assert_fields_equal(fields["duck"], b.objects["duck"])
    files = sorted(p.name for p in (path / "objects").iterdir())
    print(files)
    assert len(files) == 3 and not any(f.startswith(".") for f in files)


def test_reader_retries_when_an_update_swaps_the_manifest(tmp_path, monkeypatch):
    """The viewer reads while the baker updates: a container named by the manifest just read
    may vanish; the reader then reads the new manifest instead of failing."""
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    stale = (path / MANIFEST).read_bytes()
    new_bunny = make_fields("bunny", 31)
    update_bundle(path, {"bunny": new_bunny})  # deletes the container `stale` names
    real = bundle_read_mod.read_manifest_bytes
    calls = {"n": 0}

    def first_stale(p):
        calls["n"] += 1
        return stale if calls["n"] == 1 else real(p)

    monkeypatch.setattr(bundle_read_mod, "read_manifest_bytes", first_stale)
    b = read_bundle(path)
    assert calls["n"] >= 2
    assert_fields_equal(new_bunny, b.objects["bunny"])


def test_rewrite_drops_objects_and_update_refusals(tmp_path):
    path = tmp_path / "a.lsb"
    write_bundle(path, two_objects())
    write_bundle(path, {"cow": make_fields("cow", 5)})
    assert list(read_bundle(path).objects) == ["cow"]
    assert len(list((path / "objects").iterdir())) == 1
    # Unchanged data keeps its content-addressed file name.
    name = container(path, "cow").name
    write_bundle(path, {"cow": make_fields("cow", 5)})
    assert container(path, "cow").name == name

    with pytest.raises(BundleError, match="no bundle here"):
        update_bundle(tmp_path / "none.lsb", {"cow": make_fields("cow", 5)})
    edit_manifest(path, lambda m: m.update(version=FORMAT_VERSION + 1))
    with pytest.raises(
        BundleError, match=f"bundle format {FORMAT_VERSION + 1}, this lightslab reads {FORMAT_VERSION}"
    ):
        update_bundle(path, {"cow": make_fields("cow", 6)})
    write_bundle(path, {"cow": make_fields("cow", 6)})  # a full re-bake replaces any version
    assert read_bundle(path).objects["cow"].bake_seconds == 7.25

    other = tmp_path / "photos"
    other.mkdir()
    (other / "holiday.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(BundleError, match="not a lightslab bundle .*refusing to write into it"):
        write_bundle(other, {"cow": make_fields("cow", 5)})
    assert sorted(p.name for p in other.iterdir()) == ["holiday.jpg"]


# --------------------------------------------------------------------------- properties


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pristine") / "a.lsb"
    fields = two_objects()
    write_bundle(path, {"bunny": fields["bunny"]}, encoding="raw")
    update_bundle(path, {"duck": fields["duck"]}, encoding="zstd")
    return path


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    which=hst.sampled_from(["bunny", "duck"]),
    cut=hst.floats(0.0, 1.0, exclude_max=True),
    flip=hst.floats(0.0, 1.0, exclude_max=True),
    mask=hst.integers(1, 255),
    truncate=hst.booleans(),
)
def test_damaged_container_always_bundle_error(pristine, which, cut, flip, mask, truncate):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "a.lsb"
        shutil.copytree(pristine, path)
        f = container(path, which)
        data = bytearray(f.read_bytes())
        if truncate:
            data = data[: int(cut * len(data))]
        else:
            data[int(flip * len(data))] ^= mask
        f.write_bytes(bytes(data))
        with pytest.raises(BundleError, match=f"object '{which}'"):
            read_bundle(path)


@settings(max_examples=50, deadline=None)
@given(
    pos=hst.floats(0.0, 1.0, exclude_max=True),
    byte=hst.integers(0, 255),
    cut=hst.booleans(),
)
def test_damaged_manifest_never_raw_exception(pristine, pos, byte, cut):
    """A damaged manifest either still reads (e.g. a changed digit of bake_seconds) or gives
    BundleError; never another exception type (which would be a traceback for the user)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "a.lsb"
        shutil.copytree(pristine, path)
        data = bytearray((path / MANIFEST).read_bytes())
        i = int(pos * len(data))
        if cut:
            data = data[:i]
        else:
            data[i] = byte
        (path / MANIFEST).write_bytes(bytes(data))
        try:
            read_bundle(path)
        except BundleError:
            pass
