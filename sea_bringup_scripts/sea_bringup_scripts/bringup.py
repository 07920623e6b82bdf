"""``sea run``: the closed loop as separate ROS 2 processes, recorded to MCAP, then analysed.

A run starts four processes, each ``python -m <module> --ros-args --params-file <config>
-p ...`` (ros2 launch is not on PyPI; ``launch/sim.launch.py`` does the same on a full ROS
install): the recorder, the controller, the trajectory node and the plant; with
``--composed``, two: the recorder and :mod:`sea_bringup_scripts.composed` (trajectory,
controller and plant in one process, their parameters in a file of per-node sections). Each
process runs in its own process group, with its output in ``<bag>.logs/<process>.log``.

The plant and the controller are lifecycle nodes started with ``autostart:=false``; ``sea
run`` drives them through their ``change_state`` services
(:mod:`sea_bringup_scripts.lifecycle_client`): the controller is configured, then the plant
once every other node's ``joint_states`` subscription shows in the ROS graph (so that the
recorder is there for the first state); then the controller is activated, then the plant
(whose clock starts then). After the run: deactivate the controller, then the
plant, clean up and shut down both (they exit 0), then stop the other processes. A refused or
unanswered transition stops the run like a dead node, with a message naming the node and the
transition; after a failure the processes are stopped by signals only.

A small in-process node (:class:`LoopWatcher`) follows the stamps of the loop: the run lasts
``duration`` seconds of plant time from the trajectory's start (sim time in lockstep, which may
take more or less wall time; wall time in real time) plus :data:`STOP_MARGIN_S`, so that the
state after the last analysed sample (it carries that sample's torque) is recorded too.
Then every process is stopped, the loop's nodes first and the recorder last: SIGINT to its
process group, then SIGTERM, then SIGKILL, each after a timeout. A node that dies early, a
SIGINT/SIGTERM to ``sea run`` itself, a start-up timeout or a stalled loop stop the run the
same way, with a non-zero exit. After a clean run the bag is analysed like ``sea sim``
(:func:`analyze.analyze_bag`).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sea_bringup_scripts.analyze import analyze_bag, print_analysis
from sea_bringup_scripts.config import (
    CONTROLLER_NODES,
    build_experiment,
    dds_environment,
    load_config,
    resolve_config,
)
from sea_plant.validation import ParameterError, check_scalar

if TYPE_CHECKING:  # imports rclpy, which only the commands that run nodes load
    from sea_bringup_scripts.lifecycle_client import LifecycleClient

MODES = ("lockstep", "realtime")
#: Plant time recorded past the requested duration, s: the state after the last sample holds
#: that sample's torque, and the last few messages in flight when the plant stops are spared.
STOP_MARGIN_S = 0.05
#: Wall time a stage of the stop sequence waits after each signal before the next, s.
STOP_TIMEOUT_S = 5.0
#: Lines of a dead node's log printed by ``sea run``.
TAIL_LINES = 20
# Period of the supervision loop (children alive, signals, loop progress), s.
_POLL_S = 0.05
# Exit codes: node died / time-out / unclean stop; 128 + signal number when interrupted.
EXIT_FAILED = 1


@dataclass(frozen=True)
class NodeSpec:
    """One process of a run.

    Attributes
    ----------
    name : str
        Node name: the section of the parameter file and the log file's name.
    package, executable : str
        ``ros2 run <package> <executable>`` (the launch file's ``Node``).
    module : str
        ``python -m <module>`` starts it.
    args : tuple of str
        Options before ``--ros-args``.
    parts : tuple of NodeSpec
        A composition (``sea run --composed``): the nodes the process runs, each with its
        section of the parameter file; empty for a process of one node (``name``).
    """

    name: str
    package: str
    executable: str
    module: str
    args: tuple[str, ...] = ()
    parts: tuple[NodeSpec, ...] = ()

    @property
    def nodes(self) -> tuple[NodeSpec, ...]:
        """The nodes the process runs: its ``parts``, or itself."""
        return self.parts or (self,)


PLANT = NodeSpec("plant_node", "sea_plant", "plant_node", "sea_plant.plant_node")
TRAJECTORY = NodeSpec(
    "trajectory_node", "sea_trajectory", "trajectory_node", "sea_trajectory.trajectory_node"
)
CONTROLLER_SPECS = {
    kind: NodeSpec(
        name, "sea_controller", name, "sea_controller.controller_node", ("--controller", kind)
    )
    for kind, name in CONTROLLER_NODES.items()
}
RECORDER = NodeSpec(
    "sea_recorder", "sea_bringup_scripts", "recorder_node", "sea_bringup_scripts.recorder_node"
)
#: ``sea run --composed``: trajectory, controller and plant in one process
#: (:mod:`sea_bringup_scripts.composed`), one per controller kind.
COMPOSED_SPECS = {
    kind: NodeSpec(
        "composed_loop",
        "sea_bringup_scripts",
        "composed_loop",
        "sea_bringup_scripts.composed",
        ("--controller", kind),
        (TRAJECTORY, spec, PLANT),
    )
    for kind, spec in CONTROLLER_SPECS.items()
}


def run_nodes(controller: str, composed: bool = False) -> tuple[NodeSpec, ...]:
    """The processes of a run with ``controller`` (``dsc``, ``bc``, ...), in start order.

    Recorder, controller, trajectory, plant; or, ``composed``, the recorder and one process
    with the other three.
    """
    if controller not in CONTROLLER_SPECS:
        raise ParameterError("controller", controller, f"one of {sorted(CONTROLLER_SPECS)}")
    if composed:
        return (RECORDER, COMPOSED_SPECS[controller])
    return (RECORDER, CONTROLLER_SPECS[controller], TRAJECTORY, PLANT)


#: joint_states subscriptions of a run: recorder, controller, trajectory, the run's watcher.
RUN_SUBSCRIBERS = 4
#: The loop's 1 kHz topics, recorded from their first message on.
LOOP_TOPICS = ("/joint_states", "/reference", "/torque_command")

#: Real time: SCHED_FIFO priority of the run's processes, relative to ``--rt-priority`` (the
#: plant's): the plant's clock first, then the controller, then the trajectory node, which has
#: a period of slack; the recorder and ``sea run``'s own watcher last. These two read the
#: plant's states too: left at normal priority, starved by the others, they held Fast DDS's
#: shared-memory locks while preempted and blocked the plant's publish for up to 25 ms
#: (measured: plant ticks late by up to 25 ms, then 11 ms with the recorder under FIFO).
RT_PRIORITY_OFFSETS = {
    "plant_node": 0,
    "composed_loop": 0,
    "dsc_node": -1,
    "bc_node": -1,
    "trajectory_node": -2,
    "sea_recorder": -3,
    "sea_run_watcher": -4,
}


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


def managed_nodes(specs: Sequence[NodeSpec]) -> list[NodeSpec]:
    """The lifecycle nodes of a run's processes, whose transitions ``sea run`` drives.

    The controller and the plant, in the order they are configured (controller first).
    """
    nodes = [n for s in specs for n in s.nodes if n == PLANT or n.package == "sea_controller"]
    return sorted(nodes, key=lambda n: n == PLANT)


def transition_event_topic(spec: NodeSpec) -> str:
    """The lifecycle transition topic of a managed node, ``/<node>/transition_event``."""
    return f"/{spec.name}/transition_event"


def node_parameters(
    spec: NodeSpec, mode: str, bag: str | Path, managed: Sequence[NodeSpec] = ()
) -> dict[str, object]:
    """Parameters set on top of the config file for ``spec`` in ``mode``.

    Lockstep: the plant steps once per command and publishes ``/clock``; every other node uses
    sim time and the controller waits for the reference sample of each state. Real time: wall
    clock everywhere, the controller takes the newest older sample if one is late. The plant
    and the controller start ``unconfigured`` (``autostart`` false): ``sea run`` drives their
    lifecycle. The recorder writes ``bag``, with the transition events of the ``managed``
    nodes besides its default topics.
    """
    if mode not in MODES:
        raise ParameterError("mode", mode, f"one of {list(MODES)}")
    lockstep = mode == "lockstep"
    if spec == PLANT:
        # Recorder, controller, trajectory and the run's watcher: the first state reaches all.
        params = {"mode": mode, "min_subscribers": RUN_SUBSCRIBERS, "autostart": False}
        if not lockstep:
            params["stats_output"] = str(plant_stats_path(bag))
        return params
    params: dict[str, object] = {"use_sim_time": lockstep}
    if spec.package == "sea_controller":
        params["wait_for_reference"] = lockstep
        params["autostart"] = False
    if spec == TRAJECTORY:
        # Real time: the plant runs (braked) before the controller's first command; starting
        # the reference then would hand the controller a step. Lockstep: t0 is the first state.
        params["start_on"] = "first_state" if lockstep else "first_command"
    if spec == RECORDER:
        from sea_bringup_scripts.recorder_node import DEFAULT_TOPICS  # imports rclpy

        params["output"] = str(bag)
        if managed:
            params["topics"] = DEFAULT_TOPICS + [transition_event_topic(m) for m in managed]
    return params


def ros_args(config: str | Path | None, params: Mapping[str, object]) -> list[str]:
    """``--ros-args --params-file <config> -p name:=value ...``.

    Values are written as YAML (rcl parses them so): JSON spelling, so a string stays a string
    whatever it looks like (``"123"``, ``"true"``).
    """
    out = ["--ros-args"]
    if config is not None:
        out += ["--params-file", str(config)]
    for name, value in params.items():
        out += ["-p", f"{name}:={json.dumps(value)}"]
    return out


def node_command(
    spec: NodeSpec, config: str | Path | None, params: Mapping[str, object]
) -> list[str]:
    """The command line of one node process (this interpreter, ``-m``)."""
    return [sys.executable, "-m", spec.module, *spec.args, *ros_args(config, params)]


def process_command(
    spec: NodeSpec,
    config: Path,
    mode: str,
    bag: Path,
    managed: Sequence[NodeSpec],
    log_dir: Path,
) -> list[str]:
    """The command line of one process of a run, with its nodes' :func:`node_parameters`.

    A composition gets them in a parameter file of its own, one section per node, written
    into ``log_dir`` (a ``-p`` would set a parameter on each of its nodes).
    """
    if spec == RECORDER:
        return node_command(spec, None, node_parameters(spec, mode, bag, managed))
    if not spec.parts:
        return node_command(spec, config, node_parameters(spec, mode, bag, managed))
    sections = {
        n.name: {"ros__parameters": node_parameters(n, mode, bag, managed)} for n in spec.parts
    }
    overrides = log_dir / f"{spec.name}.params.yaml"
    overrides.write_text(json.dumps(sections, indent=2))  # JSON is YAML
    return node_command(spec, config, {}) + ["--params-file", str(overrides)]


def default_bag_path(controller: str, mode: str, now: datetime.datetime | None = None) -> Path:
    """``out/run_<controller>_<mode>_<YYYYmmdd-HHMMSS>.mcap`` (local time)."""
    stamp = (now or datetime.datetime.now()).strftime("%Y%m%d-%H%M%S")
    return Path("out") / f"run_{controller}_{mode}_{stamp}.mcap"


def logs_dir(bag: str | Path) -> Path:
    """Folder of a run's node logs: ``<bag>.logs``."""
    return Path(f"{bag}.logs")


def run_stats_path(bag: str | Path) -> Path:
    """``sea run``'s own figures of a run (``cpu_cores``: CPU of the nodes / wall time)."""
    return logs_dir(bag) / "run_stats.json"


def plant_stats_path(bag: str | Path) -> Path:
    """The real-time plant's loop statistics of a run (its ``stats_output``), in the logs folder."""
    return logs_dir(bag) / "plant_stats.json"


def stall_warning(stats_path: str | Path) -> str | None:
    """The warning line of a real-time run whose plant fell behind its clock, or None.

    ``stats_path``: the plant's loop statistics (:func:`plant_stats_path`); none (lockstep,
    or a plant that did not write them) is no warning.
    """
    try:
        stats = json.loads(Path(stats_path).read_text())
    except (OSError, ValueError):
        return None
    stalls = int(stats.get("stalls", 0))
    if stalls == 0:
        return None
    return (
        f"sea run: WARNING: the plant fell behind its clock {stalls} time(s) by more than "
        f"command_timeout (longest {stats.get('stall_ms_max', float('nan')):.0f} ms, "
        f"{stats.get('skipped_steps', 0)} periods skipped with the brake engaged): the run is "
        "not the experiment (docs/safety.md, 'A plant that fell behind')"
    )


def run_environment(domain_id: int | None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of the node processes.

    Discovery stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``);
    ``ROS_DOMAIN_ID`` is ``domain_id`` or inherited; the suite's Fast DDS profile is loaded
    unless one is set (:func:`~sea_bringup_scripts.config.dds_environment`); Python output is
    unbuffered so that a dead node's log is complete.
    """
    env = dict(os.environ if base is None else base)
    env.update(dds_environment(env))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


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
            deadline = time.monotonic() + timeout_s
            for p in running:
                try:
                    p.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for p in stage:
            # Anything the node left in its group (normally nothing) goes too.
            p.signal_group(signal.SIGKILL)
            endings[p.spec.name] = Ending(p.popen.wait(), sent[p.spec.name])
    return endings


def ros_context(domain_id: int | None) -> object:
    """A new initialised rclpy Context in ``domain_id`` (default: ``ROS_DOMAIN_ID`` or 0).

    rclpy's signal handlers stay off: the caller handles SIGINT and SIGTERM itself. rclpy is
    imported here so that ``sea sim`` and ``sea analyze`` do not need it.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    # No arguments: with None rcl would read this process's command line, and `sea
    # check-driver -- CMD --ros-args -r __node:=plant_node` renamed the checker's own nodes to
    # plant_node (their parameter services answered for the driver's).
    rclpy.init(
        args=[],
        context=context,
        domain_id=domain_id,
        signal_handler_options=SignalHandlerOptions.NO,
    )
    return context


#: Node name of ``sea run``'s :class:`LoopWatcher`, and of its lifecycle client.
WATCHER = "sea_run_watcher"
LIFECYCLE_CLIENT = "sea_run_lifecycle"
#: Bound on one call of the recorder's ``~/matched`` service, s (its request is repeated
#: within it: a server drops the response to a client it has not matched yet); the call is
#: made again until the start-up time-out.
RECORDER_CALL_S = 1.0


class LoopWatcher:
    """An in-process ROS node that follows the loop's stamps and the ROS graph.

    It takes the stamps of the plant's ``joint_states`` and of the trajectory's ``reference``:
    the run's time is the newest state's stamp minus the oldest reference's (the trajectory's
    start; a real-time plant may run braked for a while before the trajectory node gets its
    first state). Its subscriptions are BEST_EFFORT, KEEP_LAST 1, raw: a stamp or two more or
    less make no difference here, and they must never slow the loop's RELIABLE publishers down.
    They are polled (:meth:`spin_once` takes the newest message of each and decodes only its
    stamp), not run by an executor: an executor woke up and deserialized every message, 2000
    a second, which took ~40 % of a core, a fifth of this 2-core machine, from the loop.
    rclpy's signal handlers are off: ``sea run`` handles SIGINT/SIGTERM itself.

    Parameters
    ----------
    domain_id : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID`` or 0).
    """

    def __init__(self, domain_id: int | None) -> None:
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self._rclpy = rclpy
        self.context = ros_context(domain_id)
        self.node = rclpy.create_node(WATCHER, context=self.context)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT
        )

        def unused(_msg: object) -> None:  # polled, never called by an executor
            pass

        self._state_sub = self.node.create_subscription(
            JointState, "joint_states", unused, qos, raw=True
        )
        self._reference_sub = self.node.create_subscription(
            JointTrajectory, "reference", unused, qos, raw=True
        )
        #: Oldest reference stamp and newest state stamp seen, s (None before the first).
        self.start: float | None = None
        self.last_state: float | None = None
        #: Wall (monotonic) time of the last new state, s.
        self.last_progress = time.monotonic()

    @staticmethod
    def _take_stamp(subscription: object) -> float | None:
        """``header.stamp`` (s) of the newest message of ``subscription``, None if none came."""
        from sea_plant.ros_params import joint_state_stamp_ns

        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, True)
        # Both types start with a std_msgs/Header: the stamp is at the same place.
        return None if taken is None else joint_state_stamp_ns(taken[0]) * 1e-9

    def poll(self) -> None:
        """Take the newest state and reference stamps."""
        stamp = self._take_stamp(self._state_sub)
        if stamp is not None and (self.last_state is None or stamp > self.last_state):
            self.last_state = stamp
            self.last_progress = time.monotonic()
        stamp = self._take_stamp(self._reference_sub)
        if stamp is not None:
            self.start = stamp if self.start is None else min(self.start, stamp)

    @property
    def elapsed(self) -> float | None:
        """Plant time since the trajectory's start, s (None before both were seen)."""
        if self.start is None or self.last_state is None:
            return None
        return self.last_state - self.start

    def spin_once(self, timeout_s: float) -> None:
        """Wait ``timeout_s``, then :meth:`poll`."""
        time.sleep(timeout_s)
        self.poll()

    def endpoints(self, topic: str) -> set[tuple[str, str]]:
        """``(node name, "publisher" | "subscription")`` of the endpoints of ``/<topic>``."""
        name = f"/{topic}"
        return {
            (i.node_name, "publisher") for i in self.node.get_publishers_info_by_topic(name)
        } | {(i.node_name, "subscription") for i in self.node.get_subscriptions_info_by_topic(name)}

    def has_service(self, name: str) -> bool:
        """Whether a service ``name`` (fully qualified) shows in the ROS graph."""
        return any(n == name for n, _types in self.node.get_service_names_and_types())

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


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


