"""The Cramer-Rao bound at q = 0 (app.experiments.cramer_rao) on small simulator windows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.experiments.cramer_rao import cramer_rao_at_zero, default_steps
from app.experiments.learning import learn_config_for_scene


def _config(window_px: int, **kw: object):
    return learn_config_for_scene(
        "pcb", dofs=("x", "y", "theta"), half_range=(0.005, 0.005, math.radians(5)),
        grid=(5, 5, 5), window_px=window_px, dims=10, **kw,
    )  # fmt: skip


@pytest.mark.slow  # 26 renders in the simulator (~10 s under load)
def test_bound_is_finite_and_falls_with_the_window_area() -> None:
    small = cramer_rao_at_zero(_config(48))
    big = cramer_rao_at_zero(_config(96))
    assert small.dofs == ("x", "y", "theta") and small.units == ("mm", "mm", "deg")
    s, b = np.array(small.std), np.array(big.std)
    assert np.all(np.isfinite(s)) and np.all(s > 0)
    # 4x the pixels of the same texture: about half the std for x and y (sqrt of the
    # information); theta gains more (its image motion grows with the radius)
    assert np.all(b[:2] < s[:2]) and np.all(b[:2] > 0.2 * s[:2])
    assert b[2] < 0.7 * s[2]
    assert small.translation_mm == pytest.approx(math.hypot(s[0], s[1]))
    assert small.rotation_deg == pytest.approx(s[2])
    d = small.to_dict()
    assert set(d["std"]) == {"x", "y", "theta"} and d["condition"] >= 1.0


def test_steps_move_the_image_by_the_same_amount() -> None:
    cfg = learn_config_for_scene(
        "pcb", robot="arm6", dofs=("x", "z", "rx", "rz"), window_px=128, dims=10,
        half_range=(0.005, 0.005, math.radians(3), math.radians(3)), grid=(3, 3, 3, 3),
    )  # fmt: skip
    h = default_steps(cfg, 0.1)
    corner = 128 / math.sqrt(2)
    # x: 0.1 px of 0.25 mm; z scales the corner by 0.1 px; rx tilts the view by 0.1 px;
    # rz turns the corner by 0.1 px
    assert h[0] == pytest.approx(0.1 * 0.25e-3)
    assert h[1] / 0.12 * corner == pytest.approx(0.1)
    assert h[2] * 0.12 == pytest.approx(0.1 * 0.25e-3)
    assert h[3] * corner == pytest.approx(0.1)


def test_bad_step_is_refused() -> None:
    with pytest.raises(ValueError, match="step must be 3 positive numbers"):
        cramer_rao_at_zero(_config(48), step=[1e-5, 0.0, 1e-4])
