"""The GLSL preprocessor, without GL: includes, cycles, defines, #version, line mapping."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lightslab.gl.shaders import (
    DEFINES_NAME,
    LINE_BASE,
    ShaderCompileError,
    ShaderSource,
    ShaderSourceError,
    _map_compile_error,
    clear_source_cache,
    format_define,
    load_source,
)


def write(root: Path, files: dict[str, str]) -> ShaderSource:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    clear_source_cache()
    return ShaderSource(root)


def resolve(text: str, files: tuple[str, ...]) -> list[tuple[str, int, str]]:
    """Emulate the GLSL 330 '#line L S' semantics: map every emitted line to (file, line)."""
    out: list[tuple[str, int, str]] = []
    file, line = files[0], 1
    for emitted in text.splitlines():
        m = re.match(r"^#line (\d+) (\d+)$", emitted)
        if m:
            line, file = int(m.group(1)) % LINE_BASE, files[int(m.group(2))]
            assert int(m.group(1)) // LINE_BASE == int(m.group(2))
            continue
        out.append((file, line, emitted))
        line += 1
    return out


def test_include_nested_and_line_mapping(tmp_path: Path) -> None:
    src = write(
        tmp_path,
        {
            "main.frag": '#version 330 core\nout vec4 c;\n#include "a.glsl"\nvoid main() {}\n',
            "a.glsl": 'float a1;\n#include "lib/b.glsl"\nfloat a3;\n',
            "lib/b.glsl": "float b1;\nfloat b2;\n",
        },
    )
    pre = src.preprocess("main.frag")
    assert pre.files == ("main.frag", "a.glsl", "lib/b.glsl")
    mapped = {code: (f, n) for f, n, code in resolve(pre.text, pre.files) if code.strip()}
    print(pre.text)
    assert mapped["out vec4 c;"] == ("main.frag", 2)
    assert mapped["float a1;"] == ("a.glsl", 1)
    assert mapped["float b1;"] == ("lib/b.glsl", 1)
    assert mapped["float b2;"] == ("lib/b.glsl", 2)
    assert mapped["float a3;"] == ("a.glsl", 3)
    assert mapped["void main() {}"] == ("main.frag", 4)
    assert pre.text.splitlines()[0] == "#version 330 core"


def test_include_once(tmp_path: Path) -> None:
    src = write(
        tmp_path,
        {
            "m.vert": ('#version 330 core\n#include "x.glsl"\n#include "y.glsl"\n#include "x.glsl"\n'),
            "x.glsl": "float x;\n",
            "y.glsl": '#include "x.glsl"\nfloat y;\n',
        },
    )
    text = src.preprocess("m.vert").text
    assert text.count("float x;") == 1
    assert text.count("float y;") == 1


def test_cycle_names_the_cycle(tmp_path: Path) -> None:
    src = write(
        tmp_path,
        {
            "m.frag": '#version 330 core\n#include "a.glsl"\n',
            "a.glsl": '#include "b.glsl"\n',
            "b.glsl": '\n#include "a.glsl"\n',
        },
    )
    with pytest.raises(ShaderSourceError) as err:
        src.preprocess("m.frag")
    print(err.value)
    assert "b.glsl:2" in str(err.value)
    assert "a.glsl -> b.glsl -> a.glsl" in str(err.value)


def test_self_include_is_a_cycle(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": '#version 330 core\n#include "m.frag"\n'})
    with pytest.raises(ShaderSourceError, match="m.frag -> m.frag"):
        src.preprocess("m.frag")


def test_missing_include_names_file_and_line(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": '#version 330 core\n\n#include "nope.glsl"\n'})
    with pytest.raises(ShaderSourceError) as err:
        src.preprocess("m.frag")
    print(err.value)
    assert 'm.frag:3: #include "nope.glsl": file not found' in str(err.value)


def test_missing_top_level_file(tmp_path: Path) -> None:
    src = write(tmp_path, {})
    with pytest.raises(ShaderSourceError, match="gone.frag"):
        src.preprocess("gone.frag")


def test_malformed_include(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": "#version 330 core\n#include <x.glsl>\n"})
    with pytest.raises(ShaderSourceError, match=r"m.frag:2: expected #include"):
        src.preprocess("m.frag")


def test_include_escaping_root_refused(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": '#version 330 core\n#include "../x.glsl"\n'})
    with pytest.raises(ShaderSourceError, match="relative name"):
        src.preprocess("m.frag")


@pytest.mark.parametrize(
    "text",
    ["// comment\n#version 330 core\n", "\n#version 330 core\n", "void main(){}\n", ""],
)
def test_version_must_be_line_one(tmp_path: Path, text: str) -> None:
    src = write(tmp_path, {"m.frag": text})
    with pytest.raises(ShaderSourceError, match="m.frag:1: expected '#version"):
        src.preprocess("m.frag")


def test_version_in_include_refused(tmp_path: Path) -> None:
    src = write(
        tmp_path,
        {"m.frag": '#version 330 core\n#include "v.glsl"\n', "v.glsl": "#version 330 core\n"},
    )
    with pytest.raises(ShaderSourceError, match="v.glsl:1: '#version' is allowed only"):
        src.preprocess("m.frag")


def test_defines_after_version_with_mapping(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": "#version 330 core\nfloat v = VALUE;\n"})
    pre = src.preprocess("m.frag", {"VALUE": 0.25, "USE_X": True, "OFF": False, "N": 7})
    lines = pre.text.splitlines()
    print(pre.text)
    assert lines[0] == "#version 330 core"
    assert lines[1] == f"#line {LINE_BASE + 1} 1" and pre.files[1] == DEFINES_NAME
    # sorted by name, so the text (and the cache key) does not depend on dict order
    assert lines[2:6] == ["#define N 7", "#define OFF 0", "#define USE_X 1", "#define VALUE 0.25"]
    mapped = {code: (f, n) for f, n, code in resolve(pre.text, pre.files)}
    assert mapped["float v = VALUE;"] == ("m.frag", 2)
    assert mapped["#define OFF 0"] == (DEFINES_NAME, 2)


def test_no_defines_no_defines_entry(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": "#version 330 core\nfloat v;\n"})
    pre = src.preprocess("m.frag")
    assert pre.files == ("m.frag",)
    assert pre.text == "#version 330 core\n#line 2 0\nfloat v;\n"


@pytest.mark.parametrize(
    ("value", "line"),
    [
        (True, "#define X 1"),
        (False, "#define X 0"),
        (3, "#define X 3"),
        (1.0, "#define X 1.0"),
        (1e-10, "#define X 1e-10"),
        ("vec3(1)", "#define X vec3(1)"),
        (None, "#define X"),
    ],
)
def test_format_define(value: object, line: str) -> None:
    assert format_define("X", value) == line


@pytest.mark.parametrize(
    ("name", "value"), [("1X", 1), ("A B", 1), ("X", float("nan")), ("X", "a\nb"), ("X", [1, 2])]
)
def test_bad_defines(name: str, value: object) -> None:
    with pytest.raises(ShaderSourceError):
        format_define(name, value)


def test_compile_error_mapping(tmp_path: Path) -> None:
    """A Mesa-style log '2:3(7)' is rewritten to the included file with its numbered lines."""
    src = write(
        tmp_path,
        {
            "m.frag": '#version 330 core\n#include "a.glsl"\nvoid main() {}\n',
            "a.glsl": "float ok;\nfloat ok2;\nfloat bad = nope;\n",
        },
    )
    pre = src.preprocess("m.frag", {"X": 1})
    index = pre.files.index("a.glsl")
    log = (
        f"GLSL Compiler failed\n\nfragment_shader\n===============\n{index}:3(7): error: `nope' undeclared\n"
    )
    err = _map_compile_error(log, {"fragment_shader": pre})
    print(err)
    assert isinstance(err, ShaderCompileError)
    assert err.stage == "fragment_shader"
    assert "a.glsl:3(7): error: `nope' undeclared" in str(err)
    assert ">    3 | float bad = nope;" in str(err)
    assert "     2 | float ok2;" in str(err)


def test_compile_error_mapping_nvidia_format(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.vert": "#version 330 core\nvoid main() { x; }\n"})
    pre = src.preprocess("m.vert")
    log = 'vertex_shader\n0(2) : error C1008: undefined variable "x"\n'
    err = _map_compile_error(log, {"vertex_shader": pre})
    assert "m.vert:2 : error C1008" in str(err)
    assert ">    2 | void main() { x; }" in str(err)


def test_package_loader_common_glsl() -> None:
    """The default source reads the package's shaders/ (common.glsl has no #version)."""
    text = load_source("fullscreen_triangle.vert", {"UNUSED": True})
    assert text.startswith(f"#version 330 core\n#line {LINE_BASE + 1} 1\n#define UNUSED 1\n#line 2 0\n")
    with pytest.raises(ShaderSourceError, match="common.glsl:1: expected '#version"):
        load_source("common.glsl")


def test_hot_reload_rereads_after_clear(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": "#version 330 core\nfloat a;\n"})
    assert "float a;" in src.preprocess("m.frag").text
    (tmp_path / "m.frag").write_text("#version 330 core\nfloat b;\n")
    assert "float a;" in src.preprocess("m.frag").text  # cached read
    clear_source_cache()
    assert "float b;" in src.preprocess("m.frag").text


def test_compile_error_mapping_trusts_encoded_line(tmp_path: Path) -> None:
    """Mesa reports source string 0 for undeclared identifiers; the encoded line still maps."""
    src = write(
        tmp_path,
        {"m.frag": '#version 330 core\n#include "a.glsl"\n', "a.glsl": "\nfloat bad = nope;\n"},
    )
    pre = src.preprocess("m.frag")
    log = f"fragment_shader\n0:{LINE_BASE + 2}(9): error: `nope' undeclared\n"
    err = _map_compile_error(log, {"fragment_shader": pre})
    print(err)
    assert "a.glsl:2(9): error" in str(err)
    assert ">    2 | float bad = nope;" in str(err)
