"""Resolution where the detail is: ``--budget`` against a uniform bake of the same GPU memory.

The close-up scene (``bench/closeup_scenes.py``: a chair on wire legs, a fence of 3 mm wires,
a gear, a bracket, a floor) is baked eight ways: every object at st 64 (the default) and at
st 45, and with ``bake --budget`` set to each one's GPU memory (its packed atlas), one st per
object and one per slab axis (``--per-slab``); and at a small budget (``VQ_BUDGET_MIB``)
uncompressed and vector-quantised (``--budget 24 --vq 16384``: the budget holds the compressed
fields, so it buys a finer focal plane). Each bake is rendered from
its fields alone (no meshes for close objects, so the figures are the fields'), against the
exact renderer: the overview and the three close-ups, the thin pixels of the chair and the
fence shown in the overview, and the silhouettes at 4x magnification (``image/detail.py``).
The defaults' overview (meshes for close objects) is given beside them.

    python -m lightslab.bench.budget [--out bench/results]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lightslab.bake import budget as B
from lightslab.bake.baker import bake_scene
from lightslab.bake.vq import compress_fields
from lightslab.bake.vq_train import VQSettings
from lightslab.bench import closeup as CB
from lightslab.bench import closeup_scenes as C
from lightslab.core.scene import SLAB_NAMES
from lightslab.gl.context import gl_description, headless_context
from lightslab.image import detail
from lightslab.image.metrics import flip, psnr
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer

FIELDS_ALONE = LightFieldOptions(mesh_closeups=False)
VQ_BUDGET_MIB = 24
"""The budget of the uncompressed and VQ bakes (small enough that the VQ bake's st fit
this machine's minutes)."""


def _uniform(scene, st: int):
    return dataclasses.replace(
        scene,
        objects=[dataclasses.replace(o, bake=dataclasses.replace(o.bake, st=st)) for o in scene.objects],
    )


class _Exact:
    """The exact renderer's images, each rendered once."""

    def __init__(self) -> None:
        self.truth = TruthRenderer()
        self.done: dict[str, np.ndarray] = {}

    def image(self, key: str, scene, size) -> np.ndarray:
        if key not in self.done:
            self.done[key] = self.truth.render(scene, *size)
        return self.done[key]

    def mask(self, scene, size, name: str) -> np.ndarray:
        index = [o.name for o in scene.objects].index(name)
        return self.truth.render_buffers(scene, *size, outputs=("object",))["object"] == index


def _resolution(f) -> str:
    """An object's st, with the slabs that have their own: ``128 (+y -y 96)``."""
    own: dict[int, list[str]] = {}
    for k, st in f.slab_st.items():
        own.setdefault(st, []).append(SLAB_NAMES[k])
    return " ".join([str(f.st)] + [f"({' '.join(names)} {st})" for st, names in own.items()])


def measure_bake(ctx, scene, exact: _Exact, log=print, vq: VQSettings | None = None) -> dict:
    """Bake ``scene`` (its own settings), compressed with ``vq`` if given, and measure it (the
    module doc)."""
    t0 = time.perf_counter()
    fields = bake_scene(scene, ctx=ctx, progress=False)
    res: dict = {"bake_s": time.perf_counter() - t0, "st": {n: _resolution(f) for n, f in fields.items()}}
    if vq is not None:
        t0 = time.perf_counter()
        fields = compress_fields(fields, settings=vq)
        res["train_s"] = time.perf_counter() - t0
    r = LightFieldRenderer(ctx, fields)
    res["gpu_mib"] = r.atlas.gpu_bytes / 2**20
    r.options = FIELDS_ALONE
    for name in C.VIEWS:
        size = C.OVERVIEW if name == "overview" else C.CLOSEUP
        s = C.view(scene, name)
        ref, img = exact.image(name, s, size), r.render(s, *size)
        res[name] = {"psnr": psnr(ref, img), "flip": flip(ref, img)}
    s = C.view(scene, "overview")
    for obj in ("chair", "fence"):
        gone = CB.without(s, obj)
        e = detail.contrast(
            exact.image("overview", s, C.OVERVIEW), exact.image(f"no_{obj}", gone, C.OVERVIEW)
        )
        t = detail.contrast(r.render(s, *C.OVERVIEW), r.render(gone, *C.OVERVIEW))
        res[f"thin_{obj}"] = detail.thin_shown(t, e, detail.thin_mask(exact.mask(s, C.OVERVIEW, obj)))[0]
    for obj in ("gear", "chair", "bracket"):
        s = CB.alone(CB.magnified(scene, obj), obj)
        bg = np.broadcast_to(np.float32(s.background), (C.OVERVIEW[1], C.OVERVIEW[0], 3))
        e = detail.contrast(exact.image(f"magnified_{obj}", s, C.OVERVIEW), bg)
        t = detail.contrast(r.render(s, *C.OVERVIEW), bg)
        res[f"silhouette_{obj}"] = detail.silhouette_within(exact.mask(s, C.OVERVIEW, obj), t, e)[0]
    r.options = LightFieldOptions()
    s = C.view(scene, "overview")
    res["default_overview"] = psnr(exact.image("overview", s, C.OVERVIEW), r.render(s, *C.OVERVIEW))
    r.release()
    log(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))
    return res


