"""GLSL files from ``shaders/``: a small preprocessor, a program cache and a fragment test helper.

GLSL lives in files, never in Python strings, so every shader is loaded by name through
``ShaderSource`` (``importlib.resources`` on ``lightslab.shaders``). The preprocessor does
what GLSL 330 lacks and nothing more:

* ``#version`` must be line 1 of the top-level file (the GL requires it first); a program
  request may name another version (``version="430 core"``), which then replaces that line,
  so one file serves programs of several GLSL versions (the shaders are written for 330 core);
* defines are injected right after it (feature switches are defines, not string edits);
* ``#include "name.glsl"`` is resolved recursively, once per file, with a cycle guard;
* ``#line LINE SOURCE`` directives keep compiler messages pointing at the right file and
  line. GLSL 330 numbers source strings instead of naming files, so each expansion keeps a
  table index -> file name, and ``ShaderCompileError`` maps messages back through it.
  Mesa reports source string 0 for some errors (undeclared identifiers) while the line is
  right, so the file index is also encoded in the line: line n of file i is emitted as
  ``i * LINE_BASE + n`` (file 0, the top-level shader, keeps its own numbers).

This module is imported by ``bake`` as well as ``viewer``; it must import nothing else from
``viewer``.
"""

from __future__ import annotations

import functools
import importlib.resources
import math
import numbers
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import moderngl
import numpy as np

from lightslab.core.errors import LightslabError

__all__ = [
    "DEFINES_NAME",
    "LINE_BASE",
    "Preprocessed",
    "ShaderCache",
    "ShaderCompileError",
    "ShaderError",
    "ShaderSource",
    "ShaderSourceError",
    "clear_source_cache",
    "default_source",
    "format_define",
    "load_source",
    "run_fragment_test",
]

LINE_BASE = 100_000
"""Emitted line = file index * LINE_BASE + line in that file (see module docstring)."""

DEFINES_NAME = "<defines>"
"""Pseudo file name under which injected ``#define`` lines appear in compiler messages."""

FULLSCREEN_VERTEX = "fullscreen_triangle.vert"
"""Attribute-less vertex shader covering the viewport with one triangle (``v_uv`` in [0,1])."""

_VERSION_RE = re.compile(r"^\s*#\s*version\b")
_INCLUDE_RE = re.compile(r"^\s*#\s*include\b(.*)$")
_INCLUDE_ARG_RE = re.compile(r'^\s*"([^"]+)"\s*(//.*)?$')
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_VERSION_ARG_RE = re.compile(r"^[1-9][0-9]{2}( (core|compatibility|es))?$")
_LINE_RE = re.compile(r"^#line (\d+) (\d+)$")
# Compiler message locations: Mesa "0:12(5):", NVIDIA "0(12) :", AMD / Intel "ERROR: 0:12:".
_LOCATION_RES = (
    re.compile(r"(?P<src>\d+):(?P<line>\d+)\((?P<col>\d+)\)"),
    re.compile(r"(?P<src>\d+)\((?P<line>\d+)\)(?=\s*:)"),
    re.compile(r"(?<=ERROR: )(?P<src>\d+):(?P<line>\d+)(?=:)"),
)
_STAGE_RE = re.compile(r"^(vertex_shader|fragment_shader|geometry_shader)\s*$", re.MULTILINE)


class ShaderError(LightslabError):
    """Base class of shader problems; ``try_program`` catches exactly these."""


class ShaderSourceError(ShaderError):
    """A shader file cannot be preprocessed: missing, no ``#version`` first, include cycle."""


class ShaderCompileError(ShaderError):
    """The GL refused a program. The message names file:line and shows the numbered source."""

    def __init__(self, message: str, stage: str | None = None) -> None:
        self.stage = stage
        super().__init__(message)


# --------------------------------------------------------------------------- sources


@functools.cache
def _read_text(root: Traversable, name: str) -> str | None:
    """File text (cached: every program of a frame includes the same few files), or None."""
    node = root.joinpath(*name.split("/"))
    if not node.is_file():
        return None
    return node.read_text(encoding="utf-8")


