"""GPU layout of the light fields (issue: every object's fields reachable in one draw).

Each baked slab of each object is an atlas image of N_uv x N_uv tiles of N_st x N_st texels
(x = iu * N_st + js, y = iv * N_st + jt). The atlases of all objects are shelf-packed into the
layers of two 2D texture arrays, so the light-field shader reaches every object's fields
with two samplers — step 6 of docs/METHOD.md §5 needs other objects' depth in the same draw:

- ``ambient``  RGBA16: sRGB albedo (dilated into misses by the bake), diffuse D x coverage
  (16 bits: 8-bit albedo steps alone cost 0.0048 FLIP on the demo, see ``bake.baker``);
- ``geometry`` RGBA16: depth01 x c, coverage c, octahedral normal in the slab frame x c.

Premultiplying by coverage is done here, at upload, so a hardware-bilinear fetch divided by
its coverage averages hit samples only. Normals are re-encoded from the bundle's object-space
octahedral codes into the slab frame with the pole at -A (see ``lf_fields.glsl``).

Limits are queried (``gl_limits``); a bundle that does not fit is refused with GLLimitError.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np
from scipy.ndimage import maximum_filter

from lightslab.bake.fields import ObjectFields, SlabFields, unorm, unorm16
from lightslab.core import slab as slabmath
from lightslab.core.errors import GLLimitError
from lightslab.core.packing import ATLAS_BYTES_PER_TEXEL, pack_layers
from lightslab.gl.context import GLLimits, gl_limits
from lightslab.gl.resources import check_made


@dataclass
class SlabPlace:
    layer: int
    x0: int
    y0: int
    side: int
    """Side of the slab's atlas (N_uv * N_st)."""
    union_layer: int
    union_x0: int
    union_y0: int
    """Place of the slab's union tile (N_st x N_st, see ``_gpu_slab_images``)."""


def _gpu_slab_images(
    sf: SlabFields, uv: int, st: int, half: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ambient RGBA16, geometry RGBA16, union RGBA16) images of one slab, in the GPU layout."""
    amb = np.asarray(sf.ambient)
    geo = np.asarray(sf.geometry)
    scale = unorm(amb[..., 3]) * np.float32(65535.0)  # coverage, premultiplied into unorm16

    def premultiplied(x: np.ndarray) -> np.ndarray:
        return np.round(x * scale)

    code_x, code_y = slabmath.slab_frame_codes(geo[..., 1:3], sf.slab)
    half_ = np.float32(0.5)
    out_a = np.empty(amb.shape, dtype=np.uint16)
    out_a[..., :3] = unorm16(amb[..., :3])
    out_a[..., 3] = premultiplied(unorm(geo[..., 3]))  # diffuse D
    out_g = np.empty(geo.shape, dtype=np.uint16)
    out_g[..., 0] = premultiplied(unorm(geo[..., 0]))  # depth01
    out_g[..., 1] = np.round(scale)
    out_g[..., 2] = premultiplied((code_x + 1.0) * half_)
    out_g[..., 3] = premultiplied((code_y + 1.0) * half_)

    def atlas(a: np.ndarray) -> np.ndarray:
        # [iu, iv, js, jt, c] -> image row y = iv * st + jt, column x = iu * st + js
        return np.ascontiguousarray(a.transpose(1, 3, 0, 2, 4).reshape(uv * st, uv * st, 4))

    # Union tile: the largest coverage over all camera-plane samples at each focal texel. A
    # light ray whose 2x2 focal footprint is empty in the union misses the object in every
    # sample, so one fetch there replaces the four corner fetches of a miss (most of the
    # other-object shadow tests).
    union = np.zeros((st, st, 4), dtype=np.uint16)
    union[..., 1] = union_coverage(out_g[..., 1], sf.slab, half, uv, st).T  # row jt, column js
    return atlas(out_a), atlas(out_g), union


def union_coverage(cov: np.ndarray, slab: int, half: np.ndarray, uv: int, st: int) -> np.ndarray:
    """(st, st) [js, jt] largest coverage over all camera-plane tiles, on the widest window's
    grid. Each tile has its own tight window (slab.windows with its slopes): its texels are
    binned into the wide grid, then dilated by one texel, so a bilinear fetch of the union at
    any point is non-zero wherever some tile's bilinear fetch there could be."""
    wide_b, wide_e = slabmath.windows(half, slab)
    slopes = slabmath.uv_samples(uv)
    centres = (np.arange(st) + 0.5) / st * 2.0 - 1.0  # texel centres in [-1, 1] of a window
    # Wide-grid column of every tile texel (iu, js) and row of every (iv, jt): tile windows
    # are narrower, so several texels of a tile may land in one wide texel.
    wb = np.array([slabmath.windows(half, slab, u, 0.0)[0] for u in slopes])
    we = np.array([slabmath.windows(half, slab, 0.0, v)[1] for v in slopes])
    jb = np.clip(((centres * wb[:, None] + wide_b) / (2 * wide_b) * st).astype(int), 0, st - 1)
    je = np.clip(((centres * we[:, None] + wide_e) / (2 * wide_e) * st).astype(int), 0, st - 1)
    cell = jb[:, None, :, None] * st + je[None, :, None, :]  # (iu, iv, js, jt) -> wide texel
    union = np.zeros(st * st, dtype=cov.dtype)
    np.maximum.at(union, cell.ravel(), np.asarray(cov).ravel())
    union = union.reshape(st, st)
    return maximum_filter(union, size=3, mode="nearest")


