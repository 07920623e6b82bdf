"""Plant node: the SEA arm (:class:`~sea_plant.SeaModel`) simulated at 1 kHz over ROS 2.

Run it with ``ros2 run sea_plant plant_node --ros-args --params-file paper.yaml -p
mode:=lockstep`` or ``python -m sea_plant.plant_node --ros-args ...``; stop it with SIGINT or
SIGTERM (exit 0). A bad parameter logs one line naming it and exits with code 2.
"""

from __future__ import annotations

import json
import sys
import time
from array import array
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import Executor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sea_plant.fast_model import FastSeaModel
from sea_plant.faults import (
    DEFAULT_COMMAND_DELAY_S,
    DEFAULT_DROP_PROBABILITY,
    DEFAULT_FAULT_SEED,
    CommandFaults,
)
from sea_plant.model import SeaModel
from sea_plant.params import SEA_PARAM_SPECS, SeaParams, joint_count
from sea_plant.ros_params import (
    LOOP_PUBLISHER_QOS,
    ParamDecl,
    StopRequest,
    declare_all,
    make_executor,
    on_parameter_change,
    parse_help,
    period_ns,
    physics_decls,
    reliable_qos,
    run_node,
    spin_until_stopped,
    stamp_msg,
)
from sea_plant.safety import (
    DEFAULT_COMMAND_TIMEOUT_S,
    TRIPPED,
    CommandWatchdog,
    TorqueLimiter,
    WatchdogEvent,
    validate_command,
)
from sea_plant.validation import check_vector

NODE_NAME = "plant_node"
MODES = ("realtime", "lockstep")

#: QoS of joint_states: the suite's loop publisher QoS (RELIABLE, KEEP_LAST 1000, VOLATILE).
LOOP_QOS = LOOP_PUBLISHER_QOS
#: Subscription QoS of torque_command: RELIABLE to match the publisher; depth 10 because only
#: the newest command matters in real time (lockstep has one command in flight at a time).
COMMAND_QOS = reliable_qos(10)
#: /clock (lockstep only): every tick must reach the sim-time nodes, hence RELIABLE, depth 100.
CLOCK_QOS = reliable_qos(100)
#: diagnostics at ~1 Hz: RELIABLE, KEEP_LAST 10.
DIAGNOSTICS_QOS = reliable_qos(10)

#: Real-time loop: the executor is serviced until this long before a deadline (s), then the
#: loop spin-waits, because a blocking wait can overshoot by the OS timer slack (set to 1 us,
#: :func:`_reduce_timer_slack`) and the wake-up latency. 200 us of spinning per 1 ms period
#: took a fifth of a core from the other nodes of the loop on this 2-core machine.
SPIN_MARGIN_S = 100e-6
#: Lockstep: period (wall s) at which the held initial state is published again until the
#: first command arrives, so that nodes started after the plant still get a first state.
HOLD_RESEND_PERIOD_S = 0.5
#: Lockstep: poll period (wall s) of the subscriptions' matching before ``t_0`` is published.
HOLD_POLL_PERIOD_S = 0.01
#: Lockstep: wait (wall s) after the first matched subscription before ``t_0`` is published,
#: for the other subscribers' processes to be discovered; and the longest wait for the
#: subscriptions the ROS graph shows to match.
HOLD_SETTLE_S = 0.25
HOLD_MATCH_TIMEOUT_S = 1.0
#: Period of the diagnostics message, wall s.
DIAGNOSTICS_PERIOD_S = 1.0
#: Default ``torque_limit`` (N m per motor) and ``torque_rate_limit`` (N m/s per motor): they
#: clip none of the paper's DSC-BC runs (peaks 16.4 N m and 2200 N m/s, docs/safety.md).
DEFAULT_TORQUE_LIMIT = 20.0
DEFAULT_TORQUE_RATE_LIMIT = 5000.0


def _reduce_timer_slack() -> None:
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


