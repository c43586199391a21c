"""Hard cases of docs/METHOD.md §7 against the exact renderer (issue: numerical stability on hard
cases, and bad input), cases 1-9. Case 10 is tests/core/test_degenerate_meshes.py, case 11
tests/cli/test_fuzz.py; docs/HARD_CASES.md lists every case with its scene, bound and figure.

Every test renders small images (160x120) of small bakes (uv 8, st 48, supersample 2 unless a
case says why it needs more) with the light-field renderer and with the exact one, and prints
the figure it checks. Each bound sits a little above the figure measured on llvmpipe (Mesa
renders are deterministic on one Mesa version), and the important ones -- depth with the
depth-corrected lookup, slab seams, shadow agreement, the light's falloff -- have a negative
control: the same measurement on a deliberately broken path (a renderer option, or the
package's shaders with one line changed, ``edited_shaders``) must break the bound.
Definitions used throughout:

- *silhouette ring*: pixels whose 3x3 neighbourhood in the exact image holds another object
  (or the background) or a depth jump of more than 5% of the pixel's depth: one pixel on each
  side of every edge, where a sample through the pixel centre may legitimately land on either
  side.
- *texel footprint* of an object: the larger side of a focal-plane texel of its widest slab
  window, in world units (``slab.texel_footprint`` times the object's scale).
- *holes*: pixels inside the exact coverage (eroded by one pixel) where the light field shows
  nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scenes import ball_on_floor
from scipy import ndimage
from scipy.spatial import cKDTree

from lightslab.bake.baker import bake_object
from lightslab.core import slab as S
from lightslab.core.geometry import look_at, pixel_rays, quat_to_matrix
from lightslab.core.mesh import load_object_mesh
from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.gl.shaders import ShaderCache, ShaderSource, default_source
from lightslab.image.metrics import compare, shadow_agreement, to_display
from lightslab.render import lf_geometry
from lightslab.render.lightfield import MAX_LIGHTS, MAX_OBJECTS, LightFieldOptions, LightFieldRenderer
from lightslab.render.truth import TruthRenderer


def FieldOptions(**kw) -> LightFieldOptions:  # noqa: N802 (reads as the options it makes)
    """Options of the fields alone: these tests measure the fields, so no object is drawn as its
    mesh (render/lf_meshes.py; the fallback for close-ups has tests/render/test_closeups.py)."""
    return LightFieldOptions(**{"mesh_closeups": False, **kw})


def FieldRenderer(ctx, fields, scene=None, options=None) -> LightFieldRenderer:  # noqa: N802
    """A light-field renderer drawing every object from its fields (``FieldOptions``)."""
    return LightFieldRenderer(ctx, fields, scene, options=options or FieldOptions())


W, H = 160, 120


# --------------------------------------------------------------------------- helpers


_RENDERERS: dict[tuple, LightFieldRenderer] = {}
"""Light-field renderers by the fields they hold: building one uploads (and re-encodes) every
field, so the tests of this module share them (any scene of those objects renders)."""
_EXACT: dict[str, dict[str, np.ndarray]] = {}
"""Exact buffers by the scene's repr: a negative control measures the scene of its test."""


@pytest.fixture(scope="module")
def bake(ctx):
    """bake(obj, uv=8, st=48, ss=2) -> ObjectFields, cached per mesh content and resolution, so
    objects that differ only in placement share one bake."""
    cache: dict[tuple, object] = {}

    def get(obj: ObjectDesc, uv: int = 8, st: int = 48, ss: int = 2):
        mesh = load_object_mesh(obj)
        key = (mesh.content_hash, uv, st, ss)
        if key not in cache:
            cache[key] = bake_object(ctx, obj, mesh, uv=uv, st=st, supersample=ss)
        return dataclasses.replace(cache[key], name=obj.name)

    yield get
    for r in _RENDERERS.values():
        r.release()
    _RENDERERS.clear()
    _EXACT.clear()


def fields_of(bake, scene: Scene, **kw) -> dict:
    return {o.name: bake(o, **kw) for o in scene.objects}


def _renderer(ctx, fields: dict) -> LightFieldRenderer:
    key = tuple(sorted((n, f.mesh_hash, f.uv, f.st, f.supersample) for n, f in fields.items()))
    r = _RENDERERS.get(key)
    if r is None:
        r = _RENDERERS[key] = FieldRenderer(ctx, fields)
    return r


def edited_shaders(tmp_path, edits: dict[str, tuple[str, str]]) -> ShaderSource:
    """The package's shaders with ``edits`` (file -> (text, replacement)) applied, for the
    negative controls; each text must occur once in its file, so a control cannot silently
    test the unbroken path when the shader changes."""
    for name, (old, new) in edits.items():
        text = default_source().read(name)
        assert text.count(old) == 1, f"shaders/{name} no longer holds (once) the line to break: {old!r}"
        (tmp_path / name).write_text(text.replace(old, new))
    return ShaderSource(tmp_path, *default_source().roots)


def broken_renderer(ctx, fields: dict, source: ShaderSource) -> LightFieldRenderer:
    """A light-field renderer compiling its programs from ``source`` (``edited_shaders``)."""
    r = FieldRenderer(ctx, fields)
    r.shaders.release()
    r.shaders = ShaderCache(ctx, source)
    return r


def lf_buffers(ctx, fields, scene: Scene, options: LightFieldOptions | None = None, depth: bool = True,
               r: LightFieldRenderer | None = None):  # fmt: skip
    """The light field's color, object and shadow buffers, and (depth=True) the distance from
    the camera to the surface of each pixel (inf where nothing), from the "depth" debug output
    (distance / (2 |position - target|), see LightFieldRenderer.render_to). ``r``: that
    renderer instead of the module's shared one."""
    r = r or _renderer(ctx, fields)
    r.options = options or FieldOptions()
    out = r.render_buffers(scene, W, H)
    if depth:
        r.options = dataclasses.replace(r.options, debug="depth")
        cam = scene.camera
        scale = 2.0 * float(np.linalg.norm(np.subtract(cam.position, cam.target)))
        d = r.render(scene, W, H)[..., 0].astype(np.float64) * scale
        out["depth"] = np.where(out["object"] >= 0, d, np.inf)
    out["stats"] = dict(r.last_stats)
    assert ctx.error == "GL_NO_ERROR"
    return out


def lf_image(ctx, fields, scene: Scene, options: LightFieldOptions | None = None,
             r: LightFieldRenderer | None = None) -> np.ndarray:  # fmt: skip
    r = r or _renderer(ctx, fields)
    r.options = options or FieldOptions()
    return r.render(scene, W, H)


def exact(scene: Scene) -> dict[str, np.ndarray]:
    """The exact renderer's buffers (cached: callers only read them)."""
    key = repr(scene)
    if key not in _EXACT:
        _EXACT[key] = TruthRenderer().render_buffers(scene, W, H)
    return _EXACT[key]


def footprint(fields, obj: ObjectDesc) -> float:
    """World size of one focal-plane texel of the object's widest slab window."""
    return max(float(S.texel_footprint(fields.box_half, k, fields.st)) for k in fields.slabs) * obj.scale


