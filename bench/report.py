"""The benchmark report: JSON data, a markdown table, plots, and a snippet for the README.

Everything here is computed from the results of one run (``bench/run.py``), so the figures,
the Pareto front, the recommended defaults and the claim checks always come from the same
measurements. Per configuration and scene, poses are combined as: frame time = median of the
per-pose medians (min = smallest frame of any pose), error = mean over poses.

Pareto front: a configuration is on it when no other configuration of the same scene is at
least as fast *and* at least as accurate (mean FLIP) and strictly better in one of them.

Recommended default (the issue: "the default bake resolution and interpolation are the ones
the front recommends for the demo scene"): among the demo's light-field configurations that
differ from the default only in bake resolution or interpolation (all shadows, normal field,
soft visibility, uncompressed) and whose fields fit ``MEMORY_BUDGET`` on the GPU, take those
on their own time-FLIP front and pick the knee: the smallest FLIP / best FLIP + time / best
time (each relative to the best measured, so the choice does not depend on units). Memory is
a budget, not a third axis: ALGORITHM.md §9 calls it the binding constraint, and a GPU holds
the fields of every object of a scene at once.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.image.imageio import atomic_write, write_image

__all__ = ["aggregate", "claims", "pareto_front", "recommend", "write_report"]

MIB = 2**20
MEMORY_BUDGET = 2**30
"""GPU bytes the demo's fields may take for a configuration to be recommended as default."""


# --------------------------------------------------------------------------- numbers


