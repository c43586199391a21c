"""PSNR / SSIM / FLIP on linear float and 8-bit sRGB inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from lightslab.image.imageio import srgb_decode, srgb_encode, to_png8
from lightslab.image.metrics import compare, flip, flip_map, psnr, ssim, to_display

H, W = 120, 160


@pytest.fixture
def image(rng) -> np.ndarray:
    """A smooth linear image with structure (blurred noise), 160x120."""
    return gaussian_filter(rng.random((H, W, 3)), (3, 3, 0)).astype(np.float32)


def test_identical_images(image) -> None:
    m = compare(image, image)
    print(m)
    assert m["psnr"] == math.inf
    assert m["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert m["flip"] == 0.0
    assert np.all(flip_map(image, image) == 0.0)


def test_psnr_matches_formula(image, rng) -> None:
    """Noise added in sRGB space: PSNR = 10 log10(1 / mse) of the display values."""
    display = srgb_encode(image.astype(np.float64))
    noisy = np.clip(display + rng.normal(0, 0.02, display.shape), 0, 1)
    mse = np.mean((noisy - display) ** 2)
    want = 10 * math.log10(1 / mse)
    got = psnr(image, srgb_decode(noisy))
    print(f"PSNR {got:.4f} dB, formula {want:.4f} dB")
    assert got == pytest.approx(want, abs=1e-4)
    assert 30 < got < 36  # sigma 0.02 -> ~34 dB


def test_metrics_order_with_error_size(image, rng) -> None:
    """Bigger errors must score worse on every metric (a metric that cannot fail is useless)."""
    small = np.clip(image + rng.normal(0, 0.01, image.shape), 0, 1)
    big = np.clip(image + rng.normal(0, 0.05, image.shape), 0, 1)
    ms, mb = compare(image, small), compare(image, big)
    print("small", ms, "big", mb)
    assert ms["psnr"] > mb["psnr"]
    assert ms["ssim"] > mb["ssim"]
    assert ms["flip"] < mb["flip"]
    assert 0 < ms["flip"] < mb["flip"] < 1


def test_uint8_path_consistent_with_float(image) -> None:
    """uint8 inputs are already sRGB: to_png8(x) compares like x quantised, not re-encoded."""
    png = to_png8(image)
    np.testing.assert_array_equal(to_display(png), png.astype(np.float32) / 255)
    # 8-bit vs 8-bit equals the float comparison of the same quantised values
    other = to_png8(np.clip(image * 1.1, 0, 1))
    assert psnr(png, other) == pytest.approx(
        psnr(srgb_decode(png / 255.0), srgb_decode(other / 255.0)), abs=1e-6
    )
    assert flip(png, other) == pytest.approx(
        flip(srgb_decode(png / 255.0), srgb_decode(other / 255.0)), abs=1e-6
    )
    assert psnr(png, png) == math.inf


def test_quantisation_floor(image) -> None:
    """Documented in metrics.py: float vs its own 8-bit PNG costs ~59 dB and ~0.007 FLIP."""
    m = compare(image, to_png8(image))
    print(f"float vs own 8-bit: {m}")
    assert 57.5 < m["psnr"] < 60.5  # MSE of uniform rounding = (1/255)^2 / 12 -> 58.9 dB
    assert 0.003 < m["flip"] < 0.02
    assert m["ssim"] > 0.99


def test_flip_map_shape_and_mean(image, rng) -> None:
    test = np.clip(image + rng.normal(0, 0.03, image.shape), 0, 1)
    fmap = flip_map(image, test)
    assert fmap.shape == (H, W) and fmap.dtype == np.float32
    assert float(fmap.mean()) == pytest.approx(flip(image, test), rel=1e-4)


def test_input_checks(image) -> None:
    with pytest.raises(ValueError, match="differ in shape"):
        psnr(image, image[:-1])
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        psnr(image[..., 0], image[..., 0])
    bad = image.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        flip(image, bad)
    with pytest.raises(ValueError, match="at least 7x7"):
        ssim(image[:5, :5], image[:5, :5])
    with pytest.raises(ValueError, match="uint8"):
        psnr(image.astype(np.int32), image.astype(np.int32))
