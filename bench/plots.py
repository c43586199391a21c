"""The plots and sample images of the benchmark report: per scene, frame time against FLIP
with the Pareto front; the geometry sweep's frame time against triangles; bake time
against samples baked. Written as PNG files into the report's folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lightslab.bench.summary import aggregate, corrected_ms, pareto_front, probe_reference, row_key, row_ms
from lightslab.image.imageio import write_image

__all__ = ["write_images", "write_plots"]


def write_plots(results: dict, out: Path) -> dict[str, Path]:
    """The report's plots written to ``out``: name -> path."""
    # matplotlib: heavy to import, and only the plots need it
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib (heavy) loads only when a plot is drawn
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
                [row_ms(r) for r in pts],
                [r["flip"] for r in pts],
                marker=marker,
                color=colour,
                label=renderer,
                zorder=3,
            )
            for r in pts:
                ax.annotate(
                    r["config"],
                    (row_ms(r), r["flip"]),
                    fontsize=6.5,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        fr = sorted((r for r in rows if row_key(r) in front), key=row_ms)
        ax.step(
            [row_ms(r) for r in fr],
            [r["flip"] for r in fr],
            where="post",
            color="k",
            lw=1,
            ls="--",
            label="Pareto front",
        )
        ax.scatter(
            [row_ms(r) for r in fr],
            [r["flip"] for r in fr],
            s=90,
            facecolors="none",
            edgecolors="k",
            zorder=4,
        )
        default = next((r for r in rows if r["config"] == "default" and r["renderer"] == "lightfield"), None)
        if default is not None:
            ax.scatter(
                [row_ms(default)],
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
    import matplotlib.pyplot as plt  # heavy; imported by ``write_plots`` before (Agg backend)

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


def write_images(images: dict[str, np.ndarray], out: Path) -> dict[str, Path]:
    """The sample images as ``out/images/NAME.png``: "image_NAME" -> path."""
    paths = {}
    for name, img in images.items():
        path = out / "images" / f"{name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_image(str(path), img)
        paths[f"image_{name}"] = path
    return paths
