"""The processes of a run: each in its own process group, logged, stopped by escalating signals.

Also what the supervisor measures and sets on them: SCHED_FIFO priorities
(:func:`set_realtime_priority`) and CPU time from ``/proc`` (:func:`process_cpu_seconds`).
Free of rclpy.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from sea_bringup_scripts.nodes import NodeSpec

#: Wall time a stage of the stop sequence waits after each signal before the next, s.
STOP_TIMEOUT_S = 5.0

#: Lines of a dead node's log printed by ``sea run``.
TAIL_LINES = 20


class NodeProcess:
    """A node process in its own process group, its output going to a log file.

    Parameters
    ----------
    spec : NodeSpec
        What to start.
    command : list of str
        Its command line.
    log_path : Path
        File receiving its stdout and stderr (overwritten).
    env : mapping
        Its environment.
    """

    def __init__(
        self, spec: NodeSpec, command: list[str], log_path: Path, env: Mapping[str, str]
    ) -> None:
        self.spec = spec
        self.log_path = log_path
        with open(log_path, "wb") as log:
            # process_group=0: a group of its own, so a terminal's Ctrl-C reaches sea run only
            # (which stops the nodes in order) and killpg also reaches anything the node forks.
            self.popen = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=dict(env),
                process_group=0,
            )

    @property
    def pid(self) -> int:
        """Process id (also the process group id)."""
        return self.popen.pid

    def poll(self) -> int | None:
        """Exit code, or None while running."""
        return self.popen.poll()

    def signal_group(self, signum: int) -> None:
        """Send ``signum`` to the node's process group (nothing if it is gone)."""
        try:
            os.killpg(self.popen.pid, signum)
        except ProcessLookupError:
            pass

    def tail(self, lines: int = TAIL_LINES) -> str:
        """The last lines of the node's output."""
        text = self.log_path.read_text(errors="replace").rstrip("\n")
        return "\n".join(text.splitlines()[-lines:])


@dataclass(frozen=True)
class Ending:
    """How a node process ended.

    Attributes
    ----------
    code : int
        Its exit code (``-signum`` when a signal killed it).
    signal : int or None
        The last signal the stop sequence sent it; None if it had exited before.
    """

    code: int
    signal: int | None

    @property
    def clean(self) -> bool:
        """Exit code 0 on the first request (SIGINT)."""
        return self.code == 0 and self.signal == signal.SIGINT

    @property
    def escalated(self) -> bool:
        """It needed SIGTERM or SIGKILL."""
        return self.signal in (signal.SIGTERM, signal.SIGKILL)

    def __str__(self) -> str:
        if self.code < 0:
            how = f"killed by {signal.Signals(-self.code).name}"
        else:
            how = f"exit code {self.code}"
        if self.signal is None:
            return f"{how} before the stop"
        return f"{how}, last signal sent {signal.Signals(self.signal).name}"


def wait_exit(processes: Sequence[NodeProcess], timeout_s: float) -> None:
    """Wait until every process of ``processes`` has exited, at most ``timeout_s`` in all."""
    deadline = time.monotonic() + timeout_s
    for p in processes:
        try:
            p.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass


def stop_processes(
    stages: Iterable[Sequence[NodeProcess]], timeout_s: float = STOP_TIMEOUT_S
) -> dict[str, Ending]:
    """Stop the processes stage after stage: SIGINT, then SIGTERM, then SIGKILL.

    Each signal goes to a process's whole group; the next one follows for the processes still
    running ``timeout_s`` after it. A stage starts when the previous one is over.

    Returns
    -------
    dict
        Node name -> how it ended.
    """
    endings: dict[str, Ending] = {}
    for stage in stages:
        sent: dict[str, int | None] = {p.spec.name: None for p in stage}
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            running = [p for p in stage if p.poll() is None]
            if not running:
                break
            for p in running:
                p.signal_group(signum)
                sent[p.spec.name] = signum
            wait_exit(running, timeout_s)
        for p in stage:
            # Anything the node left in its group (normally nothing) goes too.
            p.signal_group(signal.SIGKILL)
            endings[p.spec.name] = Ending(p.popen.wait(), sent[p.spec.name])
    return endings


def set_realtime_priority(pid: int, priority: int) -> str | None:
    """Put every thread of process ``pid`` under SCHED_FIFO ``priority``; None, or why not.

    ``priority`` 0 puts them back under normal scheduling (SCHED_OTHER).

    On a loaded 2-core machine the loop's processes otherwise share the cores with anything
    else running; under SCHED_FIFO they run as soon as a message or deadline wakes them (the
    kernel's RT throttling still leaves 5 % of each second to the others). Threads created
    afterwards (Fast DDS's) inherit the policy.
    """
    try:
        policy = os.SCHED_FIFO if priority else os.SCHED_OTHER
        for tid in os.listdir(f"/proc/{pid}/task"):
            os.sched_setscheduler(int(tid), policy, os.sched_param(priority))
    except (OSError, AttributeError) as exc:  # no CAP_SYS_NICE, not Linux, or gone
        return str(exc)
    return None


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` (all its threads), 0 if it is gone.

    Read from ``/proc/<pid>/stat`` (fields 14 and 15, clock ticks).
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": field 3 is fields[0]
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
