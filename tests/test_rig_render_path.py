"""The per-frame render path gives the bytes of its plain formulation.

``World._falloff`` (an outer sum over rows and columns), ``rig.camera.sensor_image``
(in place) and ``rig.acquire_sets`` (several sets through one pool) are the fast forms
of simpler expressions, written out here as the reference: the window images must
not change when the render path is made faster.
"""

from __future__ import annotations

import numpy as np
import pytest

import rig
from rig import camera as cam
from rig import world as world_mod

ARM_DOFS = ("x", "y", "z", "theta", "rx", "ry", "rz")


def _falloff_reference(w: rig.World, geom: cam.WindowGeometry) -> np.ndarray:
    """The inverse-square falloff from each pixel's 3-D point (a (w, w, 3) array)."""
    T = w._T_world_camera()
    _, light = w._light()
    depth = T[2, 3] - w._look_world0[2]
    pts_cam = np.stack(
        [geom.ray_u * depth, geom.ray_v * depth, np.full_like(geom.ray_u, depth)], -1
    )
    pts = pts_cam @ T[:3, :3].T + T[:3, 3]
    r2 = np.sum((pts - light) ** 2, axis=-1)
    rel = world_mod.LIGHT_REL_TOOL - world_mod.CAM_REL_TOOL
    r0 = np.sum((rel - np.array([0.0, 0.0, cam.WORKING_DISTANCE])) ** 2)
    return np.asarray(r0 / r2)


def _sensor_reference(radiance, *, gain, rng, exposure=1.0):
    s = np.clip(radiance * (gain * exposure), 0.0, 1.0)
    dn = s * 255.0
    if rng is not None:
        fw = cam.FULL_WELL_E
        shot = np.sqrt(s * fw) * (255.0 / fw)
        dn = (
            dn
            + shot * rng.standard_normal(s.shape)
            + cam.READ_NOISE_DN * rng.standard_normal(s.shape)
        )
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)


def _window_reference(w: rig.World) -> np.ndarray:
    """``World.window`` (no auto exposure) from the reference falloff and sensor."""
    rads = []
    for geom in w._wins:
        rgb = w._render(geom.K.width, geom.K.height, geom.proj, window=True)
        grey = rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        rads.append(
            cam.area_average(grey, w.config.supersample) / 255.0 * _falloff_reference(w, geom)
        )
    rad = rads[0] if len(rads) == 1 else np.concatenate(rads, axis=0)
    return _sensor_reference(rad, gain=w.config.gain, exposure=w.config.exposure, rng=w._rng())


@pytest.fixture(scope="module")
def arm():
    with rig.World(rig.RigConfig(scene="pcb", robot="arm6", window_px=96, supersample=1)) as w:
        yield w


POSES = [
    {},
    {"x": 0.004, "ry": np.radians(2.5), "rz": np.radians(-4)},
    {"y": -0.003, "z": 0.004, "rx": np.radians(-3), "ry": np.radians(1)},
]


@pytest.mark.parametrize("pose", POSES)
def test_falloff_equals_the_per_pixel_points_to_round_off(arm, pose):
    arm.move_to(pose)
    geom = arm._wins[0]
    fast, ref = arm._falloff(geom), _falloff_reference(arm, geom)
    assert fast.shape == ref.shape == (96, 96)
    assert np.max(np.abs(fast / ref - 1.0)) < 1e-13
    assert ref.min() < 0.97 * ref.max()  # the check is on a falloff that varies


@pytest.mark.parametrize("pose", POSES)
def test_arm_window_is_the_reference_bytes(arm, pose):
    arm.move_to(pose)
    fast = arm.window()
    assert np.array_equal(fast, _window_reference(arm))


def test_two_window_scara_window_is_the_reference_bytes():
    cfg = rig.RigConfig(
        scene="pcb", window_px=48, window_centers_px=((150.0, 120.0), (330.0, 250.0)), gain=1.2
    )
    with rig.World(cfg) as w:
        w.move_to({"x": 0.002, "theta": np.radians(3)})
        assert np.array_equal(w.window(), _window_reference(w))


