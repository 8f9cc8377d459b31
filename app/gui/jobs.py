"""One worker thread that runs the GUI's jobs, one at a time.

pybullet clients belong to the thread that made them, so the rig's world is
created and used on this worker thread only. Viser callbacks (which run on
viser's own threads) never touch the world: they :meth:`JobRunner.submit` a
job and return at once. A job that raises is reported through ``on_error``
and the worker carries on: an error never stops the server.
"""

from __future__ import annotations

import logging
import queue
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Job", "JobRunner"]

log = logging.getLogger(__name__)


@dataclass
class Job:
    """A named unit of work for the worker thread.

    Parameters
    ----------
    name : str
        Shown in the status line and in error notifications ("Collect learning images").
    fn : callable
        Called on the worker thread as ``fn(cancel)`` with this job's
        cancellation event; it should return promptly once the event is set.
    cancellable : bool
        Whether the GUI offers "Cancel" while it runs.
    """

    name: str
    fn: Callable[[threading.Event], None]
    cancellable: bool = True
    cancel: threading.Event = field(default_factory=threading.Event)


class JobRunner:
    """Run jobs on one dedicated thread; at most one runs or waits at a time.

    Parameters
    ----------
    on_start, on_finish : callable, optional
        Called on the worker thread with the job before and after it runs
        (``on_finish`` also after an error or a cancellation).
    on_error : callable, optional
        Called on the worker thread as ``on_error(job, exc, traceback_text)``.
    name : str
        Thread name.
    """

    def __init__(
        self,
        *,
        on_start: Callable[[Job], None] | None = None,
        on_finish: Callable[[Job], None] | None = None,
        on_error: Callable[[Job, BaseException, str], None] | None = None,
        name: str = "eigenservo-gui-worker",
    ) -> None:
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._lock = threading.Lock()
        self._current: Job | None = None
        self._on_start = on_start
        self._on_finish = on_finish
        self._on_error = on_error
        self._stopped = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def thread(self) -> threading.Thread:
        """The worker thread (the only one that may touch the rig's world)."""
        return self._thread

    @property
    def current(self) -> Job | None:
        """The job running or waiting now, if any."""
        with self._lock:
            return self._current

    @property
    def busy(self) -> bool:
        return self.current is not None

    def submit(self, job: Job) -> bool:
        """Queue ``job`` if nothing runs; False (and nothing queued) if busy or stopped."""
        with self._lock:
            if self._current is not None or self._stopped.is_set():
                return False
            self._current = job
            self._idle.clear()
        self._queue.put(job)
        return True

    def cancel(self) -> bool:
        """Ask the current job to stop; False if none runs."""
        job = self.current
        if job is None:
            return False
        job.cancel.set()
        return True

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until no job runs or waits; True if idle."""
        return self._idle.wait(timeout)

    def stop(self, timeout: float = 10.0) -> None:
        """Cancel the current job and end the worker thread."""
        self._stopped.set()
        self.cancel()
        self._queue.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _loop(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                if self._on_start is not None:
                    self._on_start(job)
                job.fn(job.cancel)
            except Exception as exc:  # reported, never fatal to the server
                text = traceback.format_exc()
                log.warning("job %r failed:\n%s", job.name, text)
                if self._on_error is not None:
                    try:
                        self._on_error(job, exc, text)
                    except Exception:
                        log.exception("error handler failed")
            finally:
                with self._lock:
                    self._current = None
                try:
                    if self._on_finish is not None:
                        self._on_finish(job)
                except Exception:
                    log.exception("job finish handler failed")
                finally:
                    with self._lock:
                        if self._current is None:
                            self._idle.set()
