"""Trajectory node: the reference samples of a :class:`~sea_trajectory.Profile`, paced by the plant.

Run it with ``ros2 run sea_trajectory trajectory_node --ros-args --params-file paper.yaml`` or
``python -m sea_trajectory.trajectory_node --ros-args ...``; stop it with SIGINT or SIGTERM
(exit 0). A bad parameter logs one line naming it and exits with code 2.
"""

from __future__ import annotations

import inspect
import math
import sys
import time
from array import array

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sea_plant.ros_params import (
    DIAGNOSTICS_PERIOD_S,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    LOOP_PUBLISHER_QOS,
    ParamDecl,
    declare_all,
    declare_names,
    diagnostic_status,
    frame_id_decl,
    joint_range_decls,
    joint_state_stamp_ns,
    make_executor,
    name_decls,
    parse_help,
    period_ns,
    reliable_qos,
    run_node,
    spin_until_stopped,
    stamp_msg,
    without_names,
)
from sea_plant.safety import JointRange
from sea_plant.validation import ParameterError
from sea_trajectory.profiles import (
    PAPER_Q0_RAD,
    PAPER_QF_RAD,
    PROFILE_KINDS,
    Profile,
    TrapezoidalProfile,
    make_profile,
)

NODE_NAME = "trajectory_node"
START_ON = ("first_state", "first_command", "trigger")
#: Profile kinds timed by t_accel, t_cruise, t_decel; the others (polynomials) by duration.
LSPB_KINDS = ("lspb", "2-1-2")
#: Default duration of the polynomial profiles, s: the length of the default LSPB (2 + 1 + 2).
DEFAULT_DURATION_S = 5.0

#: Publisher QoS of ``reference``, the suite's loop QoS: RELIABLE, KEEP_LAST 1000, VOLATILE.
REFERENCE_QOS = LOOP_PUBLISHER_QOS
#: Subscription QoS of ``joint_states``: RELIABLE like the plant; depth 10, enough for a short
#: stall (every state gets its lookahead sample) yet bounded.
STATE_QOS = reliable_qos(10)

# Error names of make_profile -> the node's parameter names.
_RENAMED = {"kind": "profile", "q0": "start_position", "qf": "goal_position"}


def trajectory_decls() -> list[ParamDecl]:
    """The trajectory node's parameters (LSPB timing defaults: :class:`TrapezoidalProfile`'s)."""
    lspb = inspect.signature(TrapezoidalProfile).parameters
    return [
        ParamDecl(
            "profile",
            "lspb",
            "reference profile: lspb (= 2-1-2, the paper's), quintic, septic or nonic",
            choices=PROFILE_KINDS,
        ),
        ParamDecl("start_position", list(PAPER_Q0_RAD), "q0, start joint angles, rad"),
        ParamDecl("goal_position", list(PAPER_QF_RAD), "qf, goal joint angles, rad"),
        # The timing ranges are the profile classes' own (make_profile checks them).
        ParamDecl("t_accel", lspb["t_accel"].default, "lspb: constant-acceleration blend, s, > 0"),
        ParamDecl("t_cruise", lspb["t_cruise"].default, "lspb: constant-velocity part, s, >= 0"),
        ParamDecl("t_decel", lspb["t_decel"].default, "lspb: constant-deceleration blend, s, > 0"),
        ParamDecl("duration", DEFAULT_DURATION_S, "quintic, septic, nonic: motion time, s, > 0"),
        ParamDecl("t_start", 0.0, "start of the motion after the trajectory origin, s", 0.0),
        ParamDecl(
            "start_on",
            "first_state",
            "trajectory origin: the stamp of the first joint_states; or the first sample after "
            "the first torque_command (the controller is running: no reference runs away from "
            "a braked arm in real time); or after a call of the std_srvs/Trigger service 'start'",
            choices=START_ON,
        ),
        ParamDecl(
            "repeat", False, "go back and forth between start and goal, hold_time at each end"
        ),
        ParamDecl("hold_time", 1.0, "repeat: time at rest at each end of a motion, s", 0.0),
        ParamDecl(
            "sample_period",
            1e-3,
            "lookahead, s: on a state stamped t the sample for t + this is published (the "
            "plant's sample period)",
            0.0,
            None,
            True,
        ),
        *joint_range_decls(),
        *name_decls(motors=False),
        frame_id_decl("reference"),
    ]