def clear_source_cache() -> None:
    """Forget cached file texts so the next load rereads the disk (shader hot reload)."""
    _read_text.cache_clear()


def format_define(name: str, value: object) -> str:
    """The ``#define`` line for one define; bool -> 1/0, None -> a bare flag define."""
    if not isinstance(name, str) or not _IDENT_RE.match(name):
        raise ShaderSourceError(f"define name {name!r}: expected a GLSL identifier")
    if value is None:
        return f"#define {name}"
    if isinstance(value, bool | np.bool_):
        text = "1" if value else "0"
    elif isinstance(value, numbers.Integral):
        text = str(int(value))
    elif isinstance(value, numbers.Real):
        v = float(value)
        if not math.isfinite(v):
            raise ShaderSourceError(f"define {name}: expected a finite number, got {value!r}")
        text = repr(v)  # shortest round-trip form; always has '.' or 'e', a valid GLSL float
    elif isinstance(value, str):
        if "\n" in value or "\r" in value:
            raise ShaderSourceError(f"define {name}: expected a single-line value")
        text = value
    else:
        raise ShaderSourceError(
            f"define {name}: expected bool, int, float, str or None, got {type(value).__name__}"
        )
    return f"#define {name} {text}".rstrip()


def _checked_version(version: str | None) -> str | None:
    """``version`` as the text after ``#version`` (e.g. "430 core"), or None to keep line 1."""
    if version is None:
        return None
    if not isinstance(version, str) or not _VERSION_ARG_RE.match(version.strip()):
        raise ShaderSourceError(f"version {version!r}: expected a GLSL version such as '430 core'")
    return version.strip()


def _normalized_defines(defines: Mapping[str, object] | None) -> tuple[tuple[str, str], ...]:
    """Defines as sorted (name, line) pairs: a stable text and a hashable cache key."""
    if not defines:
        return ()
    return tuple(sorted((name, format_define(name, value)) for name, value in defines.items()))


@dataclass(frozen=True)
class Preprocessed:
    """One expanded shader stage and what is needed to map compiler messages back."""

    text: str
    """The source handed to the GL."""
    files: tuple[str, ...]
    """Source-string number -> file name (``DEFINES_NAME`` for the injected defines)."""
    sources: tuple[str, ...]
    """Source-string number -> that file's original text (for numbered excerpts)."""

    def resolve(self, source_number: int, line: int) -> tuple[int, int]:
        """(file index, line in that file) of a compiler-reported location."""
        if line >= LINE_BASE:  # trust the line: Mesa sometimes reports source string 0
            return line // LINE_BASE, line % LINE_BASE
        return source_number, line

    def location(self, source_number: int, line: int) -> str:
        """``file:line`` for a compiler location, or the raw numbers when out of range."""
        index, n = self.resolve(source_number, line)
        if 0 <= index < len(self.files):
            return f"{self.files[index]}:{n}"
        return f"{source_number}:{line}"

    def excerpt(self, source_number: int, line: int, context: int = 2) -> str:
        """Numbered lines around ``line`` of that file, the offending one marked with '>'."""
        source_number, line = self.resolve(source_number, line)
        if not 0 <= source_number < len(self.sources):
            return ""
        lines = self.sources[source_number].splitlines()
        lo, hi = max(1, line - context), min(len(lines), line + context)
        out = [f"  {self.files[source_number]}:"]
        for n in range(lo, hi + 1):
            mark = ">" if n == line else " "
            out.append(f"  {mark}{n:5d} | {lines[n - 1]}")
        return "\n".join(out)

    def file_lines(self) -> Iterator[tuple[str, int, str]]:
        """Every line of ``text`` but the ``#line`` markers, as (file, line in that file, line)."""
        index, number = 0, 1
        for line in self.text.splitlines():
            m = _LINE_RE.match(line)
            if m is not None:
                index, number = int(m.group(2)), int(m.group(1)) % LINE_BASE
                continue
            yield self.files[index], number, line
            number += 1


