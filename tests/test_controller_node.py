"""The controller nodes as real processes: exact torques in a closed loop, gain changes, bad input.

Each ROS test talks to a ``python -m sea_controller.controller_node --controller <kind>``
subprocess from an in-process test node (its own rclpy Context, its own ROS domain) that plays
the plant (a ZohIntegrator on the test side, stamps ``k dt`` without sim time) and the
trajectory node. Timeouts only bound hangs; no assertion is on timing.
"""

from __future__ import annotations

import copy
import re
import signal
import sys
import time
from contextlib import ExitStack

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from ros_helpers import (
    NodeProcess,
    assert_exits_naming_parameter,
    node_processes,
    rclpy_context,
    ros_domain,
    ros_env,
    spin_until,
    wait_connected,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sea_controller import make_controller
from sea_controller.backstepping import FilterState
from sea_controller.controller_node import (
    COMMAND_QOS,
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
    NODE_NAMES,
    InputError,
    NameIndex,
    carry_over_state,
    gain_names,
    parameter_decls,
    warmed_up,
)
from sea_plant import SeaModel, SeaParams, ZohIntegrator
from sea_plant.ros_common import stamp_msg
from sea_plant.safety import TorqueLimiter
from sea_trajectory import make_profile
from sea_trajectory.window import EXACT, EXTRAPOLATED, INTERPOLATED, ReferenceTrack

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

MODULE = "sea_controller.controller_node"
KINDS = ("dsc", "bc")
DT_NS = 1_000_000
DT = DT_NS * 1e-9
# The test plant's stamps are k dt, not the node's clock, and its torques go beyond any motor's:
# the limits and the state age check are out of the way unless a test sets them.
NO_LIMITS = {"torque_limit": 1e9, "torque_rate_limit": 1e15, "state_timeout": 1e12}
# Bounds on hangs (s), not timing requirements.
START_TIMEOUT_S = 60.0
STEP_TIMEOUT_S = 20.0
EXIT_TIMEOUT_S = 60.0


# -- the test side of the loop -----------------------------------------------------------------
class LoopDriver:
    """Plant and trajectory for a controller node: states, references, commands, parameters."""

    def __init__(self, context, kind: str, process: NodeProcess) -> None:
        self.kind = kind
        self.process = process
        self.n = 2
        self.node = rclpy.create_node("controller_test_driver", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.state_pub = self.node.create_publisher(JointState, "joint_states", COMMAND_QOS)
        self.reference_pub = self.node.create_publisher(JointTrajectory, "reference", COMMAND_QOS)
        self.commands: list[Float64MultiArray] = []
        self.diagnostics: list[dict[str, str]] = []
        self.levels: list[bytes] = []
        self._command_sub = self.node.create_subscription(
            Float64MultiArray, "torque_command", self.commands.append, COMMAND_QOS
        )
        self.estimates: list[Float64MultiArray] = []
        self._estimates_sub = self.node.create_subscription(
            Float64MultiArray, "estimates", self.estimates.append, COMMAND_QOS
        )
        self._diagnostics_sub = self.node.create_subscription(
            DiagnosticArray, "diagnostics", self._on_diagnostics, 10
        )
        name = NODE_NAMES[kind]
        self.set_client = self.node.create_client(SetParameters, f"/{name}/set_parameters")
        self.get_client = self.node.create_client(GetParameters, f"/{name}/get_parameters")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        # The controller's statuses (loop, inputs) as one: their keys differ; the worst level.
        name = NODE_NAMES[self.kind]
        assert [s.name for s in msg.status] == [f"{name}: loop", f"{name}: inputs"]
        assert all(s.hardware_id == "sea_arm" for s in msg.status)
        self.levels.append(max(msg.status, key=lambda s: s.level[0]).level)
        self.diagnostics.append({kv.key: kv.value for s in msg.status for kv in s.values})

    def wait(self, predicate, timeout: float = STEP_TIMEOUT_S) -> None:
        """Spin until ``predicate()``; fail at once if the controller process exits."""
        done = spin_until(self.executor, lambda: predicate() or not self.process.running, timeout)
        assert self.process.running, self.process.output()
        assert done, f"timed out after {timeout} s\n{self.process.output()}"

    def wait_ready(self) -> None:
        """Until every topic is matched on both sides and the parameter services are up."""
        topics = [self.state_pub, self.reference_pub, self._command_sub, self._diagnostics_sub]
        connected = wait_connected(
            self.node,
            self.executor,
            f"/{NODE_NAMES[self.kind]}",
            topics,
            START_TIMEOUT_S,
            alive=lambda: self.process.running,
        )
        assert connected, self.process.output()
        self.wait(lambda: self.set_client.service_is_ready() and self.get_client.service_is_ready())

    def last_diagnostic(self, key: str) -> str | None:
        return self.diagnostics[-1].get(key) if self.diagnostics else None

    def send_state(self, stamp: int, x: np.ndarray, order: np.ndarray | None = None, **fields):
        """Publish ``x = [q, q', theta, theta']`` at ``stamp`` (ns), names in ``order``."""
        n = self.n
        names = np.array([f"joint{i + 1}" for i in range(n)] + [f"motor{i + 1}" for i in range(n)])
        position = np.concatenate([x[:n], x[2 * n : 3 * n]])
        velocity = np.concatenate([x[n : 2 * n], x[3 * n :]])
        order = np.arange(2 * n) if order is None else order
        msg = JointState(
            name=names[order].tolist(),
            position=position[order].tolist(),
            velocity=velocity[order].tolist(),
            effort=[0.0] * (2 * n),
        )
        for key, value in fields.items():
            setattr(msg, key, value)
        msg.header.stamp = stamp_msg(stamp)
        self.state_pub.publish(msg)

    def send_reference(self, stamp: int, reference: np.ndarray, **fields) -> None:
        """Publish rows pos, vel, acc of ``reference`` for ``stamp`` (ns), a one-point window."""
        self.send_window(stamp, [0], [reference], **fields)

    def send_window(self, stamp: int, offsets: list[int], references: list, **fields) -> None:
        """Publish a window: ``references[k]`` (rows pos, vel, acc) for ``stamp + offsets[k]``."""
        points = [
            JointTrajectoryPoint(
                positions=reference[0].tolist(),
                velocities=reference[1].tolist(),
                accelerations=reference[2].tolist(),
                time_from_start=DurationMsg(sec=offset // 10**9, nanosec=offset % 10**9),
            )
            for offset, reference in zip(offsets, references, strict=True)
        ]
        msg = JointTrajectory(joint_names=[f"joint{i + 1}" for i in range(self.n)], points=points)
        for key, value in fields.items():
            setattr(msg.points[0] if hasattr(points[0], key) else msg, key, value)
        msg.header.stamp = stamp_msg(stamp)
        self.reference_pub.publish(msg)

    def next_command(self, count: int) -> np.ndarray:
        """The command number ``count`` (0-based), once it arrived."""
        self.wait(lambda: len(self.commands) > count)
        msg = self.commands[count]
        assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [("motors", 2, 2)]
        return np.array(msg.data)

    def set_parameter(self, name: str, value: object):
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]
        )
        future = self.set_client.call_async(request)
        self.wait(future.done)
        (result,) = future.result().results
        return result

    def get_parameter(self, name: str) -> object:
        future = self.get_client.call_async(GetParameters.Request(names=[name]))
        self.wait(future.done)
        (value,) = future.result().values
        return parameter_value_to_python(value)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def ros_arguments(params: dict[str, object]) -> list[str]:
    args = []
    for name, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


@pytest.fixture
def start_controller(node_processes):
    """``start(kind, **params) -> LoopDriver`` of a running, connected controller node."""
    with ExitStack() as stack:

        def start(kind: str, **params: object) -> LoopDriver:
            argv = [sys.executable, "-m", MODULE, "--controller", kind, "--ros-args"]
            params = {**NO_LIMITS, **params}
            process = node_processes.start_argv(argv + ros_arguments(params), name=NODE_NAMES[kind])
            context = stack.enter_context(rclpy_context())
            driver = LoopDriver(context, kind, process)
            stack.callback(driver.close)
            driver.wait_ready()
            return driver

        yield start


class ClosedLoop:
    """The offline side: plant integration, reference samples, in-process expected torques."""

    def __init__(self, kind: str, rng: np.random.Generator, gains: dict | None = None) -> None:
        self.plant = SeaModel(SeaParams())
        self.integrator = ZohIntegrator(self.plant.dynamics, DT)
        q0 = rng.uniform(-0.5, 0.5, 2)
        self.profile = make_profile(
            "lspb",
            q0,
            q0 + rng.choice([-1.0, 1.0], 2) * rng.uniform(0.3, 1.0, 2),
            t_accel=0.08,
            t_cruise=0.05,
            t_decel=0.08,
        )
        self.x = self.plant.held_state(q0)
        self.kind = kind
        self.controller = make_controller(kind, SeaParams(), gains or {}, DT)

    def reference(self, stamp: int) -> np.ndarray:
        """Rows pos, vel, acc of the profile and zero jerk and snap, as the node builds them."""
        reference = np.zeros((5, 2))
        reference[:3] = self.profile.sample(stamp * 1e-9)[:3]
        return reference

    def expected(self, stamp: int, x: np.ndarray) -> np.ndarray:
        return self.controller.step(stamp * 1e-9, x, self.reference(stamp))

    def set_gains(self, gains: dict) -> None:
        new = make_controller(self.kind, SeaParams(), gains, DT)
        carry_over_state(self.controller, new)
        self.controller = new

    def run(self, driver: LoopDriver, steps: range, rng: np.random.Generator) -> None:
        """Lockstep over ``steps``: each torque received equals the in-process one to 1e-9.

        The reference comes before or after the state at random (held sample or waiting), and
        the joint_states names come in a new random order every 25 steps.
        """
        order = np.arange(4)
        for k in steps:
            stamp = k * DT_NS
            if k % 25 == 0:
                order = rng.permutation(4)
            count = len(driver.commands)
            if rng.random() < 0.5:
                driver.send_reference(stamp, self.reference(stamp))
                driver.send_state(stamp, self.x, order)
            else:
                driver.send_state(stamp, self.x, order)
                driver.send_reference(stamp, self.reference(stamp))
            u = driver.next_command(count)
            np.testing.assert_allclose(u, self.expected(stamp, self.x), rtol=0, atol=1e-9)
            self.x = self.integrator.step(self.x, u)


# -- end to end ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_closed_loop_torques_equal_the_in_process_controller(start_controller, kind, rng):
    driver = start_controller(kind, wait_for_reference=True)
    loop = ClosedLoop(kind, rng)
    loop.run(driver, range(300), rng)
    # The node's torques took the arm to the goal (the profile ends at 0.21 s), one per state.
    start, goal = loop.profile.sample(0.0)[0], loop.profile.sample(0.3)[0]
    assert np.all(np.abs(loop.x[:2] - goal) < 0.01 * np.abs(goal - start))
    assert len(driver.commands) == 300
    driver.wait(lambda: driver.last_diagnostic(KEY_COMMANDS) == "300")
    assert driver.last_diagnostic(KEY_MISSED) == "0"
    assert driver.process.stop(signal.SIGTERM) == 0, driver.process.output()


@pytest.mark.parametrize("kind", KINDS)
def test_gain_change_applies_at_once_and_invalid_is_refused(start_controller, kind, rng):
    driver = start_controller(kind, wait_for_reference=True)
    loop = ClosedLoop(kind, rng)
    loop.run(driver, range(0, 60), rng)

    c1 = float(rng.uniform(100.0, 150.0))
    result = driver.set_parameter("c1", c1)
    assert result.successful, result.reason
    loop.set_gains({"c1": c1})
    loop.run(driver, range(60, 120), rng)

    refused = [("c1", -1.0), ("c1", 0.0), ("robust", "abs")]
    if kind == "dsc":
        refused.append(("tau1", 0.0005))  # below the control period
    for name, value in refused:
        result = driver.set_parameter(name, value)
        assert not result.successful, (name, value)
        assert name in result.reason
    assert driver.get_parameter("c1") == c1
    loop.run(driver, range(120, 180), rng)  # still the accepted gains
    assert driver.set_parameter("control_period", 0.002).successful is False  # read-only


def test_bad_inputs_publish_nothing_and_the_node_goes_on(start_controller, rng):
    driver = start_controller("dsc", wait_for_reference=True, diagnostics_period=0.05)
    loop = ClosedLoop("dsc", rng)
    loop.run(driver, range(0, 10), rng)
    bad_states = [
        {"name": ["joint1", "joint2", "motor1", "motorX"]},
        {"name": ["joint1", "joint1", "motor1", "motor2"]},
        {"velocity": [float("nan"), 0.0, 0.0, 0.0]},
        {"position": [0.0, 0.0, 0.0]},
        {"velocity": []},
    ]
    bad_references = [
        {"joint_names": ["joint1", "jointX"]},
        {"positions": [float("inf"), 0.0]},
        {"velocities": [0.0]},
        {"accelerations": [0.0, 0.0, 0.0]},
        {"points": []},
    ]
    count = len(driver.commands)
    rejected = 0

    def wait_rejected() -> None:
        driver.wait(lambda: driver.last_diagnostic(KEY_REJECTED) == str(rejected))

    # A bad state, with the good reference of its stamp held: rejected, nothing published.
    for k, fields in enumerate(bad_states, start=10):
        driver.send_reference(k * DT_NS, loop.reference(k * DT_NS))
        driver.send_state(k * DT_NS, loop.x, **fields)
        rejected += 1
        wait_rejected()
    # Bad references for a state that waits for its sample: rejected, the state still waits.
    stamp = 15 * DT_NS
    driver.send_state(stamp, loop.x)
    for fields in bad_references:
        driver.send_reference(stamp, loop.reference(stamp), **fields)
        rejected += 1
        wait_rejected()
    # A window whose point times do not increase.
    driver.send_window(stamp, [0, 0], [loop.reference(stamp)] * 2)
    rejected += 1
    wait_rejected()
    assert len(driver.commands) == count
    # The good sample answers the waiting state, then the loop goes on.
    driver.send_reference(stamp, loop.reference(stamp))
    u = driver.next_command(count)
    np.testing.assert_allclose(u, loop.expected(stamp, loop.x), rtol=0, atol=1e-9)
    loop.x = loop.integrator.step(loop.x, u)
    loop.run(driver, range(16, 26), rng)
    driver.wait(lambda: driver.last_diagnostic(KEY_COMMANDS) == str(count + 11))
    assert driver.last_diagnostic(KEY_REJECTED) == str(len(bad_states) + len(bad_references) + 1)
    assert driver.last_diagnostic(KEY_STATES) == "26"
    output = driver.process.output()
    assert "rejected joint_states" in output and "rejected reference" in output


def test_references_outside_the_joint_range_are_rejected(start_controller, rng):
    """A reference beyond joint_position_min/max: logged, counted, no command from it."""
    loop = ClosedLoop("dsc", rng)
    ends = np.array([loop.profile.q0, loop.profile.qf])
    q_min, q_max = ends.min(axis=0) - 0.01, ends.max(axis=0) + 0.01  # the motion stays within
    driver = start_controller(
        "dsc",
        wait_for_reference=True,
        diagnostics_period=0.05,
        joint_position_min=q_min.tolist(),
        joint_position_max=q_max.tolist(),
    )
    loop.run(driver, range(0, 5), rng)
    count = len(driver.commands)
    stamp = 5 * DT_NS
    driver.send_state(stamp, loop.x)
    outside = []
    for joint in range(2):
        for bound, beyond in ((q_min, -1e-6), (q_max, 1e-6)):
            reference = loop.reference(stamp).copy()
            reference[0, joint] = bound[joint] + beyond
            outside.append(reference)
    for i, reference in enumerate(outside, start=1):
        driver.send_reference(stamp, reference)
        driver.wait(lambda i=i: driver.last_diagnostic(KEY_REJECTED) == str(i))
    assert len(driver.commands) == count  # the state still waits: nothing from a bad one
    # At the bounds exactly: accepted, and it answers the waiting state.
    at_bound = loop.reference(stamp).copy()
    at_bound[0] = np.where(rng.random(2) < 0.5, q_min, q_max)
    driver.send_reference(stamp, at_bound)
    u = driver.next_command(count)
    np.testing.assert_allclose(u, loop.controller.step(stamp * 1e-9, loop.x, at_bound), atol=1e-9)
    assert driver.last_diagnostic(KEY_REJECTED) == str(len(outside))
    assert "outside" in driver.process.output() and "joint_position_min/max" in (
        driver.process.output()
    )


def test_realtime_mode_samples_the_held_window_at_the_state_stamp(start_controller, rng):
    """Never a sample for another instant: the window's own, interpolated, else extrapolated."""
    driver = start_controller("dsc", diagnostics_period=0.05, max_extrapolation=0.0025)
    loop = ClosedLoop("dsc", rng)

    def wait_count(key: str, value: int) -> None:
        driver.wait(lambda: driver.last_diagnostic(key) == str(value))

    driver.send_state(0, loop.x)  # no reference yet: no command
    wait_count(KEY_STATES, 1)
    assert driver.last_diagnostic(KEY_NO_REFERENCE) == "1"
    # One window for 1..3 ms and a point at 5 ms; then no more windows: state 4 lies between
    # held samples (interpolated), 6 and 7 past the last (extrapolated up to 2.5 ms), 8 beyond.
    offsets = [0, DT_NS, 2 * DT_NS, 4 * DT_NS]
    window = [loop.reference((1 + k) * DT_NS) for k in (0, 1, 2, 4)]
    driver.send_window(DT_NS, offsets, window)
    wait_count(KEY_REFERENCES, 1)
    track = ReferenceTrack(2, max_extrapolation=0.0025)
    track.add(DT_NS + np.array(offsets), np.array([r[:3] for r in window]))
    hows = []
    for k in range(1, 8):
        count = len(driver.commands)
        driver.send_state(k * DT_NS, loop.x)
        sample = track.sample(k * DT_NS)
        hows.append(sample.how)
        expected = loop.controller.step(k * DT_NS * 1e-9, loop.x, sample.rows)
        np.testing.assert_allclose(driver.next_command(count), expected, rtol=0, atol=1e-9)
        loop.x = loop.integrator.step(loop.x, expected)
    assert hows == [EXACT, EXACT, EXACT, INTERPOLATED, EXACT, EXTRAPOLATED, EXTRAPOLATED]
    driver.send_state(8 * DT_NS, loop.x)  # 3 ms past the last sample: no command
    wait_count(KEY_NO_REFERENCE, 2)
    assert driver.last_diagnostic(KEY_INTERPOLATED) == "1"
    assert driver.last_diagnostic(KEY_EXTRAPOLATED) == "2"
    assert len(driver.commands) == 7


def test_a_measured_state_beyond_the_joint_limits_is_an_error_while_it_lasts(start_controller, rng):
    """Links beyond joint_position_min/max plus the plant's trip margin (0.5 rad): ERROR."""
    driver = start_controller(
        "dsc",
        wait_for_reference=True,
        diagnostics_period=0.05,
        joint_position_min=[-1.0],
        joint_position_max=[1.0],
    )
    loop = ClosedLoop("dsc", rng)
    loop.x[:2] = [0.2, -0.3]
    beyond = loop.x.copy()
    beyond[1] = -1.6  # link 2, 0.6 rad beyond the range
    for k, x in enumerate([loop.x, beyond, beyond, loop.x]):
        count = len(driver.commands)
        driver.send_reference(k * DT_NS, loop.reference(k * DT_NS))
        driver.send_state(k * DT_NS, x)
        driver.next_command(count)  # still commanded: the plant does the tripping
        # The first report after this state: its counts and its level.
        driver.wait(lambda k=k: driver.last_diagnostic(KEY_STATES) == str(k + 1))
        assert driver.last_diagnostic(KEY_BEYOND_LIMITS) == str(min(k, 2))
        assert (driver.levels[-1] == DiagnosticStatus.ERROR) == (k in (1, 2)), k
    assert driver.process.output().count("beyond the joint limits") == 1  # logged once


def test_a_future_stamped_state_is_rejected_and_blocks_nothing(start_controller, rng):
    """A state an hour ahead, valid or not, is ignored; normal states go on being answered."""
    # ROS clock: stamps are wall time; 1 s either way of the arrival is accepted.
    driver = start_controller("dsc", diagnostics_period=0.05, state_timeout=1.0)
    loop = ClosedLoop("dsc", rng)
    now = time.time_ns()
    driver.send_window(now, [k * DT_NS for k in range(100)], [loop.reference(0)] * 100)
    driver.wait(lambda: driver.last_diagnostic(KEY_REFERENCES) == "1")
    hour = 3600 * 10**9
    driver.send_state(now + hour, loop.x)  # valid, but from the future
    driver.wait(lambda: driver.last_diagnostic(KEY_FUTURE) == "1")  # states: KEEP_LAST 1
    bad = loop.x.copy()
    bad[0] = np.nan
    driver.send_state(now + 3 * 10**9, bad)  # rejected, and from the future
    driver.wait(lambda: driver.last_diagnostic(KEY_FUTURE) == "2")
    count = len(driver.commands)
    driver.send_state(now + DT_NS, loop.x)
    driver.next_command(count)
    driver.wait(lambda: driver.last_diagnostic(KEY_STATES) == "1")


@pytest.mark.parametrize("use_sim_time", [False, True])
def test_diagnostics_report_rate_latency_misses_and_compute_time(
    start_controller, rng, use_sim_time
):
    driver = start_controller(
        "bc", wait_for_reference=True, diagnostics_period=0.05, use_sim_time=use_sim_time
    )
    loop = ClosedLoop("bc", rng)
    loop.run(driver, range(0, 50), rng)
    # A gap of 3 states, a state superseded before its reference came, a repeated stamp.
    loop.run(driver, range(53, 60), rng)
    driver.send_state(60 * DT_NS, loop.x)
    driver.wait(lambda: driver.last_diagnostic(KEY_STATES) == "58")
    driver.send_state(60 * DT_NS, loop.x)
    driver.wait(lambda: driver.last_diagnostic(KEY_REPEATED) == "1")
    loop.run(driver, range(61, 100), rng)
    driver.wait(lambda: driver.last_diagnostic(KEY_COMMANDS) == "96")

    last = driver.diagnostics[-1]
    assert last[KEY_STATES] == "97"
    assert last[KEY_GAPS] == "3"
    assert last[KEY_UNANSWERED] == "1"
    assert last[KEY_MISSED] == "4"
    assert last[KEY_REJECTED] == "0"
    stats = [KEY_ARRIVAL.format(p) for p in ("p50", "p99", "max")]
    stats += [KEY_COMPUTE.format(p) for p in ("p50", "p99")]
    stamp_keys = [KEY_STAMP.format(p) for p in ("p50", "p99", "max")]
    for key in [KEY_RATE, *stats]:
        assert key in last
    # Stamp -> publish only on the ROS clock, where stamps are wall-clock time.
    assert all((key in last) != use_sim_time for key in stamp_keys)
    # The rate of the 1 ms stamps, lower in the window with the gap.
    previous_gaps = "0"
    for d in driver.diagnostics:
        if d[KEY_RATE] != "nan":
            rate = float(d[KEY_RATE])
            if d[KEY_GAPS] == previous_gaps:
                np.testing.assert_allclose(rate, 1000.0, rtol=1e-9)
            else:
                assert rate < 1000.0
        previous_gaps = d[KEY_GAPS]
    with_commands = [d for d in driver.diagnostics if d[stats[0]] != "nan"]
    for d in with_commands:
        p50, p99, top = (float(d[KEY_ARRIVAL.format(p)]) for p in ("p50", "p99", "max"))
        assert 0.0 < p50 <= p99 <= top
        assert 0.0 < float(d[KEY_COMPUTE.format("p50")]) <= float(d[KEY_COMPUTE.format("p99")])
    # WARN exactly for the windows with no state, or a new miss or rejection.
    previous = {KEY_STATES: "0", KEY_MISSED: "0", KEY_REJECTED: "0"}
    for d, level in zip(driver.diagnostics, driver.levels, strict=True):
        problem = d[KEY_STATES] == previous[KEY_STATES] or any(
            int(d[key]) > int(previous[key]) for key in (KEY_MISSED, KEY_REJECTED)
        )
        assert level == (DiagnosticStatus.WARN if problem else DiagnosticStatus.OK), d
        previous = d
    assert DiagnosticStatus.OK in driver.levels and DiagnosticStatus.WARN in driver.levels


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    ("param", "name"),
    [
        ("c1:=-5.0", "c1"),
        ("nominal.spring_stiffness:=[0.0, 30.0]", "nominal.spring_stiffness[0]"),
        ("nominal.link_mass:=[1.0, 2.0, 3.0]", "nominal.link_mass"),
        ("nominal.link_com:=[0.3, 0.1]", "nominal.link_com[0]"),
        ("robust:=abs", "robust"),
        ("control_period:=0.0", "control_period"),
        ("joint_position_max:=[-4.0]", "joint_position_max[0]"),
        ("joint_position_min:=[0.0, 0.0, 0.0]", "joint_position_min"),
    ],
)
def test_bad_parameter_exits_2_naming_it(node_processes, kind, param, name):
    process = node_processes.start_argv(
        [sys.executable, "-m", MODULE, "--controller", kind, "--ros-args", "-p", param],
        name=NODE_NAMES[kind],
    )
    assert_exits_naming_parameter(process, name, EXIT_TIMEOUT_S)


