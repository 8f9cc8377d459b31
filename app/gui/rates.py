"""Frame-rate and CPU meters of the control loop, as the viewer reports them."""

from __future__ import annotations

import time

__all__ = ["RateMeter"]


class RateMeter:
    """Frames per second of the control loop over the last second or so, and its CPU per frame."""

    def __init__(self) -> None:
        self.n = 0
        self._t: list[float] = []
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.cpu_first = 0.0
        self.cpu_last = 0.0

    def tick(self) -> None:
        """Count one frame (call it from the loop's own thread)."""
        now = time.perf_counter()
        cpu = time.thread_time()  # CPU of the loop's own thread (not other processes')
        self.n += 1
        if self.t_first is None:
            self.t_first = now
            self.cpu_first = cpu
        self.t_last = now
        self.cpu_last = cpu
        self._t.append(now)
        if len(self._t) > 64:
            del self._t[:32]

    @property
    def hz(self) -> float:
        """Frames per second over the last second."""
        recent = [t for t in self._t if t >= self._t[-1] - 1.0] if self._t else []
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    @property
    def cpu_ms_per_frame(self) -> float:
        """CPU time of the loop thread per frame [ms] (insensitive to other processes)."""
        return 0.0 if self.n < 2 else 1e3 * (self.cpu_last - self.cpu_first) / (self.n - 1)

    @property
    def mean_hz(self) -> float:
        """Frames per second since the first frame."""
        if self.t_first is None or self.t_last is None or self.n < 2:
            return 0.0
        return (self.n - 1) / (self.t_last - self.t_first)