ROWS = [
    ("GPU MiB (packed atlas)", "gpu_mib", "{:.1f}"),
    ("overview 640×480, dB / FLIP", "overview", None),
    ("gear close-up 1280×720, dB / FLIP", "closeup_gear", None),
    ("chair close-up, dB / FLIP", "closeup_chair", None),
    ("fence close-up, dB / FLIP", "closeup_fence", None),
    ("chair's thin pixels shown (overview)", "thin_chair", "{:.3f}"),
    ("fence's thin pixels shown (overview)", "thin_fence", "{:.3f}"),
    ("gear's silhouette within 1 px at 4×", "silhouette_gear", "{:.3f}"),
    ("chair's silhouette within 1 px at 4×", "silhouette_chair", "{:.3f}"),
    ("bracket's silhouette within 1 px at 4×", "silhouette_bracket", "{:.3f}"),
    ("overview with the defaults (meshes for close objects), dB", "default_overview", "{:.2f}"),
    ("bake s (this machine)", "bake_s", "{:.1f}"),
    ("VQ training s", "train_s", "{:.1f}"),
]


def markdown(res: dict) -> str:
    cols = list(res["variants"])
    lines = [
        "# Resolution under a budget",
        "",
        f"`python -m lightslab.bench.budget`; {res['gl'].get('GL_RENDERER')} ({res['gl'].get('GL_VERSION')}). "
        "The close-up scene at uv 16, rendered from its fields alone unless said. Focal-plane "
        "resolution (st) per object:",
        "",
    ]
    for c in cols:
        st = ", ".join(f"{k} {v}" for k, v in res["variants"][c]["st"].items())
        lines.append(f"- {c}: {st}")
    lines += ["", "| figure | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for label, key, fmt in ROWS:
        cells = []
        for c in cols:
            v = res["variants"][c].get(key)
            if v is None:
                cells.append("—")
            else:
                cells.append(f"{v['psnr']:.2f} / {v['flip']:.4f}" if fmt is None else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lightslab.bench.budget", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    ctx = headless_context()
    exact = _Exact()
    res: dict = {"gl": gl_description(ctx), "variants": {}}
    with tempfile.TemporaryDirectory() as tmp:
        scene = C.closeup_scene(Path(tmp) / "meshes")
        for st in (64, 45):
            uniform = res["variants"][f"uniform st {st}"] = measure_bake(ctx, _uniform(scene, st), exact)
            mib = uniform["gpu_mib"]  # the budget: the uniform bake's atlas on the GPU
            for per_slab in (False, True):
                fitted, _ = B.fit_budget(scene, mib, per_slab=per_slab)
                label = f"--budget {mib:.0f}" + (" --per-slab" if per_slab else "")
                res["variants"][label] = measure_bake(ctx, fitted, exact)
        for vq in (None, VQSettings()):
            fitted, _ = B.fit_budget(scene, VQ_BUDGET_MIB, vq=vq)
            label = f"--budget {VQ_BUDGET_MIB}" + ("" if vq is None else f" --vq {vq.codewords}")
            res["variants"][label] = measure_bake(ctx, fitted, exact, vq=vq)
    (a.out / "budget.json").write_text(json.dumps(res, indent=1))
    (a.out / "budget.md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