def silhouette_ring(tb: dict[str, np.ndarray], jump: float = 0.05) -> np.ndarray:
    """Pixels with another object or a depth jump > jump * depth in their 3x3 neighbourhood."""
    obj = tb["object"]
    d = np.where(np.isfinite(tb["depth"]), tb["depth"], 1e30)
    pad_o = np.pad(obj, 1, constant_values=-2)
    pad_d = np.pad(d, 1, constant_values=1e30)
    ring = np.zeros(obj.shape, bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            o2 = pad_o[dy : dy + H, dx : dx + W]
            d2 = pad_d[dy : dy + H, dx : dx + W]
            ring |= (o2 != obj) | (np.abs(d2 - d) > jump * np.minimum(d, d2))
    return ring


def floating_pixels(tb, lb, scene: Scene, fields) -> np.ndarray:
    """Light-field pixels that no exact sample nearby explains: the pixel shows object i at
    depth z, but no pixel of its 3x3 neighbourhood in the exact image shows object i within
    one texel footprint of the depth interval seen there (points in mid-air, halos)."""
    lo, ld = lb["object"], lb["depth"]
    fp = np.zeros(len(scene.objects))
    for i, o in enumerate(scene.objects):
        fp[i] = footprint(fields[o.name], o)
    pad_o = np.pad(tb["object"], 1, constant_values=-1)
    pad_d = np.pad(np.where(np.isfinite(tb["depth"]), tb["depth"], np.nan), 1, constant_values=np.nan)
    dmin = np.full(lo.shape, np.inf)
    dmax = np.full(lo.shape, -np.inf)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            same = (pad_o[dy : dy + H, dx : dx + W] == lo) & (lo >= 0)
            d2 = pad_d[dy : dy + H, dx : dx + W]
            dmin = np.where(same, np.fmin(dmin, d2), dmin)
            dmax = np.where(same, np.fmax(dmax, d2), dmax)
    tol = fp[np.maximum(lo, 0)]
    explained = (ld >= dmin - tol) & (ld <= dmax + tol)
    return (lo >= 0) & ~explained


def holes(tb, lb) -> np.ndarray:
    inner = ndimage.binary_erosion(tb["object"] >= 0, np.ones((3, 3), bool))
    return inner & (lb["object"] < 0)


def cos_to_light(tb, pos) -> np.ndarray:
    n = np.nan_to_num(tb["normal"])
    p = np.nan_to_num(tb["position"])
    w = np.asarray(pos, dtype=np.float64) - p
    return np.einsum("hwc,hwc->hw", n, w) / np.maximum(np.linalg.norm(w, axis=-1), 1e-30)


def agreement(tb, lb, scene: Scene) -> tuple[float, int]:
    return shadow_agreement(tb, lb["shadow"], lb["object"], [lt.position for lt in scene.lights])


def knot_object(offset=(0.0, 0.0, 0.0), name: str = "knot") -> ObjectDesc:
    """The shared quadknot (170 units wide) scaled to 0.85 units and centred at ``offset``."""
    path = _assets() / "quadknot.obj"
    probe = ObjectDesc(name, mesh=path)
    centre = load_object_mesh(probe).bounds.mean(axis=0)
    t = np.asarray(offset, dtype=np.float64) - centre * 0.005
    return ObjectDesc(
        name, mesh=path, translation=tuple(float(x) for x in t), scale=0.005, albedo=(0.3, 0.5, 0.8)
    )


def _assets():
    from lightslab.core.scene_load import find_assets_dir

    return find_assets_dir()


def ball(
    translation=(0.0, 0.5, 0.0), radius: float = 0.5, albedo=(0.8, 0.3, 0.2), name: str = "ball"
) -> ObjectDesc:
    return ObjectDesc(name, primitive=Primitive("sphere", {"radius": radius, "subdivisions": 4}),
                      translation=translation, albedo=albedo)  # fmt: skip


def box(name: str, extents, translation, albedo=(0.8, 0.8, 0.8)) -> ObjectDesc:
    return ObjectDesc(name, primitive=Primitive("box", {"extents": [float(e) for e in extents]}),
                      translation=translation, albedo=albedo)  # fmt: skip


def small_scene() -> Scene:
    """tests/render/test_lightfield.py's small scene with its key light only: a ball on a 3x3 floor."""
    return ball_on_floor(spot=False)


# --------------------------------------------------------------------------- 1. silhouettes


def silhouette_scene() -> Scene:
    return Scene(
        camera=Camera(position=(0.0, 1.3, 2.3), target=(0.0, 0.45, 0.0)),
        ambient=Ambient(intensity=0.2),
        objects=[
            ball((-0.55, 0.5, 0.0), radius=0.45),
            knot_object((0.55, 0.5, 0.0)),
            box("floor", (30.0, 0.2, 30.0), (0.0, -6.0, 0.0), albedo=(0.7, 0.7, 0.7)),
        ],
        lights=[Light("key", position=(2.0, 4.0, 3.0), intensity=20.0)],
    )


SILHOUETTE_FLOATING = 20
"""Floating / halo pixels allowed: measured 16 (0.083% of the image) on llvmpipe; bound 1.25x."""
SILHOUETTE_DEPTH = {"ball": 0.40, "knot": 1.0, "floor": 0.0004}
"""Largest depth error off the ring, in texel footprints. Measured on llvmpipe: ball 0.296,
knot 0.922, floor 0.00029 (bounds 1.35x, 1.08x, 1.4x). The knot's is the case's own claim,
one footprint: its render is deterministic, and without the depth-corrected lookup it is 11."""


@pytest.fixture(scope="module")
def silhouette_case(bake):
    """(scene, fields, exact buffers) of the silhouette scene; the knot baked at st 128."""
    scene = silhouette_scene()
    fields = fields_of(bake, scene)
    fields["knot"] = bake(scene.objects[1], st=128)
    return scene, fields, exact(scene)


def silhouette_figures(ctx, case, options: LightFieldOptions) -> tuple[int, int, dict[str, float]]:
    """(floating pixels, holes, {object: largest depth error off the ring in texel footprints}).
    The light field's object and depth maps do not depend on the lights: they are rendered
    without any (no shadow masks to draw, fewer programs to compile)."""
    scene, fields, tb = case
    lb = lf_buffers(ctx, fields, dataclasses.replace(scene, lights=[]), options)
    floating = int(floating_pixels(tb, lb, scene, fields).sum())
    n_holes = int(holes(tb, lb).sum())
    same = (tb["object"] >= 0) & (tb["object"] == lb["object"]) & ~silhouette_ring(tb)
    with np.errstate(invalid="ignore"):  # inf - inf where neither sees anything
        err = np.abs(lb["depth"] - tb["depth"])
    worst = {}
    for i, o in enumerate(scene.objects):
        sel = same & (tb["object"] == i)
        fp = footprint(fields[o.name], o)
        worst[o.name] = float(err[sel].max()) / fp
        print(f"  {o.name}: depth error off the ring max {err[sel].max():.6f} = {worst[o.name]:.5f} texel "
              f"footprints ({fp:.4f}) over {sel.sum()} px")  # fmt: skip
    print(f"silhouettes (depth correction {options.depth_correction}): floating/halo pixels {floating} = "
          f"{100 * floating / (W * H):.3f}% of the image; holes {n_holes}")  # fmt: skip
    return floating, n_holes, worst


def test_silhouettes_no_floating_pixels_and_exact_depth(gl_clean, silhouette_case):
    """A sphere and the knot in front of a floor 6 units below: pixels the exact image does not
    explain (mid-air points, halos) <= SILHOUETTE_FLOATING; off the silhouette ring, the depth
    of every pixel within SILHOUETTE_DEPTH texel footprints of the exact depth (the knot's: one).

    The knot needs st 128 (3x the default): a one-pixel ring presumes texels no larger than a
    pixel, and at st 48 a knot texel spans 2.4 pixels of this image, so its self-occlusion
    edges (placed within a texel) reach 2 pixels past the ring (measured: 6 pixels at 2.2
    footprints). Holes next to those edges are printed, not bounded (docs/HARD_CASES.md)."""
    floating, _, worst = silhouette_figures(gl_clean, silhouette_case, FieldOptions())
    assert floating <= SILHOUETTE_FLOATING, f"{floating} floating pixels"
    for name, ratio in worst.items():
        assert ratio <= SILHOUETTE_DEPTH[name], (
            f"{name}: depth error {ratio:.4f} texel footprints off the ring"
        )


def test_silhouette_bounds_fail_without_depth_correction(gl_clean, silhouette_case):
    """Negative control: the plain quadrilinear lookup (no depth correction) breaks every bound
    of the silhouette test (measured: 248 floating pixels; depth errors ball 0.63, knot 11.2,
    floor 0.71 footprints)."""
    floating, _, worst = silhouette_figures(gl_clean, silhouette_case, FieldOptions(depth_correction=False))
    assert floating > SILHOUETTE_FLOATING
    for name, ratio in worst.items():
        assert ratio > SILHOUETTE_DEPTH[name], (
            f"{name}: {ratio:.4f} footprints within the bound without correction"
        )


# --------------------------------------------------------------------------- 2. slab seams


def _seams(scene: Scene, obj: ObjectDesc) -> np.ndarray:
    """Pixels whose eye ray (in the object's frame) picks another slab than a 4-neighbour's."""
    _, d = pixel_rays(scene.camera, W, H)
    d_obj = d @ quat_to_matrix(np.asarray(obj.rotation))  # R^T d, row vectors
    k = S.slab_of(d_obj)
    seam = np.zeros(k.shape, bool)
    dy, dx = k[1:] != k[:-1], k[:, 1:] != k[:, :-1]
    seam[1:] |= dy
    seam[:-1] |= dy
    seam[:, 1:] |= dx
    seam[:, :-1] |= dx
    return seam


SEAM_RATIO = 2.4
"""Mean error at seam pixels over the object's mean: measured 1.99 in the worst view (1, -1, -1),
0.54-1.79 in the others, on llvmpipe; bound 1.2x the worst."""


def _seam_views():
    """The 8 corner views of the knot (one light each): every slab boundary is seen."""
    knot = knot_object()
    for corner in [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)]:
        eye = np.asarray(corner, dtype=np.float64) / math.sqrt(3.0) * 1.7
        yield corner, Scene(camera=Camera(position=tuple(eye), target=(0.0, 0.0, 0.0), fov_y_deg=40.0),
                            ambient=Ambient(intensity=0.2), objects=[knot],
                            lights=[Light("key", position=tuple(eye * 2 + [1.0, 2.0, 0.5]), intensity=20.0)])  # fmt: skip


