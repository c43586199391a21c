"""The text of the benchmark report: ``report.md`` and the README snippet, in markdown (the
claims, the recommended default, one table per scene, the geometry sweep, bake times,
fetch counts), from the results of one run and the figures of ``bench/summary.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lightslab.bench.summary import (
    MIB,
    aggregate,
    claims,
    corrected_ms,
    pareto_front,
    probe_reference,
    recommend,
    row_key,
    row_ms,
)

__all__ = ["failed_benches", "markdown"]


def _fmt(v: Any, spec: str, none: str = "–") -> str:
    if v is None:
        return none
    return format(v, spec)


def _env_line(env: dict) -> str:
    threads = env.get("LP_NUM_THREADS") or f"unset (llvmpipe default: {env.get('cpu_count')} CPUs)"
    return (
        f"GL_RENDERER `{env.get('GL_RENDERER')}`, GL_VERSION `{env.get('GL_VERSION')}`, CPU {env.get('cpu')} "
        f"x{env.get('cpu_count')}, LP_NUM_THREADS {threads}, load average at start "
        f"{_fmt((env.get('load_average_start') or [None])[0], '.2f')}, end {_fmt((env.get('load_average_end') or [None])[0], '.2f')}"
    )


def _scene_table(rows: list[dict], front: set[str]) -> list[str]:
    lines = [
        "| renderer | configuration | ms, load-corrected | raw median ms (min) | × fetch limit | FLIP | PSNR dB "
        "| SSIM | GPU MiB | bake s | front |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r.get("renderer") or "", r.get("time_ms") or 1e9)):
        if "median_ms" not in r:
            lines.append(f"| {r.get('renderer')} | {r.get('config')} | {r.get('error')} | | | | | | | | |")
            continue
        gpu = r.get("gpu_bytes")
        vq = r.get("vq_info")
        gpu_txt = _fmt(gpu / MIB if gpu else None, ".0f")
        if vq and vq.get("vq_gpu_bytes"):
            gpu_txt += f" ({vq['vq_gpu_bytes'] / MIB:.0f} as VQ)"
        lines.append(
            f"| {r['renderer']} | **{r['config']}**: {r['describe']} | {row_ms(r):.1f} | "
            f"{r['median_ms']:.1f} ({r['min_ms']:.1f}) | "
            f"{_fmt(r.get('limit_multiple'), '.2f')} | {_fmt(r['flip'], '.4f')} | {_fmt(r['psnr'], '.2f')} | "
            f"{_fmt(r['ssim'], '.4f')} | {gpu_txt} | {_fmt(r.get('bake_seconds'), '.1f')} | {'★' if row_key(r) in front else ''} |"
        )
    return lines


def _poses_text(sweep: dict) -> str:
    poses = sweep.get("poses") or ["baked"]
    return ("poses " + ", ".join(poses)) if len(poses) > 1 else f"{poses[0]} pose"


def _sweep_table(sweep: dict, ref: float | None) -> list[str]:
    levels = sweep.get("levels", [])
    if not levels:
        return []
    sizes = sorted({s for lv in levels for s in lv.get("raster", {})}, key=int)
    head = (
        "| bunny triangles | scene triangles | light field ms, corrected (raw median, min) | × limit | LF FLIP "
        "| bake s | "
        + " | ".join(
            f"raster {s} ms, corrected (raw) | raster {s} / light field | raster {s} FLIP" for s in sizes
        )
        + " | exact s |"
    )
    lines = [head, "|" + "---|" * (7 + 3 * len(sizes))]
    for lv in levels:
        lf = lv["lightfield"]
        cells = [
            f"{lv['triangles_object']:,}",
            f"{lv['triangles_scene']:,}",
            f"{corrected_ms(lf, ref):.1f} ({lf['time']['median_ms']:.1f}, {lf['time']['min_ms']:.1f})",
            _fmt(lf.get("limit_multiple"), ".2f"),
            _fmt(lf.get("flip"), ".4f"),
            f"{lv['bake_seconds']:.1f}",
        ]
        for s in sizes:
            r = lv.get("raster", {}).get(s)
            cells += (
                [
                    f"{corrected_ms(r, ref):.1f} ({r['time']['median_ms']:.1f})",
                    f"{r['time']['median_ms'] / lf['time']['median_ms']:.1f}",
                    _fmt(r["flip"], ".4f"),
                ]
                if r
                else ["", "", ""]
            )
        cells.append(f"{lv['truth_seconds']:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _bake_table(bakes: list[dict]) -> list[str]:
    lines = [
        "| scene | object | triangles | uv | st | supersample | slabs | rays | raw MiB | bake s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    seen = set()
    for b in bakes:
        if b.get("shared_with"):
            continue
        key = (b["scene"], b["object"], b["uv"], b["st"], b["supersample"], b["triangles"])
        if key in seen:
            continue
        seen.add(key)
        lines.append(
            f"| {b['scene']} | {b['object']} | {b['triangles']:,} | {b['uv']} | {b['st']} | {b['supersample']} | "
            f"{b['slabs']} | {b['rays']:,} | {b['raw_bytes'] / MIB:.1f} | {b['seconds']:.2f}{' (cached)' if b.get('cached') else ''} |"
        )
    return lines


def _fetch_lines(rows: list[dict], scene: dict) -> list[str]:
    default = next(
        (c for c in scene.get("configs", []) if c.get("config") == "default" and c.get("poses")), None
    )
    if default is None or "fetches" not in default["poses"][0]:
        return []
    f = default["poses"][0]["fetches"]
    pp = f["per_pass"]
    return [
        f"Fetches counted in the default configuration's baked pose (instrumented copies of the renderer's "
        f"shaders, `bench/fetch_limit.py`): **{f['atlas_fetches_per_pixel']:.2f} bilinear atlas fetches per pixel** "
        f"({f['atlas_fetches_per_covered_pixel']:.1f} per covered pixel, at most {f['atlas_fetches_max']}), "
        f"plus {f['screen_per_pixel']:.2f} nearest G-buffer / visibility fetches. Per pass (per pixel, all pixels): "
        + "; ".join(
            f"{name}: {v['geometry']:.2f} geometry + {v['ambient']:.2f} ambient + {v['screen']:.2f} screen fetches, "
            f"{v['invocations']:.2f} invocations"
            for name, v in pp.items()
        )
        + (f". Uncounted fetch calls: {f['uncounted_fetch_calls']}" if f.get("uncounted_fetch_calls") else "")
        + ". The fetch-limit shader replays exactly these counts per pixel (plus one texelFetch of the count map) "
        "and nothing else. From the shader source (default options), per fragment: G-buffer pass 4 geometry "
        "fetches for the candidate depths, a hit 4 more to re-aim, 4 more for a fixed-point step unless the re-aimed samples agree with the guess, 4 more when the nearest layer is tried and "
        "up to 4 ambient fetches (up to 20 in all, once per proxy covering the pixel); occlusion pass, per "
        "(light, occluder) volume fragment: 1 G-buffer fetch, 1 union-tile fetch, 4 candidate fetches where the "
        "union is not empty and 4 re-aimed ones where a candidate lies before P; lighting pass: 3 G-buffer + 1 "
        "visibility fetch per light, and per light facing P 4 self-shadow candidate fetches (+4 re-aimed), none on "
        "objects that cannot shadow themselves (convex primitives seen from outside: 1 classifying fetch per pixel "
        "instead). "
        "These are the fetches whose results are used: llvmpipe runs both sides of every branch for a whole "
        "SIMD group (only loops end early), so the renderer executes more, and its multiple of the limit "
        "includes that.",
    ]


def _duration(results: dict) -> str:
    total = results.get("run_seconds", 0.0) / 60
    other = (results.get("stage_seconds") or {}).get("other_benches")
    if not other:
        return f"{total:.1f} min"
    return f"{total - other / 60:.1f} min for this matrix, {other / 60:.1f} min more for the other benches"


def failed_benches(results: dict) -> dict[str, str]:
    """The other benches of the run (viewer frame rate, VQ) that did not finish: name -> why.

    Each is recorded as ``{"exit_status": int, "error": message or None, "seconds": s}``
    (``run.optional_benches``); a results file may also hold a message as the exit status,
    or a bare ``"failed: ..."`` string: those read the same."""
    out: dict[str, str] = {}
    for name, v in (results.get("other_benches") or {}).items():
        if isinstance(v, str):  # (older runs)
            out[name] = v
        elif isinstance(v, dict) and (v.get("error") or v.get("exit_status") not in (0, None)):
            status = v.get("exit_status")
            out[name] = v.get("error") or (status if isinstance(status, str) else f"exit status {status}")
    return out


def markdown(results: dict, plots: dict[str, Path], out: Path, snippet: bool) -> str:
    """``report.md`` (``snippet`` False) or ``README_SNIPPET.md`` (True), which links the plots
    under ``bench/results/`` and leaves out the bake table and the other benches."""
    env = results["environment"]
    w, h = results["settings"]["width"], results["settings"]["height"]
    lines: list[str] = []
    title = "## Speed against error" if snippet else "# lightslab benchmark report"
    lines += [title, ""]
    lines.append(
        f"Measured by `lightslab bench{' --quick' if results['quick'] else ''}` on {env.get('date')} "
        f"({'quick mode: NOT representative' if results['quick'] else 'full run'}, {_duration(results)}), "
        f"{w}x{h}, median of {results['settings']['frames']} GPU-synchronous frames after {results['settings']['warmup']} warm-up "
        f"frames per configuration and pose, {results['settings']['poses']} poses per scene. Machine: {_env_line(env)}; "
        f"commit {str(env.get('git_commit'))[:10]}{' with ' + str(env.get('git_dirty_files')) + ' uncommitted files' if env.get('git_dirty_files') else ''}."
    )
    probe = results.get("load_probe")
    if probe:
        lines.append(
            "Timing on a shared machine: every measured frame is followed, in the same loop, by a frame of a "
            f"fixed fetch-only workload (the load probe: {probe['median_ms']:.1f} ms median over the run, "
            f"{probe['min_ms']:.1f} ms fastest, {probe['p90_ms']:.1f} ms 90th percentile). **Load-corrected ms** = "
            "median over frames of (frame / probe frame) × the run's median probe time: it cancels the "
            "changes of the other processes' load during the run, so configurations measured minutes apart "
            "compare, at this run's typical load (an idle machine is faster: see the fastest raw frames). "
            "Ratios within one loop (light field / its fetch limit; raster / light field in the geometry "
            "sweep) use the raw times of the same frames."
        )
    if results.get("fetch_counts_unavailable"):
        lines.append(
            f"**No fetch counts and no fetch limit** (× fetch limit: –): {results['fetch_counts_unavailable']}."
        )
    if results.get("bake_cache_hits"):
        lines.append(
            f"**{results['bake_cache_hits']} bakes came from the development cache** (LIGHTSLAB_BENCH_CACHE)."
        )
    failed = failed_benches(results)
    if failed:
        lines.append(
            "**Not measured in this run**: "
            + "; ".join(f"{name} ({why})" for name, why in failed.items())
            + " — figures of those benches elsewhere come from other runs."
        )
    lines.append("")
    rel = (lambda p: f"bench/results/{p.name}") if snippet else (lambda p: p.name)
    lines += ["### Claims", "", "| claim | measured | holds |", "|---|---|---|"]
    for c in claims(results):
        mark = {True: "yes", False: "**no**", None: "–"}[c["holds"]]
        lines.append(f"| {c['claim']} | {c['measured']} | {mark} |")
    lines.append("")
    ref = probe_reference(results)
    demo_rows = aggregate(results.get("demo", {}), ref)
    rec = recommend(demo_rows)
    if rec:
        lines += [
            "### Recommended default",
            "",
            f"**{rec['config']}** ({rec['describe']}). Rule: {rec['rule']}. Candidates, best first: "
            + "; ".join(
                f"{c['config']} (FLIP {c['flip']:.4f}, {c['time_ms']:.1f} ms, {c['gpu_mib']:.0f} MiB{', front' if c['on_front'] else ''}{'' if c['fits_budget'] else ', over budget'})"
                for c in rec["candidates"]
            )
            + ".",
            "",
        ]
    for label, name in (("demo", "Demo scene"), ("assets", "Asset scene")):
        if label not in results:
            continue
        rows = aggregate(results[label], ref)
        valid = [r for r in rows if r.get("flip") is not None]
        front = pareto_front(valid)
        sc = results[label]
        poses = ", ".join(
            f"{p['name']} ({p['note']}; exact render {p['truth_seconds']:.2f} s)" for p in sc["poses"]
        )
        lines += [
            f"### {name}",
            "",
            f"{sc['objects']} objects, {sc['triangles']:,} triangles, {sc['lights']} lights. Poses: {poses}. "
            "Frame time: median over poses of each pose's median (min: fastest frame); errors: mean over poses; "
            "× fetch limit: frame time over the fetch-only replay of the same frame (interleaved; the replay "
            "makes one fetch of every kind at every pixel even where the frame made none, so the limit errs in "
            "the renderer's favour); ★ on the Pareto front.",
            "",
        ]
        if f"pareto_{label}" in plots:
            lines += [f"![{label}: frame time against FLIP]({rel(plots[f'pareto_{label}'])})", ""]
        lines += _scene_table(rows, front)
        lines.append("")
        if label == "demo":
            lines += _fetch_lines(rows, sc)
            lines.append("")
    if results.get("sweep", {}).get("levels"):
        sw = results["sweep"]
        lines += [
            "### Cost against geometry",
            "",
            f"The demo scene ({_poses_text(sw)}) with the {sw['object']} subdivided (midpoint 1→4 and centroid 1→3 "
            f"splits: the same surface at every level, so the exact image does not change); each level baked anew at uv "
            f"{sw['bake']['uv']}, st {sw['bake']['st']}, supersample {sw['bake']['supersample']} (the rest of the scene keeps "
            "its default bake). Times are the median of the poses' medians, errors the mean over the poses, as in the "
            "scene tables.",
            "",
        ]
        if "triangles" in plots:
            lines += [f"![frame time against triangles]({rel(plots['triangles'])})", ""]
        lines += _sweep_table(sw, ref)
        lines.append("")
    if results.get("bakes") and not snippet:
        lines += ["### Bake time per object", ""]
        if "bake_time" in plots:
            lines += [f"![bake time]({rel(plots['bake_time'])})", ""]
        lines += _bake_table(results["bakes"])
        lines.append("")
    if results.get("other_benches") and not snippet:
        lines += ["### Other benches", ""]
        for k, v in results["other_benches"].items():
            lines.append(f"- {k}: {v}")
        lines.append("")
    if snippet:
        lines += [
            f"Reproduce ({_duration(results)} on the machine above; writes `bench/results/`):",
            "",
            "```",
            ".venv/bin/lightslab bench --out bench/results",
            "```",
            "",
            "Full tables, bake times and fetch counts: `bench/results/report.md`; raw data: `bench/results/results.json`.",
            "",
        ]
    return "\n".join(lines)
