"""The recent-files list of the viewer's File menu."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

__all__ = ["RecentFiles"]


class RecentFiles:
    """Most recently opened or saved scene files, newest first, kept in a small JSON file
    (``$XDG_CONFIG_HOME/lightslab/recent.json`` by default), written atomically."""

    def __init__(self, path: str | os.PathLike[str] | None = None, limit: int = 8) -> None:
        if path is None:
            root = Path(os.environ.get("XDG_CONFIG_HOME", Path.home() / ".config"))
            path = root / "lightslab" / "recent.json"
        self.path = Path(path)
        self.limit = limit
        self.items: list[str] = []
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            if isinstance(data, list):
                self.items = [str(x) for x in data if isinstance(x, str)][:limit]
        except (OSError, ValueError):
            self.items = []  # a missing or damaged list is only an empty menu

    def add(self, path: str | os.PathLike[str]) -> None:
        """Move ``path`` (made absolute) to the front and save the list."""
        p = str(Path(path).expanduser().resolve())
        self.items = [p] + [x for x in self.items if x != p]
        del self.items[self.limit :]
        self._save()

    def remove(self, path: str) -> None:
        self.items = [x for x in self.items if x != path]
        self._save()

    def _save(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".recent.", suffix=".tmp", dir=self.path.parent)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(self.items, f, indent=1)
            os.replace(tmp, self.path)
        except OSError:
            pass  # an unwritable config folder must not stop the viewer
