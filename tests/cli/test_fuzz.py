"""Bad input, fuzzed (issue: numerical stability on hard cases, and bad input, case 11).

Property-based (hypothesis) runs of the real command line (``lightslab.cli.main``) over
mutated scene files and over flipped or truncated bundle bytes: every run either renders (exit
0, a finite image of the requested size) or exits with status 2 and one clear message on
stderr -- never status 1, a traceback, a hang (each run has an alarm) or a half-written output
(no image and no temporary file left when it fails). Bounded: at most 40 examples per test, 16x12
images with the exact renderer, and a bundle of uv 2 / st 8 for the light-field runs. Each
fuzzed test also asserts that its runs reached both outcomes: a fuzzer that only ever hits
refusals tests half of the property.
"""

from __future__ import annotations

import contextlib
import copy
import json
import shutil
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scene_cases import DEL, dump

from lightslab.cli import main

SIZE = ("16", "12")
ALARM_S = 60
"""A run that takes longer than this counts as a hang (a 16x12 render takes well under 1 s)."""

TRIANGLE_PLY = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    "-0.5 0.0 0.0\n0.5 0.0 0.0\n0.0 0.8 0.2\n3 0 1 2\n"
)

BASE = {
    "background": [0.05, 0.05, 0.05],
    "camera": {"position": [0.0, 1.2, 3.0], "target": [0.0, 0.3, 0.0], "fov_y_deg": 45.0, "near": 0.05},
    "ambient": {"color": [1.0, 1.0, 1.0], "intensity": 0.2},
    "objects": [
        {"name": "floor", "primitive": {"type": "box", "extents": [2.0, 0.1, 2.0]}, "translation": [0.0, -0.05, 0.0]},
        {"name": "ball", "primitive": {"type": "sphere", "radius": 0.3, "subdivisions": 2},
         "translation": [0.0, 0.3, 0.0], "rotation": [0.0, 0.0, 0.0, 1.0], "scale": 1.0,
         "albedo": [0.8, 0.3, 0.2], "bake": {"uv": 2, "st": 8}},
        {"name": "tri", "mesh": "tri.ply", "translation": [0.6, 0.0, 0.3]},
    ],
    "lights": [
        {"name": "key", "type": "point", "position": [1.0, 2.0, 1.0], "color": [1.0, 1.0, 1.0], "intensity": 5.0},
        {"name": "spot", "type": "spot", "position": [-1.0, 2.0, 0.5], "color": [0.5, 0.7, 1.0], "intensity": 3.0,
         "direction": [0.3, -1.0, -0.2], "inner_cone_deg": 15.0, "outer_cone_deg": 30.0, "range": 10.0},
    ],
    "animation": [{"target": "ball", "time": 0.0, "translation": [0.0, 0.3, 0.0]}],
}  # fmt: skip


