"""The ROS side of ``sea check-driver``: start the driver, drive its lifecycle, record its states.

:func:`probe_driver` starts the driver command in its own process group and an isolated ROS
domain, then a probe node (:class:`DriverProbe`) in this process runs the sequence below and
hands the recorded ``joint_states`` to the rules of :mod:`sea_bringup_scripts.check_driver`:

1. wait for the node's lifecycle services; it must be ``unconfigured``; ``configure``,
   ``activate``; wait for the first state (N from its names);
2. command ``u`` (:data:`COMMAND_NM`, alternating signs) for ``rate_window`` s: rate, stamps,
   motor effort follows the command;
3. NaN and wrong-size commands, alternating, for :data:`PHASE_S`;
4. ``u`` again for :data:`PHASE_S`, then no command for ``command_timeout`` (the driver's
   parameter, or :data:`~sea_bringup_scripts.check_driver.COMMAND_TIMEOUT_MAX_S`) plus
   :data:`~sea_bringup_scripts.check_driver.WATCHDOG_MARGIN_S` plus :data:`PHASE_S`: the
   safe torque (the driver's ``safe_torque`` parameter, or zeros);
5. ``u`` again; a second publisher on ``torque_command`` (another node of the probe) sends
   ``-u``: the driver must go to the safe torque (every state from the first at it on, for
   :data:`PHASE_S`) and publish a diagnostics status at level ERROR; once the second
   publisher is destroyed, ``u`` must be applied again;
6. ``u`` again; the driver's joint trip range is narrowed at run time (one
   SetParametersAtomically: link 1's bound just past where it is, margin 0,
   :func:`~sea_bringup_scripts.check_driver.trip_window`), so the link is outside without
   moving: zero torque (every state from the first at zero on, :data:`PHASE_S`) and a
   diagnostics status at level ERROR; the start's range set back, zero torque still
   (latched) for :data:`PHASE_S`; ``deactivate``, ``activate``: ``u`` applied again;
7. ``u`` again for :data:`PHASE_S`, ``deactivate`` while ``u`` is still sent, :data:`PHASE_S`
   more: zero motor effort, states still published;
8. ``cleanup``, ``shutdown``: the process exits 0.

Commands go out every :data:`COMMAND_PERIOD_S` (faster than any ``command_timeout`` the
contract allows); the phases are placed on the states' stamps with the system clock, the ROS
clock the contract has the driver stamp with.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from sea_bringup_scripts.arm_names import DEFAULT_NAMES, ArmNames
from sea_bringup_scripts.check_driver_rules import (
    COMMAND_TIMEOUT_MAX_S,
    LIMIT_PARAMETERS,
    SETTLE_S,
    WATCHDOG_MARGIN_S,
    Sample,
    Verdict,
    all_verdicts,
    between,
    check_bad_commands,
    check_follows,
    check_joint_limits,
    check_names,
    check_rate,
    check_safe,
    check_single_commander,
    check_stamps,
    check_values,
    joint_count,
    names_error,
    trip_window,
)
from sea_bringup_scripts.lifecycle_client import LifecycleClient, LifecycleError
from sea_bringup_scripts.nodes import NodeSpec
from sea_bringup_scripts.plan import run_environment
from sea_bringup_scripts.processes import NodeProcess, stop_processes
from sea_plant.cdr import decode_joint_state
from sea_plant.ros_common import reliable_qos, ros_context

#: Magnitude of the probe's torque command, N m (signs alternate over the motors): small, so
#: that it is within any motor's limits and moves a real arm gently.
COMMAND_NM = 0.5
#: Period of the probe's commands, s.
COMMAND_PERIOD_S = 0.005
#: Length of the short phases (bad commands, re-established command, inactive), s.
PHASE_S = 0.3
#: Longest wait for the states stamped before the end of a phase to arrive, s.
DRAIN_S = 2.0
#: Period of a repeated service request until one is answered, s.
RETRY_S = 0.5
#: Longest wait for an effect the checker provokes (a second commander's match, a trip), s.
EFFECT_TIMEOUT_S = 2.0
#: QoS of the probe's joint_states subscription: RELIABLE, depth 1000 (1 s of states: none is
#: lost while a service call is waited for); of its torque_command publisher: RELIABLE, 10.
STATE_QOS = reliable_qos(1000)
COMMAND_QOS = reliable_qos(10)


class DriverProbe:
    """The checker's node: lifecycle calls, torque commands, recorded joint_states.

    Parameters
    ----------
    context : rclpy.context.Context
        Initialised, in the driver's domain.
    node_name : str
        The driver's node name.
    process : NodeProcess
        The driver's process (its exit ends every wait).
    """

    def __init__(
        self,
        context: object,
        node_name: str,
        process: NodeProcess,
        arm: ArmNames = DEFAULT_NAMES,
    ) -> None:
        self.process = process
        #: The names the driver's joint_states must carry.
        self.arm = arm
        self.target = f"/{node_name}"
        self.node = Node("sea_check_driver", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.lifecycle = LifecycleClient(
            context, "sea_check_driver_lifecycle", self.executor, self._check_alive
        )
        #: Every state received, in arrival order.
        self.samples: list[Sample] = []
        self.node.create_subscription(
            JointState, "joint_states", self._on_state, STATE_QOS, raw=True
        )
        self._publisher = self.node.create_publisher(
            Float64MultiArray, "torque_command", COMMAND_QOS
        )
        #: Commands sent in turn every COMMAND_PERIOD_S (none: silence), by a thread of their
        #: own: in the executor's thread, behind 1000 states/s, they came late on a loaded
        #: machine (gaps beyond a 20 ms command_timeout).
        self.payloads: list[list[float]] = []
        #: A second commander's publisher (another node) and what it sends, or None.
        self.second: tuple[object, list[float]] | None = None
        self._second_node = Node("sea_check_driver_second_commander", context=context)
        #: Arrival times (system clock, ns) of the diagnostics statuses at level ERROR.
        self.errors: list[int] = []
        self.node.create_subscription(
            DiagnosticArray, "diagnostics", self._on_diagnostics, reliable_qos(100)
        )
        self._sent = 0
        self._send_lock = threading.Lock()  # a publisher is not destroyed while it publishes
        self._stop = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, daemon=True)
        self._sender.start()

    def _on_state(self, data: bytes) -> None:
        arrival = time.time_ns()
        try:
            view = decode_joint_state(data)
        except ValueError:  # not a JointState: the values check reports missing states
            return
        self.samples.append(Sample(arrival, *view))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if any(status.level == DiagnosticStatus.ERROR for status in msg.status):
            self.errors.append(time.time_ns())

    def _send_loop(self) -> None:
        deadline = time.monotonic()
        while not self._stop.is_set():
            self._publish()
            deadline += COMMAND_PERIOD_S
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def _publish(self) -> None:
        payloads = self.payloads  # replaced whole by the sequence, never changed in place
        if not payloads:
            return
        data = payloads[self._sent % len(payloads)]
        self._sent += 1
        self._publisher.publish(_command(data))
        with self._send_lock:
            if self.second is not None:
                self.second[0].publish(_command(self.second[1]))

    def _check_alive(self) -> None:
        """Abort a wait (and the sequence) once the driver's process has exited."""
        if not self.alive:
            raise _StopError(f"the driver process exited with code {self.process.poll()}")

    @property
    def alive(self) -> bool:
        """Whether the driver's process still runs."""
        return self.process.poll() is None

    def spin_for(self, seconds: float) -> bool:
        """Run the callbacks for ``seconds``; False (at once) if the driver exited."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if not self.alive:
                return False
            self.executor.spin_once(timeout_sec=0.005)
        return self.alive

    def parameters(self, names: Sequence[str], timeout_s: float) -> dict[str, object]:
        """The driver's values of ``names`` (None where not declared or not answered)."""
        client = self.node.create_client(GetParameters, f"{self.target}/get_parameters")
        values: dict[str, object] = dict.fromkeys(names)
        try:
            deadline = time.monotonic() + timeout_s
            while not client.service_is_ready() and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.01)
            for name in names:  # one by one: an undeclared name empties the whole answer
                future = self._answered(client, GetParameters.Request(names=[name]), deadline)
                if future is not None and len(future.result().values) == 1:
                    values[name] = parameter_value_to_python(future.result().values[0])
            return values
        finally:
            self.node.destroy_client(client)

    def _answered(self, client: object, request: object, deadline: float) -> object | None:
        """The first answered future of ``request``, re-sent every :data:`RETRY_S`; or None.

        A server drops the response to a client it has not matched yet (the client's side of
        the match comes first), so one request can stay unanswered for good.
        """
        futures: list = []
        sent = -float("inf")
        while time.monotonic() < deadline:
            done = next((f for f in futures if f.done()), None)
            if done is not None:
                return done
            if time.monotonic() - sent > RETRY_S:
                sent = time.monotonic()
                futures.append(client.call_async(request))
            self.executor.spin_once(timeout_sec=0.01)
        return None

    def _received_until_now(self) -> int:
        """Now (system clock, ns), once the states stamped up to now have been received.

        A loaded machine delays them; at most :data:`DRAIN_S` is waited (a driver that
        stopped publishing).
        """
        now = time.time_ns()
        deadline = time.monotonic() + DRAIN_S
        while not (self.samples and self.samples[-1].stamp_ns >= now):
            if time.monotonic() > deadline or not self.spin_for(0.005):
                break
        return now

    def _wait_for_effort(self, torque: np.ndarray, timeout_s: float) -> bool:
        """Spin until a new state shows ``torque`` (N m) as motor effort, at most ``timeout_s``."""
        seen = len(self.samples)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.spin_for(0.01):
            new, seen = self.samples[seen:], len(self.samples)
            if any(check_follows([s], torque, torque, self.arm).passed for s in new):
                return True
        return False

    def run(self, timeout_s: float, rate_window_s: float) -> list[Verdict]:
        """The whole sequence; every check's verdict, in the order of ``CHECKS``."""
        verdicts: list[Verdict] = []
        try:
            self._sequence(verdicts, timeout_s, rate_window_s)
        except _StopError as stop:
            return all_verdicts(verdicts, str(stop))
        return all_verdicts(verdicts, "an earlier step failed")

    def _transition(self, verdicts: list[Verdict], name: str, transition: str, t: float) -> None:
        try:
            reached = self.lifecycle.change_state(self.target, transition, t)
        except LifecycleError as exc:
            verdicts.append(Verdict(name, False, str(exc)))
            raise _StopError(f"{transition} failed") from None
        verdicts.append(Verdict(name, True, f"{transition} -> {reached}"))

    def _sequence(self, verdicts: list[Verdict], timeout_s: float, window_s: float) -> None:
        try:
            appeared = self.lifecycle.wait_for_node(self.target, timeout_s)
        except _StopError as exc:
            verdicts.append(Verdict("node_appears", False, str(exc)))
            raise
        if not appeared:
            reason = f"no {self.target}/get_state, change_state within {timeout_s:g} s"
            verdicts.append(Verdict("node_appears", False, reason))
            raise _StopError("the node did not appear")
        verdicts.append(Verdict("node_appears", True, f"{self.target} lifecycle services"))
        state = self.lifecycle.get_state(self.target, timeout_s)
        verdicts.append(
            Verdict("starts_unconfigured", state == "unconfigured", f"state at start: {state}")
        )
        if state != "unconfigured":
            raise _StopError("the node did not start unconfigured")
        settings = self.parameters(["command_timeout", "safe_torque", *LIMIT_PARAMETERS], timeout_s)

        self._transition(verdicts, "configure", "configure", timeout_s)
        self._transition(verdicts, "activate", "activate", timeout_s)
        first = time.monotonic()
        while not self.samples:
            if time.monotonic() - first > timeout_s or not self.spin_for(0.01):
                verdicts[-1] = Verdict("activate", False, "active, but no joint_states received")
                raise _StopError("no joint_states")
        arm = self.arm
        if names_error(self.samples[0].name, arm) is not None:
            verdicts += [check_names(self.samples, arm), check_values(self.samples)]
            raise _StopError("joint_states names break the contract: no torque can be checked")
        n = joint_count(self.samples[0].name, arm)
        timeout = settings["command_timeout"]
        timeout = COMMAND_TIMEOUT_MAX_S if not isinstance(timeout, float) else timeout
        safe = settings["safe_torque"]
        safe = np.zeros(n) if safe is None or len(safe) != n else np.asarray(safe, dtype=float)
        u = COMMAND_NM * (-1.0) ** np.arange(n)

        # 2. Commanding: rate, stamps, following; from the first state showing the command
        # (the driver's command subscription, made by configure, may still be matching).
        self.payloads = [u.tolist()]
        self._wait_for_effort(u, timeout_s)
        start = time.time_ns()
        alive = self.spin_for(window_s)
        window = between(self.samples, start + _ns(SETTLE_S), self._received_until_now())
        verdicts += [check_rate(window), check_stamps(window), check_follows(window, u, safe, arm)]
        if not alive:
            raise _StopError(f"the driver exited ({self.process.poll()})")

        # 3. Bad commands: NaN, then one value too many.
        self.payloads = [[float("nan")] * n, [0.0] * (n + 1)]
        start = time.time_ns()
        alive = self.spin_for(PHASE_S)
        bad = between(self.samples, start + _ns(SETTLE_S), self._received_until_now())
        verdicts.append(check_bad_commands(bad, u, safe, alive and self.spin_for(SETTLE_S), arm))
        if not self.alive:
            raise _StopError(f"the driver exited ({self.process.poll()})")

        # 4. Watchdog: u, then silence.
        self.payloads = [u.tolist()]
        start = time.time_ns()
        self.spin_for(PHASE_S)
        self.payloads = []
        stop = time.time_ns()
        self.spin_for(timeout + WATCHDOG_MARGIN_S + PHASE_S)
        end = self._received_until_now()
        before = check_follows(between(self.samples, start + _ns(SETTLE_S), stop), u, safe, arm)
        if not before.passed:
            verdicts.append(
                Verdict(
                    "watchdog",
                    False,
                    f"the command was not applied before the stop: {before.reason}",
                )
            )
        else:
            after = f"from {timeout + WATCHDOG_MARGIN_S:g} s after the last command"
            late = between(self.samples, stop + _ns(timeout + WATCHDOG_MARGIN_S), end)
            verdicts.append(check_safe("watchdog", late, safe, "the safe torque", after, arm))

        # 5. A second commander.
        self.payloads = [u.tolist()]
        self._wait_for_effort(u, EFFECT_TIMEOUT_S)
        verdicts.append(self._second_commander(u, safe))
        if not self.alive:
            raise _StopError(f"the driver exited ({self.process.poll()})")

        # 6. A joint beyond its limits.
        self.payloads = [u.tolist()]
        self._wait_for_effort(u, EFFECT_TIMEOUT_S)
        verdicts.append(self._joint_limits(u, settings, timeout_s))
        if not self.alive:
            raise _StopError(f"the driver exited ({self.process.poll()})")

        # 7. Deactivate while commands keep coming.
        self.payloads = [u.tolist()]
        self.spin_for(PHASE_S)
        try:
            self.lifecycle.change_state(self.target, "deactivate", timeout_s)
        except LifecycleError as exc:
            verdicts.append(Verdict("deactivate_zero_torque", False, str(exc)))
            raise _StopError("deactivate failed") from None
        deactivated = time.time_ns()
        self.spin_for(PHASE_S)
        self.payloads = []
        inactive = between(self.samples, deactivated + _ns(SETTLE_S), self._received_until_now())
        verdicts.append(
            check_safe(
                "deactivate_zero_torque",
                inactive,
                np.zeros(n),
                "zero torque",
                "after deactivate (torque commands still sent)",
                arm,
            )
        )
        verdicts += [check_names(self.samples, arm), check_values(self.samples)]

        # 8. Cleanup, shutdown, exit.
        try:
            for transition in ("cleanup", "shutdown"):
                self.lifecycle.change_state(self.target, transition, timeout_s)
        except LifecycleError as exc:
            verdicts.append(Verdict("shutdown", False, str(exc)))
            return
        try:
            code = self.process.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            verdicts.append(
                Verdict("shutdown", False, f"still running {timeout_s:g} s after shutdown")
            )
            return
        verdicts.append(Verdict("shutdown", code == 0, f"exit code {code} after shutdown"))

    def _second_commander(self, u: np.ndarray, safe: np.ndarray) -> Verdict:
        """Phase 5: ``-u`` from a second publisher while ``u`` is sent; then it leaves.

        The second publisher's match takes discovery time, so the phase starts at the first
        state that shows the safe torque (at most :data:`EFFECT_TIMEOUT_S`).
        """
        errors = len(self.errors)
        publisher = self._second_node.create_publisher(
            Float64MultiArray, "torque_command", COMMAND_QOS
        )
        self.second = (publisher, (-u).tolist())
        try:
            seen = len(self.samples)
            reached = self._wait_for_effort(safe, EFFECT_TIMEOUT_S)
            first = next(
                (s for s in self.samples[seen:] if check_follows([s], safe, safe).passed), None
            )
            self.spin_for(PHASE_S)
            end = self._received_until_now()
        finally:
            with self._send_lock:
                self.second = None
            self._second_node.destroy_publisher(publisher)
        window = between(self.samples, first.stamp_ns, end) if first is not None else []
        self.spin_for(SETTLE_S)  # a last ERROR report on its way
        error_reported = len(self.errors) > errors
        recovered = self._wait_for_effort(u, EFFECT_TIMEOUT_S)
        return check_single_commander(window, safe, reached, error_reported, recovered)

    def set_parameters(self, values: dict[str, object], timeout_s: float) -> str | None:
        """Set ``values`` on the driver in one atomic request; None, or why not."""
        client = self.node.create_client(
            SetParametersAtomically, f"{self.target}/set_parameters_atomically"
        )
        try:
            deadline = time.monotonic() + timeout_s
            while not client.service_is_ready() and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.01)
            request = SetParametersAtomically.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            )
            future = self._answered(client, request, deadline)  # setting twice: the same
            if future is None:
                return f"no answer to set_parameters_atomically within {timeout_s:g} s"
            result = future.result().result
            return None if result.successful else f"refused: {result.reason}"
        finally:
            self.node.destroy_client(client)

    def _joint_limits(self, u: np.ndarray, settings: dict, timeout_s: float) -> Verdict:
        """Phase 6: link 1 put outside a narrowed range; the trip, latched, cleared."""
        missing = [name for name in LIMIT_PARAMETERS if settings[name] is None]
        if missing:
            return check_joint_limits(
                f"the driver declares no {', '.join(missing)} (rule L8)",
                [],
                False,
                False,
                [],
                False,
            )
        n = u.size
        last = self.samples[-1]
        q = np.array([last.position[last.name.index(f"joint{i + 1}")] for i in range(n)])
        start = {
            name: np.broadcast_to(np.asarray(settings[name], dtype=float), (n,))
            for name in LIMIT_PARAMETERS[:2]
        }
        margin = float(settings["joint_position_margin"])
        lo, hi = trip_window(q, start["joint_position_min"], start["joint_position_max"])
        errors = len(self.errors)
        seen = len(self.samples)
        refused = self.set_parameters(
            {"joint_position_min": lo, "joint_position_max": hi, "joint_position_margin": 0.0},
            timeout_s,
        )
        if refused is not None:
            reason = f"narrowing the range around link 1 at {q[0]:.6g} rad: {refused}"
            return check_joint_limits(reason, [], False, False, [], False)
        zero = np.zeros(n)
        reached = self._wait_for_effort(zero, EFFECT_TIMEOUT_S)
        first = next(
            (s for s in self.samples[seen:] if check_follows([s], zero, zero).passed), None
        )
        self.spin_for(PHASE_S)
        end = self._received_until_now()
        tripped = between(self.samples, first.stamp_ns, end) if first is not None else []
        error_reported = len(self.errors) > errors
        refused = self.set_parameters(
            {
                "joint_position_min": start["joint_position_min"].tolist(),
                "joint_position_max": start["joint_position_max"].tolist(),
                "joint_position_margin": margin,
            },
            timeout_s,
        )
        if refused is not None:
            return check_joint_limits(
                f"setting the range back: {refused}", [], False, False, [], False
            )
        restored = time.time_ns()
        self.spin_for(PHASE_S)
        latched = between(self.samples, restored + _ns(SETTLE_S), self._received_until_now())
        try:
            for transition in ("deactivate", "activate"):
                self.lifecycle.change_state(self.target, transition, timeout_s)
        except LifecycleError as exc:
            return check_joint_limits(f"re-activation: {exc}", [], False, False, [], False)
        recovered = self._wait_for_effort(u, EFFECT_TIMEOUT_S)
        return check_joint_limits(None, tripped, reached, error_reported, latched, recovered)

    def close(self) -> None:
        """Destroy the probe's nodes."""
        self._stop.set()
        self._sender.join()
        self.lifecycle.close()
        self.executor.shutdown()
        self._second_node.destroy_node()
        self.node.destroy_node()


