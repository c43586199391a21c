"""Where ``lightslab bench`` writes: only a full run replaces the committed report."""

from __future__ import annotations

from pathlib import Path

from lightslab.bench.run import FULL_RESULTS, report_folder


def test_quick_run_never_writes_the_committed_results(tmp_path: Path) -> None:
    first, second = report_folder(quick=True, out=None), report_folder(quick=True, out=None)
    try:
        assert first.is_dir() and not any(first.iterdir())
        assert first.resolve() != FULL_RESULTS.resolve()
        assert second != first  # a new folder each run
    finally:
        first.rmdir()
        second.rmdir()
    assert report_folder(quick=False, out=None) == FULL_RESULTS
    assert report_folder(quick=True, out=tmp_path) == tmp_path
    assert report_folder(quick=False, out=tmp_path / "r") == tmp_path / "r"