def shader_folder() -> Path:
    """The folder of the project's GLSL files (the ``lightslab.shaders`` package)."""
    return Path(str(importlib.resources.files("lightslab.shaders")))


class ShaderSource:
    """Finds GLSL files by name under one or more roots (the ``shaders/`` package by default).

    Several roots act like an include path: a name is looked up in each root in order. Tests
    pass a temporary directory, optionally followed by ``default_source().roots`` to reach the
    project's shared includes.
    """

    def __init__(self, *roots: Path | Traversable) -> None:
        package = importlib.resources.files("lightslab.shaders")
        self.roots: tuple[Traversable, ...] = roots or (package,)

    def read(self, name: str, *, included_from: str | None = None) -> str:
        """Text of one file; a missing file names the file, who asked and where we looked."""
        if not name or name.startswith("/") or ".." in name.split("/"):
            raise ShaderSourceError(f"shader {name!r}: expected a relative name inside shaders/")
        for root in self.roots:
            text = _read_text(root, name)
            if text is not None:
                return text
        where = ", ".join(str(r) for r in self.roots)
        asker = f"{included_from}: #include " if included_from else "shader "
        raise ShaderSourceError(f'{asker}"{name}": file not found (searched {where})')

    def preprocess(
        self, name: str, defines: Mapping[str, object] | None = None, version: str | None = None
    ) -> Preprocessed:
        """Expand ``name``: ``#version`` line (``version``, e.g. "430 core", replaces the file's),
        defines, then includes with ``#line`` markers."""
        version = _checked_version(version)
        text = self.read(name)
        lines = text.splitlines()
        if not lines or not _VERSION_RE.match(lines[0]):
            raise ShaderSourceError(f"{name}:1: expected '#version ...' as the first line")
        files: list[str] = [name]
        sources: list[str] = [text]
        out: list[str] = [f"#version {version}" if version else lines[0].strip()]
        define_lines = [line for _, line in _normalized_defines(defines)]
        if define_lines:
            files.append(DEFINES_NAME)
            sources.append("\n".join(define_lines))
            out.append(f"#line {(len(files) - 1) * LINE_BASE + 1} {len(files) - 1}")
            out.extend(define_lines)
        out.append("#line 2 0")
        included: set[str] = {name}
        self._expand(name, lines[1:], 2, 0, [name], included, files, sources, out)
        return Preprocessed("\n".join(out) + "\n", tuple(files), tuple(sources))

    def _expand(
        self,
        name: str,
        lines: Sequence[str],
        first_line: int,
        index: int,
        stack: list[str],
        included: set[str],
        files: list[str],
        sources: list[str],
        out: list[str],
    ) -> None:
        for offset, line in enumerate(lines):
            number = first_line + offset
            if _VERSION_RE.match(line):
                raise ShaderSourceError(
                    f"{name}:{number}: '#version' is allowed only on line 1 of a top-level shader"
                )
            m = _INCLUDE_RE.match(line)
            if m is None:
                # moderngl substitutes '#include "x"' anywhere in the text (even in comments)
                # from ctx.includes; defuse leftovers so only this preprocessor resolves them.
                out.append(line.replace("#include", "# include") if "#include" in line else line)
                continue
            arg = _INCLUDE_ARG_RE.match(m.group(1))
            if arg is None:
                raise ShaderSourceError(f'{name}:{number}: expected #include "file.glsl"')
            child = arg.group(1)
            if child in stack:
                cycle = " -> ".join([*stack[stack.index(child) :], child])
                raise ShaderSourceError(f"{name}:{number}: #include cycle: {cycle}")
            if child in included:
                out.append(f"// {child} already included")
                continue
            child_text = self.read(child, included_from=f"{name}:{number}")
            included.add(child)
            files.append(child)
            sources.append(child_text)
            child_index = len(files) - 1
            out.append(f"#line {child_index * LINE_BASE + 1} {child_index}")
            stack.append(child)
            self._expand(child, child_text.splitlines(), 1, child_index, stack, included, files, sources, out)
            stack.pop()
            out.append(f"#line {index * LINE_BASE + number + 1} {index}")


