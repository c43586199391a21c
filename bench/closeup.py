"""Close-ups, silhouettes and thin parts (``python -m lightslab.bench.closeup``).

Bakes the scene of ``closeup_scenes`` at its default settings (or reads ``--bundle``), then
compares the light field and the raster baseline with the exact renderer:

- PSNR and mean FLIP of the overview (640x480) and of each close-up (1280x720);
- thin parts shown: of the exact image's thin pixels of the chair and the fence (those an
  opening with a 5x5 square removes from the object's silhouette), the fraction where the
  object makes up at least a quarter of the colour, there or in an adjacent pixel
  (``image.detail``), in the overview and the chair's close-up;
- silhouettes at 4x magnification: the overview's camera with a quarter of its field of view,
  aimed at the gear, the chair and the bracket, each alone against the background; the
  fraction of the exact silhouette within 1 pixel of the test's;
- flicker on a slow fly-by (``closeup_scenes.flyby``) against the exact renderer's;
- a far crowd of the same objects (``measure_far``): PSNR, FLIP, the chairs' and fences' thin
  pixels shown and the fly-by's flicker;
- real meshes made by others up close (``measure_real``): each object of the assets scene
  (``core/data/assets.toml``, default bakes) from two views at 1280x720
  (``closeup_scenes.object_closeup``), PSNR and FLIP.

Each figure is given for the light field (its defaults: close objects drawn as meshes, their
shadows from shadow maps of the meshes), the same with those shadows from the fields
(``--no-mesh-shadows``), the same fields with no mesh (``--no-mesh-closeups``) and raster. Writes ``closeup.json`` and
``closeup.md`` into ``--out`` (default ``bench/results``), and with ``--images`` PNGs of every
view (exact, light field, fields alone, raster, difference).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lightslab.bake.baker import bake_scene
from lightslab.bake.bundle import write_bundle
from lightslab.bake.bundle_read import read_bundle
from lightslab.bench import closeup_scenes as C
from lightslab.core.demo import load_assets_scene
from lightslab.core.scene import Camera, Scene
from lightslab.gl.context import gl_description, headless_context
from lightslab.image import detail
from lightslab.image.imageio import write_image
from lightslab.image.metrics import difference_heatmap, flip, psnr
from lightslab.render.lightfield import LightFieldOptions, LightFieldRenderer
from lightslab.render.raster import RasterRenderer
from lightslab.render.truth import TruthRenderer

THIN_OBJECTS = ("chair", "fence")
TESTED = ("lightfield", "field_shadows", "field", "raster")
"""The renderers compared with the exact one: the light field with its defaults, the same
with the shadows of the objects drawn as meshes from their fields, the fields with no object
drawn as its mesh, raster."""
FIELD_ONLY = LightFieldOptions(mesh_closeups=False)
FIELD_SHADOWS = LightFieldOptions(mesh_shadows=False)


def magnified(scene: Scene, target: str, factor: float = 4.0) -> Scene:
    """The overview's camera aimed at ``target`` with 1/factor of its field of view."""
    cam = C.VIEWS["overview"]
    obj = next(o for o in scene.objects if o.name == target)
    centre = tuple(float(x) for x in np.asarray(obj.translation))
    fov = float(np.degrees(2 * np.arctan(np.tan(np.radians(cam.fov_y_deg) / 2) / factor)))
    return dataclasses.replace(scene, camera=Camera(position=cam.position, target=centre, fov_y_deg=fov))


def alone(scene: Scene, name: str) -> Scene:
    """Only the object ``name``: its silhouette against the background, with no shadow it casts
    on others to blur where it ends."""
    return dataclasses.replace(scene, objects=[o for o in scene.objects if o.name == name])


def without(scene: Scene, name: str) -> Scene:
    return dataclasses.replace(scene, objects=[o for o in scene.objects if o.name != name])


class Renders:
    def __init__(self, ctx, fields) -> None:
        self.truth = TruthRenderer()
        self.lf = LightFieldRenderer(ctx, fields)
        self.raster = RasterRenderer(ctx)
        self.options = LightFieldOptions()

    def all(self, scene: Scene, size: tuple[int, int]) -> dict[str, np.ndarray]:
        """Exact, light field (defaults: close objects as meshes, casting from their meshes),
        the same casting from their fields, the fields alone, raster."""
        w, h = size
        out = {"exact": self.truth.render(scene, w, h)}
        for name, options in (
            ("lightfield", self.options),
            ("field_shadows", FIELD_SHADOWS),
            ("field", FIELD_ONLY),
        ):
            self.lf.options = options
            out[name] = self.lf.render(scene, w, h)
        out["raster"] = self.raster.render(scene, w, h)
        return out

    def object_mask(self, scene: Scene, size: tuple[int, int], name: str) -> np.ndarray:
        idx = [o.name for o in scene.objects].index(name)
        return self.truth.render_buffers(scene, *size, outputs=("object",))["object"] == idx


