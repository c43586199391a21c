"""The GL tests and a few render tests on the other context paths, each in a subprocess:

- GLX: ``LIGHTSLAB_GL_CONTEXT=glx`` under Xvfb (glcontext's x11 backend; the default is EGL);
- GL 4.1 core as macOS gives it: Mesa's ``MESA_GL_VERSION_OVERRIDE=4.1
  MESA_GLSL_VERSION_OVERRIDE=410``, checked to have made a 4.1 core context.

Each path also runs ``render_probe.py``: its bakes and frames (light field with three option
sets, raster; the demo and the ball on its floor, small) must equal the default EGL run's
byte for byte, since the same Mesa runs the same shaders whatever the context or the GL
version announced.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import need

from lightslab.gl.context import CONTEXT_ENV

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PROBE = HERE / "render_probe.py"

SUBSET = [
    "tests/gl/test_gl.py",
    "tests/gl/test_loader.py",
    "tests/gl/test_shaders.py",
    "tests/gl/test_stencil.py",
    "tests/render/test_lightfield.py::test_options_all_render",
    "tests/render/test_lightfield.py::test_fewer_lights_after_more_on_one_renderer",
    "tests/render/test_lightfield.py::test_lighting_without_the_self_shadow_lookup_where_none_can_fall",
    "tests/render/test_raster.py::test_sphere_over_plane_matches_truth",
    "tests/render/test_raster.py::test_every_cube_face",
]
"""The GL plumbing, the stencil, light-field and raster renders (about 10 s). None counts
fetches: the bench's fetch counter needs GL 4.3 (bench/fetch_limit.py) and says so."""

GL41 = {"MESA_GL_VERSION_OVERRIDE": "4.1", "MESA_GLSL_VERSION_OVERRIDE": "410"}


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in (CONTEXT_ENV, *GL41)}
    return {**env, **extra}


def _run(command: list[str], env: dict[str, str], what: str) -> subprocess.CompletedProcess:
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (
        f"{what} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    )
    return done


def _probe(out: Path, env: dict[str, str], prefix: list[str] = ()) -> tuple[dict, dict[str, np.ndarray]]:
    _run([*prefix, sys.executable, str(PROBE), str(out)], env, f"render_probe.py ({out.stem})")
    with np.load(out) as data:
        arrays = {k: data[k] for k in data.files}
    info = json.loads(str(arrays.pop("info")))
    print(out.stem, info)
    return info, arrays


def _same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> list[str]:
    """Names whose arrays differ in any byte (or are missing on one side)."""
    names = sorted(set(got) | set(want))
    return [
        n
        for n in names
        if n not in got
        or n not in want
        or got[n].dtype != want[n].dtype
        or got[n].shape != want[n].shape
        or got[n].tobytes() != want[n].tobytes()
    ]


def _xvfb() -> list[str]:
    if shutil.which("xvfb-run"):
        return ["xvfb-run", "-a", "-s", "-screen 0 640x480x24"]
    if os.environ.get("DISPLAY"):
        return []
    need("xvfb-run", "no xvfb-run on PATH and no X display (DISPLAY unset)")
    raise AssertionError("unreachable")  # need() skips or fails


@pytest.fixture(scope="module")
def egl_run(tmp_path_factory, ctx) -> tuple[dict, dict[str, np.ndarray]]:
    """The probe on the default context (EGL), at the GL version the driver announces."""
    info, arrays = _probe(tmp_path_factory.mktemp("egl") / "egl.npz", _env())
    assert info["GL_CONTEXT"] == info["requested_kind"] == "egl"
    return info, arrays


def _pytest_subset(env: dict[str, str], prefix: list[str] = ()) -> str:
    cmd = [*prefix, sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", *SUBSET]
    done = _run(cmd, env, "the GL subset")
    tail = done.stdout.strip().splitlines()[-1]
    print(tail)
    assert " passed" in tail and "failed" not in tail and "error" not in tail and "skipped" not in tail
    return done.stdout


def test_glx_context_on_xvfb(egl_run, tmp_path) -> None:
    if not sys.platform.startswith("linux"):
        need("GLX", f"GLX contexts are tested on Linux (this is {sys.platform})")
    prefix = _xvfb()
    env = _env(**{CONTEXT_ENV: "glx"})
    info, arrays = _probe(tmp_path / "glx.npz", env, prefix)
    assert info["GL_CONTEXT"] == info["requested_kind"] == "glx"
    out = _pytest_subset(env, prefix)
    # test_loader.py prints the session context's kind and renderer: the subset ran on GLX
    assert f"glx: {info['GL_RENDERER']} " in out, out[-2000:]
    if info["GL_RENDERER"] != egl_run[0]["GL_RENDERER"]:  # Xvfb's GLX is Mesa's, beside a GPU's EGL
        need("one GL behind GLX and EGL", f"GLX has {info['GL_RENDERER']}, EGL {egl_run[0]['GL_RENDERER']}")
    assert not _same(arrays, egl_run[1]), _same(arrays, egl_run[1])


def test_gl41_core_as_macos_gives_it(egl_run, tmp_path) -> None:
    if "Mesa" not in egl_run[0]["GL_VERSION"]:
        need(
            "Mesa",
            f"the GL 4.1 path is tested with Mesa's version override; GL is {egl_run[0]['GL_VERSION']}",
        )
    env = _env(**GL41)
    out = _pytest_subset(env)
    assert f"egl: {egl_run[0]['GL_RENDERER']} 4.1 (Core Profile)" in out, out[-2000:]
    info, arrays = _probe(tmp_path / "gl41.npz", env)
    assert info["version_code"] == 410 and info["GL_VERSION"].startswith("4.1 (Core Profile)"), info
    assert info["GL_CONTEXT"] == "egl"
    assert not _same(arrays, egl_run[1]), _same(arrays, egl_run[1])


_WINDOW = """
import imgui_bundle  # (the viewer imports it before glfw)
import glfw
assert glfw.init(), "glfw.init failed"
for hint, value in ((glfw.VISIBLE, False), (glfw.CONTEXT_VERSION_MAJOR, 3), (glfw.CONTEXT_VERSION_MINOR, 3),
                    (glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE), (glfw.OPENGL_FORWARD_COMPAT, True)):
    glfw.window_hint(hint, value)
window = glfw.create_window(64, 48, "lightslab", None, None)
assert window, "no window"
glfw.make_context_current(window)
from lightslab.gl.context import gl_description, window_context
from lightslab.gl.stencil import stencil_gl
ctx = window_context()
stencil = stencil_gl(ctx)
ctx.screen.use()
ctx.clear(0.0, 0.0, 0.0, 0.0)
stencil.clear(5)
stencil.test("==", 5)
ctx.clear(1.0, 1.0, 1.0, 1.0)  # (a clear ignores the stencil test: it only checks the calls run)
stencil.off()
print(gl_description(ctx)["GL_CONTEXT"], ctx.error)
"""


def test_window_context_reaches_the_stencil(ctx) -> None:
    """A context attached to a glfw window (the viewer's): moderngl's own loader of the current
    context gives the stencil calls, with no GL error."""
    if not sys.platform.startswith("linux"):
        need("an X display", f"the window context is tested under Xvfb on Linux (this is {sys.platform})")
    done = _run([*_xvfb(), sys.executable, "-c", _WINDOW], _env(), "a glfw window's context")
    assert done.stdout.split() == ["window", "GL_NO_ERROR"], done.stdout
