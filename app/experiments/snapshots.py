"""Render the camera at a displacement and save the window and full image as PNG."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import rig

from .errors import ConfigError

__all__ = ["snapshot"]


def snapshot(
    scene: str,
    q: Any,
    out: str | Path,
    *,
    window_px: int | None = None,
    seed: int = 0,
    noise: bool = True,
    turntable_angle_rad: float = 0.0,
    robot: str = "scara",
    mesh_path: str | Path | None = None,
    texture_path: str | Path | None = None,
    mesh_scale: float = 1.0,
) -> Any:
    """Render ``scene`` with the hand at displacement ``q`` and write PNGs via ``rig.save_snapshot``.

    Parameters
    ----------
    scene : str
        One of ``rig.SCENES``.
    q : array_like of shape (2,), (3,) or (4,), or mapping
        (x, y) [m], (x, y, theta) [m, m, rad] or (x, y, z, theta); or DOF name
        -> value (``rig.DOF_NAMES``: rx, ry, rz need ``robot="arm6"``).
    out : path
        The window PNG; the full image is written beside it (see ``rig.save_snapshot``).
    window_px : int, optional
        Window size (default: the scene's).
    seed, noise
        Sensor noise.
    turntable_angle_rad : float
        Turntable angle (scenes with a turntable).
    robot : {"scara", "arm6"}
        The arm carrying the camera.
    mesh_path, texture_path, mesh_scale
        A user object instead of ``scene`` (its own appearance unless
        ``texture_path`` is given; ``mesh_scale`` from the file's units to metres).
        A bad mesh raises before anything is written.

    Returns
    -------
    The value of ``rig.save_snapshot`` (the written path(s)).
    """
    if mesh_path is not None:
        scene = "mesh"
        obj = rig.load_user_object(mesh_path, texture_path, mesh_scale)
        rig.check_window_on_object(obj, window_px or rig.scene_defaults("mesh").window_px)
    elif scene not in rig.SCENES:
        raise ConfigError(f"unknown scene {scene!r} (choose one of {', '.join(rig.SCENES)})")
    if isinstance(q, Mapping):
        q4: Any = dict(q)
    else:
        q4 = _q4(np.asarray(q, dtype=float).ravel())
    kw: dict[str, Any] = {"scene": scene, "seed": seed, "noise": noise, "robot": robot}
    if robot not in rig.ROBOTS:
        raise ConfigError(f"unknown robot {robot!r} (choose one of {', '.join(rig.ROBOTS)})")
    if window_px is not None:
        kw["window_px"] = window_px
    if mesh_path is not None:
        kw.update(mesh_path=mesh_path, texture_path=texture_path, mesh_scale=mesh_scale)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with rig.World(rig.RigConfig(**kw)) as world:
        if turntable_angle_rad:
            world.set_turntable_angle(turntable_angle_rad)
        world.move_to(q4, teleport=True)
        return rig.save_snapshot(world.capture(), out)


def _q4(q: np.ndarray) -> np.ndarray:
    if q.size == 2:
        q4 = np.array([q[0], q[1], 0.0, 0.0])
    elif q.size == 3:
        q4 = np.array([q[0], q[1], 0.0, q[2]])
    elif q.size == 4:
        q4 = q
    else:
        raise ConfigError(f"q needs 2 (x,y), 3 (x,y,theta) or 4 values, got {q.size}")
    return q4