def test_tau_below_the_period_exits_2(node_processes):
    process = node_processes.start_argv(
        [sys.executable, "-m", MODULE, "--ros-args", "-p", "tau1:=0.0005"], name="dsc_node"
    )
    assert process.popen.wait(timeout=EXIT_TIMEOUT_S) == 2, process.output()
    assert "invalid parameter 'tau1': 0.0005" in process.output()


@pytest.mark.parametrize("kind", KINDS)
def test_help_exits_0_without_ros_and_lists_parameters(node_processes, kind):
    # An invalid domain id makes rclpy.init fail: --help must answer before it.
    code = f"import sys; from {MODULE} import main_{kind}; sys.exit(main_{kind}())"
    process = node_processes.start_argv(
        [sys.executable, "-c", code, "--help"], name="help", env={"ROS_DOMAIN_ID": "none"}
    )
    assert process.popen.wait(timeout=EXIT_TIMEOUT_S) == 0, process.output()
    usage = process.stdout_path.read_text()
    assert usage.startswith(f"usage: {NODE_NAMES[kind]}")
    for decl in parameter_decls(kind):
        assert decl.name in usage
    assert ("tau1" in usage) == (kind == "dsc")


# -- the node's pure pieces ----------------------------------------------------------------------
def test_parameters_cover_the_nominal_model_and_the_kinds_gains():
    for kind in KINDS:
        names = {d.name for d in parameter_decls(kind)}
        assert {f"nominal.{k}" for k in SeaParams().to_dict()} <= names
        assert {"c1", "c2", "c3", "c4", "robust", "control_period"} <= names
        assert {"tau1", "tau2", "tau3"} <= names if kind == "dsc" else not names & {"tau1"}
        defaults = {d.name: d.default for d in parameter_decls(kind)}
        assert [defaults[f"nominal.{k}"] for k in SeaParams().to_dict()] == list(
            SeaParams().to_dict().values()
        )