def seam_figures(ctx, fields, r: LightFieldRenderer | None = None) -> list[tuple]:
    """(corner, holes, seam-over-mean error ratio, seam pixels) of each corner view."""
    rows = []
    for corner, scene in _seam_views():
        tb, lb = exact(scene), lf_buffers(ctx, fields, scene, depth=False, r=r)
        seam = _seams(scene, scene.objects[0])
        both = (tb["object"] >= 0) & (lb["object"] >= 0) & ~silhouette_ring(tb)
        err = np.abs(to_display(tb["color"]) - to_display(lb["color"])).mean(axis=-1)
        at_seam = both & seam
        ratio = float(err[at_seam].mean() / err[both].mean())
        n_holes = int(holes(tb, lb).sum())
        rows.append((corner, n_holes, ratio, int(at_seam.sum())))
        print(f"seams {corner}: holes {n_holes}, seam error {err[at_seam].mean():.4f} over {at_seam.sum()} px, "
              f"object mean {err[both].mean():.4f}: ratio {ratio:.3f}")  # fmt: skip
    return rows


def test_slab_seams_orbit(gl_clean, bake):
    """The knot seen from the 8 directions (±1, ±1, ±1): each view holds the corner where three
    slabs meet, so the orbit crosses all 12 slab boundaries. No holes inside the exact coverage;
    mean error at seam pixels (off the silhouette ring) <= SEAM_RATIO x the mean over the object.

    Needs uv 16 (bake 4x the default): at uv 8 the depth-corrected lookup loses pixels next to
    the knot's self-occlusion edges (docs/HARD_CASES.md, case 2), which are not seams."""
    fields = {"knot": bake(knot_object(), uv=16, st=48)}
    for corner, n_holes, ratio, n_seam in seam_figures(gl_clean, fields):
        assert n_seam > 50, f"{corner}: the view holds no seam"
        assert n_holes == 0, f"{corner}: {n_holes} holes inside the exact coverage"
        assert ratio <= SEAM_RATIO, f"{corner}: seam error {ratio:.2f}x the image mean"


def test_seam_bound_fails_on_a_synthetic_seam(gl_clean, bake, tmp_path):
    """Negative control: eye rays within about 1 degree of a slab boundary (slope beyond 0.98)
    looked up one focal-plane texel off -- a seam -- break the seam bound (measured: ratio
    2.5-7.7 in every view, and holes in six)."""
    fields = {"knot": bake(knot_object(), uv=16, st=48)}
    old = "    SlabRay r = lf_slab_ray(ob, k, o_obj, d_obj);\n"
    shift = "    if (max(abs(r.slope.x), abs(r.slope.y)) > 0.98) r.st += 2.0 * r.window / float(ob.slab_rec45.w);\n"
    r = broken_renderer(gl_clean, fields, edited_shaders(tmp_path, {"lf_eye.glsl": (old, old + shift)}))
    try:
        rows = seam_figures(gl_clean, fields, r)
    finally:
        r.release()
    assert max(ratio for _, _, ratio, _ in rows) > SEAM_RATIO


# --------------------------------------------------------------------------- 3. lights

_CAMERA = (0.0, 1.5, 3.5)
_FAR = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3]) * 1e6
LIGHT_CASES = {
    # name: (position, intensity) -- intensities keep the irradiance at the ball comparable
    "grazing_floor_height_far": ((40.0, 0.0, 10.0), 8.0 * 41.0**2 / 9.0),
    "grazing_just_above_far": ((40.0, 0.02, 10.0), 8.0 * 41.0**2 / 9.0),
    "behind_the_floor": ((0.3, -1.0, 0.2), 8.0),
    "behind_the_ball": ((0.0, 0.6, -2.0), 8.0),
    "on_the_floor": ((1.0, 0.0, 0.8), 8.0),
    "on_the_ball": ((0.0, 1.0, 0.0), 8.0),
    "inside_the_ball_box": ((0.45, 0.95, 0.45), 8.0),
    "inside_the_floor_box": ((1.0, 0.02, 1.0), 8.0),
    "at_the_camera": (_CAMERA, 8.0),
    "1e6_away": (tuple(float(x) for x in _FAR), 8.0 * 1e12 / 9.0),
}


LIGHT_BOUNDS = {
    # name: (least shadow agreement, largest mean Lambert error (``lambert_error``); None where
    # no pixel is lit in the exact image). Measured on llvmpipe, after each: the disagreeing
    # pixels and the Lambert error.
    "grazing_floor_height_far": (1.0, 0.006),  # 0 of 1554 px; 0.00459
    "grazing_just_above_far": (1.0, 0.006),  # 0 of 1554 px; 0.00455
    "behind_the_floor": (1.0, None),  # 0 of 224 px; no lit pixel
    "behind_the_ball": (0.985, 0.0021),  # 72 of 6358 px (98.87%); 0.00164
    "on_the_floor": (0.976, 0.00045),  # 11 of 607 px (98.19%); 0.00035
    "on_the_ball": (0.9991, None),  # 4 of 6358 px (99.94%); no lit pixel
    "inside_the_ball_box": (0.9969, 0.016),  # 16 of 6883 px (99.77%); 0.01231
    "inside_the_floor_box": (1.0, 0.0002),  # 0 of 1427 px; 0.00015
    "at_the_camera": (1.0, 0.016),  # 0 of 8430 px; 0.01240
    "1e6_away": (0.994, 0.017),  # 37 of 8137 px (99.55%); 0.01284
}
"""The agreement bounds leave about 1.3x the measured disagreeing pixels (none where none
disagree), the Lambert bounds 1.3x the measured error."""


def light_scene(case: str) -> Scene:
    pos, intensity = LIGHT_CASES[case]
    scene = small_scene()
    scene.lights = [Light("l", position=tuple(float(x) for x in pos), intensity=intensity)]
    return scene