def _images(out: Path | None, label: str, imgs: dict[str, np.ndarray]) -> None:
    if out is None:
        return
    for k, v in imgs.items():
        write_image(out / f"closeup_{label}_{k}.png", v)
    write_image(
        out / f"closeup_{label}_diff_lightfield.png", difference_heatmap(imgs["exact"], imgs["lightfield"])
    )


def measure(fields, scene: Scene, images: Path | None = None, log=print,
            options: LightFieldOptions | None = None) -> dict:  # fmt: skip
    """Every figure of the module docstring; PNGs of each view into ``images`` when given."""
    ctx = headless_context()
    r = Renders(ctx, fields)
    r.options = options or LightFieldOptions()
    res: dict = {"gl": gl_description(ctx), "views": {}, "thin": {}, "silhouette": {}, "flicker": {}}
    for name in C.VIEWS:
        size = C.OVERVIEW if name == "overview" else C.CLOSEUP
        s = C.view(scene, name)
        imgs = r.all(s, size)
        _images(images, name, imgs)
        res["views"][name] = {
            k: {"psnr": psnr(imgs["exact"], imgs[k]), "flip": flip(imgs["exact"], imgs[k])} for k in TESTED
        }
        log(
            f"{name:14s} "
            + "  ".join(f"{k} {v['psnr']:.2f} dB FLIP {v['flip']:.4f}" for k, v in res["views"][name].items())
        )
        if name in ("overview", "closeup_chair", "closeup_fence"):
            for obj in THIN_OBJECTS:
                mask = r.object_mask(s, size, obj)
                thin = detail.thin_mask(mask)
                if not thin.any():
                    continue
                gone = r.all(without(s, obj), size)
                entry = {}
                exact = detail.contrast(imgs["exact"], gone["exact"])
                for k in TESTED:
                    frac, n = detail.thin_shown(detail.contrast(imgs[k], gone[k]), exact, thin)
                    entry[k] = {"shown": frac, "pixels": n}
                res["thin"][f"{name}/{obj}"] = entry
                log(
                    f"  thin {obj:6s} "
                    + "  ".join(f"{k} {entry[k]['shown']:.3f}" for k in TESTED)
                    + f" of {n} px"
                )
    for obj in ("gear", "chair", "bracket"):
        s = alone(magnified(scene, obj), obj)
        imgs = r.all(s, C.OVERVIEW)
        _images(images, f"magnified_{obj}", imgs)
        bg = np.broadcast_to(np.float32(s.background), imgs["exact"].shape)
        gone = {k: bg for k in imgs}  # nothing else in the scene: the background
        mask = r.object_mask(s, C.OVERVIEW, obj)
        exact = detail.contrast(imgs["exact"], gone["exact"])
        entry = {}
        for k in TESTED:
            frac, n = detail.silhouette_within(mask, detail.contrast(imgs[k], gone[k]), exact)
            entry[k] = {"within_1px": frac, "pixels": n}
        res["silhouette"][obj] = entry
        log(
            f"silhouette 4x {obj:8s} "
            + "  ".join(f"{k} {entry[k]['within_1px']:.3f}" for k in TESTED)
            + f" of {n} px"
        )
    frames: dict[str, list] = {"exact": [], **{k: [] for k in TESTED}}
    for sc in C.flyby(scene):
        for k, v in r.all(sc, (320, 240)).items():
            frames[k].append(v)
    base = detail.flicker(frames["exact"])
    for k in TESTED:
        f = detail.flicker(frames[k])
        res["flicker"][k] = {"flicker": f, "ratio_to_exact": f / base}
    res["flicker"]["exact"] = {"flicker": base}
    log(
        "flicker        "
        + "  ".join(f"{k} x{res['flicker'][k]['ratio_to_exact']:.2f}" for k in TESTED)
        + " of exact"
    )
    r.lf.release()
    r.raster.release()
    return res


FAR_TESTED = {"lightfield": LightFieldOptions(), "thin_from_fields": LightFieldOptions(mesh_thin_parts=False)}
"""The far crowd's light-field variants: the defaults, and thin parts left to the fields."""


