"""6-DOF photometric servoing against synthetic ground truth (no simulator).

A textured plane seen from 120 mm by a pinhole camera under a known 6-DOF
displacement (``eigenspace.synthetic.plane_windows``: the exact homography,
supersampled); q is (x, y, z [mm], rx, ry, rz [deg]).  The luminance
interaction matrix is checked against central differences of rendered images,
the servo loop against the known start, and ViSP's peer (when libvisp-dev is
installed) against the in-house one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.peers.photometric6 import (
    LuminanceServo,
    WindowIntrinsics,
    camera_jacobian,
    luminance_interaction,
    point_interaction,
)
from eigenspace import synthetic as syn

CAM = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)


def _T_world_camera(q: np.ndarray) -> np.ndarray:
    """The plane renderer's camera pose (see ``syn.plane_homographies``)."""
    q = np.asarray(q, dtype=float)
    T = np.eye(4)
    T[:3, :3] = (
        np.diag([1.0, -1.0, -1.0]) @ Rotation.from_euler("XYZ", q[3:], degrees=True).as_matrix()
    )
    T[:3, 3] = [q[0], q[1], CAM.height_mm + q[2]]
    return T


def _intrinsics(window: int) -> WindowIntrinsics:
    return WindowIntrinsics(CAM.focal_px, CAM.focal_px, window / 2.0, window / 2.0)


@pytest.fixture(scope="module")
def tex():
    return syn.texture(256, seed=1, blur_px=2.0)


def _render(tex, q, window, seed=None):
    img = syn.plane_windows(tex, np.atleast_2d(q), window, camera=CAM, supersample=2)
    return img[0] if seed is None else syn.to_sensor(img, noise_sigma=2.0, seed=seed)[0]


def test_camera_jacobian_of_the_plane_camera():
    J = camera_jacobian(_T_world_camera, 6, [1e-3] * 6)
    # camera axes at q = 0: x = world x, y = -world y, z = -world z; angles in degrees
    expected = np.diag([1.0, -1.0, -1.0, *([np.pi / 180.0] * 3)])
    np.testing.assert_allclose(J, expected, atol=1e-9)