def test_name_index_maps_any_order_and_names_what_is_missing(rng):
    wanted = ["joint1", "joint2", "motor1", "motor2"]
    index = NameIndex(wanted)
    for _ in range(10):
        names = list(rng.permutation(wanted + ["gripper"]))
        np.testing.assert_array_equal(np.array(names)[index(names)], wanted)
    with pytest.raises(InputError, match="motor2"):
        index(["joint1", "joint2", "motor1"])
    with pytest.raises(InputError, match="duplicate"):
        index(wanted + ["joint1"])


@pytest.mark.parametrize("kind", ["dsc", "adaptive"])
@pytest.mark.parametrize("start", [0, 1, 20])
def test_carried_over_state_continues_as_if_nothing_changed(rng, start, kind):
    # DSC filters; for the adaptive controller also its estimates, identifier and gains.
    loop = ClosedLoop(kind, rng)
    continuing, x, differs = loop.controller, loop.x, False
    for k in range(40):
        stamp, reference = k * DT_NS, loop.reference(k * DT_NS)
        if k == start:
            swapped = make_controller(kind, SeaParams(), {}, DT)
            carry_over_state(continuing, swapped)
            restarted = make_controller(kind, SeaParams(), {}, DT)
        u = continuing.step(stamp * 1e-9, x, reference)
        if k >= start:
            np.testing.assert_array_equal(swapped.step(stamp * 1e-9, x, reference), u)
            differs |= not np.allclose(restarted.step(stamp * 1e-9, x, reference), u)
        x = loop.integrator.step(x, u)
    # Without the carry-over the filters would restart: a visible change (but at k = 0).
    assert differs == (start > 0)


