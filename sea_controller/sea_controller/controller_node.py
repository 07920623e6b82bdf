"""Controller nodes ``dsc_node``, ``bc_node``, ``adaptive_dsc_node``: the control laws over ROS 2.

A thin adapter: parameters -> :func:`sea_controller.make_controller`; each ``joint_states``
message -> ``x = [q, q', theta, theta']`` -> ``controller.step(t, x, reference)`` -> torque
limits (:class:`sea_plant.safety.TorqueLimiter`) -> ``torque_command``. The control laws live
in :mod:`sea_controller.backstepping` and :mod:`sea_controller.adaptive`, the limits and the
state watchdog in :mod:`sea_plant.safety`, the timing statistics in
:mod:`sea_controller.loop_stats`; none imports rclpy.

Run with ``ros2 run sea_controller dsc_node`` (or ``bc_node``, ``adaptive_dsc_node``), or
``python -m sea_controller.controller_node --controller dsc --ros-args ...``; ``--help`` lists
the parameters. A bad parameter at start logs one line naming it and exits with code 2;
SIGINT or SIGTERM stop it with code 0, and so does the lifecycle transition ``shutdown``.

Managed lifecycle (``docs/driver_interface.md``): with ``autostart`` (the default) the node
configures and activates itself; with ``-p autostart:=false`` it waits in ``unconfigured`` for
a manager (``sea run``) to call ``<node>/change_state``. Torque commands are published only
while ``active``; each activation restarts the control law from the next state (bumpless).

Executor: rclpy's EventsExecutor (:func:`sea_plant.ros_common.make_executor`), serviced by
bounded ``spin_once`` calls (:func:`sea_plant.ros_common.spin_until_stopped`). Measured in
lockstep against a test plant (3000 steps, 2 joints): about half the node CPU per step of the
SingleThreadedExecutor (0.5 vs 1.2 ms) and a lower state -> command round trip (p50 0.9 vs
1.4 ms). Its ``spin()`` is not usable: it ignores SIGINT/SIGTERM and burns CPU when idle.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import NamedTuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from sea_controller import NODE_NAMES, make_controller
from sea_controller.adaptive import AdaptiveDscController
from sea_controller.loop_stats import (
    KEY_ARRIVAL,
    KEY_BEYOND_LIMITS,
    KEY_CLIPPED_MAGNITUDE,
    KEY_CLIPPED_RATE,
    KEY_COMMANDS,
    KEY_COMPUTE,
    KEY_EXTRAPOLATED,
    KEY_FUTURE,
    KEY_GAPS,
    KEY_INTERPOLATED,
    KEY_LIFECYCLE,
    KEY_MISSED,
    KEY_NO_REFERENCE,
    KEY_RATE,
    KEY_REFERENCES,
    KEY_REJECTED,
    KEY_REPEATED,
    KEY_STALE,
    KEY_STAMP,
    KEY_STATE_TIMEOUTS,
    KEY_STATES,
    KEY_UNANSWERED,
    RingBuffer,
    StampMonitor,
    summarize,
)
from sea_controller.node_params import gain_names, parameter_decls
from sea_plant import SeaModel
from sea_plant.actuator_node import FINALIZED_LINGER_S
from sea_plant.cdr import Float64ArrayEncoder, JointStateDecoder, JointStateView
from sea_plant.param_table import help_text, without_names
from sea_plant.params import params_from_values
from sea_plant.ros_common import (
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    LOOP_PUBLISHER_QOS,
    ThrottledLogger,
    diagnostic_status,
    lifecycle_state,
    make_executor,
    reliable_qos,
    run_node,
    spin_until_stopped,
)
from sea_plant.ros_params import (
    check_known_parameters,
    declare_all,
    declare_names,
    on_parameter_change,
    strip_ros_args,
)
from sea_plant.safety import (
    DEFAULT_JOINT_POSITION_MARGIN,
    TRIPPED,
    JointLimits,
    JointRange,
    StateWatchdog,
    TorqueLimiter,
    validate_command,
    validate_state,
)
from sea_plant.validation import ParameterError
from sea_trajectory.window import (
    EXTRAPOLATED,
    INTERPOLATED,
    STAMP_TOLERANCE_NS,
    ReferenceTrack,
    Sample,
)
from sea_trajectory.window_cdr import WindowDecoder

#: QoS of ``joint_states``: RELIABLE like the plant's publisher (a BEST_EFFORT reader would match
#: it too, but lockstep must not lose a state); depth 1 so that a controller that fell behind
#: computes on the newest state, not on a backlog (a state arriving before the previous one was
#: taken replaces it); lost states show as stamp gaps.
STATE_QOS = reliable_qos(1)
#: QoS of ``reference``: RELIABLE; depth 10: each message is a window of the samples ahead
#: (:mod:`sea_trajectory.window`), so the newest alone would do, but a short burst is taken
#: whole: each message is validated and counted (a rejected one is in the diagnostics).
REFERENCE_QOS = reliable_qos(10)
#: QoS of ``torque_command``: the suite's loop QoS.
COMMAND_QOS = LOOP_PUBLISHER_QOS
#: QoS of ``estimates`` (adaptive_dsc_node, one per command): the QoS of ``torque_command``.
ESTIMATES_QOS = COMMAND_QOS

#: Reference samples held at most (the newest are kept): a few windows.
REFERENCE_CAPACITY = 256
#: Samples kept per timing statistic: 8 s at 1 kHz, more than one diagnostics window.
STATS_CAPACITY = 8192
#: Of a reference point's positions, velocities, accelerations: the ones it must carry (the
#: accelerations may be left empty).
_REQUIRED_ROWS = np.array([True, True, False])


class InputError(ValueError):
    """A joint_states or reference message the controller cannot use."""


def carry_over_state(old: object, new: object) -> None:
    """Let ``new`` continue the state of ``old`` (a gain change keeps filters and estimates).

    ``new.state = new.continue_from(old.state)``: the DSC filter outputs, their held inputs and
    the time of the last step, so that the next step advances the filters from where ``old``
    left them; between two adaptive controllers also the adaptation state (estimates clipped
    to the projection box of ``new``, least-squares gains restarted if ``new`` starts them
    elsewhere, see :meth:`~sea_controller.adaptive.AdaptiveDscController.continue_from`).
    BC is stateless; between DSC-BC and adaptive DSC-BC the filters carry over (either way),
    between unrelated kinds nothing.
    """
    if isinstance(new, type(old)) or isinstance(old, type(new)):
        new.state = new.continue_from(old.state)


class NameIndex:
    """Positions of the wanted names in a message's name list, cached for the last list seen.

    Parameters
    ----------
    wanted : list of str
        Names that must all be present (others are ignored), in the order they are wanted.
    """

    def __init__(self, wanted: list[str]) -> None:
        self.wanted = list(wanted)
        self._names: tuple[str, ...] | None = None
        self._index: np.ndarray | None = None
        self._error = ""

    def __call__(self, names: list[str]) -> np.ndarray:
        """Index array ``i`` with ``names[i[k]] == wanted[k]``; raise InputError if one is missing.

        The lookup is rebuilt only when the list differs from the previous one.
        """
        names = tuple(names)  # a message's list or a decoded tuple: compared as tuples
        if names != self._names:
            self._names = names
            lookup = {name: i for i, name in enumerate(names)}
            missing = [w for w in self.wanted if w not in lookup]
            if len(lookup) != len(names):
                self._index, self._error = None, f"duplicate names in {list(names)}"
            elif missing:
                self._index, self._error = None, f"names {missing} missing from {list(names)}"
            else:
                self._index = np.array([lookup[w] for w in self.wanted], dtype=np.intp)
        if self._index is None:
            raise InputError(self._error)
        return self._index


def warmed_up(controller: object, x: np.ndarray, reference: np.ndarray) -> object:
    """``controller`` after two steps on ``(x, reference)`` from a fresh start, state untouched.

    The compiled paths of a controller are built on their first use (1-10 ms each, the first
    two steps); in the 1 kHz loop that made the first commands late by several periods. The
    steps run on a state of their own (``start``, ``advance``), so ``controller.state`` stays.
    """
    _, state = controller.advance(controller.start(x, reference), 0.0, x, reference)
    controller.advance(state, 1e-3, x, reference)
    return controller


def _floats(values, size: int, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (size,):
        raise InputError(f"{what} has {arr.size} values for {size} names")
    return arr


class _PendingState(NamedTuple):
    stamp: int  # ns
    x: np.ndarray
    arrival: int  # perf_counter_ns at the callback entry


class ControllerNode(LifecycleNode):
    """A BC, DSC-BC or adaptive DSC-BC controller for the N-link SEA arm, one command per state.

    Topics (relative names, so a namespace or remapping moves them)
    -----------------------------------------------------------------
    Subscribes

    - ``joint_states`` (sensor_msgs/msg/JointState), QoS :data:`STATE_QOS` (RELIABLE,
      KEEP_LAST 1, VOLATILE): names must include ``joint_names`` and ``motor_names`` (default
      ``joint1..N``, ``motor1..N``) in any order
      (mapped by name; the index permutation is cached and rebuilt when the list changes);
      position (rad) and velocity (rad/s) one per name; effort unused.
    - ``reference`` (trajectory_msgs/msg/JointTrajectory), QoS :data:`REFERENCE_QOS` (RELIABLE,
      KEEP_LAST 10, VOLATILE): a window of points, point ``k`` for the time ``header.stamp +
      points[k].time_from_start`` (increasing); ``joint_names`` include the parameter
      ``joint_names``; positions (rad) and velocities (rad/s) one per name, accelerations
      (rad/s^2) one per name or empty (zeros). Held in a
      :class:`~sea_trajectory.window.ReferenceTrack`.

    Publishes

    - ``torque_command`` (std_msgs/msg/Float64MultiArray), QoS :data:`COMMAND_QOS` (the loop
      QoS, :data:`~sea_plant.ros_common.LOOP_PUBLISHER_QOS`): N motor torques (N m) in
      motor order, layout dim ``motors``, within ``torque_limit`` and ``torque_rate_limit``.
    - ``estimates`` (std_msgs/msg/Float64MultiArray), ``adaptive_dsc_node`` only, QoS
      :data:`ESTIMATES_QOS` (that of ``torque_command``), one after each command: the
      controller's parameter estimates after that step,
      :attr:`~sea_controller.adaptive.AdaptiveDscController.estimates`, layout dim
      ``parameters``; their names (and units) are in the node's startup log line and the
      README.
    - ``/diagnostics`` (absolute; diagnostic_msgs/msg/DiagnosticArray), QoS
      :data:`DIAGNOSTICS_QOS`, every ``diagnostics_period`` s of wall time while configured,
      and at each deactivation: two statuses, hardware_id ``sea_arm``, values keyed by the
      ``KEY_*`` constants (:meth:`diagnostic_statuses`). ``<node>: loop``: OK, WARN (active:
      missed cycles in the window, or no state) or ERROR (active: the state watchdog
      tripped, no state for ``state_timeout``); ``lifecycle_state`` (``inactive`` or
      ``active``), the rate of the state stamps, counts, latency percentiles (state arrival
      -> publish; state stamp -> publish on the ROS clock only), compute time per step.
      ``<node>: inputs``: WARN for rejected inputs in the window; references, rejected,
      states without a reference sample and those answered from an interpolated or an
      extrapolated one, ignored states (not newer, stale, future), clipped torques per motor.
    - ``~/transition_event`` (lifecycle_msgs/msg/TransitionEvent) and the lifecycle services
      ``~/get_state``, ``~/change_state``, ``~/get_available_states``,
      ``~/get_available_transitions`` (lifecycle_msgs/srv/*), from rclpy's LifecycleNode.

    Parameters: the table :func:`~sea_controller.node_params.parameter_decls`
    ----------------------------------------------------------------------------
    Types, units, defaults and ranges are the table's (``--help`` and the README print it).

    nominal.<field> : read-only
        The controller's own model (:data:`~sea_plant.params.PHYSICS_DECLS`): link masses,
        lengths, centres of mass and inertias, spring stiffnesses, motor inertias (lists of
        N), gravity.
    c1..c4, delta_q, delta_theta, robust, boundary_width; tau1..tau3, filter_start (DSC-BC);
    adapt_gain, adapt_gain_motor, ident_gain, ident_bandwidth, adapt_bound (adaptive)
        Gains of eq. (9)-(40), one value for every joint
        (:data:`~sea_controller.backstepping.GAIN_DECLS`,
        :data:`~sea_controller.adaptive.ADAPTIVE_GAIN_DECLS`), changeable while running.
    control_period : read-only
        Nominal period of the states: each tau_i must exceed it, and a step between stamps
        of more than 1.5 periods counts as missed states. (The DSC filters advance over the
        time between the stamps themselves.)
    wait_for_reference, max_extrapolation : read-only
        See the notes (true in lockstep).
    diagnostics_period : read-only
    torque_limit, torque_rate_limit : read-only
        Limits of every motor's command (:class:`~sea_plant.safety.TorqueLimiter`); the rate
        limit applies over the time between the stamps of two commanded states; the first
        command is limited in magnitude only.
    joint_position_min, joint_position_max : read-only
        Joint range, one value for every joint or one per joint
        (:class:`~sea_plant.safety.JointRange`): a reference with a position
        outside it is rejected like a malformed one (logged, counted, no command from it).
    state_timeout : read-only
        State watchdog (:class:`~sea_plant.safety.StateWatchdog`) on the node clock: sim time
        with ``use_sim_time`` (lockstep), the ROS (system) clock otherwise, the clock the plant
        stamps with. A state whose stamp is older than this on arrival is ignored; with no
        accepted state for this long the diagnostics report ERROR (checked at each report).
    autostart : read-only
        Configure and activate at start; false: stay ``unconfigured`` until a manager
        drives the transitions.
    joint_names, motor_names : read-only
        The names looked up in ``joint_states`` and ``reference``: N each, unique, non-empty.

    Lifecycle
    ---------
    Parameters are declared and validated (the controller built once) at construction, in
    both ``autostart`` modes. ``configure`` makes the topics and the diagnostics timer,
    ``cleanup`` and ``shutdown`` destroy them (after ``shutdown`` the process exits 0).
    ``activate`` replaces the controller by a fresh one (:meth:`_make_controller`, the
    warm-up of :func:`warmed_up` included) and forgets the previous torque of the limiter:
    the first command after an activation is the one a freshly started node computes for
    that state (no stale DSC filter or adaptation state, no rate limit from an old torque).
    Only ``active`` answers states: ``inactive`` ignores them (not counted) and publishes no
    ``torque_command``; ``deactivate`` publishes nothing further (the plant's watchdog and
    its own deactivation make the torque safe). References are held in every configured
    state, so that the first state after an activation finds its sample.

    The gains can be changed while running: the new full set is validated by building a new
    controller before it is accepted (a refusal gives the ParameterError text as its reason);
    then the controller is swapped, with the DSC filter states carried over
    (:func:`carry_over_state`, no restart of the filters).

    Notes
    -----
    On a new state with stamp t the controller calls ``step(t, x, reference)`` with the
    reference sampled at t from the windows it holds
    (:meth:`~sea_trajectory.window.ReferenceTrack.sample`): the sample for t (normally
    held: each window reaches ``window_samples`` periods ahead of its state), else the
    quintic interpolation between the held samples around t (realtime). Never a sample for
    another instant: a reference one period stale on the cruise would reach the torque as
    about ``(J/K) c1 c2 c3 c4 e``, some 100 N m with the paper's gains. Without the sample for
    t a state waits for it (``wait_for_reference``, lockstep: the run equals ``sea sim``);
    in realtime, past the last held sample, it is answered from the constant-acceleration
    continuation of that sample for at most ``max_extrapolation`` s (counted), else it gets
    no command. Each stamp is answered at most
    once: a state not newer than the previous one is ignored (and counted), as is one older
    than ``state_timeout`` on arrival or stamped more than ``state_timeout`` ahead; only a
    valid state moves the watchdog, and each activation forgets the last stamp. The reference
    rows are position, velocity, acceleration, jerk = 0, snap = 0: BC then assumes zero jerk
    and snap, which is exact for the 2-1-2 (LSPB) profile, piecewise quadratic.

    A state or reference that is malformed (names, sizes, non-finite values) is rejected: logged
    (throttled to once a second per topic), counted, and no command is published for that
    state; nor for a state whose torque comes out non-finite. The node does not invent a
    command: the plant holds the last one (realtime) or waits (lockstep), and handling a silent
    controller is the plant's (its watchdog's) job.
    """

    def __init__(self, kind: str, **kwargs: object) -> None:
        if kind not in NODE_NAMES:
            raise ParameterError("controller", kind, f"one of {sorted(NODE_NAMES)}")
        super().__init__(NODE_NAMES[kind], **kwargs)
        #: Log lines of bad input, at most one a second per kind.
        self.throttled = ThrottledLogger(self.get_logger())
        self.kind = kind
        self._decls = {d.name: d for d in parameter_decls(kind)}
        values = declare_all(self, without_names(self._decls.values()))
        # As the plant builds its model: the one list of another length is reported.
        self._nominal = params_from_values(values, "nominal.")
        n = self._nominal.n_joints
        self._period = values["control_period"]
        self._gains = {name: values[name] for name in gain_names(kind)}
        self._warm_x = SeaModel(self._nominal).held_state(np.zeros(n))
        self._warm_reference = np.zeros((5, n))
        self.controller = self._make_controller(self._gains)
        on_parameter_change(
            self, [self._decls[name] for name in self._gains], self._apply_gains, self._stage_gains
        )

        self.n = n
        self._wait = bool(values["wait_for_reference"])
        names = declare_names(self, n)
        self._state_index = NameIndex(names["joint_names"] + names["motor_names"])
        # The index of [q, q', theta, theta'] into position + velocity, for the index it is of.
        self._state_order: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        self._decode_state = JointStateDecoder()
        self._reference_index = NameIndex(names["joint_names"])
        self._references = ReferenceTrack(n, REFERENCE_CAPACITY, values["max_extrapolation"])
        self._decode_window = WindowDecoder()
        self._pending: _PendingState | None = None
        self._watchdog = StateWatchdog(values["state_timeout"])
        self._range = JointRange(values["joint_position_min"], values["joint_position_max"], n)
        # The plant's trip (the same range and default margin): a measured link beyond it is
        # a fault the controller reports (ERROR) while it lasts; the plant does the tripping.
        self._limits = JointLimits(
            values["joint_position_min"],
            values["joint_position_max"],
            DEFAULT_JOINT_POSITION_MARGIN,
            n,
        )
        self.beyond_limits = 0  # states whose links were beyond the trip range
        self._beyond: str | None = None  # why the newest state is beyond it, else None
        self._limiter = TorqueLimiter(
            values["torque_limit"], values["torque_rate_limit"], self._period, n=n
        )
        self._limited_stamp: int | None = None  # stamp of the last limited command (ns)
        # Published as bytes: rclpy's conversion of a message cost 20 us of the callback.
        self._command = Float64ArrayEncoder("motors", n)
        self._diagnostics_period = values["diagnostics_period"]
        self._summary = (
            f"{kind} controller for {n} joints, period {self._period:g} s, "
            f"{'waiting for' if self._wait else 'extrapolating'} reference, "
            f"torque limits {values['torque_limit']:g} N m, {values['torque_rate_limit']:g} N m/s, "
            f"state timeout {values['state_timeout']:g} s"
        )
        #: Whether torque commands are published (the lifecycle state ``active``).
        self.active = False
        #: Set by ``shutdown``: the spin loop ends (:func:`_spin`).
        self.finalized = False
        self._entities: list[object] = []  # made by configure, destroyed by cleanup/shutdown

        # Statistics: windows (since the last report) and counts (since the start).
        self._stamps = StampMonitor(self._period)
        self._arrival_latency = RingBuffer(STATS_CAPACITY)  # ns
        self._stamp_latency = RingBuffer(STATS_CAPACITY)  # ns
        self._compute = RingBuffer(STATS_CAPACITY)  # ns
        self.states = 0
        self.references = 0  # valid ones
        self.commands = 0
        self.unanswered = 0
        self.rejected = 0
        self.no_reference = 0
        self.interpolated = 0
        self.extrapolated = 0
        self._reported = (0, 0, 0)  # (states, missed, rejected) at the last report
        #: ``autostart`` parameter: configured and activated here, so that the node also
        #: works when composed with others in one executor (``sea_bringup_scripts.composed``).
        self.autostart = bool(values["autostart"])
        # Before the autostart: a misspelt key stops the node before it does anything.
        check_known_parameters(self)
        if self.autostart:
            for transition in (self.trigger_configure, self.trigger_activate):
                if transition() != TransitionCallbackReturn.SUCCESS:
                    raise RuntimeError(f"autostart: {transition.__name__} failed")

    # -- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Make the topics and the diagnostics timer (the parameters were validated at start)."""
        self._publisher = self.create_publisher(Float64MultiArray, "torque_command", COMMAND_QOS)
        self._diagnostics = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS
        )
        self._entities = [self._publisher, self._diagnostics]
        self._estimates_publisher = None
        if isinstance(self.controller, AdaptiveDscController):
            names = self.controller.estimate_names
            self._estimates = Float64ArrayEncoder("parameters", len(names))
            self._estimates_publisher = self.create_publisher(
                Float64MultiArray, "estimates", ESTIMATES_QOS
            )
            self._entities.append(self._estimates_publisher)
            self.get_logger().info(f"estimates published in the order {', '.join(names)}")
        self._entities += [
            # Raw: the state is decoded by a JointStateDecoder, a tenth of rclpy's message.
            self.create_subscription(
                JointState, "joint_states", self.on_state, STATE_QOS, raw=True
            ),
            # Raw: a window is decoded by a WindowDecoder, a tenth of rclpy's deserialization
            # (and array conversion) at 21 points.
            self.create_subscription(
                JointTrajectory, "reference", self.on_reference, REFERENCE_QOS, raw=True
            ),
            # Wall-clock timer: diagnostics keep coming in lockstep even if sim time stalls.
            self.create_timer(
                self._diagnostics_period,
                self.publish_diagnostics,
                clock=Clock(clock_type=ClockType.STEADY_TIME),
            ),
        ]
        self.get_logger().info(f"configured: {self._summary}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Restart the control law from the next state (bumpless), then answer states."""
        self.controller = self._make_controller(self._gains)
        self._limiter.reset(None)
        self._limited_stamp = None
        self._pending = None
        self._watchdog.reset()  # a stamp seen before the pause blocks nothing after it
        self._stamps = StampMonitor(self._period)  # the pause is no gap of missed states
        self.active = True
        self.get_logger().info("activated: commanding from the next state")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop answering states; report the active period's last window at once.

        Nothing more is published on ``torque_command``; the diagnostics of the window up
        to now go out without waiting for the timer, so that a run's record ends with the
        controller's final counts (and names its controller, however short the run).
        """
        self.active = False
        self._pending = None
        self.publish_diagnostics()
        self.get_logger().info("deactivated: no torque_command until activated again")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy what ``configure`` made."""
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop commanding, destroy the topics; the spin loop then ends (exit code 0)."""
        self.active = False
        self._destroy_entities()
        self.finalized = True
        return TransitionCallbackReturn.SUCCESS

    def _destroy_entities(self) -> None:
        # Through the node, which also drops them from the executor's wait set.
        destroy = {
            Publisher: self.destroy_publisher,
            Subscription: self.destroy_subscription,
            Timer: self.destroy_timer,
        }
        for entity in self._entities:
            destroy[type(entity)](entity)
        self._entities = []
        self._pending = None

    @property
    def lifecycle_state(self) -> str:
        """Label of the current lifecycle state (``unconfigured``, ``inactive``, ...)."""
        return lifecycle_state(self)

    def _make_controller(self, gains: dict) -> object:
        """A controller with ``gains``, warmed up (:func:`warmed_up`): its first step is fast."""
        controller = make_controller(self.kind, self._nominal, gains, self._period)
        return warmed_up(controller, self._warm_x, self._warm_reference)

    # -- parameters ------------------------------------------------------------------------------
    def _stage_gains(self, changes: dict[str, object]) -> tuple[dict, object]:
        """The changed gains and a controller built with the new full set (or ParameterError)."""
        return changes, self._make_controller({**self._gains, **changes})

    def _apply_gains(self, staged: tuple[dict, object]) -> None:
        """Swap in the controller of :meth:`_stage_gains` (after rclpy set the gains)."""
        changes, controller = staged
        carry_over_state(self.controller, controller)
        self.controller, self._gains = controller, {**self._gains, **changes}
        self.get_logger().info(
            f"gains changed: {', '.join(f'{k}={v!r}' for k, v in changes.items())}"
        )

    # -- the loop --------------------------------------------------------------------------------
    def state_from_msg(self, msg: JointState | JointStateView) -> np.ndarray:
        """``x = [q, q', theta, theta']`` (rad, rad/s) of a joint_states message, or InputError."""
        index = self._state_index(msg.name)
        size = len(msg.name)
        values = None
        if len(msg.position) == size == len(msg.velocity):
            values = msg.position + msg.velocity
        # A finite sum means finite values (one call, not one per value); only a state that
        # fails it is checked value by value, for the reason.
        if values is None or not math.isfinite(sum(values)):
            reason = validate_state(msg.position, msg.velocity, size)
            if reason is not None:
                raise InputError(reason)
        if index is not self._state_order[0]:
            n = self.n
            self._state_order = (
                index,
                np.concatenate([index[:n], index[:n] + size, index[n:], index[n:] + size]),
            )
        return np.array(values, dtype=float)[self._state_order[1]]

    def reference_from_msg(self, data: bytes) -> tuple[np.ndarray, np.ndarray]:
        """Times (ns, shape (W,)) and rows pos, vel, acc (W, 3, N) of the window's new points.

        ``data`` is the serialized JointTrajectory (a raw subscription). Only the points after
        the newest sample held are new (a sample, once held, is not revised: the trajectory
        node never revises one); they are checked, and any fault rejects the message
        (InputError).
        """
        held = self._references.last_time_ns
        try:
            header = self._decode_window(data, 0)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        index = self._reference_index(list(header.joint_names))
        times = header.times_ns
        if times.size == 0:
            raise InputError("no points")
        if np.any(np.diff(times) <= 0):
            raise InputError(f"point times not increasing: {(times - header.stamp_ns).tolist()} ns")
        first = (
            0 if held is None else int(np.searchsorted(times, held + STAMP_TOLERANCE_NS, "right"))
        )
        # Each check is one array operation over all the new points (a window comes every
        # window_stride states, in the loop's slack).
        sizes = header.sizes[first:]
        size = len(header.joint_names)
        wrong = (sizes != size) & ((sizes != 0) | _REQUIRED_ROWS)
        if wrong.any():
            point, row = np.argwhere(wrong)[0]
            what = ("positions", "velocities", "accelerations")[row]
            raise InputError(f"{what} has {int(sizes[point, row])} values for {size} names")
        samples = header.samples[first:][:, :, index]
        if not np.isfinite(samples).all():
            raise InputError("non-finite reference values")
        reason = self._range.error(samples[:, 0], "reference position")
        if reason is not None:
            raise InputError(reason)
        return times[first:], samples

    def _now_ns(self) -> int:
        """The node clock's time, ns: sim time when it is on, else the system clock.

        The same as ``get_clock().now().nanoseconds`` (without sim time the ROS clock is the
        system clock), without building rclpy's Time object: 9 us of the state callback.
        """
        clock = self.get_clock()
        return clock.now().nanoseconds if clock.ros_time_is_active else time.time_ns()

    def on_state(self, data: bytes) -> None:
        """The ``joint_states`` callback: ``data`` a serialized JointState (raw subscription).

        Public so that ``sea bench --only path`` can time it in-process on a real node.
        """
        if not self.active:  # torque commands only while active
            return
        arrival = time.perf_counter_ns()
        try:
            msg = self._decode_state(data)
        except ValueError as exc:
            self.rejected += 1
            self.throttled.warning("undecodable state", f"undecodable joint_states: {exc}")
            return
        stamp = msg.stamp_ns
        # Each stamp is answered once (not newer than the last: ignored): the lockstep plant
        # re-sends t_0 until the first command, and a second command would advance it a step
        # too far. The age is on the node clock, the stamps' clock (sim time in lockstep).
        now = self._now_ns()
        if not self._watchdog.check(stamp, now):
            return
        self.states += 1
        if self._pending is not None:  # superseded before its reference came
            self.unanswered += 1
            self._pending = None
        try:
            x = self.state_from_msg(msg)
        except InputError as exc:
            self.rejected += 1
            self.throttled.warning("rejected state", f"rejected joint_states: {exc}")
            self.unanswered += 1
            return
        sample = self._references.sample(stamp, exact=self._wait)
        if sample is not None:
            self._step(stamp, x, sample, arrival)
        elif self._wait:
            self._pending = _PendingState(stamp, x, arrival)
        else:
            self.unanswered += 1
            self.no_reference += 1
            self.throttled.warning(
                "no reference",
                "no reference sample for the state's stamp (none held, or past the last held "
                "by more than max_extrapolation): no command",
            )
        # After the command, off the state -> command path: only a valid state moves the
        # watchdog and the stamp statistics, and the joint-limit report.
        self._watchdog.commit(stamp, now)
        self._stamps.add(stamp)
        beyond = self._limits.error(x[: self.n])
        if beyond is not None:
            self.beyond_limits += 1
            if self._beyond is None:
                self.get_logger().error(f"measured state beyond the joint limits: {beyond}")
        self._beyond = beyond

    def on_reference(self, data: bytes) -> None:
        """The ``reference`` callback: ``data`` a serialized JointTrajectory window."""
        try:
            times, samples = self.reference_from_msg(data)
        except InputError as exc:
            self.rejected += 1
            self.throttled.warning("rejected reference", f"rejected reference: {exc}")
            return
        self.references += 1
        # Forget the samples no later state can use (here, every window_stride states, not on
        # each state: the state callback is the loop's critical path).
        if self._limited_stamp is not None:
            self._references.drop_before(self._limited_stamp)
        self._references.add(times, samples)
        pending = self._pending
        if pending is not None:
            sample = self._references.sample(pending.stamp, exact=True)
            if sample is not None:
                self._pending = None
                self._step(pending.stamp, pending.x, sample, pending.arrival)

    def _step(self, stamp: int, x: np.ndarray, sample: Sample, arrival: int) -> None:
        start = time.perf_counter_ns()
        u = self.controller.step(stamp * 1e-9, x, sample.rows)
        end = time.perf_counter_ns()
        if sample.how == INTERPOLATED:
            self.interpolated += 1
        elif sample.how == EXTRAPOLATED:
            self.extrapolated += 1
        reason = validate_command(u, self.n)
        if reason is not None:
            self.unanswered += 1
            self.throttled.error(
                "bad torque", f"bad torque ({reason}) for state {x.tolist()}: no command"
            )
            return
        previous, self._limited_stamp = self._limited_stamp, stamp
        u = self._limiter.apply(u, None if previous is None else (stamp - previous) * 1e-9)
        self._publisher.publish(self._command.encode(u))
        self.commands += 1
        published = time.perf_counter_ns()
        if self._estimates_publisher is not None:
            self._estimates_publisher.publish(self._estimates.encode(self.controller.estimates))
        self._stamp_latency.append(time.time_ns() - stamp)
        self._compute.append(end - start)
        self._arrival_latency.append(published - arrival)

    # -- diagnostics -----------------------------------------------------------------------------
    @property
    def missed(self) -> int:
        """States answered by no command, plus states missing from gaps in the stamps."""
        return self.unanswered + self._stamps.missing

    def diagnostic_statuses(self) -> list[DiagnosticStatus]:
        """``<node>: loop`` and ``<node>: inputs`` of the window since the previous call.

        The call closes the window. ``loop``: ERROR while active with the state watchdog
        tripped, WARN (active) for no state or missed cycles in the window. ``inputs``: ERROR
        while active with the newest state's links beyond ``joint_position_min/max`` by more
        than the plant's default trip margin (the plant trips there), WARN for rejected states
        or references in the window.
        """
        loop: dict[str, object] = {
            KEY_LIFECYCLE: self.lifecycle_state,
            KEY_RATE: self._stamps.pop_rate(),
            KEY_STATES: self.states,
            KEY_COMMANDS: self.commands,
            KEY_MISSED: self.missed,
            KEY_UNANSWERED: self.unanswered,
            KEY_GAPS: self._stamps.missing,
            KEY_STATE_TIMEOUTS: self._watchdog.trips,
        }
        arrival = summarize(self._arrival_latency.values(), 1e-6)
        compute = summarize(self._compute.values(), 1e-3)
        loop.update({KEY_ARRIVAL.format(k): getattr(arrival, k) for k in ("p50", "p99", "max")})
        if not self.get_parameter("use_sim_time").value:  # stamps are ROS (wall) time
            stamp = summarize(self._stamp_latency.values(), 1e-6)
            loop.update({KEY_STAMP.format(k): getattr(stamp, k) for k in ("p50", "p99", "max")})
        loop.update({KEY_COMPUTE.format(k): getattr(compute, k) for k in ("p50", "p99")})
        for buffer in (self._arrival_latency, self._stamp_latency, self._compute):
            buffer.clear()
        inputs: dict[str, object] = {
            KEY_REFERENCES: self.references,
            KEY_REJECTED: self.rejected,
            KEY_NO_REFERENCE: self.no_reference,
            KEY_INTERPOLATED: self.interpolated,
            KEY_EXTRAPOLATED: self.extrapolated,
            KEY_REPEATED: self._watchdog.out_of_order,
            KEY_STALE: self._watchdog.stale,
            KEY_FUTURE: self._watchdog.future,
            KEY_BEYOND_LIMITS: self.beyond_limits,
            KEY_CLIPPED_MAGNITUDE: self._limiter.clipped_magnitude.tolist(),
            KEY_CLIPPED_RATE: self._limiter.clipped_rate.tolist(),
        }

        self._check_states()
        states, missed, rejected = self._reported
        problems = []
        if not self.active:  # no state is answered: neither silence nor a trip is a problem
            pass
        elif self._watchdog.tripped:
            problems.append(f"no state for more than state_timeout {self._watchdog.timeout:g} s")
        elif self.states == states:
            problems.append("no joint_states")
        if self.missed > missed:
            problems.append(f"{self.missed - missed} missed cycles")
        rejected_now = self.rejected - rejected
        self._reported = (self.states, self.missed, self.rejected)
        if self.active and self._watchdog.tripped:
            level = DiagnosticStatus.ERROR
        else:
            level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        idle = "ok" if self.active else "inactive"
        input_problems = [f"{rejected_now} rejected inputs"] if rejected_now else []
        if self.active and self._beyond is not None:
            input_problems.insert(0, f"measured state beyond the joint limits: {self._beyond}")
            input_level = DiagnosticStatus.ERROR
        else:
            input_level = DiagnosticStatus.WARN if rejected_now else DiagnosticStatus.OK
        return [
            diagnostic_status(self, "loop", level, ", ".join(problems) or idle, loop),
            diagnostic_status(
                self, "inputs", input_level, ", ".join(input_problems) or "ok", inputs
            ),
        ]

    def _check_states(self) -> None:
        """Run the state watchdog on the node clock and log each transition once."""
        if self._watchdog.last_stamp_ns is None:  # no state yet: "no joint_states" says it
            return
        self._watchdog.expired(self.get_clock().now().nanoseconds)
        for event in self._watchdog.pop_events():
            silence = (event.time_ns - event.last_ns) * 1e-9
            if event.kind == TRIPPED:
                self.get_logger().error(
                    f"no state for {silence:.3f} s (state_timeout {self._watchdog.timeout:g} s)"
                )
            else:
                self.get_logger().info(f"states back after {silence:.3f} s")

    def publish_diagnostics(self) -> None:
        """Publish the diagnostics of the window since the previous report."""
        if not self._entities:  # a timer event queued before the cleanup that destroyed them
            return
        msg = DiagnosticArray(status=self.diagnostic_statuses())
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(msg)


def parse_args(args: list[str] | None, kind: str | None) -> str:
    """Answer ``--help`` (exit 0, before ROS starts) and return the controller kind.

    ``args`` is the full command line (program name first; ``sys.argv`` if None). With
    ``kind`` None (``python -m sea_controller.controller_node``) the option ``--controller``
    chooses it.
    """
    kinds = [kind] if kind else sorted(NODE_NAMES)
    parser = argparse.ArgumentParser(
        prog=NODE_NAMES.get(kind, "controller_node"),
        description="SEA arm controller node: one torque_command per joint_states, from the "
        "reference sample of the same stamp; diagnostics about once a second.",
        epilog="\n\n".join(f"{NODE_NAMES[k]} {help_text(parameter_decls(k))}" for k in kinds),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if kind is None:
        parser.add_argument("--controller", choices=sorted(NODE_NAMES), default="dsc")
    options = parser.parse_args(strip_ros_args(parser.prog, args)[1:])
    return kind or options.controller


def _spin(node: ControllerNode) -> None:
    """Run the node's callbacks until SIGINT, SIGTERM or the lifecycle's ``shutdown``.

    After ``shutdown`` the process stays up :data:`~sea_plant.actuator_node.FINALIZED_LINGER_S`
    more, so that the response reaches the manager that asked for it.
    """
    executor = make_executor(node.context)
    executor.add_node(node)
    spin_until_stopped(executor, node.context, done=lambda: node.finalized)
    if node.finalized:
        time.sleep(FINALIZED_LINGER_S)


def main(args: list[str] | None = None, kind: str | None = None) -> int:
    """Run a controller node until SIGINT or SIGTERM; exit code 0, or 2 on a bad parameter.

    Parameters
    ----------
    args : list of str, optional
        Command line with the program name first (default ``sys.argv``), ROS arguments after
        ``--ros-args``.
    kind : str, optional
        "dsc", "bc" or "adaptive"; ``None`` takes it from the ``--controller`` option.
    """
    kind = parse_args(args, kind)
    return run_node(NODE_NAMES[kind], lambda: ControllerNode(kind), _spin, args)


def main_dsc(args: list[str] | None = None) -> int:
    """Entry point of ``dsc_node``."""
    return main(args, "dsc")


def main_bc(args: list[str] | None = None) -> int:
    """Entry point of ``bc_node``."""
    return main(args, "bc")


def main_adaptive(args: list[str] | None = None) -> int:
    """Entry point of ``adaptive_dsc_node``."""
    return main(args, "adaptive")


if __name__ == "__main__":
    sys.exit(main())
