"""The light-field frame of the demo, pixel for pixel, in its three poses and three option sets.

A refactoring of the renderer (passes, tables, units) must not change a single 8-bit value:
this compares against goldens written on purpose with

    LIGHTSLAB_WRITE_GOLDENS=1 python -m pytest tests/render/test_frame_unchanged.py

on Mesa llvmpipe (the renderer named in ``demo_frames.json``). A missing golden fails. On
another GL renderer the images are compared with a tolerance instead (rounding differs).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lightslab.bench.matrix import demo_poses
from lightslab.gl.context import gl_description
from lightslab.image.imageio import read_png8, to_png8
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
RECORD = GOLDEN / "demo_frames.json"
SIZE = (320, 240)
OPTIONS = {
    "default": LightFieldOptions(),
    "paper": LightFieldOptions.paper(),
    "no_shadows": LightFieldOptions(shadows=0),
}
WRITE = bool(os.environ.get("LIGHTSLAB_WRITE_GOLDENS"))


@pytest.fixture(scope="module")
def frames(ctx, demo_bundle) -> dict[str, np.ndarray]:
    scene, bundle = demo_bundle
    out = {}
    renderer = LightFieldRenderer(ctx, bundle)
    try:
        for pose in demo_poses(scene):
            for name, options in OPTIONS.items():
                renderer.options = options
                out[f"{pose.name}_{name}"] = to_png8(renderer.render(pose.scene, *SIZE))
    finally:
        renderer.release()
    return out


def test_demo_frames_are_unchanged(ctx, frames, diff_on_failure) -> None:
    renderer = gl_description(ctx)
    if WRITE:
        for key, image in frames.items():
            Image.fromarray(image).save(GOLDEN / f"demo_{key}.png")
        RECORD.write_text(
            json.dumps({"gl_renderer": renderer, "size": SIZE, "frames": sorted(frames)}, indent=1)
        )
    assert RECORD.is_file(), (
        f"{RECORD} is missing: write the goldens on purpose with "
        "LIGHTSLAB_WRITE_GOLDENS=1 python -m pytest tests/render/test_frame_unchanged.py"
    )
    record = json.loads(RECORD.read_text())
    assert sorted(frames) == record["frames"]
    exact = all(record["gl_renderer"][k] == renderer[k] for k in ("GL_RENDERER", "GL_VERSION"))
    for key, got in frames.items():
        path = GOLDEN / f"demo_{key}.png"
        assert path.is_file(), (
            f"{path} is missing: write it on purpose with "
            "LIGHTSLAB_WRITE_GOLDENS=1 python -m pytest tests/render/test_frame_unchanged.py"
        )
        want = read_png8(path)
        diff = np.abs(got.astype(np.int16) - want.astype(np.int16)).max(axis=2)
        print(f"{key}: {int((diff > 0).sum())} of {diff.size} pixels differ, largest {int(diff.max())}")
        if exact:
            ok = not diff.any()
        else:  # another GL: rounding may differ, the picture may not
            ok = (diff > 2).mean() <= 0.002
        if not ok:
            diff_on_failure(f"demo_{key}", got, want)
        assert ok, (
            f"{key}: {int((diff > 0).sum())} pixels differ from {path.name} (largest {int(diff.max())})"
        )
