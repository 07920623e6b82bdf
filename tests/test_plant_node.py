"""The plant node as a real process: lockstep exactness, real-time pace, command checks, CLI.

Each test talks to a ``python -m sea_plant.plant_node`` subprocess from an in-process test node
with its own rclpy Context, in its own ROS domain. Timeouts only bound hangs; the one rate
assertion of the real-time test is a loose sanity bound.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from ros_helpers import NodeProcess, node_processes, rclpy_context, ros_domain, ros_env, spin_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from sea_plant import SeaModel, SeaParams, ZohIntegrator
from sea_plant.plant_node import LOOP_QOS, plant_decls
from sea_plant.ros_params import decode_joint_state, joint_state_stamp_ns, stamp_ns

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

MODULE = "sea_plant.plant_node"
DT_NS = 1_000_000
DT = DT_NS * 1e-9
# Bounds on hangs (s), not timing requirements.
RUN_TIMEOUT_S = 60.0


def command(u: np.ndarray) -> Float64MultiArray:
    msg = Float64MultiArray(data=[float(v) for v in u])
    msg.layout.dim = [MultiArrayDimension(label="motors", size=len(u), stride=len(u))]
    return msg


class PlantClient:
    """Test side of the plant in its own Context: states (one per stamp), /clock, diagnostics.

    ``on_state(stamp_ns, msg)`` is called once per new stamp (the lockstep plant re-sends
    ``t_0`` until the first command, so a stamp may arrive twice).
    """

    def __init__(self, context, on_state=None) -> None:
        self.node = rclpy.create_node("plant_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.states: dict[int, JointState] = {}
        self.arrivals: list[float] = []
        self.clock: list[int] = []
        self.diagnostics: list[dict[str, str]] = []
        self._on_state = on_state
        self.pub = self.node.create_publisher(Float64MultiArray, "torque_command", LOOP_QOS)
        self.node.create_subscription(JointState, "joint_states", self._state, 1000)
        self.node.create_subscription(Clock, "/clock", self._clock, 1000)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._diag, 10)

    def _state(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self.arrivals.append(time.monotonic())
        if stamp in self.states:
            return
        self.states[stamp] = msg
        if self._on_state is not None:
            self._on_state(stamp, msg)

    def _clock(self, msg: Clock) -> None:
        self.clock.append(stamp_ns(msg.clock))

    def _diag(self, msg: DiagnosticArray) -> None:
        self.diagnostics.append({kv.key: kv.value for kv in msg.status[0].values})

    def send(self, u: np.ndarray) -> None:
        self.pub.publish(command(u))

    def last_diagnostics(self, key: str) -> str | None:
        return self.diagnostics[-1][key] if self.diagnostics else None

    def wait(self, predicate, process: NodeProcess, timeout: float = RUN_TIMEOUT_S) -> None:
        """Spin until ``predicate()``; fail at once if the plant process exits."""
        done = spin_until(self.executor, lambda: predicate() or not process.running, timeout)
        assert process.running, process.output()
        assert done, f"timed out after {timeout} s\n{process.output()}"

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def state_arrays(msg: JointState, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``x = [q, q', theta, theta']`` and effort of a joint_states message."""
    pos, vel = np.array(msg.position), np.array(msg.velocity)
    x = np.concatenate([pos[:n], vel[:n], pos[n:], vel[n:]])
    return x, np.array(msg.effort)


@pytest.fixture
def model() -> SeaModel:
    return SeaModel(SeaParams())


def lockstep_commands(model: SeaModel, q0: np.ndarray, steps: int, rng) -> np.ndarray:
    """Gravity hold plus a random smooth excitation, (steps, N) N m."""
    k = np.arange(steps)[:, None]
    amplitude = rng.uniform(0.2, 1.0, model.n)
    phase = rng.uniform(0.0, 2 * np.pi, model.n)
    return model.gravity(q0) + amplitude * np.sin(0.05 * k + phase)


def run_lockstep(node_processes, commands, params=(), bad=None) -> PlantClient:
    """Run a lockstep plant, answering state k with ``bad[k]`` if given, else ``commands[k]``.

    Returns the client once the plant's diagnostics count ``len(commands)`` steps (the state
    ``t_K`` is then published), after a clean SIGINT stop.
    """
    steps, bad = len(commands), bad or {}
    with rclpy_context() as context:
        client = PlantClient(context, lambda stamp, _msg: answer(stamp))

        def answer(stamp: int) -> None:
            k = stamp // DT_NS
            if k < steps:
                client.pub.publish(bad[k] if k in bad else command(commands[k]))

        plant = node_processes.start(MODULE, ["-p", "mode:=lockstep", *params])
        client.wait(lambda: client.last_diagnostics("steps") == str(steps), plant)
        client.wait(lambda: len(client.states) > steps, plant)
        assert plant.stop() == 0, plant.output()
        client.close()
    return client