@pytest.mark.parametrize("noise", [True, False])
@pytest.mark.parametrize("gain, exposure", [(1.0, 1.0), (1.3, 0.7), (4.0, 1.0)])
def test_sensor_image_is_the_reference_bytes(noise, gain, exposure):
    rng = np.random.default_rng(7)
    for rad in (rng.uniform(-0.1, 1.2, (64, 80)), rng.uniform(0, 1, (9, 5))):
        kw = {"gain": gain, "exposure": exposure}
        fast = cam.sensor_image(rad, rng=np.random.default_rng(3) if noise else None, **kw)
        ref = _sensor_reference(rad, rng=np.random.default_rng(3) if noise else None, **kw)
        assert fast.dtype == np.uint8 and np.array_equal(fast, ref)
    before = rad.copy()
    cam.sensor_image(rad, gain=gain, exposure=exposure, rng=None)
    assert np.array_equal(rad, before)  # the caller's radiance is left alone


def test_acquire_sets_one_pool_equals_each_set_alone_and_counts_all_images():
    fine = rig.RigConfig(scene="pcb", robot="arm6", window_px=48, supersample=1)
    held = rig.RigConfig(scene="pcb", robot="arm6", window_px=48, supersample=2)
    rng = np.random.default_rng(0)
    box = np.array([3e-3, 3e-3, 3e-3, 0.0, *np.radians([2.0, 2.0, 3.0])])
    qa, qb, qc = (rng.uniform(-1, 1, (n, 7)) * box for n in (20, 6, 5))
    seen: list[tuple[int, int]] = []
    out = rig.acquire_sets(
        [(fine, qa), (held, qb), (held, qc)], workers=2, chunk=4,
        progress=lambda d, n: seen.append((d, n)),
    )  # fmt: skip
    alone = [rig.acquire(c, q, workers=1) for c, q in ((fine, qa), (held, qb), (held, qc))]
    assert [o.shape for o in out] == [(20, 48, 48), (6, 48, 48), (5, 48, 48)]
    assert all(np.array_equal(o, a) for o, a in zip(out, alone, strict=True))
    assert seen[-1] == (31, 31) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    single = rig.acquire_sets([(fine, qa[:3]), (held, qb[:2])], workers=1)
    assert np.array_equal(single[0], alone[0][:3]) and np.array_equal(single[1], alone[1][:2])


def test_acquire_sets_checks_every_set_before_rendering():
    fine = rig.RigConfig(scene="pcb", window_px=32, supersample=1)
    held = rig.RigConfig(scene="pcb", window_px=32, supersample=2)
    good = np.zeros((40, 4))
    bad = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    with pytest.raises(rig.Unreachable):
        rig.acquire_sets([(fine, good), (held, bad)], workers=2)
    with pytest.raises(ValueError, match="at least one"):
        rig.acquire_sets([], workers=1)
    with pytest.raises(ValueError, match="non-empty"):
        rig.acquire_sets([(fine, good), (held, np.zeros((0, 4)))], workers=1)


def test_learn_renders_the_held_out_sets_in_its_pool_and_gives_the_same_model():
    from app import experiments as ex
    from app.experiments import learning

    cfg = ex.LearnConfig(
        scene="pcb", dofs=("x", "y"), half_range=(0.003, 0.003), grid=(5, 5), window_px=32,
        dims=6, threshold_images=10, workers=2,
    )  # fmt: skip
    one_pool = ex.learn(cfg).model
    # the older order: the learning images, then the fit rendering its held-out sets itself
    apart = learning.fit_images(cfg, learning.acquire_images(cfg)).model
    assert one_pool.face_threshold is not None
    for key in ("threshold", "face_threshold", "edge_threshold", "covariance_scale",
                "robust_min_residual", "residual_range"):  # fmt: skip
        assert np.array_equal(getattr(one_pool, key), getattr(apart, key)), key
    assert np.array_equal(one_pool.eigenvectors, apart.eigenvectors)