def lambert_error(tb, lb, direct: np.ndarray, light: Light) -> tuple[float, int]:
    """(mean error of the Lambert factor, pixels): |direct - I max(0, n.w) / d^2| / (I / d^2),
    docs/SCENE.md §2 for a white light with V = 1 from the exact surface point and normal, over
    pixels both images light, off the silhouette ring, facing the light (cos > 0.05). Divided
    by I / d^2, it is the error of max(0, n.w) whatever the light's distance; a wrong falloff
    shows whole."""
    n, p = np.nan_to_num(tb["normal"]), np.nan_to_num(tb["position"])
    w = np.asarray(light.position, dtype=np.float64) - p
    d2 = np.maximum(np.einsum("hwc,hwc->hw", w, w), 1e-300)
    cos = np.einsum("hwc,hwc->hw", n, w) / np.sqrt(d2)
    sel = (tb["object"] >= 0) & (tb["object"] == lb["object"]) & ~silhouette_ring(tb) & (cos > 0.05)
    sel &= (tb["shadow"][0] > 0.5) & (lb["shadow"][0] > 0.5)
    if not sel.any():
        return math.nan, 0
    err = np.abs(direct[..., 0] * d2 / light.intensity - np.maximum(cos, 0.0))
    return float(err[sel].mean()), int(sel.sum())


@pytest.mark.parametrize("case", list(LIGHT_CASES), ids=list(LIGHT_CASES))
def test_light_positions(gl_clean, bake, case):
    """Each hard light position: no NaN or Inf, no negative light (colour and direct light
    >= 0), shadow masks agreeing with the exact ones (metrics.shadow_agreement) and the direct
    light following docs/SCENE.md §2's falloff (``lambert_error``) within LIGHT_BOUNDS.

    Baked at the renderer issue's resolutions (uv 16, st 64): with low lights the shadow edges
    stretch over the floor, and at uv 8 / st 48 the light behind the ball reaches only 96.9%
    (98.9% at 16 / 64) from edge placement alone."""
    scene = light_scene(case)
    fields = fields_of(bake, scene, uv=16, st=64)
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
    direct = lf_image(gl_clean, fields, scene, FieldOptions(debug="diffuse"))
    color = lb["color"]
    agree, n = agreement(tb, lb, scene)
    lam, n_lam = lambert_error(tb, lb, direct, scene.lights[0])
    print(f"light {case}: min colour {color.min():.3g}, min direct {direct.min():.3g}, shadow agreement "
          f"{100 * agree:.3f}% of {n} px ({round((1 - agree) * n)} off), Lambert error {lam:.5f} over {n_lam} px")  # fmt: skip
    min_agree, max_lambert = LIGHT_BOUNDS[case]
    assert np.isfinite(color).all() and np.isfinite(direct).all()
    assert color.min() >= 0.0 and direct.min() >= 0.0
    assert agree >= min_agree, f"{case}: shadow agreement {agree:.5f} < {min_agree}"
    if max_lambert is None:
        assert n_lam == 0, f"{case}: {n_lam} lit pixels have no Lambert bound"
    else:
        assert lam <= max_lambert, f"{case}: Lambert error {lam:.5f} > {max_lambert}"


def test_shadow_agreement_bounds_fail_without_cast_shadows(gl_clean, bake):
    """Negative control: with the shadows one object casts on another left out (shadows=1),
    the ball's shadow on the floor is lost and the agreement bounds of the lights behind the
    ball, inside its box and 10^6 away fail (measured 66.66%, 82.25%, 96.29%)."""
    for case in ("behind_the_ball", "inside_the_ball_box", "1e6_away"):
        scene = light_scene(case)
        fields = fields_of(bake, scene, uv=16, st=64)
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
        mask = lf_image(gl_clean, fields, scene, FieldOptions(shadows=1, debug="shadow"))[..., 0]
        agree, n = shadow_agreement(tb, mask[None], lb["object"], [scene.lights[0].position])
        print(f"light {case} without cast shadows: agreement {100 * agree:.2f}% of {n} px")
        assert agree < LIGHT_BOUNDS[case][0], case


def test_falloff_bound_fails_with_a_clamped_distance(gl_clean, bake, tmp_path):
    """Negative control: a falloff that clamps d^2 at 10^8 (lights within 10^4 units unchanged)
    renders the light 10^6 away 10^4 times too bright, which the Lambert bound catches (the
    image is finite and positive: the other checks pass)."""
    scene = light_scene("1e6_away")
    fields = fields_of(bake, scene, uv=16, st=64)
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
    line = "direct += vis * factor * lambert / dist2 * lt.radiance_range.rgb;"
    clamped = line.replace("/ dist2", "/ min(dist2, 1e8)")
    r = broken_renderer(gl_clean, fields, edited_shaders(tmp_path, {"lf_shade.frag": (line, clamped)}))
    try:
        direct = lf_image(gl_clean, fields, scene, FieldOptions(debug="diffuse"), r=r)
    finally:
        r.release()
    lam, n_lam = lambert_error(tb, lb, direct, scene.lights[0])
    print(f"light 1e6_away, d^2 clamped at 1e8: Lambert error {lam:.4g} over {n_lam} px")
    assert np.isfinite(direct).all() and direct.min() >= 0.0
    assert lam > LIGHT_BOUNDS["1e6_away"][1]


def test_pairs_drawn_without_the_reverse_lookup_render_the_same(gl_clean, bake, monkeypatch):
    """Pairs whose light is far outside the occluder's box are drawn without the lookup from
    P's end (their kind 0, lf_geometry.near_light): every hard light position, and a
    light above the ball, renders bit for bit as when every pair takes the full program; a
    light 2 cm above the ball needs that lookup (without it 4,848 pixels change)."""

    scene = small_scene()
    fields = fields_of(bake, scene, uv=16, st=64)
    grazing_top = (0.0, 1.02, 0.0)  # within a texel of the ball's top: the reverse lookup's case
    positions = [p for p, _ in LIGHT_CASES.values()] + [(0.2, 3.0, 0.4), (3.0, 0.5, 0.0), grazing_top]
    drawn_far = 0

    def fresh_image(s: Scene) -> np.ndarray:  # (a renderer keeps each pair's kind while nothing moves)
        r = FieldRenderer(gl_clean, fields)
        try:
            return lf_image(gl_clean, fields, s, r=r)
        finally:
            r.release()

    for pos in positions:
        s = scene.copy()
        s.lights = [Light("l", position=tuple(float(x) for x in pos), intensity=8.0)]
        split = lf_image(gl_clean, fields, s)
        stats = _renderer(gl_clean, fields).last_stats
        drawn_far += stats["shadow_volumes"] - stats["near_volumes"]
        with monkeypatch.context() as m:
            m.setattr(
                lf_geometry,
                "near_light",
                lambda light, inverse, *a, paired: np.ones(len(inverse), dtype=bool),
            )
            full = fresh_image(s)
        assert np.array_equal(split, full), f"light at {pos}: the split changed the image"
        if pos == grazing_top:
            with monkeypatch.context() as m:
                m.setattr(
                    lf_geometry,
                    "near_light",
                    lambda light, inverse, *a, paired: np.zeros(len(inverse), dtype=bool),
                )
                assert not np.array_equal(fresh_image(s), split), "the case needs no reverse lookup"
    assert drawn_far > 0, "no pair was drawn without the reverse lookup"


# --------------------------------------------------------------------------- 4. acne and leaks

_BIG_FLOOR = ((30.0, 0.2, 30.0), (0.0, -0.1, 0.0))


