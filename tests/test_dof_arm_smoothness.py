"""Smoothness of the window in the pose (app.experiments.render_smoothness) and the pcb's
texture_scale (a texel pitch incommensurate with the render samples)."""

from __future__ import annotations

import numpy as np
import pytest

import rig
from app.experiments.render_smoothness import line_roughness, polynomial_departure


def _staircase_images(t: np.ndarray, step: float, phases: int) -> np.ndarray:
    """Images of a ramp texture point-sampled at 64 positions with ``phases`` distinct
    offsets modulo ``step``, nearest-sample rounded: a staircase in t when phases is small."""
    pos = np.arange(64) * (step * (1.0 + 1.0 / phases))  # offsets k / phases of a step (mod 1)
    grid = np.round((pos[None, :] + t[:, None]) / step) * step
    return np.sin(grid * 3.0) + grid


def test_line_roughness_is_zero_for_a_smooth_image_and_sees_a_staircase() -> None:
    t = np.linspace(-0.5, 0.5, 41)
    k = np.arange(64)[None, :]
    smooth = np.sin(k * 0.3) + np.cos(k * 0.7) * t[:, None] + k * t[:, None] ** 2 + t[:, None] ** 3
    rms, mx = line_roughness(t, smooth)
    assert rms < 1e-9 and mx < 1e-9
    coarse = line_roughness(t, _staircase_images(t, 0.1, 1))
    fine = line_roughness(t, _staircase_images(t, 0.1, 16))
    # coherent rounding (one phase) is a staircase of the step (rms ~ step / sqrt(12));
    # 16 phases spread it over steps 16 times finer
    assert 0.01 < coarse[0] < 0.05
    assert fine[0] < coarse[0] / 4


def test_polynomial_departure_recovers_a_pose_offset_along_the_linear_term() -> None:
    rng = np.random.default_rng(0)
    n, m, px = 200, 3, 500
    u = rng.uniform(-1, 1, (n, m))
    jac = rng.normal(size=(px, m))
    box = np.diag([2e-3, 1e-3, 0.01])
    quad = rng.normal(size=(px, m, m)) * 0.1
    images = u @ jac.T + np.einsum("ni,pij,nj->np", u, quad, u)
    assert np.all(polynomial_departure(u, images, box, order=2) < 1e-9)
    # a pose error e (in u) on every render: images of u + e against the labels u
    e = rng.normal(scale=0.01, size=(n, m))
    noisy = (u + e) @ jac.T + np.einsum("ni,pij,nj->np", u, quad, u)
    got = polynomial_departure(u, noisy, box, order=2)
    want = np.sqrt(np.mean((e @ box.T) ** 2, axis=0))
    assert np.allclose(got, want, rtol=0.25)
    with pytest.raises(ValueError, match="need more"):
        polynomial_departure(u[:9], images[:9], box, order=2)


def test_texture_scale_is_checked_and_resamples_the_pcb() -> None:
    with pytest.raises(ValueError, match="pcb only"):
        rig.RigConfig(scene="socket", texture_scale=1.37)
    with pytest.raises(ValueError, match="texture_scale"):
        rig.RigConfig(texture_scale=3.0)
    base = rig.RigConfig(window_px=16, noise=False)
    images = [
        rig.acquire(rig.RigConfig(window_px=16, noise=False, texture_scale=s), np.zeros((1, 4)),
                    workers=1)[0].astype(float)
        for s in (1.0, 1.37)
    ]  # fmt: skip
    # the same picture at another texel pitch: close, not identical
    diff = np.abs(images[0] - images[1])
    assert 0 < diff.mean() < 0.05 * images[0].mean()
    assert base.texture_scale == 1.0


def test_texture_prefilter_is_checked_and_leaves_the_default_world_alone() -> None:
    with pytest.raises(ValueError, match="texture_prefilter_px"):
        rig.RigConfig(texture_prefilter_px=-0.5)
    with pytest.raises(ValueError, match="texture_prefilter_px"):
        rig.RigConfig(texture_prefilter_px=float("nan"))
    assert rig.RigConfig().texture_prefilter_px == 0.0
    plain, zero = (
        rig.acquire(rig.RigConfig(window_px=16, noise=False, **kw), np.zeros((1, 4)), workers=1)
        for kw in ({}, {"texture_prefilter_px": 0.0})
    )
    assert np.array_equal(plain, zero)


@pytest.mark.parametrize("scene", ["pcb", "hole-slot"])
def test_texture_prefilter_low_passes_the_picture(scene: str) -> None:
    """The same picture, blurred: the window's contrast falls with the prefilter's width,
    its mean stays (noise off, a small window)."""
    std, mean = [], []
    for pf in (0.0, 0.5, 1.0):
        cfg = rig.RigConfig(scene=scene, window_px=32, noise=False, texture_prefilter_px=pf)
        im = rig.acquire(cfg, np.zeros((1, 4)), workers=1)[0].astype(float)
        std.append(im.std())
        mean.append(im.mean())
    assert std[0] > std[1] > std[2]
    assert np.ptp(mean) < 0.02 * mean[0]