@pytest.mark.parametrize("kind", [*KINDS, "adaptive"])
def test_warmed_up_controller_steps_as_a_fresh_one(rng, kind):
    """The warm-up steps leave no trace: the same torques as a controller never stepped."""
    loop = ClosedLoop(kind, rng)
    warm_x = loop.x + rng.normal(scale=0.1, size=loop.x.shape)  # any state will do
    warm = warmed_up(make_controller(kind, SeaParams(), {}, DT), warm_x, np.zeros((5, 2)))
    fresh, x = make_controller(kind, SeaParams(), {}, DT), loop.x
    for k in range(30):
        stamp, reference = k * DT_NS, loop.reference(k * DT_NS)
        u = fresh.step(stamp * 1e-9, x, reference)
        np.testing.assert_array_equal(warm.step(stamp * 1e-9, x, reference), u)
        x = loop.integrator.step(x, u)


def test_adaptive_node_publishes_the_in_process_estimates(start_controller, rng):
    driver = start_controller("adaptive", wait_for_reference=True)
    loop = ClosedLoop("adaptive", rng)
    names = loop.controller.estimate_names
    for k in range(60):
        stamp = k * DT_NS
        count = len(driver.commands)
        driver.send_reference(stamp, loop.reference(stamp))
        driver.send_state(stamp, loop.x)
        u = driver.next_command(count)
        np.testing.assert_allclose(u, loop.expected(stamp, loop.x), rtol=0, atol=1e-9)
        driver.wait(lambda count=count: len(driver.estimates) > count)
        msg = driver.estimates[count]
        assert [(d.label, d.size) for d in msg.layout.dim] == [("parameters", len(names))]
        np.testing.assert_allclose(msg.data, loop.controller.estimates, rtol=1e-12, atol=0)
        loop.x = loop.integrator.step(loop.x, u)
    # The estimates moved from the nominal model: the comparison saw the adaptation.
    nominal = make_controller("adaptive", SeaParams(), {}, DT).estimates
    assert not np.allclose(loop.controller.estimates, nominal, rtol=1e-9, atol=0)
    assert ", ".join(names) in driver.process.output()


