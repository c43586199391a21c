"""The GLSL preprocessor, without GL: includes, cycles, defines, #version, line mapping; and
the light-field shaders' fetches, which all go through the macros of lf_fetch.glsl."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lightslab.bench.fetch_limit import (
    COUNTING_VERSION,
    FETCH_KINDS,
    counting_defines,
    uncounted_fetches,
)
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
    shader_folder,
)
from lightslab.render.lf_common import DRAW_WIDTH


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
    assert list(pre.file_lines()) == resolve(pre.text, pre.files)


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


def test_requested_version_replaces_line_one(tmp_path: Path) -> None:
    src = write(tmp_path, {"m.frag": "#version 330 core\nfloat v;\n"})
    pre = src.preprocess("m.frag", {"X": 1}, version="430 core")
    print(pre.text)
    assert pre.text.splitlines()[0] == "#version 430 core"
    assert src.preprocess("m.frag").text.splitlines()[0] == "#version 330 core"
    mapped = {code: (f, n) for f, n, code in resolve(pre.text, pre.files)}
    assert mapped["float v;"] == ("m.frag", 2)
    for bad in ("430 core\nvoid main() {}", "4.3", "core", "430 cor"):
        with pytest.raises(ShaderSourceError, match="expected a GLSL version"):
            src.preprocess("m.frag", version=bad)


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


def test_instance_rows_are_as_wide_in_the_shaders_as_in_python() -> None:
    """The instanced passes' shaders read their instance textures DRAW_WIDTH texels a row
    (draw_rows.glsl), as ``lf_common.row_texture`` writes them; each includes it."""
    text = load_source("mesh_gbuffer.vert")
    assert re.search(rf"const int DRAW_WIDTH = {DRAW_WIDTH};", text)
    for name in ("mesh_gbuffer.vert", "mesh_shadow_map.vert", "lf_field_map.vert", "field_map_clear.vert"):
        assert "draw_row(" in load_source(name), name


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


# --------------------------------------------------------------------------- light-field fetches

LF_DEFINES = {"MAX_OBJECTS": 64, "MAX_LIGHTS": 16, "NUM_LIGHTS": 5, "COMPRESSED": 1}
LF_FRAGMENTS = sorted(p.name for p in shader_folder().glob("lf_*.frag"))


def test_uncounted_fetches_finds_bare_fetches(tmp_path: Path) -> None:
    """The scan behind the test below and the bench's ``uncounted_fetch_calls``: a fetch call
    of any form in any included file is found; the macros, the size queries, comments and the
    macro files' own calls are not."""
    src = write(
        tmp_path,
        {
            "m.frag": '#version 330 core\n#include "lf_fetch.glsl"\n#include "a.glsl"\n'
            "void main() { vec4 x = LF_FETCH_SCREEN(s, p, 0); ivec2 n = textureSize(s, 0); }\n",
            "a.glsl": "vec4 f() {\n    // textureLod(u_geometry, c, 0.0) in a comment\n"
            "    /* texelFetch(s, p, 0) */\n    return textureLod (u_ambient, c, 0.0) + texelFetch(s, p, 0)"
            " + texture(s, uv) + textureGather(s, uv);\n}\n",
            "lf_fetch.glsl": "#define LF_FETCH_SCREEN(s, p, lod) texelFetch(s, p, lod)\n",
        },
    )
    assert uncounted_fetches(src.preprocess("m.frag")) == {"a.glsl": 4}


@pytest.mark.parametrize("name", LF_FRAGMENTS)
def test_light_field_fetches_go_through_the_macros(name: str) -> None:
    """Every fetch of a light-field fragment shader (the pass and every file it includes, both
    sides of every #if: the preprocessor expands them all) is a macro of lf_fetch.glsl, so the
    bench's counting programs (BENCH_COUNT_FETCHES) count it; each main counts its invocation
    first. The counting program is GLSL 4.30, the renderer's 3.30."""
    assert set(LF_FRAGMENTS) >= {"lf_gbuffer.frag", "lf_occlude.frag", "lf_shade.frag"}
    counting = load_source(name, {**LF_DEFINES, **counting_defines(8, 4)}, version=COUNTING_VERSION)
    plain = load_source(name, LF_DEFINES)
    assert counting.startswith(f"#version {COUNTING_VERSION}\n") and plain.startswith("#version 330 core\n")
    pre = ShaderSource().preprocess(name, LF_DEFINES)
    assert {"lf_fetch.glsl", "bench_count.glsl", "lf_fields.glsl", "lf_vq.glsl"} <= set(pre.files)
    assert uncounted_fetches(pre) == {}
    text = ShaderSource().read(name)
    main = re.search(r"void main\(\) \{\n\s*(\S[^\n]*)", text)
    assert main is not None and main.group(1) == "LF_COUNT_INVOCATION();", f"{name}: main must count first"
    first_include = text.index("#include")
    for define in ("LF_PASS_INDEX", "LF_EARLY_FRAGMENT_TESTS"):
        assert -1 < text.find(f"#define {define} ") < first_include, f"{name}: {define} before the includes"


def test_counter_kinds_are_fetch_kinds() -> None:
    """bench_count.glsl adds each macro's fetch to the counter of its kind in FETCH_KINDS order
    (the bench reads the counters by those names)."""
    text = ShaderSource().read("bench_count.glsl")
    wrappers = dict(re.findall(r"bench_fetch_(\w+)\([^)]*\) \{ bench_count\((\d)\);", text))
    assert {k: int(v) for k, v in wrappers.items()} == {
        k: i for i, k in enumerate(FETCH_KINDS) if k != "invocations"
    }
    assert f"#define LF_COUNT_INVOCATION() bench_count({FETCH_KINDS.index('invocations')})" in text
