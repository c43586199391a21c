"""bench/closeup_cost.py's report: every variant, pose and size, and the ratio it names."""

from __future__ import annotations

from lightslab.bench import closeup_cost as B


def test_the_report_names_every_variant_pose_and_ratio():
    row = {k: {"psnr": 38.0 + i, "flip": 0.005} for i, k in enumerate(B.VARIANTS)}
    frame = {f"{k}/{m}": 100.0 if k == "default" else 80.0 for k in B.VARIANTS for m in ("still", "moving")}
    res = {
        "gl": {"GL_RENDERER": "test GL"},
        "accuracy": {"baked": row, "walk": row},
        "frame_ms": {"640x480": frame},
    }
    md = B.markdown(res, 8)
    assert "test GL" in md and "| baked | 38.00 / 0.0050 | 39.00 / 0.0050 | 40.00 / 0.0050 |" in md
    assert "| 640x480 | 100.0 / 100.0 | 80.0 / 80.0 | 80.0 / 80.0 | 1.25 / 1.25 |" in md
    assert "medians of 8 rounds" in md