class RunError(Exception):
    """A run that did not complete: a node died, a time-out, or an interrupt.

    Attributes
    ----------
    exit_code : int
        The exit code of ``sea run``.
    """

    def __init__(self, message: str, exit_code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Supervisor:
    """Starts the nodes of a run, watches them and the loop, and stops them.

    Parameters
    ----------
    specs : sequence of NodeSpec
        Recorder, controller, trajectory, plant: start order (:func:`run_nodes`).
    commands : mapping
        Command line per node name.
    log_dir : Path
        Where the node logs go.
    env : mapping
        Environment of the nodes.
    watcher : LoopWatcher
        The in-process node following the loop.
    """

    def __init__(
        self,
        specs: Sequence[NodeSpec],
        commands: Mapping[str, list[str]],
        log_dir: Path,
        env: Mapping[str, str],
        watcher: LoopWatcher,
    ) -> None:
        self.specs = list(specs)
        self.commands = commands
        self.log_dir = log_dir
        self.env = env
        self.watcher = watcher
        self.processes: dict[str, NodeProcess] = {}
        nodes = [n for s in self.specs for n in s.nodes]
        (controller,) = [n for n in nodes if n.package == "sea_controller"]
        #: Endpoints each topic must show before the plant is configured: every other node's
        #: subscription to joint_states, the recorder matching reference and torque_command.
        self.ready = {
            "joint_states": {(n.name, "subscription") for n in nodes if n != PLANT},
            "reference": {(TRAJECTORY.name, "publisher"), (RECORDER.name, "subscription")},
            "torque_command": {(controller.name, "publisher"), (RECORDER.name, "subscription")},
        }
        self.signal_received: int | None = None
        #: The managed nodes, in the order they are configured (controller, plant).
        self.managed = managed_nodes(self.specs)
        #: Managed nodes that went through ``shutdown``.
        self.shut_down: set[str] = set()
        self.lifecycle = None  # LifecycleClient, made at the first transition (imports rclpy)
        #: SCHED_FIFO priority of the plant (0: normal scheduling), see RT_PRIORITY_OFFSETS.
        self.rt_priority = 0
        self.node_cpu_cores: dict[str, float] = {}
        self.loop_wall_s: float | None = None

    def on_signal(self, signum: int, _frame: object) -> None:
        """Signal handler: remember the request, the supervision loop acts on it."""
        self.signal_received = signum

    def start(self, spec: NodeSpec) -> NodeProcess:
        """Start one node (under SCHED_FIFO if :attr:`rt_priority` and it is in the loop)."""
        process = NodeProcess(
            spec, self.commands[spec.name], self.log_dir / f"{spec.name}.log", self.env
        )
        self.processes[spec.name] = process
        note = ""
        if self.rt_priority and spec.name in RT_PRIORITY_OFFSETS:
            priority = self.rt_priority + RT_PRIORITY_OFFSETS[spec.name]
            error = set_realtime_priority(process.pid, priority)
            note = f", SCHED_FIFO {priority}" if error is None else f", normal priority ({error})"
        print(f"started {spec.name} (pid {process.pid}){note}, log {process.log_path}", flush=True)
        return process

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system, s) used so far by each started node still running."""
        return {name: process_cpu_seconds(p.pid) for name, p in self.processes.items()}

    def ended_by_shutdown(self, process_name: str) -> bool:
        """Whether every managed node of a process went through ``shutdown`` (it may exit 0)."""
        (spec,) = [s for s in self.specs if s.name == process_name]
        managed = [n.name for n in spec.nodes if n in self.managed]
        return bool(managed) and set(managed) <= self.shut_down

    def check(self) -> None:
        """Raise RunError if a node has exited (not after its shutdown) or a signal came."""
        if self.signal_received is not None:
            name = signal.Signals(self.signal_received).name
            raise RunError(f"interrupted by {name}", 128 + self.signal_received)
        for name, process in self.processes.items():
            code = process.poll()
            if code is not None and not self.ended_by_shutdown(name):
                how = f"exit code {code}" if code >= 0 else f"signal {signal.Signals(-code).name}"
                raise RunError(
                    f"node {name} died ({how}); last lines of {process.log_path}:\n"
                    + process.tail()
                )

    def wait_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Supervise until ``done()``; RunError after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while not done():
            self.check()
            if time.monotonic() > deadline:
                raise RunError(f"time-out after {timeout_s:g} s waiting for {what}")
            self.watcher.spin_once(_POLL_S)
        self.check()

    def lifecycle_client(self) -> LifecycleClient:
        """The run's client of the nodes' services (made at the first use)."""
        from sea_bringup_scripts.lifecycle_client import LifecycleClient

        if self.lifecycle is None:
            self.lifecycle = LifecycleClient(
                self.watcher.context, LIFECYCLE_CLIENT, on_wait=self.check
            )
        return self.lifecycle

    def transition(self, spec: NodeSpec, transition: str, timeout_s: float) -> None:
        """Drive one lifecycle transition; RunError naming the node and the transition."""
        from sea_bringup_scripts.lifecycle_client import LifecycleError

        try:
            state = self.lifecycle_client().change_state(f"/{spec.name}", transition, timeout_s)
        except LifecycleError as exc:
            raise RunError(f"lifecycle transition failed: {exc}") from None
        if transition == "shutdown":
            self.shut_down.add(spec.name)
        print(f"{spec.name}: {transition} -> {state}", flush=True)

    def wait_recorded(self, topics: Sequence[str], timeout_s: float) -> None:
        """Until the recorder has matched every publisher of ``topics`` that the graph shows.

        Asked of the recorder itself (its ``~/matched`` service): this process's graph shows
        endpoints before the recorder's side of a match is made, and a state or transition
        published in between would be missing from the bag.
        """
        from std_srvs.srv import Trigger

        from sea_bringup_scripts.lifecycle_client import LifecycleError

        def matched() -> bool:
            wanted = {
                t: sum(k == "publisher" for _, k in self.watcher.endpoints(t[1:])) for t in topics
            }
            try:
                response = self.lifecycle_client().call(
                    f"/{RECORDER.name}",
                    "matched",
                    "matched",
                    Trigger,
                    Trigger.Request(),
                    RECORDER_CALL_S,
                    repeat=True,
                )
            except LifecycleError:
                return False
            counts = json.loads(response.message)
            return all(0 < n <= counts.get(t, 0) for t, n in wanted.items())

        self.wait_until(matched, timeout_s, "the recorder to match " + ", ".join(topics))

    def wait_managed(self, spec: NodeSpec, timeout_s: float) -> None:
        """Until a managed node's lifecycle services show and its transition events are matched.

        Matched by the recorder (:meth:`wait_recorded`), so that every transition is in the bag.
        """
        self.wait_until(
            lambda: self.watcher.has_service(f"/{spec.name}/change_state"),
            timeout_s,
            f"the lifecycle services of {spec.name}",
        )
        self.wait_recorded([transition_event_topic(spec)], timeout_s)

    def run(self, duration: float, startup_timeout_s: float, stall_timeout_s: float) -> None:
        """Start the nodes, activate them, run ``duration`` (s), then shut the managed down.

        The run lasts until the plant has run ``duration`` plus :data:`STOP_MARGIN_S`.
        Order: start every process (recorder first); configure the controller; once every
        subscriber's topics show, configure the plant; activate the controller, then the
        plant. At the end: deactivate the controller, then the plant; clean up and shut down
        both.
        """
        for spec in self.specs:
            self.start(spec)
            self.check()
        # Configured once every subscriber is up, so that the recorder gets the first state
        # (the plant's clock starts at its activation, min_subscribers matched).
        *first, plant = self.managed
        for spec in first:
            self.wait_managed(spec, startup_timeout_s)
            self.transition(spec, "configure", startup_timeout_s)
        self.wait_until(
            lambda: all(ends <= self.watcher.endpoints(t) for t, ends in self.ready.items()),
            startup_timeout_s,
            "the nodes' topics: " + ", ".join(sorted(self.ready)),
        )
        self.wait_managed(plant, startup_timeout_s)
        self.transition(plant, "configure", startup_timeout_s)
        # Every state, reference and command recorded from the first on.
        self.wait_recorded(LOOP_TOPICS, startup_timeout_s)
        # The controller first: active before the plant's clock starts, it answers the first
        # state at once, so the (real-time) plant does not run braked while the controller's
        # activation is still on its way (a run is timed from the trajectory's first sample).
        for spec in self.managed:
            self.transition(spec, "activate", startup_timeout_s)
        self.wait_until(
            lambda: self.watcher.elapsed is not None,
            startup_timeout_s,
            "the plant's first joint_states and the trajectory's first reference",
        )
        # CPU of the nodes while the loop runs (start-up excluded): from here to the stop.
        cpu, wall = self.cpu_seconds(), time.monotonic()
        cpu = {name: cpu.get(name, 0.0) for name in (s.name for s in self.specs)}
        end = duration + STOP_MARGIN_S
        while self.watcher.elapsed < end:
            self.check()
            if time.monotonic() - self.watcher.last_progress > stall_timeout_s:
                raise RunError(
                    f"the loop stalled: no new joint_states for {stall_timeout_s:g} s "
                    f"at t = {self.watcher.elapsed:.3f} s"
                )
            self.watcher.spin_once(_POLL_S)
        #: CPU time of each node over the loop's wall time (cores), and that wall time (s).
        self.loop_wall_s = time.monotonic() - wall
        self.node_cpu_cores = {
            name: (used - cpu[name]) / self.loop_wall_s for name, used in self.cpu_seconds().items()
        }
        for transition in ("deactivate", "cleanup", "shutdown"):
            for spec in self.managed:
                self.transition(spec, transition, startup_timeout_s)

    def close(self) -> None:
        """Destroy the lifecycle client's node (the watcher's context stays)."""
        if self.lifecycle is not None:
            self.lifecycle.close()
            self.lifecycle = None

    def stop(self) -> dict[str, Ending]:
        """Stop every started node: the loop's three together, then the recorder.

        The loop first, all at once (in lockstep the plant steps on as long as both it and the
        controller run, and a node takes a while to act on SIGINT); the recorder last, so that
        it writes everything the others published.
        """
        started = [self.processes[s.name] for s in self.specs if s.name in self.processes]
        recorder = [p for p in started if p.spec == RECORDER]
        return stop_processes([[p for p in started if p.spec != RECORDER], recorder])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea run``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLER_SPECS), default="dsc")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument(
        "--duration", type=float, help="run length in s of plant time (default: config)"
    )
    parser.add_argument(
        "--bag", help="output .mcap (default: out/run_<controller>_<mode>_<time>.mcap)"
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: inherited)")
    parser.add_argument(
        "--composed",
        action="store_true",
        help="run plant, trajectory and controller in one process and executor (composed_loop)",
    )
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=60.0,
        help="wall time allowed for the nodes to come up, s (default 60)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=20,
        help="realtime mode: SCHED_FIFO priority of the plant (controller one less, trajectory "
        "two less) if permitted; 0: normal scheduling (default 20)",
    )
    parser.add_argument(
        "--stall-timeout",
        type=float,
        default=10.0,
        help="wall time without a new state after which the run fails, s (default 10)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``sea run``; returns the exit code."""
    config_path = resolve_config(args.config).resolve()
    # The offline experiment of the same file: validates it before any process starts and
    # gives the duration sea sim would use.
    experiment = build_experiment(load_config(config_path), args.controller, None, args.duration)
    duration = check_scalar("duration", experiment.duration, 0.0, None, lo_open=True)
    if args.domain_id is not None:
        check_scalar("domain-id", args.domain_id, 0, 232)
    bag = Path(args.bag or default_bag_path(args.controller, args.mode)).resolve()
    log_dir = logs_dir(bag)
    log_dir.mkdir(parents=True, exist_ok=True)
    plant_stats_path(bag).unlink(missing_ok=True)  # a former run's: no stale stall warning
    specs = run_nodes(args.controller, args.composed)
    managed = managed_nodes(specs)
    commands = {
        s.name: process_command(s, config_path, args.mode, bag, managed, log_dir) for s in specs
    }
    env = run_environment(args.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    print(
        f"sea run: {args.controller} controller, {args.mode}, {duration:g} s, config "
        f"{config_path}, bag {bag}, ROS_DOMAIN_ID {env.get('ROS_DOMAIN_ID', '0 (default)')}",
        flush=True,
    )
    watcher = LoopWatcher(args.domain_id)
    supervisor = Supervisor(specs, commands, log_dir, env, watcher)
    if args.mode == "realtime":
        supervisor.rt_priority = int(check_scalar("rt-priority", args.rt_priority, 0, 97))
    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, supervisor.on_signal) for s in handled}
    failure: RunError | None = None
    if supervisor.rt_priority:  # the watcher's threads (Fast DDS's), until the analysis
        set_realtime_priority(os.getpid(), supervisor.rt_priority + RT_PRIORITY_OFFSETS[WATCHER])
    try:
        supervisor.run(duration, args.startup_timeout, args.stall_timeout)
    except RunError as exc:
        failure = exc
    finally:
        supervisor.close()
        endings = supervisor.stop()
        watcher.close()
        if supervisor.rt_priority:
            set_realtime_priority(os.getpid(), 0)
        for s, handler in previous.items():
            signal.signal(s, handler)
    if failure is not None:
        print(f"sea run: {failure}", file=sys.stderr)
    # After a failure, nodes stopped while starting up end uncleanly: only escalations count.
    # A managed node shut down through its lifecycle exits 0 before the stop.
    unclean = {
        name: ending
        for name, ending in endings.items()
        if not (ending.clean or (supervisor.ended_by_shutdown(name) and ending.code == 0))
        and (failure is None or ending.escalated)
    }
    for name, ending in unclean.items():
        print(f"sea run: {name} did not stop cleanly ({ending})", file=sys.stderr)
    if failure is not None:
        return failure.exit_code
    cores = supervisor.node_cpu_cores
    run_stats_path(bag).write_text(
        json.dumps(
            {
                "cpu_cores": sum(cores.values()),
                "node_cpu_cores": cores,
                "loop_wall_s": supervisor.loop_wall_s,
            }
        )
    )
    print_analysis([analyze_bag(bag, duration, args.controller)])
    warning = stall_warning(plant_stats_path(bag))
    if warning is not None:
        print(warning, file=sys.stderr)
    return EXIT_FAILED if unclean or warning else 0


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea replay``."""
    parser.add_argument("bag", help="recorded run (.mcap)")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="speed factor of the recorded timing (default 1)"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument(
        "--topic",
        action="append",
        dest="topics",
        help="replay this recorded topic only (repeatable; default: all, /clock included)",
    )
    parser.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every topic before starting",
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: inherited)")


def replay_main(args: argparse.Namespace) -> int:
    """Run ``sea replay`` (:func:`replay.replay`) until the end or SIGINT/SIGTERM; exit code 0."""
    import threading

    import rclpy

    from sea_bringup_scripts.replay import replay

    if args.domain_id is not None:
        check_scalar("domain-id", args.domain_id, 0, 232)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.update(dds_environment(os.environ))  # before the context: Fast DDS reads it once
    stop = threading.Event()
    handled = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda _signum, _frame: stop.set()) for s in handled}
    context = ros_context(args.domain_id)
    node = rclpy.create_node("sea_replay", context=context)
    try:
        count = replay(
            args.bag,
            args.rate,
            args.topics,
            args.loop,
            node,
            wait_for_subscribers=args.wait_for_subscribers,
            stop_event=stop,
        )
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"sea replay: {count} messages published from {args.bag}")
    return 0
