"""Hard cases of ALGORITHM.md §7 against the exact renderer (issue: numerical stability on hard
cases, and bad input), cases 1-9. Case 10 is tests/test_degenerate_meshes.py, case 11
tests/test_fuzz.py; docs/HARD_CASES.md lists every case with its scene, bound and figure.

Every test renders small images (160x120) of small bakes (uv 8, st 48, supersample 2 unless a
case says why it needs more) with the light-field renderer and with the exact one, and prints
the figure it checks. Definitions used throughout:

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

from lightslab.bake import slab as S
from lightslab.bake.baker import bake_object
from lightslab.bake.geometry import look_at, pixel_rays, quat_to_matrix
from lightslab.bake.mesh import load_object_mesh
from lightslab.bake.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene
from lightslab.viewer.lightfield import MAX_LIGHTS, MAX_OBJECTS, LightFieldOptions, LightFieldRenderer
from lightslab.viewer.metrics import compare, shadow_agreement, to_display
from lightslab.viewer.truth import TruthRenderer

W, H = 160, 120
SHADOW_AGREEMENT = 0.97
"""The renderer issue's bound on per-light shadow masks (tests/test_lightfield.py)."""


# --------------------------------------------------------------------------- helpers


_RENDERERS: dict[tuple, LightFieldRenderer] = {}
"""Light-field renderers by the fields they hold: building one uploads (and re-encodes) every
field, so the tests of this module share them (any scene of those objects renders)."""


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


def fields_of(bake, scene: Scene, **kw) -> dict:
    return {o.name: bake(o, **kw) for o in scene.objects}


def _renderer(ctx, fields: dict) -> LightFieldRenderer:
    key = tuple(sorted((n, f.mesh_hash, f.uv, f.st, f.supersample) for n, f in fields.items()))
    r = _RENDERERS.get(key)
    if r is None:
        r = _RENDERERS[key] = LightFieldRenderer(ctx, fields)
    return r


def lf_buffers(ctx, fields, scene: Scene, options: LightFieldOptions | None = None, depth: bool = True):
    """The light field's color, object and shadow buffers, and (depth=True) the distance from
    the camera to the surface of each pixel (inf where nothing), from the "depth" debug output
    (distance / (2 |position - target|), see LightFieldRenderer.render_to)."""
    r = _renderer(ctx, fields)
    r.options = options or LightFieldOptions()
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


def lf_image(ctx, fields, scene: Scene, options: LightFieldOptions | None = None) -> np.ndarray:
    r = _renderer(ctx, fields)
    r.options = options or LightFieldOptions()
    return r.render(scene, W, H)


def exact(scene: Scene) -> dict[str, np.ndarray]:
    return TruthRenderer().render_buffers(scene, W, H)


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
    from lightslab.bake.scene_load import find_assets_dir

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
    """tests/test_lightfield.py's small scene with its key light only: a ball on a 3x3 floor."""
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


