"""Hand-over points between the control loop and the viewer.

The control loop must never wait on the GUI: a newer image replaces an older
one rather than queueing. A :class:`LatestSlot` holds at
most one value: ``put`` overwrites whatever the viewer has not yet taken, and
``take`` hands the newest value over exactly once. Both are O(1) and never
block beyond a short lock.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

__all__ = ["LatestSlot"]

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """A one-element mailbox that keeps only the newest value.

    Attributes
    ----------
    n_put, n_taken, n_dropped : int
        Counters: values offered, values handed over, values overwritten
        before anyone took them (dropped frames).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._has = False
        self._event = threading.Event()
        self.n_put = 0
        self.n_taken = 0
        self.n_dropped = 0

    def put(self, value: T) -> None:
        """Offer ``value``, replacing an untaken older one (never blocks)."""
        with self._lock:
            if self._has:
                self.n_dropped += 1
            self._value = value
            self._has = True
            self.n_put += 1
            self._event.set()

    def take(self) -> T | None:
        """The newest untaken value, or None if nothing new arrived since the last take."""
        with self._lock:
            if not self._has:
                return None
            value = self._value
            self._value = None
            self._has = False
            self.n_taken += 1
            self._event.clear()
            return value

    @property
    def pending(self) -> bool:
        """A value waits to be taken."""
        with self._lock:
            return self._has

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until a value is available; True if one is."""
        return self._event.wait(timeout)
