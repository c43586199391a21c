"""The suite fails when it should: under CI a missing GL driver or any skipped test fails
the run (``conftest.need`` and ``pytest_sessionfinish``), outside CI they skip with a reason."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _pytest(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    full = {**os.environ, **env}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
        cwd=cwd, env=full, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_no_gl_driver_fails_under_ci_and_skips_outside() -> None:
    nowhere = {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent.json"}
    ci = _pytest([str(TESTS / "gl" / "test_stencil.py")], TESTS.parent, CI="true", **nowhere)
    print(ci.stdout[-400:])
    assert ci.returncode != 0 and "missing headless OpenGL" in ci.stdout
    local = _pytest([str(TESTS / "gl" / "test_stencil.py"), "-rs"], TESTS.parent, CI="", **nowhere)
    assert local.returncode == 0 and "SKIPPED" in local.stdout and "missing headless OpenGL" in local.stdout


def test_any_skip_fails_a_ci_run(tmp_path: Path) -> None:
    shutil.copy(TESTS / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_one.py").write_text(
        "import pytest\n\ndef test_runs():\n    pass\n\ndef test_skips():\n    pytest.skip('not here')\n"
    )
    assert _pytest([], tmp_path, CI="").returncode == 0
    ci = _pytest([], tmp_path, CI="true")
    assert ci.returncode != 0 and "CI: skipped test test_one.py::test_skips" in ci.stdout