def test_silhouettes_no_floating_pixels_and_exact_depth(gl_clean, bake):
    """A sphere and the knot in front of a floor 6 units below: pixels the exact image does not
    explain (mid-air points, halos) <= 0.1% of the image; off the silhouette ring, the depth
    of every pixel within one texel footprint of the exact depth.

    The knot needs st 128 (3x the default): a one-pixel ring presumes texels no larger than a
    pixel, and at st 48 a knot texel spans 2.4 pixels of this image, so its self-occlusion
    edges (placed within a texel) reach 2 pixels past the ring (measured: 6 pixels at 2.2
    footprints). Holes next to those edges are printed, not bounded (docs/HARD_CASES.md)."""
    scene = silhouette_scene()
    fields = fields_of(bake, scene)
    fields["knot"] = bake(scene.objects[1], st=128)
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene)
    floating = floating_pixels(tb, lb, scene, fields)
    frac = floating.sum() / floating.size
    ring = silhouette_ring(tb)
    same = (tb["object"] >= 0) & (tb["object"] == lb["object"]) & ~ring
    with np.errstate(invalid="ignore"):  # inf - inf where neither sees anything
        err = np.abs(lb["depth"] - tb["depth"])
    print(f"silhouettes: floating/halo pixels {floating.sum()} = {100 * frac:.3f}% of the image; "
          f"holes {holes(tb, lb).sum()}")  # fmt: skip
    worst = []
    for i, o in enumerate(scene.objects):
        sel = same & (tb["object"] == i)
        fp = footprint(fields[o.name], o)
        e = err[sel]
        worst.append((o.name, float(e.max()) / fp, int(np.count_nonzero(e > fp)), int(sel.sum())))
        print(f"  {o.name}: depth error off the ring max {e.max():.4f} = {e.max() / fp:.2f} texel "
              f"footprints ({fp:.4f}), {worst[-1][2]} of {sel.sum()} px beyond one")  # fmt: skip
    assert frac <= 0.001, f"{floating.sum()} floating pixels"
    for name, ratio, n_bad, _ in worst:
        assert n_bad == 0, (
            f"{name}: {n_bad} pixels off the ring with depth error > 1 footprint (max {ratio:.2f})"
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


def test_slab_seams_orbit(gl_clean, bake):
    """The knot seen from the 8 directions (±1, ±1, ±1): each view holds the corner where three
    slabs meet, so the orbit crosses all 12 slab boundaries. No holes inside the exact coverage;
    mean error at seam pixels (off the silhouette ring) <= 2x the mean over the object.

    Needs uv 16 (bake 4x the default): at uv 8 the depth-corrected lookup loses pixels next to
    the knot's self-occlusion edges (docs/HARD_CASES.md, case 2), which are not seams."""
    knot = knot_object()
    fields = {"knot": bake(knot, uv=16, st=48)}
    rows = []
    for corner in [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)]:
        eye = np.asarray(corner, dtype=np.float64) / math.sqrt(3.0) * 1.7
        scene = Scene(camera=Camera(position=tuple(eye), target=(0.0, 0.0, 0.0), fov_y_deg=40.0),
                      ambient=Ambient(intensity=0.2), objects=[knot],
                      lights=[Light("key", position=tuple(eye * 2 + [1.0, 2.0, 0.5]), intensity=20.0)])  # fmt: skip
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
        seam = _seams(scene, knot)
        both = (tb["object"] >= 0) & (lb["object"] >= 0) & ~silhouette_ring(tb)
        err = np.abs(to_display(tb["color"]) - to_display(lb["color"])).mean(axis=-1)
        at_seam = both & seam
        ratio = float(err[at_seam].mean() / err[both].mean())
        n_holes = int(holes(tb, lb).sum())
        rows.append((corner, n_holes, ratio, int(at_seam.sum())))
        print(f"seams {corner}: holes {n_holes}, seam error {err[at_seam].mean():.4f} over {at_seam.sum()} px, "
              f"object mean {err[both].mean():.4f}: ratio {ratio:.2f}")  # fmt: skip
    for corner, n_holes, ratio, n_seam in rows:
        assert n_seam > 50, f"{corner}: the view holds no seam"
        assert n_holes == 0, f"{corner}: {n_holes} holes inside the exact coverage"
        assert ratio <= 2.0, f"{corner}: seam error {ratio:.2f}x the image mean"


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


