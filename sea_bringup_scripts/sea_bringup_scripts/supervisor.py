"""``sea run``'s supervisor: start a run's processes, drive their lifecycle, follow, stop.

:class:`LoopWatcher` is an in-process ROS node following the loop's stamps and the ROS
graph; :class:`Supervisor` starts the processes of a :class:`~sea_bringup_scripts.plan.RunPlan`
(:mod:`sea_bringup_scripts.processes`), drives the managed nodes' transitions
(:mod:`sea_bringup_scripts.lifecycle_client`), runs until the loop has run its duration and
stops every process. rclpy is imported when a watcher is made, not with this module.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from sea_bringup_scripts.nodes import PLANT, RECORDER, TRAJECTORY, WATCHER, NodeSpec
from sea_bringup_scripts.plan import LOOP_TOPICS, RunPlan, transition_event_topic
from sea_bringup_scripts.processes import (
    STOP_TIMEOUT_S,
    Ending,
    NodeProcess,
    process_cpu_seconds,
    set_realtime_priority,
    stop_processes,
    wait_exit,
)

if TYPE_CHECKING:  # imports rclpy, which only the commands that run nodes load
    from sea_bringup_scripts.lifecycle_client import LifecycleClient

#: Plant time recorded past the requested duration, s: the state after the last sample holds
#: that sample's torque, and the last few messages in flight when the plant stops are spared.
STOP_MARGIN_S = 0.05

# Period of the supervision loop (children alive, signals, loop progress), s.
_POLL_S = 0.05

# Exit codes: node died / time-out / unclean stop; 128 + signal number when interrupted.
EXIT_FAILED = 1

#: Node name of ``sea run``'s lifecycle client (its watcher's: :data:`nodes.WATCHER`).
LIFECYCLE_CLIENT = "sea_run_lifecycle"

#: Bound on one call of the recorder's ``~/matched`` service, s (its request is repeated
#: within it: a server drops the response to a client it has not matched yet); the call is
#: made again until the start-up time-out.
RECORDER_CALL_S = 1.0


class LoopWatcher:
    """An in-process ROS node that follows the loop's stamps and the ROS graph.

    It takes the stamps of the trajectory's ``reference`` windows (each stamped with the state
    it was published on): the run's time is the newest window's stamp minus the oldest's (the
    trajectory's start; a real-time plant may run braked for a while before the trajectory
    node gets its first state), so it lags the plant by at most ``window_stride`` periods,
    less than :data:`STOP_MARGIN_S`. It does not read ``joint_states``: each reader of the
    plant's states costs the plant's publish a delivery and a process woken up in every period
    (README, Performance). Its subscription is BEST_EFFORT, KEEP_LAST 1, raw: a stamp more or
    less makes no difference here, and it must never slow the loop's RELIABLE publishers down.
    They are polled (:meth:`spin_once` takes the newest message of each and decodes only its
    stamp), not run by an executor: an executor woke up and deserialized every message, 2000
    a second, which took ~40 % of a core, a fifth of this 2-core machine, from the loop.
    rclpy's signal handlers are off: ``sea run`` handles SIGINT/SIGTERM itself.

    Parameters
    ----------
    domain_id : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID`` or 0).
    namespace : str
        The run's namespace (``/a/b`` or ``""``): the loop's topics are in it.
    """

    def __init__(self, domain_id: int | None, namespace: str = "") -> None:
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import JointTrajectory

        self._rclpy = rclpy
        from sea_plant.ros_common import ros_context

        self.context = ros_context(domain_id)
        self.node = rclpy.create_node(WATCHER.name, namespace=namespace, context=self.context)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT
        )

        def unused(_msg: object) -> None:  # polled, never called by an executor
            pass

        self._reference_sub = self.node.create_subscription(
            JointTrajectory, "reference", unused, qos, raw=True
        )
        #: Oldest and newest reference stamps seen, s (None before the first).
        self.start: float | None = None
        self.last: float | None = None
        #: Wall (monotonic) time of the last new stamp, s.
        self.last_progress = time.monotonic()

    @staticmethod
    def _take_stamp(subscription: object) -> float | None:
        """``header.stamp`` (s) of the newest message of ``subscription``, None if none came."""
        from sea_plant.cdr import joint_state_stamp_ns

        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, True)
        # Both types start with a std_msgs/Header: the stamp is at the same place.
        return None if taken is None else joint_state_stamp_ns(taken[0]) * 1e-9

    def poll(self) -> None:
        """Take the newest reference stamp."""
        stamp = self._take_stamp(self._reference_sub)
        if stamp is None:
            return
        self.start = stamp if self.start is None else min(self.start, stamp)
        if self.last is None or stamp > self.last:
            self.last = stamp
            self.last_progress = time.monotonic()

    @property
    def elapsed(self) -> float | None:
        """Plant time since the trajectory's start, s (None before both were seen)."""
        if self.start is None or self.last is None:
            return None
        return self.last - self.start

    def spin_once(self, timeout_s: float) -> None:
        """Wait ``timeout_s``, then :meth:`poll`."""
        time.sleep(timeout_s)
        self.poll()

    def endpoints(self, topic: str) -> set[tuple[str, str]]:
        """``(node name, "publisher" | "subscription")`` of the endpoints of ``topic``.

        ``topic`` is a fully qualified name.
        """
        publishers = self.node.get_publishers_info_by_topic(topic)
        subscriptions = self.node.get_subscriptions_info_by_topic(topic)
        return {(i.node_name, "publisher") for i in publishers} | {
            (i.node_name, "subscription") for i in subscriptions
        }

    def has_service(self, name: str) -> bool:
        """Whether a service ``name`` (fully qualified) shows in the ROS graph."""
        return any(n == name for n, _types in self.node.get_service_names_and_types())

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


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
    plan : RunPlan
        The run (:func:`~sea_bringup_scripts.plan.plan_run`): processes in start order, the
        managed nodes, the namespace.
    commands : mapping
        Command line per process name.
    log_dir : Path
        Where the node logs go.
    env : mapping
        Environment of the nodes.
    watcher : LoopWatcher
        The in-process node following the loop.
    """

    def __init__(
        self,
        plan: RunPlan,
        commands: Mapping[str, list[str]],
        log_dir: Path,
        env: Mapping[str, str],
        watcher: LoopWatcher,
    ) -> None:
        self.plan = plan
        self.specs = list(plan.processes)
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
            plan.name("joint_states"): {(n.name, "subscription") for n in nodes if n != PLANT},
            plan.name("reference"): {
                (TRAJECTORY.name, "publisher"),
                (RECORDER.name, "subscription"),
            },
            plan.name("torque_command"): {
                (controller.name, "publisher"),
                (RECORDER.name, "subscription"),
            },
        }
        self.signal_received: int | None = None
        #: The managed nodes, in the order they are configured (controller, plant).
        self.managed = plan.managed
        #: Managed nodes that went through ``shutdown``.
        self.shut_down: set[str] = set()
        self.lifecycle = None  # LifecycleClient, made at the first transition (imports rclpy)
        #: SCHED_FIFO priority of the plant (0: normal scheduling); each process gets its
        #: spec's :meth:`~sea_bringup_scripts.nodes.NodeSpec.fifo_priority` of it.
        self.rt_priority = 0
        #: Whether setting a SCHED_FIFO priority failed (warned once).
        self.fifo_refused = False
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
        note, error = "", None
        if self.rt_priority:
            priority = spec.fifo_priority(self.rt_priority)
            error = set_realtime_priority(process.pid, priority)
            note = f", SCHED_FIFO {priority}" if error is None else f", normal priority ({error})"
        print(f"started {spec.name} (pid {process.pid}){note}, log {process.log_path}", flush=True)
        if error is not None and not self.fifo_refused:
            self.fifo_refused = True
            print(
                f"sea run: WARNING: SCHED_FIFO refused ({error}): the loop runs under normal "
                "scheduling, where on a busy machine it misses cycles in bursts (README, "
                "Performance); give the user an rtprio limit, or --rt-priority 0 to choose "
                "normal scheduling",
                file=sys.stderr,
                flush=True,
            )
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
            state = self.lifecycle_client().change_state(
                self.plan.name(spec.name), transition, timeout_s
            )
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
                t: sum(k == "publisher" for _, k in self.watcher.endpoints(t)) for t in topics
            }
            try:
                response = self.lifecycle_client().call(
                    self.plan.name(RECORDER.name),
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
            lambda: self.watcher.has_service(self.plan.name(f"{spec.name}/change_state")),
            timeout_s,
            f"the lifecycle services of {spec.name}",
        )
        self.wait_recorded([transition_event_topic(self.plan, spec)], timeout_s)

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
        self.wait_recorded([self.plan.name(t) for t in LOOP_TOPICS], startup_timeout_s)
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
                    f"the loop stalled: no new reference window for {stall_timeout_s:g} s "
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
        it writes everything the others published. A process whose managed nodes all went
        through ``shutdown`` exits by itself (after its linger): it is given
        :data:`~sea_bringup_scripts.processes.STOP_TIMEOUT_S` to do so before any signal, which
        would land in its teardown (a SIGINT there killed bc_node in 31 of 36 tries).
        """
        started = [self.processes[s.name] for s in self.specs if s.name in self.processes]
        wait_exit([p for p in started if self.ended_by_shutdown(p.spec.name)], STOP_TIMEOUT_S)
        recorder = [p for p in started if p.spec == RECORDER]
        return stop_processes([[p for p in started if p.spec != RECORDER], recorder])
