"""The learning stage on a Dask cluster (``--cluster local[:N]`` or ``tcp://HOST:PORT``).

* :mod:`.address` — parse the cluster option, open a client (a local cluster or a scheduler).
* :mod:`.render` — acquisition on the workers, one rig world per worker, a chunked Dask array.
* :mod:`.outofcore` — the eigenspace fit out of core (chunk-wise normalisation, Gram or
  randomised PCA, chunk-wise projections).
* :mod:`.engine` — :func:`learn_on_cluster`, the engine's ``learn`` on a cluster.

Without a cluster the engine keeps its local process pool (``rig.acquire``).
"""

from .address import (
    CONNECT_TIMEOUT_S,
    ClusterAddress,
    ClusterKind,
    ClusterUnreachable,
    open_cluster,
    parse_cluster,
)
from .engine import learn_on_cluster
from .outofcore import fit_chunked, solver_for
from .render import SHARD_MIN_BYTES, ImageBlocks, RigWorldPlugin, render_on_cluster

__all__ = [
    "CONNECT_TIMEOUT_S",
    "SHARD_MIN_BYTES",
    "ClusterAddress",
    "ClusterKind",
    "ClusterUnreachable",
    "ImageBlocks",
    "RigWorldPlugin",
    "fit_chunked",
    "learn_on_cluster",
    "open_cluster",
    "parse_cluster",
    "render_on_cluster",
    "solver_for",
]