def plant_decls(n_joints: int = 2) -> list[ParamDecl]:
    """The plant node's parameters: the physics of :data:`SEA_PARAM_SPECS`, then the node's."""
    return [
        *physics_decls(),
        ParamDecl(
            "initial_position",
            [0.0] * n_joints,
            "q0, link angles at start, rad, one per joint (default zeros); the arm is held "
            "there (theta0 = q0 + K^-1 G(q0), at rest) until the first command",
        ),
        ParamDecl(
            "sample_period",
            1e-3,
            "dt, time between two states and integration period of a command, s (a whole "
            "number of ns)",
            0.0,
            None,
            True,
        ),
        ParamDecl("substeps", 1, "RK4 steps per sample period", 1, 10_000),
        ParamDecl(
            "min_subscribers",
            0,
            "hold the first state (lockstep) or the start of the clock (realtime) until "
            "joint_states has this many matched subscriptions (a recorder, a controller, ...); "
            "0: start at once (realtime) or after a short settling wait (lockstep)",
            0,
            1000,
        ),
        ParamDecl(
            "stats_output",
            "",
            "realtime: JSON file written at the stop with the loop statistics measured at the "
            "plant (state-to-command latency, missed cycles); empty: none",
        ),
        ParamDecl(
            "mode",
            "realtime",
            "realtime: steps on the wall clock with the latest command; lockstep: one step "
            "per command, publishes /clock",
            choices=MODES,
        ),
        ParamDecl(
            "torque_limit",
            DEFAULT_TORQUE_LIMIT,
            "largest torque magnitude applied to each motor, N m (a driver does not trust its "
            "commander: a command beyond it is clipped and counted)",
            0.0,
            None,
            True,
        ),
        ParamDecl(
            "torque_rate_limit",
            DEFAULT_TORQUE_RATE_LIMIT,
            "largest change of each motor's applied torque, N m/s (per sample: this times "
            "sample_period)",
            0.0,
            None,
            True,
        ),
        ParamDecl(
            "command_timeout",
            DEFAULT_COMMAND_TIMEOUT_S,
            "realtime: without a valid torque_command for longer than this (s, plant time) "
            "the plant applies safe_torque until commands return",
            0.0,
            None,
            True,
        ),
        ParamDecl(
            "safe_torque",
            [0.0] * n_joints,
            "torque applied to each motor while the command watchdog is tripped, N m, one per "
            "motor (default zeros), each within torque_limit",
        ),
        *fault_decls(),
    ]


def fault_decls() -> list[ParamDecl]:
    """Fault injection (:class:`~sea_plant.faults.CommandFaults`): settable at run time."""
    return [
        ParamDecl(
            "command_delay",
            DEFAULT_COMMAND_DELAY_S,
            "fault injection: each valid torque_command becomes the applied one this long "
            "after it came, s of plant time (default 0: at once)",
            0.0,
            read_only=False,
        ),
        ParamDecl(
            "command_drop_probability",
            DEFAULT_DROP_PROBABILITY,
            "fault injection: probability that a valid torque_command is dropped as if never "
            "received (default 0)",
            0.0,
            1.0,
            read_only=False,
        ),
        ParamDecl(
            "fault_seed",
            DEFAULT_FAULT_SEED,
            "seed of the drops: the same seed drops the same commands",
            0,
            None,
        ),
    ]