def build_profile(values: dict[str, object], q0: object, qf: object) -> Profile:
    """The profile of the node's parameter values from ``q0`` to ``qf`` (rad).

    Raises
    ------
    ParameterError
        From :func:`make_profile`, renamed to the node's parameter names.
    """
    kind = values["profile"]
    keys = ("t_accel", "t_cruise", "t_decel") if kind in LSPB_KINDS else ("duration",)
    timing = {k: values[k] for k in (*keys, "t_start")}
    try:
        return make_profile(kind, q0, qf, **timing)
    except ParameterError as exc:
        base, bracket, index = exc.name.partition("[")
        name = _RENAMED.get(base, base) + bracket + index
        raise ParameterError(name, exc.value, exc.allowed) from None


class ReferenceSchedule:
    """The reference at trajectory time ``tau`` (s since the origin), with optional repeat.

    Without ``backward`` it is ``forward`` itself. With it, cycle ``i`` (``tau`` in
    ``[i P, (i + 1) P)``, ``P = forward.t_end + hold_time``) is ``forward`` for even ``i``
    and ``backward`` for odd ``i``, sampled at ``tau - i P``: the motion restarts after its
    end plus ``hold_time``, going back and forth. The profiles hold their end points, so the
    reference is continuous across cycles when ``backward`` goes from ``forward.qf`` to
    ``forward.q0`` with the same timing.

    Parameters
    ----------
    forward : Profile
        The profile of the first cycle.
    backward : Profile, optional
        The profile of the odd cycles; no repeat if None.
    hold_time : float
        Rest at the end of each cycle, s, >= 0.
    """

    def __init__(
        self, forward: Profile, backward: Profile | None = None, hold_time: float = 0.0
    ) -> None:
        self.forward = forward
        self.backward = backward
        #: Length of a cycle, s (inf without repeat).
        self.period = math.inf if backward is None else forward.t_end + hold_time

    def sample(self, tau: float, order: int = 2) -> np.ndarray:
        """Rows position (rad), velocity (rad/s), ... up to ``order``, shape (order + 1, N)."""
        if tau < self.period:  # also before the origin: the first profile holds q0
            return self.forward.sample(tau, order)
        cycle = math.floor(tau / self.period)
        profile = self.forward if cycle % 2 == 0 else self.backward
        return profile.sample(tau - cycle * self.period, order)