def test_no_acne_on_a_large_floor_under_grazing_light(gl_clean, bake):
    """A 30 x 0.2 x 30 floor alone under four grazing lights (cos down to 0.008): every pixel
    is lit in the exact image; none is wrongly shadowed (measured: none of 17,280 under each
    light on llvmpipe)."""
    floor = box("floor", *_BIG_FLOOR, albedo=(0.7, 0.7, 0.7))
    fields = {"floor": bake(floor)}
    for pos in [(12.0, 0.8, 3.0), (8.0, 0.4, 2.0), (6.0, 1.5, 0.0), (20.0, 0.3, 5.0)]:
        d2 = float(np.dot(pos, pos))
        scene = Scene(camera=Camera(position=(0.0, 3.0, 6.0), target=(0.0, 0.0, 0.0)),
                      ambient=Ambient(intensity=0.1), objects=[floor],
                      lights=[Light("g", position=pos, intensity=d2)])  # fmt: skip
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
        cos = cos_to_light(tb, pos)
        lit = (tb["object"] == 0) & (lb["object"] == 0) & (tb["shadow"][0] > 0.5) & (cos > 0)
        wrong = lit & (lb["shadow"][0] < 0.5)
        print(f"acne, light {pos}: cos {cos[lit].min():.4f}..{cos[lit].max():.4f}, wrongly shadowed "
              f"{wrong.sum()} of {lit.sum()} lit px")  # fmt: skip
        assert lit.sum() > 0.5 * W * H
        assert wrong.sum() == 0, f"light {pos}: {wrong.sum()} wrongly shadowed pixels"


def test_thin_plate_no_leaks_no_acne(gl_clean, bake):
    """A 1 x 0.005 x 1 plate (0.5% of its size) 0.6 above the large floor, lit from above and
    from low angles: no floor pixel in the exact umbra that the light field lights (the umbra
    shrunk by one occluder texel footprint projected onto the floor: a shadow edge moved by
    less than a texel is no leak), and no wrongly shadowed pixel on the lit top of the plate
    (measured: none of 2,257 umbra and 1,998 top pixels on llvmpipe).

    The plate needs uv 16: seen by a low light, a thin plate's outline changes faster across
    the 16 degrees between uv 8 camera-plane samples than the depth-corrected lookup follows,
    and the shadow of its far corner lands up to 0.3 units (3.5 projected footprints) off:
    0.75% leaks at uv 8 (any st), none beyond the footprint at uv 16."""
    floor = box("floor", *_BIG_FLOOR, albedo=(0.7, 0.7, 0.7))
    plate = box("plate", (1.0, 0.005, 1.0), (0.0, 0.6, 0.0), albedo=(0.8, 0.6, 0.3))
    fields = {"floor": bake(floor), "plate": bake(plate, uv=16)}
    fp_plate = footprint(fields["plate"], plate)
    n_deep = 0
    for pos in [(0.3, 3.0, 0.2), (2.0, 1.2, 0.5), (4.0, 0.9, 1.0)]:
        scene = Scene(camera=Camera(position=(0.0, 3.0, 3.5), target=(0.0, 0.3, 0.0)),
                      ambient=Ambient(intensity=0.1), objects=[floor, plate],
                      lights=[Light("k", position=pos, intensity=10.0)])  # fmt: skip
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
        cos = cos_to_light(tb, pos)
        same = (tb["object"] >= 0) & (tb["object"] == lb["object"]) & (cos > 0)
        on_floor = same & (tb["object"] == 0)
        umbra = on_floor & (tb["shadow"][0] < 0.5)
        lit_floor = on_floor & (tb["shadow"][0] > 0.5)
        # Distance of each umbra pixel to the nearest lit floor point, against the footprint
        # projected from the plate (at 0.6) to the floor (at 0) along the light ray.
        deep = np.zeros_like(umbra)
        if umbra.any() and lit_floor.any():
            tree = cKDTree(tb["position"][lit_floor])
            dist, _ = tree.query(tb["position"][umbra])
            scale = pos[1] / max(pos[1] - 0.6, 1e-6)
            deep[umbra] = dist > fp_plate * scale
        elif umbra.any():
            deep = umbra
        leak = deep & (lb["shadow"][0] > 0.5)
        top = same & (tb["object"] == 1) & (tb["shadow"][0] > 0.5)
        acne = top & (lb["shadow"][0] < 0.5)
        n_deep += int(deep.sum())
        print(f"plate, light {pos}: leaks {leak.sum()} of {deep.sum()} umbra px "
              f"(all umbra: {np.count_nonzero(umbra & (lb['shadow'][0] > 0.5))} of {umbra.sum()}); "
              f"acne on the top {acne.sum()} of {top.sum()}")  # fmt: skip
        assert top.sum() > 300
        assert leak.sum() == 0, f"light {pos}: {leak.sum()} leaking umbra pixels"
        assert acne.sum() == 0, f"light {pos}: {acne.sum()} wrongly shadowed pixels on the top"
    assert n_deep > 1000, "the views hold too little umbra to look for leaks in"


# --------------------------------------------------------------------------- 5. dark albedo


def _direct_error(ctx, fields, scene, tb, options) -> tuple[float, np.ndarray, np.ndarray]:
    """Mean |sRGB difference| of the direct light (no albedo) against exact, on pixels both see."""
    d = lf_image(ctx, fields, scene, dataclasses.replace(options, debug="diffuse"))
    de = sum(
        np.asarray(lt.color) * lt.intensity * tb["diffuse"][i][..., None] for i, lt in enumerate(scene.lights)
    )
    sel = tb["object"] >= 0
    err = np.abs(to_display(np.clip(de, 0, 1)) - to_display(np.clip(d, 0, 1))).mean(axis=-1)
    return float(err[sel].mean()), d, de


DARK_ALBEDO_ERROR = 7e-6
"""Largest linear albedo error off the ring, dark scene: measured 5.49e-6 on llvmpipe (1.3x)."""


@pytest.mark.parametrize("paper", [False, True], ids=["default", "paper"])
def test_dark_albedo(gl_clean, bake, paper):
    """Ball albedo 0.01, floor albedo 0: no NaN anywhere (colour, direct light, the debug
    outputs); the direct light is the bright scene's, bit for bit, and so is its error against
    exact: the diffuse field does not depend on albedo (D is computed from the normal, not as
    a 0/0 ratio); albedo within DARK_ALBEDO_ERROR (linear) of exact off the silhouette ring."""
    options = LightFieldOptions.paper() if paper else FieldOptions()
    bright = small_scene()
    dark = small_scene()
    dark.objects[0].albedo = (0.01, 0.01, 0.01)
    dark.objects[1].albedo = (0.0, 0.0, 0.0)
    errs, directs = {}, {}
    for name, scene in (("bright", bright), ("dark", dark)):
        fields = fields_of(bake, scene)
        tb = exact(scene)
        errs[name], direct, _ = _direct_error(gl_clean, fields, scene, tb, options)
        directs[name] = direct
        assert np.isfinite(direct).all()
        if name == "dark" and not paper:  # the rest does not depend on the diffuse path
            color = lf_image(gl_clean, fields, scene, options)
            assert np.isfinite(color).all()
            for mode in ("shadow", "depth", "normal"):
                img = lf_image(gl_clean, fields, scene, dataclasses.replace(options, debug=mode))
                assert np.isfinite(img).all(), mode
            albedo = lf_image(gl_clean, fields, scene, dataclasses.replace(options, debug="ambient"))
            lb = lf_buffers(gl_clean, fields, scene, options, depth=False)
            inner = (tb["object"] >= 0) & (tb["object"] == lb["object"]) & ~silhouette_ring(tb)
            alb_err = float(np.abs(albedo - tb["albedo"])[inner].max())
            print(f"dark albedo: colour max {color.max():.4f}, albedo error off the ring {alb_err:.3g}")
            assert alb_err <= DARK_ALBEDO_ERROR
    diff = float(np.abs(directs["dark"] - directs["bright"]).max())
    print(f"dark albedo ({'paper' if paper else 'default'}): direct-light error bright {errs['bright']:.6f}, "
          f"dark {errs['dark']:.6f}; direct light differs by at most {diff:.3g}")  # fmt: skip
    assert diff == 0.0
    assert errs["dark"] == errs["bright"]


# --------------------------------------------------------------------------- 6. camera in a box

