"""Where the learning stage runs: ``local[:N]`` or ``tcp://HOST:PORT``, and the client to it.

``local[:N]`` starts a :class:`distributed.LocalCluster` of N single-threaded
worker processes on this machine (N defaults to the available cores) and
stops it afterwards; ``tcp://HOST:PORT`` connects to a scheduler started
with the stock commands (``dask scheduler``, then ``dask worker
tcp://HOST:PORT`` on every machine) and leaves it running.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

from ..experiments.errors import ConfigError, ExperimentError

__all__ = [
    "CONNECT_TIMEOUT_S",
    "ClusterAddress",
    "ClusterKind",
    "ClusterUnreachable",
    "open_cluster",
    "parse_cluster",
]

ClusterKind = Literal["local", "tcp"]
#: What a local cluster's worker processes need, imported once in the fork server they
#: are forked from (the rig and its mesh loader, which a pcb world imports; the render and
#: PCA tasks' modules): spawned workers would each import them again (about 3 s of CPU per
#: worker, seconds of wall on a busy machine) before their first task, and their shutdown
#: is slower too.  Not ``dask.array`` (0.25-0.3 s of the preload's 1.2 s of CPU): the
#: workers' tasks are this package's functions on numpy arrays, and a task that needs it
#: imports it on the worker.
WORKER_PRELOAD = (
    "distributed",
    "numpy",
    "rig",
    "trimesh",
    "app.cluster.render",
    "app.cluster.outofcore",
)
#: How long to try a scheduler before giving up (the promise is one line within 10 s).
CONNECT_TIMEOUT_S = 5.0
_TCP = re.compile(r"^tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")
_USAGE = "must be local, local:N (N worker processes) or tcp://HOST:PORT (a running scheduler)"


class ClusterUnreachable(ExperimentError):
    """The scheduler of ``--cluster tcp://...`` cannot be reached."""


@dataclass(frozen=True)
class ClusterAddress:
    """A parsed ``--cluster`` value.

    Attributes
    ----------
    kind : {"local", "tcp"}
    workers : int or None
        ``local``: worker processes (None = the available cores).
    address : str or None
        ``tcp``: the scheduler's address, ``tcp://HOST:PORT``.
    """

    kind: ClusterKind
    workers: int | None = None
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind == "local":
            if self.address is not None:
                raise ConfigError("cluster: a local cluster takes no address")
            if self.workers is not None and not 1 <= self.workers <= 512:
                raise ConfigError(f"cluster=local:{self.workers} is invalid: N must be 1..512")
        elif self.kind == "tcp":
            if self.address is None or not _TCP.match(self.address):
                raise ConfigError(f"cluster={self.address!r} is invalid: {_USAGE}")
        else:
            raise ConfigError(f"cluster kind {self.kind!r} is invalid: {_USAGE}")

    def __str__(self) -> str:
        if self.kind == "tcp":
            return str(self.address)
        return "local" if self.workers is None else f"local:{self.workers}"


def parse_cluster(text: str) -> ClusterAddress:
    """Parse ``local``, ``local:N`` or ``tcp://HOST:PORT``.

    Raises
    ------
    ConfigError
        Anything else (one line naming the value and the accepted forms).
    """
    s = str(text).strip()
    if s == "local":
        return ClusterAddress("local")
    if s.startswith("local:"):
        n = s[len("local:") :]
        if not n.isdigit():
            raise ConfigError(f"cluster={s!r} is invalid: {_USAGE}")
        return ClusterAddress("local", workers=int(n))
    m = _TCP.match(s)
    if m is None:
        raise ConfigError(f"cluster={s!r} is invalid: {_USAGE}")
    if not 1 <= int(m["port"]) <= 65535:
        raise ConfigError(f"cluster={s!r} is invalid: the port must be 1..65535")
    return ClusterAddress("tcp", address=s)


