"""Dask distributed clients for ``sea tune`` and ``sea study`` (no ROS).

:func:`dask_client` opens a client on an existing cluster (``tcp://HOST:PORT`` of a
``dask scheduler``) or on an embedded local one: one single-threaded worker process per core,
or one in-process worker on a one-core machine (nothing to start by hand). Tasks are plain
functions of picklable arguments; Dask reruns the tasks of a worker that dies.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager

from sea_plant.validation import ParameterError

#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 10.0


def local_workers() -> int:
    """Workers of the embedded cluster: one per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """A ``distributed.Client``, closed (with its embedded cluster) on exit.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``); None: an embedded local cluster.
    workers : int, optional
        Worker processes of the embedded cluster (default :func:`local_workers`); one runs in
        this process, on a thread.

    Raises
    ------
    ParameterError
        The scheduler does not answer within :data:`CONNECT_TIMEOUT_S` (or the address is
        malformed).
    """
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        n = workers or local_workers()
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=n > 1,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ParameterError(
                "scheduler",
                scheduler,
                f"a reachable Dask scheduler, tcp://HOST:PORT ({type(exc).__name__})",
            ) from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_address() -> str:
    """Address of the Dask worker running the calling task ("local" outside a worker)."""
    from distributed import get_worker

    try:
        return get_worker().address
    except ValueError:  # not in a worker: called directly
        return "local"
