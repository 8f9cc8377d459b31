"""Render the camera at a displacement and save the window and full image as PNG."""

from __future__ import annotations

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
) -> Any:
    """Render ``scene`` with the hand at displacement ``q`` and write PNGs via ``rig.save_snapshot``.

    Parameters
    ----------
    scene : str
        One of ``rig.SCENES``.
    q : array_like of shape (2,), (3,) or (4,)
        (x, y) [m], (x, y, theta) [m, m, rad] or (x, y, z, theta).
    out : path
        The window PNG; the full image is written beside it (see ``rig.save_snapshot``).
    window_px : int, optional
        Window size (default: the scene's).
    seed, noise
        Sensor noise.
    turntable_angle_rad : float
        Turntable angle (scenes with a turntable).

    Returns
    -------
    The value of ``rig.save_snapshot`` (the written path(s)).
    """
    if scene not in rig.SCENES:
        raise ConfigError(f"unknown scene {scene!r} (choose one of {', '.join(rig.SCENES)})")
    q = np.asarray(q, dtype=float).ravel()
    if q.size == 2:
        q4 = np.array([q[0], q[1], 0.0, 0.0])
    elif q.size == 3:
        q4 = np.array([q[0], q[1], 0.0, q[2]])
    elif q.size == 4:
        q4 = q
    else:
        raise ConfigError(f"q needs 2 (x,y), 3 (x,y,theta) or 4 values, got {q.size}")
    kw: dict[str, Any] = {"scene": scene, "seed": seed, "noise": noise}
    if window_px is not None:
        kw["window_px"] = window_px
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with rig.World(rig.RigConfig(**kw)) as world:
        if turntable_angle_rad:
            world.set_turntable_angle(turntable_angle_rad)
        world.move_to(q4, teleport=True)
        return rig.save_snapshot(world.capture(), out)


from ._callable import make_module_callable  # noqa: E402

make_module_callable(__name__, snapshot)
