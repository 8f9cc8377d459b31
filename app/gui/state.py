"""The GUI's shared state and which controls can act in it.

One :class:`Availability` is computed from a :class:`Snapshot` of the state by
a pure function, so the rule "buttons that cannot act now are disabled" is
tested without a browser. Every browser tab sees the same state: viser GUI
handles made on the server are shared by all clients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "BUTTONS",
    "Availability",
    "Phase",
    "Snapshot",
    "availability",
]

Phase = Literal[
    "starting", "idle", "loading", "collecting", "training", "positioning", "batch", "tracking"
]

#: Button labels, exactly as the issue names them (users and tests find them by label).
BUTTONS: tuple[str, ...] = (
    "Collect learning images",
    "Cancel",
    "Train",
    "Save model",
    "Load model",
    "Position",
    "Insert",
    "Run trials",
    "Start tracking",
    "Stop tracking",
)


@dataclass(frozen=True)
class Snapshot:
    """What the enabling rules look at.

    Parameters
    ----------
    phase : Phase
        What the worker is doing now ("idle" when nothing runs).
    has_world : bool
        A scene is loaded in the rig.
    has_images : bool
        Learning images for the current scene and settings are collected.
    has_model : bool
        A trained (or loaded) model matches the current scene.
    can_track : bool
        The current scene has a turntable to track.
    can_insert : bool
        The current scene has a hole or holder to insert into (hole-slot, pcb).
    """

    phase: Phase
    has_world: bool
    has_images: bool
    has_model: bool
    can_track: bool
    can_insert: bool = False


@dataclass(frozen=True)
class Availability:
    """Enabled (True) or disabled for each button label and for the settings."""

    buttons: dict[str, bool]
    settings: bool

    def enabled(self, label: str) -> bool:
        return self.buttons[label]


def availability(s: Snapshot) -> Availability:
    """Which controls can act in state ``s``."""
    idle = s.phase == "idle" and s.has_world
    cancellable = s.phase in ("collecting", "batch", "positioning", "loading")
    buttons = {
        "Collect learning images": idle,
        "Cancel": cancellable,
        "Train": idle and s.has_images,
        "Save model": idle and s.has_model,
        "Load model": idle,
        "Position": idle and s.has_model,
        "Insert": idle and s.has_model and s.can_insert,
        "Run trials": idle and s.has_model,
        "Start tracking": idle and s.has_model and s.can_track,
        "Stop tracking": s.phase == "tracking",
    }
    return Availability(buttons=buttons, settings=idle)
