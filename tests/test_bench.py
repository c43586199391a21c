"""The benchmark harness (``lightslab bench``): it runs, its output parses, its parts are right.

The quick mode runs the whole pipeline (bake, exact images, light field with fetch counting
and the fetch-limit replay, raster, the geometry sweep, the report) on a tiny matrix; the
figures it produces are not representative and are only checked for sanity. The pieces
that decide what the report claims (subdivision keeps the surface, the fetch counter sees
every fetch, the Pareto front, the claim checks) are tested on their own.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory, assets_dir):
    from lightslab.bench.run import main
    from lightslab.viewer.gl import headless_context

    try:
        headless_context()
    except Exception as exc:  # noqa: BLE001 - GLUnavailableError and friends
        pytest.skip(f"no headless OpenGL: {exc}")
    out = tmp_path_factory.mktemp("bench")
    start = time.perf_counter()
    rc = main(quick=True, out=str(out))
    seconds = time.perf_counter() - start
    print(f"quick bench: {seconds:.1f} s")
    assert rc == 0
    return out, seconds


def test_quick_mode_writes_a_parsable_report(quick_report):
    out, seconds = quick_report
    data = json.loads((out / "results.json").read_text())
    env = data["environment"]
    print("GL_RENDERER", env["GL_RENDERER"], "LP_NUM_THREADS", env["LP_NUM_THREADS"])
    assert env["GL_RENDERER"] and env["GL_VERSION"] and env["cpu"]
    assert "LP_NUM_THREADS" in env and env["packages"]["numpy"]
    assert data["quick"] is True
    frames = data["settings"]["frames"]
    for label in ("demo", "assets"):
        scene = data[label]
        lf = [c for c in scene["configs"] if c["renderer"] == "lightfield" and c.get("poses")]
        raster = [c for c in scene["configs"] if c["renderer"] == "raster" and c.get("poses")]
        assert lf and raster, f"{label}: every renderer must have measured configurations"
        for c in lf + raster:
            assert c["gpu_bytes"] > 0
            for p in c["poses"]:
                assert p["time"]["frames"] == frames
                assert 0 < p["time"]["min_ms"] <= p["time"]["median_ms"]
                assert 0.0 <= p["flip"] <= 1.0 and -1.0 <= p["ssim"] <= 1.0
        for c in lf:
            for p in c["poses"]:
                f = p["fetches"]
                assert f["uncounted_fetch_calls"] == {}, f"fetches the counter missed: {f}"
                assert 1.0 < f["atlas_fetches_per_covered_pixel"] <= f["atlas_fetches_max"]
                assert p["limit_multiple"] > 0 and p["limit_time"]["frames"] == frames
        print(
            label,
            [
                (c["config"], round(c["poses"][0]["time"]["median_ms"], 1), round(c["poses"][0]["flip"], 4))
                for c in lf + raster
            ],
        )
    levels = data["sweep"]["levels"]
    tris = [lv["triangles_object"] for lv in levels]
    assert len(levels) >= 2 and tris == sorted(tris) and tris[-1] >= 4 * tris[0]
    # The same surface at every level: the exact image, hence the raster error, barely moves.
    flips = [lv["raster"]["256"]["flip"] for lv in levels]
    assert max(flips) - min(flips) < 0.01, flips
    # every later level's light field was timed with the first level's in the same frames
    assert "first_level_ratio" not in levels[0]["lightfield"]
    for lv in levels[1:]:
        assert lv["lightfield"]["first_level_ratio"] > 0
        assert all(pp["lightfield"]["first_level"]["time"]["frames"] == frames for pp in lv["poses"])
    assert data["bakes"] and all(b["seconds"] >= 0 for b in data["bakes"])
    assert {c["claim"] for c in data["claims"]}
    assert data["recommendation"]["config"]
    for name in ("report.md", "README_SNIPPET.md", "pareto_demo.png", "pareto_assets.png", "triangles.png"):
        assert (out / name).stat().st_size > 100, name
    md = (out / "report.md").read_text()
    assert "llvmpipe" in md or env["GL_RENDERER"] in md
    print(f"quick bench took {seconds:.1f} s")


def test_subdivision_keeps_the_surface(tmp_path, assets_dir):
    from lightslab.bench.subdivide import centroid_split, level_plan, load_base, subdivide_once, sweep_levels

    v, f, n = load_base(assets_dir / "bunny.ply")

    def area(v, f):
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()

    for split, factor in ((subdivide_once, 4), (centroid_split, 3)):
        v2, f2, n2 = split(v, f, n)
        assert len(f2) == factor * len(f)
        assert np.allclose(v2.min(0), v.min(0)) and np.allclose(v2.max(0), v.max(0))
        assert abs(area(v2, f2) / area(v, f) - 1.0) < 1e-9
        assert np.allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-6)
        # Orientation kept: face normals of the pieces agree with their parent's.
        parent = np.cross(v[f[0, 1]] - v[f[0, 0]], v[f[0, 2]] - v[f[0, 0]])
        child = np.cross(v2[f2[:, 1]] - v2[f2[:, 0]], v2[f2[:, 2]] - v2[f2[:, 0]])
        near = np.linalg.norm(v2[f2].mean(1) - v[f[0]].mean(0), axis=1) < 1e-9
        assert all(np.dot(c, parent) > 0 for c in child[near])
    plan = level_plan(16301, 2_000_000)
    counts = [16301 * math.prod(p) for p in plan]
    print("sweep levels", counts)
    assert counts == sorted(counts) and counts[-1] >= 2_000_000 and counts[0] == 16301
    assert counts[-1] < 16301 * 4**4, "the plan should not jump to a 4 M level"
    levels = sweep_levels(assets_dir / "teapot.stl", 3_000, tmp_path)
    assert [lv.triangles for lv in levels] == [894, 3576]
    assert all(lv.path.stat().st_size > 0 for lv in levels)


def test_counting_source_routes_every_fetch():
    from lightslab.bench.fetch_limit import EARLY_DEPTH_TEST, CountingSource

    src = CountingSource(64, 48)
    for name, compressed in [
        (n, c) for n in ("lf_gbuffer.frag", "lf_occlude.frag", "lf_shade.frag") for c in (0, 1)
    ]:
        pre = src.preprocess(
            name, {"MAX_OBJECTS": 64, "MAX_LIGHTS": 16, "NUM_LIGHTS": 1, "COMPRESSED": compressed}
        )
        text = pre.text
        assert text.startswith("#version 430 core")
        assert "void bench_main()" in text and "bench_count(3);" in text
        head, _, rest = text.partition("// ---- bench/fetch_limit.py: fetch counters")
        rest = rest.split("// ----\n", 1)[1]  # the counting wrappers themselves do fetch
        code = "\n".join(line.split("//")[0] for line in (head + rest).splitlines())
        for call in ("textureLod(u_geometry", "textureLod(u_ambient", "textureLod(u_vq_union", "texelFetch("):
            assert call not in code.replace(" ", ""), f"{name}: {call} left uncounted"
        assert ("early_fragment_tests" in text) == (name in EARLY_DEPTH_TEST)
    assert src.uncounted == {}, src.uncounted


def test_pareto_front_and_claims():
    from lightslab.bench.report import claims, pareto_front

    rows = [
        {"config": "a", "renderer": "lightfield", "median_ms": 10.0, "flip": 0.05},
        {"config": "b", "renderer": "lightfield", "median_ms": 12.0, "flip": 0.06},  # dominated by a
        {"config": "c", "renderer": "raster", "median_ms": 50.0, "flip": 0.01},
        {"config": "d", "renderer": "raster", "median_ms": 50.0, "flip": 0.02},  # dominated by c
    ]
    assert pareto_front(rows) == {"a|lightfield", "c|raster"}

    def level(tris, lf_ms, lf_flip, r_ms, r_flip):
        return {
            "triangles_object": tris,
            "lightfield": {"time": {"median_ms": lf_ms}, "flip": lf_flip},
            "raster": {"1024": {"time": {"median_ms": r_ms}, "flip": r_flip}},
        }

    res = {
        "settings": {"width": 64, "height": 48},
        "sweep": {"levels": [level(10_000, 20, 0.02, 30, 0.03), level(2_000_000, 21, 0.02, 400, 0.03)]},
    }
    got = {c["claim"].split(" ")[0] + str(i): c["holds"] for i, c in enumerate(claims(res))}
    assert list(got.values()) == [True, True, True], got
    res["sweep"]["levels"][-1]["raster"]["1024"]["flip"] = 0.01  # raster now more accurate
    assert claims(res)[2]["holds"] is False
    # "within 10 %" both ways: a light field 12 % faster at 2 M fails as a 12 % slower one does
    res["sweep"]["levels"][-1]["raster"]["1024"]["flip"] = 0.03
    for lf_ms in (17.6, 22.4):
        res["sweep"]["levels"][-1]["lightfield"]["time"]["median_ms"] = lf_ms
        assert claims(res)[0]["holds"] is False, lf_ms
    # with both levels in the same frames, that ratio decides, not the medians minutes apart
    res["sweep"]["levels"][-1]["lightfield"]["first_level_ratio"] = 1.04
    assert claims(res)[0]["holds"] is True and "x1.040 in the same frames" in claims(res)[0]["measured"]
    res["sweep"]["levels"][-1]["lightfield"]["first_level_ratio"] = 0.89
    assert claims(res)[0]["holds"] is False


def test_benches_that_did_not_run_are_named():
    """A viewer or VQ bench that exits with a message (no display, no xvfb-run), a status or
    an exception is named by the report, its reason with it; finished ones are not."""
    from lightslab.bench.report import failed_benches

    res = {
        "other_benches": {
            "viewer_fps": {"exit_status": 1, "error": "no display and no xvfb-run", "seconds": 0.0},
            "vq_bench": {"exit_status": 0, "error": None, "seconds": 21.4},
            "other": {"exit_status": 1, "error": "RuntimeError: boom", "seconds": 0.5},
            "status": {"exit_status": 2, "error": None, "seconds": 1.0},
        }
    }
    assert failed_benches(res) == {
        "viewer_fps": "no display and no xvfb-run",
        "other": "RuntimeError: boom",
        "status": "exit status 2",
    }
    assert failed_benches({}) == {}
    # the records of runs before session 11 (a message as the status, a bare string) read alike
    old = {"other_benches": {"a": {"exit_status": "no display", "seconds": 0.0}, "b": "failed: X: y"}}
    assert failed_benches(old) == {"a": "no display", "b": "failed: X: y"}


def test_other_benches_are_recorded_in_one_shape(monkeypatch, tmp_path):
    """run._optional_benches records a bench that returns, exits with a status or a message,
    or raises, as the same dict: exit status, error message (or None), seconds."""
    import sys
    import types

    from lightslab.bench import run

    def record(outcomes: dict) -> dict:
        """(exit status, error) of each bench, its ``main`` replaced by ``outcomes[name]``."""
        for name, act in outcomes.items():
            mod = types.SimpleNamespace(main=lambda argv, _act=act, **kw: _act())
            monkeypatch.setitem(sys.modules, f"lightslab.bench.{name}", mod)
        found = run._optional_benches(tmp_path, lambda msg: None, None)
        assert all(set(v) == {"exit_status", "error", "seconds"} for v in found.values())
        return {k: (v["exit_status"], v["error"]) for k, v in found.items()}

    def boom():
        raise RuntimeError("boom")

    assert record(
        {
            "viewer_fps": lambda: 0,
            "vq_bench": lambda: sys.exit("no display and no xvfb-run"),
            "work_split": lambda: None,
        }
    ) == {"viewer_fps": (0, None), "vq_bench": (1, "no display and no xvfb-run"), "work_split": (0, None)}
    assert record(
        {"viewer_fps": lambda: sys.exit(3), "vq_bench": boom, "work_split": lambda: sys.exit(0)}
    ) == {
        "viewer_fps": (3, None),
        "vq_bench": (1, "RuntimeError: boom"),
        "work_split": (0, None),
    }


def test_per_pose_flip_row_against_the_cheapest_shadows():
    from lightslab.bench.report import claims

    def config(name, renderer, flips):
        poses = [{"pose": p, "flip": f, "time": {"median_ms": 10.0, "min_ms": 9.0}} for p, f in flips.items()]
        return {"config": name, "renderer": renderer, "poses": poses}

    res = {
        "settings": {"width": 64, "height": 48},
        "demo": {
            "configs": [
                config("default", "lightfield", {"baked": 0.007, "moved": 0.009}),
                config("shadow_256", "raster", {"baked": 0.004, "moved": 0.011}),
            ]
        },
    }
    row = next(c for c in claims(res) if "pose by pose" in c["claim"])
    assert row["measured"] == "baked 0.0070 vs 0.0040; moved 0.0090 vs 0.0110 (light field lower on 1 of 2)"
    assert row["holds"] is None


def test_work_split_ratios():
    """bench/work_split.split: wall, rasterizer-work and all-work ratios of a frame to its
    replay, and the idle time each leaves on the rasterizer threads."""
    from lightslab.bench.work_split import split

    frame = {"wall": 30.0, "main": 4.0, "raster": 50.0}
    replay = {"wall": 15.0, "main": 0.5, "raster": 29.0}
    got = split(frame, replay, threads=2)
    assert got["wall_ratio"] == pytest.approx(2.0)
    assert got["raster_ratio"] == pytest.approx(50.0 / 29.0)
    assert got["work_ratio"] == pytest.approx(54.0 / 29.5)
    assert got["frame_idle_ms"] == pytest.approx(6.0) and got["replay_idle_ms"] == pytest.approx(0.5)


def test_work_split_measures_the_rasterizer_threads(ctx):
    """On llvmpipe the rasterizer threads are found and a frame of the small scene costs them
    CPU time; frame and replay are both measured, and the frame does more work than its
    fetches alone."""
    from scenes import ball_on_floor

    from lightslab.bake.baker import bake_object
    from lightslab.bake.mesh import load_object_mesh
    from lightslab.bench.matrix import Pose
    from lightslab.bench.work_split import RasterThreads, measure

    if "llvmpipe" not in ctx.info.get("GL_RENDERER", ""):
        pytest.skip("not llvmpipe: no rasterizer threads to measure")
    scene = ball_on_floor()
    fields = {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=8, st=32, supersample=1) for o in scene.objects
    }
    threads = RasterThreads()
    try:
        assert len(threads) >= 1
    finally:
        threads.close()
    res = measure(ctx, fields, [Pose("baked", scene)], 160, 120, frames=3, warmup=1)
    (row,) = res["poses"]
    assert res["raster_threads"] >= 1
    assert row["frame"]["raster"] > 0.0 and row["replay"]["raster"] > 0.0
    assert row["frame"]["wall"] > 0.0 and row["frame"]["main"] > 0.0
    assert row["raster_ratio"] > 1.0 and row["work_ratio"] > 1.0