@functools.lru_cache(maxsize=1)
def default_source() -> ShaderSource:
    """The project's ``shaders/`` package."""
    return ShaderSource()


def load_source(name: str, defines: Mapping[str, object] | None = None, version: str | None = None) -> str:
    """Preprocessed text of ``shaders/<name>`` with ``defines`` (see module docstring)."""
    return default_source().preprocess(name, defines, version).text


# --------------------------------------------------------------------------- compile errors


def _map_compile_error(message: str, stages: Mapping[str, Preprocessed]) -> ShaderCompileError:
    """Rewrite 'S:L' locations of a GL log into file:line and append the numbered lines."""
    m = _STAGE_RE.search(message)
    stage = m.group(1) if m else None
    pre = stages.get(stage) if stage else None
    if pre is None:
        names = ", ".join(f"{s}={p.files[0]}" for s, p in stages.items())
        return ShaderCompileError(f"GLSL program failed ({names}):\n{message.strip()}", stage)
    refs: list[tuple[int, int]] = []

    def repl(match: re.Match[str]) -> str:
        src, line = int(match.group("src")), int(match.group("line"))
        if pre.resolve(src, line) not in [pre.resolve(*r) for r in refs]:
            refs.append((src, line))
        col = match.groupdict().get("col")
        return pre.location(src, line) + (f"({col})" if col else "")

    mapped = message.strip()
    for pattern in _LOCATION_RES:
        mapped, n = pattern.subn(repl, mapped)
        if n:
            break
    excerpts = [pre.excerpt(src, line) for src, line in refs[:6]]
    body = "\n".join(e for e in excerpts if e)
    text = f"{stage} of {pre.files[0]} failed to compile:\n{mapped}"
    if body:
        text += "\n\n" + body
    return ShaderCompileError(text, stage)


# --------------------------------------------------------------------------- program cache

_Key = tuple[str | None, str | None, str | None, tuple[tuple[str, str], ...], tuple[str, ...], str | None]