def _preload_forkserver() -> None:
    """Make the workers of the next local cluster fork from a preloaded fork server.

    The fork server starts at the first worker's start, after the nanny has set
    its ``pre-spawn-environ`` (``OMP_NUM_THREADS=1`` etc.), so the BLAS of every
    worker is single-threaded as with spawned workers.  A fork server already
    running (a second local cluster in this process) keeps its modules.
    """
    from distributed.utils import get_mp_context

    get_mp_context().set_forkserver_preload(list(WORKER_PRELOAD))


def _local_workers(addr: ClusterAddress) -> int:
    from rig.acquire import default_workers

    return addr.workers if addr.workers is not None else default_workers()


@contextlib.contextmanager
def open_cluster(
    cluster: ClusterAddress | str, *, timeout_s: float = CONNECT_TIMEOUT_S
) -> Iterator[Any]:
    """A :class:`distributed.Client` to ``cluster``, closed (and a local cluster stopped) on exit.

    Parameters
    ----------
    cluster : ClusterAddress or its text form
    timeout_s : float
        How long to try a ``tcp://`` scheduler [s].

    Yields
    ------
    distributed.Client

    Raises
    ------
    ClusterUnreachable
        No scheduler answers at the address within ``timeout_s``.
    """
    import dask
    from distributed import Client, LocalCluster

    addr = parse_cluster(cluster) if isinstance(cluster, str) else cluster
    if addr.kind == "local":
        # one thread per worker: a pybullet client and its renders are not shared between
        # threads, and BLAS inside each worker stays single-threaded (no oversubscription).
        # The method stays set while the cluster runs: a nanny restarting a lost worker forks
        # it from the same server.
        # Dask starts workers with MALLOC_TRIM_THRESHOLD_ set, which turns off glibc's
        # dynamic mmap threshold: every render's large image buffers are then mapped and
        # unmapped per image, about 10 % more CPU per 256 px render (80 against 91 ms
        # measured in a worker); the workers keep Dask's other variables
        environ = {
            k: v
            for k, v in (dask.config.get("distributed.nanny.pre-spawn-environ") or {}).items()
            if k != "MALLOC_TRIM_THRESHOLD_"
        }
        with dask.config.set(
            {
                "distributed.worker.multiprocessing-method": "forkserver",
                "distributed.nanny.pre-spawn-environ": environ,
            }
        ):
            _preload_forkserver()
            with (
                LocalCluster(
                    n_workers=_local_workers(addr),
                    threads_per_worker=1,
                    processes=True,
                    # any free port: None still binds the HTTP server to 8787, and a second
                    # local cluster on this machine (another run, a test) would fail to start
                    dashboard_address=":0",
                    silence_logs=logging.ERROR,
                ) as lc,
                Client(lc) as client,
            ):
                yield client
        return
    t0 = time.perf_counter()
    hint = f"start one with `dask scheduler` and `dask worker {addr.address}`"
    # a plain TCP probe first: a refused port or an unknown host fails at once instead of
    # after the client's whole retry timeout
    m = _TCP.match(str(addr.address))
    assert m is not None  # validated by ClusterAddress
    try:
        with socket.create_connection((m["host"].strip("[]"), int(m["port"])), timeout=timeout_s):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        if isinstance(exc, TimeoutError):
            why = f"no answer within {timeout_s:g} s"
        raise ClusterUnreachable(
            f"cannot reach the Dask scheduler at {addr.address} ({why}; {hint})"
        ) from None
    try:
        client = Client(addr.address, timeout=max(0.5, timeout_s - (time.perf_counter() - t0)))
    except (OSError, TimeoutError) as exc:
        raise ClusterUnreachable(
            f"cannot reach the Dask scheduler at {addr.address} within {timeout_s:g} s "
            f"({type(exc).__name__}; {hint})"
        ) from None
    try:
        remaining = max(0.5, timeout_s - (time.perf_counter() - t0))
        try:
            client.wait_for_workers(1, timeout=remaining)
        except TimeoutError:
            raise ClusterUnreachable(
                f"the Dask scheduler at {addr.address} has no workers "
                f"(start them with `dask worker {addr.address}`)"
            ) from None
        yield client
    finally:
        client.close()
