"""The TCP robot adapter against the fake robot server on 127.0.0.1 (real sockets)."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from numpy.typing import NDArray

import rig
from app.devices import DeviceError, Frame, Robot, Unreachable
from app.devices.fake_robot import FakeRobotServer
from app.devices.tcp_robot import TcpRobot, parse_address
from app.experiments.config import PositionConfig
from app.experiments.errors import ConfigError
from app.experiments.learning import LoadedModel, learn, learn_config_for_scene, rig_config
from app.experiments.positioning import position


@pytest.fixture
def server() -> Iterator[FakeRobotServer]:
    with FakeRobotServer({"x_mm": 20.0, "y_mm": 20.0, "theta_deg": 10.0}) as s:
        yield s


def test_moves_and_where(server: FakeRobotServer) -> None:
    with TcpRobot(server.address) as robot:
        assert isinstance(robot, Robot)
        assert robot.dofs == ("x", "y", "theta") and robot.width == 4
        robot.move_to([0.0015, -0.002, 0.0, math.radians(3.0)])
        assert server.q == pytest.approx({"x_mm": 1.5, "y_mm": -2.0, "theta_deg": 3.0})
        np.testing.assert_allclose(
            robot.hand_q(), [0.0015, -0.002, 0.0, math.radians(3.0)], rtol=0, atol=1e-15
        )
        robot.set_target([0.001, 0.0, 0.0, 0.0])
        assert server.requests[-1] == {"op": "target", "q": {"x_mm": 1.0, "y_mm": 0.0,
                                                             "theta_deg": 0.0}}  # fmt: skip
        assert server.q["x_mm"] == 1.0


def test_limits_refuse_and_nothing_moves(server: FakeRobotServer) -> None:
    with TcpRobot(server.address) as robot:
        robot.move_to([0.005, 0.0, 0.0, 0.0])
        with pytest.raises(Unreachable, match="y_mm=25 is beyond the joint limit"):
            robot.move_to([0.0, 0.025, 0.0, 0.0])
        with pytest.raises(Unreachable, match="theta_deg"):
            robot.set_target([0.0, 0.0, 0.0, math.radians(11.0)])
        assert server.q["x_mm"] == 5.0 and server.q["y_mm"] == 0.0
        # a DOF the robot does not have is refused before anything is sent
        n = len(server.requests)
        with pytest.raises(Unreachable, match="not z_mm"):
            robot.move_to([0.0, 0.0, 0.001, 0.0])
        assert len(server.requests) == n
        robot.move_to([0.0, 0.0, 0.0, 0.0])  # still connected after the refusals
        assert server.q["x_mm"] == 0.0


def test_a_server_that_disconnects_is_a_device_error() -> None:
    with FakeRobotServer(disconnect_after=3) as server, TcpRobot(server.address) as robot:
        robot.move_to([0.001, 0.0, 0.0, 0.0])
        robot.hand_q()
        with pytest.raises(DeviceError, match="closed the connection"):
            robot.move_to([0.002, 0.0, 0.0, 0.0])
        assert server.q["x_mm"] == 1.0  # the unanswered request did not move it


def test_bad_addresses_and_wrong_servers() -> None:
    for bad in ("127.0.0.1:5555", "tcp://127.0.0.1", "http://127.0.0.1:80", "tcp://:5555"):
        with pytest.raises(ConfigError, match="tcp://HOST:PORT"):
            parse_address(bad)
    with socket.socket() as s:  # a port with nothing listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match="cannot connect to the robot"):
        TcpRobot(f"tcp://127.0.0.1:{port}", timeout_s=2.0)
    with socket.socket() as listener:  # a server that answers something else
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        import threading

        def _answer() -> None:
            conn, _ = listener.accept()
            with conn:
                conn.recv(100)
                conn.sendall(b'{"ok": true, "protocol": 7}\n')

        t = threading.Thread(target=_answer)
        t.start()
        with pytest.raises(ConfigError, match="does not speak the eigenservo robot protocol 1"):
            TcpRobot(f"tcp://127.0.0.1:{listener.getsockname()[1]}", timeout_s=5.0)
        t.join()


class _CameraOnTheFakeRobot:
    """The simulator's camera placed where the fake robot says it is (the hand carries it)."""

    def __init__(self, server: FakeRobotServer, world: rig.World) -> None:
        self.server, self.world = server, world

    def _place(self) -> None:
        q = self.server.q
        self.world.move_to(np.array([q["x_mm"] * 1e-3, q["y_mm"] * 1e-3, 0.0, 0.0]), teleport=True)

    def window(self) -> NDArray[np.uint8]:
        self._place()
        return self.world.window()

    def grab(self) -> Frame:
        return Frame(self.window(), 0.0)


def test_positioning_over_tcp_equals_the_simulator() -> None:
    """Trials on the TCP robot (with the simulated camera it carries) end where the
    simulator's do, to the mm/deg round trip of the protocol's JSON."""
    config = learn_config_for_scene(
        "pcb", dofs=("x", "y"), half_range=(0.008, 0.008), grid=(5, 5), window_px=64, dims=8,
        threshold_images=0, workers=1,
    )  # fmt: skip
    res = learn(config)
    loaded = LoadedModel(res.model, config, None)
    pc = PositionConfig(trials=5, seed=4, workers=1)
    sim = position(loaded, pc)
    with (
        FakeRobotServer({"x_mm": 20.0, "y_mm": 20.0}) as server,
        TcpRobot(server.address) as robot,
        rig.World(rig_config(config)) as world,
    ):
        tcp = position(loaded, pc, robot=robot, camera=_CameraOnTheFakeRobot(server, world))
    a = np.array([r.q_end for r in sim.records])
    b = np.array([r.q_end for r in tcp.records])
    np.testing.assert_allclose(b * 1e3, a * 1e3, rtol=0, atol=1e-9)
    assert sum(r.iterations for r in tcp.records) == sum(r.iterations for r in sim.records) > 0
