"""The benchmark harness (``lightslab bench``): it runs, its output parses, its parts are right.

The quick mode runs the whole pipeline (bake, exact images, light field with fetch counting
and the fetch-limit replay, raster, the geometry sweep, the report) on a tiny matrix; its
records are checked for their form, its image figures against its sample images and against
the order of the configurations' accuracy (never its times). The pieces
that decide what the report claims (subdivision keeps the surface, the fetch counter sees
every fetch, the Pareto front, the claim checks) are tested on their own.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import need


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory, assets_dir, ctx):
    """The quick bench's output folder (``ctx``: the session's context, or ``need`` when there
    is no headless OpenGL; the bench draws with the same one)."""
    from lightslab.bench.run import main

    out = tmp_path_factory.mktemp("bench")
    assert main(quick=True, out=str(out)) == 0
    return out


def test_quick_mode_writes_a_parsable_report(quick_report):
    out = quick_report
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
    # The same surface at every level: the exact image, hence both renderers' error, barely
    # moves (measured: within 2e-7 for raster, 4e-6 for the light field, on llvmpipe).
    for flips in (
        [lv["raster"]["256"]["flip"] for lv in levels],
        [lv["lightfield"]["flip"] for lv in levels],
    ):
        assert max(flips) - min(flips) < 1e-3, flips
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


def _config(data: dict, label: str, renderer: str, name: str) -> dict:
    (found,) = [c for c in data[label]["configs"] if c["renderer"] == renderer and c["config"] == name]
    return found


def test_quick_mode_figures_are_those_of_its_images(quick_report):
    """The recorded PSNR, SSIM and FLIP of a configuration's first pose are those of its sample
    image against the exact one (both as written, 8-bit: the record is of the float frames, so
    they differ by the rounding: measured FLIP within 2.8 %, PSNR 0.024 dB, SSIM 0.0007)."""
    from lightslab.image.imageio import read_png8
    from lightslab.image.metrics import compare

    data = json.loads((quick_report / "results.json").read_text())
    images = quick_report / "images"
    checked = []
    for label, renderer, name in (("demo", "lightfield", "default"), ("demo", "raster", "shadow_1024"),
                                  ("assets", "lightfield", "default")):  # fmt: skip
        rec = _config(data, label, renderer, name)["poses"][0]
        got = compare(
            read_png8(images / f"{label}_truth.png"), read_png8(images / f"{label}_{renderer}_{name}.png")
        )
        print(f"{label} {renderer} {name} {rec['pose']}: recorded FLIP {rec['flip']:.5f} PSNR {rec['psnr']:.3f} "
              f"SSIM {rec['ssim']:.5f}; from the images {got['flip']:.5f} {got['psnr']:.3f} {got['ssim']:.5f}")  # fmt: skip
        assert got["flip"] == pytest.approx(rec["flip"], rel=0.04)
        assert got["psnr"] == pytest.approx(rec["psnr"], abs=0.04)
        assert got["ssim"] == pytest.approx(rec["ssim"], abs=0.001)
        checked.append(name)
    assert len(checked) == 3


def test_quick_mode_figures_rank_the_configurations(quick_report):
    """Pose by pose, the paper's path and the VQ-compressed fields err more than the default
    light field, and the 1024 shadow map less than the 256 one (measured FLIP on llvmpipe:
    default 0.038 / 0.039, paper 0.112 / 0.092, VQ 0.056; shadow maps 0.0023 / 0.0082 against
    0.0045 / 0.0105)."""
    data = json.loads((quick_report / "results.json").read_text())

    def flips(renderer: str, name: str) -> dict[str, float]:
        return {p["pose"]: p["flip"] for p in _config(data, "demo", renderer, name)["poses"]}

    default = flips("lightfield", "default")
    for worse, better in (
        (flips("lightfield", "paper"), default),
        (flips("lightfield", "vq_1024"), default),
        (flips("raster", "shadow_256"), flips("raster", "shadow_1024")),
    ):
        shared = set(worse) & set(better)
        assert shared, (worse, better)
        for pose in shared:
            assert worse[pose] > better[pose], (pose, worse, better)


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


def test_fetch_counter_needs_gl_43():
    """The counting programs are GLSL 4.30 (a storage buffer): on a device without OpenGL 4.3
    the counter refuses with a message saying so, before it compiles or allocates anything."""
    from types import SimpleNamespace

    from lightslab.bench.fetch_limit import FetchCounter, FetchCountUnavailable

    gl33 = SimpleNamespace(version_code=330, info={"GL_VERSION": "3.3 (Core Profile) Mesa 22.3.6"})
    with pytest.raises(FetchCountUnavailable, match=r"needs OpenGL 4\.3 .*this device has 3\.3"):
        FetchCounter(gl33, 64, 48)


def test_pareto_front_and_claims():
    from lightslab.bench.summary import claims, pareto_front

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
    from lightslab.bench.report_text import failed_benches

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
    # older records (a message as the status, a bare string) read alike
    old = {"other_benches": {"a": {"exit_status": "no display", "seconds": 0.0}, "b": "failed: X: y"}}
    assert failed_benches(old) == {"a": "no display", "b": "failed: X: y"}


def test_other_benches_are_recorded_in_one_shape(monkeypatch, tmp_path):
    """run.optional_benches records a bench that returns, exits with a status or a message,
    or raises, as the same dict: exit status, error message (or None), seconds."""
    import sys

    from lightslab.bench import run

    def record(outcomes: dict) -> dict:
        """(exit status, error) of each bench, its ``main`` replaced by ``outcomes[name]``."""
        for name, act in outcomes.items():
            monkeypatch.setattr(getattr(run, name), "main", lambda argv, _act=act, **kw: _act())
        found = run.optional_benches(tmp_path, lambda msg: None, None)
        assert all(set(v) == {"exit_status", "error", "seconds"} for v in found.values())
        return {k: (v["exit_status"], v["error"]) for k, v in found.items()}

    def boom():
        raise RuntimeError("boom")

    assert record(
        {
            "viewer_fps": lambda: 0,
            "vq_bench": lambda: sys.exit("no display and no xvfb-run"),
            "work_split": lambda: None,
            "closeup": lambda: 0,
            "crowd": lambda: 0,
        }
    ) == {
        "viewer_fps": (0, None),
        "vq_bench": (1, "no display and no xvfb-run"),
        "work_split": (0, None),
        "closeup": (0, None),
        "crowd": (0, None),
    }
    assert record(
        {
            "viewer_fps": lambda: sys.exit(3),
            "vq_bench": boom,
            "work_split": lambda: sys.exit(0),
            "closeup": lambda: sys.exit("no GL"),
            "crowd": lambda: None,
        }
    ) == {
        "viewer_fps": (3, None),
        "vq_bench": (1, "RuntimeError: boom"),
        "work_split": (0, None),
        "closeup": (1, "no GL"),
        "crowd": (0, None),
    }


def test_per_pose_flip_row_against_the_cheapest_shadows():
    from lightslab.bench.summary import claims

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


def _small_fields(ctx):
    from scenes import ball_on_floor

    from lightslab.bake.baker import bake_object
    from lightslab.core.mesh import load_object_mesh

    scene = ball_on_floor()
    return scene, {
        o.name: bake_object(ctx, o, load_object_mesh(o), uv=4, st=16, supersample=1) for o in scene.objects
    }


def test_work_split_measure_records_frame_and_replay(ctx, monkeypatch):
    """bench/work_split.measure runs the frame and its replay of each pose and records their
    medians and the ratios ``split`` makes of them. The rasterizer threads are a stand-in (any
    GL): each reading advances by 1 ms, so every draw counts exactly 1 ms of rasterizer work."""
    from lightslab.bench import work_split
    from lightslab.bench.matrix import Pose

    class Threads:
        def __init__(self) -> None:
            self.t, self.busy = 0, 0

        def __len__(self) -> int:
            return 2

        def keep_busy(self, draw) -> None:
            draw()
            self.busy += 1

        def ns(self) -> int:
            self.t += 1_000_000
            return self.t

        def close(self) -> None:
            pass

    threads = Threads()
    monkeypatch.setattr(work_split, "RasterThreads", lambda: threads)
    scene, fields = _small_fields(ctx)
    res = work_split.measure(ctx, fields, [Pose("baked", scene)], 64, 48, frames=2, warmup=1)
    assert threads.busy == 1
    assert res["raster_threads"] == 2 and res["frames"] == 2 and res["size"] == [64, 48]
    (row,) = res["poses"]
    assert row["pose"] == "baked"
    for name in ("frame", "replay"):
        assert set(row[name]) == {"wall", "main", "raster"}
        assert row[name]["raster"] == pytest.approx(1.0)
    assert row == {"pose": "baked", "frame": row["frame"], "replay": row["replay"],
                   **work_split.split(row["frame"], row["replay"], 2)}  # fmt: skip


def test_raster_threads_are_the_llvmpipe_threads_that_draw(ctx):
    """work_split.RasterThreads finds this process's llvmpipe rasterizer threads and keeps
    those that run a draw."""
    from lightslab.bench.work_split import RasterThreads
    from lightslab.render.lightfield import LightFieldRenderer

    if "llvmpipe" not in ctx.info.get("GL_RENDERER", ""):
        need(
            "llvmpipe",
            f"RasterThreads reads llvmpipe's threads; GL_RENDERER is {ctx.info.get('GL_RENDERER')!r}",
        )
    scene, fields = _small_fields(ctx)
    r = LightFieldRenderer(ctx, fields, scene)
    threads = RasterThreads()
    try:
        found = len(threads)
        threads.keep_busy(lambda: (r.render(scene, 64, 48), ctx.finish()))
        print(f"llvmpipe threads: {found} in the process, {len(threads)} ran the draw")
        assert 1 <= len(threads) <= found
    finally:
        threads.close()
        r.release()
