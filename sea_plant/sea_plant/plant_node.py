"""Plant node: the SEA arm (:class:`~sea_plant.SeaModel`) simulated at 1 kHz over ROS 2.

Run it with ``ros2 run sea_plant plant_node --ros-args --params-file paper.yaml -p
mode:=lockstep`` or ``python -m sea_plant.plant_node --ros-args ...``; stop it with SIGINT or
SIGTERM (exit 0). A bad parameter logs one line naming it and exits with code 2.

A managed (lifecycle) node: it configures and activates itself at start unless started with
``-p autostart:=false``, then waits in ``unconfigured`` for a manager's transitions
(``<node>/change_state``); torque is applied only while ``active``. The ROS side it shares
with the driver skeleton (``sea_plant.driver``) is :mod:`sea_plant.actuator_node`.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.executors import Executor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from sea_plant.actuator_node import (
    COMMAND_QOS,
    HOLD_POLL_PERIOD_S,
    LOOP_QOS,
    ActuatorNode,
)
from sea_plant.faults import CommandFaults
from sea_plant.model import SeaModel
from sea_plant.node_params import MODE_DECL, fault_decls, plant_decls, sim_decls
from sea_plant.params import PHYSICS_DECLS, params_from_values
from sea_plant.ros_common import (
    DIAGNOSTICS_QOS,
    make_executor,
    reliable_qos,
    run_node,
    spin_until_stopped,
    stamp_msg,
)
from sea_plant.ros_params import declare_all, on_parameter_change, parse_help
from sea_plant.urdf import robot_description
from sea_plant.validation import check_vector

# The QoS of the node's topics, importable from here as before the shared base existed.
__all__ = [
    "CLOCK_QOS",
    "COMMAND_QOS",
    "DESCRIPTION_QOS",
    "DIAGNOSTICS_QOS",
    "LOOP_QOS",
    "PlantNode",
    "main",
]

NODE_NAME = "plant_node"

#: /clock (lockstep only): every tick must reach the sim-time nodes, hence RELIABLE, depth 100.
CLOCK_QOS = reliable_qos(100)
#: robot_description: published once, kept for late joiners (TRANSIENT_LOCAL, RELIABLE,
#: KEEP_LAST 1), the QoS robot_state_publisher gives the topic on Jazzy.
DESCRIPTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Lockstep: period (wall s) at which the held state is published again until the next
#: command arrives, so that nodes started after the plant still get a first state.
HOLD_RESEND_PERIOD_S = 0.5
#: Lockstep: wait (wall s) after the first matched subscription before ``t_0`` is published,
#: for the other subscribers' processes to be discovered; and the longest wait for the
#: subscriptions the ROS graph shows to match.
HOLD_SETTLE_S = 0.25
HOLD_MATCH_TIMEOUT_S = 1.0


class PlantNode(ActuatorNode):
    """Simulates the SEA arm with its true parameters and publishes its state at 1/dt.

    A managed (lifecycle) node (:mod:`sea_plant.actuator_node`): with ``autostart`` (default)
    it configures and activates itself at start; torque is only ever applied while ``active``.
    While ``inactive`` (and before the first valid command after each activation) the arm's
    holding brake is engaged: no motor torque, links and motors locked where they are
    (:meth:`~sea_plant.SeaModel.at_rest`: positions kept, velocities zero), time going on.

    Topics (relative names; made at configure, destroyed at cleanup, all plain publishers: the
    state and the reports stay readable while inactive):

    - publishes ``joint_states`` (sensor_msgs/JointState, QoS :data:`LOOP_QOS`, the loop QoS
      :data:`~sea_plant.ros_common.LOOP_PUBLISHER_QOS`) once per step from the first
      activation on, in ``active`` and ``inactive``: ``header.stamp`` = plant time ``t_k`` (sim time
      ``k dt`` in lockstep, ROS time of the first step + ``k dt`` in realtime);
      ``name`` = ``joint_names``, ``motor_names`` (default joint1..N, motor1..N);
      ``header.frame_id`` = ``frame_id``; ``position`` = [q, theta] (rad); ``velocity`` =
      [q', theta'] (rad/s); ``effort`` = [K (theta - q) (N m, spring torque on each link),
      u (N m, torque applied on each motor over the step that ended at this state: the latest
      valid command, or the safe torque, after the limits; 0 while braked)].
    - subscribes ``torque_command`` (std_msgs/Float64MultiArray, :data:`COMMAND_QOS`:
      RELIABLE, KEEP_LAST 10): N motor torques, N m. A command of another length or with a
      non-finite value is rejected (:func:`~sea_plant.safety.validate_command`; logged at most
      once per second, counted); the last valid command stays applied. A command received
      while not active is ignored (counted as ``ignored``; lockstep: no step).
    - publishes ``robot_description`` (std_msgs/String, :data:`DESCRIPTION_QOS`: TRANSIENT_LOCAL,
      RELIABLE, depth 1) once, at construction, kept in every lifecycle state: the URDF of the
      arm (:func:`~sea_plant.urdf.robot_description`: its physics, ``joint_names``,
      ``motor_names``, ``torque_limit``), what robot_state_publisher reads.
    - publishes ``/clock`` (rosgraph_msgs/Clock, :data:`CLOCK_QOS`) in lockstep, just before
      each joint_states, with the same time.
    - publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, :data:`DIAGNOSTICS_QOS`)
      every second: the statuses ``plant_node: loop`` and ``plant_node: inputs`` of
      :class:`~sea_plant.actuator_node.ActuatorNode` (``dropped``: commands dropped by the
      fault injection; ``commanders``, ``commander_faults``, ``interlocked``,
      ``joint_limit_trips``, ``tripped``); ``inputs`` WARN while the watchdog is tripped, ERROR
      while several commanders are refused and while tripped by a joint limit; ``loop`` ERROR
      at a stall (published at once on each change).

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

    - ``realtime``: a loop on absolute wall-clock deadlines ``t_0 + k dt`` (``t_0``: the first
      activation, once ``min_subscribers`` subscriptions matched), servicing the executor
      (so the lifecycle services) between them; at each deadline
      ``t_k`` (k >= 1) it integrates ``x_{k-1} -> x_k`` with the latest command held over the
      period (zero-order hold), then publishes ``x_k``. The command computed from ``x_{k-1}``
      normally arrives within the period, so it is the one applied, as in lockstep and
      ``sea sim`` (the computing delay, a fraction of a period, is neglected as there); a
      command that arrives after ``t_k`` counts as a missed cycle and the previous one is
      held one more period. A late tick is caught up at once, so the stamps have no gap; a
      loop more than ``command_timeout`` late (it fell behind: a stopped or starved process)
      engages the brake and skips the missed periods, so the next stamp is the present
      (logged, ERROR, ``stalls`` in the statistics; docs/safety.md).
      The plant measures the state-to-command latency: from publishing a state to receiving
      the next command (commands carry no stamp; they are paired by order, the first command
      after a state answering it). The diagnostics report it, and ``stats_output`` names a
      JSON file that gets the statistics of the whole run at the stop.
    - ``lockstep``: publishes /clock and joint_states for ``t_k``, waits for one command,
      integrates dt with it, publishes ``t_{k+1} = t_k + dt``, ... Every command received
      advances exactly one step (a rejected one with the last valid command). ``t_0`` is
      published once the joint_states subscriptions of the graph have matched, and re-sent
      every :data:`HOLD_RESEND_PERIOD_S` s until the first command, for nodes that start
      later (a controller must answer each stamp once). Nothing steps unless active: ``t_0``
      is first published after the first activation; while inactive the current state is
      re-sent every :data:`HOLD_RESEND_PERIOD_S` s (motor effort 0), and after a
      re-activation it is re-sent until the next command.

    After each configure the arm is held at ``initial_position`` (``held_state(q0)``) until
    the first valid command.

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
    joint_position_min, joint_position_max : float list, rad, default [-pi], [pi], settable
        Joint range (one value for every joint, or one per joint); with
        ``joint_position_margin`` (rad, default 0.5, settable) the trip range: a link beyond
        it trips the node (brake, ERROR, commands refused) until re-activated. At run time
        only within the trip range set at start.
    allow_multiple_commanders : bool, default false, settable at run time
        False: while more than one publisher is matched on torque_command, the safe torque
        and every command refused (ERROR); true: all applied (WARN), for a hand-over.
    autostart : bool, default true
        Configure and activate at start; false: wait in ``unconfigured`` for a manager.
    joint_names, motor_names : string lists, default joint1..N, motor1..N
        The names in ``joint_states``: N each, unique, non-empty (a driver's own, e.g. its
        URDF's).
    frame_id : string, default ""
        ``header.frame_id`` of ``joint_states``.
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
        self.model = SeaModel(params_from_values(declare_all(self, list(PHYSICS_DECLS.values()))))
        n = self.model.n
        sim = declare_all(self, [*sim_decls(n), MODE_DECL])
        self._q0 = check_vector("initial_position", sim["initial_position"], n)
        self._declare_actuator(n, sim["mode"])
        #: The URDF of the simulated arm (sea_plant.urdf), as ``sea urdf`` writes it.
        self.robot_description = robot_description(
            self.model.params, self._gate.limiter.limit, self.names[:n], self.names[n:]
        )
        # Made at construction and kept in every lifecycle state: the arm's description does
        # not change with it, and robot_state_publisher may start at any time.
        self._description_pub = self.create_publisher(String, "robot_description", DESCRIPTION_QOS)
        self._description_pub.publish(String(data=self.robot_description))
        faults = declare_all(self, fault_decls())
        self._gate.faults = CommandFaults(
            faults["command_delay"], faults["command_drop_probability"], faults["fault_seed"]
        )
        on_parameter_change(self, fault_decls(), self._set_faults)
        # The compiled RK4 step that `sea sim` (simulation.simulate) integrates with: lockstep
        # gives the offline numbers, and a step costs ~20 us instead of ~200 us.
        self._integrator = self.model.integrator(self.dt, sim["substeps"])
        self._x = self.model.held_state(self._q0)
        # The first call compiles the step (~10-50 ms): done now, not in the 1 kHz loop, where
        # it made the first tick after the first command late by tens of periods.
        self._integrator.step(self._x, np.zeros(n))
        self._clock_pub = None
        self._hold_timer = None
        self._held_published: float | None = None  # monotonic time of the last hold publish
        self._first_match: float | None = None  # monotonic time of the first matched subscriber
        self._summary = (
            f"{self.mode}, {n} joints, dt = {self.dt:g} s, {sim['substeps']} RK4 substep(s), "
            f"held at q0 = {self._q0.tolist()} rad until the first command"
        )

    # -- lifecycle: the simulated arm ------------------------------------------------------------
    def _configure_device(self) -> None:
        """A new run: the arm held at ``q0``; /clock in lockstep."""
        self._x = self.model.held_state(self._q0)
        self._held_published = self._first_match = None
        if self.mode == "lockstep":
            self._clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)

    def _cleanup_device(self) -> None:
        self._stop_hold()
        if self._clock_pub is not None:
            self.destroy_publisher(self._clock_pub)
            self._clock_pub = None

    def _on_activated(self) -> None:
        self._start_hold()

    def _on_deactivated(self) -> None:
        """The brake locks the arm where it is; lockstep: the state keeps being re-sent."""
        self._brake_device()
        self._start_hold()

    def _brake_device(self) -> None:
        self._x = self.model.at_rest(self._x)

    def _start_hold(self) -> None:
        """Lockstep: publish (or re-send) the current state until the next applied command."""
        if self.mode == "lockstep" and self._hold_timer is None:
            self._hold_timer = self.create_timer(HOLD_POLL_PERIOD_S, self._hold)

    def _stop_hold(self) -> None:
        if self._hold_timer is not None:
            self.destroy_timer(self._hold_timer)
            self._hold_timer = None

    # -- loop ----------------------------------------------------------------------------------
    def spin(self, executor: Executor) -> None:
        """Run the node in ``executor`` until stopped, the context shuts down, or ``shutdown``."""
        executor.add_node(self)
        self._log_start()
        self._autostart()
        if self.mode == "lockstep":
            spin_until_stopped(executor, self.context, lambda: self.finalized)
            self._linger(executor)
        else:
            self._spin_realtime(executor)

    def _start_tick(self) -> None:
        self._publish_state()

    def _tick(self) -> None:
        self._advance()
        self._publish_state()

    def _hold(self) -> None:
        """Lockstep, until the next command: publish ``t_k``, again every 0.5 s.

        A state published before a subscription matched is lost to it, so the first publish
        waits until ``min_subscribers`` (at least one) joint_states subscriptions matched,
        then, with ``min_subscribers`` 0, :data:`HOLD_SETTLE_S` more (the other processes are
        discovered within about that time); and, at most :data:`HOLD_MATCH_TIMEOUT_S`, until
        every joint_states subscription of the ROS graph has matched and a torque_command
        publisher has matched the plant's subscription (one that never matches, e.g. with
        incompatible QoS, does not block the start). Each side of a match is made by its own
        process: a controller whose first command reached the plant before the plant matched
        it would lose it, and the run would stall (the plant re-sends ``t_k``, a controller
        answers each stamp once).
        """
        if self._hold_timer is None:  # an event queued before the cleanup that destroyed it
            return
        now = time.monotonic()
        if self._held_published is None:
            matched = self._state_pub.get_subscription_count()
            if matched < max(self.min_subscribers, 1):
                return
            if self._first_match is None:
                self._first_match = now
            waited = now - self._first_match
            known = self.count_subscribers(self._state_pub.topic_name)
            commander = self._command_sub.get_publisher_count() > 0
            incomplete = matched < known or not commander
            if (self.min_subscribers == 0 and waited < HOLD_SETTLE_S) or (
                incomplete and waited < HOLD_MATCH_TIMEOUT_S
            ):
                return
        elif now - self._held_published < HOLD_RESEND_PERIOD_S:
            return
        self._held_published = now
        self._publish_state()

    def _advance(self) -> None:
        """Integrate one sample period with the applied torque held (the brake: no motion).

        The applied torque is the latest valid command, or the safe torque when the watchdog
        tripped, then limited (magnitude, rate); while braked no torque is applied and the
        arm does not move.
        """
        applied = self._applied_torque()
        if not self._gate.braked:
            self._x = self._integrator.step(self._x, applied)
        self.steps += 1

    # -- callbacks -----------------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        super()._on_command(data)
        if self.mode == "lockstep" and self._gate.active:
            self._stop_hold()
            self._advance()
            self._publish_state()

    def _set_faults(self, values: dict[str, object]) -> None:
        faults = self._gate.faults
        faults.configure(values.get("command_delay"), values.get("command_drop_probability"))
        self.get_logger().info(
            f"fault injection: command_delay {faults.delay_ns * 1e-9:g} s, "
            f"command_drop_probability {faults.drop_probability:g}"
        )

    def _publish_state(self) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp_msg(self._now_ns())))
        q, qd, theta, thetad = self.model.split(self._x)
        spring = self.model.spring_torque(self._x)
        self._publish_joint_state(q, qd, theta, thetad, spring, self._gate.applied)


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
