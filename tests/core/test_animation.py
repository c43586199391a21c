"""Key-frame animation (docs/SCENE.md §1): linear translation/colour/intensity, slerped rotation,
end keys hold, each property interpolated only among the keys that set it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lightslab.core.animation import animation_duration, scene_at
from lightslab.core.errors import LightslabError
from lightslab.core.scene import AnimationKey, Light, ObjectDesc, Primitive, Scene


def _qy(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg) / 2
    return (0.0, math.sin(a), 0.0, math.cos(a))


def _angle_about_y(q) -> float:
    return math.degrees(2 * math.atan2(q[1], q[3]))


def _scene(keys: list[AnimationKey]) -> Scene:
    return Scene(
        objects=[
            ObjectDesc("box", primitive=Primitive("box", {"extents": (1.0, 1.0, 1.0)})),
            ObjectDesc("still", primitive=Primitive("sphere", {"radius": 1.0}), translation=(5.0, 0, 0)),
        ],
        lights=[Light("lamp", type="spot", position=(0.0, 3.0, 0.0), direction=(0.0, -1.0, 0.0))],
        animation=keys,
    )


def test_linear_translation_and_end_hold() -> None:
    s = _scene(
        [
            AnimationKey("box", 3.0, translation=(3.0, 0.0, 0.0)),  # out of order on purpose
            AnimationKey("box", 1.0, translation=(1.0, 2.0, 0.0)),
        ]
    )
    assert scene_at(s, 2.0).object("box").translation == pytest.approx((2.0, 1.0, 0.0))
    assert scene_at(s, 1.5).object("box").translation == pytest.approx((1.5, 1.5, 0.0))
    assert scene_at(s, 0.0).object("box").translation == (1.0, 2.0, 0.0)  # before first: hold
    assert scene_at(s, -5.0).object("box").translation == (1.0, 2.0, 0.0)
    assert scene_at(s, 9.0).object("box").translation == (3.0, 0.0, 0.0)  # after last: hold
    assert scene_at(s, 2.0).object("still").translation == (5.0, 0, 0)  # no keys: unchanged
    assert s.object("box").translation == (0.0, 0.0, 0.0)  # the input is not modified
    assert animation_duration(s) == 3.0
    assert animation_duration(_scene([])) == 0.0


def test_slerp_constant_angular_speed_and_short_arc() -> None:
    s = _scene([AnimationKey("box", 0.0, rotation=_qy(0)), AnimationKey("box", 1.0, rotation=_qy(90))])
    angles = [_angle_about_y(scene_at(s, t).object("box").rotation) for t in (0.25, 0.5, 0.75)]
    print("slerp angles", angles)
    assert angles == pytest.approx([22.5, 45.0, 67.5], abs=1e-9)
    q = scene_at(s, 0.3).object("box").rotation
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    # the same end orientation written as -q must not take the long way round
    neg = tuple(-c for c in _qy(90))
    s2 = _scene([AnimationKey("box", 0.0, rotation=_qy(0)), AnimationKey("box", 1.0, rotation=neg)])
    q2 = scene_at(s2, 0.5).object("box").rotation
    assert abs(np.dot(q2, _qy(45))) == pytest.approx(1.0, abs=1e-12)  # q and -q: same rotation


def test_properties_interpolate_among_their_own_keys() -> None:
    s = _scene(
        [
            AnimationKey("box", 0.0, translation=(0.0, 0.0, 0.0)),
            AnimationKey("box", 1.0, rotation=_qy(60)),
            AnimationKey("box", 2.0, translation=(2.0, 0.0, 0.0)),
            AnimationKey("box", 3.0, rotation=_qy(120)),
        ]
    )
    at1 = scene_at(s, 1.0).object("box")
    assert at1.translation == pytest.approx((1.0, 0.0, 0.0))  # between keys 0 and 2, not held
    assert _angle_about_y(at1.rotation) == pytest.approx(60.0)
    at0 = scene_at(s, 0.0).object("box")
    assert _angle_about_y(at0.rotation) == pytest.approx(60.0)  # rotation's first key holds
    at25 = scene_at(s, 2.5).object("box")
    assert at25.translation == pytest.approx((2.0, 0.0, 0.0))
    assert _angle_about_y(at25.rotation) == pytest.approx(105.0)


def test_light_keys() -> None:
    s = _scene(
        [
            AnimationKey("lamp", 0.0, translation=(0.0, 3.0, 0.0), color=(1.0, 0.0, 0.0), intensity=2.0),
            AnimationKey("lamp", 2.0, translation=(2.0, 3.0, 0.0), color=(0.0, 0.0, 1.0), intensity=6.0),
            AnimationKey("lamp", 0.0, rotation=(0.0, 0.0, 0.0, 1.0)),
            AnimationKey("lamp", 2.0, rotation=(0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))),
        ]
    )
    lamp = scene_at(s, 1.0).lights[0]
    assert lamp.position == pytest.approx((1.0, 3.0, 0.0))
    assert lamp.color == pytest.approx((0.5, 0.0, 0.5))
    assert lamp.intensity == pytest.approx(4.0)
    # rotation of 45 deg about z (half of 90) turns the downward spot toward +x
    assert lamp.direction == pytest.approx((math.sin(math.pi / 4), -math.cos(math.pi / 4), 0.0))
    assert s.lights[0].direction == (0.0, -1.0, 0.0)


def test_bad_time() -> None:
    for t in (math.nan, math.inf):
        with pytest.raises(LightslabError, match="animation time must be a finite number of seconds"):
            scene_at(_scene([]), t)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0, 10, allow_nan=False), st.floats(-100, 100, allow_nan=False)),
        min_size=1,
        max_size=6,
        unique_by=lambda k: k[0],
    ),
    st.floats(-2, 12, allow_nan=False),
)
def test_translation_stays_within_neighbouring_keys(keys, t) -> None:
    s = _scene([AnimationKey("box", time, translation=(x, 0.0, 0.0)) for time, x in keys])
    x = scene_at(s, t).object("box").translation[0]
    ordered = sorted(keys)
    before = [k for k in ordered if k[0] <= t] or ordered[:1]
    after = [k for k in ordered if k[0] >= t] or ordered[-1:]
    lo, hi = sorted((before[-1][1], after[0][1]))
    assert lo - 1e-9 <= x <= hi + 1e-9
