"""The fine-detail metrics of image/detail.py on synthetic images whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from lightslab.image import detail


def _disc(h, w, cx, cy, r):
    y, x = np.mgrid[0:h, 0:w]
    return (x - cx) ** 2 + (y - cy) ** 2 <= r * r


def test_thin_mask_keeps_wires_and_drops_bodies():
    m = _disc(64, 64, 20, 32, 12)
    m[:, 50:53] = True  # a 3-pixel wire
    thin = detail.thin_mask(m)
    assert thin[:, 50:53].all()
    assert not thin[32, 14:27].any()  # the disc's inside stays


def _pair(mask, fg=(0.6, 0.3, 0.1), bg=(0.1, 0.2, 0.4)):
    with_obj = np.where(mask[..., None], np.float32(fg), np.float32(bg)).astype(np.float32)
    without = np.broadcast_to(np.float32(bg), with_obj.shape).copy()
    return with_obj, without


def test_thin_shown_counts_faint_and_neighbouring_wires():
    m = np.zeros((40, 40), bool)
    m[:, 20] = True
    ex_with, ex_without = _pair(m)
    thin = detail.thin_mask(m)
    # A test image whose wire is one pixel to the side at 40 % strength: shown.
    shifted = np.zeros_like(m)
    shifted[:, 21] = True
    test_with = ex_without + 0.4 * (_pair(shifted)[0] - ex_without)
    exact = detail.contrast(ex_with, ex_without)
    assert detail.thin_shown(detail.contrast(test_with, ex_without), exact, thin) == (1.0, 40)
    # At 10 % strength, or two pixels away, it is not.
    faint = ex_without + 0.1 * (ex_with - ex_without)
    assert detail.thin_shown(detail.contrast(faint, ex_without), exact, thin)[0] == 0.0
    far = np.zeros_like(m)
    far[:, 22] = True
    assert detail.thin_shown(detail.contrast(_pair(far)[0], ex_without), exact, thin)[0] == 0.0


def test_pixels_without_contrast_are_not_counted():
    m = np.zeros((8, 8), bool)
    m[:, 4] = True
    a, b = _pair(m, fg=(0.3, 0.3, 0.3), bg=(0.3, 0.3, 0.3))
    c = detail.contrast(a, b)
    assert detail.thin_shown(c, c, detail.thin_mask(m)) == (1.0, 0)


def test_silhouette_within_one_pixel():
    exact = _disc(80, 80, 40, 40, 20)
    ex_with, ex_without = _pair(exact)
    for r, expected in ((20, 1.0), (21, 1.0), (23, None)):
        test = _disc(80, 80, 40, 40, r)
        frac, n = detail.silhouette_within(
            exact, detail.contrast(_pair(test)[0], ex_without), detail.contrast(ex_with, ex_without)
        )
        assert n > 100
        if expected is None:
            assert frac < 0.05, frac
        else:
            assert frac == pytest.approx(expected), (r, frac)


def test_flicker_separates_smooth_motion_from_shimmer(rng):
    x = np.linspace(0, 1, 64, dtype=np.float32)
    smooth = [np.broadcast_to(((x + 0.01 * k) % 1)[None, :, None], (16, 64, 3)).astype(np.float32) * 0.5
              for k in range(8)]  # fmt: skip
    noisy = [f + rng.uniform(0, 0.1, f.shape).astype(np.float32) for f in smooth]
    assert detail.flicker(smooth) < 0.2 * detail.flicker(noisy)
    with pytest.raises(ValueError, match="at least 3"):
        detail.flicker(smooth[:2])
