"""The trajectory node as a real process, fed fake joint_states from an in-process test node.

On every ``window_stride``-th state the node publishes a window: the profile's samples at
``s - t0`` for ``s`` the state's stamp and the ``window_samples`` periods after it, so that
after every state the samples published reach ``window_samples - window_stride`` periods
past it, also across gaps in the stamps; a sample, once published, is never revised;
``repeat`` alternates the motion; ``start_on:=trigger`` starts on the ``start`` service.
The schedule behind ``repeat`` is also checked directly, without ROS.
"""

from __future__ import annotations

import math
import signal
import sys

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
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
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from sea_plant.plant_node import LOOP_QOS
from sea_plant.ros_common import stamp_msg, stamp_ns
from sea_trajectory import make_profile
from sea_trajectory.schedule import ReferenceSchedule, trajectory_decls
from sea_trajectory.window import DEFAULT_WINDOW_SAMPLES, DEFAULT_WINDOW_STRIDE

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

MODULE = "sea_trajectory.trajectory_node"
DT_NS = 1_000_000
# Bound on hangs (s), not a timing requirement.
TIMEOUT_S = 60.0


class FakePlant:
    """Publishes joint_states with chosen stamps and collects the node's reference samples.

    It expects the windows of the schedule's contract, stated here on its own: a window on
    the first state, on a state re-sent with the previous stamp, and on a state the samples
    published so far reach at most ``window - stride`` periods past (none on the others).
    """

    def __init__(
        self,
        context,
        process: NodeProcess,
        window: int = DEFAULT_WINDOW_SAMPLES,
        stride: int = DEFAULT_WINDOW_STRIDE,
    ) -> None:
        self.process = process
        self.window, self.stride = window, stride
        #: Time of the last sample published, ns (None before the first window).
        self.end: int | None = None
        self.node = rclpy.create_node("fake_plant", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.references: list[JointTrajectory] = []
        self.fed: list[int] = []
        self.pub = self.node.create_publisher(JointState, "joint_states", LOOP_QOS)
        self.sub = self.node.create_subscription(
            JointTrajectory, "reference", self.references.append, 1000
        )
        self.start_client = self.node.create_client(Trigger, "start")
        # Both topics matched on both sides before the first state, so that nothing is lost.
        connected = wait_connected(
            self.node,
            self.executor,
            "/trajectory_node",
            [self.pub, self.sub],
            TIMEOUT_S,
            alive=lambda: process.running,
        )
        assert connected, process.output()

    def wait(self, predicate) -> None:
        done = spin_until(self.executor, lambda: predicate() or not self.process.running, TIMEOUT_S)
        assert self.process.running, self.process.output()
        assert done, f"timed out after {TIMEOUT_S} s\n{self.process.output()}"

    def feed(self, stamp: int) -> None:
        """Publish a state stamped ``stamp`` (ns); if a window is due, wait for it.

        Then the samples published reach at least ``window - stride`` periods past it.
        """
        due = (
            self.end is None
            or stamp == self.fed[-1]
            or self.end - stamp <= (self.window - self.stride) * DT_NS
        )
        expected = len(self.references) + 1
        self.fed.append(stamp)
        msg = JointState(name=["joint1", "joint2", "motor1", "motor2"])
        msg.header.stamp = stamp_msg(stamp)
        msg.position = msg.velocity = msg.effort = [0.0] * 4
        self.pub.publish(msg)
        if due:
            self.wait(lambda: len(self.references) >= expected)
            assert stamp_ns(self.references[-1].header.stamp) == stamp
            self.end = stamp + self.window * DT_NS
        assert self.end - stamp >= (self.window - self.stride) * DT_NS

    def trigger(self) -> Trigger.Response:
        assert self.start_client.wait_for_service(timeout_sec=TIMEOUT_S)
        future = self.start_client.call_async(Trigger.Request())
        self.wait(future.done)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def start_node(node_processes, params: dict[str, object]) -> NodeProcess:
    args = [a for k, v in params.items() for a in ("-p", f"{k}:={v}")]
    return node_processes.start(MODULE, args)


def samples(references: list[JointTrajectory], window: int) -> dict[int, np.ndarray]:
    """The rows pos/vel/acc (3, N) of every sample published, by the time it is for (ns).

    Checks the form of every window: ``window + 1`` points, point k for ``header.stamp + k
    dt``, and that a sample published twice (in overlapping windows) never changed.
    """
    by_time: dict[int, np.ndarray] = {}
    for r in references:
        assert list(r.joint_names) == ["joint1", "joint2"]
        assert len(r.points) == window + 1
        stamp = stamp_ns(r.header.stamp)
        for k, p in enumerate(r.points):
            assert stamp_ns(p.time_from_start) == k * DT_NS
            rows = np.array([p.positions, p.velocities, p.accelerations])
            time_ns = stamp + k * DT_NS
            if time_ns in by_time:
                np.testing.assert_array_equal(rows, by_time[time_ns])
            by_time[time_ns] = rows
    return by_time


def random_stamps(rng, first: int, span_s: float, max_step: int) -> list[int]:
    """Increasing stamps (ns) from ``first`` over ``span_s``, random steps of 1..max_step dt."""
    steps = rng.integers(1, max_step + 1, size=int(2 * span_s / (DT_NS * 1e-9) / max_step))
    stamps = first + np.concatenate([[0], np.cumsum(steps)]) * DT_NS
    return [int(s) for s in stamps if s - first <= span_s * 1e9]


@pytest.mark.parametrize(
    "timing",
    [
        {"profile": "lspb", "t_accel": 0.05, "t_cruise": 0.03, "t_decel": 0.04, "t_start": 0.02},
        {"profile": "nonic", "duration": 0.12, "t_start": 0.0},
    ],
    ids=["lspb", "nonic"],
)
def test_windows_hold_the_profile_ahead_of_each_state(node_processes, rng, timing):
    q0, qf = rng.uniform(-1.0, 1.0, 2), rng.uniform(-3.0, 3.0, 2)
    kind = timing["profile"]
    profile = make_profile(kind, q0, qf, **{k: v for k, v in timing.items() if k != "profile"})
    positions = {"start_position": q0.tolist(), "goal_position": qf.tolist()}
    process = start_node(node_processes, {**timing, **positions})
    first = int(rng.integers(1, 10**6)) * 1_000 + 7  # any stamp, not on a ms boundary
    fed = random_stamps(rng, first, profile.t_end + 0.05, 5)
    with rclpy_context() as context:
        plant = FakePlant(context, process)
        for stamp in fed:
            plant.feed(stamp)
        plant.close()
    assert process.stop(signal.SIGTERM) == 0, process.output()

    # No window but those due (a window per state would also hold the samples).
    stamps = [stamp_ns(r.header.stamp) for r in plant.references]
    assert len(stamps) < len(fed) / 2
    assert set(stamps) <= set(fed)
    by_time = samples(plant.references, DEFAULT_WINDOW_SAMPLES)
    times = np.array(sorted(by_time))
    rows = np.array([by_time[t] for t in times])
    expected = np.array([profile.sample((s - first) / 1e9, order=2) for s in times])
    np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-12)
    # The feed covered the hold before, the motion and the hold after.
    assert np.any(np.abs(rows[:, 1]).max(axis=1) > 0)
    np.testing.assert_allclose(rows[-1, 0], qf, rtol=0, atol=1e-12)