def test_commands_beyond_the_limits_are_clipped_and_counted(start_controller, rng):
    limit, rate_limit = float(rng.uniform(0.5, 2.0)), float(rng.uniform(50.0, 200.0))
    driver = start_controller(
        "dsc",
        wait_for_reference=True,
        diagnostics_period=0.05,
        torque_limit=limit,
        torque_rate_limit=rate_limit,
    )
    loop = ClosedLoop("dsc", rng)
    limiter = TorqueLimiter(limit, rate_limit, DT, n=2)
    steps = 80
    for k in range(steps):
        stamp = k * DT_NS
        count = len(driver.commands)
        driver.send_reference(stamp, loop.reference(stamp))
        driver.send_state(stamp, loop.x)
        u = driver.next_command(count)
        requested = loop.expected(stamp, loop.x)
        np.testing.assert_allclose(u, limiter.apply(requested), rtol=0, atol=1e-9)
        assert np.all(np.abs(u) <= limit)
        loop.x = loop.integrator.step(loop.x, u)
    assert limiter.clipped_magnitude.sum() + limiter.clipped_rate.sum() > 0
    driver.wait(lambda: driver.last_diagnostic(KEY_COMMANDS) == str(steps))
    assert driver.last_diagnostic(KEY_CLIPPED_MAGNITUDE) == str(limiter.clipped_magnitude.tolist())
    assert driver.last_diagnostic(KEY_CLIPPED_RATE) == str(limiter.clipped_rate.tolist())