class ShaderCache:
    """Compiled programs of one context, cached by (files, defines, varyings, version).

    Programs are owned by the cache: callers never release them; ``release()`` does. For hot
    reload, ``invalidate()`` marks everything stale and rereads files on the next request; the
    previous program stays valid (and is returned by ``try_program`` while the new one fails)
    until ``release()``. Rebuild vertex arrays when ``program()`` returns a new object.

    ``defines`` are added to every program's (a request's define of the same name keeps its
    value) and ``version`` is the ``#version`` of every program whose request names none: a
    cache swapped in for a renderer's compiles that renderer's programs in another variant.
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        source: ShaderSource | None = None,
        *,
        defines: Mapping[str, object] | None = None,
        version: str | None = None,
    ) -> None:
        self.ctx = ctx
        self.source = source if source is not None else default_source()
        _normalized_defines(defines)  # a bad define fails here, not at the first program
        self.defines: dict[str, object] = dict(defines or {})
        self.version = _checked_version(version)
        self._programs: dict[_Key, moderngl.Program] = {}
        self._stages: dict[_Key, dict[str, Preprocessed]] = {}
        self._keys: dict[tuple, _Key] = {}
        self._stale: set[_Key] = set()
        self._retired: list[moderngl.Program] = []

    def _request(self, defines: Mapping[str, object] | None, version: str | None) -> tuple[Any, str | None]:
        """A request's defines and version with the cache's own added."""
        if self.defines:
            defines = {**self.defines, **(defines or {})}
        return defines, version or self.version

    def _key(
        self,
        vertex: str | None,
        fragment: str | None,
        geometry: str | None,
        defines: Mapping[str, object] | None,
        version: str | None,
        varyings: Sequence[str] | None,
    ) -> _Key:
        # The renderers ask for the same few programs every frame: the defines' text is made
        # once per distinct set (formatting them took 0.18 ms a frame for the light field's four).
        # (with each value's type: 1, 1.0 and True are equal keys but different text)
        items = tuple((k, type(v), v) for k, v in defines.items()) if defines else ()
        raw = (vertex, fragment, geometry, items, tuple(varyings or ()), version)
        try:
            return self._keys[raw]
        except KeyError:
            pass
        except TypeError:  # an unhashable define value: formatting reports it
            raw = None
        key = (vertex, fragment, geometry, _normalized_defines(defines), tuple(varyings or ()), version)
        if raw is not None:
            if len(self._keys) > 256:
                self._keys.clear()
            self._keys[raw] = key
        return key

    def program(
        self,
        vertex: str,
        fragment: str | None,
        geometry: str | None = None,
        defines: Mapping[str, object] | None = None,
        varyings: Sequence[str] | None = None,
        version: str | None = None,
    ) -> moderngl.Program:
        """The program for these files and defines, compiled on first use.

        ``fragment`` may be None for transform-feedback programs (then give ``varyings``).
        ``version`` (e.g. "430 core") replaces the ``#version`` line of every stage.
        Raises ShaderSourceError / ShaderCompileError with file:line messages.
        """
        defines, version = self._request(defines, version)
        key = self._key(vertex, fragment, geometry, defines, version, varyings)
        cached = self._programs.get(key)
        if cached is not None and key not in self._stale:
            return cached
        program, stages = self._compile(vertex, fragment, geometry, defines, varyings, version)
        if cached is not None:
            self._retired.append(cached)
        self._programs[key] = program
        self._stages[key] = stages
        self._stale.discard(key)
        return program

    def try_program(
        self,
        vertex: str,
        fragment: str | None,
        geometry: str | None = None,
        defines: Mapping[str, object] | None = None,
        varyings: Sequence[str] | None = None,
        version: str | None = None,
    ) -> tuple[moderngl.Program | None, ShaderError | None]:
        """Like ``program`` but never raises a ShaderError: (program, None) on success,
        (last good program or None, error) on failure, so the viewer keeps drawing."""
        try:
            return self.program(vertex, fragment, geometry, defines, varyings, version), None
        except ShaderError as err:
            key = self._key(vertex, fragment, geometry, *self._request(defines, version), varyings)
            return self._programs.get(key), err

    def invalidate(self) -> None:
        """Hot reload: reread files and recompile on the next request of every program."""
        clear_source_cache()
        self._stale = set(self._programs)

    def release(self) -> None:
        """Release every program this cache compiled (current and replaced ones)."""
        for program in [*self._programs.values(), *self._retired]:
            program.release()
        self._programs.clear()
        self._stages.clear()
        self._retired.clear()
        self._stale.clear()

    def __len__(self) -> int:
        return len(self._programs)

    def compiled(self) -> list[moderngl.Program]:
        """The current program of every request made (replaced ones excluded)."""
        return list(self._programs.values())

    def preprocessed(self) -> list[dict[str, Preprocessed]]:
        """Per current program, its stages as handed to the GL ("vertex_shader": ...)."""
        return [dict(stages) for stages in self._stages.values()]

    def _compile(
        self,
        vertex: str,
        fragment: str | None,
        geometry: str | None,
        defines: Mapping[str, object] | None,
        varyings: Sequence[str] | None,
        version: str | None,
    ) -> tuple[moderngl.Program, dict[str, Preprocessed]]:
        files = {"vertex_shader": vertex, "fragment_shader": fragment, "geometry_shader": geometry}
        expand = self.source.preprocess
        stages = {stage: expand(name, defines, version) for stage, name in files.items() if name is not None}
        kwargs: dict[str, Any] = {stage: pre.text for stage, pre in stages.items()}
        if varyings:
            kwargs["varyings"] = list(varyings)
        try:
            return self.ctx.program(**kwargs), stages
        except moderngl.Error as exc:
            raise _map_compile_error(str(exc), stages) from None
        except KeyError as exc:  # moderngl's own include pass or an unknown varying
            names = ", ".join(pre.files[0] for pre in stages.values())
            raise ShaderCompileError(f"{names}: moderngl refused the program: {exc}") from None


# --------------------------------------------------------------------------- fragment tests


def _set_uniform(program: moderngl.Program, name: str, value: object) -> None:
    try:
        uniform = program[name]
    except KeyError:
        raise ShaderCompileError(
            f"uniform {name!r} is not an active uniform of the program (unused ones are removed)"
        ) from None
    if isinstance(value, np.ndarray):
        dtype = {"f": np.float32, "i": np.int32, "I": np.uint32, "u": np.uint32, "d": np.float64}
        arr = np.asarray(value, dtype=dtype.get(uniform.fmt[-1], np.float32))
        if uniform.matrix and arr.ndim >= 2:
            arr = np.swapaxes(arr, -1, -2)  # NumPy [row, col] -> GLSL column-major
        uniform.write(np.ascontiguousarray(arr).tobytes())
    else:
        uniform.value = value


def run_fragment_test(
    ctx: moderngl.Context,
    fragment: str,
    uniforms: Mapping[str, object] | None = None,
    size: tuple[int, int] = (4, 4),
    defines: Mapping[str, object] | None = None,
    *,
    textures: Mapping[str, moderngl.Texture | moderngl.TextureArray | moderngl.Texture3D] | None = None,
    source: ShaderSource | None = None,
    cache: ShaderCache | None = None,
) -> np.ndarray:
    """Run a fragment shader over a ``size`` = (width, height) RGBA32F target and read it back.

    This is how GLSL is checked against its NumPy mirror: the fragment shader (a file name,
    resolved by ``source``) computes something per pixel and writes it to ``out vec4``; the
    caller compares the returned array at ~1e-6. The vertex stage is ``fullscreen_triangle.vert``
    from the project's shaders (so a test ``source`` must include the package root too); it
    passes ``in vec2 v_uv`` = ((x + 0.5) / W, (y + 0.5) / H) at pixel centres.

    Returns float32 (H, W, 4) in GL order: ``out[y, x]`` is the pixel at
    ``gl_FragCoord.xy = (x + 0.5, y + 0.5)`` (row 0 at the BOTTOM, unlike images on disk).
    Blending, depth test and culling are disabled (they would change the values written); the
    previous framebuffer is bound again afterwards. ``uniforms`` values: Python scalars/tuples
    (``uniform.value``) or NumPy arrays (written raw; matrices given as [row, col] are
    transposed to column-major). ``textures`` are bound to units 0, 1, ...
    """
    width, height = (int(v) for v in size)
    if width <= 0 or height <= 0:
        raise ValueError(f"size must be positive (width, height), got {size}")
    own_cache = cache is None
    if cache is None:
        cache = ShaderCache(ctx, source)
    color = fbo = vao = None
    previous = ctx.fbo
    try:
        program = cache.program(FULLSCREEN_VERTEX, fragment, defines=defines)
        for name, value in (uniforms or {}).items():
            _set_uniform(program, name, value)
        for unit, (name, tex) in enumerate((textures or {}).items()):
            tex.use(location=unit)
            _set_uniform(program, name, unit)
        color = ctx.texture((width, height), 4, dtype="f4")
        color.filter = (moderngl.NEAREST, moderngl.NEAREST)
        fbo = ctx.framebuffer(color_attachments=[color])
        vao = ctx.vertex_array(program, [])
        fbo.use()
        fbo.viewport = (0, 0, width, height)
        ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render(moderngl.TRIANGLES, vertices=3)
        data = fbo.read(components=4, dtype="f4", attachment=0)
        return np.frombuffer(data, dtype=np.float32).reshape(height, width, 4).copy()
    finally:
        # Rebind before releasing: moderngl rebinds its last bound framebuffer when it creates
        # the next one, and binding a deleted name is GL_INVALID_OPERATION.
        if previous is not None and not isinstance(previous.mglo, moderngl.InvalidObject):
            previous.use()
        else:  # standalone context: nothing was bound before (or it was released since)
            ctx.detect_framebuffer(0).use()
        for obj in (vao, fbo, color):
            if obj is not None:
                obj.release()
        if own_cache:
            cache.release()
