"""Shared helpers for ROS tests: isolated domains, node subprocesses, in-process rclpy contexts.

Import what you need in a test module; the fixtures become available by importing them::

    from ros_helpers import NodeProcesses, node_processes, ros_env, rclpy_context, spin_until

Rules these helpers enforce (from the project's test rules):

- every test runs in its own ``ROS_DOMAIN_ID`` handed out by ``domain_coordinator`` and with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so tests running at the same time do not see
  each other and no DDS traffic leaves the machine;
- every wait is bounded (an argument in seconds, a bound on a hang, never a timing assertion);
- every process a test starts is stopped at teardown, also when the test fails.

Fixtures
--------
ros_domain
    A free ROS domain id (int), held for the test.
ros_env
    ``dict`` environment for subprocesses: ``os.environ`` plus ``ROS_DOMAIN_ID``,
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``AMENT_PREFIX_PATH`` (the venv) and
    ``PYTHONPATH`` (the four package source directories). The test process's own environment
    gets the same ``ROS_DOMAIN_ID`` and discovery range (through ``monkeypatch``), so in-process
    contexts made with :func:`rclpy_context` join the same isolated domain.
node_processes
    A :class:`NodeProcesses` that starts node subprocesses and stops all of them at teardown.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import pytest
import rclpy
from domain_coordinator import domain_id
from rcl_interfaces.srv import GetParameters
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[1]
#: Source directories of the four packages (what PYTHONPATH holds when they are not installed).
PACKAGE_DIRS = tuple(
    REPO / p for p in ("sea_plant", "sea_trajectory", "sea_controller", "sea_bringup_scripts")
)
#: Prefix of the message packages (the venv: ``<venv>/share/<pkg>/msg/*.msg``).
AMENT_PREFIX = Path(sys.prefix)


def ros_environment(domain: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return ``os.environ`` set up for an isolated ROS domain.

    Parameters
    ----------
    domain : int
        ``ROS_DOMAIN_ID``.
    extra : mapping, optional
        More variables, applied last.

    Returns
    -------
    dict
        With ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``AMENT_PREFIX_PATH``
        (venv first, then any prefix already set) and ``PYTHONPATH`` (package sources first).
    """
    env = dict(os.environ)
    prefixes = [str(AMENT_PREFIX)] + [
        p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p
    ]
    paths = [str(p) for p in PACKAGE_DIRS] + [
        p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p
    ]
    env.update(
        {
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "AMENT_PREFIX_PATH": os.pathsep.join(dict.fromkeys(prefixes)),
            "PYTHONPATH": os.pathsep.join(dict.fromkeys(paths)),
            # Node output reaches the log files at once, also when the node is killed.
            "PYTHONUNBUFFERED": "1",
            "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
        }
    )
    env.update(extra or {})
    return env


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """A ROS domain id no other test uses while this one runs."""
    with domain_id() as domain:
        yield domain


