"""The benchmark report: JSON data, markdown tables, plots, and a snippet for the README.

Everything in it is computed from the results of one run (``bench/run.py``): the figures,
the Pareto front, the recommended default and the claim checks in ``bench/summary.py``, the
markdown in ``bench/report_text.py``, the plots and sample images in ``bench/plots.py``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.bench.plots import write_images, write_plots
from lightslab.bench.report_text import markdown
from lightslab.bench.summary import aggregate, claims, probe_reference, recommend
from lightslab.image.imageio import atomic_write

__all__ = ["main", "write_report"]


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
    paths.update(write_plots(results, out))
    paths.update(write_images(images, out))
    md = out / "report.md"
    atomic_write(md, markdown(results, paths, out, snippet=False).encode())
    paths["markdown"] = md
    snip = out / "README_SNIPPET.md"
    atomic_write(snip, markdown(results, paths, out, snippet=True).encode())
    paths["snippet"] = snip
    return paths


def main(argv: list[str] | None = None) -> int:
    """``python -m lightslab.bench.report [DIR]``: rewrite a report from its ``results.json``
    (after a change to the report's modules; the measurements and sample images stay as they are)."""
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