def _paths(node, prefix=()) -> list[tuple]:
    """Every key path of a nested dict/list, e.g. ("objects", 1, "bake", "uv")."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


PATHS = _paths(BASE)


def _leaf(path: tuple):
    node = BASE
    for p in path:
        node = node[p]
    return node


NUMERIC = [p for p in PATHS if isinstance(_leaf(p), int | float) and not isinstance(_leaf(p), bool)]
VECTORS = [p for p in PATHS if isinstance(_leaf(p), list) and all(isinstance(x, float) for x in _leaf(p))]
NEW_KEYS = [
    (),
    ("camera",),
    ("objects", 0),
    ("objects", 1, "bake"),
    ("lights", 0),
    ("objects", 1, "primitive"),
]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, -1.0, 1e-30, 1e30, 1e300, -1e300, 179.999, 0.5]),
    st.integers(-(2**63), 2**63 - 1),
)
scalars = st.one_of(
    numbers,
    st.booleans(),
    st.text(max_size=6),
    st.sampled_from(["tri.ply", "garbage.ply", "missing.obj", "", "point", "spot", "box", "+x", "-q"]),
)
plausible = st.floats(-20.0, 20.0, allow_nan=False, width=32)
values = st.one_of(
    # plausible values, so that a good share of the mutated scenes renders
    plausible,
    st.lists(plausible, min_size=3, max_size=3),
    st.lists(st.floats(0.0, 5.0, width=32), min_size=3, max_size=3),
    st.integers(1, 8),
    # anything
    scalars,
    st.lists(numbers, max_size=5),
    st.lists(scalars, max_size=4),
    st.dictionaries(st.sampled_from(["type", "radius", "extents", "size", "x"]), scalars, max_size=3),
    st.just(DEL),
)


def _apply(d: dict, path: tuple, value) -> None:
    node = d
    for p in path[:-1]:
        node = node[p]
    last = path[-1]
    if value is DEL:
        del node[last]
    else:
        node[last] = value


def _mutated(ops) -> dict:
    d = copy.deepcopy(BASE)
    for kind, path, value in ops:
        try:
            if kind == "set":
                _apply(d, path, value)
            else:  # a key nobody expects
                node = d
                for p in path:
                    node = node[p]
                if isinstance(node, dict):
                    node[value] = 1.0
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or replaced the path
    return d


@contextlib.contextmanager
def _alarm(seconds: int):
    def hang(signum, frame):
        raise TimeoutError(f"the command ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def check_both_outcomes(name: str, outcomes: dict[int, int]) -> None:
    """A fuzzed test's runs (exit status -> runs) rendered at least once and were refused at
    least once (check_outcome already allows no other status)."""
    print(
        f"{name}: {sum(outcomes.values())} runs, "
        + ", ".join(f"exit {k}: {v}" for k, v in sorted(outcomes.items()))
    )
    assert outcomes.get(0, 0) > 0, (
        f"{name}: no run rendered: the rendering half of the property went untested"
    )
    assert outcomes.get(2, 0) > 0, (
        f"{name}: no run was refused: the refusal half of the property went untested"
    )


def run_cli(argv: list[str], capfd) -> tuple[int, str]:
    capfd.readouterr()
    with _alarm(ALARM_S):
        rc = main(argv)
    return rc, capfd.readouterr().err


def check_outcome(rc: int, err: str, out: Path, what: str) -> None:
    """Rendered (0, a finite 12x16 image) or refused (2, one message, nothing written)."""
    assert "Traceback" not in err, f"{what}: traceback\n{err}"
    assert rc in (0, 2), f"{what}: exit status {rc}\n{err}"
    litter = [p.name for p in out.parent.iterdir() if p.name.startswith(".") or p.name.endswith(".tmp")]
    assert not litter, f"{what}: temporary files left: {litter}"
    if rc == 2:
        assert "lightslab: error: " in err, f"{what}: no message\n{err}"
        assert not out.exists(), f"{what}: refused but wrote {out.name}"
    else:
        img = np.load(out)
        assert img.shape == (12, 16, 3), f"{what}: image of shape {img.shape}"
        assert np.isfinite(img).all(), f"{what}: rendered non-finite values\n{err}"


def _scene_dir(root: Path) -> None:
    (root / "tri.ply").write_text(TRIANGLE_PLY)
    (root / "garbage.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\n\x00\xff garbage")


FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

tweaks = st.one_of(  # same shape, other numbers: mostly valid scenes with unusual values
    st.tuples(st.just("set"), st.sampled_from(NUMERIC), numbers),
    st.tuples(st.just("set"), st.sampled_from(NUMERIC), plausible),
    st.sampled_from(VECTORS).flatmap(
        lambda p: st.tuples(
            st.just("set"),
            st.just(p),
            st.lists(st.one_of(plausible, numbers), min_size=len(_leaf(p)), max_size=len(_leaf(p))),
        )
    ),
)
ops = st.lists(
    st.one_of(
        tweaks,
        st.tuples(st.just("set"), st.sampled_from(PATHS), values),
        st.tuples(
            st.just("new"), st.sampled_from(NEW_KEYS), st.sampled_from(["colour", "fov", "Scale", "x y"])
        ),
    ),
    min_size=1,
    max_size=4,
)


def _render_scene_file(data: bytes, capfd, what: str) -> tuple[int, str, Path]:
    """``data`` as scene.toml beside the fuzz meshes, rendered by the exact renderer through the
    CLI, the outcome checked by check_outcome: (exit status, stderr, the scene file's path)."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _scene_dir(root)
        scene = root / "scene.toml"
        scene.write_bytes(data)
        out = root / "out" / "image.npy"
        out.parent.mkdir()
        rc, err = run_cli(
            ["render", str(scene), "-o", str(out), "--renderer", "truth", "--size", "x".join(SIZE)], capfd
        )
        check_outcome(rc, err, out, what)
    return rc, err, scene


def test_fuzzed_scene_files(capfd):
    """Up to four mutations of a valid scene (a key set to any value, deleted, or an unknown
    key added; numbers and vectors replaced by others of the same shape), rendered with the
    exact renderer. A refusal names the scene (or mesh) file."""
    outcomes: dict[int, int] = {}

    @FUZZ
    @given(ops=ops)
    # Found by longer runs of this test (1,500 examples, random seeds), kept as fixed examples:
    # finite numbers beyond what the float32 renderers hold, refused (exit 2) by the magnitude
    # bounds of core/scene_load.py.
    @example(ops=[("set", ("background", 0), 3.4028235677973366e38)])  # would put inf in the image
    @example(ops=[("set", ("camera", "position"), [0.0, 0.0, 1e300])])  # would raise LinAlgError (exit 1)
    @example(
        ops=[("set", ("objects", 1, "primitive", "radius"), 2.393333699158928e-40)]
    )  # a message naming no file or key
    def run(ops):
        rc, err, scene = _render_scene_file(dump(_mutated(ops)).encode(), capfd, f"mutations {ops}")
        outcomes[rc] = outcomes.get(rc, 0) + 1
        if rc == 2:
            assert str(scene) in err or "scene.toml" in err or "tri.ply" in err or "garbage.ply" in err, err

    run()
    check_both_outcomes("fuzzed scene files", outcomes)


def test_fuzzed_scene_bytes(capfd):
    """The valid scene's text truncated anywhere, or with bytes replaced by arbitrary ones."""
    outcomes: dict[int, int] = {}
    text = dump(BASE).encode()

    @FUZZ
    @given(data=st.data())
    def run(data):
        cut = data.draw(st.one_of(st.just(len(text)), st.integers(0, len(text))), label="cut")
        raw = bytearray(text[:cut])
        for _ in range(data.draw(st.integers(0, 3), label="n_bytes")):
            if raw:
                byte = st.one_of(st.sampled_from(b"0123456789.-e "), st.integers(0, 255))
                raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(byte)
        rc, _, _ = _render_scene_file(bytes(raw), capfd, f"bytes cut at {cut}")
        outcomes[rc] = outcomes.get(rc, 0) + 1

    run()
    check_both_outcomes("fuzzed scene bytes", outcomes)


# --------------------------------------------------------------------------- bundles

BUNDLE_SCENE = {k: v for k, v in BASE.items() if k != "animation"}


@pytest.fixture(scope="module")
def bundle(tmp_path_factory, ctx):
    """A bundle of the base scene at uv 2, st 8, supersample 1 (about 0.2 s to bake), and
    the check that it renders at all."""
    root = tmp_path_factory.mktemp("fuzz_bundle")
    _scene_dir(root)
    scene = root / "scene.toml"
    scene.write_text(dump(BUNDLE_SCENE))
    path = root / "scene.lsb"
    assert main(["bake", str(scene), "-o", str(path), "--uv", "2", "--st", "8", "--supersample", "1"]) == 0
    out = root / "ok.npy"
    assert main(["render", str(scene), "-o", str(out), "--bundle", str(path), "--size", "x".join(SIZE)]) == 0
    return scene, path, sorted(p.relative_to(path) for p in path.rglob("*") if p.is_file())


def _informational_span(manifest: bytes) -> tuple[int, int]:
    """Byte range of the manifest's "created" timestamp: information for people, which no
    render reads (a bundle whose timestamp took a flipped bit still renders, where the flip
    leaves valid JSON)."""
    value = json.loads(manifest)["created"]
    start = manifest.index(b'"created": "') + len(b'"created": "')
    assert manifest[start : start + len(value)].decode() == value
    return start, start + len(value)


def test_fuzzed_bundle_bytes(capfd, bundle):
    """One file of the bundle (the manifest or an object's container) with 1-3 flipped bits or
    truncated at any length, or 1-3 bits of the manifest's timestamp flipped, then a light-field
    render with --bundle. The bundle's data is checksummed, so the renders come from the
    timestamp flips."""
    scene, path, files = bundle
    outcomes: dict[int, int] = {}

    @FUZZ
    @given(data=st.data())
    def run(data):
        # one kind in eight flips the timestamp, the only damage that renders: a render (with
        # its shader compiles) costs many refusals. Not at an end of the list, which hypothesis
        # draws more often (3 of the 40 runs render; 15 with it last).
        kinds = ["flip", "truncate"] * 3 + ["timestamp", "flip"]
        kind = data.draw(st.sampled_from(kinds), label="kind")
        rel = (
            Path("manifest.json") if kind == "timestamp" else data.draw(st.sampled_from(files), label="file")
        )
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            copy_path = root / "b.lsb"
            shutil.copytree(path, copy_path)
            target = copy_path / rel
            raw = bytearray(target.read_bytes())
            if kind == "truncate":
                raw = raw[: data.draw(st.integers(0, max(len(raw) - 1, 0)), label="length")]
            else:
                lo, hi = _informational_span(bytes(raw)) if kind == "timestamp" else (0, len(raw))
                for _ in range(data.draw(st.integers(1, 3), label="n_flips")):
                    i = data.draw(st.integers(lo, hi - 1), label="offset")
                    raw[i] ^= 1 << data.draw(st.integers(0, 7), label="bit")
            target.write_bytes(bytes(raw))
            out = root / "out" / "image.npy"
            out.parent.mkdir()
            argv = ["render", str(scene), "-o", str(out), "--renderer", "lightfield", "--bundle", str(copy_path),
                    "--size", "x".join(SIZE)]  # fmt: skip
            rc, err = run_cli(argv, capfd)
            check_outcome(rc, err, out, f"{rel} damaged ({kind})")
            outcomes[rc] = outcomes.get(rc, 0) + 1
            if rc == 2:
                assert str(copy_path) in err, err

    run()
    check_both_outcomes("fuzzed bundle bytes", outcomes)


def test_damaged_bundle_figures(capfd, bundle):
    """Deterministic companions of the fuzzed bundle test: a flipped bit (0x10) at every 24th of
    each file (at least 64 bytes apart), and truncation to every eighth of each file, each
    refused with status 2 (measured: all 132 runs; the containers are checksummed, and none of
    these offsets lands in the manifest's timestamp, the one field no render reads)."""
    scene, path, files = bundle
    outcomes = {0: 0, 2: 0}
    for rel in files:
        size = (path / rel).stat().st_size
        cases = [("flip", i) for i in range(0, size, max(64, size // 24))] + [
            ("cut", size * k // 8) for k in range(8)
        ]
        for kind, where in cases:
            with tempfile.TemporaryDirectory() as tmp:
                copy_path = Path(tmp) / "b.lsb"
                shutil.copytree(path, copy_path)
                target = copy_path / rel
                raw = bytearray(target.read_bytes())
                if kind == "flip":
                    raw[where] ^= 0x10
                else:
                    raw = raw[:where]
                target.write_bytes(bytes(raw))
                out = Path(tmp) / "out" / "image.npy"
                out.parent.mkdir()
                argv = [
                    "render",
                    str(scene),
                    "-o",
                    str(out),
                    "--bundle",
                    str(copy_path),
                    "--size",
                    "x".join(SIZE),
                ]
                rc, err = run_cli(argv, capfd)
                check_outcome(rc, err, out, f"{rel} {kind} at {where}")
                outcomes[rc] += 1
    total = sum(outcomes.values())
    print(f"damaged bundles: {total} runs, {outcomes[2]} refused with status 2, {outcomes[0]} rendered")
    assert outcomes[2] == total