def measure_far(scene: Scene, log=print) -> dict:
    """The far crowd (``closeup_scenes.far_crowd``): PSNR and FLIP at 640x480, the thin pixels of
    the chairs and fences shown, and the flicker of its fly-by, for the light field (defaults,
    and ``--no-mesh-thin-parts``) and raster, against the exact renderer."""
    ctx = headless_context()
    far = C.far_crowd(scene)
    lf = LightFieldRenderer(ctx, bake_scene(far, ctx=ctx, progress=False))
    raster, truth = RasterRenderer(ctx), TruthRenderer()
    size = C.OVERVIEW
    thin_names = [o.name for o in far.objects if o.name.rstrip("0123456789") in THIN_OBJECTS]
    gone = dataclasses.replace(far, objects=[o for o in far.objects if o.name not in thin_names])
    names = [o.name for o in far.objects]
    index = truth.render_buffers(far, *size, outputs=("object",))["object"]
    thin = detail.thin_mask(np.isin(index, [names.index(n) for n in thin_names]))

    def render(kind: str, s: Scene) -> np.ndarray:
        if kind == "raster":
            return raster.render(s, *size)
        lf.options = FAR_TESTED[kind]
        return lf.render(s, *size)

    ref = truth.render(far, *size)
    exact = detail.contrast(ref, truth.render(gone, *size))
    base = detail.flicker([truth.render(s, *size) for s in C.far_flyby(far)])
    res = {}
    for kind in (*FAR_TESTED, "raster"):
        img = render(kind, far)
        shown, n = detail.thin_shown(detail.contrast(img, render(kind, gone)), exact, thin)
        ratio = detail.flicker([render(kind, s) for s in C.far_flyby(far)]) / base
        res[kind] = {"psnr": psnr(ref, img), "flip": flip(ref, img), "thin_shown": shown, "thin_pixels": n,
                     "flicker_ratio": ratio}  # fmt: skip
        log(f"far crowd {kind:16s} {res[kind]['psnr']:.2f} dB FLIP {res[kind]['flip']:.4f} thin {shown:.3f} "
            f"of {n} px, flicker x{ratio:.2f}")  # fmt: skip
    lf.release()
    raster.release()
    return res


REAL_TESTED = {"lightfield": LightFieldOptions(), "field": FIELD_ONLY}


def measure_real(log=print) -> dict:
    """Each object of the assets scene up close at 1280x720 (``closeup_scenes.object_closeup``,
    every view of ``OBJECT_VIEWS``): PSNR and FLIP of the light field (defaults, and the fields
    alone) and raster against the exact renderer; and the bake's seconds."""
    ctx = headless_context()
    scene = load_assets_scene()
    t0 = time.perf_counter()
    lf = LightFieldRenderer(ctx, bake_scene(scene, ctx=ctx, progress=False))
    res: dict = {"bake_seconds": time.perf_counter() - t0, "views": {}}
    raster, truth = RasterRenderer(ctx), TruthRenderer()
    for o in scene.objects:
        if o.name == "floor":
            continue
        for view in range(len(C.OBJECT_VIEWS)):
            s = C.object_closeup(scene, o.name, view)
            ref = truth.render(s, *C.CLOSEUP)
            imgs = {"raster": raster.render(s, *C.CLOSEUP)}
            for kind, options in REAL_TESTED.items():
                lf.options = options
                imgs[kind] = lf.render(s, *C.CLOSEUP)
            entry = {k: {"psnr": psnr(ref, v), "flip": flip(ref, v)} for k, v in imgs.items()}
            res["views"][f"{o.name} {view}"] = entry
            log(f"{o.name} view {view}: " + "  ".join(f"{k} {v['psnr']:.2f} dB FLIP {v['flip']:.4f}"
                                                     for k, v in entry.items()))  # fmt: skip
    lf.release()
    raster.release()
    return res


