"""A Dask client for ``--scheduler``: one rule for every command that runs on a cluster.

``"local"`` starts a :class:`distributed.LocalCluster` of single-threaded worker processes, one
per core (libsumo runs one simulation per process, and the feature and render tasks are
CPU-bound numpy and OpenCV work that threads would only contend for); anything else is the
address of a running scheduler (``tcp://host:8786``), whose workers must have this package and
its extras installed.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["LOCAL", "dask_client"]

#: The ``--scheduler`` value that starts a LocalCluster on this machine.
LOCAL = "local"


@contextmanager
def dask_client(scheduler: str) -> Iterator[Any]:
    """A ``distributed.Client`` of ``scheduler`` (an address, or ``"local"``), closed on exit
    (with the LocalCluster it started, if any)."""
    from distributed import Client, LocalCluster

    cluster = (
        LocalCluster(threads_per_worker=1, processes=True, dashboard_address=None)
        if scheduler == LOCAL
        else None
    )
    try:
        with Client(cluster if cluster is not None else scheduler, timeout="10s") as client:
            yield client
    finally:
        if cluster is not None:
            cluster.close()
