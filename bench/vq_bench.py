"""Vector quantisation on the demo scene: the paper's Table 1 for this project, its image cost
and its frame-time cost (issue: compression, docs/METHOD.md §6).

One run, one machine, one GL context:

1. the demo scene is baked at its own (default) resolutions, or ``--bundle`` is read;
2. every codebook is trained (wall time = "training time on this machine"), the compressed
   bundle is written and read back (verified), so disk bytes are the files' bytes;
3. per object: raw bytes (16 per ray), GPU bytes (the object's indices, codebooks and union
   tiles in ``VQAtlas``) and disk bytes (its container), with the ratios; totals also give the
   atlas's real allocation (packing slack included) against the uncompressed ``FieldAtlas``;
4. images at 640x480 (the CLI's default size) for several poses of the demo animation: the
   exact renderer, the light-field renderer on the uncompressed fields and on the compressed
   ones: PSNR and mean FLIP against the exact image, and the drop / rise compression causes;
5. frame time: both renderers alternately, ``--frames`` frames each after a warm-up, GPU-
   synchronous (``ctx.finish()``), median; the ratio compressed / uncompressed.

Results: ``bench/results/vq.json`` and ``vq.md`` (names the GL renderer: llvmpipe timings
depend on the CPU cores).

    python -m lightslab.bench.vq_bench [--bundle DEMO.lsb] [--frames 12] [--out bench/results] [--keep VQ.lsb]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lightslab.bake import vq
from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_read import read_bundle
from lightslab.core.animation import scene_at
from lightslab.core.demo import load_demo_scene
from lightslab.gl.context import gl_limits, headless_context
from lightslab.image.imageio import atomic_write
from lightslab.image.metrics import compare
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

__all__ = ["main", "run"]

POSES = (0.0, 1.3, 2.6)
"""Animation times of the demo scene that are rendered (limbs and key light move)."""


def _frame_ms(ctx, renderer, scene, w: int, h: int, frames: int) -> list[float]:
    fbo = renderer._target(w, h)
    out = []
    for _ in range(frames):
        ctx.finish()
        t = time.perf_counter()
        renderer.render_to(scene, fbo, w, h)
        ctx.finish()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def run(
    ctx,
    scene_bundle,
    out_dir: Path,
    *,
    sizes: list[tuple[int, int]] | None = None,
    frames: int = 12,
    settings=None,
    progress=None,
    compressed: tuple[dict, float, float] | None = None,
) -> dict:
    """Compress the bundle's objects, write and read the compressed bundle in ``out_dir``,
    measure sizes, images and frame times; returns the report (also see ``main``).

    ``compressed``: the bundle's objects already compressed with ``settings`` in this run, with
    the training's wall and CPU seconds (``lightslab bench`` trains them for its matrix), so
    they are not trained twice."""

    scene, bundle = scene_bundle
    sizes = sizes or [(640, 480)]
    plain = dict(bundle.objects)
    # Identical parts share arrays, as bake_scene shares them (a read bundle has copies).
    by_hash: dict[tuple, object] = {}
    for name, f in plain.items():
        key = (f.mesh_hash, f.uv, f.st, tuple(sorted(f.slabs)), f.supersample)
        if key in by_hash:
            plain[name] = _alias(by_hash[key], name)
        else:
            by_hash[key] = f

    if compressed is None:
        t0, c0 = time.perf_counter(), time.process_time()
        comp = vq.compress_fields(plain, settings=settings, progress=progress)
        train_s, train_cpu = time.perf_counter() - t0, time.process_time() - c0
    else:
        comp, train_s, train_cpu = compressed
        if set(comp) != set(plain):
            raise ValueError(f"compressed objects {sorted(comp)} are not the bundle's {sorted(plain)}")
    path = Path(out_dir) / "demo_vq.lsb"
    manifest = write_bundle(path, comp)
    comp = dict(read_bundle(path).objects)  # what a user loads: verified, decoded from disk
    disk = {e["name"]: e["file_bytes"] for e in manifest["objects"]}

    field_only = LightFieldOptions(mesh_closeups=False)  # compare the fields, not meshes drawn for both
    lf_plain = LightFieldRenderer(ctx, plain, scene, field_only)
    lf_vq = LightFieldRenderer(ctx, comp, scene, field_only)
    truth = TruthRenderer()
    rows, images = [], []
    try:
        gpu_vq = lf_vq.gpu_bytes_per_object()
        for name, f in comp.items():
            raw = f.raw_bytes
            rows.append(
                {
                    "object": name,
                    "rays": f.ray_count,
                    "geometry_codewords": len(f.codebooks.geometry) - 1,
                    "ambient_codewords": len(f.codebooks.ambient) - 1,
                    "raw_bytes": raw,
                    "gpu_bytes": gpu_vq[name],
                    "gpu_ratio": raw / gpu_vq[name],
                    "disk_bytes": disk[name],
                    "disk_ratio": raw / disk[name],
                    "train_seconds": f.codebooks.train_seconds,
                }
            )
        raw_total = sum(r["raw_bytes"] for r in rows)
        disk_total = sum(disk.values())
        totals = {
            "raw_bytes": raw_total,
            "gpu_bytes": lf_vq.atlas.gpu_bytes,
            "gpu_ratio": raw_total / lf_vq.atlas.gpu_bytes,
            "gpu_bytes_uncompressed": lf_plain.atlas.gpu_bytes,
            "disk_bytes": disk_total,
            "disk_ratio": raw_total / disk_total,
            "train_seconds": train_s,
            "train_cpu_seconds": train_cpu,
        }
        for w, h in sizes:
            for t in POSES:
                s = scene_at(scene, t)
                ref = truth.render(s, w, h)
                a = compare(ref, lf_plain.render(s, w, h))
                b = compare(ref, lf_vq.render(s, w, h))
                images.append(
                    {
                        "size": f"{w}x{h}",
                        "time": t,
                        "psnr_uncompressed": a["psnr"],
                        "psnr_vq": b["psnr"],
                        "psnr_drop_db": a["psnr"] - b["psnr"],
                        "flip_uncompressed": a["flip"],
                        "flip_vq": b["flip"],
                        "flip_rise": b["flip"] - a["flip"],
                    }
                )
        w, h = sizes[0]
        s = scene_at(scene, POSES[0])
        for r in (lf_plain, lf_vq):
            _frame_ms(ctx, r, s, w, h, 2)  # warm-up: compiles, uploads
        tp, tv = [], []
        for _ in range(frames):  # alternate so that load changes hit both alike
            tp += _frame_ms(ctx, lf_plain, s, w, h, 1)
            tv += _frame_ms(ctx, lf_vq, s, w, h, 1)
        frame = {
            "size": f"{w}x{h}",
            "frames": frames,
            "uncompressed_ms": float(np.median(tp)),
            "vq_ms": float(np.median(tv)),
            "ratio": float(np.median(tv) / np.median(tp)),
        }
    finally:
        lf_plain.release()
        lf_vq.release()
    limits = gl_limits(ctx)
    return {
        "renderer": limits.renderer,
        "cpus": os.cpu_count(),
        "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
        "block": list(next(iter(comp.values())).block),
        "objects": rows,
        "totals": totals,
        "images": images,
        "frame": frame,
    }


def _alias(f, name: str):
    return dataclasses.replace(f, name=name, bake_seconds=0.0)


def _fmt(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.2f}"


def write_report(report: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "vq.json", (json.dumps(report, indent=1, default=str) + "\n").encode())
    t, fr = report["totals"], report["frame"]
    lines = [
        "# Vector quantisation on the demo scene",
        "",
        f"GL renderer: {report['renderer']}. Block {'x'.join(map(str, report['block']))} "
        "(camera-plane u, v x focal-plane s, t samples per index).",
        "",
        "| object | codewords (geometry + ambient) | raw bytes | GPU bytes | GPU ratio | disk bytes | disk ratio | train s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in report["objects"]:
        lines.append(
            f"| {r['object']} | {r['geometry_codewords']} + {r['ambient_codewords']} | {r['raw_bytes']:,} | "
            f"{r['gpu_bytes']:,} | {r['gpu_ratio']:.1f}:1 | {r['disk_bytes']:,} | {r['disk_ratio']:.1f}:1 | "
            f"{r['train_seconds']:.1f} |"
        )
    lines += [
        f"| **total** (GPU: real allocation) | | {t['raw_bytes']:,} | {t['gpu_bytes']:,} | "
        f"**{t['gpu_ratio']:.1f}:1** | {t['disk_bytes']:,} | **{t['disk_ratio']:.1f}:1** | {t['train_seconds']:.1f} |",
        "",
        f"Uncompressed GPU atlas: {t['gpu_bytes_uncompressed']:,} bytes. Training time of all "
        f"codebooks on this machine: **{t['train_seconds']:.0f} s** wall, {t['train_cpu_seconds']:.0f} s "
        f"CPU on {report.get('cpus', '?')} cores, load average {report.get('load', '?')} (identical parts trained once).",
        "",
        "| image | PSNR uncompressed | PSNR VQ | drop | FLIP uncompressed | FLIP VQ | rise |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["images"]:
        lines.append(
            f"| {r['size']} t={r['time']:.1f} s | {_fmt(r['psnr_uncompressed'])} dB | {_fmt(r['psnr_vq'])} dB | "
            f"**{r['psnr_drop_db']:.2f} dB** | {r['flip_uncompressed']:.4f} | {r['flip_vq']:.4f} | "
            f"**{r['flip_rise']:+.4f}** |"
        )
    lines += [
        "",
        f"Frame time at {fr['size']} (median of {fr['frames']}, alternating): uncompressed "
        f"{fr['uncompressed_ms']:.1f} ms, VQ {fr['vq_ms']:.1f} ms: **{fr['ratio']:.2f}x**.",
        "",
    ]
    atomic_write(out / "vq.md", "\n".join(lines).encode())


def main(argv: list[str] | None = None, compressed: tuple[dict, float, float] | None = None) -> int:
    """The command line; ``compressed`` as in ``run`` (from ``lightslab bench``, with ``--bundle``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", help="an uncompressed bundle of the demo scene (default: bake it)")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--size", default="640x480")
    p.add_argument("--out", default="bench/results")
    p.add_argument("--keep", help="also keep the compressed bundle here")
    args = p.parse_args(argv)

    ctx = headless_context()
    scene = load_demo_scene()
    w, h = (int(x) for x in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        if args.bundle:
            bundle = read_bundle(args.bundle)
        else:
            write_bundle(Path(tmp) / "demo.lsb", bake_scene(scene, ctx=ctx, progress=False))
            bundle = read_bundle(Path(tmp) / "demo.lsb")
        report = run(
            ctx,
            (scene, bundle),
            Path(tmp),
            sizes=[(w, h)],
            frames=args.frames,
            progress=sys.stderr,
            compressed=compressed,
        )
        if args.keep:
            shutil.rmtree(args.keep, ignore_errors=True)
            shutil.copytree(Path(tmp) / "demo_vq.lsb", args.keep)
    write_report(report, Path(args.out))
    print((Path(args.out) / "vq.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