CAMERA_CASES = {
    # name: (camera -- inside the (padded) box of an object, or the near plane cutting a box --,
    # largest FLIP: 1.3x the measured on llvmpipe, given after it)
    "inside_ball_box_looking_out": (Camera(position=(0.45, 0.95, 0.45), target=(1.0, 0.0, -0.5), near=0.01),
                                    0.029),  # 0.0221
    "inside_ball_box_looking_at_ball": (Camera(position=(0.46, 0.96, 0.46), target=(0.0, 0.5, 0.0), near=0.01),
                                        0.012),  # 0.0094
    "inside_floor_box": (Camera(position=(1.0, 0.02, 1.2), target=(0.0, 0.4, 0.0), near=0.01), 0.066),  # 0.0505
    "near_plane_cuts_both_boxes": (Camera(position=(0.0, 0.5, 0.9), target=(0.0, 0.5, 0.0), near=0.45),
                                   0.012),  # 0.0094
    "near_plane_cuts_both_looking_down": (Camera(position=(0.4, 0.9, 1.2), target=(0.0, 0.0, 0.0), near=0.9),
                                          0.033),  # 0.0251
}  # fmt: skip


@pytest.mark.parametrize("case", list(CAMERA_CASES), ids=list(CAMERA_CASES))
def test_camera_inside_boxes_and_near_plane(gl_clean, bake, case):
    """Camera inside a convex object's box, or a box straddling the near plane: no holes inside
    the exact coverage, no wrong object off the silhouette ring (measured: none in any case),
    FLIP within the case's bound."""
    scene = small_scene()
    cam, max_flip = CAMERA_CASES[case]
    scene.camera = cam
    fields = fields_of(bake, scene)
    view = look_at(cam.position, cam.target, cam.up)
    for o in scene.objects:  # the scenario is what its name says
        z = _world_corners(fields[o.name], o) @ view[2, :3] + view[2, 3]
        inside = bool(
            np.all(
                np.abs(_object_point(o, cam.position) - fields[o.name].box_center) <= fields[o.name].box_half
            )
        )
        if f"inside_{o.name}_box" in case:
            assert inside
        if "near_plane_cuts" in case:
            assert z.max() > -cam.near > z.min(), f"{o.name}'s box does not cross the near plane"
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
    n_holes = int(holes(tb, lb).sum())
    wrong = (tb["object"] >= 0) & (lb["object"] >= 0) & (tb["object"] != lb["object"]) & ~silhouette_ring(tb)
    m = compare(tb["color"], lb["color"])
    print(f"camera {case}: holes {n_holes} of {(tb['object'] >= 0).sum()} covered px, wrong object "
          f"{wrong.sum()}, PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}")  # fmt: skip
    assert n_holes == 0
    assert wrong.sum() == 0
    assert m["flip"] <= max_flip


def test_camera_inside_a_shadow_volume(gl_clean, bake, monkeypatch):
    """The camera under a raised ball, inside the ball's shadow volume (whose front faces then
    lie behind it): the pair is drawn full-screen and the shadow masks agree with the exact
    ones on >= 98.9% of the pixels facing the light (measured 99.21% on llvmpipe: 1.3x the
    disagreeing pixels). Without the full-screen pair the floor shadow around the camera is
    lost, which the same bound catches (measured 58.4%)."""
    scene = Scene(
        camera=Camera(position=(0.15, 0.35, 0.1), target=(0.5, 0.0, 0.35), near=0.01),
        ambient=Ambient(intensity=0.1),
        objects=[ball((0.0, 1.2, 0.0), radius=0.4), box("floor", (3.0, 0.1, 3.0), (0.0, -0.05, 0.0))],
        lights=[Light("top", position=(0.0, 4.0, 0.0), intensity=16.0)],
    )
    fields = fields_of(bake, scene, uv=16, st=64)
    tb = exact(scene)
    lb = lf_buffers(gl_clean, fields, scene, depth=False)
    agree, n = agreement(tb, lb, scene)

    monkeypatch.setattr(
        lf_geometry, "object_segments_meet_boxes", lambda pa, pb, c, h: np.zeros(len(pa), dtype=bool)
    )
    broken, _ = agreement(tb, lf_buffers(gl_clean, fields, scene, depth=False), scene)
    print(f"camera in a shadow volume: full-screen pairs {lb['stats']['fullscreen_volumes']}, "
          f"agreement {100 * agree:.2f}% of {n} px (without the full-screen pair {100 * broken:.2f}%)")  # fmt: skip
    assert lb["stats"]["fullscreen_volumes"] == 1
    assert agree >= 0.989
    assert broken < 0.989, "the scene does not exercise the full-screen pair"


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="limitation: a light field holds the first surface along each whole line, so from a "
    "camera inside a concave object's box a surface in front of the camera is lost where the "
    "line's first surface lies behind it (docs/HARD_CASES.md, case 6)",
)
def test_camera_inside_the_knot_box(gl_clean, bake):
    """The camera inside the knot's box, outside the tube, looking at a nearby part of it: no
    holes inside the exact coverage."""
    knot = knot_object()
    fields = {"knot": bake(knot)}
    # a point of the knot's box 0.14 from the nearest vertex (outside the tube), found once with
    # a KD-tree over the vertices
    eye = np.array([-32.8, 2.0, -52.1]) * 0.005
    scene = Scene(camera=Camera(position=tuple(eye), target=(0.3, 0.0, -0.6), near=0.01, fov_y_deg=60.0),
                  ambient=Ambient(intensity=0.2), objects=[knot],
                  lights=[Light("k", position=(1.0, 2.0, 1.5), intensity=8.0)])  # fmt: skip
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
    # the part no single-layer field can hold: pixels whose line meets the knot behind the camera
    behind_scene = dataclasses.replace(scene, camera=dataclasses.replace(
        scene.camera, target=tuple(2 * eye - np.asarray(scene.camera.target))))  # fmt: skip
    behind = np.flipud(exact(behind_scene)["object"] >= 0)  # pixel (i, j) looks back as (H-1-i, j)
    h = holes(tb, lb)
    print(f"camera inside the knot's box: holes {h.sum()} of {(tb['object'] >= 0).sum()} covered px; "
          f"{np.count_nonzero(h & behind)} of them where the line meets the knot behind the camera")  # fmt: skip
    assert h.sum() == 0


def _world_corners(f, obj: ObjectDesc) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    m = obj.model_matrix()
    return (f.box_center + signs * f.box_half) @ m[:3, :3].T + m[:3, 3]


def _object_point(obj: ObjectDesc, p) -> np.ndarray:
    m = np.linalg.inv(obj.model_matrix())
    return m[:3, :3] @ np.asarray(p, dtype=np.float64) + m[:3, 3]


# --------------------------------------------------------------------------- 7. interpenetration


def arm_scene(eye) -> Scene:
    """An upper arm (capsule) and a forearm bent by 60 degrees whose upper end sits inside the
    upper arm's lower cap: the forearm crosses the upper arm's box and its surface."""
    th = math.radians(60.0)
    q = (-math.sin(th / 2), 0.0, 0.0, math.cos(th / 2))
    axis = quat_to_matrix(np.asarray(q)) @ np.array([0.0, 1.0, 0.0])
    centre = np.array([0.0, 0.80, 0.0]) - 0.3 * axis
    upper = ObjectDesc(
        "upper_arm",
        primitive=Primitive("capsule", {"radius": 0.1, "height": 0.44}),
        translation=(0.0, 1.0, 0.0),
        albedo=(0.2, 0.35, 0.7),
    )
    fore = ObjectDesc(
        "forearm",
        primitive=Primitive("capsule", {"radius": 0.09, "height": 0.6}),
        translation=tuple(float(x) for x in centre),
        rotation=q,
        albedo=(0.8, 0.62, 0.5),
    )
    return Scene(camera=Camera(position=eye, target=(0.0, 0.75, 0.05), fov_y_deg=40.0),
                 ambient=Ambient(intensity=0.2), objects=[upper, fore],
                 lights=[Light("k", position=(1.0, 2.5, 1.5), intensity=8.0)])  # fmt: skip


