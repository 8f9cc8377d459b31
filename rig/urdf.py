"""A small URDF writer over ``xml.etree`` and the hand both robots carry.

Only what the rig's robots need: links with primitive visuals (box, cylinder)
and a token inertial, revolute / prismatic / fixed joints. Numbers are written
with 9 significant digits (sub-nanometre, sub-nanoradian for this rig).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

__all__ = ["Box", "Cylinder", "UrdfWriter", "hand_visuals", "write_urdf"]

Vec3 = tuple[float, float, float]

# Colours of the rig's robots (r g b a).
GREY = (0.75, 0.76, 0.78, 1.0)
DARK = (0.25, 0.26, 0.28, 1.0)
WHITE = (0.93, 0.93, 0.9, 1.0)
BLACK = (0.08, 0.08, 0.09, 1.0)
LAMP = (1.0, 0.95, 0.7, 1.0)


def _num(v: float) -> str:
    return f"{float(v):.9g}"


def _vec(v: Sequence[float]) -> str:
    return " ".join(_num(x) for x in v)


@dataclass(frozen=True)
class Box:
    """Box visual: full ``size`` (3,) [m] centred at ``xyz`` in the link frame."""

    size: Vec3
    xyz: Vec3
    rgba: tuple[float, float, float, float]
    rpy: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Cylinder:
    """Cylinder visual along the local z axis: ``radius``, ``length`` [m], centred at ``xyz``."""

    radius: float
    length: float
    xyz: Vec3
    rgba: tuple[float, float, float, float]
    rpy: Vec3 = (0.0, 0.0, 0.0)


class UrdfWriter:
    """Builds one ``<robot>`` element; :meth:`text` gives the document."""

    def __init__(self, name: str) -> None:
        self.root = ET.Element("robot", name=name)
        self._materials: set[str] = set()

    def link(self, name: str, mass: float, visuals: Sequence[Box | Cylinder] = ()) -> None:
        """Add link ``name`` of ``mass`` [kg] (token inertia) with ``visuals``."""
        link = ET.SubElement(self.root, "link", name=name)
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "mass", value=_num(mass))
        ET.SubElement(
            inertial, "inertia", ixx="0.01", ixy="0", ixz="0", iyy="0.01", iyz="0", izz="0.01"
        )
        for v in visuals:
            vis = ET.SubElement(link, "visual")
            ET.SubElement(vis, "origin", xyz=_vec(v.xyz), rpy=_vec(v.rpy))
            geom = ET.SubElement(vis, "geometry")
            if isinstance(v, Box):
                ET.SubElement(geom, "box", size=_vec(v.size))
            else:
                ET.SubElement(geom, "cylinder", radius=_num(v.radius), length=_num(v.length))
            mat_name = "rgba_" + "_".join(_num(c).replace(".", "p") for c in v.rgba)
            mat = ET.SubElement(vis, "material", name=mat_name)
            ET.SubElement(mat, "color", rgba=_vec(v.rgba))

    def joint(
        self,
        name: str,
        kind: Literal["revolute", "prismatic", "fixed"],
        parent: str,
        child: str,
        xyz: Sequence[float],
        *,
        rpy: Sequence[float] = (0.0, 0.0, 0.0),
        axis: Sequence[float] | None = None,
        limit: tuple[float, float, float] | None = None,
    ) -> None:
        """Add a joint; ``limit`` is (lower, upper [rad or m], velocity [rad/s or m/s])."""
        j = ET.SubElement(self.root, "joint", name=name, type=kind)
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=child)
        ET.SubElement(j, "origin", xyz=_vec(xyz), rpy=_vec(rpy))
        if kind != "fixed":
            if axis is None or limit is None:
                raise ValueError(f"joint {name!r} of type {kind!r} needs an axis and a limit")
            ET.SubElement(j, "axis", xyz=_vec(axis))
            lo, hi, vel = limit
            ET.SubElement(
                j, "limit", lower=_num(lo), upper=_num(hi), effort="100", velocity=_num(vel)
            )

    def text(self) -> str:
        """The URDF document (indented, with an XML declaration, trailing newline)."""
        tree = ET.ElementTree(self.root)
        ET.indent(tree, space="  ")
        return '<?xml version="1.0"?>\n' + ET.tostring(self.root, encoding="unicode") + "\n"


def hand_visuals(
    tool_drop: float, camera_offset: np.ndarray, light_offset: np.ndarray
) -> list[Box | Cylinder]:
    """The hand in the wrist-flange frame (z up, gripper hanging along -z).

    Parameters
    ----------
    tool_drop : flange -> gripper tip [m] (along -z).
    camera_offset : (3,) camera optical centre in the flange frame [m].
    light_offset : (3,) hand light in the flange frame [m].
    """
    wrist_len = 0.03
    finger = tool_drop - wrist_len
    cam, lamp = camera_offset, light_offset
    return [
        Cylinder(0.03, wrist_len, (0.0, 0.0, -wrist_len / 2), DARK),
        Box((0.06, 0.02, 0.01), (0.03, 0.0, -0.005), DARK),
        Box((0.02, 0.03, 0.012), (0.0, 0.03, -0.006), DARK),
        Cylinder(0.006, 0.02, (float(lamp[0]), float(lamp[1]), float(lamp[2]) + 0.01), LAMP),
        Box((0.012, 0.02, finger), (0.0, 0.008, -(tool_drop + wrist_len) / 2), BLACK),
        Box((0.012, 0.02, finger), (0.0, -0.008, -(tool_drop + wrist_len) / 2), BLACK),
        Cylinder(0.012, 0.03, (float(cam[0]), float(cam[1]), float(cam[2]) + 0.015), BLACK),
    ]


def write_urdf(text: str, asset: str, path: Path | None = None) -> Path:
    """Write a robot's URDF ``text`` to ``path`` and return it.

    Parameters
    ----------
    text : str
        The document (``rig.robot.urdf_text()``, ``rig.arm6.urdf_text()``).
    asset : str
        Its package asset name (e.g. ``"robot/arm6.urdf"``): the default path is
        the source tree's ``rig/data/<asset>``, the file ``rig.asset_path`` ships.
    path : Path, optional
        Somewhere else to write it.
    """
    if path is None:
        path = Path(__file__).resolve().parent / "data" / asset
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
