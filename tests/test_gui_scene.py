"""The 3-D scene: the rig's real bodies (meshes, turntable) and the robot's links, against
ground truth from the rig and from viser's own URDF update; real viser server, no browser."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from app.gui.scene_view import SceneView, ViewFrame, scene_parts


def _T(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def _visual(T: np.ndarray, **extra: Any) -> dict[str, Any]:
    import viser.transforms as tf

    wxyz = tf.SO3.from_matrix(T[:3, :3]).wxyz
    return {"position": T[:3, 3].copy(), "wxyz": wxyz, "rgba": (1, 1, 1, 1), **extra}


def _pose_matrix(position: Any, wxyz: Any) -> np.ndarray:
    import viser.transforms as tf

    return np.asarray(
        tf.SE3.from_rotation_and_translation(
            tf.SO3(np.asarray(wxyz, float)), np.asarray(position, float)
        ).as_matrix()
    )


def test_scene_parts_finds_the_moving_bodies_and_their_pose_on_the_object() -> None:
    rng = np.random.default_rng(3)
    c = np.array([0.42, 0.0, 0.0])  # turntable centre

    def turn(a: float) -> np.ndarray:
        T = _T(a, (0.0, 0.0, 0.0))
        T[:3, 3] = c - T[:3, :3] @ c
        return T

    T_wo0 = _T(-0.785, (0.505, -0.085, 0.03))  # the object at rest
    T_op = _T(rng.uniform(-1, 1), tuple(rng.uniform(-0.05, 0.05, 3)))  # a part on it
    T_table = _T(0.0, (0.3, 0.0, -0.01))
    a = 0.37
    now = [
        _visual(T_table, box_half_extents=(0.8, 0.8, 0.01)),
        _visual(turn(a) @ T_wo0, mesh="/x/socket-0.obj", texture="/x/socket-0.png"),
        _visual(turn(a) @ T_wo0 @ T_op, cylinder=(0.16, 0.025)),
    ]
    turned = [
        _visual(T_table, box_half_extents=(0.8, 0.8, 0.01)),
        _visual(turn(a + 0.5) @ T_wo0, mesh="/x/socket-0.obj", texture="/x/socket-0.png"),
        _visual(turn(a + 0.5) @ T_wo0 @ T_op, cylinder=(0.16, 0.025)),
    ]
    T_wo = turn(a) @ T_wo0
    import viser.transforms as tf

    pose = (T_wo[:3, 3], tf.SO3.from_matrix(T_wo[:3, :3]).wxyz)
    parts = scene_parts(now, turned, pose)
    assert [p.moves for p in parts] == [False, True, True]
    np.testing.assert_allclose(parts[0].T, T_table, atol=1e-12)  # static: world pose
    np.testing.assert_allclose(parts[1].T, np.eye(4), atol=1e-9)  # the object itself
    np.testing.assert_allclose(parts[2].T, T_op, atol=1e-9)  # recovered T_object_part
    assert parts[1].mesh == "/x/socket-0.obj" and parts[1].texture == "/x/socket-0.png"
    assert parts[2].cylinder == (0.16, 0.025) and parts[0].box_half_extents == (0.8, 0.8, 0.01)
    assert len({p.name for p in parts}) == 3
    with pytest.raises(ValueError, match="differ in length"):
        scene_parts(now, turned[:2], pose)


def _on_worker(app: Any, fn: Any) -> Any:
    from app.gui.jobs import Job

    out: list[Any] = []
    done = threading.Event()

    def job(_cancel: threading.Event) -> None:
        try:
            out.append(fn(app.world))
        finally:
            done.set()

    assert app.runner.submit(Job("test", job, cancellable=False))
    assert done.wait(30) and app.wait_idle(30)
    return out[0]


@pytest.fixture
def socket_app() -> Iterator[Any]:
    from app.gui.app import App, GuiOptions
    from app.gui.browser import free_port

    a = App(GuiOptions(scene="socket", grid=3, window_px=32, dims=3, workers=1), port=free_port())
    try:
        assert a.wait_idle(90), "the socket scene never loaded"
        assert not a.state.errors, a.state.errors
        yield a
    finally:
        a.stop()


def test_socket_scene_draws_the_rig_bodies_and_they_turn_with_the_turntable(
    socket_app: Any,
) -> None:
    app = socket_app
    view: SceneView = app.scene_view
    kinds = sorted(type(n).__name__ for n in view._object_nodes)
    assert kinds == ["BoxHandle", "CylinderHandle", "GlbHandle"], kinds
    glb = next(n for n in view._object_nodes if type(n).__name__ == "GlbHandle")
    assert b"image/png" in glb.glb_data[:4096], "the socket's texture is not in its mesh"
    disc = next(n for n in view._object_nodes if type(n).__name__ == "CylinderHandle")
    assert disc.radius == pytest.approx(0.16)
    statics = [type(n).__name__ for n in view._static_nodes]
    assert statics == ["BoxHandle"] and view._static_nodes[0].dimensions == pytest.approx(
        (1.6, 1.6, 0.02)
    )

    def drawn_world_poses() -> list[np.ndarray]:
        T_wo = _pose_matrix(view.object_frame.position, view.object_frame.wxyz)
        return [T_wo @ _pose_matrix(n.position, n.wxyz) for n in view._object_nodes]

    def rig_poses(angle: float) -> Any:
        def fn(world: Any) -> Any:
            world.set_turntable_angle(angle)
            try:
                vis = [v for v in world.object_visuals() if "box_half_extents" not in v or
                       v["box_half_extents"][0] < 0.5]  # fmt: skip
                frame = ViewFrame(object_pose=world.object_pose())
            finally:
                world.set_turntable_angle(0.0)
            return [_pose_matrix(v["position"], v["wxyz"]) for v in vis], frame

        return _on_worker(app, fn)

    for angle in (0.0, 0.6):
        truth, frame = rig_poses(angle)
        view.update(frame)  # what the view thread does with a tracking frame
        drawn = drawn_world_poses()
        assert len(drawn) == len(truth)
        for d, t in zip(drawn, truth, strict=True):
            np.testing.assert_allclose(d, t, atol=1e-6)


@pytest.mark.parametrize("robot", ["scara", "arm6"])
def test_joint_poser_matches_viser_urdf_update(robot: str) -> None:
    import viser

    import rig
    from app.gui.browser import free_port

    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        view = SceneView(server, rig.urdf_path(robot))
        drawn = view._robot
        assert drawn is not None and drawn.poser is not None, (
            "viser's URDF internals changed: the fast path is off"
        )
        poser = drawn.poser
        lo, hi = (np.array(v, dtype=np.float64) for v in zip(
            *view.robot.get_actuated_joint_limits().values(), strict=True))  # fmt: skip
        lo, hi = np.where(np.isfinite(lo), lo, -3.0), np.where(np.isfinite(hi), hi, 3.0)
        rng = np.random.default_rng(0)
        frames = view.robot._joint_frames
        for i in range(6):
            cfg = rng.uniform(lo, hi)
            if i == 3:
                cfg[1] = poser._last[1]  # an unchanged joint sends nothing and stays right
            poser.update(cfg)
            ours = [(np.array(f.position), np.array(f.wxyz)) for f in frames]
            view.robot.update_cfg(cfg)
            theirs = [(np.array(f.position), np.array(f.wxyz)) for f in frames]
            for (p, q), (p2, q2) in zip(ours, theirs, strict=True):
                np.testing.assert_allclose(p, p2, atol=1e-9)
                assert min(np.abs(q - q2).max(), np.abs(q + q2).max()) < 1e-9
    finally:
        server.stop()


def test_the_drawn_robot_is_replaced_by_another_urdf() -> None:
    import viser

    import rig
    from app.gui.browser import free_port

    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        view = SceneView(server, rig.urdf_path("scara"))
        scara = view.robot
        view.set_robot(rig.urdf_path("scara"))
        assert view.robot is scara  # the same URDF is not reloaded
        view.set_robot(rig.urdf_path("arm6"))
        assert view.robot is not scara
        assert len(view.robot.get_actuated_joint_names()) == 6
        assert len(scara.get_actuated_joint_names()) == 4
        # a frame of the arm's joints poses the arm's links (names unknown to it are ignored)
        names = view.robot.get_actuated_joint_names()
        view.update(ViewFrame(joints={n: 0.3 for n in names}))
        assert np.allclose(view._robot.poser._last, 0.3)
    finally:
        server.stop()