def test_interpenetrating_objects_z_order(gl_clean, bake):
    """Five views of the elbow: no pixel where the light field shows another object than the
    exact image off the silhouette ring (which includes the curve where the two surfaces
    cross; measured: none in any view on llvmpipe); depth within one texel footprint there."""
    for eye in [(0.8, 1.0, 0.8), (-1.0, 0.6, 0.2), (0.2, 0.3, 1.1), (0.0, 1.6, 0.4), (0.9, 0.9, -0.5)]:
        scene = arm_scene(eye)
        fields = fields_of(bake, scene)
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene)
        ring = silhouette_ring(tb)
        both = (tb["object"] >= 0) & (lb["object"] >= 0)
        wrong = both & (tb["object"] != lb["object"])
        off = wrong & ~ring
        same = both & ~wrong & ~ring
        fp = np.array([footprint(fields[o.name], o) for o in scene.objects])
        with np.errstate(invalid="ignore"):  # (the background's depths are both infinite)
            depth_bad = same & (np.abs(lb["depth"] - tb["depth"]) > fp[np.maximum(tb["object"], 0)])
        print(f"elbow from {eye}: wrong object {wrong.sum()} px ({off.sum()} off the ring = "
              f"{100 * off.sum() / off.size:.3f}%) of {both.sum()}; depth beyond 1 footprint {depth_bad.sum()}")  # fmt: skip
        assert (tb["object"] == 1).sum() > 200 and (tb["object"] == 0).sum() > 200
        assert off.sum() == 0
        assert depth_bad.sum() == 0


# --------------------------------------------------------------------------- 8. scale


def scaled(scene: Scene, k: float, in_mesh: bool) -> Scene:
    """The scene scaled by k about the origin: camera (with near/far), placements, lights
    (intensity by k^2, range by k, so the image is unchanged). in_mesh: the primitives
    themselves are k times larger (a new bake); else the objects' scale (the same bake)."""
    s = scene.copy()
    c = s.camera
    s.camera = dataclasses.replace(c, position=tuple(np.multiply(c.position, k)), target=tuple(np.multiply(c.target, k)),
                                   near=c.near * k, far=c.far * k)  # fmt: skip
    for o in s.objects:
        o.translation = tuple(float(x) for x in np.multiply(o.translation, k))
        if in_mesh:
            p = dict(o.primitive.params)
            if "radius" in p:
                p["radius"] = float(p["radius"]) * k
            if "extents" in p:
                p["extents"] = [float(e) * k for e in p["extents"]]
            o.primitive = Primitive(o.primitive.type, p)
        else:
            o.scale *= k
    for lt in s.lights:
        lt.position = tuple(float(x) for x in np.multiply(lt.position, k))
        lt.intensity *= k * k
        lt.range *= k
    return s


SCALE_TOLERANCE = {"psnr": 1.2e-4, "flip": 3.4e-7, "agreement": 0.0}
"""Largest change from scale 1 of each figure against exact: measured 8.2e-5 dB, 2.3e-7 and
none (the same pixels agree) on llvmpipe; bounds 1.5x."""
SCALE_SAME_PSNR = 108.0
"""PSNR of a scaled light-field image against the scale-1 one: measured 110.5 dB at the least
on llvmpipe (the bound an rms difference 1.3x the measured)."""


def test_scale_invariance(gl_clean, bake):
    """The small scene with both lights scaled by 0.01 and by 100, through the objects' scale
    (same bundle) and through the meshes (new bakes): each image against exact as good as at
    scale 1 (PSNR and FLIP within SCALE_TOLERANCE of scale 1's, shadow agreement within
    SCALE_TOLERANCE of scale 1's), and the same image as at scale 1 (PSNR >= SCALE_SAME_PSNR
    between the two light-field images)."""
    base = small_scene()
    base.lights.append(Light("spot", type="spot", position=(-1.0, 2.0, 1.0), direction=(0.4, -1.0, -0.3),
                             intensity=4.0, color=(0.6, 0.8, 1.0), inner_cone_deg=20.0, outer_cone_deg=35.0))  # fmt: skip
    f1 = fields_of(bake, base)
    tb1, lb1 = exact(base), lf_buffers(gl_clean, f1, base, depth=False)
    m1 = compare(tb1["color"], lb1["color"])
    agree1, _ = agreement(tb1, lb1, base)
    print(f"scale 1: PSNR {m1['psnr']:.4f} dB, FLIP {m1['flip']:.6f}, shadow agreement {100 * agree1:.4f}%")
    for k in (0.01, 100.0):
        for in_mesh in (False, True):
            s = scaled(base, k, in_mesh)
            fields = fields_of(bake, s) if in_mesh else f1
            tb, lb = exact(s), lf_buffers(gl_clean, fields, s, depth=False)
            m = compare(tb["color"], lb["color"])
            agree, _ = agreement(tb, lb, s)
            same = compare(lb1["color"], lb["color"])["psnr"]
            how = "meshes" if in_mesh else "placement"
            print(f"scale {k:g} ({how}): PSNR {m['psnr']:.4f} dB ({m['psnr'] - m1['psnr']:+.2e}), FLIP "
                  f"{m['flip']:.6f} ({m['flip'] - m1['flip']:+.2e}), shadow agreement {100 * agree:.4f}% "
                  f"({agree - agree1:+.2e}); against the scale-1 light field {same:.1f} dB")  # fmt: skip
            assert abs(m["psnr"] - m1["psnr"]) <= SCALE_TOLERANCE["psnr"]
            assert abs(m["flip"] - m1["flip"]) <= SCALE_TOLERANCE["flip"]
            assert abs(agree - agree1) <= SCALE_TOLERANCE["agreement"]
            assert same >= SCALE_SAME_PSNR


def test_depth_precision_over_a_large_box(gl_clean, bake):
    """Depth is stored as 16-bit unorm over each slab's box length (not half float): one step
    is 2 h_a / 65535, at most N_st / 65535 of a texel footprint for any box, so no float format
    is needed. Measured on a 200 x 0.5 x 200 floor seen to its far end: depth within half a
    texel footprint of exact off the silhouette ring (measured 0.399 on llvmpipe)."""
    floor = box("floor", (200.0, 0.5, 200.0), (0.0, -0.25, 0.0), albedo=(0.7, 0.7, 0.7))
    f = bake(floor)
    assert all(sl.geometry.dtype == np.uint16 for sl in f.slabs.values())
    scene = Scene(camera=Camera(position=(0.0, 4.0, 95.0), target=(0.0, 0.0, 60.0), far=500.0),
                  ambient=Ambient(intensity=0.2), objects=[floor],
                  lights=[Light("k", position=(10.0, 30.0, 50.0), intensity=900.0)])  # fmt: skip
    tb, lb = exact(scene), lf_buffers(gl_clean, {"floor": f}, scene)
    fp = footprint(f, floor)
    sel = (tb["object"] == 0) & (lb["object"] == 0) & ~silhouette_ring(tb)
    err = np.abs(lb["depth"][sel] - tb["depth"][sel])
    print(f"large box: depth error max {err.max():.4f} = {err.max() / fp:.4f} texel footprints ({fp:.3f}) "
          f"over {sel.sum()} px (depths {tb['depth'][sel].min():.1f}..{tb['depth'][sel].max():.1f}), "
          f"depth step {2 * max(f.box_half) / 65535:.5f}")  # fmt: skip
    assert sel.sum() > 0.3 * W * H
    assert err.max() <= 0.5 * fp


# --------------------------------------------------------------------------- 9. lights and objects