def _clean(x: Any) -> Any:
    """JSON-safe: numpy scalars to Python, inf / nan to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def _mean(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.fmean(vals) if vals else None


def probe_reference(results: dict) -> float | None:
    """The load probe's reference time (ms), the unit of load-corrected frame times: its median
    over the run, so corrected times are at the run's typical load (a reference taken from the
    quietest moments would extrapolate beyond what was observed)."""
    probe = results.get("load_probe") or {}
    return probe.get("reference_ms", probe.get("median_ms"))


def corrected_ms(t: dict, ref: float | None) -> float:
    """Load-corrected frame time of one measurement (``t`` has "time" and maybe "load")."""
    load = t.get("load")
    if ref and load and load.get("probe_ratio"):
        return float(load["probe_ratio"] * ref)
    return float(t["time"]["median_ms"])


def aggregate(scene: dict, ref: float | None = None) -> list[dict]:
    """One summary row per measured configuration of a scene (poses combined); ``time_ms`` is
    load-corrected when the run has a probe reference ``ref`` (ms), else the raw median."""
    rows = []
    for c in scene.get("configs", []):
        poses = c.get("poses")
        if not poses:
            rows.append(
                {
                    "config": c.get("config"),
                    "renderer": c.get("renderer"),
                    "error": c.get("error") or c.get("unavailable"),
                }
            )
            continue
        row = {
            "config": c["config"],
            "renderer": c["renderer"],
            "axis": c.get("axis"),
            "describe": c.get("describe", ""),
            "median_ms": statistics.median(p["time"]["median_ms"] for p in poses),
            "time_ms": statistics.median(corrected_ms(p, ref) for p in poses),
            "min_ms": min(p["time"]["min_ms"] for p in poses),
            "flip": _mean([p.get("flip") for p in poses]),
            "psnr": _mean([p.get("psnr") for p in poses]),
            "ssim": _mean([p.get("ssim") for p in poses]),
            "gpu_bytes": c.get("gpu_bytes"),
            "bake_seconds": c.get("bake_seconds", 0.0),
            "options": c.get("options"),
            "vq": c.get("vq"),
            "per_pose_ms": {p["pose"]: p["time"]["median_ms"] for p in poses},
            "per_pose_flip": {p["pose"]: p.get("flip") for p in poses},
        }
        multiples = [p.get("limit_multiple") for p in poses if p.get("limit_multiple")]
        if multiples:
            row["limit_multiple"] = statistics.median(multiples)
            row["limit_ms"] = statistics.median(
                p["limit_time"]["median_ms"] for p in poses if "limit_time" in p
            )
            row["atlas_fetches_per_pixel"] = _mean(
                [p["fetches"]["atlas_fetches_per_pixel"] for p in poses if "fetches" in p]
            )
        if c.get("vq_info"):
            row["vq_info"] = c["vq_info"]
        rows.append(row)
    return rows


def _t(row: dict) -> float:
    return row.get("time_ms", row.get("median_ms"))


def pareto_front(rows: list[dict]) -> set[str]:
    """Names ("config|renderer") of the rows no other row dominates in (time_ms, flip)."""
    pts = [(_key(r), _t(r), r["flip"]) for r in rows if r.get("flip") is not None]
    front = set()
    for name, t, f in pts:
        dominated = any((t2 <= t and f2 <= f) and (t2 < t or f2 < f) for _, t2, f2 in pts)
        if not dominated:
            front.add(name)
    return front


def _key(row: dict) -> str:
    return row["config"] + "|" + row["renderer"]


def recommend(demo_rows: list[dict]) -> dict[str, Any] | None:
    """The recommended default light-field configuration of the demo (rule in the module doc)."""
    cands = [
        r
        for r in demo_rows
        if r.get("renderer") == "lightfield"
        and r.get("flip") is not None
        and r.get("axis") in ("default", "resolution", "interpolation")
        and r.get("options", {}).get("shadows") == 2
        and r.get("options", {}).get("normal_field")
        and r.get("options", {}).get("soft_shadows")
        and not r.get("vq")
        and r.get("gpu_bytes")
    ]
    fits = [r for r in cands if r["gpu_bytes"] <= MEMORY_BUDGET]
    if not fits:
        return None
    front = pareto_front(fits)
    on = [r for r in fits if _key(r) in front]
    best_f = min(r["flip"] for r in fits)
    best_t = min(_t(r) for r in fits)

    def cost(r: dict) -> float:
        return r["flip"] / best_f + _t(r) / best_t

    pick = min(on, key=cost)
    return {
        "config": pick["config"],
        "describe": pick["describe"],
        "cost": cost(pick),
        "candidates": [
            {
                "config": r["config"],
                "on_front": _key(r) in front,
                "fits_budget": r["gpu_bytes"] <= MEMORY_BUDGET,
                "cost": cost(r),
                "flip": r["flip"],
                "time_ms": _t(r),
                "gpu_mib": r["gpu_bytes"] / MIB,
            }
            for r in sorted(cands, key=lambda r: (r["gpu_bytes"] > MEMORY_BUDGET, cost(r)))
        ],
        "rule": f"among the resolution / interpolation variants whose fields fit {MEMORY_BUDGET / MIB:.0f} MiB "
        "of GPU memory, the knee of their time-FLIP front: smallest FLIP / best FLIP + time / best time",
    }


def _sweep_claims(results: dict, ref: float | None) -> list[dict]:
    out: list[dict] = []
    sweep = results.get("sweep", {}).get("levels", [])
    if len(sweep) < 2:
        return out
    lo, hi = sweep[0], sweep[-1]
    lf_lo, lf_hi = corrected_ms(lo["lightfield"], ref), corrected_ms(hi["lightfield"], ref)
    loads = f"{lf_lo:.1f} ms -> {lf_hi:.1f} ms load-corrected, x{lf_hi / lf_lo:.2f}; raw " + (
        f"{lo['lightfield']['time']['median_ms']:.1f} -> {hi['lightfield']['time']['median_ms']:.1f} ms"
    )
    same = hi["lightfield"].get("first_level_ratio")
    if same is not None:  # both levels in the same interleaved frames (run.sweep)
        per_pose = ", ".join(
            f"{pp['pose']} x{pp['lightfield']['first_level']['ratio']:.3f}" for pp in hi.get("poses", [])
        )
        measured, ratio = f"x{same:.3f} in the same frames (median over poses: {per_pose}); {loads}", same
    else:  # (a results file without the same-frame ratio: the levels timed apart, load-corrected)
        measured, ratio = f"x{lf_hi / lf_lo:.2f} ({loads})", lf_hi / lf_lo
    out.append(
        {
            "claim": f"light-field frame time at {hi['triangles_object']:,} bunny triangles within 10% "
            f"of that at {lo['triangles_object']:,}",
            "measured": measured,
            "holds": abs(ratio - 1.0) <= 0.10,
        }
    )
    common = [s for s in lo.get("raster", {}) if s in hi.get("raster", {})]
    if common:
        s = common[0]
        r_lo, r_hi = corrected_ms(lo["raster"][s], ref), corrected_ms(hi["raster"][s], ref)
        out.append(
            {
                "claim": "raster frame time grows with the triangle count",
                "measured": f"shadow {s}: {r_lo:.1f} ms -> {r_hi:.1f} ms (x{r_hi / r_lo:.2f}, load-corrected)",
                "holds": r_hi / r_lo > 1.10,
            }
        )
    best = None
    for lv in sweep:
        if lv["triangles_object"] < 1_000_000:
            continue
        lf = lv["lightfield"]
        for size, r in lv.get("raster", {}).items():
            # Timed in the same interleaved frames: the raw medians compare directly.
            speed = r["time"]["median_ms"] / lf["time"]["median_ms"]
            fair = lf["flip"] <= r["flip"]
            cand = (fair, speed, lv["triangles_object"], size, lf["flip"], r["flip"], lf, r)
            if best is None or cand[:2] > best[:2]:
                best = cand
    if best is not None:
        fair, speed, tris, size, lf_flip, r_flip, lf, r = best
        note = "" if fair else " — the light-field FLIP is higher than every raster configuration's"
        poses = lf.get("per_pose_flip") or {}
        by_pose = "; ".join(
            f"{pose} {f:.4f} vs {r['per_pose_flip'][pose]:.4f}"
            for pose, f in poses.items()
            if f is not None and r.get("per_pose_flip", {}).get(pose) is not None
        )
        mean = f"mean FLIP over {len(poses)} poses " if len(poses) > 1 else "FLIP "
        out.append(
            {
                "claim": "at >= 1 M triangles the light field is >= 10x faster than raster with shadows, "
                "at equal or lower FLIP",
                "measured": f"{tris:,} triangles: light field {lf['time']['median_ms']:.0f} ms, raster "
                f"(shadow {size}) {r['time']['median_ms']:.0f} ms in the same frames: x{speed:.1f}; {mean}"
                f"{lf_flip:.4f} vs {r_flip:.4f}{note}"
                + (f" (pose by pose: {by_pose})" if len(poses) > 1 else ""),
                "holds": bool(fair and speed >= 10.0),
            }
        )
    return out


def claims(results: dict) -> list[dict]:
    """The issue's checks, each with the measured figure and whether it holds."""
    ref = probe_reference(results)
    out = _sweep_claims(results, ref)
    demo = aggregate(results.get("demo", {}), ref)
    by = {(r["config"], r.get("renderer")): r for r in demo if "median_ms" in r}
    default = by.get(("default", "lightfield"))
    if default is None:
        return out
    if default.get("limit_multiple"):
        out.append(
            {
                "claim": "the default configuration is within 2x of the fetch limit",
                "measured": f"x{default['limit_multiple']:.2f} (median over poses of frame / fetch-only "
                f"replay of the same frame, interleaved; {default['median_ms']:.1f} vs {default['limit_ms']:.1f} ms)",
                "holds": default["limit_multiple"] <= 2.0,
            }
        )
    w, h = results["settings"]["width"], results["settings"]["height"]
    out.append(
        {
            "claim": f"demo at {w}x{h} renders in <= 50 ms per frame on this machine",
            "measured": f"{_t(default):.1f} ms load-corrected (raw median {default['median_ms']:.1f} ms, "
            f"fastest frame {default['min_ms']:.1f} ms)",
            "holds": _t(default) <= 50.0,
        }
    )
    cheapest = by.get(("shadow_256", "raster"))
    if cheapest is not None and default.get("per_pose_flip") and cheapest.get("per_pose_flip"):
        both = [
            (pose, f, cheapest["per_pose_flip"].get(pose))
            for pose, f in default["per_pose_flip"].items()
            if f is not None and cheapest["per_pose_flip"].get(pose) is not None
        ]
        out.append(
            {
                "claim": "demo scene, pose by pose: FLIP of the light field (default) against raster "
                "with the cheapest shadows (256²)",
                "measured": "; ".join(f"{pose} {f:.4f} vs {r:.4f}" for pose, f, r in both)
                + f" (light field lower on {sum(f <= r for _, f, r in both)} of {len(both)})",
                "holds": None,
            }
        )
    raster = by.get(("shadow_1024", "raster"))
    if raster is not None:
        out.append(
            {
                "claim": "demo scene, one run: light field (default) against raster (cube shadow maps 1024²)",
                "measured": f"light field {_t(default):.1f} ms, FLIP {default['flip']:.4f}; raster "
                f"{_t(raster):.1f} ms, FLIP {raster['flip']:.4f} (load-corrected)",
                "holds": None,
            }
        )
    return out


