"""The checks and figures of a real GPU, in one prepared run (docs/PERFORMANCE.md, "On a real GPU").

From the root of a checkout with the package installed (``pip install -e '.[test]'``):

    python -m lightslab.bench.gpu_check --out gpu_results --require-renderer NVIDIA

Every step runs in a subprocess on a headless EGL context (``LIGHTSLAB_GL_CONTEXT=egl``: the
GPU vendor's EGL through libglvnd; ``--egl-vendor-file`` picks a vendor where several are
installed), and a step that fails does not stop the later ones:

1. ``device``: GL_RENDERER, GL_VERSION, GL_VENDOR and the device limits (``gl_limits``);
   with ``--require-renderer TEXT`` the run stops here unless GL_RENDERER contains TEXT, so
   a run meant for the GPU never reports llvmpipe's figures by mistake;
2. ``tests``: the GL tests, ``pytest tests/gl tests/render`` (pass / fail / skip counts);
3. ``bench``: ``lightslab bench --quick --out OUT/bench_quick`` (its report.md names the GPU);
4. ``demo``: the demo scene baked (``lightslab bake @demo``, wall seconds) and rendered with
   ``lightslab render --repeat FRAMES`` at ``--size`` by the light field and by raster
   (median and fastest GPU-synchronous frame, ms).

``OUT/gpu_check.json`` holds everything; ``OUT/gpu_check.md`` is the summary, with a table
row ready for the README's results beside the CPU figures. ``--smoke`` runs the same steps
small (a few GL tests, the bench's default configuration only, 160x120, 3 frames), to check
the script end to end on any GL, llvmpipe included. The exit status is 0 only when every
step finished.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from lightslab.image.imageio import atomic_write

__all__ = ["main", "run_check"]

ROOT = Path(__file__).resolve().parents[1]
"""The checkout this module belongs to (the tests and the CLI run from there)."""

STEPS = ("device", "tests", "bench", "demo")

SMOKE_TESTS = ["tests/gl/test_gl.py", "tests/gl/test_stencil.py", "tests/gl/test_loader.py"]
FULL_TESTS = ["tests/gl", "tests/render"]

_DEVICE_CODE = """
import dataclasses, json
from lightslab.gl.context import gl_description, gl_limits, headless_context
ctx = headless_context()
print(json.dumps({**gl_description(ctx), "version_code": ctx.version_code,
                  "limits": dataclasses.asdict(gl_limits(ctx))}))