@pytest.fixture
def ros_env(ros_domain: int, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of the test's isolated domain, for subprocesses and in-process contexts."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return ros_environment(ros_domain)


class NodeProcess:
    """A node running as a subprocess in its own process group, its output in log files.

    Use :meth:`NodeProcesses.start` to make one. Output goes to files rather than pipes, so a
    chatty node never blocks on a full pipe.

    Attributes
    ----------
    name : str
        Label used in the log file names and messages.
    popen : subprocess.Popen
        The process.
    stdout_path, stderr_path : Path
        Its output files.
    """

    def __init__(
        self, name: str, argv: Sequence[str], env: Mapping[str, str], log_dir: Path
    ) -> None:
        self.name = name
        self.stdout_path = log_dir / f"{name}.stdout.log"
        self.stderr_path = log_dir / f"{name}.stderr.log"
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.popen = subprocess.Popen(
                list(argv), env=dict(env), stdout=out, stderr=err, start_new_session=True
            )

    @property
    def running(self) -> bool:
        """Whether the process has not exited yet."""
        return self.popen.poll() is None

    def output(self) -> str:
        """Its stdout and stderr so far, for assertion messages."""
        return (
            f"--- {self.name} stdout ---\n{self.stdout_path.read_text(errors='replace')}"
            f"--- {self.name} stderr ---\n{self.stderr_path.read_text(errors='replace')}"
        )

    def send(self, sig: int) -> None:
        """Send a signal to the process alone (not its group), if it still runs."""
        if self.running:
            self.popen.send_signal(sig)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send ``sig`` and wait for the exit; SIGKILL the process group after ``timeout`` s.

        Returns
        -------
        int
            The exit code (negative: killed by that signal).
        """
        self.send(sig)
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            return self.popen.wait(timeout=timeout)

    def kill(self) -> None:
        """SIGKILL the whole process group (the node and anything it started)."""
        if self.running:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class NodeProcesses:
    """Starts node subprocesses and stops every one still running at :meth:`stop_all`.

    Parameters
    ----------
    env : mapping
        Environment of the processes (the ``ros_env`` fixture).
    log_dir : Path
        Directory of the output files.
    """

    def __init__(self, env: Mapping[str, str], log_dir: Path) -> None:
        self.env = dict(env)
        self.log_dir = log_dir
        self.processes: list[NodeProcess] = []

    def start(
        self,
        module: str,
        ros_args: Sequence[str] = (),
        *,
        name: str | None = None,
        env: Mapping[str, str] | None = None,
    ) -> NodeProcess:
        """Start ``python -m <module> --ros-args <ros_args>``.

        Parameters
        ----------
        module : str
            Module with a ``__main__`` guard, e.g. ``sea_bringup_scripts.recorder_node``.
        ros_args : sequence of str
            Arguments after ``--ros-args``, e.g. ``["-p", "output:=/tmp/x.mcap"]``.
        name : str, optional
            Label of the process (default: last component of ``module``).
        env : mapping, optional
            Variables added to the fixture's environment.
        """
        argv = [sys.executable, "-m", module]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        return self.start_argv(argv, name=name or module.rsplit(".", 1)[-1], env=env)

    def start_argv(
        self, argv: Sequence[str], *, name: str, env: Mapping[str, str] | None = None
    ) -> NodeProcess:
        """Start an arbitrary command line (e.g. ``[sys.executable, "-c", code]``)."""
        index = len(self.processes)
        process = NodeProcess(
            f"{index:02d}-{name}", argv, {**self.env, **(env or {})}, self.log_dir
        )
        self.processes.append(process)
        return process

    def stop_all(self, timeout: float = 10.0) -> None:
        """SIGINT every running process, then SIGKILL the groups that did not exit in time."""
        for process in self.processes:
            process.send(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for process in self.processes:
            try:
                process.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.popen.wait(timeout=timeout)


@pytest.fixture
def node_processes(ros_env: dict[str, str], tmp_path: Path) -> Iterator[NodeProcesses]:
    """Node subprocesses in the test's domain, all stopped at teardown (also on failure)."""
    processes = NodeProcesses(ros_env, tmp_path)
    try:
        yield processes
    finally:
        processes.stop_all()


@contextmanager
def rclpy_context(domain: int | None = None) -> Iterator[Context]:
    """An initialised rclpy Context of its own, shut down on exit.

    Parameters
    ----------
    domain : int, optional
        ``ROS_DOMAIN_ID`` of the context; by default the environment's (set by ``ros_env``).
    """
    context = Context()
    if domain is None:
        rclpy.init(context=context)
    else:
        rclpy.init(context=context, domain_id=domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def spin_until(
    executor: rclpy.executors.Executor,
    predicate: Callable[[], bool],
    timeout: float,
    *,
    poll: float = 0.01,
) -> bool:
    """Spin ``executor`` until ``predicate()`` holds or ``timeout`` s passed; return it.

    ``poll`` (s) is the longest single ``spin_once`` wait.
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        executor.spin_once(timeout_sec=poll)
    return True


def wait_connected(
    node: Node,
    executor: Executor,
    remote: str,
    endpoints: Sequence[object],
    timeout: float,
    *,
    alive: Callable[[], bool] = lambda: True,
    retry_s: float = 0.5,
) -> bool:
    """Spin until ``node``'s ``endpoints`` and the node named ``remote`` are matched both ways.

    A DDS match has two sides, each made when that side processes the other's endpoint
    announcement: a test publisher that sees its subscriber (``get_subscription_count``) says
    nothing of the remote reader having seen the publisher, and a sample sent in between is
    lost to a volatile reader. One participant's announcements are processed in the order its
    endpoints were made, so a parameter-service round trip from a client made after
    ``endpoints`` proves that ``remote`` has matched them all; the local counts prove the rest.
    The round trip has the same race (a server drops a response to a client it has not matched
    yet: "failed to send response (timeout)"), so the request is repeated until one is answered.

    Parameters
    ----------
    node, executor
        The test's node, with its publishers and subscriptions already made, and its executor.
    remote : str
        Fully qualified name of the node under test, e.g. ``/trajectory_node``.
    endpoints : sequence of Publisher or Subscription
        The test's endpoints towards ``remote``.
    timeout : float
        Bound on the wait (s).
    alive : callable
        Stop waiting (return False) once it returns False, e.g. when the process exited.
    retry_s : float
        Period of the repeated requests (s).
    """
    client = node.create_client(GetParameters, f"{remote}/get_parameters")

    def ready() -> bool:
        counts = (
            getattr(e, "get_subscription_count", None) or e.get_publisher_count for e in endpoints
        )
        return client.service_is_ready() and all(count() > 0 for count in counts)

    try:
        deadline = time.monotonic() + timeout
        spin_until(executor, lambda: ready() or not alive(), timeout)
        if not (ready() and alive()):
            return False
        futures = []
        last_request = -math.inf

        def answered() -> bool:
            """True once a request got its response; else (re)send one every ``retry_s``."""
            nonlocal last_request
            if any(f.done() for f in futures):
                return True
            if time.monotonic() - last_request > retry_s:
                last_request = time.monotonic()
                futures.append(client.call_async(GetParameters.Request(names=["use_sim_time"])))
            return False

        spin_until(executor, lambda: answered() or not alive(), deadline - time.monotonic())
        return answered() and alive()
    finally:
        node.destroy_client(client)


def wait_until(predicate: Callable[[], bool], timeout: float, *, poll: float = 0.01) -> bool:
    """Sleep-poll until ``predicate()`` holds or ``timeout`` s passed; return it."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll)
    return True


def assert_exits_naming_parameter(process: NodeProcess, name: str, timeout: float) -> None:
    """Assert a node stopped at start with exit code 2 and one line naming parameter ``name``."""
    assert process.popen.wait(timeout=timeout) == 2, process.output()
    output = process.output()
    assert f"invalid parameter '{name}'" in output
    assert output.count("invalid parameter") == 1


#: Bound on one ``sea run`` of a test (s), not a timing requirement.
SEA_RUN_TIMEOUT_S = 300.0


def sea_run_lockstep(config: Path, duration: float, bag: Path) -> None:
    """``sea run --mode lockstep`` of ``config`` with DSC-BC for ``duration`` s into ``bag``.

    In a ROS domain of its own, from ``bag``'s folder; asserts that it exits 0.
    """
    from domain_coordinator import domain_id

    with domain_id() as domain:
        proc = subprocess.run(
            [sys.executable, "-m", "sea_bringup_scripts.cli", "run", "--controller", "dsc"]
            + ["--mode", "lockstep", "--duration", str(duration), "--config", str(config)]
            + ["--bag", str(bag), "--domain-id", str(domain)],
            env=ros_environment(domain),
            cwd=bag.parent,
            capture_output=True,
            text=True,
            timeout=SEA_RUN_TIMEOUT_S,
            check=False,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