def test_repeat_goes_back_and_forth(node_processes, rng):
    q0, qf = np.array([0.1, -0.2]), np.array([1.3, 0.7])
    timing = {"duration": 0.05, "t_start": 0.01}
    hold = 0.02
    forward = make_profile("quintic", q0, qf, **timing)
    backward = make_profile("quintic", qf, q0, **timing)
    period = forward.t_end + hold
    params = {
        "profile": "quintic",
        **timing,
        "start_position": q0.tolist(),
        "goal_position": qf.tolist(),
        "repeat": True,
        "hold_time": hold,
        "window_samples": 3,
        "window_stride": 2,
    }
    process = start_node(node_processes, params)
    first = 3 * 10**9
    fed = random_stamps(rng, first, 3.5 * period, 4)
    with rclpy_context() as context:
        plant = FakePlant(context, process, 3, 2)
        for stamp in fed:
            plant.feed(stamp)
        plant.close()
    assert process.stop(signal.SIGINT) == 0, process.output()

    by_time = samples(plant.references, 3)
    times = np.array(sorted(by_time))
    tau = (times - first) / 1e9
    cycles = np.floor(tau / period).astype(int)
    assert set(cycles) == {0, 1, 2, 3}
    for t, cycle, time_ns in zip(tau, cycles, times, strict=True):
        profile = forward if cycle % 2 == 0 else backward
        np.testing.assert_allclose(
            by_time[time_ns], profile.sample(t - cycle * period, 2), rtol=0, atol=1e-12
        )