class PlantNode(Node):
    """Simulates the SEA arm with its true parameters and publishes its state at 1/dt.

    Topics (relative names):

    - publishes ``joint_states`` (sensor_msgs/JointState, QoS :data:`LOOP_QOS`: RELIABLE,
      KEEP_LAST 100, VOLATILE) once per step: ``header.stamp`` = plant time ``t_k`` (sim time
      ``k dt`` in lockstep, ROS time of the first step + ``k dt`` in realtime);
      ``name`` = joint1..N, motor1..N; ``position`` = [q, theta] (rad); ``velocity`` =
      [q', theta'] (rad/s); ``effort`` = [K (theta - q) (N m, spring torque on each link),
      u (N m, torque applied on each motor over the step that ended at this state: the latest
      valid command, or the safe torque, after the limits; 0 before the first command)].
    - subscribes ``torque_command`` (std_msgs/Float64MultiArray, :data:`COMMAND_QOS`:
      RELIABLE, KEEP_LAST 10): N motor torques, N m. A command of another length or with a
      non-finite value is rejected (:func:`~sea_plant.safety.validate_command`; logged at most
      once per second, counted); the last valid command stays applied.
    - publishes ``/clock`` (rosgraph_msgs/Clock, :data:`CLOCK_QOS`) in lockstep, just before
      each joint_states, with the same time.
    - publishes ``diagnostics`` (diagnostic_msgs/DiagnosticArray, :data:`DIAGNOSTICS_QOS`)
      every second: one status named after the node with keys ``rate_hz`` (steps per wall
      second over the last period), ``steps``, ``commands`` (received, rejected included),
      ``rejected``, ``missed`` (realtime, since the start), ``limited_samples`` (steps the
      limiter applied), ``clipped_magnitude`` and ``clipped_rate`` (per motor, samples the
      limits clipped), ``watchdog_trips`` and ``watchdog_tripped``, ``dropped`` (commands
      dropped by the fault injection); level WARN while tripped.

    Safety (``docs/safety.md``): at each step the applied torque is
    ``limiter.apply(watchdog.command(t_k, u_latest))``:

    - command watchdog (:class:`~sea_plant.safety.CommandWatchdog`): when the last valid
      command was fed more than ``command_timeout`` of plant time before the step's time
      ``t_k`` (each valid command is fed with the time of the latest state), ``safe_torque``
      replaces it, from the first step after the timeout (so within ``command_timeout + dt``),
      until the next valid command. Each transition is logged once (WARN on the trip, with the
      silence; INFO on the recovery). In lockstep the plant does not advance without a
      command, so the watchdog matters in realtime mode only (there it trips only after more
      than ``command_timeout / dt`` rejected commands in a row).
    - torque limits (:class:`~sea_plant.safety.TorqueLimiter`): each motor's torque clipped to
      ``[-torque_limit, torque_limit]``, then its change per step to ``torque_rate_limit dt``;
      so a watchdog trip ramps to the safe torque instead of stepping. The first command after
      the brake is magnitude-limited only (nothing was applied before it), as in ``sea sim``.
      Within the limits the command is applied bit for bit, so lockstep runs equal ``sea sim``
      when nothing is clipped.

    Modes:

    - ``realtime``: a loop on absolute wall-clock deadlines ``t_0 + k dt``; at each deadline
      ``t_k`` (k >= 1) it integrates ``x_{k-1} -> x_k`` with the latest command held over the
      period (zero-order hold), then publishes ``x_k``. The command computed from ``x_{k-1}``
      normally arrives within the period, so it is the one applied, as in lockstep and
      ``sea sim`` (the computing delay, a fraction of a period, is neglected as there); a
      command that arrives after ``t_k`` counts as a missed cycle and the previous one is
      held one more period. A late tick is caught up at once, so the stamps have no gap.
      The plant measures the state-to-command latency: from publishing a state to receiving
      the next command (commands carry no stamp; they are paired by order, the first command
      after a state answering it). The diagnostics report it, and ``stats_output`` names a
      JSON file that gets the statistics of the whole run at the stop.
    - ``lockstep``: publishes /clock and joint_states for ``t_k``, waits for one command,
      integrates dt with it, publishes ``t_{k+1} = t_k + dt``, ... Every command received
      advances exactly one step (a rejected one with the last valid command). ``t_0`` is
      published once the joint_states subscriptions of the graph have matched, and re-sent
      every :data:`HOLD_RESEND_PERIOD_S` s until the first command, for nodes that start
      later (a controller must answer each stamp once).

    Until the first valid command the arm is held at ``initial_position`` as by a brake: the
    state stays ``held_state(q0)`` while the time advances.

    Parameters (ROS, all read-only; defaults: the paper's Table 1)
    ----------------------------------------------------------------
    link_mass : float list, kg, default [2.35, 1.53]
        m_i, each in (0, inf).
    link_length : float list, m, default [0.25, 0.25]
        l_i, each in (0, inf).
    link_com : float list, m, default [0.125, 0.125]
        l_ci, distance joint i to centre of mass of link i, each in [0, l_i].
    link_inertia : float list, kg m^2, default [0.0, 0.0]
        I_i about the centre of mass, each in [0, inf).
    spring_stiffness : float list, N m/rad, default [40.0, 30.0]
        K_i, each in (0, inf).
    motor_inertia : float list, kg m^2, default [0.0185, 0.0185]
        J_i, each in (0, inf).
    gravity : float, m/s^2, default 9.81
        g along -y, in [0, inf).
    initial_position : float list, rad, default zeros (N)
        q0; the motors start at ``theta0 = q0 + K^-1 G(q0)``.
    sample_period : float, s, default 0.001
        dt, in (0, inf), a whole number of nanoseconds.
    substeps : int, default 1
        RK4 steps per sample period, in [1, 10000].
    mode : string, default "realtime"
        ``realtime`` or ``lockstep``.
    stats_output : string, default ""
        Realtime: JSON file for the run's loop statistics (:meth:`loop_statistics`).
    min_subscribers : int, default 0
        Matched joint_states subscriptions to wait for before the first state (lockstep) or
        the start of the clock (realtime); ``sea run`` sets 4.
    torque_limit : float, N m, default 20.0
        Largest torque magnitude per motor, in (0, inf).
    torque_rate_limit : float, N m/s, default 5000.0
        Largest torque rate per motor, in (0, inf).
    command_timeout : float, s, default 0.02
        Silence (plant time) after which the watchdog applies ``safe_torque``, in (0, inf).
    safe_torque : float list, N m, default zeros (N)
        Torque per motor while the watchdog is tripped, each in
        ``[-torque_limit, torque_limit]``.

    command_delay : float, s, default 0.0, settable at run time
        Fault injection: each valid command is applied this much plant time after it came
        (:class:`~sea_plant.faults.CommandFaults`), in [0, inf).
    command_drop_probability : float, default 0.0, settable at run time
        Fault injection: each valid command is dropped (as if never received) with this
        probability, in [0, 1]. In lockstep a dropped or not yet due command still advances
        one step, with the latest command, as a rejected one does.
    fault_seed : int, default 0
        Seed of the drops: the same seed drops the same commands, in [0, inf).

    N is the length that most per-joint parameters share; all must have it.
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        physics = declare_all(self, physics_decls())
        n = joint_count(physics)
        for name, spec in SEA_PARAM_SPECS.items():
            if spec.per_joint:
                check_vector(name, physics[name], n)
        self.model = SeaModel(SeaParams(**physics))
        settings = declare_all(self, plant_decls(n)[len(SEA_PARAM_SPECS) :])
        q0 = check_vector("initial_position", settings["initial_position"], n)
        self.dt = settings["sample_period"]
        self._dt_ns = period_ns("sample_period", self.dt)
        self.mode = settings["mode"]
        self.min_subscribers = settings["min_subscribers"]
        # The compiled RK4 step that `sea sim` (simulation.simulate) integrates with: lockstep
        # gives the offline numbers, and a step costs ~20 us instead of ~200 us.
        self._integrator = FastSeaModel(self.model).integrator(self.dt, settings["substeps"])
        self.stats_output = settings["stats_output"]
        limit = settings["torque_limit"]
        self._limiter = TorqueLimiter(limit, settings["torque_rate_limit"], self.dt, n=n)
        safe = check_vector("safe_torque", settings["safe_torque"], n, -limit, limit)
        self._watchdog = CommandWatchdog(settings["command_timeout"], safe)
        self._faults = CommandFaults(
            settings["command_delay"], settings["command_drop_probability"], settings["fault_seed"]
        )
        on_parameter_change(self, fault_decls(), self._set_faults)

        self._x = self.model.held_state(q0)
        self._u = np.zeros(n)  # the latest valid command, N m
        self._applied = np.zeros(n)  # the torque applied over the last step, N m
        # The first call compiles the step (~10-50 ms): done now, not in the 1 kHz loop, where
        # it made the first tick after the first command late by tens of periods.
        self._integrator.step(self._x, self._u)
        self._braked = True  # until the first valid command
        self._stamp0_ns = 0
        #: Steps taken (= index k of the state published last).
        self.steps = 0
        #: Commands received, rejected ones included.
        self.commands = 0
        #: Commands rejected (wrong length or non-finite value, :func:`validate_command`).
        self.rejected = 0
        #: Realtime: cycles whose command did not arrive before the next state was due
        #: (counted from the first command on).
        self.missed = 0
        #: Realtime: ticks that started more than a period after their deadline (caught up
        #: at once), and the longest lateness of a tick, s.
        self.late_ticks = 0
        self.lateness_max_s = 0.0
        self._wall_s = 0.0  # wall time of the realtime loop, s
        #: Realtime: state-to-command latencies, ns (see :meth:`_on_command`).
        self.latencies_ns = array("q")
        self._published_ns: int | None = None  # perf_counter_ns of the unanswered last state
        self._diag_last = (time.monotonic(), 0)

        self._names = [f"joint{i + 1}" for i in range(n)] + [f"motor{i + 1}" for i in range(n)]
        self._state_pub = self.create_publisher(JointState, "joint_states", LOOP_QOS)
        self._state_msg = JointState(name=self._names)  # pre-built: the names are set once
        self._clock_pub = (
            self.create_publisher(Clock, "/clock", CLOCK_QOS) if self.mode == "lockstep" else None
        )
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", DIAGNOSTICS_QOS)
        self.create_subscription(Float64MultiArray, "torque_command", self._on_command, COMMAND_QOS)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self._hold_timer = None
        self._held_published: float | None = None  # monotonic time of the last hold publish
        self._first_match: float | None = None  # monotonic time of the first matched subscriber
        self.get_logger().info(
            f"{self.mode}, {n} joints, dt = {self.dt:g} s, {settings['substeps']} RK4 substep(s), "
            f"held at q0 = {q0.tolist()} rad until the first command"
        )

    # -- loop ----------------------------------------------------------------------------------
    def spin(self, executor: Executor) -> None:
        """Run the node's loop in ``executor`` until the context shuts down."""
        executor.add_node(self)
        if self.mode == "lockstep":
            self._hold_timer = self.create_timer(HOLD_POLL_PERIOD_S, self._hold)
            spin_until_stopped(executor, self.context)
        else:
            self._spin_realtime(executor)

    def _spin_realtime(self, executor: Executor) -> None:
        """Publish and step on absolute deadlines ``start + k dt``, servicing ``executor``."""
        stop = StopRequest()
        _reduce_timer_slack()
        while (
            self._state_pub.get_subscription_count() < self.min_subscribers
            and not stop.requested
            and self.context.ok()
        ):
            executor.spin_once(timeout_sec=HOLD_POLL_PERIOD_S)
        start = time.monotonic()
        self._stamp0_ns = self.get_clock().now().nanoseconds
        if self._watchdog.last_command_ns is not None:  # a command came before the clock started
            self._watchdog.feed(self._now_ns())
        self._publish_state()
        while not stop.requested and self.context.ok():
            deadline = start + (self.steps + 1) * self.dt
            while (remaining := deadline - time.monotonic()) > SPIN_MARGIN_S:
                executor.spin_once(timeout_sec=remaining - SPIN_MARGIN_S)
            while (now := time.monotonic()) < deadline:
                pass
            late = now - deadline
            if late > self.dt:
                self.late_ticks += 1
            self.lateness_max_s = max(self.lateness_max_s, late)
            if self._published_ns is not None and not self._braked:
                self.missed += 1
            self._advance()
            self._publish_state()
        self._wall_s = time.monotonic() - start
        if self.stats_output:
            Path(self.stats_output).write_text(json.dumps(self.loop_statistics()))

    def loop_statistics(self) -> dict[str, float | int]:
        """Realtime loop figures since the start, measured at the plant.

        Keys: ``steps``, ``commands``, ``rejected``, ``missed`` (cycles from the first command
        on whose command came after the next state was due), ``missed_fraction`` (of the steps
        since the first command), ``latency_ms_p50``, ``latency_ms_p99``, ``latency_ms_max``
        (state published -> command received, ms; NaN without a command), ``latencies`` (their
        number), ``late_ticks`` (ticks more than a period late), ``lateness_ms_max`` and
        ``rate_hz`` (steps per wall second of the loop).
        """
        lat = np.frombuffer(self.latencies_ns, dtype=np.int64) * 1e-6
        p50, p99, top = np.percentile(lat, [50, 99, 100]) if lat.size else (np.nan,) * 3
        cycles = self.missed + lat.size
        return {
            "steps": self.steps,
            "commands": self.commands,
            "rejected": self.rejected,
            "missed": self.missed,
            "missed_fraction": self.missed / cycles if cycles else 0.0,
            "latency_ms_p50": float(p50),
            "latency_ms_p99": float(p99),
            "latency_ms_max": float(top),
            "latencies": int(lat.size),
            "late_ticks": self.late_ticks,
            "lateness_ms_max": self.lateness_max_s * 1e3,
            "rate_hz": self.steps / self._wall_s if self._wall_s > 0 else 0.0,
        }

    def _hold(self) -> None:
        """Lockstep, before the first command: publish ``t_0``, again every 0.5 s.

        A state published before a subscription matched is lost to it, so the first publish
        waits :data:`HOLD_SETTLE_S` after the first subscription matched (the other processes
        are discovered within about that time) and until every joint_states subscription
        of the ROS graph has matched, at most :data:`HOLD_MATCH_TIMEOUT_S` (one that never
        matches, e.g. with incompatible QoS, does not block the start).
        """
        now = time.monotonic()
        if self._held_published is None:
            matched = self._state_pub.get_subscription_count()
            if self.min_subscribers > 0:
                if matched < self.min_subscribers:
                    return
            elif matched == 0:
                return
            if self._first_match is None:
                self._first_match = now
            waited = now - self._first_match
            known = self.count_subscribers(self._state_pub.topic_name)
            settling = waited < HOLD_SETTLE_S or (matched < known and waited < HOLD_MATCH_TIMEOUT_S)
            if self.min_subscribers == 0 and settling:
                return
        elif now - self._held_published < HOLD_RESEND_PERIOD_S:
            return
        self._held_published = now
        self._publish_state()

    def _now_ns(self) -> int:
        """Plant time of the latest state ``t_k``, ns: the watchdog's clock."""
        return self._stamp0_ns + self.steps * self._dt_ns

    def _advance(self) -> None:
        """Integrate one sample period with the applied torque held (the brake: no motion).

        The applied torque is the latest valid command, or the safe torque when the watchdog
        tripped, then limited (magnitude, rate); until the first command the brake holds the
        arm and no torque is applied.
        """
        self._take_command()
        if not self._braked:
            u, _ = self._watchdog.command(self._now_ns(), self._u)
            self._applied = self._limiter.apply(u)
            for event in self._watchdog.pop_events():
                self._log_watchdog(event)
            self._x = self._integrator.step(self._x, self._applied)
        self.steps += 1

    def _log_watchdog(self, event: WatchdogEvent) -> None:
        """One log line per watchdog transition; times are plant times (joint_states stamps)."""
        silence_ms = (event.time_ns - event.last_ns) * 1e-6
        if event.kind == TRIPPED:
            self.get_logger().warn(
                f"command watchdog tripped at t = {_seconds(event.time_ns)} s: no valid "
                f"torque_command for {silence_ms:g} ms (last at t = {_seconds(event.last_ns)} s, "
                f"command_timeout {self._watchdog.timeout * 1e3:g} ms); applying the safe "
                f"torque {self._watchdog.safe_torque.tolist()} N m"
            )
        else:
            self.get_logger().info(
                f"command watchdog recovered at t = {_seconds(event.time_ns)} s after "
                f"{silence_ms:g} ms without a valid torque_command; applying the commands again"
            )

    # -- callbacks -----------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        if self._published_ns is not None:  # the first command after a state answers it
            self.latencies_ns.append(time.perf_counter_ns() - self._published_ns)
            self._published_ns = None
        self.commands += 1
        reason = validate_command(msg.data, self.model.n)
        if reason is None:
            self._faults.put(self._now_ns(), np.asarray(msg.data, dtype=float))
            self._take_command()
        else:
            self.rejected += 1
            self.get_logger().warn(
                f"rejected torque_command {list(msg.data)}: {reason} (N m); keeping "
                f"{self._u.tolist()} ({self.rejected} rejected)",
                throttle_duration_sec=1.0,
            )
        if self.mode == "lockstep":
            if self._hold_timer is not None:
                self.destroy_timer(self._hold_timer)
                self._hold_timer = None
            self._advance()
            self._publish_state()

    def _take_command(self) -> None:
        """Make the newest command due (after the injected faults) the latest valid one."""
        u = self._faults.take(self._now_ns())
        if u is not None:
            self._u = u
            self._braked = False
            self._watchdog.feed(self._now_ns())

    def _set_faults(self, values: dict[str, object]) -> None:
        self._faults.configure(values.get("command_delay"), values.get("command_drop_probability"))
        self.get_logger().info(
            f"fault injection: command_delay {self._faults.delay_ns * 1e-9:g} s, "
            f"command_drop_probability {self._faults.drop_probability:g}"
        )

    def _publish_state(self) -> None:
        stamp = stamp_msg(self._stamp0_ns + self.steps * self._dt_ns)
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp))
        q, qd, theta, thetad = self.model.split(self._x)
        msg = self._state_msg
        msg.header.stamp = stamp
        # array('d') fields skip rclpy's per-element checks of a list.
        msg.position = array("d", np.concatenate([q, theta]).tobytes())
        msg.velocity = array("d", np.concatenate([qd, thetad]).tobytes())
        effort = np.concatenate([self.model.spring_torque(self._x), self._applied])
        msg.effort = array("d", effort.tobytes())
        self._state_pub.publish(msg)
        if self.mode == "realtime":
            self._published_ns = time.perf_counter_ns()

    def _publish_diagnostics(self) -> None:
        now, steps = time.monotonic(), self.steps
        last_time, last_steps = self._diag_last
        self._diag_last = (now, steps)
        rate = (steps - last_steps) / (now - last_time) if now > last_time else 0.0
        limiter, tripped = self._limiter, self._watchdog.tripped
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if tripped else DiagnosticStatus.OK,
            name=self.get_name(),
            message=f"{self.mode}, command watchdog tripped" if tripped else self.mode,
            values=[
                KeyValue(key="rate_hz", value=f"{rate:.1f}"),
                KeyValue(key="steps", value=str(steps)),
                KeyValue(key="commands", value=str(self.commands)),
                KeyValue(key="rejected", value=str(self.rejected)),
                KeyValue(key="missed", value=str(self.missed)),
                KeyValue(key="limited_samples", value=str(limiter.samples)),
                KeyValue(key="clipped_magnitude", value=str(limiter.clipped_magnitude.tolist())),
                KeyValue(key="clipped_rate", value=str(limiter.clipped_rate.tolist())),
                KeyValue(key="watchdog_trips", value=str(self._watchdog.trips)),
                KeyValue(key="watchdog_tripped", value=str(tripped).lower()),
                KeyValue(key="dropped", value=str(self._faults.dropped)),
            ],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp_msg(self._stamp0_ns + steps * self._dt_ns)
        self._diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``plant_node``: parse ``--help``, then run the node until stopped."""
    parse_help(
        NODE_NAME,
        "Simulate the SEA arm: publish joint_states at 1/sample_period, apply torque_command.",
        plant_decls(),
        args,
    )
    return run_node(NODE_NAME, PlantNode, lambda node: node.spin(make_executor()), args)


if __name__ == "__main__":
    sys.exit(main())
