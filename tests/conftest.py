"""Shared fixtures: one EGL context per session, GL error checks, seeded RNG, assets, diffs.

Fixtures
--------
ctx            session-wide headless moderngl context (see ``need`` when EGL is missing)
gl_clean       the same context, asserting ``ctx.error == "GL_NO_ERROR"`` before and after
rng            ``np.random.default_rng(1234)``, fresh per test
assets_dir     the meshes shipped with the package (or $LIGHTSLAB_ASSETS)
strict_fp      ``np.seterr(all="raise")`` for the test, so NaNs and overflows cannot hide
run_fragment   ``run_fragment(fragment, uniforms=None, size=(4, 4), defines=None, **kw)``:
               ``lightslab.gl.shaders.run_fragment_test`` bound to the session context,
               with a GL error check; extra roots for test shaders via ``source=``
diff_on_failure  the ``write_diff_on_failure`` function below

Helpers
-------
need(capability, detail)
    For a test that cannot run without something of the machine (GL, Xvfb, the console
    script): outside CI it skips with "missing <capability>: <detail>"; under CI (``CI`` set
    and not "false"/"0") it fails the test, so a broken CI machine cannot pass by skipping.
write_diff_on_failure(name, got, want, outdir=None) -> list[Path]
    For golden tests: writes <name>_got.png, <name>_want.png, <name>_diff.png into
    tests/_failures/ (git-ignored). Call it just before the failing assert.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from lightslab.core.errors import GLUnavailableError

TESTS_DIR = Path(__file__).resolve().parent
FAILURES_DIR = TESTS_DIR / "_failures"


def in_ci() -> bool:
    """True on a CI run (``CI`` set to anything but an empty string, "0" or "false")."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def need(capability: str, detail: str) -> None:
    """Skip (outside CI) or fail (under CI) a test that lacks ``capability`` of the machine."""
    message = f"missing {capability}: {detail}"
    if in_ci():
        pytest.fail(f"{message} (CI must provide it; see .ci/run)", pytrace=False)
    pytest.skip(message)


def pytest_configure(config) -> None:
    """Tests never read or write the user's config folder (the viewer keeps its layout there)."""
    import tempfile

    config.lightslab_config_home = tempfile.mkdtemp(prefix="lightslab-test-config-")
    os.environ["XDG_CONFIG_HOME"] = config.lightslab_config_home


def pytest_unconfigure(config) -> None:
    import shutil

    shutil.rmtree(getattr(config, "lightslab_config_home", ""), ignore_errors=True)


def pytest_sessionfinish(exitstatus, session) -> None:
    """Under CI a skipped test is a failure of the run: green must mean everything ran."""
    if not in_ci() or exitstatus != 0:
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter is not None else []
    if skipped:
        for report in skipped:
            reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
            print(f"\nCI: skipped test {report.nodeid}: {reason}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture(scope="session")
def ctx() -> Iterator[object]:
    """One EGL context for the whole session (creating one per test would dominate runtime)."""
    from lightslab.gl.context import headless_context, release_headless_context

    try:
        context = headless_context()
    except GLUnavailableError as exc:
        need("headless OpenGL", str(exc))
    yield context
    release_headless_context()


@pytest.fixture
def gl_clean(ctx):
    """The session context, failing the test if it leaves a GL error behind."""
    before = ctx.error
    assert before == "GL_NO_ERROR", f"GL error left by an earlier test: {before}"
    yield ctx
    after = ctx.error
    assert after == "GL_NO_ERROR", f"GL error during the test: {after}"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def strict_fp() -> Iterator[None]:
    old = np.seterr(all="raise")
    try:
        yield
    finally:
        np.seterr(**old)


@pytest.fixture(scope="session")
def assets_dir() -> Path:
    """The real meshes the package ships (or $LIGHTSLAB_ASSETS); a missing folder is an error."""
    from lightslab.core.scene_load import find_assets_dir

    path = find_assets_dir()
    assert path.is_dir(), f"assets folder {path} not found"
    return path


@pytest.fixture
def run_fragment(gl_clean) -> Callable[..., np.ndarray]:
    from lightslab.gl.shaders import run_fragment_test

    def run(fragment: str, uniforms=None, size=(4, 4), defines=None, **kwargs) -> np.ndarray:
        return run_fragment_test(gl_clean, fragment, uniforms, size, defines, **kwargs)

    return run


def _as_png8(image: np.ndarray) -> np.ndarray:
    from lightslab.image.imageio import to_png8

    arr = np.asarray(image)
    if arr.dtype == np.uint8:
        return arr
    return to_png8(np.nan_to_num(arr.astype(np.float64), nan=1.0))


def write_diff_on_failure(
    name: str, got: np.ndarray, want: np.ndarray, outdir: Path | None = None
) -> list[Path]:
    """Write got / want / diff PNGs (linear float or uint8 sRGB inputs) for a failing test.

    The diff is |got - want| on 8-bit values, stretched so the largest difference is white.
    """
    from PIL import Image

    outdir = Path(outdir) if outdir is not None else FAILURES_DIR
    outdir.mkdir(parents=True, exist_ok=True)
    g, w = _as_png8(got), _as_png8(want)
    paths = [outdir / f"{name}_got.png", outdir / f"{name}_want.png"]
    Image.fromarray(g).save(paths[0])
    Image.fromarray(w).save(paths[1])
    if g.shape == w.shape:
        diff = np.abs(g.astype(np.int16) - w.astype(np.int16))
        scale = 255.0 / max(int(diff.max()), 1)
        paths.append(outdir / f"{name}_diff.png")
        Image.fromarray(np.clip(diff * scale, 0, 255).astype(np.uint8)).save(paths[2])
    print("wrote", ", ".join(str(p) for p in paths))
    return paths


@pytest.fixture
def diff_on_failure() -> Callable[..., list[Path]]:
    return write_diff_on_failure


@pytest.fixture(scope="session")
def demo_bundle(tmp_path_factory, ctx):
    """(scene, bundle) of the shipped demo scene, baked once per test session at its own
    resolutions (the defaults a user gets)."""
    from lightslab.bake.baker import bake_scene
    from lightslab.bake.bundle import write_bundle
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.demo import load_demo_scene

    scene = load_demo_scene()
    path = tmp_path_factory.mktemp("demo") / "demo.lsb"
    write_bundle(path, bake_scene(scene, ctx=ctx, progress=False))
    return scene, read_bundle(path)


@pytest.fixture(scope="session")
def assets_bundle(tmp_path_factory, ctx):
    """(scene, bundle) of the real-assets scene, baked once per session at default resolutions."""
    from lightslab.bake.baker import bake_scene
    from lightslab.bake.bundle import write_bundle
    from lightslab.bake.bundle_read import read_bundle
    from lightslab.core.demo import load_assets_scene

    scene = load_assets_scene()
    path = tmp_path_factory.mktemp("assets") / "assets.lsb"
    write_bundle(path, bake_scene(scene, ctx=ctx, progress=False))
    return scene, read_bundle(path)