def test_stale_and_out_of_order_states_are_ignored(start_controller, rng):
    # Stamps on the node's clock (ROS time, no sim time): their age on arrival is checked.
    # state_timeout of 10 s: a state 60 s old is stale, a fresh one is far from it.
    driver = start_controller("bc", diagnostics_period=0.05, state_timeout=10.0)
    loop = ClosedLoop("bc", rng)

    def send(stamp: int) -> None:
        driver.send_reference(stamp, loop.reference(0))
        driver.send_state(stamp, loop.x)

    def wait_count(key: str, value: int) -> None:
        driver.wait(lambda: driver.last_diagnostic(key) == str(value))

    send(time.time_ns() - 60_000_000_000)  # stale: ignored, no command
    wait_count(KEY_STALE, 1)
    fresh = time.time_ns()
    send(fresh)  # accepted
    driver.next_command(0)
    # A repeat, an older stamp; one at a time (the node keeps only the newest state queued).
    for repeated, old in enumerate((fresh, fresh - int(rng.integers(1, 10**6))), start=1):
        send(old)
        wait_count(KEY_REPEATED, repeated)
    send(fresh + DT_NS)  # accepted
    driver.next_command(1)
    wait_count(KEY_COMMANDS, 2)
    assert len(driver.commands) == 2
    assert driver.last_diagnostic(KEY_STATES) == "2"
    assert driver.last_diagnostic(KEY_STALE) == "1"


