"""Tests of the six-axis arm, the displacement names and robot selection (real pybullet)."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

import rig
from rig import arm6, robots
from rig.displacement import ALL_DOF_NAMES, compose, decompose
from rig.frames import matrix_from_pose, rot_z, rotvec_from_matrix

# the box of the 6-DOF learning target (issue 18): +-5 mm, +-3, +-3, +-5 deg
BOX_6DOF = {"x": 5e-3, "y": 5e-3, "z": 5e-3, "rx": 3.0, "ry": 3.0, "rz": 5.0}


def _random_q(rng: np.random.Generator, n: int, scale: float = 1.0) -> list[dict[str, float]]:
    out = []
    for _ in range(n):
        q = {}
        for name, h in BOX_6DOF.items():
            v = rng.uniform(-h, h) * scale
            q[name] = float(np.radians(v)) if name.startswith("r") else float(v)
        out.append(q)
    return out


def _pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation [m], rotation angle [deg]) between two (4, 4) poses."""
    dt = float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
    dr = float(np.degrees(np.linalg.norm(rotvec_from_matrix(T_ref[:3, :3].T @ T[:3, :3]))))
    return dt, dr


@pytest.fixture(scope="module")
def arm_pcb():
    with rig.World(rig.RigConfig(scene="pcb", robot="arm6", noise=False)) as w:
        yield w


# ---------------------------------------------------------------- kinematics
def test_arm_fk_matches_pybullet_urdf():
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(rig.urdf_path("arm6")), useFixedBase=True, physicsClientId=cid)
        info = [
            p.getJointInfo(body, j, physicsClientId=cid)
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        ]
        joint = {i[1].decode(): i[0] for i in info}
        link = {i[12].decode(): i[0] for i in info}
        rng = np.random.default_rng(1)
        for _ in range(30):
            j = rng.uniform(arm6.LOWER, arm6.UPPER)
            for name, val in zip(arm6.JOINT_NAMES, j, strict=True):
                p.resetJointState(body, joint[name], val, physicsClientId=cid)
            pos, xyzw = p.getLinkState(
                body, link["tool"], computeForwardKinematics=True, physicsClientId=cid
            )[4:6]
            dt, dr = _pose_error(matrix_from_pose(pos, xyzw), arm6.fk(j))
            # pybullet keeps link poses in float32-like precision (~1e-7)
            assert dt < 1e-6 and dr < 1e-4
    finally:
        p.disconnect(cid)


def test_arm_ik_inverts_fk_in_joint_space():
    """IK(FK(j)) gives back j (the elbow-up, facing branch; wrist pitch > 0) to machine precision."""
    rng = np.random.default_rng(2)
    n_ok = 0
    lo = np.radians([-150.0, -60.0, -60.0, -150.0, 10.0, -300.0])
    hi = np.radians([150.0, 80.0, 80.0, 150.0, 125.0, 300.0])
    for _ in range(2000):
        j = rng.uniform(lo, hi)
        T = arm6.fk(j)
        try:
            back = arm6.ik(T, near=j)
        except rig.Unreachable:
            continue
        n_ok += 1
        dt, dr = _pose_error(arm6.fk(back), T)
        assert dt < 1e-9 and dr < 1e-7
        # the branch IK picks (elbow up, facing the wrist centre): the same joints
        facing = arm6.L_UPPER * np.sin(j[1]) + arm6.L_FORE * np.cos(j[1] + j[2]) > 0
        if np.cos(j[2]) > 0 and facing:
            assert np.allclose(back, j, atol=1e-8)
    assert n_ok > 1000


def test_arm_ik_round_trip_over_the_6dof_box(arm_pcb):
    """FK(IK(q)) within 1 um and 0.001 deg of the commanded camera pose, and hand_q = q."""
    k = arm_pcb._kin
    rng = np.random.default_rng(3)
    dofs = ("x", "y", "z", "rx", "ry", "rz")
    worst_t = worst_r = worst_q = 0.0
    for q in _random_q(rng, 500, scale=1.0):
        qf = arm_pcb.full_q(q)
        T_want = compose(qf, k.T_world_camera0, k.pivot)
        j = arm6.ik(T_want @ np.linalg.inv(robots.T_TOOL_CAMERA))
        dt, dr = _pose_error(arm6.fk(j) @ robots.T_TOOL_CAMERA, T_want)
        worst_t, worst_r = max(worst_t, dt), max(worst_r, dr)
        arm_pcb.move_to(q)
        back = arm_pcb.hand_q(dofs)
        worst_q = max(worst_q, float(np.abs(back - qf).max()))
    assert worst_t < 1e-6 and worst_r < 1e-3
    assert worst_q < 1e-9
    arm_pcb.move_to({})


