"""Errors that the command line turns into exit status 2 (bad input) with one clear message."""

from __future__ import annotations


class LightslabError(Exception):
    """Base class: a problem the user can fix; the CLI prints the message and exits with 2."""


class SceneError(LightslabError):
    """A scene file (or a mesh it names) is invalid. The message names the file, key and expectation."""

    def __init__(self, file: str, key: str, expected: str) -> None:
        self.file = str(file)
        self.key = key
        self.expected = expected
        super().__init__(f"{self.file}: {key}: {expected}")


class MeshError(LightslabError):
    """A mesh file cannot be used (unreadable, empty, NaN vertices...)."""


class BundleError(LightslabError):
    """A bundle is missing, truncated, corrupt, of another version or does not match the scene."""


class GLUnavailableError(LightslabError):
    """No usable OpenGL (>= 3.3 core) could be created; the message says what is missing."""


class GLLimitError(LightslabError):
    """A request exceeds a limit of the GL device (array layers, 3D size, texture units, memory)."""
