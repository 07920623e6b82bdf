"""Dask distributed clients for ``sea tune`` and ``sea study`` (no ROS).

:func:`dask_client` opens a client on an existing cluster (``tcp://HOST:PORT`` of a
``dask scheduler``) or on an embedded local one: one single-threaded worker process per core,
or one in-process worker on a one-core machine (nothing to start by hand). Tasks are plain
functions of picklable arguments; Dask reruns the tasks of a worker that dies.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sea_plant.validation import ParameterError

#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 5.0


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
            host="127.0.0.1" if n > 1 else None,  # loopback (in-process: inproc://)
            # the scheduler's HTTP routes always start: on a free port, not 8787 (which a
            # second cluster on the machine would find taken)
            dashboard_address=":0",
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


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the OS picks it)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass
class SpawnedCluster:
    """A ``dask scheduler`` and ``dask worker`` processes on this machine (loopback).

    Attributes
    ----------
    address : str
        The scheduler, ``tcp://127.0.0.1:PORT``.
    scheduler : subprocess.Popen
        The scheduler process.
    workers : list of subprocess.Popen
        One ``dask worker`` process each (``--nworkers 1 --nthreads 1``), each leading its own
        process group (its nanny and the worker it forks), so :meth:`kill_worker` ends both.
    """

    address: str
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen]

    def kill_worker(self, index: int) -> None:
        """SIGKILL worker ``index``'s process group: the worker dies as a crashed machine's."""
        os.killpg(self.workers[index].pid, signal.SIGKILL)
        self.workers[index].wait()


@contextmanager
def spawned_cluster(n_workers: int, host: str = "127.0.0.1", timeout: float = 60.0):
    """Start a scheduler and ``n_workers`` worker processes, as a user would; stop them on exit.

    Runs the ``dask`` command of this Python environment with the commands of the README
    (Cluster), on a free port of ``host``, and waits until every worker has joined.
    """
    from distributed import Client

    dask = str(Path(sys.executable).with_name("dask"))  # this environment's `dask` command
    port = free_port(host)
    address = f"tcp://{host}:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "start_new_session": True}
    scheduler = [dask, "scheduler", "--host", host, "--port", str(port)]
    scheduler += ["--no-dashboard", "--dashboard-address", ":0"]
    worker = [dask, "worker", address, "--host", host, "--nworkers", "1", "--nthreads", "1"]
    procs = [subprocess.Popen(scheduler, **quiet)]
    try:
        for _ in range(n_workers):
            procs.append(subprocess.Popen([*worker, "--no-dashboard"], **quiet))
        with Client(address, timeout=timeout) as client:
            client.wait_for_workers(n_workers, timeout=timeout)
        yield SpawnedCluster(address, procs[0], procs[1:])
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
