"""Tests of the simulated rig against the real pybullet TinyRenderer."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pybullet as p
import pytest
import trimesh

import rig
from rig import robot
from rig.frames import matrix_from_pose, pose_from_matrix, wxyz_to_xyzw, xyzw_to_wxyz

WINDOW = {"pcb": 128, "hole-slot": 128, "socket": 96}


@pytest.fixture(scope="module", params=rig.SCENES)
def world(request):
    name = request.param
    with rig.World(rig.RigConfig(scene=name, window_px=WINDOW[name])) as w:
        yield w


@pytest.fixture(scope="module")
def quiet_pcb():
    with rig.World(rig.RigConfig(scene="pcb", noise=False, falloff=False)) as w:
        yield w


# ---------------------------------------------------------------- scenes and images
def test_scene_renders_window_of_requested_size_not_blank(world):
    world.move_to(np.zeros(4))
    img = world.window()
    n = WINDOW[world.config.scene]
    assert img.shape == (n, n) and img.dtype == np.uint8
    assert img.std() > 10, "window is (nearly) uniform"
    assert 20 < img.mean() < 240


def test_one_millimetre_changes_the_image_and_same_pose_is_identical(world):
    world.move_to(np.zeros(4))
    a = world.window().astype(float)
    world.move_to([0.001, 0.0, 0.0, 0.0])
    b = world.window().astype(float)
    world.move_to(np.zeros(4))
    c = world.window().astype(float)
    assert np.array_equal(a, c), "same pose and seed must give the same image bit for bit"
    # 1 mm = 4 window pixels: a large change against the ~1-2 DN sensor noise
    assert np.abs(a - b).mean() > 5.0


def test_capture_full_image_and_box(world):
    world.move_to(np.zeros(4))
    cap = world.capture()
    s = world.config.full_image_scale
    assert cap.rgb.shape == (round(384 * s), round(512 * s), 3)
    u0, v0, w, h = cap.window_box
    assert w == h == WINDOW[world.config.scene] * s
    assert 0 <= u0 and u0 + w <= cap.rgb.shape[1] and 0 <= v0 and v0 + h <= cap.rgb.shape[0]
    # the window is the same optics as the box of the full image: compare at low resolution
    full_grey = cap.rgb.astype(float) @ [0.299, 0.587, 0.114]
    box = full_grey[round(v0) : round(v0 + h), round(u0) : round(u0 + w)]
    win = cap.window.reshape(box.shape[0], 2, box.shape[1], 2).mean(axis=(1, 3))
    corr = np.corrcoef(box.ravel(), win.ravel())[0, 1]
    assert corr > 0.8


def test_window_stays_on_the_object_over_the_learning_range(world):
    d = rig.scene_defaults(world.config.scene)
    corners = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            q = [sx * d.half_range[0], sy * d.half_range[1]] + (
                [sx * d.half_range[2]] if len(d.dofs) == 3 else []
            )
            world.move_to(q)
            corners.append(world.window())
    world.move_to(np.zeros(4))
    for img in corners:
        assert img.std() > 10


def test_metres_per_pixel_matches_image_shift(quiet_pcb):
    """A 2 mm move shifts the flat board texture by 2 mm / metres_per_pixel pixels."""
    w = quiet_pcb
    mpp = w.metres_per_pixel()
    assert mpp == pytest.approx(0.25e-3)
    w.move_to(np.zeros(4))
    a = w.window().astype(float)
    w.move_to([0.002, 0.0])
    b = w.window().astype(float)
    w.move_to(np.zeros(4))
    shift = round(0.002 / mpp)  # camera moves +x = image right, so content moves left
    errs = {
        s: np.abs(a[:, s:] - b[:, : a.shape[1] - s]).mean() for s in range(shift - 3, shift + 4)
    }
    assert min(errs, key=errs.get) == shift


def test_light_follows_the_hand(quiet_pcb, monkeypatch):
    """Flat board: a moving hand light changes n.l; a fixed light would not."""
    w = quiet_pcb

    def pair() -> tuple[np.ndarray, np.ndarray]:
        w.move_to(np.zeros(4))
        a = w.window().astype(float)
        w.move_to([0.005, 0.0])
        b = w.window().astype(float)
        w.move_to(np.zeros(4))
        return a[:, 20:], b[:, :-20]  # overlapping part (5 mm = 20 px)

    a, b = pair()
    moving = abs(b.mean() / a.mean() - 1.0)
    direction, pos = w._light()  # freeze the light at its q = 0 direction
    monkeypatch.setattr(w, "_light", lambda: (direction, pos))
    a2, b2 = pair()
    fixed = abs(b2.mean() / a2.mean() - 1.0)
    assert moving > 0.005
    assert moving > 3 * fixed


def test_gain_scales_brightness():
    with rig.World(rig.RigConfig(scene="pcb", noise=False, gain=0.5)) as dim:
        a = dim.window().astype(float)
    with rig.World(rig.RigConfig(scene="pcb", noise=False, gain=1.0)) as bright:
        b = bright.window().astype(float)
    assert a.mean() / b.mean() == pytest.approx(0.5, rel=0.03)


def test_noise_is_seeded():
    imgs = []
    for seed in (0, 0):
        with rig.World(rig.RigConfig(scene="pcb", seed=seed)) as w:
            imgs.append(w.window())
    assert np.array_equal(imgs[0], imgs[1])
    with rig.World(rig.RigConfig(scene="pcb", noise=False)) as w:
        clean = w.window().astype(float)
    resid = imgs[0].astype(float) - clean
    assert 0.3 < resid.std() < 4.0


def test_noise_seed_changes_the_noise_not_the_object():
    q = np.array([0.003, -0.002, 0.0, 0.0])
    imgs = {}
    for key, kw in {
        "clean": {"noise": False},
        "default": {},
        "same": {"noise_seed": 0},
        "other": {"noise_seed": 5},
    }.items():
        with rig.World(rig.RigConfig(scene="pcb", window_px=64, **kw)) as w:
            w.move_to(q, teleport=True)
            imgs[key] = w.window().astype(float)
    # None keeps the old behaviour: the noise is seeded by ``seed``, bit for bit
    assert np.array_equal(imgs["default"], imgs["same"])
    # another noise seed: different noise of the same size on the same object
    assert not np.array_equal(imgs["default"], imgs["other"])
    r_default = imgs["default"] - imgs["clean"]
    r_other = imgs["other"] - imgs["clean"]
    assert 0.3 < r_other.std() < 4.0 and abs(r_other.mean()) < 0.3
    assert abs(np.corrcoef(r_default.ravel(), r_other.ravel())[0, 1]) < 0.1


def test_auto_exposure_metering_unit():
    from rig.camera import auto_exposure

    sig = np.linspace(0.0, 0.5, 10001).reshape(1, -1)  # 99th percentile 0.495
    lim = rig.AUTO_EXPOSURE_LIMITS
    e = auto_exposure(sig, target=0.7, percentile=99.0, limits=lim)
    assert e == pytest.approx(0.7 / 0.495, rel=1e-9)
    e3 = auto_exposure(sig, target=0.7, percentile=99.0, limits=lim, step_ev=1 / 3)
    assert np.log2(e3) * 3 == pytest.approx(round(np.log2(e3) * 3), abs=1e-9)  # on a step
    assert abs(np.log2(e3 / e)) <= 1 / 6 + 1e-12
    # a dark (or black) window gets the longest exposure; a blinding one the shortest
    assert auto_exposure(np.zeros((4, 4)), target=0.7, percentile=99.0, limits=lim) == lim[1]
    assert auto_exposure(np.full((4, 4), 1e3), target=0.7, percentile=99.0, limits=lim) == lim[0]


def test_exposure_multiplies_the_signal_like_gain():
    with rig.World(rig.RigConfig(scene="hole-slot", noise=False, exposure=0.5)) as w:
        a = w.window()
        assert w.last_exposure == 0.5
    with rig.World(rig.RigConfig(scene="hole-slot", noise=False, gain=0.5)) as w:
        b = w.window()
    assert np.array_equal(a, b)


@pytest.mark.parametrize("step", [0.0, 1 / 3])
def test_auto_exposure_meters_each_frame_and_undoes_the_gain(step):
    """Gain x0.25 .. x4 with auto-exposure: the 99th percentile lands at the target, no clipping."""
    target, q = 0.7, np.array([0.002, 0.004, 0.0, 0.0])
    tol = 2.0 ** (step / 2) if step else 1.0
    exposures = {}
    for gain in (0.25, 4.0):
        cfg = rig.RigConfig(
            scene="hole-slot",
            window_px=64,
            noise=False,
            gain=gain,
            auto_exposure=True,
            auto_exposure_target=target,
            auto_exposure_step_ev=step,
        )
        with rig.World(cfg) as w:
            w.move_to(q, teleport=True)
            img = w.window().astype(float)
            exposures[gain] = w.last_exposure
        p99 = np.percentile(img, 99) / 255.0
        assert target / tol - 2 / 255 <= p99 <= target * tol + 2 / 255, (gain, p99)
        assert img.max() < 255  # headroom: nothing saturates
    # the metered exposure follows 1 / gain (to within one step)
    ratio = exposures[0.25] / exposures[4.0]
    assert ratio == pytest.approx(16.0, rel=(2.0**step - 1) + 1e-9)


def test_auto_exposure_is_deterministic_with_noise():
    cfg = rig.RigConfig(scene="pcb", window_px=64, auto_exposure=True, gain=3.0)
    imgs = []
    for _ in range(2):
        with rig.World(cfg) as w:
            imgs.append(w.window())
    assert np.array_equal(imgs[0], imgs[1])
    assert imgs[0].max() < 255


# ---------------------------------------------------------------- kinematics
def test_ik_fk_round_trip_over_the_workspace():
    rng = np.random.default_rng(0)
    n_ok = 0
    for _ in range(3000):
        r = rng.uniform(0.1, 0.79)
        a = rng.uniform(-np.pi, np.pi)
        pose = np.array(
            [
                r * np.cos(a),
                r * np.sin(a),
                rng.uniform(0.03, robot.TOOL_Z0),
                rng.uniform(-np.pi, np.pi),
            ]
        )
        try:
            j = robot.ik(pose)
        except rig.Unreachable:
            continue
        n_ok += 1
        back = robot.fk(j)
        assert np.allclose(back[:3], pose[:3], atol=1e-6)
        assert abs((back[3] - pose[3] + np.pi) % (2 * np.pi) - np.pi) < 1e-6
    assert n_ok > 1500


def test_fk_matches_pybullet_urdf():
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(rig.urdf_path()), useFixedBase=True, physicsClientId=cid)
        names = {
            p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }
        link = {
            p.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }
        rng = np.random.default_rng(1)
        for _ in range(20):
            j = rng.uniform(robot.LOWER, robot.UPPER)
            for name, val in zip(robot.JOINT_NAMES, j, strict=True):
                p.resetJointState(body, names[name], val, physicsClientId=cid)
            pos, xyzw = p.getLinkState(
                body, link["tool"], computeForwardKinematics=True, physicsClientId=cid
            )[4:6]
            T = matrix_from_pose(pos, xyzw)
            f = robot.fk(j)
            assert np.allclose(pos, f[:3], atol=1e-6)
            assert abs((np.arctan2(T[1, 0], T[0, 0]) - f[3] + np.pi) % (2 * np.pi) - np.pi) < 1e-6
    finally:
        p.disconnect(cid)


def test_unreachable_raises_clear_error(quiet_pcb):
    with pytest.raises(rig.Unreachable, match="reaches"):
        quiet_pcb.move_to([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(rig.Unreachable, match="quill"):
        quiet_pcb.move_to([0.0, 0.0, 0.5, 0.0])
    with pytest.raises(ValueError, match="4 entries"):
        quiet_pcb.move_to([0.0, 0.0, 0.0])


def test_hand_q_reports_commanded_pose(quiet_pcb):
    q = np.array([0.003, -0.004, 0.002, np.radians(5)])
    quiet_pcb.move_to(q)
    assert np.allclose(quiet_pcb.hand_q(), q, atol=1e-9)
    quiet_pcb.move_to(np.zeros(4))


def test_finite_speed_controller_reaches_target(quiet_pcb):
    w = quiet_pcb
    w.move_to(np.zeros(4))
    w.set_target([0.01, 0.0, 0.0, np.radians(30)])
    w.step(0.01)
    j1 = np.array(list(w.joint_positions().values()))
    j0 = robot.ik(w._pose_des)
    assert np.all(np.abs(j1 - j0) <= robot.MAX_VEL * 0.01 + 1e-12), "speed limit"
    assert not np.allclose(w.hand_q(), [0.01, 0, 0, np.radians(30)], atol=1e-6)
    w.step(2.0)
    assert np.allclose(w.hand_q(), [0.01, 0, 0, np.radians(30)], atol=1e-9)
    w.move_to(np.zeros(4), teleport=False)
    assert np.allclose(w.hand_q(), 0, atol=1e-9)


def test_repeatability_error_bounded_and_deterministic():
    r = 2e-5
    with rig.World(rig.RigConfig(scene="pcb", repeatability_m=r, noise=False)) as w:
        errs = []
        for x in np.linspace(-0.005, 0.005, 7):
            w.move_to([x, 0.0])
            e = w.hand_q() - [x, 0, 0, 0]
            errs.append(e)
            w.move_to([x, 0.0])
            assert np.allclose(w.hand_q() - [x, 0, 0, 0], e)
        errs = np.array(errs)
    assert np.all(np.abs(errs[:, :3]) <= r + 1e-12)
    assert np.abs(errs[:, :2]).max() > r / 10


# ---------------------------------------------------------------- turntable
def test_turntable_moves_object_on_circle_at_commanded_speed():
    from rig.scenes import SOCKET_RADIUS, TURNTABLE_CENTER

    with rig.World(rig.RigConfig(scene="socket", window_px=96)) as w:
        p0, wxyz0 = w.object_pose()
        w.turntable_speed_rad_s = 0.2
        for _ in range(10):
            w.step(0.25)
        assert w.time == pytest.approx(2.5)
        assert w.turntable_angle == pytest.approx(0.5)
        p1, wxyz = w.object_pose()
        r0 = np.linalg.norm(p0[:2] - TURNTABLE_CENTER[:2])
        r1 = np.linalg.norm(p1[:2] - TURNTABLE_CENTER[:2])
        assert r0 == pytest.approx(SOCKET_RADIUS, abs=1e-9) and r1 == pytest.approx(
            SOCKET_RADIUS, abs=1e-9
        )
        a0 = np.arctan2(*(p0[:2] - TURNTABLE_CENTER[:2])[::-1])
        a1 = np.arctan2(*(p1[:2] - TURNTABLE_CENTER[:2])[::-1])
        assert a1 - a0 == pytest.approx(0.5, abs=1e-9)
        assert p1[2] == pytest.approx(p0[2])

        def yaw(q):
            return 2 * np.arctan2(q[3], q[0])  # rotation about +z only

        assert yaw(wxyz) - yaw(wxyz0) == pytest.approx(0.5, abs=1e-9)
        # the target moved too; tracking it exactly gives relative_q = 0 and the q = 0 image
        t = w.target_q()
        assert t[3] == pytest.approx(0.5)
        w.set_turntable_angle(0.0)
        w.move_to(np.zeros(4))
        ref = w.window()
        w.set_turntable_angle(0.5)
        w.move_to(t)
        assert np.allclose(w.relative_q(), 0, atol=1e-9)
        moved = w.window().astype(float)
        assert np.abs(moved - ref).mean() < 3.0


def test_turntable_arc_of_90_degrees_is_reachable():
    with rig.World(rig.RigConfig(scene="socket", window_px=96)) as w:
        for a in np.radians(np.linspace(0, 90, 10)):
            w.set_turntable_angle(a)
            w.move_to(w.target_q())
            assert w.window().std() > 10


# ---------------------------------------------------------------- user meshes
def test_user_mesh_loads_and_renders(tmp_path):
    m = trimesh.creation.box(extents=(0.08, 0.08, 0.01))
    for i, (x, y) in enumerate([(-0.01, 0.005), (0.008, -0.006), (0.0, 0.012)]):
        c = trimesh.creation.cylinder(radius=0.003 + 0.001 * i, height=0.02)
        c.apply_translation((x, y, 0.0))
        m = trimesh.util.concatenate([m, c])
    path = tmp_path / "part.stl"
    m.export(path)
    with rig.World(rig.RigConfig(mesh_path=path)) as w:
        assert w.config.scene == "mesh"
        w.move_to(np.zeros(4))
        img = w.window()
        w.move_to([0.001, 0.0, 0.0, 0.0])
        img2 = w.window()
    assert img.shape == (128, 128) and img.std() > 5
    assert np.abs(img.astype(float) - img2).mean() > 1.0


def test_user_mesh_missing_or_bad_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        rig.World(rig.RigConfig(mesh_path=tmp_path / "nope.obj"))
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"this is not a mesh")
    with pytest.raises(ValueError, match="mesh"):
        rig.World(rig.RigConfig(mesh_path=bad))


# ---------------------------------------------------------------- acquisition
def test_acquire_two_workers_equals_one_and_reports_progress():
    cfg = rig.RigConfig(scene="pcb", window_px=96)
    qs = np.array([[x, y] for x in (-0.004, 0.0, 0.004) for y in (-0.003, 0.0, 0.003, 0.006)])
    seen: list[tuple[int, int]] = []
    one = rig.acquire(cfg, qs, workers=1, chunk=4, progress=lambda d, n: seen.append((d, n)))
    two = rig.acquire(cfg, qs, workers=2, chunk=4)
    assert one.shape == (12, 96, 96)
    assert np.array_equal(one, two)
    assert seen[-1] == (12, 12) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    with rig.World(cfg) as w:
        w.move_to(qs[5])
        assert np.array_equal(w.window(), one[5])


def test_acquire_cancel_and_bad_q():
    cfg = rig.RigConfig(scene="pcb", window_px=96)
    ev = threading.Event()
    ev.set()
    with pytest.raises(rig.Cancelled):
        rig.acquire(cfg, np.zeros((40, 2)), workers=1, cancel=ev)
    with pytest.raises(rig.Unreachable):
        rig.acquire(cfg, np.array([[0.0, 0.0], [1.0, 0.0]]), workers=1)


# ---------------------------------------------------------------- config, frames, files
def test_config_validation():
    with pytest.raises(ValueError, match="unknown scene"):
        rig.RigConfig(scene="moon")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="window_px"):
        rig.RigConfig(window_px=3)
    with pytest.raises(ValueError, match="supersample"):
        rig.RigConfig(supersample=0)
    with pytest.raises(ValueError, match="mesh_path"):
        rig.RigConfig(scene="mesh")
    with pytest.raises(ValueError, match="unknown scene"):
        rig.scene_defaults("moon")
    for kw, msg in [
        ({"exposure": 0.0}, "exposure"),
        ({"exposure": float("nan")}, "exposure"),
        ({"exposure": 100.0}, "exposure"),
        ({"auto_exposure_target": 0.0}, "auto_exposure_target"),
        ({"auto_exposure_target": 1.5}, "auto_exposure_target"),
        ({"auto_exposure_percentile": 0.0}, "auto_exposure_percentile"),
        ({"auto_exposure_step_ev": -0.1}, "auto_exposure_step_ev"),
        ({"auto_exposure": "yes"}, "auto_exposure"),
        ({"noise_seed": -1}, "noise_seed"),
        ({"noise_seed": 1.5}, "noise_seed"),
        ({"noise_seed": True}, "noise_seed"),
    ]:
        with pytest.raises(ValueError, match=msg):
            rig.RigConfig(**kw)  # type: ignore[arg-type]


def test_scene_defaults_are_the_papers():
    d = rig.scene_defaults("pcb")
    assert d.dofs == ("x", "y") and d.grid == 21 and d.window_px == 128 and d.dims == 15
    d = rig.scene_defaults("hole-slot")
    assert d.dofs == ("x", "y", "theta") and d.grid == 11 and d.dims == 10
    assert d.half_range[2] == pytest.approx(np.radians(10))
    d = rig.scene_defaults("socket")
    assert d.grid == 13 and d.window_px == 96


def test_quaternion_conventions():
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        assert np.allclose(wxyz_to_xyzw(xyzw_to_wxyz(q)), q)
        assert np.allclose(xyzw_to_wxyz(q), [q[3], q[0], q[1], q[2]])
        T = matrix_from_pose([1, 2, 3], q)
        assert np.allclose(T[:3, :3], np.reshape(p.getMatrixFromQuaternion(q.tolist()), (3, 3)))
        pos, q2 = pose_from_matrix(T)
        assert np.allclose(pos, [1, 2, 3]) and (np.allclose(q2, q) or np.allclose(q2, -q))


def test_camera_state_looks_down(quiet_pcb):
    quiet_pcb.move_to(np.zeros(4))
    c = quiet_pcb.camera()
    R = matrix_from_pose(c.position, wxyz_to_xyzw(c.wxyz))[:3, :3]
    assert np.allclose(R[:, 2], [0, 0, -1])  # optical axis = world -z
    look, _ = quiet_pcb.object_pose()
    assert c.position[2] - look[2] == pytest.approx(0.12 + 0.0016)


def test_committed_urdf_is_current():
    assert rig.urdf_path().read_text() == robot.urdf_text()


def test_save_snapshot(tmp_path, quiet_pcb):
    import cv2

    a, b = rig.save_snapshot(quiet_pcb.capture(), tmp_path / "snap.png")
    assert cv2.imread(str(a), cv2.IMREAD_UNCHANGED).shape == (128, 128)
    assert cv2.imread(str(b)).shape == (192, 256, 3)
    with pytest.raises(ValueError, match="png"):
        rig.save_snapshot(quiet_pcb.capture(), tmp_path / "snap.jpg")


def test_rig_imports_neither_eigenspace_nor_viser():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('eigenspace', 'viser', 'app'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import rig, rig.bench\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_window_footprint_stays_inside_the_object_over_the_learning_range(world):
    """The window's corner rays hit the object's top face at every corner of the learning range."""
    from rig import scenes

    size = {"pcb": scenes.PCB_SIZE, "hole-slot": scenes.BLOCK, "socket": scenes.PLATE}[
        world.config.scene
    ]
    d = rig.scene_defaults(world.config.scene)
    n = world.config.window_px
    for signs in np.ndindex(*(2,) * len(d.dofs)):
        q = [(2 * s - 1) * h for s, h in zip(signs, d.half_range, strict=True)]
        world.move_to(q)
        c = world.camera()
        T_wc = matrix_from_pose(c.position, wxyz_to_xyzw(c.wxyz))
        pos, wxyz = world.object_pose()
        T_wo = matrix_from_pose(pos, wxyz_to_xyzw(wxyz))
        T_oc = np.linalg.inv(T_wo) @ T_wc
        for u in (c.cx - n / 2, c.cx + n / 2):
            for v in (c.cy - n / 2, c.cy + n / 2):
                ray = T_oc[:3, :3] @ np.array([(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0])
                t = (size[2] - T_oc[2, 3]) / ray[2]
                hit = T_oc[:3, 3] + t * ray
                assert abs(hit[0]) < size[0] / 2 - 1e-3 and abs(hit[1]) < size[1] / 2 - 1e-3, (
                    q,
                    hit,
                )
    world.move_to(np.zeros(4))
    # at q = 0 the 128-px window spans 32 mm (0.25 mm/px)
    assert world.metres_per_pixel() * 128 == pytest.approx(0.032)


def test_world_is_usable_from_another_thread_one_at_a_time(quiet_pcb):
    quiet_pcb.move_to(np.zeros(4))
    ref = quiet_pcb.window()
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("img", quiet_pcb.window()))
    t.start()
    t.join()
    assert np.array_equal(out["img"], ref)


@pytest.mark.slow
def test_acquire_paper_grid_two_workers_equals_one_and_cancels():
    from rig.bench import grid_qs

    cfg = rig.RigConfig(scene="pcb")
    qs = grid_qs("pcb")
    assert qs.shape == (441, 2)
    one = rig.acquire(cfg, qs, workers=1)
    two = rig.acquire(cfg, qs, workers=2)
    assert np.array_equal(one, two)
    ev = threading.Event()

    def progress(done: int, total: int) -> None:
        if done >= 32:
            ev.set()

    with pytest.raises(rig.Cancelled):
        rig.acquire(cfg, qs, workers=2, progress=progress, cancel=ev)


def test_perturbations_empty_scene_and_tilted_light():
    with rig.World(rig.RigConfig(scene="hole-slot", noise=False)) as w:
        ref = w.window().astype(float)
    with rig.World(rig.RigConfig(scene="hole-slot", noise=False, empty=True)) as w:
        empty = w.window().astype(float)
    with rig.World(rig.RigConfig(scene="hole-slot", noise=False, light_tilt_deg=10.0)) as w:
        tilted = w.window().astype(float)
    # bare grey table: only the smooth hand-light fall-off, no texture
    assert np.abs(np.diff(empty, axis=1)).mean() < 1.0 < np.abs(np.diff(ref, axis=1)).mean()
    assert 40 < empty.mean() < 220
    assert np.abs(tilted - ref).mean() > 1.0
    with pytest.raises(ValueError, match="light_tilt_deg"):
        rig.RigConfig(light_tilt_deg=120.0)


def test_leaving_hidden_bodies_out_changes_no_pixel(world, monkeypatch):
    """Bodies under the object are skipped only while the window cannot see them."""
    d = rig.scene_defaults(world.config.scene)
    q = [0.7 * h for h in d.half_range]
    world.move_to(q)
    assert world._window_on_object()
    fast = world.window()
    monkeypatch.setattr(world, "_window_on_object", lambda: False)
    full = world.window()
    world.move_to(np.zeros(4))
    assert np.array_equal(fast, full)


def test_temporal_noise_varies_per_frame_but_is_reproducible():
    cfg = rig.RigConfig(scene="pcb", window_px=96, temporal_noise=True)
    runs = []
    for _ in range(2):
        with rig.World(cfg) as w:
            runs.append([w.window(), w.window()])
    assert not np.array_equal(runs[0][0], runs[0][1])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.abs(runs[0][0].astype(float) - runs[0][1]).mean() < 3.0


def test_ambient_property_reports_the_coefficient_in_use():
    with rig.World(rig.RigConfig(scene="pcb", noise=False)) as w:
        default = w.ambient
    with rig.World(rig.RigConfig(scene="pcb", noise=False, ambient=0.4)) as w:
        assert w.ambient == 0.4
    assert 0.0 < default < 0.4
