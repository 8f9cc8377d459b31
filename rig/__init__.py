"""The simulated hand-eye rig (pybullet, TinyRenderer in DIRECT mode).

An Adept-like SCARA arm with a camera and a light on the hand, the paper's
objects (``pcb``, ``hole-slot``, ``socket`` on a motorised turntable) and user
meshes. Metres and radians throughout; ``q = (x, y, z, theta)`` is the tool's
displacement from the desired pose. Never imports eigenspace or viser.
"""

from . import frames
from .acquire import acquire
from .camera import CameraState, Intrinsics
from .config import (
    AUTO_EXPOSURE_LIMITS,
    SCENES,
    Cancelled,
    RigConfig,
    SceneDefaults,
    scene_defaults,
)
from .data import AssetMissing, asset_path
from .robot import Unreachable, urdf_path
from .snapshot import save_snapshot
from .world import Capture, World

__all__ = [
    "AUTO_EXPOSURE_LIMITS",
    "SCENES",
    "AssetMissing",
    "CameraState",
    "Cancelled",
    "Capture",
    "Intrinsics",
    "RigConfig",
    "SceneDefaults",
    "Unreachable",
    "World",
    "acquire",
    "asset_path",
    "frames",
    "save_snapshot",
    "scene_defaults",
    "urdf_path",
]