def test_displacement_compose_decompose_round_trip():
    rng = np.random.default_rng(4)
    T0 = np.eye(4)
    T0[:3, :3] = rot_z(0.4) @ np.diag([1.0, -1.0, -1.0])
    T0[:3, 3] = [0.5, 0.02, 0.12]
    pivot = np.array([0.45, 0.0, 0.09])
    for twist in ("theta", "rz"):
        for _ in range(300):
            q = rng.uniform(-1, 1, 7) * [0.01, 0.01, 0.01, 1.5, 0.1, 0.1, 0.2]
            q[6 if twist == "theta" else 3] = 0.0
            back = decompose(compose(q, T0, pivot), T0, pivot, twist=twist)
            assert np.allclose(back, q, atol=1e-12)
    # theta pivots the camera about the vertical through the tool point (the SCARA's roll)
    T = compose([0, 0, 0, np.pi / 2, 0, 0, 0], T0, pivot)
    assert np.allclose(T[:3, 3], pivot + rot_z(np.pi / 2) @ (T0[:3, 3] - pivot))
    # rx turns the camera about its own x axis through its optical centre
    T = compose([0, 0, 0, 0, 0.1, 0, 0], T0, pivot)
    assert np.allclose(T[:3, 3], T0[:3, 3]) and np.allclose(T[:3, 0], T0[:3, 0])
    with pytest.raises(ValueError, match="twist"):
        decompose(T0, T0, pivot, twist="yaw")  # type: ignore[arg-type]


def test_arm_joint_limits_and_reach_raise_unreachable(arm_pcb):
    with pytest.raises(rig.Unreachable, match="reaches"):
        arm_pcb.move_to({"x": 0.5})
    # a roll far beyond the wrist's range
    with pytest.raises(rig.Unreachable, match="joint limits"):
        arm_pcb.move_to({"ry": np.radians(-80.0)})
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.3]  # looking down, wrist centre straight above the base
    with pytest.raises(rig.Unreachable, match="straight above"):
        arm6.ik(T)
    with pytest.raises(ValueError, match="finite"):
        arm6.ik(np.full((4, 4), np.nan))
    arm_pcb.move_to({})
    assert np.allclose(arm_pcb.hand_q(), 0, atol=1e-12)


def test_arm_turn_about_the_vertical_reads_as_theta_or_rz():
    """theta pivots about the tool axis, rz about the optical axis: hand_q(dofs) picks the reading."""
    with rig.World(rig.RigConfig(scene="hole-slot", robot="arm6", noise=False)) as w:
        assert "theta" in w.dofs  # the scene's default reading is theta
        w.move_to({"rz": 0.01})
        as_rz = w.hand_q(("x", "y", "rz"))
        assert np.allclose(as_rz, w.full_q({"rz": 0.01}), atol=1e-12)
        as_theta = w.hand_q()
        assert as_theta[3] == pytest.approx(-0.01, abs=1e-12) and as_theta[6] == 0.0
        # the same pose as a turn about the tool axis 50 mm away: the camera swings ~0.5 mm
        assert np.linalg.norm(as_theta[:3]) == pytest.approx(0.05 * 0.01, rel=0.01)
        w.move_to({})


def test_named_q_and_dofs_the_robot_lacks():
    with rig.World(rig.RigConfig(scene="pcb", noise=False)) as scara:
        assert scara.q_names == ("x", "y", "z", "theta") and scara.robot == "scara"
        assert np.array_equal(scara.full_q({"y": 0.002, "theta": 0.1}), [0, 0.002, 0, 0.1])
        assert np.array_equal(scara.full_q([0.001, 0.1], dofs=("x", "theta")), [0.001, 0, 0, 0.1])
        assert np.array_equal(scara.full_q(np.zeros(7)), np.zeros(4))
        with pytest.raises(ValueError, match="has no DOF 'rx'"):
            scara.move_to({"rx": 0.01})
        with pytest.raises(ValueError, match="unknown DOF 'yaw'"):
            scara.move_to({"yaw": 0.01})
        with pytest.raises(ValueError, match="finite"):
            scara.move_to({"x": float("nan")})
    with pytest.raises(ValueError, match="unknown robot"):
        rig.RigConfig(robot="puma")  # type: ignore[arg-type]


# ---------------------------------------------------------------- images
def test_arm_window_at_q0_is_the_scaras():
    """The same hand at the same desired pose: the arm's q = 0 window equals the SCARA's."""
    imgs = {}
    for name in rig.ROBOTS:
        with rig.World(rig.RigConfig(scene="hole-slot", robot=name, noise=False)) as w:
            w.move_to({})
            imgs[name] = w.window().astype(float)
            assert w.urdf_path == rig.urdf_path(name)
    assert imgs["arm6"].std() > 10  # the object's texture, not a blank table
    assert np.abs(imgs["arm6"] - imgs["scara"]).max() <= 1.0


