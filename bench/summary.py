"""The figures of the benchmark report: per-configuration summaries, the Pareto front, the
recommended default and the claim checks, all computed from the results of one run
(``bench/run.py``), so they always come from the same measurements. Per configuration and
scene, poses are combined as: frame time = median of the per-pose medians (min = smallest
frame of any pose), error = mean over poses.

Pareto front: a configuration is on it when no other configuration of the same scene is at
least as fast *and* at least as accurate (mean FLIP) and strictly better in one of them.

Recommended default (the issue: "the default bake resolution and interpolation are the ones
the front recommends for the demo scene"): among the demo's light-field configurations that
differ from the default only in bake resolution or interpolation (all shadows, normal field,
soft visibility, uncompressed) and whose fields fit ``MEMORY_BUDGET`` on the GPU, take those
on their own time-FLIP front and pick the knee: the smallest FLIP / best FLIP + time / best
time (each relative to the best measured, so the choice does not depend on units). Memory is
a budget, not a third axis: docs/METHOD.md §9 calls it the binding constraint, and a GPU holds
the fields of every object of a scene at once.
"""

from __future__ import annotations

import statistics
from typing import Any

__all__ = [
    "MEMORY_BUDGET",
    "MIB",
    "aggregate",
    "claims",
    "corrected_ms",
    "pareto_front",
    "probe_reference",
    "recommend",
    "row_key",
    "row_ms",
]

MIB = 2**20
MEMORY_BUDGET = 2**30
"""GPU bytes the demo's fields may take for a configuration to be recommended as default."""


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


def row_ms(row: dict) -> float:
    """A summary row's frame time: load-corrected when measured so, else the raw median."""
    return row.get("time_ms", row.get("median_ms"))


def pareto_front(rows: list[dict]) -> set[str]:
    """Names ("config|renderer") of the rows no other row dominates in (time_ms, flip)."""
    pts = [(row_key(r), row_ms(r), r["flip"]) for r in rows if r.get("flip") is not None]
    front = set()
    for name, t, f in pts:
        dominated = any((t2 <= t and f2 <= f) and (t2 < t or f2 < f) for _, t2, f2 in pts)
        if not dominated:
            front.add(name)
    return front


def row_key(row: dict) -> str:
    """A summary row's name on the Pareto front: "config|renderer"."""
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
    on = [r for r in fits if row_key(r) in front]
    best_f = min(r["flip"] for r in fits)
    best_t = min(row_ms(r) for r in fits)

    def cost(r: dict) -> float:
        return r["flip"] / best_f + row_ms(r) / best_t

    pick = min(on, key=cost)
    return {
        "config": pick["config"],
        "describe": pick["describe"],
        "cost": cost(pick),
        "candidates": [
            {
                "config": r["config"],
                "on_front": row_key(r) in front,
                "fits_budget": r["gpu_bytes"] <= MEMORY_BUDGET,
                "cost": cost(r),
                "flip": r["flip"],
                "time_ms": row_ms(r),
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
            "measured": f"{row_ms(default):.1f} ms load-corrected (raw median {default['median_ms']:.1f} ms, "
            f"fastest frame {default['min_ms']:.1f} ms)",
            "holds": row_ms(default) <= 50.0,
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
                "measured": f"light field {row_ms(default):.1f} ms, FLIP {default['flip']:.4f}; raster "
                f"{row_ms(raster):.1f} ms, FLIP {raster['flip']:.4f} (load-corrected)",
                "holds": None,
            }
        )
    return out
