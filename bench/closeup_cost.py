"""What the close-up paths cost and buy on the demo (``python -m lightslab.bench.closeup_cost``).

Three light-field variants over the demo's three poses, against the exact renderer (PSNR and
mean FLIP), and their frame times at each size, the variants interleaved in one process
(medians of ``--rounds`` rounds of 3 frames):

- ``default``: close objects drawn as their meshes, casting through shadow maps of them;
- ``field_shadows``: the same meshes casting through their fields (``--no-mesh-shadows``);
- ``fields_alone``: every object drawn from its fields (``--no-mesh-closeups``).

Frames are timed "still" (the baked pose again and again: the shadow maps are kept from the
frame before) and "moving" (the three poses in turn: the maps are redrawn). Writes
``closeup_cost.json`` and ``closeup_cost.md`` into ``--out`` (default ``bench/results``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from lightslab.bake.cache import DEMO, bundle_for_scene
from lightslab.bench.matrix import demo_poses
from lightslab.core.demo import load_demo_scene
from lightslab.gl.context import gl_description, headless_context
from lightslab.image.metrics import flip, psnr
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

VARIANTS = {
    "default": LightFieldOptions(),
    "field_shadows": LightFieldOptions(mesh_shadows=False),
    "fields_alone": LightFieldOptions(mesh_closeups=False),
}


def measure(ctx, bundle, sizes: list[tuple[int, int]], rounds: int, log=print) -> dict:
    scene = load_demo_scene()
    poses = demo_poses(scene, 3)
    r = LightFieldRenderer(ctx, bundle, scene)
    truth = TruthRenderer()
    res: dict = {"gl": gl_description(ctx), "accuracy": {}, "frame_ms": {}}
    try:
        w, h = sizes[0]
        for p in poses:
            ref = truth.render(p.scene, w, h)
            row = {}
            for name, opts in VARIANTS.items():
                r.options = opts
                img = r.render(p.scene, w, h)
                row[name] = {"psnr": psnr(ref, img), "flip": flip(ref, img)}
            res["accuracy"][p.name] = row
            log(f"{p.name}: " + "  ".join(f"{k} {v['psnr']:.2f} dB" for k, v in row.items()))
        for w, h in sizes:
            for opts in VARIANTS.values():  # warm-up: programs, uploads
                r.options = opts
                for p in poses:
                    r.render(p.scene, w, h)
            times: dict[str, list[float]] = {f"{k}/{m}": [] for k in VARIANTS for m in ("still", "moving")}
            for rnd in range(rounds):
                for mode in ("still", "moving"):
                    for name, opts in VARIANTS.items():
                        r.options = opts
                        if mode == "still":  # the variant before changed the shares: maps anew
                            r.render(poses[0].scene, w, h)
                        ctx.finish()
                        t0 = time.perf_counter()
                        for i in range(3):
                            r.render(poses[0 if mode == "still" else (3 * rnd + i) % len(poses)].scene, w, h)
                        ctx.finish()
                        times[f"{name}/{mode}"].append((time.perf_counter() - t0) / 3 * 1e3)
            med = {k: statistics.median(v) for k, v in times.items()}
            res["frame_ms"][f"{w}x{h}"] = med
            log(f"{w}x{h}: " + "  ".join(f"{k} {v:.1f}" for k, v in med.items()))
    finally:
        r.release()
    return res


def markdown(res: dict, rounds: int) -> str:
    gl = res["gl"]
    names = list(VARIANTS)
    lines = [
        "# The close-up paths on the demo",
        "",
        f"`python -m lightslab.bench.closeup_cost`; {gl.get('GL_RENDERER')} ({gl.get('GL_VERSION')}). "
        "default: close objects as meshes casting through their shadow maps; field_shadows: "
        "`--no-mesh-shadows`; fields_alone: `--no-mesh-closeups`.",
        "",
        "| pose, PSNR dB / FLIP | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for pose, row in res["accuracy"].items():
        lines.append(
            f"| {pose} | " + " | ".join(f"{row[k]['psnr']:.2f} / {row[k]['flip']:.4f}" for k in names) + " |"
        )
    lines += [
        "",
        f"Frame ms, medians of {rounds} rounds of 3 frames, the variants interleaved; still: one pose "
        "(shadow maps kept), moving: the three poses in turn (maps redrawn).",
        "",
        "| size, still / moving | " + " | ".join(names) + " | default / fields_alone |",
        "|---" * (len(names) + 2) + "|",
    ]
    for size, med in res["frame_ms"].items():
        cells = [f"{med[f'{k}/still']:.1f} / {med[f'{k}/moving']:.1f}" for k in names]
        ratio = "{:.2f} / {:.2f}".format(
            *(med[f"default/{m}"] / med[f"fields_alone/{m}"] for m in ("still", "moving"))
        )
        lines.append(f"| {size} | " + " | ".join(cells) + f" | {ratio} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m lightslab.bench.closeup_cost", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--bundle", help="demo bundle (default: the cached bake, baked when missing)")
    ap.add_argument("--sizes", default="640x480,1280x720", help="frame sizes; the first also for accuracy")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    a = ap.parse_args(argv)
    sizes = [tuple(int(x) for x in s.lower().split("x")) for s in a.sizes.split(",")]
    ctx = headless_context()
    bundle = bundle_for_scene(DEMO, load_demo_scene(), a.bundle, ctx=ctx)
    res = measure(ctx, bundle, sizes, a.rounds)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "closeup_cost.json").write_text(json.dumps(res, indent=1, default=float))
    md = markdown(res, a.rounds)
    (a.out / "closeup_cost.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
