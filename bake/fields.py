"""The baked light fields of one rigid object (docs/METHOD.md §1, layout in docs/SLAB.md).

Independent of where the object stands, of the lights and of the camera: a bundle holds one
``ObjectFields`` per object and any arrangement of the objects renders from it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BYTES_PER_RAY = 16
"""Raw field bytes per ray as baked now: RGBA16 ambient + RGBA16 geometry (docs/SLAB.md)."""


def unorm(a: np.ndarray) -> np.ndarray:
    """float32 values in [0, 1] of an unsigned-integer unorm array (uint8 or uint16)."""
    a = np.asarray(a)
    return a.astype(np.float32) / np.float32(np.iinfo(a.dtype).max)


def unorm16(a: np.ndarray) -> np.ndarray:
    """A uint8 or uint16 unorm array as uint16 unorm: uint16 as it is, uint8 × 257 (exact)."""
    a = np.asarray(a)
    if a.dtype == np.uint16:
        return a
    if a.dtype != np.uint8:
        raise TypeError(f"unorm16: expected uint8 or uint16, got {a.dtype}")
    return a.astype(np.uint16) * np.uint16(257)


@dataclass
class SlabFields:
    slab: int
    """Index into scene.SLAB_NAMES (direction of travel)."""
    ambient: np.ndarray
    """(N_uv, N_uv, N_st, N_st, 4) uint16 unorm: sRGB-encoded albedo RGB, coverage (uint8 in
    bundles baked before 16-bit ambient: 8 bits cost 0.0048 FLIP on the demo; ``unorm``)."""
    geometry: np.ndarray
    """(N_uv, N_uv, N_st, N_st, 4) uint16 unorm: depth (zn+1)/2, normal oct x, oct y, diffuse D."""

    @property
    def st(self) -> int:
        """This slab's focal-plane samples per side (slabs of one object may differ)."""
        return int(self.ambient.shape[2])


@dataclass
class ObjectFields:
    name: str
    mesh_hash: str
    """ObjectMesh.content_hash of the mesh the fields were baked from (geometry + material); for
    fields baked white (a uniform colour, carried by ``tint``) ``bake.sharing.geometry_hash``,
    for a textured or vertex-coloured mesh baked with its albedo key at 1 (the key carried by
    ``tint``) ``bake.sharing.TINTED_PREFIX`` + that mesh's content hash."""
    box_center: np.ndarray
    """(3,) float64: centre of the padded object-space box."""
    box_half: np.ndarray
    """(3,) float64: half extents of the padded box."""
    uv: int
    """Camera-plane (slope) samples per side, endpoints included."""
    st: int
    """Focal-plane samples per side (texel centres) of the slabs that do not set their own
    (``SlabFields.st``; ``st_of``)."""
    slabs: dict[int, SlabFields] = field(default_factory=dict)
    """Baked slabs by slab index; a missing slab has no entry."""
    supersample: int = 1
    """Samples per side per focal-plane texel used for prefiltering."""
    bake_seconds: float = 0.0
    hull: np.ndarray | None = None
    """(13, 2) float64: the mesh's extents along bake.hull.DOP_DIRECTIONS, object space (a
    tight convex bound for the shadow volumes), or None (a bundle from before: the bounds
    inside the padded box serve)."""
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Linear RGB factor the renderer applies to the decoded albedo of this object. Objects of one
    mesh whose material is a uniform colour share fields baked white, each with its colour here."""

    def st_of(self, slab: int) -> int:
        """Focal-plane samples per side of slab ``slab`` (compressed slabs, ``bake.vq``, have
        the object's)."""
        sf = self.slabs.get(slab)
        return sf.st if isinstance(sf, SlabFields) else self.st

    @property
    def slab_st(self) -> dict[int, int]:
        """Slab index -> its focal-plane resolution, for the slabs whose differs from ``st``."""
        return {k: self.st_of(k) for k in sorted(self.slabs) if self.st_of(k) != self.st}

    @property
    def ray_count(self) -> int:
        return sum(self.uv * self.uv * self.st_of(k) ** 2 for k in self.slabs)

    @property
    def raw_bytes(self) -> int:
        return sum(s.ambient.nbytes + s.geometry.nbytes for s in self.slabs.values())