@pytest.mark.parametrize("states_before", [0, 5])
def test_trigger_starts_the_motion(node_processes, states_before):
    q0, qf = np.array([0.2, 0.4]), np.array([-0.5, 1.0])
    timing = {"duration": 0.02, "t_start": 0.0}
    profile = make_profile("septic", q0, qf, **timing)
    params = {
        "profile": "septic",
        **timing,
        "start_position": q0.tolist(),
        "goal_position": qf.tolist(),
        "start_on": "trigger",
        "window_samples": 4,
        "window_stride": 2,
    }
    process = start_node(node_processes, params)
    first = 10**9
    with rclpy_context() as context:
        plant = FakePlant(context, process, 4, 2)
        for k in range(states_before):
            plant.feed(first + k * DT_NS)
        held, end = len(plant.references), plant.end
        assert plant.trigger().success
        assert not plant.trigger().success  # already started
        for k in range(states_before, states_before + 40):
            plant.feed(first + k * DT_NS)
        plant.close()

    by_time = samples(plant.references, 4)  # also: nothing published was revised
    # The origin: the first sample not published at the trigger (the first state's if none).
    t0 = end + DT_NS if states_before else first
    hold = np.zeros((3, 2))
    hold[0] = q0
    published_before = samples(plant.references[:held], 4)
    assert all(t < t0 for t in published_before)
    for time_ns in sorted(by_time):
        expected = hold if time_ns < t0 else profile.sample((time_ns - t0) / 1e9, order=2)
        np.testing.assert_allclose(by_time[time_ns], expected, rtol=0, atol=1e-12)
    assert any(np.abs(by_time[t][1]).max() > 0 for t in by_time)


def test_resent_state_gets_the_same_window_again(node_processes):
    params = {"profile": "quintic", "duration": 0.01, "window_samples": 2, "window_stride": 2}
    process = start_node(node_processes, params)
    with rclpy_context() as context:
        plant = FakePlant(context, process, 2, 2)
        plant.feed(0)
        plant.feed(0)  # the lockstep plant re-sends t_0 until the first command
        plant.feed(DT_NS)  # not due: the samples reach 2 periods past it
        plant.feed(3 * DT_NS)  # due after a gap
        plant.close()
    assert [stamp_ns(r.header.stamp) for r in plant.references] == [0, 0, 3 * DT_NS]
    assert sorted(samples(plant.references, 2)) == [k * DT_NS for k in (0, 1, 2, 3, 4, 5)]


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"goal_position": [1.0]}, "goal_position"),
        ({"start_position": [0.0, math.nan]}, "start_position[1]"),
        ({"profile": "cubic"}, "profile"),
        ({"profile": "quintic", "duration": 0.0}, "duration"),
        ({"t_accel": 0.0}, "t_accel"),
        ({"t_start": -1.0}, "t_start"),
        ({"hold_time": -0.5}, "hold_time"),
        ({"start_on": "later"}, "start_on"),
        ({"sample_period": 0.0}, "sample_period"),
        ({"window_samples": 0}, "window_samples"),
        ({"window_stride": 0}, "window_stride"),
        ({"window_samples": 5, "window_stride": 6}, "window_stride"),
        # Targets outside the joint range (default [-pi, pi]; or as configured).
        ({"goal_position": [2.4, 3.2]}, "goal_position[1]"),
        ({"start_position": [-3.5, 0.0]}, "start_position[0]"),
        ({"joint_position_max": [1.0, 3.0], "goal_position": [2.4, 2.6]}, "goal_position[0]"),
        ({"joint_position_min": [0.5], "joint_position_max": [0.5]}, "joint_position_max[0]"),
        ({"joint_position_min": [0.0, 0.0, 0.0]}, "joint_position_min"),
    ],
)
def test_bad_parameter_exits_2_naming_it(node_processes, params, name):
    process = start_node(node_processes, params)
    assert_exits_naming_parameter(process, name, TIMEOUT_S)


