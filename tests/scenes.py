"""Small scenes shared by the tests: a ball on a 3 x 3 floor (tests/test_lightfield.py's,
tests/test_vq.py's and tests/test_hard_cases.py's)."""

from __future__ import annotations

from lightslab.core.scene import Ambient, Camera, Light, ObjectDesc, Primitive, Scene


def ball_on_floor(spot: bool = True) -> Scene:
    """A red ball of radius 0.5 on a 3 x 3 floor, a point key light and (``spot``) a blue spot."""
    lights = [Light("key", position=(1.5, 2.5, 1.0), intensity=8.0)]
    if spot:
        lights.append(
            Light("spot", type="spot", position=(-1.0, 2.0, 1.0), direction=(0.4, -1.0, -0.3), intensity=4.0,
                  color=(0.6, 0.8, 1.0), inner_cone_deg=20.0, outer_cone_deg=35.0)
        )  # fmt: skip
    return Scene(
        camera=Camera(position=(0.0, 1.5, 3.5), target=(0.0, 0.4, 0.0)),
        ambient=Ambient(intensity=0.1),
        objects=[
            ObjectDesc("ball", primitive=Primitive("sphere", {"radius": 0.5, "subdivisions": 4}),
                       translation=(0.0, 0.5, 0.0), albedo=(0.8, 0.3, 0.2)),
            ObjectDesc("floor", primitive=Primitive("box", {"extents": [3.0, 0.1, 3.0]}), translation=(0.0, -0.05, 0.0)),
        ],
        lights=lights,
    )  # fmt: skip
