"""The sRGB transfer functions (IEC 61966-2-1), the one NumPy copy of them: the bake encodes
albedo with them, mesh loading decodes texture and vertex colours, image files encode and
decode pixels. The GLSL copy is ``shaders/common.glsl`` (tested against these at 1e-6)."""

from __future__ import annotations

import numpy as np

__all__ = ["srgb_decode", "srgb_encode"]


def _float_dtype(x: np.ndarray) -> np.dtype:
    return np.result_type(x.dtype, np.float32)


def srgb_encode(linear: np.ndarray | float) -> np.ndarray:
    """Exact sRGB OETF (IEC 61966-2-1): 12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055.

    Not clamped (callers clamp, as docs/SCENE.md §2 does). float64 in -> float64 out, otherwise
    float32.
    """
    x = np.asarray(linear)
    x = x.astype(_float_dtype(x), copy=False)
    # max() keeps the unused branch away from pow(negative) so np.seterr(all="raise") is safe.
    high = 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, high).astype(x.dtype, copy=False)


def srgb_decode(encoded: np.ndarray | float) -> np.ndarray:
    """Inverse of ``srgb_encode``: x / 12.92 below 0.04045, else ((x + 0.055) / 1.055)^2.4."""
    x = np.asarray(encoded)
    x = x.astype(_float_dtype(x), copy=False)
    high = np.power((np.maximum(x, 0.04045) + 0.055) / 1.055, 2.4)
    return np.where(x <= 0.04045, x / 12.92, high).astype(x.dtype, copy=False)
