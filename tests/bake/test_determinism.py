"""Same input, same bytes: a bake is a function of the scene and the options, not of the
thread counts of the machine's pools (OpenMP, BLAS, llvmpipe) nor of the process running it.

Bakes of the demo scene at a small resolution, in subprocesses with one and with two threads
in every pool, and one in this process, must give bundles with the same component checksums
(the manifest's SHA-256 of every stored component, and the objects' content-addressed file
names). The VQ pair also covers the codebook training (faiss and BLAS searches).

Across machines the float32 nearest-codeword search rounds differently (BLAS kernels, SIMD
width, FMA); ``bake.vq_train._nearest`` decides every row whose two best distances lie within the
rounding bound on exact integer distances. The last tests stand in for another machine: a
search whose distances are off by up to that bound must give the same assignment.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from lightslab.bake import vq, vq_io, vq_train

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")
SMALL = ["--uv", "4", "--st", "16"]
VQ = ["--vq", "256"]


def _checksums(bundle: Path) -> dict[tuple[str, str, str | None], str]:
    """(object, component, slab) -> SHA-256 of the stored bytes, and (object, "file", None) ->
    the object's container name (content-addressed)."""
    manifest = json.loads((bundle / "manifest.json").read_text())
    out: dict[tuple[str, str, str | None], str] = {}
    for e in manifest["objects"]:
        out[(e["name"], "file", None)] = e["file"]
        for c in e["components"]:
            out[(e["name"], c["name"], c["slab"])] = c["sha256"]
    return out


def _differences(a: dict, b: dict) -> list[str]:
    return [
        f"{k}: {a.get(k)} != {b.get(k)}" for k in sorted(set(a) | set(b), key=str) if a.get(k) != b.get(k)
    ]