def _share_key(f: ObjectFields) -> tuple:
    """Objects with the same key have the same fields: the same arrays (bake_scene shares them
    between identical parts, read_bundle shares identical components) in the same box."""
    arrays = tuple((k, id(s.ambient), id(s.geometry)) for k, s in sorted(f.slabs.items()))
    return (f.uv, f.st, tuple(f.box_center), tuple(f.box_half), arrays)  # (the arrays hold each slab's st)


class FieldAtlas:
    """All objects' fields in two texture arrays, with the place of every slab."""

    def __init__(
        self, ctx: moderngl.Context, fields: dict[str, ObjectFields], limits: GLLimits | None = None
    ) -> None:
        self.ctx = ctx
        limits = limits or gl_limits(ctx)
        # Identical parts share GPU memory: fields are keyed by their representative's id.
        first: dict[tuple, ObjectFields] = {}
        for f in fields.values():
            first.setdefault(_share_key(f), f)
        unique = {id(f): f for f in first.values()}
        rep = {name: id(first[_share_key(f)]) for name, f in fields.items()}
        items: list[tuple[int, int, int]] = []  # (side, id, slab); union tiles have slab + 6
        for fid, f in unique.items():
            for k in sorted(f.slabs):
                st = f.st_of(k)
                side = f.uv * st
                if side > limits.max_texture_size:
                    raise GLLimitError(
                        f"object {f.name!r}: a slab atlas of {f.uv}x{st} = {side} texels per side exceeds "
                        f"GL_MAX_TEXTURE_SIZE {limits.max_texture_size} of {limits.renderer}; "
                        "bake with smaller --uv/--st"
                    )
                items.append((side, fid, k))
            items += [(f.st_of(k), fid, k + 6) for k in sorted(f.slabs)]
        items.sort(key=lambda it: -it[0])
        layer_size, places, layers, height = pack_layers(
            [it[0] for it in items], limits.max_texture_size, limits.max_array_layers
        )
        if layers > limits.max_array_layers:
            raise GLLimitError(
                f"the bundle needs {layers} texture-array layers of {layer_size}² but "
                f"GL_MAX_ARRAY_TEXTURE_LAYERS is {limits.max_array_layers} on {limits.renderer}"
            )
        self.layer_size = layer_size
        self.size = (layer_size, height, layers)
        self.ambient = ctx.texture_array(self.size, 4, dtype="nu2")
        self.geometry = ctx.texture_array(self.size, 4, dtype="nu2")
        check_made(
            ctx,
            f"the fields' atlas of {layers} layers of {layer_size}x{height}",
            (self.ambient, self.geometry),
            "; bake smaller fields (lightslab bake --budget)",
        )
        for tex in (self.ambient, self.geometry):
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = False
        at = {(fid, k): p for (_, fid, k), p in zip(items, places, strict=True)}
        self.places: dict[tuple[int, int], SlabPlace] = {}
        self.bytes_by_object: dict[str, int] = {}
        for fid, f in unique.items():
            for k in sorted(f.slabs):
                st = f.st_of(k)
                side = f.uv * st
                amb, geo, union = _gpu_slab_images(f.slabs[k], f.uv, st, f.box_half)
                layer, x0, y0 = at[(fid, k)]
                self.ambient.write(amb.tobytes(), viewport=(x0, y0, layer, side, side, 1))
                self.geometry.write(geo.tobytes(), viewport=(x0, y0, layer, side, side, 1))
                ul, ux, uy = at[(fid, k + 6)]
                self.geometry.write(union.tobytes(), viewport=(ux, uy, ul, st, st, 1))
                self.places[(fid, k)] = SlabPlace(layer, x0, y0, side, ul, ux, uy)
        for name, f in fields.items():
            self.bytes_by_object[name] = sum(
                (self.places[(rep[name], k)].side ** 2 + f.st_of(k) ** 2) * ATLAS_BYTES_PER_TEXEL
                for k in f.slabs
            )
        self._ids = rep

    @property
    def gpu_bytes(self) -> int:
        w, h, n = self.size
        return w * h * n * ATLAS_BYTES_PER_TEXEL

    def place(self, name: str, slab: int) -> SlabPlace | None:
        return self.places.get((self._ids[name], slab))

    def release(self) -> None:
        self.ambient.release()
        self.geometry.release()
