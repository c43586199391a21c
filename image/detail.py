"""Metrics of fine detail: thin parts shown, silhouettes placed, frames stable.

Each compares a renderer with the exact one through images alone, so any method of drawing an
object (a field, a mesh, a blend of both at its edge) is measured the same way. What an object
"shows" at a pixel is read from two renders, with and without that object (``contrast``),
against the same two exact renders: how much of the colour the object has in the exact image
it makes up in the test's.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from lightslab.image.metrics import to_display

__all__ = ["contrast", "flicker", "silhouette_within", "thin_mask", "thin_shown"]

_CONTRAST = 0.05
"""Least exact contrast (sum over RGB, display values) between an object and what lies behind
it for a pixel to be measured: where the two look the same, no image tells them apart."""


def thin_mask(mask: np.ndarray, size: int = 5) -> np.ndarray:
    """The pixels of ``mask`` that an opening with a ``size`` x ``size`` square removes: the
    parts of an object narrower than ``size`` pixels (wires, rims, legs)."""
    opened = ndimage.binary_opening(mask, structure=np.ones((size, size), bool))
    return mask & ~opened


def contrast(with_obj: np.ndarray, without: np.ndarray) -> np.ndarray:
    """Per pixel, how much an object changes the colour (sum over RGB of display values) between
    a render with it and one without it."""
    return np.abs(to_display(with_obj) - to_display(without)).sum(-1)


def thin_shown(
    test: np.ndarray, exact: np.ndarray, thin: np.ndarray, least: float = 0.25
) -> tuple[float, int]:
    """(fraction, count): of the measurable thin pixels, those where the object makes up at least
    ``least`` of the colour it has in the exact image, there or in an adjacent pixel (an
    antialiased wire spreads over two). ``test``, ``exact``: ``contrast`` of each renderer."""
    sel = thin & (exact > _CONTRAST)
    n = int(np.count_nonzero(sel))
    if n == 0:
        return 1.0, 0
    near = ndimage.maximum_filter(test, size=3)
    return float(np.count_nonzero((near >= least * exact)[sel])) / n, n


def silhouette_within(exact_mask: np.ndarray, test: np.ndarray, exact: np.ndarray,
                      pixels: float = 1.0) -> tuple[float, int]:  # fmt: skip
    """(fraction, count): of the exact silhouette's pixels (the object's pixels next to one that
    is not its own), those within ``pixels`` (chessboard distance) of the test's silhouette, the
    edge of where the object makes up at least half of the colour it has nearby in the exact
    image. Silhouette pixels where the exact contrast is too low to tell are not counted."""
    edge = exact_mask & ~ndimage.binary_erosion(exact_mask, structure=np.ones((3, 3), bool))
    ref = ndimage.maximum_filter(np.where(exact_mask, exact, 0.0), size=5)
    shown = np.where(ref > _CONTRAST, test >= 0.5 * ref, exact_mask)
    test_edge = shown & ~ndimage.binary_erosion(shown, structure=np.ones((3, 3), bool))
    sel = edge & (exact > _CONTRAST)
    n = int(np.count_nonzero(sel))
    if n == 0:
        return 1.0, 0
    dist = ndimage.distance_transform_cdt(~test_edge, metric="chessboard")
    return float(np.count_nonzero((dist <= pixels)[sel])) / n, n


def flicker(frames: list[np.ndarray]) -> float:
    """Mean absolute second temporal difference of display values, |I[t+1] - 2 I[t] + I[t-1]|:
    near 0 where a slow camera path moves content smoothly, large where pixels shimmer."""
    if len(frames) < 3:
        raise ValueError("flicker needs at least 3 frames")
    d = [to_display(f) for f in frames]
    return float(np.mean([np.abs(d[k + 1] - 2 * d[k] + d[k - 1]).mean() for k in range(1, len(d) - 1)]))
