"""Finishing files written through a temp file in their folder."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["publish"]


def publish(tmp: str | os.PathLike[str], path: str | os.PathLike[str] | Path) -> None:
    """Give a finished temp file the permissions a new file gets (``tempfile.mkstemp`` makes
    it 0600: readable by its owner alone), then rename it over ``path``."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