# --------------------------------------------------------------------------- files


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
            f"| {r['renderer']} | **{r['config']}**: {r['describe']} | {_t(r):.1f} | "
            f"{r['median_ms']:.1f} ({r['min_ms']:.1f}) | "
            f"{_fmt(r.get('limit_multiple'), '.2f')} | {_fmt(r['flip'], '.4f')} | {_fmt(r['psnr'], '.2f')} | "
            f"{_fmt(r['ssim'], '.4f')} | {gpu_txt} | {_fmt(r.get('bake_seconds'), '.1f')} | {'★' if _key(r) in front else ''} |"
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


def _plots(results: dict, out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: dict[str, Path] = {}
    ref = probe_reference(results)
    env = results["environment"]
    device = f"{env.get('GL_RENDERER')}, LP_NUM_THREADS={env.get('LP_NUM_THREADS') or 'default'}"
    w, h = results["settings"]["width"], results["settings"]["height"]
    for label in ("demo", "assets"):
        if label not in results:
            continue
        rows = [r for r in aggregate(results[label], ref) if r.get("flip") is not None]
        if not rows:
            continue
        front = pareto_front(rows)
        fig, ax = plt.subplots(figsize=(8, 5.5))
        for renderer, marker, colour in (("lightfield", "o", "tab:blue"), ("raster", "s", "tab:orange")):
            pts = [r for r in rows if r["renderer"] == renderer]
            ax.scatter(
                [_t(r) for r in pts],
                [r["flip"] for r in pts],
                marker=marker,
                color=colour,
                label=renderer,
                zorder=3,
            )
            for r in pts:
                ax.annotate(
                    r["config"],
                    (_t(r), r["flip"]),
                    fontsize=6.5,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        fr = sorted((r for r in rows if _key(r) in front), key=_t)
        ax.step(
            [_t(r) for r in fr],
            [r["flip"] for r in fr],
            where="post",
            color="k",
            lw=1,
            ls="--",
            label="Pareto front",
        )
        ax.scatter(
            [_t(r) for r in fr],
            [r["flip"] for r in fr],
            s=90,
            facecolors="none",
            edgecolors="k",
            zorder=4,
        )
        default = next((r for r in rows if r["config"] == "default" and r["renderer"] == "lightfield"), None)
        if default is not None:
            ax.scatter(
                [_t(default)],
                [default["flip"]],
                marker="*",
                s=220,
                color="tab:blue",
                edgecolors="k",
                zorder=5,
                label="light-field default",
            )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"frame time at {w}x{h}, ms, load-corrected (log)")
        ax.set_ylabel("mean FLIP against the exact image, log (lower is better)")
        ax.set_title(f"{label}: speed against error\n{device}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"pareto_{label}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths[f"pareto_{label}"] = path
    levels = results.get("sweep", {}).get("levels", [])
    if levels:
        fig, ax = plt.subplots(figsize=(8, 5))
        tris = [lv["triangles_object"] for lv in levels]
        ax.plot(
            tris,
            [corrected_ms(lv["lightfield"], ref) for lv in levels],
            "o-",
            label="light field (default options)",
        )
        if all(lv["lightfield"].get("limit_multiple") for lv in levels):
            ax.plot(
                tris,
                [corrected_ms(lv["lightfield"], ref) / lv["lightfield"]["limit_multiple"] for lv in levels],
                "o:",
                color="tab:blue",
                alpha=0.6,
                label="fetch limit of the light field",
            )
        sizes = sorted({s for lv in levels for s in lv.get("raster", {})}, key=int)
        for s in sizes:
            pts = [
                (lv["triangles_object"], corrected_ms(lv["raster"][s], ref))
                for lv in levels
                if s in lv.get("raster", {})
            ]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "s-", label=f"raster, cube shadow maps {s}²")
        paths["triangles"] = _save_loglog(
            fig,
            ax,
            "triangles of the bunny (the rest of the demo scene unchanged)",
            f"frame time at {w}x{h}, ms, load-corrected (log)",
            f"demo scene, bunny subdivided: cost against geometry\n{device}",
            out / "triangles.png",
        )
    bakes = [b for b in results.get("bakes", []) if not b.get("shared_with") and b["seconds"] > 0]
    if bakes:
        fig, ax = plt.subplots(figsize=(8, 5))
        for scene_label, marker in (("demo", "o"), ("assets", "^"), ("sweep", "s")):
            pts = [b for b in bakes if b["scene"] == scene_label]
            if pts:
                sc = ax.scatter(
                    [b["rays"] * b["supersample"] ** 2 for b in pts],
                    [b["seconds"] for b in pts],
                    c=np.log10([max(b["triangles"], 1) for b in pts]),
                    cmap="viridis",
                    marker=marker,
                    label=scene_label,
                )
        fig.colorbar(sc, ax=ax, label="log10 triangles")
        paths["bake_time"] = _save_loglog(
            fig,
            ax,
            "samples baked (rays x supersample²)",
            "bake seconds per object",
            f"bake time per object against resolution\n{device}",
            out / "bake_time.png",
        )
    return paths


def _save_loglog(fig, ax, xlabel: str, ylabel: str, title: str, path: Path) -> Path:
    """Log-log axes, labels, grid and legend, written to ``path`` (the figure is closed)."""
    import matplotlib.pyplot as plt

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _images(images: dict[str, np.ndarray], out: Path) -> dict[str, Path]:

    paths = {}
    for name, img in images.items():
        path = out / "images" / f"{name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_image(str(path), img)
        paths[f"image_{name}"] = path
    return paths


def _duration(results: dict) -> str:
    total = results.get("run_seconds", 0.0) / 60
    other = (results.get("stage_seconds") or {}).get("other_benches")
    if not other:
        return f"{total:.1f} min"
    return f"{total - other / 60:.1f} min for this matrix, {other / 60:.1f} min more for the other benches"


def failed_benches(results: dict) -> dict[str, str]:
    """The other benches of the run (viewer frame rate, VQ) that did not finish: name -> why.

    Each is recorded as ``{"exit_status": int, "error": message or None, "seconds": s}``
    (``run._optional_benches``); a results file may also hold a message as the exit status,
    or a bare ``"failed: ..."`` string: those read the same."""
    out: dict[str, str] = {}
    for name, v in (results.get("other_benches") or {}).items():
        if isinstance(v, str):  # (older runs)
            out[name] = v
        elif isinstance(v, dict) and (v.get("error") or v.get("exit_status") not in (0, None)):
            status = v.get("exit_status")
            out[name] = v.get("error") or (status if isinstance(status, str) else f"exit status {status}")
    return out


def _markdown(results: dict, plots: dict[str, Path], out: Path, snippet: bool) -> str:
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


def write_report(results: dict, images: dict[str, np.ndarray], out: Path) -> dict[str, Path]:
    """Write results.json, report.md, the plots, sample images and README_SNIPPET.md to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = _clean(results)
    results["summary"] = {
        label: aggregate(results[label], probe_reference(results))
        for label in ("demo", "assets")
        if label in results
    }
    results["claims"] = claims(results)
    results["recommendation"] = recommend(results["summary"].get("demo", []))
    paths: dict[str, Path] = {}
    json_path = out / "results.json"
    atomic_write(json_path, json.dumps(_clean(results), indent=1, allow_nan=False).encode())
    paths["json"] = json_path
    paths.update(_plots(results, out))
    paths.update(_images(images, out))
    md = out / "report.md"
    atomic_write(md, _markdown(results, paths, out, snippet=False).encode())
    paths["markdown"] = md
    snip = out / "README_SNIPPET.md"
    atomic_write(snip, _markdown(results, paths, out, snippet=True).encode())
    paths["snippet"] = snip
    return paths


def main(argv: list[str] | None = None) -> int:
    """``python -m lightslab.bench.report [DIR]``: rewrite a report from its ``results.json``
    (after a change to this module; the measurements and sample images stay as they are)."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0] if args else "bench/results")
    results = json.loads((out / "results.json").read_text())
    for key in ("summary", "claims", "recommendation"):
        results.pop(key, None)
    for p in write_report(results, {}, out).values():
        print(f"wrote {p}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
