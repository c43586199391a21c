"""How much of a bundle's fields a hierarchy of tiles could store coarsely or leave out.

A hierarchy (coarse everywhere, fine tiles only where the fields vary) saves the tiles that
need no fine level. Each slab's focal plane, per camera-plane sample, is cut into square
tiles of ``--tile`` texels and each tile counted:

- **empty**: no ray of it meets the object (coverage 0 everywhere), so a tile table could
  leave it out;
- **smooth**: every ray meets the object, and its depth is within a quarter texel of the
  depth at half the resolution, upsampled (a coarse level would hold it; only depth is
  asked, so this bounds what a hierarchy keeps coarsely from above).

    python -m lightslab.bench.tiles [BUNDLE]   (default: the demo's cached bundle)
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from lightslab.bake.bundle_read import read_bundle
from lightslab.bake.cache import DEMO, bundle_for_scene
from lightslab.bake.fields import ObjectFields, SlabFields, unorm
from lightslab.core.demo import load_demo_scene

SMOOTH_TEXELS = 0.25
"""Depth error, in focal-plane texels, within which a tile counts as smooth."""


def slab_tiles(sf: SlabFields, tile: int) -> tuple[int, int, int]:
    """(tiles, empty, smooth) of one slab (the module doc); a focal plane that is not a
    multiple of ``tile`` leaves its last partial tiles out."""
    cov = np.asarray(sf.ambient)[..., 3]
    uv, _, st, _ = cov.shape
    nb = st // tile
    if nb == 0 or tile % 2:
        raise ValueError(f"tile {tile}: expected an even side of at most st = {st}")
    cut = (slice(None), slice(None), slice(0, nb * tile), slice(0, nb * tile))
    c = cov[cut].reshape(uv, uv, nb, tile, nb, tile)
    full = np.iinfo(cov.dtype).max
    empty = c.max(axis=(3, 5)) == 0
    d = unorm(np.asarray(sf.geometry)[..., 0])[cut].reshape(uv, uv, nb, tile, nb, tile)
    half = d.reshape(uv, uv, nb, tile // 2, 2, nb, tile // 2, 2).mean(axis=(4, 7))
    up = np.repeat(np.repeat(half, 2, axis=3), 2, axis=5)
    # depth01 spans the box's depth, 2 h_a; a texel about 2 W / st with W ~ h: 1 / st of depth01
    smooth = (c.min(axis=(3, 5)) == full) & (np.abs(up - d).max(axis=(3, 5)) < SMOOTH_TEXELS / st)
    return int(empty.size), int(empty.sum()), int(smooth.sum())


def tile_shares(fields: Mapping[str, ObjectFields], tile: int = 8) -> dict[str, tuple[int, int, int]]:
    """Per object, (tiles, empty, smooth) over its slabs."""
    out = {}
    for name, f in fields.items():
        counts = np.array([slab_tiles(sf, tile) for sf in f.slabs.values()]).reshape(-1, 3)
        out[name] = tuple(int(x) for x in counts.sum(axis=0))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lightslab.bench.tiles", description=__doc__.splitlines()[0])
    ap.add_argument("bundle", nargs="?", help="a bundle (default: the demo's, baked and cached when missing)")
    ap.add_argument("--tile", type=int, default=8, help="tile side in focal-plane texels (even)")
    a = ap.parse_args(argv)
    if a.bundle is None:
        bundle = bundle_for_scene(DEMO, load_demo_scene())
        label = "the demo"
    else:
        bundle = read_bundle(Path(a.bundle))
        label = a.bundle
    shares = tile_shares(bundle.objects, a.tile)
    tiles, empty, smooth = (sum(v[i] for v in shares.values()) for i in range(3))
    print(
        f"{label}: {tiles:,} tiles of {a.tile}x{a.tile} texels; empty {empty / tiles:.3f}, smooth {smooth / tiles:.3f}"
    )
    for name, (t, e, s) in shares.items():
        print(f"  {name}: empty {e / t:.3f}, smooth {s / t:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