def test_help_exits_0_without_ros_and_lists_parameters(node_processes):
    # An invalid domain id makes rclpy.init fail: --help must answer before it.
    process = node_processes.start_argv(
        [sys.executable, "-m", MODULE, "--help"], name="help", env={"ROS_DOMAIN_ID": "none"}
    )
    assert process.popen.wait(timeout=TIMEOUT_S) == 0, process.output()
    usage = process.stdout_path.read_text()
    assert usage.startswith("usage: trajectory_node")
    for decl in trajectory_decls():
        assert decl.name in usage


def test_schedule_without_repeat_is_the_profile(rng):
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    schedule = ReferenceSchedule(profile)
    for t in rng.uniform(-1.0, 2 * profile.t_end, 50):
        np.testing.assert_array_equal(schedule.sample(t, 4), profile.sample(t, 4))


@pytest.mark.parametrize("kind", ["lspb", "quintic", "nonic"])
def test_schedule_with_repeat_is_continuous_and_2_periodic(rng, kind):
    timing = {"duration": 1.5} if kind != "lspb" else {}
    q0, qf = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    forward = make_profile(kind, q0, qf, t_start=0.3, **timing)
    backward = make_profile(kind, qf, q0, t_start=0.3, **timing)
    hold = float(rng.uniform(0.0, 1.0))
    schedule = ReferenceSchedule(forward, backward, hold)
    period = schedule.period
    assert period == forward.t_end + hold
    for t in rng.uniform(0.0, 2 * period, 50):
        np.testing.assert_allclose(
            schedule.sample(t + 2 * period, 2), schedule.sample(t, 2), rtol=0, atol=1e-9
        )
    # Across each cycle boundary the position and its derivatives do not jump.
    eps = 1e-9
    for i in range(1, 5):
        before, after = schedule.sample(i * period - eps, 2), schedule.sample(i * period, 2)
        np.testing.assert_allclose(after, before, rtol=0, atol=1e-6)
        np.testing.assert_allclose(after[0], q0 if i % 2 == 0 else qf, rtol=0, atol=1e-12)


def test_one_sample_window_on_every_state(node_processes):
    """window_samples 1 (the state's sample and the next one), window_stride 1: the smallest
    window the offline fault model takes too (the node refused 1 when its range was written
    positionally)."""
    params = {"profile": "quintic", "duration": 0.01, "window_samples": 1, "window_stride": 1}
    process = start_node(node_processes, params)
    with rclpy_context() as context:
        plant = FakePlant(context, process, 1, 1)
        for k in range(4):
            plant.feed(k * DT_NS)
        plant.close()
    assert [stamp_ns(r.header.stamp) for r in plant.references] == [k * DT_NS for k in range(4)]
    assert sorted(samples(plant.references, 1)) == [k * DT_NS for k in range(5)]