def test_restarted_controller_starts_from_the_measured_state(
    start_controller, rng, record_property
):
    """Bumpless restart: a controller killed mid-motion, a new one takes over the same loop.

    The test is the plant (lockstep, exact integration, no limiter: the controllers' limits
    off too, so nothing masks a spike). The new controller's filters start one lag behind
    their inputs for the measured state (the default ``filter_start`` "lagged"): its torques
    equal an in-process fresh controller's; its first step obeys the triangle inequality over
    the old controller's own next step and the reset's change ``|u_fresh(x_K) - u_old(x_K)|``;
    it is smaller than the run's largest step, than a restart at the paper's ``Fi = Fib``
    ("input", which drops the feedforward) and than one with the filters at zero (a
    controller that did not start from the measured state).
    """
    loop = ClosedLoop("dsc", rng)
    first = start_controller("dsc", wait_for_reference=True)
    restart = 100  # mid-motion: the cruise of the 0.21 s profile
    loop.run(first, range(restart), rng)
    old = [np.array(m.data) for m in first.commands]
    first.process.kill()
    # What the old controller would have sent next, and a cold controller (filters at zero).
    stamp, x = restart * DT_NS, loop.x
    continued = copy.deepcopy(loop.controller).step(stamp * 1e-9, x, loop.reference(stamp))
    cold = make_controller("dsc", SeaParams(), {}, DT)
    cold.step(stamp * 1e-9, x, loop.reference(stamp))  # starts its filters ...
    zero = np.zeros_like(cold.state.outputs)  # ... then sets them to zero
    cold.state = FilterState.from_arrays(zero, cold.state.inputs, cold.state.t)
    cold_u = cold.step(stamp * 1e-9 + DT, x, loop.reference(stamp))
    at_input = make_controller("dsc", SeaParams(), {"filter_start": "input"}, DT)
    input_u = at_input.step(stamp * 1e-9, x, loop.reference(stamp))
    loop.controller = make_controller("dsc", SeaParams(), {}, DT)  # the new node's replica
    second = start_controller("dsc", wait_for_reference=True)
    loop.run(second, range(restart, restart + 50), rng)  # 50 ms after the first new command
    new = [np.array(m.data) for m in second.commands]

    normal = np.abs(np.diff(old, axis=0)).max()
    entry = np.abs(new[0] - old[-1]).max()
    after = np.abs(np.diff(new, axis=0)).max()
    reset = np.abs(new[0] - continued).max()
    entry_input = np.abs(input_u - old[-1]).max()
    assert entry <= np.abs(continued - old[-1]).max() + reset + 1e-9
    assert entry < normal
    assert entry < entry_input < np.abs(cold_u - old[-1]).max()
    for key, value in (("normal", normal), ("entry", entry), ("after", after), ("reset", reset)):
        record_property(f"restart_step_{key}_nm", float(value))
    print(
        f"restart: largest step normal {normal:.3g} N m, at the restart {entry:.3g} N m "
        f"(reset term {reset:.3g}), in the 50 ms after {after:.3g} N m; at the paper's "
        f"start {entry_input:.3g} N m, cold start {np.abs(cold_u - old[-1]).max():.3g} N m"
    )