def _bake(out: Path, threads: int, extra: list[str]) -> dict:
    env = dict(os.environ, PYTHONWARNINGS="ignore", **{v: str(threads) for v in THREAD_VARS})
    proc = subprocess.run(
        [sys.executable, "-m", "lightslab.cli", "bake", "@demo", "-o", str(out), *SMALL, *extra],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, f"bake with {threads} thread(s) failed:\n{proc.stderr[-3000:]}"
    return _checksums(out)


def _bake_here(out: Path, ctx, settings: vq_train.VQSettings | None) -> dict:
    from lightslab.bake.baker import bake_scene
    from lightslab.bake.bundle import write_bundle
    from lightslab.core.demo import load_demo_scene

    fields = bake_scene(load_demo_scene(), uv=4, st=16, ctx=ctx, progress=False)
    if settings is not None:
        fields = vq.compress_fields(fields, settings=settings)
    write_bundle(out, fields)
    return _checksums(out)


def _same(bundles: dict[str, dict]) -> None:
    (first, a), *rest = bundles.items()
    for name, b in rest:
        diff = _differences(a, b)
        assert not diff, f"{first} and {name} differ in {len(diff)} of {len(a)} entries:\n" + "\n".join(
            diff[:20]
        )


def test_plain_bakes_are_identical_at_any_thread_count(tmp_path, ctx):
    bundles = {f"{n} thread(s)": _bake(tmp_path / f"t{n}.lsb", n, []) for n in (1, 2)}
    bundles["in process"] = _bake_here(tmp_path / "here.lsb", ctx, None)
    a = bundles["1 thread(s)"]
    assert len({k[0] for k in a}) == 14 and sum(k[1] == "ambient" for k in a) == 14 * 6
    _same(bundles)


def test_vq_bakes_are_identical_at_any_thread_count(tmp_path, ctx):
    bundles = {f"{n} thread(s)": _bake(tmp_path / f"t{n}.lsb", n, VQ) for n in (1, 2)}
    bundles["in process"] = _bake_here(tmp_path / "here.lsb", ctx, vq_train.VQSettings(codewords=256))
    a = bundles["1 thread(s)"]
    assert sum(k[1] == vq_io.C_GEOMETRY_BOOK for k in a) == 14
    _same(bundles)


# --------------------------------------------------------------------------- another machine


class _SloppyIndex:
    """An IndexFlatL2 of another machine: every float32 distance it reports is off by a random
    multiple in [low, high] of the bound on float32 rounding that ``_nearest`` relies on (as
    BLAS kernels of another blocking, SIMD width or FMA use are, within [-1, 1]); its
    candidates follow those distances."""

    def __init__(self, rng: np.random.Generator, low: float, high: float) -> None:
        self.rng, self.low, self.high = rng, low, high

    def __call__(self, d: int) -> _SloppyIndex:
        self.d = d
        return self

    def add(self, c: np.ndarray) -> None:
        self.c = c.astype(np.float64)

    def search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        q64 = q.astype(np.float64)
        exact = ((q64[:, None, :] - self.c[None]) ** 2).sum(-1)
        cmax = np.sqrt((self.c**2).sum(1).max())
        bound = (self.d + 3) * 2.0**-24 * (np.sqrt((q64**2).sum(1)) + cmax) ** 2
        noisy = exact + bound[:, None] * self.rng.uniform(self.low, self.high, exact.shape)
        lab = np.argsort(noisy, axis=1, kind="stable")[:, :k]
        return np.take_along_axis(noisy, lab, 1).astype(np.float32), lab


def _near_ties(rng: np.random.Generator, n: int = 3000, k: int = 60, d: int = 24):
    """Lattice points (integers, as ``_Lattice`` makes them) close to the bisectors of pairs
    of codewords, a tight bunch of 30 codewords with rows among them (their distances differ
    by less than the float32 rounding bound), two codewords stored twice, and rows exactly
    as far from two codewords."""
    c = rng.integers(-(2**17), 2**17, (k, d)).astype(np.float64)
    c[30:] = c[30] + rng.integers(-40, 41, (k - 30, d))
    c[7] = c[3]  # identical codewords: the first one wins
    c[20] = c[11]
    c[1] = c[0] + 2 * np.round((c[1] - c[0]) / 2)  # an even difference: an integer midpoint
    i, j = rng.integers(0, k, n), rng.integers(0, k, n)
    p = np.round((c[i] + c[j]) / 2) + rng.integers(-2, 3, (n, d))
    p[:100] = (c[0] + c[1]) / 2  # exactly as far from c0 as from c1
    p[-1000:] = c[30] + rng.integers(-40, 41, (1000, d))
    return p.astype(np.float32), c.astype(np.float32)


def _exact_nearest(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    dist = ((p.astype(np.float64)[:, None, :] - c.astype(np.float64)[None]) ** 2).sum(-1)
    return np.argmin(dist, axis=1)  # the first of equal minima


def test_nearest_codeword_does_not_depend_on_float_rounding(rng, monkeypatch):
    import faiss

    p, c = _near_ties(rng)
    want = _exact_nearest(p, c)
    got, dist = vq_train._nearest(p, c)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(dist, ((p.astype(np.float64) - c[want].astype(np.float64)) ** 2).sum(1))
    assert not np.isin(got, [7, 20]).any() and np.count_nonzero(got[:100] == 0) == 100

    sloppy = _SloppyIndex(np.random.default_rng(7), -1.0, 1.0)
    monkeypatch.setattr(faiss, "IndexFlatL2", sloppy)
    np.testing.assert_array_equal(vq_train._nearest(p, c)[0], want)
    # The sloppy search is wrong on its own: without the exact decision it would change the result.
    reps = np.r_[0:7, 8:20, 21 : len(c)]
    sloppy.add(c[reps])
    _, lab = sloppy.search(p, vq_train.NEAREST_CANDIDATES)
    wrong = np.count_nonzero(reps[lab[:, 0]] != want)
    missed = np.count_nonzero(~(reps[lab] == want[:, None]).any(axis=1))
    print(
        f"sloppy float32 search: {wrong} of {len(p)} rows not the exact nearest, {missed} without it "
        f"among the candidates; _nearest: all exact"
    )
    assert wrong > len(p) // 10 and missed > len(p) // 10


def test_nearest_codeword_trusts_only_the_bound(rng, monkeypatch):
    """A search off by more than the bound can mislead ``_nearest``: the bound, not luck, is
    what makes the result machine-independent (and the test above able to fail)."""
    import faiss

    p, c = _near_ties(rng)
    monkeypatch.setattr(faiss, "IndexFlatL2", _SloppyIndex(np.random.default_rng(7), 0.0, 8.0))
    assert np.count_nonzero(vq_train._nearest(p, c)[0] != _exact_nearest(p, c)) > 0
