"""Bake throughput: rays per second of ``lightslab bake`` in one process and on Ray workers.

``python -m lightslab.bench.bake_throughput`` bakes one scene (default: the shipped asset
scene, seven real meshes, each object's own settings) several times with each of

- ``one process``: ``lightslab bake SCENE -o OUT --force``
- ``--workers 1`` and ``--workers 2``: the same on a local Ray cluster the command starts and
  stops itself

each a fresh ``lightslab`` process timed from start to exit (Python start, imports, Ray start
and stop, baking, writing and committing the bundle included), the variants interleaved round
by round so that a load change on the machine hits them alike. It records the median wall
time, the baked rays per second (rays / wall time) and the ratio to the one-process median in
``bench/results/bake_throughput.json`` and ``.md``, with GL_RENDERER, the core count and the
load average before and after. Per run it also records (Linux) the CPU seconds of the bake's
own processes (its session: the driver, Ray's processes and workers, sampled every 0.2 s) and
those of everything else on the machine meanwhile: other work slows every variant, and a run
with much other CPU is not a fair one.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lightslab.bake.bundle_format import MANIFEST
from lightslab.gl.context import gl_description, headless_context

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_SCENE = str(Path(__file__).resolve().parents[1] / "core" / "data" / "assets.toml")
VARIANTS = {"one process": [], "--workers 1": ["--workers", "1"], "--workers 2": ["--workers", "2"]}


def _renderer() -> dict:
    return gl_description(headless_context())


def _busy_cpu() -> float | None:
    """CPU seconds the whole machine has been busy (Linux ``/proc/stat``), None elsewhere."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")  # less idle, iowait


def _sample_session(sid: int, seen: dict) -> None:
    """utime + stime of every live process of session ``sid`` into ``seen`` (by pid, start)."""
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[3]) == sid:
                seen[(d, fields[19])] = int(fields[11]) + int(fields[12])


def _bake(scene: str, out: Path, flags: list[str], extra: list[str], env: dict):
    """Wall seconds, manifest, own CPU seconds and other CPU seconds (None: not measurable)."""
    cmd = [sys.executable, "-m", "lightslab.cli", "bake", scene, "-o", str(out), "--force", *extra, *flags]
    seen: dict = {}
    busy = _busy_cpu()
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=err, text=True, env=env, start_new_session=True
        )
        while proc.poll() is None:
            if busy is not None:
                _sample_session(proc.pid, seen)
            time.sleep(0.2)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err.read()[-3000:]}")
    own = other = None
    if busy is not None:
        own = sum(seen.values()) / os.sysconf("SC_CLK_TCK")
        other = max(0.0, _busy_cpu() - busy - own)
    return wall, json.loads((out / MANIFEST).read_text()), own, other


def _sums(manifest: dict) -> list:
    return [(e["name"], [c["sha256"] for c in e["components"]]) for e in manifest["objects"]]


def run(scene: str, repeats: int, extra: list[str], variants: list[str]) -> dict:
    env = dict(os.environ)
    load_before = os.getloadavg()
    walls: dict[str, list[float]] = {v: [] for v in variants}
    cpus: dict[str, list] = {v: [] for v in variants}
    others: dict[str, list] = {v: [] for v in variants}
    rays = None
    sums = None
    with tempfile.TemporaryDirectory(prefix="lightslab-bake-bench-") as tmp:
        for r in range(repeats):
            for v in variants:
                out = Path(tmp) / f"{r}-{v.replace(' ', '_')}.lsb"
                wall, manifest, own, other = _bake(scene, out, VARIANTS[v], extra, env)
                walls[v].append(wall)
                own, other = (None if x is None else round(x, 1) for x in (own, other))
                cpus[v].append(own)
                others[v].append(other)
                baked = {}
                for e in manifest["objects"]:  # a shared bake (same arrays) counts once
                    baked.setdefault(e["file"].split(".")[1], e["rays"])
                rays = sum(baked.values())
                got = _sums(manifest)
                if sums is None:
                    sums = got
                elif got != sums:
                    raise RuntimeError(f"{v}: component checksums differ from the first bake")
                shutil.rmtree(out)
                print(
                    f"bake_throughput: round {r + 1}/{repeats} {v}: {wall:.1f} s, own CPU {own} s, other CPU {other} s",
                    file=sys.stderr,
                )
    base = statistics.median(walls[variants[0]])
    rows = {}
    for v in variants:
        med = statistics.median(walls[v])
        rows[v] = {
            "wall_s": [round(w, 2) for w in walls[v]],
            "cpu_s": cpus[v],
            "other_cpu_s": others[v],
            "median_wall_s": round(med, 2),
            "rays_per_s": round(rays / med),
            "ratio_to_one_process": round(med / base, 3),
        }
    return {
        "scene": scene,
        "extra_flags": extra,
        "repeats": repeats,
        "rays": rays,
        "variants": rows,
        "identical_checksums": True,
        "cores": os.cpu_count(),
        "gl": _renderer(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }


def _list(values: list) -> str:
    return ", ".join("-" if x is None else f"{x:.1f}" for x in values)


def markdown(res: dict) -> str:
    lines = [
        "# Bake throughput",
        "",
        f"Scene `{Path(res['scene']).name}` {' '.join(res['extra_flags'])}, {res['rays']:,} rays baked, "
        f"median of {res['repeats']} runs, whole `lightslab bake` process (Ray start and stop included). "
        f"{res['cores']} cores, {res['gl'].get('GL_RENDERER')}, load average before "
        f"{res['load_average_before'][0]}, after {res['load_average_after'][0]}.",
        "",
        "| variant | median wall s | rays/s | x one process | runs (s) | own CPU s | other CPU s |",
        "|---|---:|---:|---:|---|---|---|",
    ]
    for v, r in res["variants"].items():
        lines.append(
            f"| {v} | {r['median_wall_s']:.1f} | {r['rays_per_s']:,} | {r['ratio_to_one_process']:.2f} | "
            f"{', '.join(f'{w:.1f}' for w in r['wall_s'])} | {_list(r['cpu_s'])} | {_list(r['other_cpu_s'])} |"
        )
    lines += [
        "",
        "Every bake gave the same component checksums. Own CPU: the bake's processes (Ray's "
        "included); other CPU: everything else on the machine during the run.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m lightslab.bench.bake_throughput", description=__doc__.splitlines()[0]
    )
    p.add_argument("--scene", default=DEFAULT_SCENE, help="scene to bake (default: core/data/assets.toml)")
    p.add_argument("--repeats", type=int, default=3, help="runs of each variant (default 3)")
    p.add_argument(
        "--variants", default=",".join(VARIANTS), help="comma-separated, from: " + ", ".join(VARIANTS)
    )
    p.add_argument("--out", default=str(RESULTS), help="folder for bake_throughput.json and .md")
    p.add_argument("extra", nargs=argparse.REMAINDER, help="more bake flags after --, e.g. -- --uv 8 --st 32")
    args = p.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        p.error(f"--variants: unknown {unknown}; known: {list(VARIANTS)}")
    extra = [x for x in args.extra if x != "--"]
    res = run(args.scene, args.repeats, extra, variants)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bake_throughput.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / "bake_throughput.md").write_text(markdown(res))
    sys.stdout.write(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
