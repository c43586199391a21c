"""Image error metrics for accuracy reports: PSNR, SSIM and FLIP, all on sRGB-encoded values.

Inputs are either LINEAR float images (H, W, 3), as renderers produce them, which are
encoded here exactly as the PNG writer does (``srgb_encode(clamp(C, 0, 1))``, kept in float,
not quantised), or uint8 images (H, W, 3) that are already 8-bit sRGB (a PNG read with
``read_png8``), which are only divided by 255.

Compare like with like. When one side is 8-bit and the other float, the 8-bit rounding alone
costs 0.007 to 0.013 mean FLIP (content-dependent; smooth gradients are worst) and
caps PSNR near 59 dB (uniform rounding: MSE = (1/255)^2 / 12; see tests/image/test_metrics.py), so write
both as float (``.npy``/``.exr``) or both as PNG.

``a`` is the reference, ``b`` the test image: FLIP is not symmetric.

PSNR of identical images is ``math.inf`` (not a capped number, which could be mistaken for
a measurement); a JSON writer must map it (e.g. to null or the string "inf").
"""

from __future__ import annotations

import math

import numpy as np

from lightslab.image.imageio import srgb_encode

__all__ = ["compare", "flip", "flip_map", "psnr", "ssim", "to_display"]


def to_display(image: np.ndarray) -> np.ndarray:
    """float32 (H, W, 3) sRGB values in [0, 1]: what a display shows and metrics compare."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / np.float32(255.0)
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"expected a linear float or uint8 sRGB image, got {arr.dtype}")
    if np.isnan(arr).any():
        raise ValueError(f"image has {int(np.isnan(arr).any(axis=2).sum())} NaN pixels")
    encoded = srgb_encode(np.clip(arr.astype(np.float64), 0.0, 1.0))
    return np.ascontiguousarray(encoded, dtype=np.float32)


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    da, db = to_display(a), to_display(b)
    if da.shape != db.shape:
        raise ValueError(f"images differ in shape: {da.shape} vs {db.shape}")
    return da, db


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB over all pixels and channels, peak 1 (sRGB values).

    10 log10(1 / MSE); ``math.inf`` when the images are identical.
    """
    da, db = _pair(a, b)
    mse = float(np.mean((da.astype(np.float64) - db.astype(np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean structural similarity (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5) on
    sRGB values in [0, 1], averaged over channels. Images must be at least 7x7."""
    # scikit-image (heavy) loads only when SSIM is computed
    from skimage.metrics import structural_similarity

    da, db = _pair(a, b)
    if min(da.shape[:2]) < 7:
        raise ValueError(f"ssim needs images of at least 7x7 pixels, got {da.shape[:2]}")
    return float(
        structural_similarity(
            da,
            db,
            channel_axis=2,
            data_range=1.0,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
        )
    )


def _flip(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    # flip-evaluator (heavy) loads only when FLIP is computed
    import flip_evaluator

    da, db = _pair(a, b)
    error_map, mean, _params = flip_evaluator.evaluate(
        da, db, "LDR", inputsRGB=True, applyMagma=False, computeMeanError=True
    )
    return np.asarray(error_map, dtype=np.float32).reshape(da.shape[:2]), float(mean)


def flip(a: np.ndarray, b: np.ndarray) -> float:
    """Mean LDR-FLIP error (0 = identical, 1 = maximal) of test ``b`` against reference ``a``,
    at FLIP's default 67 pixels per degree."""
    return _flip(a, b)[1]


def flip_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-pixel LDR-FLIP error, float32 (H, W) in [0, 1] (no colour map applied)."""
    return _flip(a, b)[0]


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """All three metrics of test ``b`` against reference ``a``: {"psnr", "ssim", "flip"}."""
    return {"psnr": psnr(a, b), "ssim": ssim(a, b), "flip": flip(a, b)}


def difference_heatmap(reference: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Linear RGB heat map of the FLIP error of ``image`` against ``reference`` (magma-like ramp:
    black = no visible difference, yellow-white = large), for the debug output and the viewer."""
    err = np.clip(flip_map(reference, image), 0.0, 1.0)[..., None]
    stops = np.array([[0.0, 0.0, 0.02], [0.25, 0.02, 0.35], [0.9, 0.2, 0.1], [1.0, 0.95, 0.5]])
    x = err * (len(stops) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(stops) - 2)
    f = x - i
    srgb = stops[i[..., 0]] * (1 - f) + stops[i[..., 0] + 1] * f
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).astype(np.float32)


def shadow_agreement(
    truth: dict[str, np.ndarray],
    test_shadow: np.ndarray,
    test_object: np.ndarray,
    light_positions,
    grazing: float = 0.05,
) -> tuple[float, int]:
    """Fraction of surface pixels where a renderer's per-light shadow masks agree with the exact
    ones, and how many pixels were compared.

    Compared: pixels where both renderers see the same object and, for each light, the exact
    surface faces the light with cos > ``grazing`` (at the terminator, facets of a tessellated
    mesh decide visibility, which no image-based method reproduces; elsewhere the light does
    not reach the surface at all and the mask means nothing).
    """
    same = (truth["object"] >= 0) & (truth["object"] == test_object)
    n = np.nan_to_num(truth["normal"])
    p = np.nan_to_num(truth["position"])
    agree = total = 0
    for li, lpos in enumerate(light_positions):
        w = np.asarray(lpos, dtype=np.float64) - p
        cos = np.einsum("hwc,hwc->hw", n, w) / np.maximum(np.linalg.norm(w, axis=-1), 1e-30)
        sel = same & (cos > grazing)
        agree += int(np.count_nonzero((test_shadow[li] > 0.5)[sel] == (truth["shadow"][li] > 0.5)[sel]))
        total += int(np.count_nonzero(sel))
    return (agree / total if total else 1.0), total
