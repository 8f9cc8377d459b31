"""The renderer-free departure measure (app.experiments.plane_smoothness)."""

from __future__ import annotations

import numpy as np
import pytest

from app.experiments.plane_smoothness import PlaneScene, plane_departure

HALF = np.array([5.0, 5.0, 5.0, 3.0, 3.0, 5.0])  # the arm6 case's box [mm, deg]


@pytest.fixture(scope="module")
def scene() -> PlaneScene:
    return PlaneScene()


def test_a_pixel_move_moves_the_window_by_a_pixel(scene):
    a = scene.window(np.zeros(6), 2, "smooth")
    b = scene.window(np.array([0.25, 0, 0, 0, 0, 0]), 2, "smooth")  # one 0.25 mm pixel in x
    assert a.shape == (256, 256) and a.std() > 10
    # the camera moves +x, so the board moves -x in the image: b(u) = a(u + 1)
    assert np.abs(b[:, :-1] - a[:, 1:]).mean() < 0.1 * np.abs(b - a).mean()


def test_nearest_texel_lookups_depart_from_smoothness_in_a_small_box(scene):
    kw = {"supersample": 2, "renders": 40}
    near = plane_departure(scene, HALF, 0.005, lookup="nearest", **kw)
    smooth = plane_departure(scene, HALF, 0.005, lookup="smooth", **kw)
    # x 3.2 um against 1.1 um (120 renders: 18.6 against 5.1)
    assert near[0] > 2 * smooth[0]


def test_an_unknown_lookup_is_refused(scene):
    with pytest.raises(ValueError, match="lookup"):
        scene.window(np.zeros(6), 1, "linear")