class TrajectoryNode(Node):
    """Publishes the reference of one profile, one sample per plant state, one period ahead.

    Topics (relative names):

    - subscribes ``joint_states`` (sensor_msgs/JointState, :data:`STATE_QOS`: RELIABLE,
      KEEP_LAST 10): only ``header.stamp`` is used, it paces the node.
    - publishes ``reference`` (trajectory_msgs/JointTrajectory, :data:`REFERENCE_QOS`:
      RELIABLE, KEEP_LAST 100, VOLATILE), one point: ``header.stamp`` = the time ``s`` the
      sample is for; ``header.frame_id`` = ``frame_id``; ``joint_names`` = the parameter
      ``joint_names`` (default joint1..N); ``positions`` (rad), ``velocities``
      (rad/s), ``accelerations`` (rad/s^2) of the profile at ``tau = s - t0``;
      ``time_from_start`` = ``s - t0``.
    - service ``start`` (std_srvs/Trigger), only with ``start_on:=trigger``.
    - subscribes ``torque_command`` (std_msgs/Float64MultiArray), only with
      ``start_on:=first_command``: the first message starts the trajectory.
    - publishes ``/diagnostics`` (absolute; diagnostic_msgs/DiagnosticArray,
      ``DIAGNOSTICS_QOS``) every second of wall time, hardware_id ``sea_arm``:
      ``trajectory_node: loop`` (message: waiting for joint_states, waiting for the start, or
      running) with ``states`` (received), ``references`` (published), ``rate_hz`` (states
      per wall second over the last period), ``started``, ``t0_s`` (the origin, s; nan
      before it); ``trajectory_node: inputs`` with ``older`` (states older than the previous,
      ignored) and ``undecodable``, WARN when either grew in the period.

    Timing: on a state stamped ``t`` the node publishes the sample for ``t + sample_period``;
    on the very first state also the one for ``t`` (before it); a state with the stamp of the
    previous one (the lockstep plant re-sends its first state until a command comes) gets
    both again, identical. The origin ``t0`` is the stamp of the first state
    (``start_on:=first_state``), or, after a trigger or the first torque command, the stamp
    of the first sample not yet published then (the first state's if none came yet). Before
    the origin the samples hold ``start_position`` with zero derivatives and
    ``time_from_start`` 0. With ``repeat`` the
    motion goes back and forth (:class:`ReferenceSchedule`).

    Parameters (ROS, all read-only)
    -------------------------------
    profile : string, default "lspb"
        One of :data:`~sea_trajectory.PROFILE_KINDS` ("2-1-2" is "lspb").
    start_position, goal_position : float list, rad, default [0, 0], [2.4, 2.6] (the paper's)
        q0 and qf, one per joint, same length.
    t_accel, t_cruise, t_decel : float, s, default 2.0, 1.0, 2.0
        lspb timing (> 0, >= 0, > 0).
    duration : float, s, default 5.0
        Motion time of the polynomial profiles (> 0).
    t_start : float, s, default 0.0
        Start of the motion after the origin, >= 0.
    start_on : string, default "first_state"
        "first_state", "first_command" or "trigger".
    repeat : bool, default false
        Back and forth, start -> goal -> start ...
    hold_time : float, s, default 1.0
        With repeat, rest at each end, >= 0.
    sample_period : float, s, default 0.001
        Lookahead (the plant's sample period), > 0, a whole number of ns.
    joint_position_min, joint_position_max : float lists, rad, default [-pi], [pi]
        Joint range, one value for every joint or one per joint (the controller's
        parameters of the same names): a start or goal position outside it stops the node at
        start (exit 2 naming ``goal_position[i]``).
    joint_names : string list, default joint1..N
        The reference's ``joint_names``: N, unique, non-empty (the plant's and controller's).
    frame_id : string, default ""
        ``header.frame_id`` of ``reference``.
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_all(self, without_names(trajectory_decls()))
        forward = build_profile(values, values["start_position"], values["goal_position"])
        # The profiles move monotonically from start to goal: the ends bound every sample.
        joints = JointRange(
            values["joint_position_min"], values["joint_position_max"], forward.n_joints
        )
        joints.check("start_position", forward.q0)
        joints.check("goal_position", forward.qf)
        backward = (
            build_profile(values, values["goal_position"], values["start_position"])
            if values["repeat"]
            else None
        )
        self.schedule = ReferenceSchedule(forward, backward, values["hold_time"])
        self._period_ns = period_ns("sample_period", values["sample_period"])
        n = forward.n_joints
        self._hold = np.zeros((3, n))
        self._hold[0] = forward.q0
        self._names = declare_names(self, n, motors=False)["joint_names"]
        #: Trajectory origin, ns (None: not started).
        self.t0_ns: int | None = None
        self._armed = values["start_on"] == "first_state"
        self._last_state_ns: int | None = None
        #: Counts since the start: states received, references published, states ignored.
        self.states = self.published = self.older = self.undecodable = 0
        self._reported = (time.monotonic(), 0, 0)  # (wall s, states, ignored) at the report

        self._publisher = self.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
        # Pre-built: each publish only sets the stamp and the point's values.
        self._msg = JointTrajectory(joint_names=self._names, points=[JointTrajectoryPoint()])
        self._msg.header.frame_id = values["frame_id"]
        # Raw: only the stamp is read (12 bytes), not the whole state deserialized.
        self.create_subscription(JointState, "joint_states", self._on_state, STATE_QOS, raw=True)
        if values["start_on"] == "trigger":
            self.create_service(Trigger, "start", self._on_trigger)
        self._command_sub = None
        if values["start_on"] == "first_command":
            self._command_sub = self.create_subscription(
                Float64MultiArray, "torque_command", self._on_first_command, STATE_QOS
            )
        self._diagnostics = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS
        )
        # Wall-clock timer: the reports go on in lockstep even while sim time stands still.
        self.create_timer(
            DIAGNOSTICS_PERIOD_S,
            self.publish_diagnostics,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self.get_logger().info(
            f"{values['profile']} from {forward.q0.tolist()} to {forward.qf.tolist()} rad, "
            f"motion {forward.t_start:g} to {forward.t_end:g} s after the origin"
            + (f", repeated every {self.schedule.period:g} s" if backward else "")
            + f", starting on {values['start_on'].replace('_', ' ')}"
        )

    def _on_state(self, data: bytes) -> None:
        try:
            t = joint_state_stamp_ns(data)
        except ValueError as exc:
            self.undecodable += 1
            self.get_logger().warn(f"undecodable joint_states: {exc}", throttle_duration_sec=1.0)
            return
        last = self._last_state_ns
        self.states += 1
        if last is not None and t < last:
            self.older += 1
            self.get_logger().warn(
                f"joint_states stamp {t} ns older than the previous {last} ns: ignored",
                throttle_duration_sec=1.0,
            )
            return
        if last is None and self._armed:
            self.t0_ns = t
        if last is None or t == last:
            self._publish(t)
        self._last_state_ns = t
        self._publish(t + self._period_ns)

    def _start(self) -> tuple[bool, str]:
        """Arm the origin now: the first sample not yet published (or the first state)."""
        if self._armed:
            return False, "already started"
        self._armed = True
        if self._last_state_ns is None:
            message = "started: the origin is the first state's stamp"
        else:
            self.t0_ns = self._last_state_ns + 2 * self._period_ns
            message = f"started: origin t0 = {self.t0_ns} ns"
        self.get_logger().info(message)
        return True, message

    def _on_trigger(
        self, _request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        response.success, response.message = self._start()
        return response

    def _on_first_command(self, _msg: Float64MultiArray) -> None:
        self._start()
        self.destroy_subscription(self._command_sub)

    def _publish(self, stamp: int) -> None:
        if self.t0_ns is None or stamp < self.t0_ns:
            sample, since = self._hold, 0
        else:
            since = stamp - self.t0_ns
            sample = self.schedule.sample(since / 1e9)
        sec, nanosec = divmod(since, 1_000_000_000)
        msg = self._msg
        point = msg.points[0]
        # array('d') fields skip rclpy's per-element type checks of a list.
        point.positions = array("d", sample[0].tobytes())
        point.velocities = array("d", sample[1].tobytes())
        point.accelerations = array("d", sample[2].tobytes())
        point.time_from_start = Duration(sec=sec, nanosec=nanosec)
        msg.header.stamp = stamp_msg(stamp)
        self._publisher.publish(msg)
        self.published += 1

    def diagnostic_statuses(self) -> list[DiagnosticStatus]:
        """``<node>: loop`` and ``<node>: inputs`` since the previous call (which it closes)."""
        now = time.monotonic()
        last_time, last_states, last_ignored = self._reported
        ignored = self.older + self.undecodable
        self._reported = (now, self.states, ignored)
        rate = (self.states - last_states) / (now - last_time) if now > last_time else 0.0
        if self._last_state_ns is None:
            doing = "waiting for joint_states"
        elif self.t0_ns is None:
            doing = "waiting for the start"
        else:
            doing = "running"
        loop = {
            "states": self.states,
            "references": self.published,
            "rate_hz": round(rate, 1),
            "started": self.t0_ns is not None,
            "t0_s": math.nan if self.t0_ns is None else self.t0_ns * 1e-9,
        }
        fresh = ignored - last_ignored
        inputs = {"older": self.older, "undecodable": self.undecodable}
        return [
            diagnostic_status(self, "loop", DiagnosticStatus.OK, doing, loop),
            diagnostic_status(
                self,
                "inputs",
                DiagnosticStatus.WARN if fresh else DiagnosticStatus.OK,
                f"{fresh} joint_states ignored" if fresh else "ok",
                inputs,
            ),
        ]

    def publish_diagnostics(self) -> None:
        """Publish the diagnostics of the period since the previous report."""
        msg = DiagnosticArray(status=self.diagnostic_statuses())
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(msg)


def _spin(node: Node) -> None:
    executor = make_executor()
    executor.add_node(node)
    spin_until_stopped(executor, node.context)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``trajectory_node``: parse ``--help``, then run the node until stopped."""
    parse_help(
        NODE_NAME,
        "Publish the reference trajectory, one sample per joint_states, one period ahead.",
        trajectory_decls(),
        args,
    )
    return run_node(NODE_NAME, TrajectoryNode, _spin, args)


if __name__ == "__main__":
    sys.exit(main())