"""

_FRAME_MS = re.compile(r"frame ms: median ([\d.]+), min ([\d.]+), over (\d+) frames")
_PYTEST_COUNTS = re.compile(r"(\d+) (passed|failed|skipped|errors?|deselected|xfailed|xpassed)")


def _run(cmd: list[str], env: dict[str, str], log: Path, timeout: float) -> dict[str, Any]:
    """Run ``cmd`` in the checkout; its output goes to ``log``; exit status, seconds, output."""
    start = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
        status, out = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as e:
        status = 124
        out = f"{e.stdout or ''}{e.stderr or ''}\ntimed out after {timeout:.0f} s"
        out = out if isinstance(out, str) else out.decode(errors="replace")
    seconds = time.perf_counter() - start
    log.write_text(f"$ {' '.join(cmd)}\n{out}", encoding="utf-8")
    return {
        "command": cmd,
        "exit_status": status,
        "seconds": round(seconds, 2),
        "log": str(log),
        "output": out,
    }


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "lightslab.cli", *args]


def _device(env: dict[str, str], out: Path, require: str | None) -> dict[str, Any]:
    r = _run([sys.executable, "-c", _DEVICE_CODE], env, out / "device.log", 120)
    found: dict[str, Any] = {"exit_status": r["exit_status"], "seconds": r["seconds"]}
    if r["exit_status"] == 0:
        found["gl"] = json.loads(r["output"].strip().splitlines()[-1])
        renderer = found["gl"]["GL_RENDERER"]
        if require and require.lower() not in renderer.lower():
            found["exit_status"] = 2
            found["error"] = f"GL_RENDERER {renderer!r} does not contain {require!r} (--require-renderer)"
    else:
        found["error"] = r["output"].strip().splitlines()[-1] if r["output"].strip() else "no output"
    return found


def _tests(env: dict[str, str], out: Path, smoke: bool) -> dict[str, Any]:
    paths = SMOKE_TESTS if smoke else FULL_TESTS
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfEs", *paths]
    r = _run(cmd, env, out / "tests.log", 3600)
    lines = [line for line in r["output"].splitlines() if line.strip()]
    summary = next((line for line in reversed(lines) if _PYTEST_COUNTS.search(line)), "")
    counts = {
        kind.rstrip("s") if kind.startswith("error") else kind: int(n)
        for n, kind in _PYTEST_COUNTS.findall(summary)
    }
    failed = [line for line in lines if line.startswith(("FAILED ", "ERROR "))]
    skipped = [line for line in lines if line.startswith("SKIPPED ")]
    return {
        "exit_status": r["exit_status"],
        "seconds": r["seconds"],
        "paths": paths,
        "summary": summary.strip("= "),
        "counts": counts,
        "failed": failed,
        "skipped": skipped,
    }


def _bench(env: dict[str, str], out: Path, smoke: bool) -> dict[str, Any]:
    folder = out / "bench_quick"
    bench_env = {**env, "LIGHTSLAB_BENCH_ONLY": "default"} if smoke else env
    r = _run(_cli("bench", "--quick", "--out", str(folder)), bench_env, out / "bench.log", 7200)
    found: dict[str, Any] = {"exit_status": r["exit_status"], "seconds": r["seconds"], "out": str(folder)}
    results = folder / "results.json"
    if r["exit_status"] == 0 and results.is_file():
        data = json.loads(results.read_text())
        found["GL_RENDERER"] = data.get("environment", {}).get("GL_RENDERER")
        found["fetch_counts_unavailable"] = data.get("fetch_counts_unavailable")
        rows = []
        for label in ("demo", "assets"):
            for c in data.get(label, {}).get("configs", []):
                poses = c.get("poses") or []
                times = [p["time"]["median_ms"] for p in poses if "time" in p]
                rows.append(
                    {
                        "scene": label,
                        "config": c.get("config"),
                        "renderer": c.get("renderer"),
                        "median_ms": sorted(times)[len(times) // 2] if times else None,
                        "error": c.get("error") or c.get("unavailable"),
                    }
                )
        found["configs"] = rows
        found["errors"] = [r for r in rows if r["error"]]
        if found["errors"]:
            found["exit_status"] = 1
    elif r["exit_status"] == 0:
        found["exit_status"] = 1
        found["error"] = f"no {results}"
    return found


def _demo(env: dict[str, str], out: Path, size: str, frames: int, smoke: bool) -> dict[str, Any]:
    start = time.perf_counter()
    bundle = out / "demo.lsb"
    small = ["--uv", "4", "--st", "16"] if smoke else []  # (smoke: not the demo's own resolutions)
    bake = _run(_cli("bake", "@demo", "-o", str(bundle), "--force", *small), env, out / "demo_bake.log", 3600)
    found: dict[str, Any] = {
        "size": size,
        "frames": frames,
        "bake_seconds": bake["seconds"],
        "bake_resolution": "4x16 (smoke)" if smoke else "the demo's own",
        "exit_status": bake["exit_status"],
    }
    if bake["exit_status"] != 0:
        found["error"] = "lightslab bake @demo failed (demo_bake.log)"
        found["seconds"] = round(time.perf_counter() - start, 2)
        return found
    for renderer in ("lightfield", "raster"):
        args = ["render", "@demo", "-o", str(out / f"demo_{renderer}.png"), "--size", size]
        args += ["--renderer", renderer, "--repeat", str(frames)]
        if renderer == "lightfield":
            args += ["--bundle", str(bundle)]
        r = _run(_cli(*args), env, out / f"demo_{renderer}.log", 1800)
        m = _FRAME_MS.search(r["output"])
        if r["exit_status"] != 0 or m is None:
            found["exit_status"] = r["exit_status"] or 1
            found[renderer] = {
                "error": f"lightslab render --renderer {renderer} failed (demo_{renderer}.log)"
            }
            continue
        found[renderer] = {
            "median_ms": float(m.group(1)),
            "min_ms": float(m.group(2)),
            "frames": int(m.group(3)),
        }
    found["seconds"] = round(time.perf_counter() - start, 2)
    return found


def _fmt(value: Any, spec: str = ".1f") -> str:
    return "—" if value is None else format(value, spec)


def markdown(result: dict[str, Any]) -> str:
    """The summary: the device, each step's outcome, the demo's figures as a README row."""
    gl = result.get("device", {}).get("gl", {})
    lines = [
        "# GPU check",
        "",
        f"GL_RENDERER `{gl.get('GL_RENDERER')}`, GL_VERSION `{gl.get('GL_VERSION')}`, "
        f"GL_VENDOR `{gl.get('GL_VENDOR')}`, context {gl.get('GL_CONTEXT')}; "
        f"{result['date']}{', smoke run (small sizes: not figures to report)' if result['smoke'] else ''}.",
        "",
        "| step | exit status | seconds | outcome |",
        "|---|---|---|---|",
    ]
    for step in result["steps"]:
        s = result.get(step, {})
        if not s:
            lines.append(f"| {step} | — | — | not run: the device step failed |")
            continue
        if step == "tests":
            outcome = s.get("summary", "")
        elif step == "bench":
            outcome = f"configurations: {len(s.get('configs', []))}, with errors: {len(s.get('errors', []))}"
            if s.get("fetch_counts_unavailable"):
                outcome += f"; {s['fetch_counts_unavailable']}"
        elif step == "demo":
            lf, ra = s.get("lightfield", {}), s.get("raster", {})
            outcome = (
                f"light field {_fmt(lf.get('median_ms'), '.2f')} ms, raster {_fmt(ra.get('median_ms'), '.2f')} ms "
                f"(median of {s.get('frames')} at {s.get('size')}); bake {_fmt(s.get('bake_seconds'))} s"
            )
        else:
            outcome = s.get("error") or gl.get("GL_VERSION", "")
        lines.append(f"| {step} | {s.get('exit_status')} | {_fmt(s.get('seconds'))} | {outcome} |")
    demo = result.get("demo")
    if demo and "lightfield" in demo:
        lf, ra = demo.get("lightfield", {}), demo.get("raster", {})
        lines += [
            "",
            "README row (demo scene, GPU-synchronous median frame time):",
            "",
            "| device | light field | raster, 1024² shadow maps | demo bake |",
            "|---|---|---|---|",
            f"| {gl.get('GL_RENDERER')} ({demo['size']}) | {_fmt(lf.get('median_ms'), '.2f')} ms | "
            f"{_fmt(ra.get('median_ms'), '.2f')} ms | {_fmt(demo.get('bake_seconds'))} s |",
        ]
    failed = result.get("tests", {}).get("failed") or []
    if failed:
        lines += ["", "Failed tests:", "", *(f"- `{line}`" for line in failed)]
    return "\n".join(lines) + "\n"


def run_check(
    out: Path,
    *,
    steps: tuple[str, ...] = STEPS,
    smoke: bool = False,
    size: str | None = None,
    frames: int | None = None,
    require_renderer: str | None = None,
    egl_vendor_file: str | None = None,
) -> dict[str, Any]:
    """Run ``steps`` into ``out`` (created); returns what ``gpu_check.json`` holds."""
    if not (ROOT / "tests" / "conftest.py").is_file():
        raise SystemExit(f"gpu_check runs from a checkout: {ROOT / 'tests'} is missing")
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "LIGHTSLAB_GL_CONTEXT": "egl"}
    for name in ("MESA_GL_VERSION_OVERRIDE", "MESA_GLSL_VERSION_OVERRIDE", "CI"):
        env.pop(name, None)
    if egl_vendor_file:
        if not Path(egl_vendor_file).is_file():
            raise SystemExit(f"--egl-vendor-file {egl_vendor_file}: no such file")
        env["__EGL_VENDOR_LIBRARY_FILENAMES"] = egl_vendor_file
    size = size or ("160x120" if smoke else "640x480")
    frames = frames or (3 if smoke else 30)
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "smoke": smoke,
        "steps": [s for s in STEPS if s in steps or s == "device"],
    }
    result["device"] = _device(env, out, require_renderer)
    print(f"device: {result['device'].get('gl', {}).get('GL_RENDERER')} {result['device'].get('error', '')}")
    if result["device"]["exit_status"] == 0:
        for step in result["steps"][1:]:
            if step == "tests":
                result[step] = _tests(env, out, smoke)
            elif step == "bench":
                result[step] = _bench(env, out, smoke)
            else:
                result[step] = _demo(env, out, size, frames, smoke)
            print(f"{step}: exit status {result[step]['exit_status']}")
    result["ok"] = all(result.get(s, {}).get("exit_status") == 0 for s in result["steps"])
    atomic_write(out / "gpu_check.json", json.dumps(result, indent=1).encode())
    atomic_write(out / "gpu_check.md", markdown(result).encode())
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m lightslab.bench.gpu_check", description=__doc__.split("\n")[0]
    )
    p.add_argument("--out", required=True, help="folder for gpu_check.json, gpu_check.md and the logs")
    p.add_argument(
        "--steps",
        default=",".join(STEPS),
        help=f"comma-separated, of {', '.join(STEPS)} (device always runs)",
    )
    p.add_argument(
        "--smoke", action="store_true", help="the same steps small: checks the script, not the GPU"
    )
    p.add_argument("--size", help="demo frame size WxH (default 640x480; 160x120 with --smoke)")
    p.add_argument("--frames", type=int, help="demo frames timed (default 30; 3 with --smoke)")
    p.add_argument("--require-renderer", help="stop unless GL_RENDERER contains this text (e.g. NVIDIA)")
    p.add_argument("--egl-vendor-file", help="glvnd EGL vendor JSON to use (__EGL_VENDOR_LIBRARY_FILENAMES)")
    args = p.parse_args(argv)
    steps = tuple(s.strip() for s in args.steps.split(",") if s.strip())
    unknown = sorted(set(steps) - set(STEPS))
    if unknown:
        p.error(f"--steps: unknown {', '.join(unknown)} (known: {', '.join(STEPS)})")
    result = run_check(
        Path(args.out),
        steps=steps,
        smoke=args.smoke,
        size=args.size,
        frames=args.frames,
        require_renderer=args.require_renderer,
        egl_vendor_file=args.egl_vendor_file,
    )
    print(f"wrote {Path(args.out) / 'gpu_check.md'}")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
