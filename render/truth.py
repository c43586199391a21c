"""The exact renderer (``--renderer truth``): docs/SCENE.md §2 by ray casting, the project's oracle.

One eye ray through each pixel centre (``geometry.pixel_rays``), the first hit over all
objects, and per light a hard shadow ray. Embree (``embreex``, float32) only finds *which*
triangle a ray meets; the hit itself is then recomputed in float64 against that triangle
(Möller–Trumbore), so depth, position and barycentrics are exact to double precision at any
world scale, and the shading formula is evaluated in float64.

Conventions chosen where §2 leaves room (other renderers must match them):

- Two-sided: the geometric normal ``n_g`` is turned toward the eye (independent of the
  winding), and the interpolated shading normal ``n`` is flipped when it points to the other
  side of the surface than ``n_g``. With consistent winding this is GLSL's
  ``gl_FrontFacing ? n : -n``; with inverted winding it still lights the side that is seen.
- Attributes (normal, colour, uv) are interpolated barycentrically in world space (what a
  rasteriser calls perspective-correct interpolation).
- Texture: bilinear, repeat wrap, texel centres at ((i + 0.5) / W, (j + 0.5) / H), row 0 =
  v 0 (GL ``GL_LINEAR`` + ``GL_REPEAT`` without mipmaps).
- Shadow rays start at the hit moved along ``n_g`` to the light's side by
  ``1e-5 · (diagonal of the hit object's world bounds) + 1e-6 · max|p|`` (object size, and
  16 float32 ulps of the coordinates for Embree's rounding); Embree's tnear is 0. A hit
  before ``d · (1 − 1e-4)`` from the moved origin shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from lightslab.core.geometry import pixel_rays
from lightslab.core.mesh import ObjectMesh, load_object_mesh
from lightslab.core.scene import Light, Scene, SceneChecks

SHADOW_OFFSET_OBJECT = 1e-5
"""Shadow-ray origin offset, relative to the diagonal of the hit object's world bounds."""
SHADOW_OFFSET_COORD = 1e-6
"""Shadow-ray origin offset, relative to the largest absolute coordinate of the hit point."""
SHADOW_END_EPS = 1e-4
"""Occluders closer to the light than this fraction of the distance are ignored."""

BUFFER_NAMES = (
    "color",
    "depth",
    "object",
    "part",
    "position",
    "normal",
    "albedo",
    "shadow",
    "diffuse",
)
"""Every output of ``TruthRenderer.render_buffers`` (shapes in its docstring)."""

_CHUNK = 1 << 16  # pixels per pass: bounds the float64 temporaries to a few tens of MB


@dataclass
class _ObjectData:
    """One object's merged per-vertex attributes in its own frame (placement-independent)."""

    positions: np.ndarray  # (N, 3) float64
    normals: np.ndarray  # (N, 3) float64
    colors: np.ndarray  # (N, 3) float64
    uvs: np.ndarray  # (N, 2) float64 (zeros for parts without uv)
    faces: np.ndarray  # (M, 3) int64
    face_part: np.ndarray  # (M,) int32
    textures: list[np.ndarray | None]  # per part, (H, W, 3) float32 or None
    corners: np.ndarray  # (8, 3) float64 corners of the object-space bounds


