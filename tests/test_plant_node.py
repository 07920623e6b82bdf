"""The plant node as a real process: lockstep exactness, real-time pace, command checks, CLI.

Each test talks to a ``python -m sea_plant.plant_node`` subprocess from an in-process test node
with its own rclpy Context, in its own ROS domain. Timeouts only bound hangs; the one rate
assertion of the real-time test is a loose sanity bound.
"""

from __future__ import annotations

import json
import re
import signal
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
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
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from sea_plant import SeaModel, SeaParams, ZohIntegrator
from sea_plant.faults import CommandFaults
from sea_plant.plant_node import LOOP_QOS, plant_decls
from sea_plant.ros_common import stamp_ns

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

MODULE = "sea_plant.plant_node"
#: The executables with the plant's real-time contract: the simulation, and the driver skeleton
#: with its loopback device (the same ROS code: sea_plant.actuator_node). The real-time tests
#: run against both.
REALTIME_MODULES = [MODULE, "sea_plant.driver"]
DT_NS = 1_000_000
DT = DT_NS * 1e-9
# Bounds on hangs (s), not timing requirements.
RUN_TIMEOUT_S = 60.0
#: Joint trip range of the real-time tests whose torques do not hold the arm (it runs away
#: within seconds): too wide to trip. The trip itself is tested in test_node_safety.py.
FREE_JOINTS = ["-p", "joint_position_margin:=1000000.0"]
#: ``command_timeout`` of the tests that hold one command for seconds (no watchdog trip), and
#: their joints free.
HOLD_TIMEOUT = ["-p", "command_timeout:=3600.0", *FREE_JOINTS]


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
        #: ROS-clock (system clock) time of each new state's arrival, ns.
        self.arrivals_ros_ns: list[int] = []
        self.clock: list[int] = []
        self.diagnostics: list[dict[str, str]] = []
        self.levels: list[int] = []  # DiagnosticStatus level of each diagnostics message
        self._on_state = on_state
        self.pub = self.node.create_publisher(Float64MultiArray, "torque_command", LOOP_QOS)
        self._state_sub = self.node.create_subscription(
            JointState, "joint_states", self._state, 1000
        )
        self.node.create_subscription(Clock, "/clock", self._clock, 1000)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._diag, 10)

    def _state(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self.arrivals.append(time.monotonic())
        if stamp in self.states:
            return
        self.states[stamp] = msg
        self.arrivals_ros_ns.append(time.time_ns())
        if self._on_state is not None:
            self._on_state(stamp, msg)

    def _clock(self, msg: Clock) -> None:
        self.clock.append(stamp_ns(msg.clock))

    def _diag(self, msg: DiagnosticArray) -> None:
        # The plant's statuses (loop, inputs) as one: their keys differ; the worst level.
        self.diagnostics.append({kv.key: kv.value for s in msg.status for kv in s.values})
        self.levels.append(max(int.from_bytes(s.level, "little") for s in msg.status))

    def send(self, u: np.ndarray) -> None:
        self.pub.publish(command(u))

    def last_diagnostics(self, key: str) -> str | None:
        return self.diagnostics[-1][key] if self.diagnostics else None

    def wait_ready(self, process: NodeProcess) -> None:
        """Until the first state came and both topics are matched on both sides."""
        names: list[str] = []

        def publisher_named() -> bool:
            # The graph names a DDS endpoint's node once the node's ROS discovery info came.
            names[:] = [
                f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                for i in self.node.get_publishers_info_by_topic("/joint_states")
                if i.node_name != "_NODE_NAME_UNKNOWN_"
            ]
            return bool(names)

        self.wait(lambda: len(self.states) > 0 and publisher_named(), process)
        (name,) = names
        connected = wait_connected(
            self.node,
            self.executor,
            name,
            [self.pub, self._state_sub],
            RUN_TIMEOUT_S,
            alive=lambda: process.running,
        )
        assert connected, process.output()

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


@pytest.fixture(params=REALTIME_MODULES, ids=["plant", "driver"])
def realtime_module(request) -> str:
    """Module of a node with the plant's real-time contract."""
    return request.param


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


def test_realtime_pace_stamps_and_effort(node_processes, realtime_module, model, record_property):
    u = model.gravity(np.zeros(model.n)) + np.array([0.4, -0.3])
    with rclpy_context() as context:
        client = PlantClient(context)
        plant = node_processes.start(realtime_module, HOLD_TIMEOUT)  # realtime: the default
        client.wait_ready(plant)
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
    # How far the stamps moved from the ROS clock (the clock a controller judges their age by)
    # over the run, reported, not asserted: the receiving side's own lag under load moves it
    # by a few ms too. Stamped on a monotonic clock they drifted 5 ms a second from the system
    # clock of a VM whose clock was slewed; on the ROS clock they do not (README, Performance).
    age_ms = (np.array(client.arrivals_ros_ns) - stamps) * 1e-6
    drift_ms = np.median(age_ms[-200:]) - np.median(age_ms[500:700])
    record_property("realtime_stamp_drift_ms", round(float(drift_ms), 3))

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


def test_realtime_rejected_command_keeps_last_valid(node_processes, realtime_module, model):
    u = model.gravity(np.zeros(model.n)) + 0.2
    with rclpy_context() as context:
        client = PlantClient(context)

        def motors_of_last_state() -> np.ndarray | None:
            if not client.states:
                return None
            return np.array(client.states[max(client.states)].effort[model.n :])

        plant = node_processes.start(MODULE, HOLD_TIMEOUT)  # realtime is the default mode
        client.wait_ready(plant)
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


#: Invalid parameters and the name each exit message must give.
BAD_PARAMETERS = [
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
    ("torque_limit:=0.0", "torque_limit"),
    ("torque_rate_limit:=-5.0", "torque_rate_limit"),
    ("command_timeout:=0.0", "command_timeout"),
    ("safe_torque:=[0.0]", "safe_torque"),
    ("safe_torque:=[25.0, 0.0]", "safe_torque[0]"),
    ("command_delay:=-0.001", "command_delay"),
    ("command_drop_probability:=1.5", "command_drop_probability"),
    ("fault_seed:=-1", "fault_seed"),
]
#: Parameters of the plant alone (the driver runs in real time only; fault injection is the
#: simulation's).
PLANT_ONLY = {"mode", "command_delay", "command_drop_probability", "fault_seed"}


@pytest.mark.parametrize(
    ("module", "param", "name"),
    [
        (module, param, name)
        for module in REALTIME_MODULES
        for param, name in BAD_PARAMETERS
        if module == MODULE or name not in PLANT_ONLY
    ],
)
def test_bad_parameter_exits_2_naming_it(node_processes, module, param, name):
    plant = node_processes.start(module, ["-p", param])
    assert_exits_naming_parameter(plant, name, RUN_TIMEOUT_S)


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


# -- safety: the plant's torque limits and command watchdog (docs/safety.md) ---------------------
RATE_LIMIT = 5000.0  # N m/s, the default torque_rate_limit
TORQUE_LIMIT = 20.0  # N m, the default torque_limit
STAMP_S = r"t = (\d+)\.(\d{9}) s"


def last_motors(client: PlantClient, n: int) -> np.ndarray | None:
    """Applied motor torques (N m) of the newest state received, None before one."""
    return np.array(client.states[max(client.states)].effort[n:]) if client.states else None


def motor_efforts(client: PlantClient, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (ns, sorted) and applied motor torques (N m) of every state received."""
    stamps = np.array(sorted(client.states), dtype=np.int64)
    return stamps, np.array([client.states[s].effort[n:] for s in stamps])


def assert_rate_limited(stamps: np.ndarray, efforts: np.ndarray, since: int) -> None:
    """Between states received from ``since`` on, each motor moves at most R per elapsed s.

    Consecutive states one period apart differ by at most R dt; a state lost under load (the
    publisher keeps the last 100) only widens the allowed change to R times the gap.
    """
    keep = stamps >= since
    stamps, efforts = stamps[keep], efforts[keep]
    assert stamps.size > 1
    allowed = RATE_LIMIT * np.diff(stamps)[:, None] * 1e-9 * (1 + 1e-12)
    assert np.all(np.abs(np.diff(efforts, axis=0)) <= allowed)


def logged_times(output: str, kind: str) -> list[tuple[int, int]]:
    """``(time_ns, last_ns)`` of each ``command watchdog <kind>`` line (tripped: both stamps)."""
    found = []
    for line in output.splitlines():
        if f"command watchdog {kind} at" not in line:
            continue
        stamps = [int(a) * 10**9 + int(b) for a, b in re.findall(STAMP_S, line)]
        found.append((stamps[0], stamps[1] if len(stamps) > 1 else -1))
    return found


def test_realtime_watchdog_applies_the_safe_torque_and_recovers(
    node_processes, realtime_module, model
):
    """Commands stop: the plant ramps to the safe torque after command_timeout; they return."""
    n = model.n
    u = model.gravity(np.zeros(n)) + np.array([0.5, -0.3])
    safe = np.array([-1.0, -4.0])  # more than R dt from u: both motors ramp
    timeout = 0.1  # s; larger than the default so that a stalled test client does not trip it
    feeding = {"on": True, "last": 0}
    with rclpy_context() as context:

        def answer(stamp: int, _msg) -> None:
            if feeding["on"]:
                feeding["last"] = stamp
                client.send(u)

        client = PlantClient(context, answer)
        plant = node_processes.start(
            MODULE,
            [
                "-p",
                f"command_timeout:={timeout}",
                "-p",
                f"safe_torque:={safe.tolist()}",
                *FREE_JOINTS,
            ],
        )
        client.wait(lambda: np.array_equal(last_motors(client, n), u), plant)
        feeding["on"] = False
        stopped_at = feeding["last"]
        # Silent until the diagnostics (1 Hz) report the trip, at WARN.
        client.wait(lambda: client.last_diagnostics("watchdog_tripped") == "true", plant)
        tripped_level = client.levels[-1]
        # A stall of the real-time loop (the machine) in this run makes the report ERROR.
        stalled = int(client.diagnostics[-1]["stalls"]) > 0
        feeding["on"] = True
        client.wait(lambda: client.last_diagnostics("watchdog_tripped") == "false", plant)
        client.wait(lambda: np.array_equal(last_motors(client, n), u), plant)
        assert plant.stop() == 0, plant.output()
        client.close()

    output = plant.output()
    trips, recoveries = logged_times(output, "tripped"), logged_times(output, "recovered")
    # WARN; ERROR only in a report at or after a stall of the loop (the machine's).
    assert tripped_level == 1 or (stalled and tripped_level == 2), client.diagnostics
    # One trip per silence; a test client stalled for command_timeout under load adds a trip
    # (logged, maybe after the last diagnostics), the watchdog doing its job.
    assert trips and len(trips) - 1 <= len(recoveries) <= len(trips)
    assert 1 <= int(client.last_diagnostics("watchdog_trips")) <= len(trips)
    # Every trip is at the first step more than command_timeout after the last command.
    timeout_steps = round(timeout / DT)
    for time_ns, last_ns in trips:
        assert time_ns - last_ns == (timeout_steps + 1) * DT_NS
    stamps, efforts = motor_efforts(client, n)
    # The trip after the stop: until it, the last command stays applied; from the next state on
    # the torque ramps to the safe one, reaching it within |u - safe| / (R dt) steps.
    trip, last = next((t, lc) for t, lc in trips if lc >= stopped_at)
    held = (stamps > last) & (stamps <= trip)
    np.testing.assert_array_equal(efforts[held], np.broadcast_to(u, efforts[held].shape))
    ramp = int(np.ceil(np.abs(u - safe).max() / (RATE_LIMIT * DT)))
    after = stamps > trip
    assert not np.array_equal(efforts[after][0], u)
    # Recovery: logged after the trip, and the command is applied again (waited for above).
    recovered = min(t for t, _ in recoveries if t > trip)
    # From the end of the ramp until the recovery every state shows the safe torque (states
    # lost under load are not needed: each received one is checked).
    at_safe = (stamps >= trip + ramp * DT_NS) & (stamps <= recovered)
    assert np.count_nonzero(at_safe) > 0
    np.testing.assert_array_equal(efforts[at_safe], np.broadcast_to(safe, efforts[at_safe].shape))
    # Every change of the applied torque, both ways, is rate-limited.
    assert_rate_limited(stamps, efforts, since=stamps[np.argmax(np.all(efforts == u, axis=1))])
    clipped = np.array(json.loads(client.last_diagnostics("clipped_rate")))
    assert np.all(clipped >= 1)  # the steps to safe and back exceed R dt
    assert "applying the safe torque" in output


def test_realtime_over_limit_command_is_clipped_and_counted(node_processes, realtime_module, model):
    """A command beyond torque_limit is applied at the limit; a reversal ramps at the rate."""
    n = model.n
    over = np.array([1.5, -1.25]) * TORQUE_LIMIT
    limit = np.sign(over) * TORQUE_LIMIT
    with rclpy_context() as context:
        client = PlantClient(context)
        plant = node_processes.start(realtime_module, HOLD_TIMEOUT)
        client.wait_ready(plant)
        client.send(over)
        client.wait(lambda: np.array_equal(last_motors(client, n), limit), plant)
        client.wait(lambda: client.last_diagnostics("limited_samples") not in (None, "0"), plant)
        held = dict(client.diagnostics[-1])
        first_at_limit = max(client.states)
        client.send(-over)
        client.wait(lambda: np.array_equal(last_motors(client, n), -limit), plant)
        client.wait(lambda: int(client.last_diagnostics("steps")) > int(held["steps"]), plant)
        assert plant.stop() == 0, plant.output()
        client.close()

    # While the first command is held, every applied sample is clipped in magnitude, none in rate.
    samples = int(held["limited_samples"])
    assert json.loads(held["clipped_magnitude"]) == [samples] * n
    assert json.loads(held["clipped_rate"]) == [0] * n
    stamps, efforts = motor_efforts(client, n)
    assert np.all(np.abs(efforts) <= TORQUE_LIMIT)
    assert_rate_limited(stamps, efforts, since=first_at_limit)
    # The reversal from +L to -L takes 2 L / (R dt) steps, all but the last rate-clipped.
    reversal = int(np.ceil(2 * TORQUE_LIMIT / (RATE_LIMIT * DT)))
    clipped_rate = json.loads(client.last_diagnostics("clipped_rate"))
    assert all(reversal - 1 <= c <= reversal for c in clipped_rate)
    final = json.loads(client.last_diagnostics("clipped_magnitude"))
    assert all(c > samples for c in final)  # -over is clipped as well
    assert client.last_diagnostics("watchdog_trips") == "0"


# -- the realtime loop statistics and the raw JointState decoding --------------------------------
def test_realtime_stats_output_counts_the_loop(node_processes, realtime_module, model, tmp_path):
    """The JSON of ``stats_output``: every command answers a state, the figures are sane."""
    stats_file = tmp_path / "plant_stats.json"
    u = model.gravity(np.zeros(model.n))
    sent = 20
    with rclpy_context() as context:
        client = PlantClient(context)
        plant = node_processes.start(
            realtime_module, ["-p", f"stats_output:={stats_file}", *FREE_JOINTS]
        )
        client.wait_ready(plant)
        n = model.n
        for k in range(sent):
            # A new torque each time, sent once the plant applies the previous one: none waits
            # in the plant's command queue (KEEP_LAST 10 keeps only the newest, by design).
            u_k = u + 1e-3 * k
            client.send(u_k)
            client.wait(
                lambda u_k=u_k: np.allclose(client.states[max(client.states)].effort[n:], u_k),
                plant,
            )
        client.wait(lambda: client.last_diagnostics("commands") == str(sent), plant)
        assert plant.stop() == 0, plant.output()
        client.close()
    stats = json.loads(stats_file.read_text())
    assert stats["commands"] == sent and stats["rejected"] == 0
    assert stats["steps"] >= len(client.states) - 1
    # Each command answers the state before it, at most once: none is paired twice.
    assert 1 <= stats["answered"] <= sent
    # A latency for each state answered and for each cycle missed (its lower bound).
    assert stats["latencies"] == stats["answered"] + stats["missed"]
    assert 0.0 <= stats["latency_ms_p50"] <= stats["latency_ms_p99"] <= stats["latency_ms_max"]
    assert 0.0 <= stats["missed_fraction"] <= 1.0
    assert 500.0 < stats["rate_hz"] < 1500.0  # sanity only: about 1 kHz


# -- fault injection: command delay and seeded drops (sea_plant.faults, docs/safety.md) ----------
def applied_over_steps(client: PlantClient, n: int, steps: int) -> np.ndarray:
    """Motor torque applied over step k -> k+1 (the effort of state k+1), (steps, N) N m."""
    return np.array([client.states[(k + 1) * DT_NS].effort[n:] for k in range(steps)])


@pytest.mark.parametrize("delay_steps", [1, 2, 5])
def test_lockstep_command_delay_applies_each_command_that_much_later(
    node_processes, model, rng, delay_steps
):
    steps = 60
    u = lockstep_commands(model, np.zeros(model.n), steps, rng)
    client = run_lockstep(node_processes, u, ["-p", f"command_delay:={delay_steps * DT}"])
    applied = applied_over_steps(client, model.n, steps)
    # The command answering state k is applied over step k + d; before the first one the
    # brake holds the arm (no torque, the held state).
    np.testing.assert_array_equal(applied[:delay_steps], 0.0)
    np.testing.assert_array_equal(applied[delay_steps:], u[: steps - delay_steps])
    held = model.held_state(np.zeros(model.n))
    for k in range(delay_steps + 1):
        np.testing.assert_array_equal(state_arrays(client.states[k * DT_NS], model.n)[0], held)


def test_lockstep_drops_follow_the_seed(node_processes, model, rng):
    """The plant drops exactly the commands that CommandFaults with its seed drops."""
    steps, p, seed = 80, 0.3, int(rng.integers(0, 2**31))
    u = lockstep_commands(model, np.zeros(model.n), steps, rng)
    params = ["-p", f"command_drop_probability:={p}", "-p", f"fault_seed:={seed}"]
    client = run_lockstep(node_processes, u, params)
    reference = CommandFaults(drop_probability=p, seed=seed)
    kept = [reference.put(0, np.zeros(1)) for _ in range(steps)]
    assert 0 < sum(kept) < steps
    applied = applied_over_steps(client, model.n, steps)
    latest = np.zeros(model.n)  # the brake until the first kept command
    for k in range(steps):
        latest = u[k] if kept[k] else latest
        np.testing.assert_array_equal(applied[k], latest)
    assert client.last_diagnostics("dropped") == str(steps - sum(kept))


def set_parameter(client: PlantClient, process: NodeProcess, name: str, value) -> object:
    """Set one plant parameter through its service; the SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    service = client.node.create_client(SetParameters, "/plant_node/set_parameters")
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    client.wait(service.service_is_ready, process)
    future = service.call_async(request)
    client.wait(future.done, process)
    client.node.destroy_client(service)
    return future.result().results[0]


def test_realtime_all_commands_dropped_trips_the_watchdog(node_processes, model):
    """Drop probability 1 set mid-run: the safe torque after command_timeout; 0: recovery."""
    n = model.n
    u = model.gravity(np.zeros(n)) + np.array([0.5, -0.3])
    safe = np.array([-1.0, -4.0])
    with rclpy_context() as context:
        client = PlantClient(context, lambda _stamp, _msg: client.send(u))
        plant = node_processes.start(
            MODULE,
            ["-p", "command_timeout:=0.1", "-p", f"safe_torque:={safe.tolist()}", *FREE_JOINTS],
        )
        client.wait(lambda: np.array_equal(last_motors(client, n), u), plant)
        refused = set_parameter(client, plant, "command_drop_probability", 1.5)
        assert not refused.successful and "command_drop_probability" in refused.reason
        assert set_parameter(client, plant, "command_drop_probability", 1.0).successful
        client.wait(lambda: np.array_equal(last_motors(client, n), safe), plant)
        client.wait(lambda: client.last_diagnostics("watchdog_tripped") == "true", plant)
        dropped = int(client.last_diagnostics("dropped"))
        assert set_parameter(client, plant, "command_drop_probability", 0.0).successful
        client.wait(lambda: np.array_equal(last_motors(client, n), u), plant)
        client.wait(lambda: client.last_diagnostics("watchdog_tripped") == "false", plant)
        assert plant.stop() == 0, plant.output()
        client.close()
    assert dropped > 0
    output = plant.output()
    assert "command watchdog tripped" in output and "command watchdog recovered" in output
    assert "fault injection: command_delay 0 s, command_drop_probability 1" in output