def test_lockstep_matches_offline_integration(node_processes, model, rng):
    steps = 300
    q0 = rng.uniform(-1.0, 1.0, model.n)
    substeps = int(rng.integers(1, 4))
    u = lockstep_commands(model, q0, steps, rng)
    params = ["-p", f"initial_position:={q0.tolist()}", "-p", f"substeps:={substeps}"]
    client = run_lockstep(node_processes, u, params)

    stamps = sorted(client.states)
    assert stamps == [k * DT_NS for k in range(steps + 1)]
    integrator = ZohIntegrator(model.dynamics, DT, substeps)
    x = model.held_state(q0)
    applied = np.zeros(model.n)  # before the first command: the brake, no motor torque
    for k in range(steps + 1):
        received, effort = state_arrays(client.states[k * DT_NS], model.n)
        np.testing.assert_allclose(received, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(effort[: model.n], model.spring_torque(x), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(effort[model.n :], applied)
        if k < steps:
            x, applied = integrator.step(x, u[k]), u[k]
    # /clock carries the time of every state, and only those.
    assert sorted(set(client.clock)) == stamps
    joints = [f"joint{i + 1}" for i in range(model.n)]
    assert list(client.states[0].name) == joints + [f"motor{i + 1}" for i in range(model.n)]
    assert client.last_diagnostics("commands") == str(steps)
    assert client.last_diagnostics("rejected") == "0"


def test_lockstep_rejected_command_steps_with_last_valid(node_processes, model, rng):
    steps = 40
    q0 = np.zeros(model.n)
    u = lockstep_commands(model, q0, steps, rng)
    bad = {
        0: command(np.full(model.n, np.nan)),  # before any valid one: the brake stays on
        10: command(np.full(model.n, np.nan)),
        11: command(np.ones(model.n + 1)),
        12: command(np.array([np.inf] + [0.0] * (model.n - 1))),
    }
    client = run_lockstep(node_processes, u, bad=bad)

    integrator = ZohIntegrator(model.dynamics, DT, 1)
    x, applied, braked = model.held_state(q0), np.zeros(model.n), True
    for k in range(steps + 1):
        received, effort = state_arrays(client.states[k * DT_NS], model.n)
        np.testing.assert_allclose(received, x, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(effort[model.n :], applied)
        if k < steps:
            if k not in bad:
                applied, braked = u[k], False
            x = x if braked else integrator.step(x, applied)
    assert client.last_diagnostics("rejected") == str(len(bad))
    assert client.last_diagnostics("commands") == str(steps)


def test_realtime_pace_stamps_and_effort(node_processes, model, record_property):
    u = model.gravity(np.zeros(model.n)) + np.array([0.4, -0.3])
    with rclpy_context() as context:
        client = PlantClient(context)
        plant = node_processes.start(MODULE, ["-p", "mode:=realtime"])
        client.wait(lambda: len(client.states) > 0, plant)
        braked = len(client.states)
        client.send(u)
        t_end = time.monotonic() + 2.0
        client.wait(lambda: time.monotonic() > t_end, plant)
        assert plant.stop() == 0, plant.output()
        client.close()

    stamps = np.array(list(client.states))
    arrivals = np.array(client.arrivals)
    rate = (arrivals.size - 1) / (arrivals[-1] - arrivals[0])
    gaps = int(np.count_nonzero(np.diff(stamps) != DT_NS))
    record_property("realtime_rate_hz", round(rate, 1))
    record_property("realtime_stamp_gaps", gaps)
    print(f"realtime plant: {arrivals.size} states, {rate:.1f} Hz received, {gaps} stamp gaps")
    assert 500.0 < rate < 1500.0  # sanity only: the loop runs at about 1 kHz
    assert np.all(np.diff(stamps) > 0)
    assert np.all(np.diff(stamps) % DT_NS == 0)

    held = model.held_state(np.zeros(model.n))
    applied_seen = False
    for i, msg in enumerate(client.states.values()):
        x, effort = state_arrays(msg, model.n)
        np.testing.assert_allclose(effort[: model.n], model.spring_torque(x), rtol=0, atol=1e-12)
        motors = effort[model.n :]
        if i < braked:  # before the command was sent: braked, no torque
            np.testing.assert_array_equal(motors, 0.0)
            np.testing.assert_array_equal(x, held)
        if applied_seen:  # once applied, the command stays (zero-order hold)
            np.testing.assert_array_equal(motors, u)
        applied_seen = applied_seen or np.array_equal(motors, u)
    assert applied_seen


def test_realtime_rejected_command_keeps_last_valid(node_processes, model):
    u = model.gravity(np.zeros(model.n)) + 0.2
    with rclpy_context() as context:
        client = PlantClient(context)

        def motors_of_last_state() -> np.ndarray | None:
            if not client.states:
                return None
            return np.array(client.states[max(client.states)].effort[model.n :])

        plant = node_processes.start(MODULE)  # realtime is the default mode
        client.wait(lambda: len(client.states) > 0, plant)
        client.send(u)
        client.wait(lambda: np.array_equal(motors_of_last_state(), u), plant)
        first_applied = max(client.states)
        client.send(np.full(model.n, np.nan))
        client.send(np.ones(model.n + 1))
        client.send(np.array([]))
        client.wait(lambda: client.last_diagnostics("rejected") == "3", plant)
        assert plant.stop(signal.SIGTERM) == 0, plant.output()
        client.close()

    after = [msg for stamp, msg in client.states.items() if stamp >= first_applied]
    assert len(after) > 1
    for msg in after:
        np.testing.assert_array_equal(msg.effort[model.n :], u)
    assert client.last_diagnostics("commands") == "4"
    assert "rejected torque_command" in plant.output()


@pytest.mark.parametrize(
    ("param", "name"),
    [
        ("spring_stiffness:=[0.0, 30.0]", "spring_stiffness[0]"),
        ("link_mass:=[1.0]", "link_mass"),
        ("link_mass:=[1, 2]", "link_mass"),
        ("gravity:=-9.81", "gravity"),
        ("link_com:=[0.3, 0.1]", "link_com[0]"),
        ("initial_position:=[0.0, 0.0, 0.0]", "initial_position"),
        ("sample_period:=0.0", "sample_period"),
        ("sample_period:=1.5e-10", "sample_period"),
        ("substeps:=0", "substeps"),
        ("mode:=fast", "mode"),
    ],
)
def test_bad_parameter_exits_2_naming_it(node_processes, param, name):
    plant = node_processes.start(MODULE, ["-p", param])
    assert plant.popen.wait(timeout=RUN_TIMEOUT_S) == 2, plant.output()
    output = plant.output()
    assert f"invalid parameter '{name}'" in output
    assert output.count("invalid parameter") == 1


def test_help_exits_0_without_ros_and_lists_parameters(node_processes):
    # An invalid domain id makes rclpy.init fail: --help must answer before it.
    plant = node_processes.start_argv(
        [sys.executable, "-m", MODULE, "--help"], name="help", env={"ROS_DOMAIN_ID": "none"}
    )
    assert plant.popen.wait(timeout=RUN_TIMEOUT_S) == 0, plant.output()
    usage = plant.stdout_path.read_text()
    assert usage.startswith("usage: plant_node")
    for decl in plant_decls():
        assert decl.name in usage


# -- the realtime loop statistics and the raw JointState decoding --------------------------------
def test_realtime_stats_output_counts_the_loop(node_processes, model, tmp_path):
    """The JSON of ``stats_output``: every command answers a state, the figures are sane."""
    stats_file = tmp_path / "plant_stats.json"
    u = model.gravity(np.zeros(model.n))
    sent = 20
    with rclpy_context() as context:
        client = PlantClient(context)
        plant = node_processes.start(MODULE, ["-p", f"stats_output:={stats_file}"])
        client.wait(lambda: len(client.states) > 0, plant)
        for _ in range(sent):
            count = len(client.states)
            client.send(u)
            client.wait(lambda count=count: len(client.states) > count, plant)
        client.wait(lambda: client.last_diagnostics("commands") == str(sent), plant)
        assert plant.stop() == 0, plant.output()
        client.close()
    stats = json.loads(stats_file.read_text())
    assert stats["commands"] == sent and stats["rejected"] == 0
    assert stats["steps"] >= len(client.states) - 1
    # Each command answers the state before it, at most once: none is paired twice.
    assert 1 <= stats["latencies"] <= sent
    assert 0.0 <= stats["latency_ms_p50"] <= stats["latency_ms_p99"] <= stats["latency_ms_max"]
    assert 0.0 <= stats["missed_fraction"] <= 1.0
    assert 500.0 < stats["rate_hz"] < 1500.0  # sanity only: about 1 kHz


def random_joint_state(rng) -> JointState:
    n = int(rng.integers(0, 6))
    msg = JointState(name=[f"{'j' * int(rng.integers(0, 8))}{i}" for i in range(n)])
    msg.header.stamp.sec = int(rng.integers(0, 2**31))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    msg.header.frame_id = "f" * int(rng.integers(0, 9))
    msg.position = rng.normal(size=int(rng.choice([0, n]))).tolist()
    msg.velocity = rng.normal(size=int(rng.integers(0, n + 2))).tolist()
    msg.effort = rng.normal(size=int(rng.integers(0, 5))).tolist()
    return msg


def test_decode_joint_state_equals_rclpy_deserialization(rng):
    for _ in range(200):
        msg = random_joint_state(rng)
        data = serialize_message(msg)
        view = decode_joint_state(data)
        assert view.stamp_ns == stamp_ns(msg.header.stamp) == joint_state_stamp_ns(data)
        assert list(view.name) == list(msg.name)
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(view, field), getattr(msg, field))


def test_decode_joint_state_rejects_what_is_not_one(rng):
    msg = random_joint_state(rng)
    msg.effort = [1.0, 2.0]
    data = serialize_message(msg)
    with pytest.raises(ValueError):
        decode_joint_state(data[: len(data) - 16])  # the last array cut short
    with pytest.raises(ValueError):
        decode_joint_state(b"\x00\x07" + data[2:])  # not plain CDR
    with pytest.raises(ValueError):
        joint_state_stamp_ns(data[:6])