def _command(data: Sequence[float]) -> Float64MultiArray:
    msg = Float64MultiArray(data=list(data))
    msg.layout.dim = [MultiArrayDimension(label="motors", size=len(data), stride=len(data))]
    return msg


class _StopError(Exception):
    """The sequence cannot go on; the message says why (the rest are "not run")."""


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


def driver_argv(command: Sequence[str]) -> list[str]:
    """The driver's command line: ``command`` plus ``--ros-args -p autostart:=false``.

    rcl accepts several ``--ros-args`` sections, so this also works after the command's own.
    """
    return [*command, "--ros-args", "-p", "autostart:=false"]


def probe_driver(
    command: Sequence[str],
    *,
    node: str = "plant_node",
    timeout_s: float = 30.0,
    rate_window_s: float = 2.0,
    domain_id: int | None = None,
    log_path: str | Path | None = None,
    arm: ArmNames = DEFAULT_NAMES,
) -> list[Verdict]:
    """Start the driver ``command``, run the sequence, stop it; the verdicts of every check.

    The driver runs in ``domain_id`` (default: a free one from ``domain_coordinator``) with
    discovery on loopback, its output in ``log_path`` (default
    ``<temp dir>/sea_check_driver.log``); it is stopped (SIGINT, SIGTERM, SIGKILL) if it is
    still running at the end.
    """
    if domain_id is None:
        from domain_coordinator import domain_id as free_domain

        with free_domain() as domain:
            # domain_coordinator's generator swallows an OSError thrown into it (its own retry
            # loop): a driver that cannot start (FileNotFoundError) is re-raised after it.
            try:
                return probe_driver(
                    command,
                    node=node,
                    timeout_s=timeout_s,
                    rate_window_s=rate_window_s,
                    domain_id=domain,
                    log_path=log_path,
                    arm=arm,
                )
            except OSError as exc:
                failure = exc
        raise failure
    with ExitStack() as stack:
        log = Path(log_path or Path(tempfile.gettempdir()) / "sea_check_driver.log")
        env = run_environment(domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        spec = NodeSpec(node, "", command[0], "", 0, False)
        process = NodeProcess(spec, driver_argv(command), log, env)
        print(
            f"sea check-driver: started {' '.join(command)} (pid {process.pid}), "
            f"ROS_DOMAIN_ID {domain_id}, log {log}",
            flush=True,
        )
        stack.callback(stop_processes, [[process]])
        context = ros_context(domain_id)
        stack.callback(rclpy.try_shutdown, context=context)
        probe = DriverProbe(context, node, process, arm)
        stack.callback(probe.close)
        return probe.run(timeout_s, rate_window_s)