def _object_data(mesh: ObjectMesh) -> _ObjectData:
    positions, faces, face_part = mesh.merged()
    uvs = [p.uvs if p.uvs is not None else np.zeros((len(p.positions), 2), np.float32) for p in mesh.parts]
    textures = [p.texture if p.uvs is not None else None for p in mesh.parts]
    lo, hi = mesh.bounds
    corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
    return _ObjectData(
        positions=positions.astype(np.float64),
        normals=np.concatenate([p.normals for p in mesh.parts]).astype(np.float64),
        colors=np.concatenate([p.colors for p in mesh.parts]).astype(np.float64),
        uvs=np.concatenate(uvs).astype(np.float64),
        faces=faces.astype(np.int64),
        face_part=face_part,
        textures=textures,
        corners=corners,
    )


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, repeat-wrapped lookup of a (H, W, 3) texture at (K, 2) uv, row 0 = v 0.

    Matches GL_LINEAR / GL_REPEAT without mipmaps: texel (row j, column i) has its centre at
    uv ((i + 0.5) / W, (j + 0.5) / H).
    """
    h, w = texture.shape[:2]
    x = np.asarray(uv[:, 0], dtype=np.float64) * w - 0.5
    y = np.asarray(uv[:, 1], dtype=np.float64) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    i0 = np.mod(x0.astype(np.int64), w)
    j0 = np.mod(y0.astype(np.int64), h)
    i1 = np.mod(i0 + 1, w)
    j1 = np.mod(j0 + 1, h)
    t = texture.astype(np.float64, copy=False)
    top = t[j0, i0] * (1 - fx) + t[j0, i1] * fx
    bot = t[j1, i0] * (1 - fx) + t[j1, i1] * fx
    return top * (1 - fy) + bot * fy


def spot_factor(light: Light, omega: np.ndarray) -> np.ndarray:
    """S of docs/SCENE.md §2 (glTF KHR_lights_punctual): t² with t the clamped cone blend."""
    if light.type != "spot":
        return np.ones(len(omega))
    axis = np.asarray(light.direction, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    cos_alpha = -(omega @ axis)
    cos_outer = np.cos(np.radians(light.outer_cone_deg))
    cos_inner = np.cos(np.radians(light.inner_cone_deg))
    denom = max(cos_inner - cos_outer, 1e-12)  # equal cones: a hard edge
    t = np.clip((cos_alpha - cos_outer) / denom, 0.0, 1.0)
    return t * t


def range_window(light: Light, dist: np.ndarray) -> np.ndarray:
    """R of docs/SCENE.md §2: 1 for range 0, else clamp(1 − (d/range)⁴, 0, 1)²."""
    if light.range <= 0:
        return np.ones(len(dist))
    return np.clip(1.0 - (dist / light.range) ** 4, 0.0, 1.0) ** 2


def _unit_rows(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    ok = n[:, 0] > 1e-300
    out = fallback.copy()
    out[ok] = v[ok] / n[ok]
    return out


class TruthRenderer:
    """Ray-cast reference images of docs/SCENE.md §2 (CPU, Embree).

    Keeps the per-mesh attribute arrays between renders (keyed by the mesh's content hash);
    the Embree scene is rebuilt in world space for every render, since placements change
    every frame and transforming vertices is cheap next to tracing.
    """

    def __init__(self, cache_size: int = 64) -> None:
        self._cache: dict[str, _ObjectData] = {}
        self._cache_size = cache_size
        self._checks = SceneChecks()
        """Values set in code that no image can be drawn from refused (``core.scene``)."""

    # -- public -----------------------------------------------------------------------------

    def render(
        self, scene: Scene, width: int, height: int, *, outputs: tuple[str, ...] = ("color",)
    ) -> np.ndarray:
        """The linear float32 (H, W, 3) image of §2, row 0 at the top (before clamp/encode).

        ``outputs`` names the one buffer to return (default the colour); use
        ``render_buffers`` for several at once.
        """
        if len(outputs) != 1:
            raise ValueError("render returns one buffer; use render_buffers for several")
        return self.render_buffers(scene, width, height, outputs=outputs)[outputs[0]]

    def render_buffers(
        self,
        scene: Scene,
        width: int,
        height: int,
        *,
        outputs: tuple[str, ...] | None = None,
    ) -> dict[str, np.ndarray]:
        """Every buffer of the exact render (or those named in ``outputs``).

        - ``color`` (H, W, 3) float32 linear, ``background`` where nothing is hit.
        - ``depth`` (H, W) float32, distance along the (unit) eye ray; inf on a miss.
        - ``object`` (H, W) int32 index into ``scene.objects``; -1 on a miss.
        - ``part`` (H, W) int32 index into that object's ``ObjectMesh.parts``; -1 on a miss.
        - ``position`` (H, W, 3) float32 world hit point; NaN on a miss.
        - ``normal`` (H, W, 3) float32 shading normal turned toward the eye; NaN on a miss.
        - ``albedo`` (H, W, 3) float32 a(p); 0 on a miss.
        - ``shadow`` (L, H, W) float32 per light (order of ``scene.lights``): V, 1 = the
          light is visible, 0 = shadowed; NaN on a miss.
        - ``diffuse`` (L, H, W) float32 per light: V·S·R·max(0, n·ω)/d² (no albedo, no light
          colour or intensity); 0 on a miss. So ``color = albedo ⊙ (ambient.color ·
          ambient.intensity + Σ_l light.color · light.intensity · diffuse[l])`` on hits.
        """
        wanted = BUFFER_NAMES if outputs is None else tuple(outputs)
        for name in wanted:
            if name not in BUFFER_NAMES:
                raise ValueError(f"unknown truth buffer {name!r} (known: {BUFFER_NAMES})")
        self._checks.check(scene)
        world = self._world(scene)
        origins, dirs = pixel_rays(scene.camera, width, height)
        origins = origins.reshape(-1, 3)
        dirs = dirs.reshape(-1, 3)
        n_pix = width * height
        n_lights = len(scene.lights)
        buf = {
            "color": np.empty((n_pix, 3), np.float32),
            "depth": np.full(n_pix, np.inf, np.float32),
            "object": np.full(n_pix, -1, np.int32),
            "part": np.full(n_pix, -1, np.int32),
            "position": np.full((n_pix, 3), np.nan, np.float32),
            "normal": np.full((n_pix, 3), np.nan, np.float32),
            "albedo": np.zeros((n_pix, 3), np.float32),
            "shadow": np.full((n_lights, n_pix), np.nan, np.float32),
            "diffuse": np.zeros((n_lights, n_pix), np.float32),
        }
        buf["color"][:] = np.asarray(scene.background, dtype=np.float32)
        for start in range(0, n_pix, _CHUNK):
            sl = slice(start, min(start + _CHUNK, n_pix))
            self._shade_chunk(scene, world, origins[sl], dirs[sl], sl, buf)
        shapes = {
            "color": (height, width, 3),
            "depth": (height, width),
            "object": (height, width),
            "part": (height, width),
            "position": (height, width, 3),
            "normal": (height, width, 3),
            "albedo": (height, width, 3),
            "shadow": (n_lights, height, width),
            "diffuse": (n_lights, height, width),
        }
        return {k: buf[k].reshape(shapes[k]) for k in wanted}

    # -- internals --------------------------------------------------------------------------

    def _data(self, mesh: ObjectMesh) -> _ObjectData:
        key = mesh.content_hash
        data = self._cache.get(key)
        if data is None:
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            data = self._cache[key] = _object_data(mesh)
        return data

    def _world(self, scene: Scene) -> dict:
        """All objects placed in world space, merged, and one Embree scene over them."""
        vs, ns, fs, face_obj, datas, diags = [], [], [], [], [], []
        base = 0
        for i, obj in enumerate(scene.objects):
            data = self._data(load_object_mesh(obj))
            m = obj.model_matrix()
            m3 = m[:3, :3]
            vs.append(data.positions @ m3.T + m[:3, 3])
            ns.append(data.normals @ np.linalg.inv(m3))  # inverse-transpose, row vectors
            fs.append(data.faces + base)
            face_obj.append(np.full(len(data.faces), i, np.int32))
            corners = data.corners @ m3.T + m[:3, 3]
            diags.append(float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))))
            datas.append(data)
            base += len(data.positions)
        world: dict = {"datas": datas, "diag": np.asarray(diags, np.float64), "embree": None}
        if not datas:
            return world
        world["v"] = np.concatenate(vs)
        world["n"] = np.concatenate(ns)
        world["f"] = np.concatenate(fs)
        world["face_obj"] = np.concatenate(face_obj)
        world["face_base"] = np.cumsum([0] + [len(d.faces) for d in datas])[:-1]
        world["vert_base"] = np.cumsum([0] + [len(d.positions) for d in datas])[:-1]
        embree = rtcs.EmbreeScene()
        TriangleMesh(
            embree,
            np.ascontiguousarray(world["v"], dtype=np.float32),
            np.ascontiguousarray(world["f"], dtype=np.int32),
        )
        world["embree"] = embree
        return world

    def _shade_chunk(self, scene, world, o, d, sl, buf) -> None:
        embree = world["embree"]
        if embree is None:
            return
        hit = embree.run(
            np.ascontiguousarray(o, dtype=np.float32),
            np.ascontiguousarray(d, dtype=np.float32),
            output=1,
        )
        prim = hit["primID"].astype(np.int64)
        idx = np.nonzero(prim >= 0)[0]
        if len(idx) == 0:
            return
        prim = prim[idx]
        o, d = o[idx], d[idx]
        tri = world["f"][prim]
        v0, v1, v2 = (world["v"][tri[:, k]] for k in range(3))

        # Float64 Möller–Trumbore against the triangle Embree found (exact at any scale).
        e1, e2 = v1 - v0, v2 - v0
        pvec = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pvec)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - v0
        b1 = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        b2 = np.einsum("ij,ij->i", d, qvec) * inv
        t = np.einsum("ij,ij->i", e2, qvec) * inv
        emb_t = hit["tfar"][idx].astype(np.float64)
        b1 = np.where(ok, b1, hit["u"][idx])
        b2 = np.where(ok, b2, hit["v"][idx])
        t = np.where(ok, t, emb_t)
        # Barycentrics of a hit on an edge can leave [0, 1] by rounding: clamp for attributes.
        b1 = np.clip(b1, 0.0, 1.0)
        b2 = np.clip(b2, 0.0, 1.0 - b1)
        b0 = 1.0 - b1 - b2
        p = o + t[:, None] * d

        # Two-sided normals: n_g toward the eye, the shading normal to the same side.
        ng = _unit_rows(np.cross(e1, e2), -d)
        ng = np.where((np.einsum("ij,ij->i", ng, d) > 0)[:, None], -ng, ng)
        nw = world["n"]
        ns = b0[:, None] * nw[tri[:, 0]] + b1[:, None] * nw[tri[:, 1]] + b2[:, None] * nw[tri[:, 2]]
        ns = _unit_rows(ns, ng)
        ns = np.where((np.einsum("ij,ij->i", ns, ng) < 0)[:, None], -ns, ns)

        # Albedo: interpolated colours × texture(uv), per object and part.
        obj_i = world["face_obj"][prim]
        albedo = np.empty((len(idx), 3))
        part_i = np.empty(len(idx), np.int32)
        for k, data in enumerate(world["datas"]):
            sel = np.nonzero(obj_i == k)[0]
            if len(sel) == 0:
                continue
            lf = prim[sel] - world["face_base"][k]
            ltri = data.faces[lf]
            w = np.stack([b0[sel], b1[sel], b2[sel]], axis=1)[:, :, None]
            col = (data.colors[ltri] * w).sum(axis=1)
            parts = data.face_part[lf]
            part_i[sel] = parts
            for pi, tex in enumerate(data.textures):
                if tex is None:
                    continue
                psel = np.nonzero(parts == pi)[0]
                if len(psel) == 0:
                    continue
                uv = (data.uvs[ltri[psel]] * w[psel]).sum(axis=1)
                col[psel] *= sample_texture(tex, uv)
            albedo[sel] = col

        amb = np.asarray(scene.ambient.color, np.float64) * float(scene.ambient.intensity)
        color = albedo * amb
        offset = SHADOW_OFFSET_OBJECT * world["diag"][obj_i] + SHADOW_OFFSET_COORD * np.abs(p).max(axis=1)
        for li, light in enumerate(scene.lights):
            lpos = np.asarray(light.position, np.float64)
            to = lpos - p
            dist = np.linalg.norm(to, axis=1)
            valid = dist > 0
            omega = to / np.where(valid, dist, 1.0)[:, None]
            ndotl = np.maximum(0.0, np.einsum("ij,ij->i", ns, omega))
            s = spot_factor(light, omega)
            r = range_window(light, dist)
            vis = self._visibility(embree, p, ng, omega, lpos, offset)
            with np.errstate(divide="ignore", invalid="ignore"):
                geo = np.where(valid, vis * s * r * ndotl / np.where(valid, dist, 1.0) ** 2, 0.0)
            lc = np.asarray(light.color, np.float64) * float(light.intensity)
            color += albedo * lc * geo[:, None]
            gi = np.arange(sl.start, sl.stop)[idx]
            buf["shadow"][li, gi] = vis
            buf["diffuse"][li, gi] = geo

        gi = np.arange(sl.start, sl.stop)[idx]
        buf["color"][gi] = color
        buf["depth"][gi] = t
        buf["object"][gi] = obj_i
        buf["part"][gi] = part_i
        buf["position"][gi] = p
        buf["normal"][gi] = ns
        buf["albedo"][gi] = albedo

    @staticmethod
    def _visibility(embree, p, ng, omega, lpos, offset) -> np.ndarray:
        """V of §2: 1 where the segment from p to the light meets no geometry."""
        side = np.where(np.einsum("ij,ij->i", ng, omega) >= 0, 1.0, -1.0)
        start = p + (ng * (side * offset)[:, None])
        to = lpos - start
        dist = np.linalg.norm(to, axis=1)
        good = dist > 0
        dirs = to / np.where(good, dist, 1.0)[:, None]
        occl = embree.run(
            np.ascontiguousarray(start, dtype=np.float32),
            np.ascontiguousarray(dirs, dtype=np.float32),
            query="OCCLUDED",
            dists=np.ascontiguousarray(dist * (1.0 - SHADOW_END_EPS), dtype=np.float32),
        )
        return np.where(good & (occl == -1), 1.0, 0.0)