@pytest.mark.parametrize("case", list(LIGHT_CASES), ids=list(LIGHT_CASES))
def test_light_positions(gl_clean, bake, case):
    """Each hard light position: no NaN or Inf, no negative light (colour and direct light
    >= 0), shadow masks agreeing with the exact ones on >= 97% of the pixels that face the
    light (metrics.shadow_agreement).

    Baked at the renderer issue's resolutions (uv 16, st 64), where its 97% bound was set:
    with low lights the shadow edges stretch over the floor, and at uv 8 / st 48 the light
    behind the ball reaches only 96.9% (98.9% at 16 / 64) from edge placement alone."""
    pos, intensity = LIGHT_CASES[case]
    scene = small_scene()
    scene.lights = [Light("l", position=tuple(float(x) for x in pos), intensity=intensity)]
    fields = fields_of(bake, scene, uv=16, st=64)
    tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
    direct = lf_image(gl_clean, fields, scene, LightFieldOptions(debug="diffuse"))
    color = lb["color"]
    agree, n = agreement(tb, lb, scene)
    print(f"light {case}: finite {bool(np.isfinite(color).all())}, min colour {color.min():.3g}, "
          f"min direct {direct.min():.3g}, shadow agreement {100 * agree:.2f}% of {n} px")  # fmt: skip
    assert np.isfinite(color).all() and np.isfinite(direct).all()
    assert color.min() >= 0.0 and direct.min() >= 0.0
    assert agree >= SHADOW_AGREEMENT, f"{case}: shadow agreement {agree:.4f} < {SHADOW_AGREEMENT}"


def test_pairs_drawn_without_the_reverse_lookup_render_the_same(gl_clean, bake, monkeypatch):
    """Pairs whose light is far outside the occluder's box are drawn by the occlusion program
    without the lookup from P's end (lightfield._near_light): every hard light position, and a
    light above the ball, renders bit for bit as when every pair takes the full program; a
    light 2 cm above the ball needs that lookup (without it 4,848 pixels change)."""
    import lightslab.viewer.lightfield as lf

    scene = small_scene()
    fields = fields_of(bake, scene, uv=16, st=64)
    grazing_top = (0.0, 1.02, 0.0)  # within a texel of the ball's top: the reverse lookup's case
    positions = [p for p, _ in LIGHT_CASES.values()] + [(0.2, 3.0, 0.4), (3.0, 0.5, 0.0), grazing_top]
    drawn_far = 0
    for pos in positions:
        s = scene.copy()
        s.lights = [Light("l", position=tuple(float(x) for x in pos), intensity=8.0)]
        split = lf_image(gl_clean, fields, s)
        stats = _renderer(gl_clean, fields).last_stats
        drawn_far += stats["shadow_volumes"] - stats["near_volumes"]
        with monkeypatch.context() as m:
            m.setattr(lf, "_near_light", lambda light, inverse, *a: np.ones(len(inverse), dtype=bool))
            full = lf_image(gl_clean, fields, s)
        assert np.array_equal(split, full), f"light at {pos}: the split changed the image"
        if pos == grazing_top:
            with monkeypatch.context() as m:
                m.setattr(lf, "_near_light", lambda light, inverse, *a: np.zeros(len(inverse), dtype=bool))
                assert not np.array_equal(lf_image(gl_clean, fields, s), split), (
                    "the case needs no reverse lookup"
                )
    assert drawn_far > 0, "no pair was drawn by the program without the reverse lookup"


# --------------------------------------------------------------------------- 4. acne and leaks

_BIG_FLOOR = ((30.0, 0.2, 30.0), (0.0, -0.1, 0.0))


def test_no_acne_on_a_large_floor_under_grazing_light(gl_clean, bake):
    """A 30 x 0.2 x 30 floor alone under four grazing lights (cos down to 0.008): every pixel
    is lit in the exact image; wrongly shadowed ones <= 0.5% of the lit pixels."""
    floor = box("floor", *_BIG_FLOOR, albedo=(0.7, 0.7, 0.7))
    fields = {"floor": bake(floor)}
    worst = 0.0
    for pos in [(12.0, 0.8, 3.0), (8.0, 0.4, 2.0), (6.0, 1.5, 0.0), (20.0, 0.3, 5.0)]:
        d2 = float(np.dot(pos, pos))
        scene = Scene(camera=Camera(position=(0.0, 3.0, 6.0), target=(0.0, 0.0, 0.0)),
                      ambient=Ambient(intensity=0.1), objects=[floor],
                      lights=[Light("g", position=pos, intensity=d2)])  # fmt: skip
        tb, lb = exact(scene), lf_buffers(gl_clean, fields, scene, depth=False)
        cos = cos_to_light(tb, pos)
        lit = (tb["object"] == 0) & (lb["object"] == 0) & (tb["shadow"][0] > 0.5) & (cos > 0)
        wrong = lit & (lb["shadow"][0] < 0.5)
        frac = wrong.sum() / max(lit.sum(), 1)
        worst = max(worst, frac)
        print(f"acne, light {pos}: cos {cos[lit].min():.4f}..{cos[lit].max():.4f}, wrongly shadowed "
              f"{wrong.sum()} of {lit.sum()} lit px = {100 * frac:.3f}%")  # fmt: skip
        assert lit.sum() > 0.5 * W * H
    assert worst <= 0.005


