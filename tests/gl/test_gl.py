"""GL plumbing on the real EGL context: contexts, limits, timing, program cache, fragment tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import moderngl
import numpy as np
import pytest

from lightslab.core.errors import GLUnavailableError
from lightslab.gl import context as glmod
from lightslab.gl.context import (
    GpuTimer,
    gl_description,
    gl_limits,
    gpu_timer,
    headless_context,
)
from lightslab.gl.shaders import (
    ShaderCache,
    ShaderCompileError,
    ShaderSource,
    default_source,
    run_fragment_test,
)
from lightslab.gl.units import GL_ACTIVE_TEXTURE, GL_TEXTURE0, TextureUnits
from lightslab.image.imageio import srgb_decode, srgb_encode

TEST_SHADERS = Path(__file__).resolve().parents[1] / "shaders"


def shader_source() -> ShaderSource:
    """Test shaders first, then the package (fullscreen_triangle.vert, common.glsl)."""
    return ShaderSource(TEST_SHADERS, *default_source().roots)


# --------------------------------------------------------------------------- contexts


def test_headless_context_is_cached(gl_clean) -> None:
    assert headless_context() is gl_clean
    assert gl_clean.version_code >= 330
    print(gl_description(gl_clean))


@pytest.mark.parametrize(
    ("raised", "expected"),
    [
        (Exception("libEGL.so not loaded"), "no EGL: install Debian packages libegl1"),
        (Exception("eglGetDisplay not found"), "no EGL: install Debian packages libegl1"),
        (Exception("eglInitialize failed (0x3001)"), "EGL could not create a GL 3.3 core"),
        (
            ValueError("Requested OpenGL version 330, got version 310"),
            "GL 3.3 core required, got 3.1",
        ),
        (moderngl.Error("something else"), "OpenGL 3.3 core is unavailable"),
    ],
)
def test_headless_failure_is_one_clear_error(
    monkeypatch: pytest.MonkeyPatch, raised: Exception, expected: str
) -> None:
    def fail(**kwargs: object) -> None:
        raise raised

    monkeypatch.setattr(glmod, "_headless", None)  # the session context stays untouched
    monkeypatch.setattr(glmod, "headless_kind", lambda: "egl")  # the messages of an EGL failure
    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(GLUnavailableError) as err:
        headless_context()
    print(err.value)
    assert expected in str(err.value)
    assert err.value.__cause__ is None and err.value.__suppress_context__
    assert glmod._headless is None


def test_headless_too_old_version_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    class OldContext:
        version_code = 320
        info = {"GL_VERSION": "3.2 Mesa"}
        released = False

        def release(self) -> None:
            OldContext.released = True

    monkeypatch.setattr(glmod, "_headless", None)
    monkeypatch.setattr(glmod, "headless_kind", lambda: "egl")
    monkeypatch.setattr(moderngl, "create_standalone_context", lambda **kw: OldContext())
    with pytest.raises(GLUnavailableError, match=r"GL 3.3 core required, got 3.2 Mesa"):
        headless_context()
    assert OldContext.released


def test_window_context_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(**kwargs: object) -> None:
        raise Exception("glXGetCurrentContext: cannot detect OpenGL context")

    monkeypatch.setattr(moderngl, "create_context", fail)
    with pytest.raises(GLUnavailableError, match="no current OpenGL context"):
        glmod.window_context()


def test_gl_limits_queried(gl_clean) -> None:
    limits = gl_limits(gl_clean)
    print(limits)
    info = gl_clean.info
    assert limits.max_array_layers == info["GL_MAX_ARRAY_TEXTURE_LAYERS"] >= 256
    assert limits.max_3d_size == info["GL_MAX_3D_TEXTURE_SIZE"] >= 256
    assert limits.max_texture_units == info["GL_MAX_TEXTURE_IMAGE_UNITS"] >= 16
    assert limits.max_combined_units >= limits.max_texture_units
    assert limits.max_uniform_block_size >= 16384
    assert limits.max_draw_buffers >= 8 and limits.max_color_attachments >= 8
    assert limits.renderer == info["GL_RENDERER"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        limits.max_3d_size = 1  # type: ignore[misc]


def test_gl_description_names_the_device(gl_clean) -> None:
    """What a benchmark report records: the context's own renderer, version and vendor strings
    (not another context's or a default), and the llvmpipe thread setting."""
    desc = gl_description(gl_clean)
    info = gl_clean.info
    assert set(desc) == {"GL_RENDERER", "GL_VERSION", "GL_VENDOR", "GL_CONTEXT", "LP_NUM_THREADS"}
    for key in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR"):
        assert desc[key] == info[key] and desc[key], key
    assert desc["GL_CONTEXT"] == glmod.headless_kind()  # the kind asked for is the kind made
    assert desc["GL_VERSION"].startswith(str(gl_clean.version_code // 100))


def test_gpu_timer_measures_rendering(gl_clean) -> None:
    """The timer's results, not its speed (timings live in bench/): a pass measured with a
    query has a GPU time, positive and within the wall time around it; without a query, or
    nested inside another timer (queries cannot nest), only the wall time."""
    cache = ShaderCache(gl_clean, shader_source())

    def timed(size: int) -> GpuTimer:
        with gpu_timer(gl_clean) as t:
            run_fragment_test(
                gl_clean,
                "define_value.frag",
                {"u_scale": 1.0},
                (size, size),
                {"VALUE": 1.0},
                cache=cache,
            )
        return t

    try:
        timed(32)  # warm-up: compiles the program (llvmpipe reports no valid query here)
        t = timed(256)
        print(f"256x256: {t}")
        assert t.gpu_seconds is not None and 0 < t.gpu_seconds <= t.seconds + 1e-3
        with gpu_timer(gl_clean, query=False) as t:
            pass
        assert t.gpu_seconds is None and t.seconds >= 0
        with gpu_timer(gl_clean) as outer:
            with gpu_timer(gl_clean) as inner:  # queries cannot nest: inner is wall time only
                pass
        assert outer.gpu_seconds is not None and inner.gpu_seconds is None
    finally:
        cache.release()


# --------------------------------------------------------------------------- program cache


def test_program_cache_keys(gl_clean) -> None:
    cache = ShaderCache(gl_clean, shader_source())
    try:
        a = cache.program("fullscreen_triangle.vert", "define_value.frag", defines={"VALUE": 1})
        b = cache.program("fullscreen_triangle.vert", "define_value.frag", defines={"VALUE": 1})
        c = cache.program("fullscreen_triangle.vert", "define_value.frag", defines={"VALUE": 2})
        d = cache.program("fullscreen_triangle.vert", "define_value.frag", defines={"VALUE": True})
        assert a is b and a is not c
        assert d is a  # True and 1 produce the same '#define VALUE 1'
        assert len(cache) == 2
    finally:
        cache.release()


def test_transform_feedback_program(gl_clean) -> None:
    """fragment=None + varyings: the form bake uses for GPU-side vertex processing."""
    cache = ShaderCache(gl_clean, shader_source())
    src = dst = vao = None
    try:
        prog = cache.program("tf_double.vert", None, defines={"SHIFT": 0.5}, varyings=["out_value"])
        values = np.arange(8, dtype=np.float32)
        src = gl_clean.buffer(values.tobytes())
        dst = gl_clean.buffer(reserve=values.nbytes)
        vao = gl_clean.vertex_array(prog, [(src, "f", "in_value")])
        vao.transform(dst, moderngl.POINTS, vertices=8)
        out = np.frombuffer(dst.read(), dtype=np.float32)
        np.testing.assert_array_equal(out, 2.0 * values + 0.5)
    finally:
        for obj in (vao, src, dst):
            if obj is not None:
                obj.release()
        cache.release()


def test_compile_error_points_to_included_file(gl_clean) -> None:
    cache = ShaderCache(gl_clean, shader_source())
    try:
        with pytest.raises(ShaderCompileError) as err:
            cache.program("fullscreen_triangle.vert", "broken.frag", defines={"X": 1})
        msg = str(err.value)
        print(msg)
        assert err.value.stage == "fragment_shader"
        assert "broken_part.glsl:3(" in msg  # Mesa: file:line(column)
        assert "broken.frag:3(" not in msg  # Mesa's source-0 quirk is undone by LINE_BASE
        assert msg.count(">    3 |") == 1
        assert ">    3 |     return undeclared_thing;" in msg
    finally:
        cache.release()


def test_hot_reload_keeps_last_good_program(gl_clean, tmp_path: Path) -> None:
    frag = tmp_path / "live.frag"
    frag.write_text("#version 330 core\nout vec4 frag;\nvoid main() { frag = vec4(0.25); }\n")
    cache = ShaderCache(gl_clean, ShaderSource(tmp_path, *default_source().roots))
    try:
        first, err = cache.try_program("fullscreen_triangle.vert", "live.frag")
        assert err is None and first is not None
        frag.write_text("#version 330 core\nout vec4 frag;\nvoid main() { frag = oops; }\n")
        cache.invalidate()
        kept, err = cache.try_program("fullscreen_triangle.vert", "live.frag")
        assert kept is first
        assert isinstance(err, ShaderCompileError) and "live.frag:3(" in str(err)
        frag.write_text("#version 330 core\nout vec4 frag;\nvoid main() { frag = vec4(0.5); }\n")
        cache.invalidate()
        fixed, err = cache.try_program("fullscreen_triangle.vert", "live.frag")
        assert err is None and fixed is not first
        out = run_fragment_test(gl_clean, "live.frag", size=(2, 2), cache=cache)
        assert np.all(out == np.float32(0.5))
    finally:
        cache.release()


# --------------------------------------------------------------------------- fragment tests


def test_fragment_writes_define_exactly(run_fragment) -> None:
    value = 0.123456789
    width, height = 5, 3
    out = run_fragment(
        "define_value.frag",
        {"u_scale": 2.0},
        (width, height),
        {"VALUE": value},
        source=shader_source(),
    )
    assert out.shape == (height, width, 4) and out.dtype == np.float32
    y, x = np.mgrid[0:height, 0:width]
    want_r = np.float32(value) * np.float32(2.0)
    err_r = np.abs(out[..., 0] - want_r).max()
    err_uv = max(
        np.abs(out[..., 1] - (x + 0.5) / width).max(),
        np.abs(out[..., 2] - (y + 0.5) / height).max(),
    )
    print(f"define error {err_r:.2e}, uv error {err_uv:.2e}")
    assert err_r == 0.0  # a float32 define times 2: exact
    assert err_uv <= 1e-7  # measured 7.75e-8 on llvmpipe
    # GL order: row y of the array is gl_FragCoord.y = y + 0.5 (row 0 at the bottom)
    np.testing.assert_array_equal(out[..., 3], (x + 0.5) + 1000.0 * (y + 0.5))


def test_glsl_srgb_matches_numpy(run_fragment, gl_clean, rng) -> None:
    """common.glsl's srgb_encode / srgb_decode against the NumPy mirror in imageio."""
    size = 32
    values = rng.random((size, size)).astype(np.float32)
    values[0, :8] = [0.0, 0.0031308, 0.00313, 0.0032, 0.04045, 0.0405, 1.0, 0.5]
    tex = gl_clean.texture((size, size), 1, values.tobytes(), dtype="f4")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    try:
        out = run_fragment(
            "srgb_check.frag",
            None,
            (size, size),
            None,
            textures={"u_values": tex},
            source=shader_source(),
        )
    finally:
        tex.release()
    v64 = values.astype(np.float64)
    err_enc = np.abs(out[..., 0] - srgb_encode(v64)).max()
    err_dec = np.abs(out[..., 1] - srgb_decode(v64)).max()
    err_vec = np.abs(out[..., 2] - out[..., 0]).max()
    print(f"GLSL vs NumPy: encode {err_enc:.2e}, decode {err_dec:.2e}, vec3 {err_vec:.1e}")
    assert err_enc <= 3e-7  # measured 2.05e-7 on llvmpipe
    assert err_dec <= 4e-7  # measured 3.19e-7
    assert err_vec == 0.0
    assert np.all(out[..., 3] == np.float32(1e-6))


@pytest.mark.parametrize("multi_bind", [True, False])
def test_units_unbind_leaves_the_others_and_the_active_unit(gl_clean, multi_bind) -> None:
    """``TextureUnits.unbind``, by runs of units (``glBindTextures``, which llvmpipe has, as
    ARB_multi_bind in a 4.1 context too) and unit by unit: the units named hold no texture of either target afterwards, every other
    unit keeps its own, and the active unit is the one active before."""
    units = TextureUnits(gl_clean, multi_bind=multi_bind)
    has = gl_clean.version_code >= 440 or "GL_ARB_multi_bind" in gl_clean.extensions
    assert (units._bind_textures is not None) == (multi_bind and has)
    flat = gl_clean.texture((2, 2), 4)
    layers = gl_clean.texture_array((2, 2, 2), 4)
    try:
        for unit in range(12):
            (flat if unit % 2 else layers).use(unit)
        flat.use(13)
        layers.use(13)
        units._f["glActiveTexture"](GL_TEXTURE0 + 5)
        gone = {1, 2, 3, 7, 9, 10, 13}
        units.unbind(gone)
        assert units._get(GL_ACTIVE_TEXTURE) == GL_TEXTURE0 + 5
        for unit in range(14):
            held = units.bound(unit)
            if unit in gone or unit == 12:
                assert held == {}, unit
            else:
                expect = {"2d": flat.glo} if unit % 2 else {"2d_array": layers.glo}
                assert held == expect, unit
    finally:
        flat.release()
        layers.release()
