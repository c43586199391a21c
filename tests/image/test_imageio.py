"""sRGB transfer functions, the 8-bit encode of docs/SCENE.md §2, PNG / NPY / EXR round trips."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from lightslab.core.errors import LightslabError
from lightslab.image.imageio import (
    read_exr,
    read_image,
    read_png8,
    srgb_decode,
    srgb_encode,
    to_png8,
    write_exr,
    write_image,
)


def test_srgb_known_values(strict_fp) -> None:
    x = np.array([0.0, 0.0031308, 0.5, 1.0, -0.1, 2.0])
    got = srgb_encode(x)
    want = [
        0.0,
        0.0031308 * 12.92,
        1.055 * 0.5 ** (1 / 2.4) - 0.055,
        1.0,
        -1.292,
        1.055 * 2.0 ** (1 / 2.4) - 0.055,
    ]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the two branches meet at the threshold (continuity to ~1e-7 in the standard's constants)
    lo = 12.92 * 0.0031308
    hi = 1.055 * 0.0031308 ** (1 / 2.4) - 0.055
    print(f"branch gap at threshold {abs(lo - hi):.2e}")
    assert abs(lo - hi) < 1e-6
    assert got.dtype == np.float64
    assert srgb_encode(np.float32([0.5])).dtype == np.float32


def test_srgb_round_trip(rng, strict_fp) -> None:
    x = rng.random(10000)
    err = np.abs(srgb_decode(srgb_encode(x)) - x).max()
    print(f"decode(encode(x)) error {err:.2e}")
    assert err < 1e-12


def test_to_png8_formula(rng) -> None:
    c = rng.uniform(-0.5, 1.5, size=(7, 5, 3))
    c[0, 0] = [0.0, 1.0, 0.5]
    got = to_png8(c)
    want = np.floor(srgb_encode(np.clip(c, 0, 1)) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.uint8
    assert got[0, 0].tolist() == [0, 255, 188]  # sRGB(0.5) = 0.7354 -> 187.5 -> 188
    # float32 and float64 inputs encode to the same bytes
    np.testing.assert_array_equal(
        to_png8(c.astype(np.float32)), to_png8(c.astype(np.float32).astype(np.float64))
    )


def test_to_png8_refuses_nan_and_bad_shapes() -> None:
    img = np.zeros((2, 2, 3))
    img[1, 1, 0] = np.nan
    with pytest.raises(ValueError, match="1 pixels are NaN"):
        to_png8(img)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        to_png8(np.zeros((2, 2, 4)))
    with pytest.raises(ValueError, match="uint8"):
        to_png8(np.zeros((2, 2, 3), np.uint8))


@pytest.mark.parametrize("ext", [".png", ".npy", ".exr", ".PNG"])
def test_round_trip(tmp_path: Path, rng, ext: str) -> None:
    img = rng.random((12, 17, 3)).astype(np.float32)
    img[0, 0] = [0.0, 1.0, 0.25]
    path = tmp_path / "sub" / f"img{ext}"
    write_image(path, img)
    back = read_image(path)
    assert back.shape == img.shape and back.dtype == np.float32
    err = float(np.abs(back - img).max())
    print(f"{ext}: max round-trip error {err:.2e}")
    if ext.lower() == ".png":
        np.testing.assert_array_equal(read_png8(path), to_png8(img))
        assert err < 0.01  # 8-bit quantisation in sRGB space
        assert np.array_equal(to_png8(back), to_png8(img))  # re-encoding is stable
    else:
        assert err == 0.0
    assert not [p for p in path.parent.iterdir() if p.name != path.name]  # no temp file left
    mode = path.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask


def test_png_rows_top_first(tmp_path: Path) -> None:
    """Row 0 of the array is the top row of the PNG (docs/SCENE.md §2)."""
    from PIL import Image

    img = np.zeros((4, 3, 3))
    img[0] = [1.0, 0.0, 0.0]
    write_image(tmp_path / "a.png", img)
    with Image.open(tmp_path / "a.png") as im:
        assert im.getpixel((0, 0)) == (255, 0, 0)
        assert im.getpixel((0, 3)) == (0, 0, 0)


def test_exr_half_and_layout(tmp_path: Path, rng) -> None:
    """``half`` stores HALF channels (values rounded to float16), ZIP-compressed scanlines."""
    import OpenEXR

    img = (rng.random((6, 9, 3)) * 8).astype(np.float32)
    write_exr(tmp_path / "h.exr", img, half=True)
    back = read_exr(tmp_path / "h.exr")
    np.testing.assert_array_equal(back, img.astype(np.float16).astype(np.float32))
    with OpenEXR.File(str(tmp_path / "h.exr")) as f:
        assert f.channels()["RGB"].pixels.dtype == np.float16
        assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
        assert f.header()["type"] == OpenEXR.scanlineimage
    assert (tmp_path / "h.exr").read_bytes()[:4] == (20000630).to_bytes(4, "little")


def test_exr_reads_files_written_by_openexr(tmp_path: Path, rng) -> None:
    """Files OpenEXR writes in other layouts read back: separate R, G, B (+A) channels,
    other compressions; and what we write reads back in OpenEXR unchanged."""
    import OpenEXR

    img = (rng.random((5, 7, 3)) * 4).astype(np.float32)
    write_image(tmp_path / "ours.exr", img)
    with OpenEXR.File(str(tmp_path / "ours.exr")) as f:
        np.testing.assert_array_equal(f.channels()["RGB"].pixels, img)
    planes = {c: np.ascontiguousarray(img[..., i]) for i, c in enumerate("RGB")}
    planes["A"] = np.ones(img.shape[:2], np.float32)
    for name, header in {
        "planes": {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage},
        "piz": {"compression": OpenEXR.PIZ_COMPRESSION, "type": OpenEXR.scanlineimage},
    }.items():
        with OpenEXR.File(header, planes) as f:
            f.write(str(tmp_path / f"{name}.exr"))
        np.testing.assert_array_equal(read_image(tmp_path / f"{name}.exr"), img)
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Y": img[..., 0].copy()}) as f:
        f.write(str(tmp_path / "grey.exr"))
    with pytest.raises(LightslabError, match=r"grey\.exr: cannot read EXR: expected R, G, B channels"):
        read_image(tmp_path / "grey.exr")


def test_bad_files_name_the_path(tmp_path: Path) -> None:
    img = np.zeros((2, 2, 3), np.float32)
    with pytest.raises(LightslabError, match=r"out\.tiff: unknown image extension '\.tiff'"):
        write_image(tmp_path / "out.tiff", img)
    with pytest.raises(LightslabError, match=r"none\.png: cannot read PNG"):
        read_image(tmp_path / "none.png")
    (tmp_path / "junk.exr").write_bytes(b"not an exr at all")
    with pytest.raises(LightslabError, match=r"junk\.exr: cannot read EXR"):
        read_image(tmp_path / "junk.exr")
    with pytest.raises(LightslabError, match=r"gone\.exr: cannot read image: no such file"):
        read_image(tmp_path / "gone.exr")
    write_exr(tmp_path / "t.exr", img)
    data = (tmp_path / "t.exr").read_bytes()
    (tmp_path / "t.exr").write_bytes(data[:-5])
    with pytest.raises(LightslabError, match=r"t\.exr: cannot read EXR"):
        read_image(tmp_path / "t.exr")
    np.save(tmp_path / "g.npy", np.zeros((2, 2)))
    with pytest.raises(LightslabError, match=r"g\.npy: expected an \(H, W, 3\)"):
        read_image(tmp_path / "g.npy")
    (tmp_path / "bad.npy").write_bytes(b"garbage")
    with pytest.raises(LightslabError, match=r"bad\.npy: not a valid \.npy"):
        read_image(tmp_path / "bad.npy")


def test_failed_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Atomic write: a crash mid-write leaves the previous image and no temp file."""
    path = tmp_path / "a.npy"
    write_image(path, np.ones((2, 2, 3)))

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(np, "save", boom)
    with pytest.raises(RuntimeError):
        write_image(path, np.zeros((2, 2, 3)))
    assert np.all(read_image(path) == 1.0)
    assert [p.name for p in tmp_path.iterdir()] == ["a.npy"]


def test_write_diff_on_failure(tmp_path: Path, diff_on_failure) -> None:
    want = np.zeros((4, 5, 3))
    got = want.copy()
    got[1, 2] = [0.5, 0.0, 0.0]
    paths = diff_on_failure("case", got, want, tmp_path)
    assert [p.name for p in paths] == ["case_got.png", "case_want.png", "case_diff.png"]
    diff = read_png8(paths[2])
    assert diff[1, 2].tolist() == [255, 0, 0] and int(diff.sum()) == 255