def test_thin_plate_no_leaks_no_acne(gl_clean, bake):
    """A 1 x 0.005 x 1 plate (0.5% of its size) 0.6 above the large floor, lit from above and
    from low angles: floor pixels in the exact umbra that the light field lights <= 0.5% of the
    umbra (the umbra shrunk by one occluder texel footprint projected onto the floor: a shadow
    edge moved by less than a texel is no leak), and wrongly shadowed pixels on the lit top of
    the plate <= 0.5%.

    The plate needs uv 16: seen by a low light, a thin plate's outline changes faster across
    the 16 degrees between uv 8 camera-plane samples than the depth-corrected lookup follows,
    and the shadow of its far corner lands up to 0.3 units (3.5 projected footprints) off:
    0.75% leaks at uv 8 (any st), none beyond the footprint at uv 16."""
    floor = box("floor", *_BIG_FLOOR, albedo=(0.7, 0.7, 0.7))
    plate = box("plate", (1.0, 0.005, 1.0), (0.0, 0.6, 0.0), albedo=(0.8, 0.6, 0.3))
    fields = {"floor": bake(floor), "plate": bake(plate, uv=16)}
    fp_plate = footprint(fields["plate"], plate)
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
        leak_frac = leak.sum() / max(deep.sum(), 1)
        acne_frac = acne.sum() / max(top.sum(), 1)
        print(f"plate, light {pos}: leaks {leak.sum()} of {deep.sum()} umbra px = {100 * leak_frac:.3f}% "
              f"(all umbra: {np.count_nonzero(umbra & (lb['shadow'][0] > 0.5))} of {umbra.sum()}); "
              f"acne on the top {acne.sum()} of {top.sum()} = {100 * acne_frac:.3f}%")  # fmt: skip
        assert top.sum() > 300
        assert leak_frac <= 0.005
        assert acne_frac <= 0.005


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


@pytest.mark.parametrize("paper", [False, True], ids=["default", "paper"])
def test_dark_albedo(gl_clean, bake, paper):
    """Ball albedo 0.01, floor albedo 0: no NaN anywhere (colour, direct light, the debug
    outputs); the direct light's error equals the bright scene's (<= 1.05x + 0.002): the
    diffuse field does not depend on albedo (D is computed from the normal, not as a 0/0
    ratio); albedo within 0.002 (linear) of exact off the silhouette ring."""
    options = LightFieldOptions.paper() if paper else LightFieldOptions()
    bright = small_scene()
    dark = small_scene()
    dark.objects[0].albedo = (0.01, 0.01, 0.01)
    dark.objects[1].albedo = (0.0, 0.0, 0.0)
    errs = {}
    for name, scene in (("bright", bright), ("dark", dark)):
        fields = fields_of(bake, scene)
        tb = exact(scene)
        errs[name], direct, _ = _direct_error(gl_clean, fields, scene, tb, options)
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
            print(f"dark albedo: colour max {color.max():.4f}, albedo error off the ring {alb_err:.5f}")
            assert alb_err <= 0.002
    print(f"dark albedo ({'paper' if paper else 'default'}): direct-light error bright {errs['bright']:.4f}, "
          f"dark {errs['dark']:.4f}")  # fmt: skip
    assert errs["dark"] <= 1.05 * errs["bright"] + 0.002


