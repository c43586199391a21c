"""The crowd sweep (bench/crowd.py) on a tiny configuration: it bakes each distinct mesh once,
writes every row's fields, records scenes the renderer refuses as rows with the message, and
``main`` writes crowd.json and crowd.md. The figures themselves are not checked."""

from __future__ import annotations

import json

import numpy as np

from lightslab.bench import crowd
from lightslab.bench.crowd_scene import crowd_scene
from lightslab.core.errors import LightslabError
from lightslab.render.lightfield import LightFieldRenderer

TINY = crowd.CrowdSettings(
    objects=(2, 5),
    lights=(1, 3),
    width=32,
    height=24,
    frames=2,
    warmup=1,
    uv=4,
    st=16,
    supersample=1,
    pair=(2, 3, 1),
    bake_meshes_alone=False,
    crossover=((2, 1), (5, 1)),
    closeup=(3, 1, 40, 30),
)
LIMIT = 4
"""Scene objects (the floor included) the test's renderer draws: 5 objects and the floor are refused."""


def _refusing(monkeypatch) -> None:
    real = LightFieldRenderer.check_scene

    def check(self, scene) -> None:
        if len(scene.objects) > LIMIT:
            raise LightslabError(
                f"the test renderer draws at most {LIMIT} objects; the scene has {len(scene.objects)}"
            )
        real(self, scene)

    monkeypatch.setattr(LightFieldRenderer, "check_scene", check)


def test_crowd_sweep_rows_and_refusals(ctx, monkeypatch, tmp_path) -> None:
    _refusing(monkeypatch)
    monkeypatch.setattr(crowd, "QUICK", TINY)
    assert crowd.main(["--quick", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "crowd.json").read_text())
    md = (tmp_path / "crowd.md").read_text()
    assert res["environment"]["GL_RENDERER"]
    bake = res["bake"]
    assert bake["objects"] == 6 and bake["distinct_fields"] == 5 and bake["containers"] == 5
    # containers: each distinct field once, with a 64-byte header and < 64 bytes of padding
    # before each of its 12 components (6 slabs x ambient, geometry)
    stored = bake["bundle_bytes"] - bake["manifest_bytes"]
    assert bake["field_bytes"] <= stored < bake["field_bytes"] + 5 * 13 * 64
    rows = {(r["objects"], r["lights"]): r for r in res["rows"]}
    assert set(rows) == {(n, m) for n in TINY.objects for m in TINY.lights}
    for (n, m), r in rows.items():
        assert r["scene_objects"] == len(crowd_scene(n, m).objects) == n + 1
        if n + 1 > LIMIT:
            assert r["refused"].startswith("the test renderer draws at most 4 objects")
            assert f"refused: {r['refused']}" in md
            continue
        assert "refused" not in r
        assert r["frames"] == TINY.frames
        assert 0 < r["min_ms"] <= r["frame_ms"] and r["cpu_ms"] > 0
        assert r["atlas_bytes"] > 0
        gpu = r["gpu_bytes"]  # the fields, the G-buffer, the lighting targets at least
        assert gpu["fields"] == r["atlas_bytes"] and gpu["gbuffer"] > 0
        assert gpu["total"] == sum(v for k, v in gpu.items() if k != "total") > gpu["fields"]
        assert r["draws"] is None or r["draws"] >= 1
        assert 0 <= r["draw_cpu_ms"] <= r["cpu_ms"] and 0 <= r["own_cpu_ms"] <= r["cpu_ms"]
        for key in ("alone", "idle", "orbiting", "moving", "walking"):
            assert r[f"{key}_cpu_ms"] > 0
    assert set(res["spread"]) == {
        "cpu_ms",
        "own_cpu_ms",
        "alone_cpu_ms",
        "idle_cpu_ms",
        "orbiting_cpu_ms",
        "moving_cpu_ms",
        "walking_cpu_ms",
        "draws",
        "frame_ms",
    }
    close = res["closeup"]
    for key in ("default", "volumes"):
        assert 0 <= close[key]["flip"] <= 1 and close[key]["volumes"] >= 0
        assert 0 <= close[key]["mesh_draws"] <= close[key]["draws"] and close[key]["alone_cpu_ms"] > 0
        assert close[key]["frame_ms"] > 0
    assert "Close-up: the 3 objects under 1 lights" in md
    pair = res["pair"]
    assert pair["few"] == 2 and pair["many"] == 3
    assert 0 <= pair["few_flip"] <= 1 and 0 <= pair["many_flip"] <= 1 and pair["ratio"] > 0
    assert "| objects | lights | frame ms |" in md
    (small, refused) = res["crossover"]
    assert small["pairs"] >= 1 and all(
        small[k] > 0 for k in ("volumes_ms", "maps_still_ms", "maps_moving_ms")
    )
    assert refused["refused"].startswith("the test renderer draws at most 4 objects")
    assert "| objects | lights | pairs | volumes ms |" in md


def test_orbiting_frames_turn_the_camera_alone() -> None:
    """``_orbited``: the camera turned by ``ORBIT_DEG`` about its target's vertical (the same
    height, the same distance from the target), the objects and lights the same lists."""
    scene = crowd_scene(5, 2)
    turned = crowd._orbited(scene)
    assert turned.objects is scene.objects and turned.lights is scene.lights
    before = np.subtract(scene.camera.position, scene.camera.target)
    after = np.subtract(turned.camera.position, turned.camera.target)
    assert after[1] == before[1] and np.isclose(np.linalg.norm(after), np.linalg.norm(before))
    cos = np.dot(before[[0, 2]], after[[0, 2]]) / np.dot(before[[0, 2]], before[[0, 2]])
    assert np.isclose(np.degrees(np.arccos(min(cos, 1.0))), crowd.ORBIT_DEG, rtol=1e-3)