def test_state_watchdog_reports_error_without_states_and_recovers(start_controller, rng):
    """States stop: ERROR in the diagnostics, no command, one log line; states return: OK."""
    timeout = 0.2  # s, well above the test's own pace between two states
    driver = start_controller("dsc", diagnostics_period=0.05, state_timeout=timeout)
    loop = ClosedLoop("dsc", rng)

    def feed(states: int) -> None:
        for _ in range(states):
            count = len(driver.commands)
            stamp = time.time_ns()  # on the node's clock (ROS time): fresh
            driver.send_reference(stamp, loop.reference(0))
            driver.send_state(stamp, loop.x)
            driver.next_command(count)

    def reports_since(start: int) -> list[bytes]:
        return driver.levels[start:]

    feed(20)
    driver.wait(lambda: driver.last_diagnostic(KEY_COMMANDS) == "20")
    assert DiagnosticStatus.ERROR not in reports_since(0)
    # Silence: the first report after state_timeout is ERROR, and so is every later one.
    commands, silent_from = len(driver.commands), len(driver.levels)
    driver.wait(lambda: DiagnosticStatus.ERROR in reports_since(silent_from))
    tripped_at = silent_from + reports_since(silent_from).index(DiagnosticStatus.ERROR)
    driver.wait(lambda: len(driver.levels) >= tripped_at + 5)
    assert set(reports_since(tripped_at)) == {DiagnosticStatus.ERROR}
    assert driver.diagnostics[-1][KEY_STATE_TIMEOUTS] == "1"
    assert len(driver.commands) == commands  # nothing published without a state
    output = driver.process.output()
    (line,) = [line for line in output.splitlines() if "no state for" in line]
    silence = float(re.search(r"no state for ([0-9.]+) s", line).group(1))
    # Reported only after state_timeout without a state (the code's test is strict, > 0.2 s;
    # the line rounds to 1 ms, so a silence of 0.2004 s reads 0.200: >= is the same claim).
    assert silence >= timeout
    # States return: commands again, the level leaves ERROR, one info line.
    feed(5)
    back_from = len(driver.levels)
    driver.wait(lambda: len(driver.levels) > back_from)
    assert DiagnosticStatus.ERROR not in reports_since(back_from)
    assert driver.last_diagnostic(KEY_STATE_TIMEOUTS) == "1"
    # One line per transition: trip and recovery alternate (a later silence, after the
    # last state sent, may add a trip).
    events = [
        "tripped" if "no state for" in line else "recovered"
        for line in driver.process.output().splitlines()
        if "no state for" in line or "states back after" in line
    ]
    assert events[:2] == ["tripped", "recovered"]
    assert all(a != b for a, b in zip(events, events[1:], strict=False))


def test_gain_change_keeps_the_estimates_and_restarts_the_gains_only_with_a_new_prior(rng):
    loop = ClosedLoop("adaptive", rng)
    old, x = loop.controller, loop.x
    for k in range(30):
        u = old.step(k * DT, x, loop.reference(k * DT_NS))
        x = loop.integrator.step(x, u)
    nominal = make_controller("adaptive", SeaParams(), {}, DT).estimates
    assert not np.array_equal(old.estimates, nominal)  # they adapted
    bound = float(rng.uniform(1e-9, 1e-8))  # a box narrower than their travel
    for gains, same_prior in [({"c1": 150.0}, True), ({"adapt_gain": 0.3}, False)]:
        new = make_controller("adaptive", SeaParams(), gains, DT)
        carry_over_state(old, new)
        np.testing.assert_array_equal(new.estimates, old.estimates)
        carried_P, old_P = new.state.adaptation.P, old.state.adaptation.P
        for carried, fresh, kept in zip(carried_P, new.prior, old_P, strict=True):
            np.testing.assert_array_equal(carried, kept if same_prior else fresh)
    narrow = make_controller("adaptive", SeaParams(), {"adapt_bound": bound}, DT)
    carry_over_state(old, narrow)
    lo, hi = narrow.estimate_bounds
    np.testing.assert_array_equal(narrow.estimates, np.clip(old.estimates, lo, hi))
    assert not np.array_equal(narrow.estimates, old.estimates)


@pytest.mark.parametrize("kind", sorted(NODE_NAMES))
def test_sea_sim_knows_every_node_setting_that_is_not_a_gain(kind):
    """`sea sim` reads the same YAML controller sections: it must tell settings from gains."""
    from sea_bringup_scripts.config import split_controller_params
    from sea_controller.node_params import SETTING_NAMES

    names = [d.name for d in parameter_decls(kind)]
    settings = {n for n in names if not n.startswith("nominal.") and n not in gain_names(kind)}
    assert settings <= set(SETTING_NAMES)
    # A section that sets every setting (to its default) has no gains for sea sim.
    decls = parameter_decls(kind)
    section = {d.name: d.default for d in decls if d.name in settings}
    assert split_controller_params(section)[1] == {}
