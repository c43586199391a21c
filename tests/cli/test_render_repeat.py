"""``lightslab render --repeat N`` (docs/SCENE.md §3): after the image, N frames timed after a
warm-up, one line ``frame ms: median M, min m, over N frames`` on stdout, and for the light
field a second, ``GPU MiB: T (part p, ...)``. What is checked is the lines' form and the
number of frames drawn, not the times."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from scene_cases import dump

from lightslab import cli
from lightslab.cli import main
from lightslab.render.lightfield import LightFieldRenderer
from lightslab.render.raster import RasterRenderer

SCENE = {
    "camera": {"position": [0.0, 1.0, 2.4], "target": [0.0, 0.3, 0.0], "fov_y_deg": 45.0},
    "ambient": {"color": [1.0, 1.0, 1.0], "intensity": 0.2},
    "objects": [
        {"name": "floor", "primitive": {"type": "box", "extents": [2.0, 0.1, 2.0]}, "translation": [0.0, -0.05, 0.0]},
        {"name": "ball", "primitive": {"type": "sphere", "radius": 0.3}, "translation": [0.0, 0.3, 0.0],
         "albedo": [0.8, 0.3, 0.2]},
    ],
    "lights": [{"name": "key", "type": "point", "position": [1.0, 2.0, 1.0], "color": [1.0, 1.0, 1.0],
                "intensity": 5.0}],
}  # fmt: skip

LINE = re.compile(r"^frame ms: median (\d+\.\d\d), min (\d+\.\d\d), over (\d+) frames$")
GPU_LINE = re.compile(r"^GPU MiB: (\d+\.\d) \(((?:\w+ \d+\.\d(?:, )?)+)\)$")


@pytest.fixture(scope="module")
def baked(tmp_path_factory, ctx) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("repeat")
    scene = root / "scene.toml"
    scene.write_text(dump(SCENE))
    bundle = root / "scene.lsb"
    assert main(["bake", str(scene), "-o", str(bundle), "--uv", "4", "--st", "16"]) == 0
    return scene, bundle


@pytest.mark.parametrize("renderer", ["lightfield", "raster"])
def test_repeat_prints_the_frame_times_of_n_frames(baked, tmp_path, capsys, monkeypatch, renderer) -> None:
    scene, bundle = baked
    cls = LightFieldRenderer if renderer == "lightfield" else RasterRenderer
    drawn = []
    real = cls.render_to

    def counting(self, *a, **k):
        drawn.append(1)
        return real(self, *a, **k)

    monkeypatch.setattr(cls, "render_to", counting)
    out = tmp_path / "image.png"
    argv = ["render", str(scene), "-o", str(out), "--bundle", str(bundle), "--size", "32x24"]
    rc = main([*argv, "--renderer", renderer, "--repeat", "5"])
    cap = capsys.readouterr()
    print(cap.out, cap.err)
    assert rc == 0 and out.is_file()
    lines = cap.out.strip().splitlines()
    assert len(lines) == (2 if renderer == "lightfield" else 1), lines
    if renderer == "lightfield":  # its GPU memory: the total, then its parts
        g = GPU_LINE.match(lines[1])
        assert g, lines[1]
        parts = dict((k, float(v)) for k, v in re.findall(r"(\w+) (\d+\.\d)", g[2]))
        assert {"fields", "gbuffer"} <= parts.keys() and float(g[1]) >= sum(parts.values()) - 0.1 * len(parts)
    m = LINE.match(lines[0])
    assert m, lines[0]
    median, low, frames = float(m[1]), float(m[2]), int(m[3])
    assert frames == 5 and 0 < low <= median
    # the image, the warm-up, then the timed frames
    assert len(drawn) == 1 + cli.REPEAT_WARMUP + 5


def test_repeat_must_be_a_positive_count(baked, tmp_path, capsys) -> None:
    scene, bundle = baked
    out = tmp_path / "image.png"
    rc = main(["render", str(scene), "-o", str(out), "--bundle", str(bundle), "--repeat", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "--repeat" in err and not out.exists()