# --------------------------------------------------------------------------- 6. camera in a box

CAMERA_CASES = {
    # name: camera -- inside the (padded) box of an object, or the near plane cutting a box
    "inside_ball_box_looking_out": Camera(position=(0.45, 0.95, 0.45), target=(1.0, 0.0, -0.5), near=0.01),
    "inside_ball_box_looking_at_ball": Camera(position=(0.46, 0.96, 0.46), target=(0.0, 0.5, 0.0), near=0.01),
    "inside_floor_box": Camera(position=(1.0, 0.02, 1.2), target=(0.0, 0.4, 0.0), near=0.01),
    "near_plane_cuts_both_boxes": Camera(position=(0.0, 0.5, 0.9), target=(0.0, 0.5, 0.0), near=0.45),
    "near_plane_cuts_both_looking_down": Camera(position=(0.4, 0.9, 1.2), target=(0.0, 0.0, 0.0), near=0.9),
}


@pytest.mark.parametrize("case", list(CAMERA_CASES), ids=list(CAMERA_CASES))
def test_camera_inside_boxes_and_near_plane(gl_clean, bake, case):
    """Camera inside a convex object's box, or a box straddling the near plane: no holes inside
    the exact coverage, wrong objects off the silhouette ring <= 0.1% of the image, FLIP <=
    0.08 (tests/test_lightfield.py's bound for a camera inside the floor's box)."""
    scene = small_scene()
    scene.camera = cam = CAMERA_CASES[case]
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
    assert wrong.sum() <= 0.001 * W * H
    assert m["flip"] <= 0.08


def test_camera_inside_a_shadow_volume(gl_clean, bake, monkeypatch):
    """The camera under a raised ball, inside the ball's shadow volume (whose front faces then
    lie behind it): the pair is drawn full-screen and the shadow masks agree with the exact
    ones on >= 97% of the pixels facing the light. Without the full-screen pair the floor
    shadow around the camera is lost, which the same bound catches."""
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
    import lightslab.viewer.lightfield as lf

    monkeypatch.setattr(lf, "_segment_meets_boxes", lambda a, b, inv, c, h: np.zeros(len(inv), dtype=bool))
    broken, _ = agreement(tb, lf_buffers(gl_clean, fields, scene, depth=False), scene)
    print(f"camera in a shadow volume: full-screen pairs {lb['stats']['fullscreen_volumes']}, "
          f"agreement {100 * agree:.2f}% of {n} px (without the full-screen pair {100 * broken:.2f}%)")  # fmt: skip
    assert lb["stats"]["fullscreen_volumes"] == 1
    assert agree >= SHADOW_AGREEMENT
    assert broken < SHADOW_AGREEMENT, "the scene does not exercise the full-screen pair"


