"""The Camera and Robot seams (app.devices): protocols without pybullet, the simulator behind them."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections.abc import Iterator, Sequence

import numpy as np
import pytest
from numpy.typing import ArrayLike, NDArray

import rig
from app.devices import Camera, Robot, Unreachable
from app.devices.simulated import SimulatedRig
from app.experiments.config import PositionConfig
from app.experiments.errors import ExperimentError
from app.experiments.learning import LoadedModel, learn, learn_config_for_scene, rig_config
from app.experiments.positioning import position, run_trial

CONFIG = learn_config_for_scene(
    "pcb", dofs=("x", "y"), half_range=(0.008, 0.008), grid=(5, 5), window_px=64, dims=8,
    threshold_images=10, workers=1,
)  # fmt: skip


def test_protocols_and_real_devices_import_without_pybullet() -> None:
    code = textwrap.dedent(
        """
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {"pybullet", "rig", "viser"}:
                    raise ImportError(f"{name} imported")
        sys.meta_path.insert(0, Block())
        import app.devices
        from app.devices import Camera, Robot, Unreachable, DeviceError, Frame
        import app.devices.tcp_robot, app.devices.fake_robot, app.devices.opencv_camera
        print("ok")
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


@pytest.fixture(scope="module")
def world() -> Iterator[rig.World]:
    with rig.World(rig_config(CONFIG)) as w:
        yield w


def test_the_simulator_is_a_camera_and_a_robot(world: rig.World) -> None:
    sim = SimulatedRig(world)
    assert isinstance(sim, Camera) and isinstance(sim, Robot)
    q = np.array([0.002, -0.001, 0.0, 0.0])
    sim.move_to(q)
    np.testing.assert_allclose(sim.hand_q(), q, atol=1e-9)
    frame = sim.grab()
    assert frame.window.shape == (64, 64) and frame.window.dtype == np.uint8
    np.testing.assert_array_equal(frame.window, sim.window())
    assert frame.full is not None and frame.full.shape[0] > 64
    with pytest.raises(Unreachable):
        sim.move_to(np.array([2.0, 0.0, 0.0, 0.0]))  # 2 m: beyond the arm's reach
    with pytest.raises(Unreachable):
        sim.set_target(np.array([2.0, 0.0, 0.0, 0.0]))


class _CountingRobot:
    """A robot seen only through the protocol: forwards to the simulator, counts moves,
    refuses displacements beyond a limit (as a real robot's joint limits)."""

    def __init__(self, inner: SimulatedRig, limit_m: float = 1.0) -> None:
        self.inner, self.limit_m, self.moves = inner, limit_m, 0

    def move_to(self, q: ArrayLike) -> None:
        if np.max(np.abs(np.asarray(q)[:3])) > self.limit_m:
            raise Unreachable(f"{np.asarray(q).tolist()} beyond the +-{self.limit_m} m limit")
        self.moves += 1
        self.inner.move_to(q)

    def set_target(self, q: ArrayLike) -> None:
        self.inner.set_target(q)

    def hand_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        return self.inner.hand_q()


def test_learn_and_position_through_the_protocols_equal_the_simulator(world: rig.World) -> None:
    pool = learn(CONFIG)
    robot = _CountingRobot(SimulatedRig(world))
    seam = learn(CONFIG, robot=robot, camera=SimulatedRig(world))
    assert robot.moves == CONFIG.n_images + CONFIG.threshold_images
    np.testing.assert_array_equal(seam.model.eigenvalues, pool.model.eigenvalues)
    assert seam.model.threshold == pool.model.threshold
    loaded = LoadedModel(pool.model, CONFIG, None)
    pc = PositionConfig(trials=6, seed=2, workers=1)
    a = position(loaded, pc)
    b = position(loaded, pc, robot=robot, camera=SimulatedRig(world))
    np.testing.assert_array_equal(
        np.array([r.q_end for r in b.records]), np.array([r.q_end for r in a.records])
    )
    # a trial on a robot without the camera argument: the robot is the camera as well
    rec = run_trial(SimulatedRig(world), pool.model, CONFIG, pc, 0)
    np.testing.assert_array_equal(rec.q_end, a.records[0].q_end)


def test_learning_beyond_a_joint_limit_says_which_sample(world: rig.World) -> None:
    robot = _CountingRobot(SimulatedRig(world), limit_m=0.005)
    with pytest.raises(ExperimentError, match="learning sample 0 cannot be reached"):
        learn(CONFIG, robot=robot, camera=SimulatedRig(world))
