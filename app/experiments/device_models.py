"""What a model learned on a real camera and robot records, and what commands refuse for it."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from .errors import ConfigError

__all__ = ["DEVICES_KEY", "refuse_other_options", "refuse_simulating", "window_centre"]

#: model metadata of ``learn --robot-at``: the camera, the robot and the window's centre
DEVICES_KEY = "eigenservo_devices"


def refuse_other_options(given: Iterable[str], allowed: Iterable[str], why: str) -> None:
    """A :class:`ConfigError` naming the given options (TOML keys) outside ``allowed``.

    ``why``: what they would not apply to, e.g. ``"a robot over TCP (--robot-at)"``.
    """
    ok = set(allowed)
    other = sorted(k for k in given if k not in ok)
    if other:
        flags = ", ".join("--" + k.replace("_", "-") for k in other)
        usable = ", ".join("--" + k.replace("_", "-") for k in sorted(ok))
        raise ConfigError(f"{flags} cannot be used with {why} (use {usable})")


def refuse_simulating(model: Any, path: object, command: str) -> None:
    """A :class:`ConfigError` if ``model`` was learned on a real robot (``learn --robot-at``).

    Its stored LearnConfig holds the simulator's defaults, not the user's object:
    simulating it would run on the pcb board and report nothing true.
    """
    meta: Mapping[str, Any] = getattr(model, "metadata", {}) or {}
    devices = meta.get(DEVICES_KEY)
    if devices:
        raise ConfigError(
            f"{path} was learned on a real robot ({devices.get('robot_at')}): run {command} "
            "there with --robot-at tcp://HOST:PORT --camera ..., not in the simulator"
        )


def window_centre(model: Any, given: tuple[float, float] | None) -> tuple[int, int] | None:
    """The window's centre in the camera frames: ``given``, else the one the model was learned at.

    A model learned with ``--robot-at --camera --window-at X,Y`` (or from a
    folder of full frames with ``--window-at``) records it; None: the frame's centre.
    """
    if given is not None:
        return round(given[0]), round(given[1])
    meta: Mapping[str, Any] = getattr(model, "metadata", {}) or {}
    devices = (meta.get(DEVICES_KEY) or {}).get("window_at_px")
    if devices is not None:
        return round(devices[0]), round(devices[1])
    learned = (meta.get("eigenservo_learn_config") or {}).get("window_centers_px")
    recorded = (meta.get("eigenservo_recorded") or {}).get("window_at_px")
    if learned is not None and len(learned) == 1:
        x, y = learned[0]
        return round(x), round(y)
    if recorded is not None:
        return round(recorded[0]), round(recorded[1])
    return None
