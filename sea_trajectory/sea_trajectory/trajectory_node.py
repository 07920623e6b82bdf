"""Trajectory node: the reference samples of a :class:`~sea_trajectory.Profile`, paced by the plant.

Run it with ``ros2 run sea_trajectory trajectory_node --ros-args --params-file paper.yaml`` or
``python -m sea_trajectory.trajectory_node --ros-args ...``; stop it with SIGINT or SIGTERM
(exit 0). A bad parameter logs one line naming it and exits with code 2.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from sea_plant.cdr import joint_state_stamp_ns
from sea_plant.param_table import without_names
from sea_plant.ros_common import (
    DIAGNOSTICS_PERIOD_S,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    LOOP_PUBLISHER_QOS,
    ThrottledLogger,
    diagnostic_status,
    make_executor,
    period_ns,
    reliable_qos,
    run_node,
    spin_until_stopped,
)
from sea_plant.ros_params import (
    check_known_parameters,
    declare_all,
    declare_names,
    parse_help,
)
from sea_trajectory.schedule import schedule_from_values, trajectory_decls
from sea_trajectory.window import window_due, window_margin_ns
from sea_trajectory.window_cdr import WindowEncoder

NODE_NAME = "trajectory_node"
#: Publisher QoS of ``reference``: the suite's loop QoS.
REFERENCE_QOS = LOOP_PUBLISHER_QOS
#: Subscription QoS of ``joint_states``: RELIABLE like the plant; depth 10, enough for a short
#: stall (every state gets its lookahead sample) yet bounded.
STATE_QOS = reliable_qos(10)


class TrajectoryNode(Node):
    """Publishes the reference of one profile: on the plant's states, windows of samples ahead.

    Topics (relative names):

    - subscribes ``joint_states`` (sensor_msgs/JointState, :data:`STATE_QOS`: RELIABLE,
      KEEP_LAST 10): only ``header.stamp`` is used, it paces the node.
    - publishes ``reference`` (trajectory_msgs/JointTrajectory, :data:`REFERENCE_QOS`, the
      loop QoS :data:`~sea_plant.ros_common.LOOP_PUBLISHER_QOS`), on every
      ``window_stride``-th state (:func:`~sea_trajectory.window.window_due`), stamped ``t``,
      a window of ``window_samples + 1`` points: ``header.stamp`` = ``t``; point ``k`` has
      ``time_from_start`` = ``k sample_period`` and is the sample for ``s = t + k
      sample_period`` (the ROS convention: a point is for ``header.stamp +
      time_from_start``); ``header.frame_id`` = ``frame_id``; ``joint_names`` = the
      parameter ``joint_names`` (default joint1..N); ``positions`` (rad), ``velocities``
      (rad/s), ``accelerations`` (rad/s^2) of the profile at ``tau = s - t0``. Point 0 is the
      sample of the state itself (what a recording compares the state with).
    - service ``start`` (std_srvs/Trigger), only with ``start_on:=trigger``.
    - subscribes ``torque_command`` (std_msgs/Float64MultiArray), only with
      ``start_on:=first_command``: the first message starts the trajectory.
    - publishes ``/diagnostics`` (absolute; diagnostic_msgs/DiagnosticArray,
      ``DIAGNOSTICS_QOS``) every second of wall time, hardware_id ``sea_arm``:
      ``trajectory_node: loop`` (message: waiting for joint_states, waiting for the start, or
      running) with ``states`` (received), ``references`` (windows published), ``rate_hz``
      (states per wall second over the last period), ``started``, ``t0_s`` (the origin, s;
      nan before it); ``trajectory_node: inputs`` with ``older`` (states older than the
      previous, ignored) and ``undecodable``, WARN when either grew in the period.

    Timing: a window on the first state, then whenever the samples published so far reach at
    most ``window_samples - window_stride`` periods past the state (every ``window_stride``-th
    state, default 10: 100 windows a second at 1 kHz); the controller samples the windows at
    the stamps of the states (:class:`sea_trajectory.window.ReferenceTrack`): a window that
    comes late, or is lost, leaves the controller with the samples it needs for another
    ``window_samples - window_stride`` periods. A state with the stamp of the previous one
    (the lockstep plant re-sends its first state until a command comes, and while inactive)
    gets the same window again, for a controller that started after the first one. A
    published sample is never revised: the origin ``t0`` is the stamp of the first state
    (``start_on:=first_state``), or, after a trigger or the first torque command, the time of
    the first sample not yet published then (the first state's if none came yet). Before the
    origin the samples hold ``start_position`` with zero derivatives. With ``repeat`` the
    motion goes back and forth (:class:`~sea_trajectory.schedule.ReferenceSchedule`).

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
        Spacing of a window's samples (the plant's sample period), > 0, a whole number of ns.
    window_samples : int, default 20 (:data:`DEFAULT_WINDOW_SAMPLES`)
        Samples of a window after the state's own, in [1, 1000].
    window_stride : int, default 10 (:data:`DEFAULT_WINDOW_STRIDE`)
        States between two windows, in [1, window_samples].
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
        self.schedule = schedule_from_values(values)
        forward, backward = self.schedule.forward, self.schedule.backward
        self._period_ns = period_ns("sample_period", values["sample_period"])
        n = forward.n_joints
        self._hold = np.zeros((3, n))
        self._hold[0] = forward.q0
        self._names = declare_names(self, n, motors=False)["joint_names"]
        #: Trajectory origin, ns (None: not started).
        self.t0_ns: int | None = None
        self._armed = values["start_on"] == "first_state"
        self._last_state_ns: int | None = None
        #: Counts since the start: states received, windows published, states ignored.
        self.states = self.published = self.older = self.undecodable = 0
        self.throttled = ThrottledLogger(self.get_logger())
        self._reported = (time.monotonic(), 0, 0)  # (wall s, states, ignored) at the report
        self._window = values["window_samples"]
        #: The lead of :func:`window_due`, ns; the time of the last sample published.
        self._margin_ns = window_margin_ns(self._window, values["window_stride"], self._period_ns)
        self._published_end_ns: int | None = None
        # Point k is for header.stamp + k dt. The bytes are written by a WindowEncoder (a
        # twentieth of rclpy's serialization of the message at 21 points).
        self._offsets_ns = np.arange(self._window + 1, dtype=np.int64) * self._period_ns
        self._encoder = WindowEncoder(self._names, self._offsets_ns.tolist(), values["frame_id"])

        self._publisher = self.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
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
        check_known_parameters(self)  # before the summary: a misspelt key is the only line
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
            self.throttled.warning("undecodable", f"undecodable joint_states: {exc}")
            return
        last = self._last_state_ns
        self.states += 1
        if last is not None and t < last:
            self.older += 1
            self.throttled.warning(
                "older", f"joint_states stamp {t} ns older than the previous {last} ns: ignored"
            )
            return
        if last is None and self._armed:
            self.t0_ns = t
        self._last_state_ns = t
        if window_due(t, last, self._published_end_ns, self._margin_ns):
            self._publish(t)

    def _start(self) -> tuple[bool, str]:
        """Arm the origin now: the first sample not yet published (or the first state)."""
        if self._armed:
            return False, "already started"
        self._armed = True
        if self._published_end_ns is None:
            message = "started: the origin is the first state's stamp"
        else:
            self.t0_ns = self._published_end_ns + self._period_ns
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

    def _samples_at(self, times_ns: np.ndarray) -> np.ndarray:
        """Rows position, velocity, acceleration (M, 3, N) of the reference at ``times_ns``.

        One vectorised call for a whole window: a window shares half its samples with the
        previous one, but computing all of them at once costs less than keeping the shared
        ones (in-process, a window's publish took 114 us with a cache of them, 75 without).
        A time gets the same values each time (the same function of it; before a triggered
        start the hold, which the start keeps for the samples already sent).
        """
        rows = np.repeat(self._hold[None], len(times_ns), axis=0)
        if self.t0_ns is not None:
            tau = (np.asarray(times_ns, dtype=np.int64) - self.t0_ns) / 1e9
            started = tau >= 0.0
            if started.any():
                rows[started] = self.schedule.sample_many(tau[started], 2)
        return rows

    def _publish(self, stamp: int) -> None:
        """The window of the state stamped ``stamp`` (ns)."""
        times = stamp + self._offsets_ns
        self._publisher.publish(self._encoder.encode(stamp, self._samples_at(times)))
        self._published_end_ns = int(times[-1])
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
        "Publish the reference trajectory: on each joint_states, the window of samples ahead.",
        trajectory_decls(),
        args,
    )
    return run_node(NODE_NAME, TrajectoryNode, _spin, args)


if __name__ == "__main__":
    sys.exit(main())
