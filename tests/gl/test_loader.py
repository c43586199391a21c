"""gl/loader.py and the headless context kinds of gl/context.py: entry points through
moderngl's own loader, contexts chosen per platform, a clear message where none exists."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import moderngl
import pytest

from lightslab.core.errors import GLUnavailableError
from lightslab.gl import context as glmod
from lightslab.gl.context import CONTEXT_ENV, headless_context, headless_kind, headless_kinds
from lightslab.gl.loader import context_kind, gl_loader, native_context

ROOT = Path(__file__).resolve().parents[2]


def test_headless_kinds_per_platform() -> None:
    assert headless_kinds("linux") == ("egl", "glx")
    assert headless_kinds("freebsd14") == ("egl", "glx")
    assert headless_kinds("darwin") == ("cgl",)
    assert headless_kinds("win32") == ("wgl",)


def test_headless_kind_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(glmod, "headless_kinds", lambda: ("egl", "glx"))
    monkeypatch.delenv(CONTEXT_ENV, raising=False)
    assert headless_kind() == "egl"
    monkeypatch.setenv(CONTEXT_ENV, " GLX ")
    assert headless_kind() == "glx"
    monkeypatch.setenv(CONTEXT_ENV, "wgl")
    with pytest.raises(GLUnavailableError) as err:
        headless_kind()
    print(err.value)
    assert f"{CONTEXT_ENV}='wgl'" in str(err.value) and "egl, glx" in str(err.value)
    monkeypatch.setattr(glmod, "headless_kinds", lambda: ("cgl",))
    monkeypatch.setenv(CONTEXT_ENV, "egl")
    with pytest.raises(GLUnavailableError, match=r"has headless contexts cgl"):
        headless_kind()


def test_glx_without_a_display_says_what_to_do(monkeypatch: pytest.MonkeyPatch) -> None:
    def never(**kwargs: object) -> None:
        raise AssertionError("no context may be attempted without a display")

    monkeypatch.setattr(glmod, "_headless", None)  # the session context stays untouched
    monkeypatch.setattr(glmod, "headless_kind", lambda: "glx")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(moderngl, "create_standalone_context", never)
    with pytest.raises(GLUnavailableError) as err:
        headless_context()
    print(err.value)
    msg = str(err.value)
    assert f"{CONTEXT_ENV}=glx needs an X display" in msg and "DISPLAY is not set" in msg
    assert "xvfb-run" in msg and f"{CONTEXT_ENV}=egl" in msg
    assert glmod._headless is None


@pytest.mark.parametrize(
    ("kind", "raised", "backend", "expected"),
    [
        ("egl", Exception("eglInitialize failed (0x3001)"), "egl", "EGL could not create a GL 3.3 core"),
        ("egl", Exception("requested device index 0, but found 0 devices"), "egl", "install Debian packages libegl1"),
        ("glx", Exception("(standalone) XOpenDisplay: cannot open display"), None, "cannot open the X display ':7'"),
        ("glx", Exception("(standalone) glXChooseFBConfig failed"), None, "GLX could not create a GL 3.3 core"),
        ("wgl", Exception("(standalone) wglCreateContextAttribsARB failed"), None, "WGL could not create a GL 3.3"),
        ("cgl", Exception("(standalone) CGLChoosePixelFormat failed"), None, "CGL could not create a GL 3.3"),
        ("cgl", ValueError("Requested OpenGL version 330, got version 210"), None, "GL 3.3 core required, got 2.1"),
    ],
)  # fmt: skip
def test_each_kind_asks_its_backend_and_explains_a_failure(
    monkeypatch: pytest.MonkeyPatch, kind: str, raised: Exception, backend: str | None, expected: str
) -> None:
    """EGL through glcontext's egl backend, the others through the platform's default backend
    (GLX, WGL, CGL); a failure is one GLUnavailableError saying what is missing."""
    asked: list[dict] = []

    def fail(**kwargs: object) -> None:
        asked.append(kwargs)
        raise raised

    monkeypatch.setattr(glmod, "_headless", None)
    monkeypatch.setattr(glmod, "headless_kind", lambda: kind)
    monkeypatch.setenv("DISPLAY", ":7")
    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(GLUnavailableError) as err:
        headless_context()
    print(err.value)
    assert expected in str(err.value)
    assert asked == [{"require": 330, **({"backend": backend} if backend else {})}]
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_the_session_context_is_the_kind_asked_for(ctx) -> None:
    """conftest's context is ``headless_kind()``'s: EGL unless LIGHTSLAB_GL_CONTEXT says
    otherwise (test_context_kinds.py runs this file on GLX)."""
    assert context_kind(ctx) == headless_kind()
    print(f"{context_kind(ctx)}: {ctx.info['GL_RENDERER']} {ctx.info['GL_VERSION']}")


def test_context_kind_of_other_loaders() -> None:
    class DefaultLoader:  # moderngl's loader for a window's context: load_opengl_function only
        def load_opengl_function(self, name: str) -> int:
            return 1

    assert context_kind(SimpleNamespace(mglo=SimpleNamespace(_context=DefaultLoader()))) == "window"
    assert context_kind(SimpleNamespace(mglo=SimpleNamespace())) == "unknown"
    assert context_kind(SimpleNamespace(mglo=SimpleNamespace(_context=object()))) == "unknown"


def test_entry_points_come_from_moderngls_own_loader(ctx) -> None:
    native = native_context(ctx)
    load = gl_loader(ctx)
    for name in ("glStencilFunc", "glTexImage2D", "glEnable", "glFramebufferTexture2D"):
        address = load(name)
        assert address and address == native.load(name), name


def test_without_a_kept_loader_the_current_context_is_detected(monkeypatch: pytest.MonkeyPatch) -> None:
    """A moderngl that keeps no loader on its context: glcontext's default backend attached
    to the current context (detect mode) answers; where it finds none, a clear error."""
    import glcontext

    calls: list[dict] = []

    class Detected:
        def load(self, name: str) -> int:
            return {"glEnable": 0x1234}.get(name, 0)

    def backend(**kwargs: object) -> Detected:
        calls.append(kwargs)
        return Detected()

    bare = SimpleNamespace(mglo=SimpleNamespace())
    monkeypatch.setattr(glcontext, "default_backend", lambda: backend)
    load = gl_loader(bare)
    assert calls == [{"mode": "detect", "glversion": 330}]
    assert load("glEnable") == 0x1234 and load("glNothing") == 0

    def none(**kwargs: object) -> None:
        raise Exception("(detect) glXGetCurrentContext: cannot detect OpenGL context")

    monkeypatch.setattr(glcontext, "default_backend", lambda: none)
    with pytest.raises(GLUnavailableError, match=r"keeps no loader .* finds no current GL context"):
        gl_loader(bare)


def test_a_missing_entry_point_is_named(ctx) -> None:
    from lightslab.gl.stencil import StencilGL

    def partial(name: str) -> int:
        return 0 if name == "glStencilOp" else gl_loader(ctx)(name)

    with pytest.raises(GLUnavailableError, match=r"no glStencilOp \(core since GL 3\.0\)"):
        StencilGL(partial)


_BY_NAME = re.compile(r"\b(CDLL|cdll|WinDLL|windll|find_library|LoadLibrary|dlopen)\b")


def test_no_gl_library_is_loaded_by_name() -> None:
    """Entry points come through moderngl's loader only: no Python file of the project opens
    a library itself (libGL, libEGL, opengl32 or any other) with ctypes."""
    me = Path(__file__).resolve()
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT).parts
        if path == me or parts[0].startswith(".") or "site-packages" in parts or parts[0] == "build":
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if _BY_NAME.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not found, "\n".join(found)