@pytest.mark.xfail(
    strict=True,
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
    """Five views of the elbow: pixels where the light field shows another object than the
    exact image, off the silhouette ring (which includes the curve where the two surfaces
    cross), <= 0.1% of the image; depth within one texel footprint there."""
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
        depth_bad = same & (np.abs(lb["depth"] - tb["depth"]) > fp[np.maximum(tb["object"], 0)])
        print(f"elbow from {eye}: wrong object {wrong.sum()} px ({off.sum()} off the ring = "
              f"{100 * off.sum() / off.size:.3f}%) of {both.sum()}; depth beyond 1 footprint {depth_bad.sum()}")  # fmt: skip
        assert (tb["object"] == 1).sum() > 200 and (tb["object"] == 0).sum() > 200
        assert off.sum() <= 0.001 * W * H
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


def test_scale_invariance(gl_clean, bake):
    """The small scene with both lights scaled by 0.01 and by 100, through the objects' scale
    (same bundle) and through the meshes (new bakes): each image against exact as good as at
    scale 1 (PSNR within 0.2 dB, FLIP within 0.002, shadow agreement >= 97%), and the same
    image as at scale 1 (PSNR >= 50 dB between the two light-field images)."""
    base = small_scene()
    base.lights.append(Light("spot", type="spot", position=(-1.0, 2.0, 1.0), direction=(0.4, -1.0, -0.3),
                             intensity=4.0, color=(0.6, 0.8, 1.0), inner_cone_deg=20.0, outer_cone_deg=35.0))  # fmt: skip
    f1 = fields_of(bake, base)
    tb1, lb1 = exact(base), lf_buffers(gl_clean, f1, base, depth=False)
    m1 = compare(tb1["color"], lb1["color"])
    print(f"scale 1: PSNR {m1['psnr']:.2f} dB, FLIP {m1['flip']:.4f}")
    for k in (0.01, 100.0):
        for in_mesh in (False, True):
            s = scaled(base, k, in_mesh)
            fields = fields_of(bake, s) if in_mesh else f1
            tb, lb = exact(s), lf_buffers(gl_clean, fields, s, depth=False)
            m = compare(tb["color"], lb["color"])
            agree, _ = agreement(tb, lb, s)
            same = compare(lb1["color"], lb["color"])["psnr"]
            how = "meshes" if in_mesh else "placement"
            print(f"scale {k:g} ({how}): PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}, shadow agreement "
                  f"{100 * agree:.2f}%; against the scale-1 light field {same:.1f} dB")  # fmt: skip
            assert m["psnr"] >= m1["psnr"] - 0.2 and m["flip"] <= m1["flip"] + 0.002
            assert agree >= SHADOW_AGREEMENT
            assert same >= 50.0


def test_depth_precision_over_a_large_box(gl_clean, bake):
    """Depth is stored as 16-bit unorm over each slab's box length (not half float): one step
    is 2 h_a / 65535 <= N_st / 65535 of a texel footprint for any box, so no float format is
    needed. Checked on the format and measured on a 200 x 0.5 x 200 floor seen to its far end:
    depth within one texel footprint of exact off the silhouette ring."""
    floor = box("floor", (200.0, 0.5, 200.0), (0.0, -0.25, 0.0), albedo=(0.7, 0.7, 0.7))
    f = bake(floor)
    for k in f.slabs:
        h_a = float(S.slab_depth_half(k, f.box_half))
        step = 2.0 * h_a / 65535.0
        assert step <= f.st / 65535.0 * float(S.texel_footprint(f.box_half, k, f.st))
    assert f.slabs[0].geometry.dtype == np.uint16
    scene = Scene(camera=Camera(position=(0.0, 4.0, 95.0), target=(0.0, 0.0, 60.0), far=500.0),
                  ambient=Ambient(intensity=0.2), objects=[floor],
                  lights=[Light("k", position=(10.0, 30.0, 50.0), intensity=900.0)])  # fmt: skip
    tb, lb = exact(scene), lf_buffers(gl_clean, {"floor": f}, scene)
    fp = footprint(f, floor)
    sel = (tb["object"] == 0) & (lb["object"] == 0) & ~silhouette_ring(tb)
    err = np.abs(lb["depth"] - tb["depth"])[sel]
    print(f"large box: depth error max {err.max():.4f} over {sel.sum()} px (depths "
          f"{tb['depth'][sel].min():.1f}..{tb['depth'][sel].max():.1f}), texel footprint {fp:.3f}, "
          f"depth step {2 * max(f.box_half) / 65535:.5f}")  # fmt: skip
    assert sel.sum() > 0.3 * W * H
    assert err.max() <= fp


# --------------------------------------------------------------------------- 9. lights and objects


def test_maxima_64_objects_16_lights(gl_clean, bake):
    """64 objects (the floor and 63 balls sharing one bake) under 16 lights, the supported
    maxima: finite, FLIP <= 0.06 against exact (the renderer issue's bound), the shadow mask of
    light 15 (the last channel of the last visibility target) agreeing on >= 97%."""
    scene = small_scene()
    b = scene.objects[0]
    scene.objects = [scene.objects[1]] + [
        dataclasses.replace(b, name=f"b{i}", translation=((i % 9 - 4) * 0.32, 0.15, (i // 9 - 3) * 0.4), scale=0.3)
        for i in range(MAX_OBJECTS - 1)
    ]  # fmt: skip
    scene.lights = [Light(f"l{i}", position=(math.cos(i) * 2, 2.0 + 0.1 * i, math.sin(i) * 2), intensity=0.5,
                          color=(1.0, 0.8, 0.6)) for i in range(MAX_LIGHTS)]  # fmt: skip
    shared = bake(b)  # one ObjectFields for every ball: the GPU holds their fields once
    fields = {"floor": bake(scene.objects[0]), **{o.name: shared for o in scene.objects[1:]}}
    tb = exact(scene)
    r = LightFieldRenderer(gl_clean, fields, scene)
    try:
        color = r.render(scene, W, H)
        masks = {}
        for li in (15,):
            r.options = LightFieldOptions(debug="shadow", debug_light=li)
            masks[li] = r.render(scene, W, H)[..., 0]
    finally:
        r.release()
    m = compare(tb["color"], color)
    agrees = {}
    for li, mask in masks.items():
        # compared on every exact pixel facing the light (the exact object map stands in for
        # the light field's: stricter than shadow_agreement's "same object" pixels)
        one = {k: (v[li : li + 1] if k in ("shadow",) else v) for k, v in tb.items()}
        agrees[li], _ = shadow_agreement(one, mask[None], tb["object"], [scene.lights[li].position])
    print(f"64 objects x 16 lights: PSNR {m['psnr']:.2f} dB, FLIP {m['flip']:.4f}, shadow agreement "
          + ", ".join(f"light {li} {100 * a:.2f}%" for li, a in agrees.items()))  # fmt: skip
    assert np.isfinite(color).all() and color.min() >= 0
    assert m["flip"] <= 0.06
    for li, a in agrees.items():
        assert a >= SHADOW_AGREEMENT, f"light {li}: {a:.4f}"


def test_zero_lights_and_zero_intensity(gl_clean, bake):
    """No lights: the ambient image (PSNR >= 28 dB against exact, finite). A light of
    intensity 0 added to the scene changes nothing (identical float images)."""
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
    assert m["psnr"] >= 28.0
    assert diff == 0.0


def test_hdr_light_and_ambient_colours(gl_clean, bake):
    """Light colour (4, 2.5, 1.5) and ambient colour 3: the float output is not clamped -- the
    image is linear in the light colour to 1e-3 (relative) -- and its error against exact is
    the white-light scene's (mean relative error within 1.1x + 0.002)."""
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
    assert lin <= 1e-3
    assert errs["hdr"] <= 1.1 * errs["white"] + 0.002


@pytest.mark.xfail(
    strict=True,
    reason="limitation: the ambient field stores albedo as 8-bit sRGB in [0, 1], so an albedo "
    "above 1 (accepted by the scene loader) is clamped at bake time (docs/HARD_CASES.md, case 9)",
)
def test_albedo_above_one(gl_clean, bake):
    """Albedo (1.6, 1.2, 1.0), which SCENE.md's "linear RGB, >= 0" admits: the light field's
    albedo within 2% of exact off the silhouette ring."""
    scene = small_scene()
    scene.objects[0].albedo = (1.6, 1.2, 1.0)
    fields = fields_of(bake, scene)
    tb = exact(scene)
    albedo = lf_image(gl_clean, fields, scene, LightFieldOptions(debug="ambient"))
    lb = lf_buffers(gl_clean, fields, scene, depth=False)
    sel = (tb["object"] == 0) & (lb["object"] == 0) & ~silhouette_ring(tb)
    rel = float((np.abs(albedo - tb["albedo"]) / np.maximum(tb["albedo"], 1e-6))[sel].max())
    print(f"albedo above 1: largest relative albedo error {rel:.3f} (LF max {albedo[sel].max():.3f})")
    assert rel <= 0.02
