"""The ROS side that ``plant_node`` and ``driver_node`` share: a managed (lifecycle) SEA node.

Both nodes stand for the same arm on the same topics, so everything but the device lives here
once: the parameters of the loop and of the torque path
(:func:`~sea_plant.node_params.actuator_decls`), the lifecycle
transitions and ``autostart``, the ``torque_command`` subscription and its path to the motors
(:class:`~sea_plant.safety.TorqueGate`: checks, brake, watchdog, limits), the ``joint_states``
message, the diagnostics, and the real-time loop on absolute wall-clock deadlines with its
statistics. A subclass (:class:`~sea_plant.plant_node.PlantNode`,
:class:`~sea_plant.driver.DriverNode`) declares its own parameters, calls
:meth:`ActuatorNode._declare_actuator` and provides the device: what a step does
(:meth:`ActuatorNode._tick`), and what configure, cleanup and the transitions do to it.

Lifecycle (``lifecycle_msgs`` services ``<node>/change_state``, ``<node>/get_state``, ...):

- ``unconfigured``: parameters declared and validated (a bad one exits 2 at construction);
  no topic but the lifecycle ones.
- configure -> ``inactive``: publishers, the subscription and the timers exist, the device is
  ready (the plant's arm held at its initial state). Torque commands are counted and ignored
  (``ignored`` in diagnostics), zero torque is applied (the brake holds the arm). Once the
  clock has started (at the first activation) ``joint_states`` keeps coming with motor effort
  0, so a driver's sensors stay readable.
- activate -> ``active``: commands are applied; the brake is released by the first valid one.
  The first activation starts the clock (realtime: the deadlines ``t_0 + k dt``; lockstep: the
  hold of ``t_0``).
- deactivate -> ``inactive``: the brake engages at once (zero torque from the next step on).
- cleanup -> ``unconfigured``: topics and timers destroyed, the device released; a new
  configure starts afresh (state, clock).
- shutdown (from any state) -> ``finalized``: the node stops and the process exits 0.

With ``autostart`` true (the default) the node configures and activates itself at start, as
``ros2 run`` users and ``sea run`` expect; false leaves it in ``unconfigured`` for a manager.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import Executor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sea_plant.cdr import Float64ArrayDecoder, JointStateEncoder
from sea_plant.histogram import LogHistogram
from sea_plant.node_params import actuator_decls, joint_limit_decls
from sea_plant.ros_common import (
    DIAGNOSTICS_PERIOD_S,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    LOOP_PUBLISHER_QOS,
    StopRequest,
    ThrottledLogger,
    diagnostic_status,
    lifecycle_state,
    period_ns,
    reliable_qos,
    stamp_msg,
)
from sea_plant.ros_params import declare_all, on_parameter_change
from sea_plant.safety import (
    NOT_ACTIVE,
    TRIPPED,
    CommanderCheck,
    CommandWatchdog,
    JointLimits,
    TorqueGate,
    TorqueLimiter,
    clock_jump_left,
    stall_periods,
)
from sea_plant.validation import ParameterError, check_vector

#: Range of the state-to-command latency histogram, s (beyond: clamped into the end bins).
LATENCY_RANGE_S = (1e-6, 10.0)

#: QoS of joint_states: the suite's loop publisher QoS.
LOOP_QOS = LOOP_PUBLISHER_QOS
#: Subscription QoS of torque_command: RELIABLE to match the publisher; depth 10 because only
#: the newest command matters in real time (lockstep has one command in flight at a time).
COMMAND_QOS = reliable_qos(10)

#: Real-time loop: the executor is serviced until this long before a deadline (s), then the
#: loop spin-waits, because a blocking wait can overshoot by the OS timer slack (set to 1 us,
#: :func:`reduce_timer_slack`) and the wake-up latency. 200 us of spinning per 1 ms period
#: took a fifth of a core from the other nodes of the loop on this 2-core machine. While the
#: command answering the last state has not come, the spin-wait polls the executor, so that a
#: command that comes in these 100 us is applied in its period, not one period late.
SPIN_MARGIN_S = 100e-6
#: Largest forward step of the system clock (ns) the real-time loop catches up step by step
#: when the process itself is on time; beyond, it is a stall (brake, periods skipped).
CLOCK_JUMP_MAX_NS = 1_000_000_000
#: Poll period (wall s) of the executor while the clock waits to start (activation, matched
#: subscriptions), and of the lockstep plant's hold of ``t_0``.
HOLD_POLL_PERIOD_S = 0.01
#: After ``shutdown`` the executor is still serviced this long (wall s) before the process
#: exits, so that the response to the shutdown request reaches the manager that sent it.
FINALIZED_LINGER_S = 0.2
#: Default ``torque_limit`` (N m per motor) and ``torque_rate_limit`` (N m/s per motor): they
#: clip none of the paper's DSC-BC runs (peaks 16.4 N m and 2200 N m/s, docs/safety.md).
#: Lifecycle states in which the node publishes (the clock, once started, keeps running).
CONFIGURED_STATES = ("inactive", "active", "activating", "deactivating")


def reduce_timer_slack() -> None:
    """Let this thread's timed waits end within 1 us of their time (Linux ``PR_SET_TIMERSLACK``).

    The default slack (50 us) lets the kernel end a wait that much late; elsewhere: nothing.
    """
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass


def _seconds(ns: int) -> str:
    """A time in ns as exact decimal seconds, e.g. ``12.345000000``."""
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


class ActuatorNode(LifecycleNode):
    """Base of the nodes that stand for the SEA arm: see the module docstring.

    Topics (relative names), made at configure, destroyed at cleanup:

    - publishes ``joint_states`` (sensor_msgs/JointState, :data:`LOOP_QOS`) once per step from
      the first activation on, in ``active`` and ``inactive``: ``name`` = ``joint_names``
      then ``motor_names`` (default joint1..N, motor1..N); ``header.frame_id`` =
      ``frame_id``; ``position`` = [q, theta] (rad); ``velocity`` = [q', theta'] (rad/s);
      ``effort`` = [K (theta - q) (N m, spring torque on each link), u (N m, the torque
      applied on each motor over the step that ended at this state; 0 while braked)].
      A plain publisher, not a lifecycle one: the state must stay readable while inactive.
    - subscribes ``torque_command`` (std_msgs/Float64MultiArray, :data:`COMMAND_QOS`): N motor
      torques, N m, through :class:`~sea_plant.safety.TorqueGate`; one of another length or
      with a non-finite value is rejected (logged at most once per second, counted), one that
      comes while not active is ignored (logged at most once per second, counted).
    - publishes ``/diagnostics`` (absolute; diagnostic_msgs/DiagnosticArray,
      :data:`DIAGNOSTICS_QOS`, a plain publisher: it reports the inactive state too) every
      second, two statuses (:func:`~sea_plant.ros_common.diagnostic_status`, hardware_id
      ``sea_arm``): ``<node>: loop`` (message: the mode) with ``lifecycle_state``, ``rate_hz``
      (steps per wall second over the last period), ``steps``, ``missed`` (realtime, since the
      start); ``<node>: inputs`` with ``commands`` (received, rejected and ignored included),
      ``rejected``, ``ignored``, ``dropped`` (by the gate's fault injection, plant_node only),
      ``watchdog_trips`` and ``watchdog_tripped``, ``limited_samples``, ``clipped_magnitude``
      and ``clipped_rate`` (per motor), level WARN while the watchdog is tripped.
      The ``inputs`` status also carries ``commanders`` (publishers matched on
      torque_command), ``commander_faults``, ``interlocked`` (commands refused by an
      interlock), ``joint_limit_trips`` and ``tripped``; the ``loop`` status ``stalls``.
      ``inputs`` is ERROR while several commanders are refused and while tripped by a joint
      limit; both are ERROR in the reports at and after a stall of the real-time loop (each
      change is also published at once).

    Interlocks (docs/safety.md): more than one publisher matched on ``torque_command``
    (unless ``allow_multiple_commanders``): the safe torque, commands refused, until one
    remains; a link beyond ``joint_position_min/max`` plus ``joint_position_margin``: the
    brake, commands refused, until the next activation; the real-time loop more than
    ``command_timeout`` behind its clock: the brake until the next valid command, the missed
    periods skipped.

    The torque path at each step, ``limiter.apply(watchdog.command(t_k, u_latest))``, and the
    real-time loop are described in the subclasses' docstrings (the parameters too).
    """

    def __init__(self, node_name: str, **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        #: Log lines of bad input, at most one a second per kind.
        self.throttled = ThrottledLogger(self.get_logger())
        self._configure_error: Exception | None = None
        #: What the node is, logged by :meth:`_log_start` (set by the subclass).
        self._summary = node_name

    def _declare_actuator(self, n: int, mode: str) -> None:
        """Declare and validate ``actuator_decls`` for ``n`` joints; build the torque path.

        Raises
        ------
        ParameterError
            A value out of its range (``safe_torque`` beyond ``torque_limit`` included).
        """
        settings = declare_all(self, actuator_decls(n))
        self.n = n
        self.mode = mode
        self.autostart = bool(settings["autostart"])
        self.dt = settings["sample_period"]
        self._dt_ns = period_ns("sample_period", self.dt)
        self.min_subscribers = settings["min_subscribers"]
        self.stats_output = settings["stats_output"]
        limit = settings["torque_limit"]
        limiter = TorqueLimiter(limit, settings["torque_rate_limit"], self.dt, n=n)
        safe = check_vector("safe_torque", settings["safe_torque"], n, -limit, limit)
        self._gate = TorqueGate(limiter, CommandWatchdog(settings["command_timeout"], safe))
        self._gate.commanders = CommanderCheck(settings["allow_multiple_commanders"])
        on_parameter_change(
            self,
            [d for d in actuator_decls(n) if d.name == "allow_multiple_commanders"],
            self._set_allow_multiple,
        )
        #: The trip range set at start, and the one in force (narrowed at run time).
        self._start_limits = JointLimits(
            settings["joint_position_min"],
            settings["joint_position_max"],
            settings["joint_position_margin"],
            n,
        )
        self._limits = self._start_limits
        self._limit_trips = 0
        on_parameter_change(
            self,
            joint_limit_decls(),
            self._set_limits,
            lambda values: self._start_limits.narrowed(values, self._limits),
        )
        #: ``joint_states`` names: the joints', then the motors' (parameters joint_names,
        #: motor_names).
        self.names = settings["joint_names"] + settings["motor_names"]
        # Published as bytes of a fixed layout (the names are set once): rclpy's conversion of
        # a message costs more than the step's integration.
        self._state_cdr = JointStateEncoder(self.names, settings["frame_id"])
        self._decode_command = Float64ArrayDecoder()
        self._state_pub = self._diag_pub = self._command_sub = self._diag_timer = None
        self._reset_run()

    def _reset_run(self) -> None:
        """Forget the clock and the loop figures: a configure starts a new run."""
        #: Realtime: the deadline of ``t_0`` on the ROS clock (the system clock), ns; None
        #: until the clock starts.
        self._clock_start_ns: int | None = None
        self._stamp0_ns = 0  # the stamp of t_0, ns (realtime: the same; lockstep: 0)
        #: Steps taken (= index k of the state published last).
        self.steps = 0
        #: Realtime: cycles whose command did not arrive before the next state was due
        #: (counted while a command is applied).
        self.missed = 0
        #: Realtime: states answered by a command before the next state was due (a late
        #: command of a missed cycle included, see :meth:`loop_statistics`).
        self.answered = 0
        #: Realtime: ticks that started more than a period after their deadline (caught up
        #: at once), and the longest lateness of a tick, s.
        self.late_ticks = 0
        self.lateness_max_s = 0.0
        #: Realtime: times the loop fell more than command_timeout behind its clock (re-anchored
        #: with the brake engaged), the periods skipped, the longest such lateness (s), and the
        #: count at the last diagnostics report.
        self.stalls = 0
        self.skipped_steps = 0
        self.stall_max_s = 0.0
        self._stalls_reported = 0
        self._wall_s = 0.0  # wall time of the realtime loop, s
        #: Realtime: distribution of the state-to-command latencies, s (see :meth:`_on_command`),
        #: 1 us to 10 s in 1 % bins: bounded memory however long the run.
        self.latencies = LogHistogram(LATENCY_RANGE_S[0], LATENCY_RANGE_S[1])
        self._published_ns: int | None = None  # perf_counter_ns of the unanswered last state
        self._diag_last = (time.monotonic(), 0)

    # -- the device (subclasses) ----------------------------------------------------------------
    def _configure_device(self) -> None:
        """Make the device ready (configure); raise to fail the transition."""

    def _cleanup_device(self) -> None:
        """Release the device (cleanup, and shutdown from a configured state)."""

    def _on_activated(self) -> None:
        """After the gate opened (activate)."""

    def _on_deactivated(self) -> None:
        """After the brake engaged (deactivate, and shutdown from active)."""

    def _brake_device(self) -> None:
        """The brake engaged while active (a trip): hold the arm where it is."""

    def _start_tick(self) -> None:
        """Realtime: publish the state ``t_0`` when the clock starts."""
        raise NotImplementedError

    def _tick(self) -> None:
        """Realtime: the step at deadline ``t_k``, k >= 1 (advance, publish, apply)."""
        raise NotImplementedError

    # -- lifecycle ------------------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        """Label of the current lifecycle state, e.g. ``"inactive"``."""
        return lifecycle_state(self)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the topics and timers and make the device ready; FAILURE if it cannot be."""
        try:
            self._configure_device()
        except Exception as exc:  # any cause: reported as the transition's failure
            self._configure_error = exc
            # A bad value: the one line of a bad parameter at start; anything else named.
            bad_value = isinstance(exc, ParameterError)
            text = str(exc) if bad_value else f"configure failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(text)
            return TransitionCallbackReturn.FAILURE
        self._reset_run()
        self._state_pub = self.create_publisher(JointState, "joint_states", LOOP_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._command_sub = self.create_subscription(
            # Raw: the command's values are read by a Float64ArrayDecoder, without building a
            # message (the decoding is on the state -> command latency).
            Float64MultiArray,
            "torque_command",
            self._on_command,
            COMMAND_QOS,
            raw=True,
        )
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Let commands through (the brake holds until the first valid one)."""
        self._gate.activate()
        self._on_activated()
        self.get_logger().info("active: torque commands are applied")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Engage the brake: zero torque from now on, commands ignored."""
        self._gate.deactivate()
        self._on_deactivated()
        self.get_logger().info("inactive: zero torque, the brake holds the arm")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy the topics and timers, release the device."""
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop from any state: brake, release; the loop then ends (process exit 0)."""
        if self._gate.active:
            self._gate.deactivate()
            self._on_deactivated()
        if state.label in CONFIGURED_STATES:
            self._release()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: brake, release what was made; the node goes to unconfigured."""
        self.get_logger().error(f"a transition from {state.label} failed: releasing the device")
        self._gate.deactivate()
        if self._state_pub is not None:
            self._release()
        return super().on_error(state)

    def _release(self) -> None:
        """Destroy what configure made (through the node, which also forgets them)."""
        self.destroy_timer(self._diag_timer)
        self.destroy_subscription(self._command_sub)
        self.destroy_publisher(self._diag_pub)
        self.destroy_publisher(self._state_pub)
        self._state_pub = self._diag_pub = self._command_sub = self._diag_timer = None
        self._cleanup_device()
        self._clock_start_ns = None

    def _log_start(self) -> None:
        """The node's summary line, once it runs (after the check of its parameters)."""
        start = "configures and activates itself" if self.autostart else "waits for configure"
        self.get_logger().info(f"{self._summary}; {start}")

    def _autostart(self) -> None:
        """With ``autostart``: configure and activate now (raise what made configure fail)."""
        if not self.autostart:
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise self._configure_error or RuntimeError("configure failed")
        self.trigger_activate()

    @property
    def finalized(self) -> bool:
        """Whether ``shutdown`` has been done: the loop is to end."""
        return self.lifecycle_state == "finalized"

    def _linger(self, executor: Executor) -> None:
        """Service ``executor`` for :data:`FINALIZED_LINGER_S` after a shutdown transition."""
        if not self.finalized:
            return
        end = time.monotonic() + FINALIZED_LINGER_S
        while (remaining := end - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=remaining)

    # -- realtime loop --------------------------------------------------------------------------
    def _spin_realtime(self, executor: Executor) -> None:
        """Step on absolute deadlines ``t_0 + k dt`` while configured, servicing ``executor``.

        The clock starts at the first activation, once joint_states has ``min_subscribers``
        matched subscriptions; it runs on through ``inactive`` (zero torque) until cleanup.
        The deadlines are on the ROS clock (the system clock, ``time.time_ns``), the clock
        every node judges a stamp's age by, so that the stamps stay the present: on a
        monotonic clock they drifted from it as fast as the system clock is slewed (measured
        on this VM: 5 ms a second, so after 4 s the controller found every state older than
        its ``state_timeout`` and stopped commanding). A stall (the brake, the missed periods
        skipped) is the process itself more than ``command_timeout`` behind: the lateness on
        the ROS clock less what forward steps of that clock still account for
        (:func:`~sea_plant.safety.clock_jump_left`, from the change of its offset from the
        monotonic clock, up to :data:`CLOCK_JUMP_MAX_NS`); those are caught up step by step,
        each step integrated, as a late tick is (logged; a stall had stopped a real-time CI
        run at a 22 ms step of this VM's clock). A clock that steps back makes the loop wait
        for its next deadline, the simulated time standing still meanwhile (logged), so that
        a stamp never goes back and never runs ahead of the clock.
        """
        stop = StopRequest()
        reduce_timer_slack()
        while not stop.requested and self.context.ok() and not self.finalized:
            if self._clock_start_ns is None:
                executor.spin_once(timeout_sec=HOLD_POLL_PERIOD_S)
                self._start_clock()
                continue
            deadline = self._clock_start_ns + (self.steps + 1) * self._dt_ns
            if (back := deadline - self._dt_ns - time.time_ns()) > self._dt_ns:
                self.get_logger().warn(
                    f"the system clock went back {back * 1e-6:.1f} ms: waiting for it (no state "
                    "until then)"
                )
            while (remaining := (deadline - time.time_ns()) * 1e-9) > SPIN_MARGIN_S:
                executor.spin_once(timeout_sec=remaining - SPIN_MARGIN_S)
            while (now := time.time_ns()) < deadline:
                if self._published_ns is not None:  # the answer to the last state is due
                    executor.spin_once(timeout_sec=0.0)
            if self._clock_start_ns is None:  # cleaned up (or shut down) while waiting
                continue
            late = (now - deadline) * 1e-9
            if late > self.dt:
                self.late_ticks += 1
            self.lateness_max_s = max(self.lateness_max_s, late)
            timeout_ns = self._gate.watchdog.timeout_ns
            offset = now - time.monotonic_ns()  # the ROS clock's offset from the monotonic one
            jumped_ns = self._clock_jump_ns = clock_jump_left(
                self._clock_jump_ns,
                offset - self._clock_offset_ns,
                now - deadline,
                CLOCK_JUMP_MAX_NS,
            )
            self._clock_offset_ns = offset
            if jumped_ns > timeout_ns:
                self.throttled.warning(
                    "clock jump",
                    f"the system clock jumped forward: {late * 1e3:.0f} ms to catch up step by "
                    "step (the process is on time: no stall)",
                )
            skipped = stall_periods(now - deadline - jumped_ns, self._dt_ns, timeout_ns)
            if skipped:
                self._re_anchor(skipped, late)
            if self._published_ns is not None and not self._gate.braked:
                self.missed += 1
                # Its latency is at least the wait until now, more than a period: counted, so
                # that the percentiles include the cycles missed (a lower bound of theirs).
                self.latencies.add((time.perf_counter_ns() - self._published_ns) * 1e-9)
            self._tick()
            self._wall_s = (time.time_ns() - self._clock_start_ns) * 1e-9
        if self.stats_output:
            Path(self.stats_output).write_text(json.dumps(self.loop_statistics()))
        self._linger(executor)

    def _re_anchor(self, skipped: int, late: float) -> None:
        """The loop fell ``late`` s behind: brake, skip ``skipped`` periods, report at once.

        The clock and the stamps move on by the skipped periods, so the next state is stamped
        with the present; nothing is integrated or applied over them (the simulated arm held
        by the brake). The brake releases at the next valid command, as after an activation.
        """
        self._clock_start_ns += skipped * self._dt_ns
        self._stamp0_ns += skipped * self._dt_ns
        self.stalls += 1
        self.skipped_steps += skipped
        self.stall_max_s = max(self.stall_max_s, late)
        if self._gate.active:
            self._gate.brake()
        self._brake_device()
        self._published_ns = None  # the state before the stall is answered by nobody now
        self.get_logger().error(
            f"fell {late * 1e3:.0f} ms behind the clock (longer than command_timeout "
            f"{self._gate.watchdog.timeout * 1e3:g} ms): brake engaged, {skipped} periods "
            f"skipped, the next state stamped t = {_seconds(self._now_ns() + self._dt_ns)} s; "
            "commands are applied again from the next valid one"
        )
        self._publish_diagnostics(periodic=False)

    def _start_clock(self) -> None:
        """Start the clock ``t_0`` if active and joint_states is matched ``min_subscribers``."""
        if not self._gate.active or self._state_pub is None:
            return
        if self._state_pub.get_subscription_count() < self.min_subscribers:
            return
        self._clock_start_ns = self._stamp0_ns = time.time_ns()
        self._clock_offset_ns = self._clock_start_ns - time.monotonic_ns()
        self._clock_jump_ns = 0
        if not self._gate.braked:  # a command came before the clock started: fed at t_0
            self._gate.watchdog.feed(self._now_ns())
        self._start_tick()

    def loop_statistics(self) -> dict[str, float | int]:
        """Realtime loop figures since the configure, measured at the node.

        Keys: ``steps``, ``commands``, ``rejected``, ``stalls`` (times the loop fell more than
        ``command_timeout`` behind and was re-anchored), ``skipped_steps``, ``stall_ms_max``,
        ``missed`` (cycles from the first command
        on whose command came after the next state was due), ``missed_fraction`` (of the steps
        since the first command), ``latency_ms_p50``, ``latency_ms_p99``, ``latency_ms_max``
        (state published -> command received, ms, to 0.5 %: :class:`LogHistogram`; NaN without
        a command; a missed cycle counts its wait until the next deadline, a lower bound of
        its latency, and its late command then counts as the answer to the next state, since
        a command carries no stamp), ``latencies`` (their number: one per cycle answered or
        missed), ``answered`` (states paired with the first command after them),
        ``late_ticks`` (ticks more than a period
        late), ``lateness_ms_max`` and ``rate_hz`` (steps per wall second of the loop).
        """
        lat = self.latencies
        p50, p99, top = (lat.percentile(q) * 1e3 for q in (50, 99, 100))
        cycles = self.missed + self.answered
        return {
            "steps": self.steps,
            "commands": self._gate.commands,
            "rejected": self._gate.rejected,
            "stalls": self.stalls,
            "skipped_steps": self.skipped_steps,
            "stall_ms_max": self.stall_max_s * 1e3,
            "missed": self.missed,
            "missed_fraction": self.missed / cycles if cycles else 0.0,
            "latency_ms_p50": float(p50),
            "latency_ms_p99": float(p99),
            "latency_ms_max": float(top),
            "latencies": lat.count,
            "answered": self.answered,
            "late_ticks": self.late_ticks,
            "lateness_ms_max": self.lateness_max_s * 1e3,
            "rate_hz": self.steps / self._wall_s if self._wall_s > 0 else 0.0,
        }

    # -- torque path ----------------------------------------------------------------------------
    def _set_allow_multiple(self, values: dict[str, object]) -> None:
        commanders = self._gate.commanders
        commanders.allow_multiple = bool(values["allow_multiple_commanders"])
        self.get_logger().info(
            f"allow_multiple_commanders {str(commanders.allow_multiple).lower()}"
        )
        self._publish_diagnostics(periodic=False)

    def _set_limits(self, limits: JointLimits) -> None:
        self._limits = limits
        self.get_logger().info(
            f"joint trip range now [{limits.lower.tolist()}, {limits.upper.tolist()}] rad"
        )

    def _check_joint_limits(self, q: np.ndarray) -> None:
        """Trip (brake, ERROR) when a link is beyond its trip range while active."""
        gate = self._gate
        if not gate.active or gate.trip_reason is not None:
            return
        reason = self._limits.error(q)
        if reason is None:
            return
        gate.trip(reason)
        self._limit_trips += 1
        self._brake_device()
        self.get_logger().error(
            f"joint limit trip at t = {_seconds(self._now_ns())} s: {reason}; brake engaged, "
            "commands refused until the node is re-activated (deactivate, activate)"
        )
        self._publish_diagnostics(periodic=False)

    def _check_commanders(self) -> None:
        """Count the publishers matched on torque_command; log and report a change at once.

        The count is the DDS reader's own (``rcl_subscription_get_publisher_count``, ~2 us):
        the writers whose samples can reach this subscription. A writer is matched before any
        of its samples is delivered, so a second commander's first command already finds the
        count at two; the graph's ``count_publishers`` would also count endpoints with an
        incompatible QoS, which cannot command, and is updated later than the match.
        """
        commanders = self._gate.commanders
        commanders.update(self._command_sub.get_publisher_count())
        events = commanders.pop_events()
        for old, new in events:
            if new > 1 and commanders.blocking:
                self.get_logger().error(
                    f"{new} publishers on torque_command: applying the safe torque "
                    f"{self._gate.watchdog.safe(self.n).tolist()} N m and refusing every "
                    "command until one remains (allow_multiple_commanders false)"
                )
            elif new > 1:
                self.get_logger().warn(
                    f"{new} publishers on torque_command: applied as they come "
                    "(allow_multiple_commanders true)"
                )
            else:
                self.get_logger().info(
                    f"{new} publisher(s) on torque_command (was {old}): commands are applied "
                    "again from the next valid one"
                )
        if events:
            self._publish_diagnostics(periodic=False)

    def _now_ns(self) -> int:
        """Time of the latest state ``t_k``, ns: the watchdog's clock."""
        return self._stamp0_ns + self.steps * self._dt_ns

    def _on_command(self, data: bytes) -> None:
        """Pair the command with the state it answers (latency), pass it to the gate, log.

        ``data`` is the serialized Float64MultiArray (a raw subscription).
        """
        if self._published_ns is not None:  # the first command after a state answers it
            self.latencies.add((time.perf_counter_ns() - self._published_ns) * 1e-9)
            self.answered += 1
            self._published_ns = None
        try:
            u = self._decode_command(data)
        except ValueError as exc:
            self.throttled.warning("undecodable", f"undecodable torque_command: {exc}")
            return
        gate = self._gate
        self._check_commanders()
        reason = gate.receive(u, self._now_ns())
        if reason == NOT_ACTIVE:
            self.throttled.info(
                "ignored",
                f"ignored torque_command: {reason}, the node is {self.lifecycle_state} "
                f"({gate.ignored} ignored)",
            )
        elif reason is not None and gate.interlock() is not None:
            self.throttled.warning(
                "refused", f"refused torque_command: {reason} ({gate.interlocked} refused)"
            )
        elif reason is not None:
            self.throttled.warning(
                "rejected",
                f"rejected torque_command {list(u)}: {reason} (N m); keeping "
                f"{gate.command.tolist()} ({gate.rejected} rejected)",
            )

    def _applied_torque(self) -> np.ndarray:
        """The torque to apply over the step from ``t_k`` (logs the watchdog's transitions)."""
        self._check_commanders()
        u = self._gate.torque(self._now_ns())
        for event in self._gate.watchdog.pop_events():
            silence_ms = (event.time_ns - event.last_ns) * 1e-6
            if event.kind == TRIPPED:
                watchdog = self._gate.watchdog
                self.get_logger().warn(
                    f"command watchdog tripped at t = {_seconds(event.time_ns)} s: no valid "
                    f"torque_command for {silence_ms:g} ms (last at t = "
                    f"{_seconds(event.last_ns)} s, command_timeout {watchdog.timeout * 1e3:g} "
                    f"ms); applying the safe torque {watchdog.safe_torque.tolist()} N m"
                )
            else:
                self.get_logger().info(
                    f"command watchdog recovered at t = {_seconds(event.time_ns)} s after "
                    f"{silence_ms:g} ms without a valid torque_command; applying the commands "
                    "again"
                )
        return u

    # -- messages -------------------------------------------------------------------------------
    def _publish_joint_state(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        theta: np.ndarray,
        thetad: np.ndarray,
        spring_torque: np.ndarray,
        applied: np.ndarray,
    ) -> None:
        """Publish joint_states for ``t_k``: [q, theta] rad, rad/s, [K (theta - q), u] N m."""
        self._state_pub.publish(
            self._state_cdr.encode(
                self._now_ns(),
                np.concatenate([q, theta]),
                np.concatenate([qd, thetad]),
                np.concatenate([spring_torque, applied]),
            )
        )
        if self.mode == "realtime":
            self._published_ns = time.perf_counter_ns()
        self._check_joint_limits(q)

    def _diagnostic_problems(self) -> tuple[bytes, list[str]]:
        """The diagnostics level and what is wrong: ERROR for a fault, WARN for a degradation."""
        gate = self._gate
        errors, warnings = [], []
        if gate.trip_reason is not None:
            errors.append(f"tripped: {gate.trip_reason}")
        if self.stalls > self._stalls_reported:
            errors.append(
                f"fell behind the clock {self.stalls - self._stalls_reported} time(s) since the "
                f"last report (longest {self.stall_max_s * 1e3:.0f} ms; brake engaged)"
            )
        if gate.commanders.blocking:
            errors.append(f"{gate.commanders.count} commanders on torque_command: safe torque")
        elif gate.commanders.several:
            warnings.append(f"{gate.commanders.count} commanders on torque_command (allowed)")
        if gate.watchdog.tripped:
            warnings.append("command watchdog tripped")
        if errors:
            return DiagnosticStatus.ERROR, errors + warnings
        return (DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK), warnings

    def _publish_diagnostics(self, periodic: bool = True) -> None:
        """Publish the diagnostics; ``periodic`` False: a report at once, on a fault's change."""
        if self._diag_pub is None:  # a timer event queued before the cleanup that destroyed it
            return
        now, steps = time.monotonic(), self.steps
        last_time, last_steps = self._diag_last
        self._diag_last = (now, steps)
        rate = (steps - last_steps) / (now - last_time) if now > last_time else 0.0
        gate = self._gate
        limiter, tripped = gate.limiter, gate.watchdog.tripped
        level, problems = self._diagnostic_problems()
        stalled = self.stalls > self._stalls_reported
        loop = diagnostic_status(
            self,
            "loop",
            DiagnosticStatus.ERROR if stalled else DiagnosticStatus.OK,
            ", ".join([self.mode, *(p for p in problems if p.startswith("fell behind"))]),
            {
                "lifecycle_state": self.lifecycle_state,
                "rate_hz": round(rate, 1),
                "steps": steps,
                "missed": self.missed,
                "stalls": self.stalls,
            },
        )
        inputs = diagnostic_status(
            self,
            "inputs",
            level,
            ", ".join(problems) if problems else "ok",
            {
                "commands": gate.commands,
                "rejected": gate.rejected,
                "ignored": gate.ignored,
                "dropped": gate.faults.dropped,
                "watchdog_trips": gate.watchdog.trips,
                "watchdog_tripped": tripped,
                "limited_samples": limiter.samples,
                "clipped_magnitude": limiter.clipped_magnitude.tolist(),
                "clipped_rate": limiter.clipped_rate.tolist(),
                "commanders": gate.commanders.count,
                "commander_faults": gate.commanders.faults,
                "interlocked": gate.interlocked,
                "joint_limit_trips": self._limit_trips,
                "tripped": gate.trip_reason is not None,
            },
        )
        msg = DiagnosticArray(status=[loop, inputs])
        msg.header.stamp = stamp_msg(self._now_ns())
        self._diag_pub.publish(msg)
        if periodic:  # a stall is ERROR in the report made at it and in the next periodic one
            self._stalls_reported = self.stalls
