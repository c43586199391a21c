"""``python -m lightslab.bench.tiles``: the tiles a hierarchy could leave out or keep coarse."""

from __future__ import annotations

import numpy as np
import pytest

from lightslab.bake.fields import ObjectFields, SlabFields
from lightslab.bench import tiles as T


def _slab(cov: np.ndarray, depth: np.ndarray) -> SlabFields:
    """A slab of one camera-plane sample (uv 1) with the given coverage and depth01 planes."""
    st = cov.shape[0]
    amb = np.zeros((1, 1, st, st, 4), dtype=np.uint16)
    geo = np.zeros((1, 1, st, st, 4), dtype=np.uint16)
    amb[0, 0, ..., 3] = np.round(cov * 65535)
    geo[0, 0, ..., 0] = np.round(depth * 65535)
    return SlabFields(0, amb, geo)


def test_tiles_are_counted_empty_smooth_or_neither():
    st, tile = 32, 8  # 16 tiles: the left half empty; on the right a plane, a step, a silhouette
    cov = np.zeros((st, st))
    cov[16:, :] = 1.0  # slab arrays are [js, jt]: js >= 16 is the right half
    js, jt = np.meshgrid(np.arange(st), np.arange(st), indexing="ij")
    depth = 0.3 + 0.001 * js + 0.0005 * jt  # a tilted plane: linear, so smooth at half resolution
    depth[24:, 24:] += np.where((js[24:, 24:] + jt[24:, 24:]) % 2 == 0, 0.2, 0.0)  # one tile of relief
    cov[16:24, 0:8][3, 3] = 0.5  # one tile with a partly covered ray (a silhouette)
    counts = T.slab_tiles(_slab(cov, depth), tile)
    assert counts == (16, 8, 6)
    f = ObjectFields("thing", "h", np.zeros(3), np.ones(3), uv=1, st=st, slabs={0: _slab(cov, depth)})
    assert T.tile_shares({"thing": f}, tile) == {"thing": (16, 8, 6)}
    with pytest.raises(ValueError, match="expected an even side"):
        T.slab_tiles(_slab(cov, depth), 3)
