"""The exact renderer and the FLIP heat map off the GUI thread, progressively.

The exact renderer (``truth.TruthRenderer``, CPU ray casting) takes ~0.3 s at 640x480 and
several seconds at full window size on a small machine: far too long for a frame. The viewer
hands it to one worker thread and keeps drawing; the worker renders at 1/4, then 1/2, then
full resolution, publishing each level as soon as it is done, and drops a job as soon as a
newer one arrives (the camera moved). Embree and NumPy release the GIL for most of the work,
so the GUI stays responsive. The heat map (per-pixel FLIP of the main renderer's frame
against the exact image) runs on the same worker, after the exact image it needs.

Results are plain NumPy images; the GL upload happens on the GUI thread (``poll``).
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lightslab.core.scene import Scene
from lightslab.image.metrics import flip_map
from lightslab.render.truth import TruthRenderer

__all__ = ["ExactJob", "ExactResult", "ExactWorker", "HeatJob", "HeatResult", "colormap_magma", "levels_for"]


def levels_for(width: int, height: int, min_side: int = 48) -> list[int]:
    """Resolution divisors of the progressive exact render: 4, 2, 1, skipping levels whose
    smaller side would be under ``min_side`` pixels (they are not worth a pass)."""
    out = [d for d in (4, 2) if min(width, height) // d >= min_side]
    return out + [1]


@dataclass(frozen=True)
class ExactJob:
    key: object
    """What the result is for (the viewer's frame key): results of stale keys are dropped."""
    scene: Scene
    width: int
    height: int


@dataclass(frozen=True)
class ExactResult:
    key: object
    divisor: int
    """1 = full resolution (final), 2 or 4 = a preview."""
    image: np.ndarray
    """Linear float32 (H / divisor, W / divisor, 3), row 0 at the top."""
    seconds: float


@dataclass(frozen=True)
class HeatJob:
    key: object
    scene: Scene
    test_image: np.ndarray
    """The frame being judged: linear float32 (H, W, 3), row 0 at the top."""
    label: str
    """Name of the renderer that made ``test_image``."""


@dataclass(frozen=True)
class HeatResult:
    key: object
    label: str
    heat_rgb: np.ndarray
    """Display-encoded (already sRGB-ish, do not encode again) float32 (H, W, 3) colour map."""
    mean_flip: float
    seconds: float


def colormap_magma(values: np.ndarray) -> np.ndarray:
    """FLIP's usual magma colour map of values in [0, 1]: float32 (..., 3) display values."""
    # matplotlib (heavy) loads only when a plot is drawn
    from matplotlib import colormaps

    rgba = colormaps["magma"](np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0))
    return np.ascontiguousarray(rgba[..., :3], dtype=np.float32)


class ExactWorker:
    """One daemon thread running exact renders and heat maps; the newest job wins.

    ``render`` is ``TruthRenderer().render`` by default (injectable for tests). ``poll()``
    returns the results published since the last call; ``busy`` says whether a job is in
    flight (the viewer keeps redrawing while it is). Errors come back as text in
    ``poll()``'s result list (``("error", message)``), never as an exception on the GUI thread.
    """

    def __init__(self, render: Callable[[Scene, int, int], np.ndarray] | None = None) -> None:
        self._render_fn = render
        self._truth = None
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._exact: ExactJob | None = None
        self._heat: HeatJob | None = None
        self._results: list[object] = []
        self._busy = False
        self._stop = False
        self._full: tuple[object, np.ndarray] | None = None  # last full-resolution exact image
        self._thread = threading.Thread(target=self._run, name="lightslab-exact", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ GUI thread
    def submit_exact(self, job: ExactJob) -> None:
        """Render ``job`` progressively (replaces a pending or running exact job)."""
        with self._lock:
            self._exact = job
            self._wake.notify()

    def submit_heat(self, job: HeatJob) -> None:
        with self._lock:
            self._heat = job
            self._wake.notify()

    def cancel(self) -> None:
        """Forget pending jobs (a running level finishes and is dropped as stale)."""
        with self._lock:
            self._exact = None
            self._heat = None

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._busy or self._exact is not None or self._heat is not None

    def poll(self) -> list[object]:
        """ExactResult / HeatResult / ("error", text) items published since the last poll."""
        with self._lock:
            out, self._results = self._results, []
        return out

    def close(self, timeout: float = 5.0) -> None:
        with self._lock:
            self._stop = True
            self._exact = self._heat = None
            self._wake.notify()
        self._thread.join(timeout)

    # ------------------------------------------------------------------ worker thread
    def _render(self, scene: Scene, width: int, height: int) -> np.ndarray:
        if self._render_fn is not None:
            return self._render_fn(scene, width, height)
        if self._truth is None:
            self._truth = TruthRenderer()
        return self._truth.render(scene, width, height)

    def _superseded(self, job: object) -> bool:
        with self._lock:
            return self._stop or (self._exact is not None and self._exact is not job)

    def _run(self) -> None:

        while True:
            with self._lock:
                while not self._stop and self._exact is None and self._heat is None:
                    self._wake.wait()
                if self._stop:
                    return
                exact, heat = self._exact, self._heat
                self._busy = True
            try:
                if exact is not None:
                    for div in levels_for(exact.width, exact.height):
                        if self._superseded(exact):
                            break
                        w, h = max(1, exact.width // div), max(1, exact.height // div)
                        t0 = time.perf_counter()
                        image = self._render(exact.scene, w, h)
                        result = ExactResult(exact.key, div, image, time.perf_counter() - t0)
                        with self._lock:
                            if self._exact is exact:
                                self._results.append(result)
                                if div == 1:
                                    self._exact = None
                                    self._full = (exact.key, image)
                elif heat is not None:
                    with self._lock:
                        if self._heat is heat:
                            self._heat = None
                    t0 = time.perf_counter()
                    h, w = heat.test_image.shape[:2]
                    full = self._full
                    if full is not None and full[0] == heat.key and full[1].shape[:2] == (h, w):
                        reference = full[1]
                    else:
                        reference = self._render(heat.scene, w, h)

                    fmap = flip_map(reference, heat.test_image)
                    result = HeatResult(
                        heat.key,
                        heat.label,
                        colormap_magma(fmap),
                        float(fmap.mean()),
                        time.perf_counter() - t0,
                    )
                    with self._lock:
                        self._results.append(result)
            except Exception as exc:  # shown in the GUI; the worker keeps serving
                text = f"exact renderer failed: {exc}"
                traceback.print_exc()
                with self._lock:
                    self._results.append(("error", text))
                    if exact is not None and self._exact is exact:
                        self._exact = None
            finally:
                with self._lock:
                    self._busy = False
