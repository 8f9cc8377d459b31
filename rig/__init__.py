"""The simulated hand-eye rig (pybullet, TinyRenderer in DIRECT mode).

An Adept-like SCARA arm or a Puma-like six-axis arm (``RigConfig.robot``)
with a camera and a light on the hand, the paper's objects (``pcb``,
``hole-slot``, ``socket`` on a motorised turntable) and user meshes. Metres and
radians throughout; ``q`` is the camera's displacement from the desired pose
over named DOFs (``rig.displacement``: x, y, z, theta on both robots, rx, ry,
rz on the arm). Never imports eigenspace or viser.
"""

from . import frames
from .acquire import acquire, acquire_sets
from .camera import CameraState, Intrinsics, sensor_noise_var
from .config import (
    AUTO_EXPOSURE_LIMITS,
    DOF_NAMES,
    ROBOTS,
    SCENES,
    Cancelled,
    RigConfig,
    RobotName,
    SceneDefaults,
    scene_defaults,
)
from .data import AssetMissing, asset_path
from .robot import Unreachable
from .robots import ROBOT_DOFS, urdf_path
from .snapshot import save_snapshot
from .user_mesh import MeshPart, UserObject, check_window_on_object, load_user_object
from .world import Capture, World

__all__ = [
    "AUTO_EXPOSURE_LIMITS",
    "DOF_NAMES",
    "ROBOTS",
    "ROBOT_DOFS",
    "SCENES",
    "AssetMissing",
    "CameraState",
    "Cancelled",
    "Capture",
    "Intrinsics",
    "MeshPart",
    "RigConfig",
    "RobotName",
    "SceneDefaults",
    "Unreachable",
    "UserObject",
    "World",
    "acquire",
    "acquire_sets",
    "asset_path",
    "check_window_on_object",
    "frames",
    "load_user_object",
    "save_snapshot",
    "scene_defaults",
    "sensor_noise_var",
    "urdf_path",
]
