"""The lightslab command: bake, render, view, demo, bench (docs/SCENE.md, section 3 "Command line").

Exit status 0 on success, 2 on invalid input (one message on stderr), 1 on an internal failure.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import traceback
from pathlib import Path
from types import SimpleNamespace

from lightslab.bake.budget import DEFAULT_BUDGET_MIB, budget_table, fit_budget, refuse_slab_st_for_vq
from lightslab.bake.cache import bundle_for_scene, default_bundle_path
from lightslab.bake.cluster import BakeOptions, bake_bundle, plan_in_background, vq_table
from lightslab.bake.cluster_ray import RayPool
from lightslab.bake.vq_codec import DEFAULT_BLOCK, parse_block
from lightslab.bake.vq_train import VQSettings
from lightslab.bench.run import main as bench_main
from lightslab.bench.timing import offscreen_target, release_target, time_frames
from lightslab.core.animation import scene_at
from lightslab.core.demo import load_any_scene
from lightslab.core.errors import LightslabError
from lightslab.gl.context import headless_context
from lightslab.gl.resources import in_mib
from lightslab.image.imageio import write_image
from lightslab.image.metrics import difference_heatmap
from lightslab.render.lf_field_shadows import MODES as FIELD_MAP_MODES
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.render.truth import TruthRenderer
from lightslab.viewer.app import ViewerOptions
from lightslab.viewer.launch import run_demo, run_viewer
from lightslab.viewer.recent import RecentFiles
from lightslab.viewer.scripting import read_script


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size: expected WxH such as 640x480, got {text!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise argparse.ArgumentTypeError(f"--size: width and height must be 1..16384, got {text!r}")
    return w, h


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(
            f"expected a JSON object such as '{{\"adaptive\": false}}', got {text!r}"
        )
    return value


def _seconds(text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds (a number >= 0), got {text!r}") from None
    if not (t >= 0 and math.isfinite(t)):
        raise argparse.ArgumentTypeError(f"expected seconds (a number >= 0), got {text!r}")
    return t


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


def _finite(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return x


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return x


def cmd_bake(args: argparse.Namespace) -> int:

    scene = load_any_scene(args.scene)
    objects = None
    if args.objects is not None:
        objects = [s for s in args.objects.split(",") if s]
        if not objects:
            raise LightslabError(
                f"--objects: no names given (objects: {', '.join(o.name for o in scene.objects)})"
            )
        known = {o.name for o in scene.objects}
        unknown = [n for n in objects if n not in known]
        if unknown:
            raise LightslabError(
                f"--objects: no object named {', '.join(unknown)} in {args.scene} (objects: {', '.join(sorted(known))})"
            )
    if args.block and not args.vq:
        raise LightslabError("--block: only meaningful with --vq CODEWORDS")
    settings = None
    if args.vq:  # refuse bad VQ options before the minutes of baking
        settings = VQSettings(
            codewords=args.vq, block=parse_block(args.block) if args.block else DEFAULT_BLOCK
        )
    if args.workers is not None and args.ray is not None:
        raise LightslabError("--workers and --ray: give one (--workers N starts a local Ray cluster)")
    if args.budget is not None and args.st is not None:
        raise LightslabError("--budget and --st: give one (--budget chooses each object's --st)")
    if args.per_slab and args.budget is None:
        raise LightslabError("--per-slab: only meaningful with --budget MiB")
    if args.vq and args.st is None and args.budget is None:  # (with --budget: fit_budget refuses)
        refuse_slab_st_for_vq(scene, "give --st N, or remove slab_st")
    if args.st is None and (args.budget is not None or not args.vq):  # (--vq alone: the scene's st)
        scene, groups = fit_budget(scene, args.budget, uv=args.uv, per_slab=args.per_slab, vq=settings)
        if groups is not None:
            budget = DEFAULT_BUDGET_MIB if args.budget is None else args.budget
            if args.budget is None:
                print(
                    f"bake: the fields at the scene's settings exceed {DEFAULT_BUDGET_MIB} MiB; each "
                    "object's st is chosen to fit (give --budget MiB or --st N to choose)",
                    file=sys.stderr,
                )
            print(budget_table(groups, budget), file=sys.stderr)
    out = Path(args.output) if args.output else default_bundle_path(args.scene)
    options = BakeOptions(
        uv=args.uv,
        st=args.st,
        supersample=args.supersample,
        vq=settings,
        encoding="zstd" if args.zstd else "raw",
        force=args.force,
    )
    if args.workers is None and args.ray is None:
        report = bake_bundle(scene, out, objects=objects, options=options)
    else:
        pool = RayPool(workers=args.workers, address=args.ray)  # no Ray: says how to install it
        plan = plan_in_background(scene, objects, options)  # hashes the meshes while Ray starts
        with pool:
            report = bake_bundle(scene, out, objects=objects, options=options, pool=pool, plan=plan)
    if report.vq:
        print(vq_table(report), file=sys.stderr)
    print(f"bundle written: {out}", file=sys.stderr)
    return 0


def cmd_render(args: argparse.Namespace) -> int:

    if (args.debug or args.paper) and args.renderer != "lightfield":
        raise LightslabError("--debug and --paper belong to --renderer lightfield")
    scene = load_any_scene(args.scene)
    if args.time is not None:
        scene = scene_at(scene, args.time)
    w, h = args.size
    if args.renderer == "truth":
        truth = TruthRenderer()
        image = truth.render(scene, w, h)
        if args.repeat:
            _print_frame_times(None, lambda _fbo: truth.render(scene, w, h), w, h, args.repeat)
    else:
        ctx = headless_context()
        if args.renderer == "raster":
            r = RasterRenderer(ctx, shadow_size=args.shadow_size)
        else:
            bundle = bundle_for_scene(args.scene, scene, args.bundle)
            r = LightFieldRenderer(ctx, bundle, scene, options=_lf_options(args))
        try:
            image = r.render(scene, w, h)
            if args.repeat:
                _print_frame_times(ctx, lambda fbo: r.render_to(scene, fbo, w, h), w, h, args.repeat)
                if isinstance(r, LightFieldRenderer):  # its GPU memory, by part
                    print(f"GPU MiB: {in_mib(r.gpu_bytes())}")
        finally:
            r.release()
        if args.debug == "difference":
            image = difference_heatmap(TruthRenderer().render(scene, w, h), image)
    write_image(args.output, image)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


REPEAT_WARMUP = 2
"""Frames ``render --repeat`` draws before it starts timing."""


def _print_frame_times(ctx, draw, w: int, h: int, frames: int) -> None:
    """``render --repeat``: ``frames`` frames after ``REPEAT_WARMUP``, each between two
    ``ctx.finish()`` (the GPU work counted, none left over), into an offscreen target with no
    read back; prints the median and minimum in ms on stdout."""
    target = None if ctx is None else offscreen_target(ctx, w, h)
    sync = ctx if ctx is not None else SimpleNamespace(finish=lambda: None)
    try:
        seconds = time_frames(
            sync, [lambda: draw(None if target is None else target[0])], frames, REPEAT_WARMUP
        )[0]
    finally:
        if target is not None:
            release_target(ctx, target)
    ms = sorted(s * 1000.0 for s in seconds)
    print(f"frame ms: median {statistics.median(ms):.2f}, min {ms[0]:.2f}, over {len(ms)} frames")


def _lf_options(args: argparse.Namespace):

    opts = LightFieldOptions.paper() if args.paper else LightFieldOptions()
    opts.mesh_closeups = opts.mesh_closeups and not args.no_mesh_closeups
    opts.mesh_thin_parts = opts.mesh_thin_parts and not args.no_mesh_thin_parts
    opts.mesh_shadows = opts.mesh_shadows and not args.no_mesh_shadows
    opts.field_maps = args.field_maps
    opts.field_map_mib = args.field_map_mib
    if args.debug and args.debug != "difference":
        opts.debug = args.debug
        opts.debug_light = args.debug_light
    return opts


def cmd_view(args: argparse.Namespace) -> int:

    options = ViewerOptions(
        size=args.size,
        script=read_script(args.script) if args.script else None,
        exit_after_frames=args.exit_after,
        fixed_dt=args.fixed_dt,
        play=args.play,
        stats_out=args.stats_out,
        view=args.view or {},
        recent=RecentFiles(args.recent) if args.recent else None,
    )
    return run_viewer(args.scene, bundle=args.bundle, options=options)


def cmd_demo(args: argparse.Namespace) -> int:

    return run_demo(headless_output=args.headless)


def cmd_bench(args: argparse.Namespace) -> int:

    if args.out is not None:  # (refused before the benchmark's minutes, not after)
        try:
            Path(args.out).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise LightslabError(f"--out {args.out}: cannot make the folder there ({e.strerror})") from None
    return bench_main(quick=args.quick, out=args.out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lightslab",
        description=__doc__.splitlines()[0],
        epilog="Scene files, the shading model and every option: docs/SCENE.md. The method: "
        "docs/METHOD.md. Exit status 0 on success, 2 on invalid input, 1 on an internal failure.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("bake", help="bake per-object light fields into a bundle")
    b.add_argument("scene", help="scene .toml, .glb/.gltf, or @demo")
    b.add_argument("-o", "--output", help="bundle path (default: the per-scene cache)")
    b.add_argument("--uv", type=_positive, help="camera-plane samples per side (all objects)")
    b.add_argument("--st", type=_positive, help="focal-plane samples per side (all objects)")
    b.add_argument("--objects", help="comma-separated names: bake only these")
    b.add_argument(
        "--budget",
        type=_positive_float,
        metavar="MiB",
        help="GPU memory for the fields: each object's st is chosen from its geometry to fit (objects "
        "whose [objects.bake] sets st keep it; with --vq, the compressed fields fit); default: the scene's "
        f"settings, fitted to {DEFAULT_BUDGET_MIB} MiB when they exceed it",
    )
    b.add_argument(
        "--per-slab",
        action="store_true",
        help="with --budget: choose st for each slab axis of an object (+x -x, +y -y, +z -z) rather than one per object",
    )
    b.add_argument(
        "--supersample", type=_positive, help="samples per side in each focal-plane texel (default 2)"
    )
    b.add_argument(
        "--vq",
        type=_positive,
        metavar="CODEWORDS",
        help="vector-quantise the fields, at most CODEWORDS geometry codewords per object (paper: 16384)",
    )
    b.add_argument(
        "--block",
        default=None,
        metavar="UxVxSxT",
        help="with --vq: block of camera-plane x focal-plane samples per codeword (default 1x1x4x4)",
    )
    b.add_argument(
        "--zstd",
        action="store_true",
        help="store the fields zstd-compressed on disk (lossless); loading then decodes them into "
        "memory instead of mapping the files",
    )
    b.add_argument(
        "--force",
        action="store_true",
        help="bake every object named again (default: objects of the bundle whose mesh, material and "
        "settings are unchanged are kept, and an interrupted bake resumes)",
    )
    b.add_argument(
        "--workers",
        type=_positive,
        metavar="N",
        help="bake on a local Ray cluster of N workers, started and stopped by the command "
        "(needs pip install 'lightslab[ray]')",
    )
    b.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="bake on the running Ray cluster at ADDRESS (host:port of a `ray start --head`); "
        "the scene, meshes and bundle folder must be at the same paths on every node",
    )
    b.set_defaults(func=cmd_bake)

    r = sub.add_parser("render", help="render one image headless")
    r.add_argument("scene", help="scene .toml, .glb/.gltf, or @demo")
    r.add_argument("-o", "--output", required=True, help=".png (8-bit sRGB), .npy or .exr (linear float)")
    r.add_argument("--size", type=_size, default=(640, 480), help="image size WxH (default 640x480)")
    r.add_argument(
        "--renderer",
        choices=["lightfield", "raster", "truth"],
        default="lightfield",
        help="lightfield: the method, from a bundle (default); raster: meshes and shadow maps; "
        "truth: the exact image of docs/SCENE.md section 2, Shading model (ray traced)",
    )
    r.add_argument(
        "--bundle", help="light fields to render from (default: the per-scene cache, baked when missing)"
    )
    r.add_argument("--time", type=_finite, help="animation time in seconds")
    r.add_argument("--shadow-size", type=_positive, default=1024, help="raster: cube shadow map size")
    r.add_argument(
        "--repeat",
        type=_positive,
        metavar="N",
        help="after the image, time N more frames (after a warm-up, GPU-synchronous) and print "
        "'frame ms: median M, min m, over N frames' (and, for the light field, its GPU memory)",
    )
    r.add_argument(
        "--debug",
        choices=["ambient", "diffuse", "shadow", "depth", "slab", "normal", "mesh", "difference"],
        help="lightfield debug output (difference: heat map of the FLIP error against the exact image)",
    )
    r.add_argument(
        "--debug-light", type=int, default=0, help="the light whose shadow mask --debug shadow shows"
    )
    r.add_argument(
        "--paper",
        action="store_true",
        help="lightfield: the paper's own path (plain quadrilinear lookups, the diffuse field along the "
        "light ray, one depth comparison; docs/METHOD.md section 8, Options beyond the paper)",
    )
    r.add_argument(
        "--no-mesh-closeups",
        action="store_true",
        help="lightfield: draw every object from its fields, however close (default: objects whose "
        "field texels span more than 2 pixels dissolve into their meshes; --debug mesh shows them)",
    )
    r.add_argument(
        "--no-mesh-thin-parts",
        action="store_true",
        help="lightfield: objects whose thin parts are narrower than a texel of their fields stay fields "
        "when far (default: drawn as their meshes at every distance, so wires never vanish)",
    )
    r.add_argument(
        "--no-mesh-shadows",
        action="store_true",
        help="lightfield: objects drawn as their meshes cast their shadows from their fields (default: "
        "from their meshes, through shadow maps of the lights)",
    )
    maps_help = (
        "lightfield: shadows between objects through each light's shadow map of the fields (on), "
        "per-pair shadow volumes (off), or maps once a frame has many (light, occluder) pairs (auto)"
    )
    r.add_argument("--field-maps", choices=FIELD_MAP_MODES, default="auto", help=maps_help)
    r.add_argument(
        "--field-map-mib",
        type=_positive_float,
        help="lightfield: GPU memory the lights' shadow maps of the fields may take, MiB (default: what "
        "the lights need, 48 MiB up to 16 lights, 3 MiB more a light past that); their faces shrink to fit",
    )
    r.set_defaults(func=cmd_render)

    v = sub.add_parser("view", help="open the desktop viewer")
    v.add_argument("scene", help="scene .toml, .glb/.gltf, or @demo")
    v.add_argument("--bundle", help="light fields to view (default: the per-scene cache, baked when missing)")
    v.add_argument("--size", type=_size, default=(1280, 720), help="window size WxH (default 1280x720)")
    v.add_argument("--play", action="store_true", help="start with the animation playing")
    # Scripting and timing, for the tests and the benchmark (docs/VIEWER.md, Scripting):
    # hidden from --help.
    v.add_argument("--script", help=argparse.SUPPRESS)  # JSON list of scripted actions
    v.add_argument("--exit-after", type=_positive, help=argparse.SUPPRESS)  # close after N frames
    v.add_argument("--fixed-dt", type=_seconds, help=argparse.SUPPRESS)  # animation seconds per frame
    v.add_argument("--stats-out", help=argparse.SUPPRESS)  # per-frame timings (JSON) on exit
    v.add_argument("--view", type=_json_object, help=argparse.SUPPRESS)  # ViewSettings
    v.add_argument("--recent", help=argparse.SUPPRESS)  # recent-files list (default: the user's)
    v.set_defaults(func=cmd_view)

    d = sub.add_parser("demo", help="bake the shipped demo scene (cached) and open it")
    d.add_argument(
        "--headless",
        metavar="OUT.png",
        help="write a 1280x720 render instead of opening a window (the default without a display: demo.png)",
    )
    d.set_defaults(func=cmd_demo)

    be = sub.add_parser("bench", help="speed against error: run the benchmark matrix")
    be.add_argument(
        "--quick",
        action="store_true",
        help="small matrix, few frames: checks the harness (CI), not the figures",
    )
    be.add_argument(
        "--out",
        default=None,
        help="report folder (default: bench/results for a full run, a new temporary folder for --quick)",
    )
    be.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse exits 2 on bad usage, 0 on --help
        return int(e.code or 0)
    try:
        return int(args.func(args) or 0)
    except LightslabError as e:
        print(f"lightslab: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lightslab: interrupted", file=sys.stderr)
        return 130
    except Exception:
        print("lightslab: internal error (please report):", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