def test_point_interaction_is_the_derivative_of_the_projection():
    rng = np.random.default_rng(0)
    P = np.column_stack(
        [rng.uniform(-0.3, 0.3, 5), rng.uniform(-0.3, 0.3, 5), rng.uniform(1, 2, 5)]
    )
    x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
    L = point_interaction(x, y, P[:, 2])
    h = 1e-6
    for k in range(6):
        v = np.zeros(6)
        v[k] = h
        # the camera moves by the twist v: a fixed point moves by -(v + w x P) in its frame
        Pn = P - v[:3] - np.cross(v[3:], P)
        dx = (Pn[:, 0] / Pn[:, 2] - x) / h
        dy = (Pn[:, 1] / Pn[:, 2] - y) / h
        np.testing.assert_allclose(L[:, 0, k], dx, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(L[:, 1, k], dy, rtol=1e-4, atol=1e-5)


def test_luminance_interaction_matches_finite_differences_of_rendered_images(tex):
    w, border = 96, 10
    J = camera_jacobian(_T_world_camera, 6, [1e-3] * 6)
    L = luminance_interaction(_render(tex, np.zeros(6), w), CAM.height_mm, _intrinsics(w)) @ J
    assert L.shape == ((w - 2 * border) ** 2, 6)
    steps = [0.05, 0.05, 0.2, 0.02, 0.02, 0.05]  # mm, deg: well inside the linear range
    for k, h in enumerate(steps):
        dq = np.zeros(6)
        dq[k] = h
        fd = (_render(tex, dq, w) - _render(tex, -dq, w)) / (2 * h)
        fd = fd[border:-border, border:-border].ravel()
        rel = np.linalg.norm(L[:, k] - fd) / np.linalg.norm(fd)
        assert rel < 0.03, f"dof {syn.PLANE_DOFS[k]}: relative error {rel:.3f}"


def _servo_from(servo, tex, start, window):
    state = {"q": np.asarray(start, dtype=float).copy(), "n": 0}

    def move(dq):
        state["q"] = state["q"] + dq
        state["n"] += 1
        return _render(tex, state["q"], window, seed=state["n"])

    est = servo.servo(_render(tex, state["q"], window, seed=100), move)
    return state["q"], est


def test_six_dof_servo_converges_from_a_small_offset(tex):
    # 256 px: a narrower view confuses a tilt with a translation (see the module docstring)
    w = 256
    J = camera_jacobian(_T_world_camera, 6, [1e-3] * 6)
    servo = LuminanceServo(
        _render(tex, np.zeros(6), w, seed=0), CAM.height_mm, _intrinsics(w), J,
        dofs=syn.PLANE_DOFS, max_moves=15, step_tol=[2e-3] * 6,
    )  # fmt: skip
    start = np.array([0.4, -0.3, 1.0, 0.2, -0.15, 0.5])
    q_end, est = _servo_from(servo, tex, start, w)
    assert np.linalg.norm(q_end[:3]) < 0.02, q_end  # mm
    assert np.linalg.norm(q_end[3:]) < 0.01, q_end  # deg
    assert est.ok and est.info["moves"] < 15
    # minus the sum of the moves is where it started, up to where it ended
    np.testing.assert_allclose(est.q, start - q_end, atol=1e-12)


def test_bad_input_is_refused(tex):
    w = 64
    img = _render(tex, np.zeros(6), w, seed=0)
    J = camera_jacobian(_T_world_camera, 6, [1e-3] * 6)
    K = _intrinsics(w)
    with pytest.raises(ValueError, match="jacobian"):
        LuminanceServo(img, 120.0, K, J[:, :3], dofs=syn.PLANE_DOFS, step_tol=[1e-3] * 6)
    with pytest.raises(ValueError, match="depth"):
        LuminanceServo(img, -1.0, K, J, dofs=syn.PLANE_DOFS, step_tol=[1e-3] * 6)
    with pytest.raises(ValueError, match="border"):
        LuminanceServo(img, 120.0, K, J, dofs=syn.PLANE_DOFS, border=40, step_tol=[1e-3] * 6)
    with pytest.raises(ValueError, match="texture"):
        flat = np.full((w, w), 128, dtype=np.uint8)
        LuminanceServo(flat, 120.0, K, J, dofs=syn.PLANE_DOFS, step_tol=[1e-3] * 6)
    servo = LuminanceServo(img, 120.0, K, J, dofs=syn.PLANE_DOFS, step_tol=[1e-3] * 6)
    with pytest.raises(ValueError, match="shape"):
        servo.step(np.zeros((w, w + 1), dtype=np.uint8))


def _visp_or_skip():
    from app.peers.visp import ViSPUnavailable, build_helper

    try:
        return build_helper()
    except ViSPUnavailable as exc:
        pytest.skip(f"ViSP peer not available: {exc}")


def test_visp_peer_agrees_with_the_in_house_law_and_converges(tex):
    from app.peers.visp import ViSPLuminanceServo

    exe = _visp_or_skip()
    w = 256
    J = camera_jacobian(_T_world_camera, 6, [1e-3] * 6)
    desired = _render(tex, np.zeros(6), w, seed=0)
    kw = dict(dofs=syn.PLANE_DOFS, max_moves=15, step_tol=[2e-3] * 6)
    ours = LuminanceServo(desired, CAM.height_mm, _intrinsics(w), J, mu_factor=1.0, **kw)
    probe = _render(tex, np.array([0.2, -0.1, 0.5, 0.05, 0.05, 0.2]), w, seed=7)
    with ViSPLuminanceServo(
        desired, CAM.height_mm, _intrinsics(w), J, executable=exe, **kw
    ) as visp:
        assert visp.pixels == (w - 20) ** 2
        a, b = ours.step(probe), visp.step(probe)
        # the same damped law, different derivative filters: the same move within 25 %
        assert np.linalg.norm(a - b) < 0.25 * np.linalg.norm(a), (a, b)
    # mu = 0 is ViSP's Gauss-Newton law: converges from the small offset
    with ViSPLuminanceServo(
        desired, CAM.height_mm, _intrinsics(w), J, executable=exe, mu=0.0, **kw
    ) as visp:
        q_end, est = _servo_from(visp, tex, [0.4, -0.3, 1.0, 0.2, -0.15, 0.5], w)
        assert np.linalg.norm(q_end[:3]) < 0.02 and np.linalg.norm(q_end[3:]) < 0.01, q_end
        assert est.ok and est.info["moves"] < 15
        with pytest.raises(ValueError, match="uint8"):
            visp.step(probe.astype(float))
