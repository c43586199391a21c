"""Bake and render small scenes on this process's headless context and save what came out.

Run as ``python tests/gl/render_probe.py OUT.npz`` by tests/gl/test_context_kinds.py, once per
context kind or GL version to compare (``LIGHTSLAB_GL_CONTEXT``, ``MESA_GL_VERSION_OVERRIDE``):
the bake's arrays, light-field frames (default options, the paper's path, no shadows) and
raster frames of the demo and of the ball on its floor, at small resolutions, plus the
context's description (``info`` in the file, JSON) so the caller can check what ran.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenes import ball_on_floor  # noqa: E402

from lightslab.bake.baker import bake_scene  # noqa: E402
from lightslab.core.demo import load_demo_scene  # noqa: E402
from lightslab.gl.context import gl_description, headless_context, headless_kind  # noqa: E402
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer  # noqa: E402
from lightslab.render.raster import RasterRenderer  # noqa: E402

SIZE = (96, 72)
OPTIONS = {
    "default": LightFieldOptions(),
    "paper": LightFieldOptions.paper(),
    "no_shadows": LightFieldOptions(shadows=0),
}


def probe() -> dict[str, np.ndarray | str]:
    ctx = headless_context()
    info = {**gl_description(ctx), "version_code": ctx.version_code, "requested_kind": headless_kind()}
    out: dict[str, np.ndarray | str] = {"info": json.dumps(info)}
    raster = RasterRenderer(ctx, shadow_size=128)
    try:
        for label, scene in (("ball", ball_on_floor()), ("demo", load_demo_scene())):
            fields = bake_scene(scene, uv=4, st=16, ctx=ctx, progress=False)
            for name, f in sorted(fields.items()):
                for k, slab in sorted(f.slabs.items()):
                    out[f"bake_{label}_{name}_{k}_ambient"] = slab.ambient
                    out[f"bake_{label}_{name}_{k}_geometry"] = slab.geometry
            lf = LightFieldRenderer(ctx, fields, scene)
            try:
                for opt, options in OPTIONS.items():
                    lf.options = options
                    out[f"lf_{label}_{opt}"] = lf.render(scene, *SIZE)
            finally:
                lf.release()
            out[f"raster_{label}"] = raster.render(scene, *SIZE)
    finally:
        raster.release()
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **probe())