def test_arm_rotations_change_the_view_as_expected(arm_pcb):
    """rx tilts the optical axis: 1 deg at 120 mm shifts the view by ~2 mm (8 px) along y."""
    w = arm_pcb
    w.move_to({})
    a = w.window().astype(float)
    w.move_to({"rx": np.radians(1.0)})
    b = w.window().astype(float)
    w.move_to({"y": 0.12 * np.tan(np.radians(1.0))})
    c = w.window().astype(float)
    w.move_to({})
    assert np.abs(a - b).mean() > 5.0
    # the tilt looks much like the translation that moves the view centre as far
    assert np.abs(b - c).mean() < 0.5 * np.abs(a - b).mean()
    # and the camera really tilted: its optical axis is 1 deg off the vertical
    w.move_to({"rx": np.radians(1.0)})
    R = w._T_world_camera()[:3, :3]
    w.move_to({})
    assert np.degrees(np.arccos(-R[2, 2])) == pytest.approx(1.0, abs=1e-9)


def test_arm_finite_speed_following(arm_pcb):
    w = arm_pcb
    w.move_to({})
    j0 = np.array(list(w.joint_positions().values()))
    goal = {"x": 0.01, "rz": np.radians(20.0)}
    w.set_target(goal)
    w.step(0.01)
    j1 = np.array(list(w.joint_positions().values()))
    assert np.all(np.abs(j1 - j0) <= arm6.MAX_VEL * 0.01 + 1e-12), "speed limit"
    assert np.abs(j1 - j0).max() > 0, "it moved"
    want = w.full_q(goal)
    assert not np.allclose(w.hand_q(("x", "rz")), want, atol=1e-6)
    w.step(3.0)
    assert np.allclose(w.hand_q(("x", "rz")), want, atol=1e-9)
    t0 = w.time
    w.move_to({}, teleport=False)
    assert w.time > t0 and np.allclose(w.hand_q(), 0, atol=1e-9)


def test_scara_four_dof_x_y_z_theta_end_to_end():
    """The SCARA's quill as a fourth DOF: move, IK round trip, render (z scales the view)."""
    dofs = ("x", "y", "z", "theta")
    with rig.World(rig.RigConfig(scene="pcb", noise=False)) as w:
        rng = np.random.default_rng(5)
        for _ in range(50):
            q = rng.uniform(-1, 1, 4) * [0.01, 0.01, 0.005, np.radians(10)]
            w.move_to(q, teleport=False)
            assert np.allclose(w.hand_q(), q, atol=1e-9)
            assert np.allclose(w.full_q(dict(zip(dofs, q, strict=True))), q)
        w.move_to({})
        a = w.window().astype(float)
        w.move_to({"z": 0.005})
        up = w.window().astype(float)
        c0 = w.camera()
        w.move_to({})
        assert c0.position[2] - w.camera().position[2] == pytest.approx(0.005, abs=1e-12)
        # 5 mm up from 120 mm shrinks the view about the window centre by 120/125
        assert np.abs(up - a).mean() > 3.0
        from scipy.ndimage import map_coordinates

        n = a.shape[0]
        c = (n - 1) / 2
        yy, xx = np.mgrid[0:n, 0:n].astype(float)
        inner = slice(n // 4, 3 * n // 4)

        def err(s: float) -> float:
            back = map_coordinates(up, [c + (yy - c) * s, c + (xx - c) * s], order=1)
            return float(np.abs(back - a)[inner, inner].mean())

        # undoing the shrink explains most of the change (chip heights add parallax);
        # the opposite scale (the camera moved down) makes it worse
        assert err(0.12 / 0.125) < 0.5 * err(1.0) < 0.5 * err(0.125 / 0.12)


def test_scara_acquire_four_dof_rows():
    cfg = rig.RigConfig(scene="pcb", window_px=64)
    qs = np.array([[0.002, -0.001, 0.003, np.radians(4)], [0.0, 0.0, -0.004, 0.0]])
    imgs = rig.acquire(cfg, qs, workers=1)
    with rig.World(cfg) as w:
        for q, img in zip(qs, imgs, strict=True):
            w.move_to(dict(zip(("x", "y", "z", "theta"), q, strict=True)))
            assert np.array_equal(w.window(), img)


def test_arm_acquire_six_dof_rows():
    cfg = rig.RigConfig(scene="pcb", window_px=64, robot="arm6")
    names = ALL_DOF_NAMES
    qs = np.zeros((3, len(names)))
    qs[1, [0, 4]] = [0.003, np.radians(2)]
    qs[2, [2, 5, 6]] = [-0.004, np.radians(-3), np.radians(5)]
    imgs = rig.acquire(cfg, qs, workers=1)
    assert imgs.shape == (3, 64, 64)
    assert all(np.abs(imgs[0].astype(float) - im).mean() > 2.0 for im in imgs[1:])


def test_committed_arm_urdf_is_current():
    assert rig.urdf_path("arm6").read_text() == arm6.urdf_text()