def markdown(res: dict) -> str:
    """closeup.md: each figure for the light field, the fields alone and raster."""
    gl = res["gl"]
    lines = [
        "# Close-ups and thin parts",
        "",
        f"`python -m lightslab.bench.closeup`; {gl.get('GL_RENDERER')} ({gl.get('GL_VERSION')}); default bakes "
        f"({res['field_bytes'] / 2**20:.0f} MiB of fields"
        + (f", baked in {res['bake_seconds']:.0f} s" if res.get("bake_seconds") else "")
        + "). Light field: "
        "the defaults (objects whose field texels span more than 2 pixels dissolve into their meshes and "
        "cast their shadows from them); field shadows: `--no-mesh-shadows`; fields alone: "
        "`--no-mesh-closeups`.",
        "",
        "| figure | light field | field shadows | fields alone | raster |",
        "|---|---|---|---|---|",
    ]
    for name, v in res["views"].items():
        size = "640×480" if name == "overview" else "1280×720"
        lines.append(
            f"| {name} {size}: PSNR dB / FLIP | "
            + " | ".join(f"{v[k]['psnr']:.2f} / {v[k]['flip']:.4f}" for k in TESTED)
            + " |"
        )
    for key, v in res["thin"].items():
        lines.append(
            f"| {key}: thin pixels shown ({v['lightfield']['pixels']} px) | "
            + " | ".join(f"{v[k]['shown']:.3f}" for k in TESTED)
            + " |"
        )
    for obj, v in res["silhouette"].items():
        lines.append(
            f"| {obj} at 4× magnification: silhouette within 1 px | "
            + " | ".join(f"{v[k]['within_1px']:.3f}" for k in TESTED)
            + " |"
        )
    f = res["flicker"]
    lines.append(
        "| fly-by flicker, × the exact renderer's | "
        + " | ".join(f"×{f[k]['ratio_to_exact']:.2f}" for k in TESTED)
        + " |"
    )
    far = res.get("far")
    if far:
        lines += [
            "",
            "Far crowd (`closeup_scenes.far_crowd`: 64 chairs, fences, gears and brackets seen from 25 m, "
            '640×480). "Thin parts from fields" is `--no-mesh-thin-parts`.',
            "",
            "| figure | light field | thin parts from fields | raster |",
            "|---|---|---|---|",
            "| PSNR dB / FLIP | "
            + " | ".join(f"{far[k]['psnr']:.2f} / {far[k]['flip']:.4f}" for k in (*FAR_TESTED, "raster"))
            + " |",
            f"| chairs' and fences' thin pixels shown ({far['lightfield']['thin_pixels']} px) | "
            + " | ".join(f"{far[k]['thin_shown']:.3f}" for k in (*FAR_TESTED, "raster"))
            + " |",
            "| fly-by flicker, × the exact renderer's | "
            + " | ".join(f"×{far[k]['flicker_ratio']:.2f}" for k in (*FAR_TESTED, "raster"))
            + " |",
        ]
    real = res.get("real")
    if real:
        kinds = (*REAL_TESTED, "raster")
        lines += [
            "",
            "Real meshes made by others up close (the assets scene, default bakes, "
            f"{real['bake_seconds']:.0f} s; each object from the views of `closeup_scenes.OBJECT_VIEWS` at "
            "1280×720: 0 fills the frame from the front and above, 1 half of it from behind).",
            "",
            "| object, view: PSNR dB / FLIP | light field | fields alone | raster |",
            "|---|---|---|---|",
        ]
        for name, v in real["views"].items():
            lines.append(
                f"| {name} | " + " | ".join(f"{v[k]['psnr']:.2f} / {v[k]['flip']:.4f}" for k in kinds) + " |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m lightslab.bench.closeup", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    ap.add_argument("--bundle", type=Path, help="bundle of the close-up scene (default: bake it)")
    ap.add_argument("--meshes", type=Path, help="folder for the generated meshes (default: a temp folder)")
    ap.add_argument(
        "--images",
        type=Path,
        help="also write every view's PNGs (exact, light field, fields alone, raster, difference) here",
    )
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scene = C.closeup_scene(a.meshes or Path(tmp) / "meshes")
        ctx = headless_context()
        if a.bundle and a.bundle.exists():
            fields = read_bundle(a.bundle).objects
            bake_s = None
        else:
            t0 = time.perf_counter()
            fields = bake_scene(scene)
            bake_s = time.perf_counter() - t0
            if a.bundle:
                write_bundle(a.bundle, fields)
        del ctx
        if a.images:
            a.images.mkdir(parents=True, exist_ok=True)
        res = measure(fields, scene, a.images)
        res["far"] = measure_far(scene)
        res["real"] = measure_real()
        res["bake_seconds"] = bake_s
        res["field_bytes"] = int(sum(f.raw_bytes for f in fields.values()))
    (a.out / "closeup.json").write_text(json.dumps(res, indent=1, default=float))
    (a.out / "closeup.md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