def test_maxima_objects_and_lights(gl_clean, bake):
    """MAX_OBJECTS objects (the floor and 1,023 balls sharing one bake) under MAX_LIGHTS (64)
    lights, the renderer's maxima, with the shadows between objects from per-pair volumes and
    from the lights' maps of the fields (the default here: 65,536 pairs): finite, FLIP <=
    0.027 against exact (measured 0.0145 and 0.0152 on llvmpipe), and the last light (the
    last channel of the last visibility target; its map's 256-texel faces) lighting the pixels
    the exact image lights on >= 98.7% (volumes, measured 99.64%) and >= 98.5% (maps, measured
    98.69%; 98.37% with the 128-texel faces of a shared atlas) of those facing it.

    The last light's mask is read from the colour image: its part of the image (this image less the
    one with it at intensity 0, a uniform change) over what docs/SCENE.md §2 gives it unshadowed
    at the exact surface point, which is its visibility."""
    scene = small_scene()
    b = scene.objects[0]
    scene.objects = [scene.objects[1]] + [
        dataclasses.replace(b, name=f"b{i}", translation=((i % 9 - 4) * 0.32, 0.15, (i // 9 - 3) * 0.4), scale=0.3)
        for i in range(MAX_OBJECTS - 1)
    ]  # fmt: skip
    scene.lights = [Light(f"l{i}", position=(math.cos(i) * 2, 2.0 + 0.1 * i, math.sin(i) * 2), intensity=0.5,
                          color=(1.0, 0.8, 0.6)) for i in range(MAX_LIGHTS)]  # fmt: skip
    li = MAX_LIGHTS - 1
    without = scene.copy()
    without.lights[li].intensity = 0.0
    shared = bake(b)  # one ObjectFields for every ball: the GPU holds their fields once
    fields = {"floor": bake(scene.objects[0]), **{o.name: shared for o in scene.objects[1:]}}
    tb = exact(scene)
    lt = scene.lights[li]
    w = np.asarray(lt.position, dtype=np.float64) - np.nan_to_num(tb["position"])
    d2 = np.maximum(np.einsum("hwc,hwc->hw", w, w), 1e-30)
    cos = np.maximum(np.einsum("hwc,hwc->hw", np.nan_to_num(tb["normal"]), w) / np.sqrt(d2), 0.0)
    unshadowed = np.nan_to_num(tb["albedo"]) * np.asarray(lt.color) * (lt.intensity * cos / d2)[..., None]
    one = {k: (v[li : li + 1] if k == "shadow" else v) for k, v in tb.items()}
    for maps, bound in (("off", 0.987), ("auto", 0.985)):
        r = FieldRenderer(gl_clean, fields, scene, dataclasses.replace(FieldOptions(), field_maps=maps))
        try:
            color = r.render(scene, W, H)
            part = color - r.render(without, W, H)
            mapped = r.last_stats["field_map_lights"]
        finally:
            r.release()
        assert mapped == (0 if maps == "off" else MAX_LIGHTS)
        mask = part.sum(axis=-1) / np.maximum(unshadowed.sum(axis=-1), 1e-30)
        m = compare(tb["color"], color)
        # compared on every exact pixel facing the light (the exact object map stands in for the
        # light field's: stricter than shadow_agreement's "same object" pixels)
        agree, n = shadow_agreement(one, mask[None], tb["object"], [lt.position])
        print(f"{len(scene.objects)} objects x {len(scene.lights)} lights, maps {maps}: PSNR {m['psnr']:.2f} dB, "
              f"FLIP {m['flip']:.4f}, light {li} lighting the exact image's pixels on {100 * agree:.3f}% of {n} px")  # fmt: skip
        assert np.isfinite(color).all() and color.min() >= 0
        assert m["flip"] <= 0.027
        assert agree >= bound, f"maps {maps}, light {li}: {agree:.4f}"


def test_zero_lights_and_zero_intensity(gl_clean, bake):
    """No lights: the ambient image (PSNR >= 41.5 dB against exact, finite: measured 43.88 dB on
    llvmpipe, the bound an rms error 1.3x the measured). A light of intensity 0 added to the
    scene changes nothing (identical float images)."""
    scene = small_scene()
    fields = fields_of(bake, scene)
    dark = scene.copy()
    dark.lights = []
    tb, lb = exact(dark), lf_buffers(gl_clean, fields, dark, depth=False)
    m = compare(tb["color"], lb["color"])
    assert lb["shadow"].shape == (0, H, W)
    off = scene.copy()
    off.lights.append(Light("off", position=(0.5, 1.5, 0.5), intensity=0.0))
    a, b = lf_image(gl_clean, fields, scene), lf_image(gl_clean, fields, off)
    diff = float(np.abs(a - b).max())
    print(f"zero lights: PSNR {m['psnr']:.2f} dB, max {lb['color'].max():.4f}; a light of intensity 0 "
          f"changes the image by at most {diff:.2g}")  # fmt: skip
    assert np.isfinite(lb["color"]).all() and np.isfinite(b).all()
    assert m["psnr"] >= 41.5
    assert diff == 0.0


def test_hdr_light_and_ambient_colours(gl_clean, bake):
    """Light colour (4, 2.5, 1.5) and ambient colour 3: the float output is not clamped -- the
    image is linear in the light colour to 1e-7 (relative; measured 7.5e-8 on llvmpipe) -- and
    its error against exact is the white-light scene's (mean relative error within 1.1x + 0.002
    of it: measured 0.0236 against 0.0243, the bound 1.22x the measured)."""
    white = small_scene()
    fields = fields_of(bake, white)
    hdr = white.copy()
    hdr.lights[0].color = (4.0, 2.5, 1.5)
    hdr.ambient.color = (3.0, 3.0, 3.0)
    none = hdr.copy()
    none.lights = []
    img = {
        name: lf_image(gl_clean, fields, s) for name, s in (("white", white), ("hdr", hdr), ("none", none))
    }
    white_ambient = lf_image(gl_clean, fields, dataclasses.replace(white, lights=[]))
    predicted = img["none"] + (img["white"] - white_ambient) * np.asarray(hdr.lights[0].color)
    lin = float(np.abs(img["hdr"] - predicted).max() / img["hdr"].max())
    errs = {}
    for name, s in (("white", white), ("hdr", hdr)):
        t = exact(s)["color"]
        errs[name] = float(np.abs(img[name] - t).mean() / t.mean())
    print(f"HDR: max {img['hdr'].max():.3f} (exact {exact(hdr)['color'].max():.3f}), pixels > 1: "
          f"{100 * (img['hdr'] > 1).any(-1).mean():.1f}%; linearity error {lin:.2e}; mean relative error "
          f"white {errs['white']:.4f}, HDR {errs['hdr']:.4f}")  # fmt: skip
    assert img["hdr"].max() > 3.0 and np.isfinite(img["hdr"]).all()
    assert lin <= 1e-7
    assert errs["hdr"] <= 1.1 * errs["white"] + 0.002


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="limitation: the ambient field stores albedo as 16-bit unorm sRGB in [0, 1], so an albedo "
    "above 1 (accepted by the scene loader) is clamped at bake time (docs/HARD_CASES.md, case 9)",
)
def test_albedo_above_one(gl_clean, bake):
    """Albedo (1.6, 1.2, 1.0), which docs/SCENE.md's "linear RGB, >= 0" admits: the light field's
    albedo within 2% of exact off the silhouette ring."""
    scene = small_scene()
    scene.objects[0].albedo = (1.6, 1.2, 1.0)
    fields = fields_of(bake, scene)
    tb = exact(scene)
    albedo = lf_image(gl_clean, fields, scene, FieldOptions(debug="ambient"))
    lb = lf_buffers(gl_clean, fields, scene, depth=False)
    sel = (tb["object"] == 0) & (lb["object"] == 0) & ~silhouette_ring(tb)
    rel = float((np.abs(albedo - tb["albedo"]) / np.maximum(tb["albedo"], 1e-6))[sel].max())
    print(f"albedo above 1: largest relative albedo error {rel:.3f} (LF max {albedo[sel].max():.3f})")
    assert rel <= 0.02
