"""Faults the plant and the driver skeleton detect themselves (issue 12): interlocks.

- Two commanders: a second publisher on ``torque_command`` makes the node apply the safe
  torque, refuse every command and report ERROR until one remains
  (``allow_multiple_commanders`` lets several through, reported as WARN).
- A link beyond its trip range (``joint_position_min/max`` and ``joint_position_margin``):
  brake, ERROR, commands refused until re-activated; the range narrows at run time only.
- A real-time loop that fell behind its clock by more than ``command_timeout`` (a stopped
  process): brake, the clock re-anchored (the stamps jump to the present), ERROR, and the
  ``sea run`` warning from its statistics.

Each test runs ``plant_node`` and ``driver_node`` (the same ROS code, sea_plant.actuator_node)
as processes against an in-process client; the core (:class:`~sea_plant.safety.TorqueGate`
and its interlocks) is tested without ROS.
"""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_helpers import NodeProcess, node_processes, rclpy_context, ros_domain, ros_env
from std_msgs.msg import Float64MultiArray
from test_lifecycle_plant import LifecycleClient
from test_plant_node import (
    DT,
    DT_NS,
    HOLD_TIMEOUT,
    LOOP_QOS,
    PlantClient,
    command,
    last_motors,
    motor_efforts,
)

from sea_bringup_scripts.bringup import stall_warning
from sea_plant import SeaModel, SeaParams
from sea_plant.safety import (
    CommanderCheck,
    CommandWatchdog,
    JointLimits,
    TorqueGate,
    TorqueLimiter,
    clock_jump_left,
    stall_periods,
)
from sea_plant.validation import ParameterError

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

#: The executables with plant_node's real-time contract, and their node names.
NODES = {"sea_plant.plant_node": "plant_node", "sea_plant.driver": "driver_node"}
ERROR = int.from_bytes(DiagnosticStatus.ERROR, "little")
#: How long the stall test stops the node's process, s (25 command_timeouts).
STOP_S = 0.5
WARN = int.from_bytes(DiagnosticStatus.WARN, "little")


@pytest.fixture
def model() -> SeaModel:
    return SeaModel(SeaParams())


@pytest.fixture(params=sorted(NODES), ids=["driver", "plant"])
def module(request) -> str:
    return request.param


def set_parameter(client: PlantClient, process: NodeProcess, node: str, name: str, value):
    """Set one parameter of ``node`` through its service; the SetParametersResult."""
    service = client.node.create_client(SetParameters, f"/{node}/set_parameters")
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    client.wait(service.service_is_ready, process)
    future = service.call_async(request)
    client.wait(future.done, process)
    client.node.destroy_client(service)
    return future.result().results[0]


# -- the core -------------------------------------------------------------------------------------
def gate(n: int = 2, safe=None) -> TorqueGate:
    return TorqueGate(TorqueLimiter(100.0, 1e9, 1e-3, n=n), CommandWatchdog(1.0, safe))


def test_several_commanders_apply_the_safe_torque_and_refuse_commands_until_one_remains(rng):
    safe = rng.uniform(-1.0, 1.0, 2)
    g = gate(safe=safe)
    g.activate()
    u = rng.uniform(-5.0, 5.0, 2)
    g.commanders.update(1)
    assert g.receive(u, 0) is None
    np.testing.assert_array_equal(g.torque(0), u)
    for count in (2, 3):
        g.commanders.update(count)
        rogue = rng.uniform(-5.0, 5.0, 2)
        assert "publishers on torque_command" in g.receive(rogue, 1)
        np.testing.assert_array_equal(g.torque(1), safe)
    assert g.interlocked == 2 and g.commanders.faults == 1
    assert g.commanders.pop_events() == [(1, 2)]  # 2 -> 3 is no new fault
    g.commanders.update(1)
    assert g.commanders.pop_events() == [(3, 1)]
    # The last command before the fault is not applied again: only a new one.
    assert g.receive(-u, 2) is None
    np.testing.assert_array_equal(g.torque(2), -u)


def test_several_commanders_allowed_pass_every_command(rng):
    g = gate()
    g.commanders = CommanderCheck(allow_multiple=True)
    g.activate()
    g.commanders.update(2)
    assert g.commanders.several and not g.commanders.blocking
    for _ in range(5):
        u = rng.uniform(-5.0, 5.0, 2)
        assert g.receive(u, 0) is None
        np.testing.assert_array_equal(g.torque(0), u)


# -- the nodes ------------------------------------------------------------------------------------
def test_second_commander_gets_the_safe_torque_and_error_until_it_leaves(
    node_processes, module, model
):
    n = model.n
    u = model.gravity(np.zeros(n)) + np.array([0.5, -0.3])
    rogue_u = np.array([7.0, -6.0])  # within the limits: only the interlock keeps it out
    safe = np.array([-1.0, 2.0])
    node = NODES[module]
    with rclpy_context() as context:
        rogue = {"pub": None}

        def answer(_stamp: int, _msg) -> None:
            client.send(u)
            if rogue["pub"] is not None:
                rogue["pub"].publish(command(rogue_u))

        client = PlantClient(context, answer)
        rogue_node = rclpy.create_node("rogue_commander", context=context)
        client.executor.add_node(rogue_node)
        # The safe torque lets the arm fall: no joint limit in this test.
        free = ["-p", "joint_position_margin:=1000.0"]
        process = node_processes.start(
            module, [*HOLD_TIMEOUT, *free, "-p", f"safe_torque:={safe.tolist()}"]
        )
        client.wait(
            lambda: (
                np.array_equal(client.states[max(client.states)].effort[n:], u)
                if client.states
                else False
            ),
            process,
        )
        first_u = max(client.states)
        rogue["pub"] = rogue_node.create_publisher(Float64MultiArray, "torque_command", LOOP_QOS)
        # Reported at once (not only at the next 1 Hz report).
        client.wait(lambda: client.levels and client.levels[-1] == ERROR, process)
        assert client.last_diagnostics("commanders") == "2"
        client.wait(
            lambda: np.array_equal(client.states[max(client.states)].effort[n:], safe), process
        )
        blocked_until = max(client.states)
        # A deliberate hand-over: both commanders' torques are applied, reported as WARN.
        assert set_parameter(client, process, node, "allow_multiple_commanders", True).successful
        client.wait(lambda: client.levels[-1] == WARN, process)
        client.wait(
            lambda: any(
                np.array_equal(m.effort[n:], rogue_u)
                for s, m in client.states.items()
                if s > blocked_until
            ),
            process,
        )
        assert set_parameter(client, process, node, "allow_multiple_commanders", False).successful
        client.wait(lambda: client.levels[-1] == ERROR, process)
        rogue_node.destroy_publisher(rogue["pub"])
        rogue["pub"] = None
        client.wait(lambda: client.last_diagnostics("commanders") == "1", process)
        assert client.levels[-1] != ERROR
        client.wait(
            lambda: np.array_equal(client.states[max(client.states)].effort[n:], u), process
        )
        assert process.stop() == 0, process.output()
        rogue_node.destroy_node()
        client.close()

    stamps, efforts = motor_efforts(client, n)
    # While refused, the applied torque goes from u to the safe torque (ramp, between the two)
    # and never shows the rogue's.
    refused = (stamps > first_u) & (stamps <= blocked_until)
    lo, hi = np.minimum(u, safe), np.maximum(u, safe)
    assert np.all((efforts[refused] >= lo) & (efforts[refused] <= hi))
    assert not np.any(np.all(efforts[stamps <= blocked_until] == rogue_u, axis=1))
    output = process.output()
    assert "2 publishers on torque_command: applying the safe torque" in output
    assert "commands are applied again" in output


# -- joint limits ---------------------------------------------------------------------------------
def test_joint_limits_trip_beyond_the_margin_only(rng):
    n = 3
    q_min = rng.uniform(-3.0, -0.5, n)
    q_max = rng.uniform(0.5, 3.0, n)
    margin = float(rng.uniform(0.0, 0.5))
    limits = JointLimits(q_min.tolist(), q_max.tolist(), margin, n)
    for _ in range(200):
        q = rng.uniform(q_min - 2 * margin - 0.1, q_max + 2 * margin + 0.1)
        outside = (q < q_min - margin) | (q > q_max + margin)
        reason = limits.error(q)
        assert (reason is None) == (not outside.any())
        for i in np.flatnonzero(outside):
            assert f"joint{i + 1} at" in reason
    assert limits.error(np.full(n, np.nan)) is not None
    assert limits.error(q_max + margin) is None  # at the bound: inside


def test_joint_limits_narrow_at_run_time_never_beyond_the_start(rng):
    start = JointLimits([-1.0], [1.0], 0.2, 2)
    narrow = start.narrowed({"joint_position_max": [0.1, 0.2], "joint_position_margin": 0.0})
    np.testing.assert_array_equal(narrow.upper, [0.1, 0.2])
    np.testing.assert_array_equal(narrow.lower, [-1.0, -1.0])
    back = start.narrowed({"joint_position_max": [1.0], "joint_position_margin": 0.2}, narrow)
    np.testing.assert_array_equal(back.upper, start.upper)
    for values in (
        {"joint_position_max": [1.3]},
        {"joint_position_min": [-1.0, -1.5]},
        {"joint_position_margin": 0.3},
    ):
        with pytest.raises(ParameterError, match="within the one set at start"):
            start.narrowed(values, narrow)
    with pytest.raises(ParameterError, match="joint_position_margin"):
        start.narrowed({"joint_position_margin": -0.1})


def test_tripped_gate_brakes_and_refuses_until_activated(rng):
    g = gate()
    g.activate()
    u = rng.uniform(-5.0, 5.0, 2)
    assert g.receive(u, 0) is None
    np.testing.assert_array_equal(g.torque(0), u)
    g.trip("joint1 beyond")
    np.testing.assert_array_equal(g.torque(1), np.zeros(2))
    assert "tripped (joint1 beyond)" in g.receive(u, 2)
    np.testing.assert_array_equal(g.torque(2), np.zeros(2))
    g.deactivate()
    g.activate()
    assert g.trip_reason is None and g.braked
    assert g.receive(u, 3) is None
    np.testing.assert_array_equal(g.torque(3), u)


def test_link_beyond_its_limits_trips_until_reactivated(node_processes, module, model):
    """Narrowed at run time around a held arm, the range leaves it outside: trip, latched."""
    n = model.n
    u = model.gravity(np.zeros(n))  # holds the arm at rest at q0 = 0
    node = NODES[module]
    start = {"joint_position_min": [-0.05, -3.0], "joint_position_max": [0.05, 3.0]}
    params = [f"{name}:={value}" for name, value in start.items()]
    with rclpy_context() as context:
        client = LifecycleClient(context, node, lambda _stamp, _msg: client.send(u))
        process = node_processes.start(
            module,
            [*HOLD_TIMEOUT, "-p", params[0], "-p", params[1], "-p", "joint_position_margin:=0.0"],
        )
        client.wait(
            lambda: (
                last_motors(client, n) is not None and np.array_equal(last_motors(client, n), u)
            ),
            process,
        )
        wider = set_parameter(client, process, node, "joint_position_max", [0.2, 3.0])
        assert not wider.successful and "within the one set at start" in wider.reason
        # Link 1 at 0 rad is now below the range's 0.01 rad.
        assert set_parameter(client, process, node, "joint_position_min", [0.01, -3.0]).successful
        client.wait(lambda: client.last_diagnostics("tripped") == "true", process)
        assert client.levels[-1] == ERROR
        assert client.last_diagnostics("joint_limit_trips") == "1"
        tripped_at = max(client.states)
        # The start's range again: the trip stays (latched) while commands keep coming.
        restored = set_parameter(
            client, process, node, "joint_position_min", start["joint_position_min"]
        )
        assert restored.successful
        client.wait(lambda: max(client.states) > tripped_at + 200 * DT_NS, process)
        latched_until = max(client.states)
        assert client.transition("deactivate", process)
        assert client.transition("activate", process)
        client.wait(lambda: np.array_equal(last_motors(client, n), u), process)
        client.wait(lambda: client.last_diagnostics("tripped") == "false", process)
        assert client.levels[-1] != ERROR
        assert process.stop() == 0, process.output()
        client.close()

    stamps, efforts = motor_efforts(client, n)
    positions = np.array([client.states[s].position for s in stamps])
    velocities = np.array([client.states[s].velocity for s in stamps])
    first_u = np.argmax(np.all(efforts == u, axis=1))
    braked = first_u + np.argmax(np.all(efforts[first_u:] == 0.0, axis=1))
    assert braked > first_u
    # From the state after the one found outside: zero torque, the arm locked where it was.
    held = (stamps >= stamps[braked]) & (stamps <= latched_until)
    assert np.count_nonzero(held) > 100
    np.testing.assert_array_equal(efforts[held], 0.0)
    np.testing.assert_array_equal(
        positions[held], np.broadcast_to(positions[braked - 1], positions[held].shape)
    )
    np.testing.assert_array_equal(velocities[held], 0.0)
    output = process.output()
    assert output.count("joint limit trip at") == 1
    assert "joint1 at" in output and "refused torque_command: tripped" in output


# -- a loop that fell behind its clock ------------------------------------------------------------
def test_stall_periods_skip_only_beyond_the_timeout(rng):
    dt, timeout = 1_000_000, 20_000_000
    for late in rng.integers(0, timeout + 1, 50):
        assert stall_periods(int(late), dt, timeout) == 0
    for late in rng.integers(timeout + 1, 10**10, 50):
        skipped = stall_periods(int(late), dt, timeout)
        assert skipped * dt <= late < (skipped + 1) * dt  # the next deadline: the latest due


def simulated_loop(ticks: list[tuple[int, int]], dt: int, timeout: int, jump_max: int):
    """The real-time loop's accounting of its lateness, on made-up clocks: per tick, how long
    the tick takes (ns, both clocks) and the step of the ROS clock after it (ns). Returns the
    ticks at which it stalled and the lateness at each tick (ns)."""
    ros = mono = steps = left = 0
    offset = 0
    stalls, lateness = [], []
    for k, (cost, step) in enumerate(ticks):
        deadline = (steps + 1) * dt
        if ros < deadline:  # waits for its deadline
            mono, ros = mono + deadline - ros, deadline
        late = ros - deadline
        left = clock_jump_left(left, (ros - mono) - offset, late, jump_max)
        offset = ros - mono
        skipped = stall_periods(late - left, dt, timeout)
        if skipped:
            stalls.append(k)
            steps += skipped
        steps += 1
        lateness.append(late)
        mono, ros = mono + cost, ros + cost + step
    return stalls, lateness


def test_a_forward_clock_step_is_caught_up_and_a_late_process_still_stalls():
    dt, timeout, jump_max = 1_000_000, 20_000_000, 1_000_000_000
    on_time = [(dt // 10, 0)] * 200
    # A 22 ms step of the system clock (the VM's, seen in CI): caught up, no stall.
    step = on_time[:50] + [(dt // 10, 22_000_000)] + on_time[51:]
    stalls, lateness = simulated_loop(step, dt, timeout, jump_max)
    assert stalls == [] and max(lateness) > timeout and lateness[-1] < dt
    # A slewed clock (5 us more per period): no stall either.
    assert simulated_loop([(dt // 10, 5_000)] * 2000, dt, timeout, jump_max)[0] == []
    # A process that falls behind by itself (ticks of 1.5 periods) stalls, clock step or not.
    slow = [(3 * dt // 2, 0)] * 200
    assert simulated_loop(slow, dt, timeout, jump_max)[0][0] == 41
    assert simulated_loop(step[:60] + slow, dt, timeout, jump_max)[0] != []
    # A step beyond the largest caught up is a stall.
    huge = on_time[:50] + [(dt // 10, 2 * jump_max)] + on_time[51:]
    assert simulated_loop(huge, dt, timeout, jump_max)[0] == [51]


def test_stall_warning_names_the_stalls(tmp_path):
    stats = tmp_path / "plant_stats.json"
    assert stall_warning(stats) is None  # lockstep: no statistics
    stats.write_text(json.dumps({"stalls": 0, "skipped_steps": 0, "stall_ms_max": 0.0}))
    assert stall_warning(stats) is None
    stats.write_text(json.dumps({"stalls": 2, "skipped_steps": 812, "stall_ms_max": 503.2}))
    warning = stall_warning(stats)
    assert "WARNING: the plant fell behind its clock 2 time(s)" in warning
    assert "503 ms" in warning and "812 periods" in warning


def test_stopped_loop_resumes_on_the_clock_with_the_brake(node_processes, module, model, tmp_path):
    """SIGSTOP for 0.5 s: the stamps jump to the present, brake, ERROR; commands resume."""
    n = model.n
    u = model.gravity(np.zeros(n))  # holds the arm at rest
    stats_file = tmp_path / "stats.json"
    with rclpy_context() as context:
        client = PlantClient(context, lambda _stamp, _msg: client.send(u))
        process = node_processes.start(module, ["-p", f"stats_output:={stats_file}"])
        client.wait(
            lambda: (
                last_motors(client, n) is not None and np.array_equal(last_motors(client, n), u)
            ),
            process,
        )
        before = max(client.states)
        process.send(signal.SIGSTOP)
        time.sleep(STOP_S)
        process.send(signal.SIGCONT)
        client.wait(lambda: client.last_diagnostics("stalls") not in (None, "0"), process)
        assert ERROR in client.levels
        client.wait(lambda: max(client.states) > before + round(STOP_S * 1e9), process)
        client.wait(lambda: np.array_equal(last_motors(client, n), u), process)
        assert process.stop() == 0, process.output()
        client.close()

    stamps, efforts = motor_efforts(client, n)
    steps = np.diff(stamps) // DT_NS
    # The stop: one jump of more than command_timeout, not a burst of late states.
    jumps = np.flatnonzero(steps > round(0.02 / DT))
    assert jumps.size >= 1
    big = jumps[np.argmax(steps[jumps])]
    assert steps[big] * DT > 0.5 * STOP_S
    resumed = big + 1 + np.argmax(np.all(efforts[big + 1 :] == u, axis=1))
    print(
        f"stopped {STOP_S} s: stamps jumped {steps[big]} periods, {jumps.size} jump(s), "
        f"the command applied again {resumed - big} states after the jump"
    )
    # The first state after it: the brake (zero torque, the arm at rest), then the command.
    after = client.states[stamps[big + 1]]
    np.testing.assert_array_equal(efforts[big + 1], 0.0)
    np.testing.assert_array_equal(after.velocity, 0.0)
    assert np.any(np.all(efforts[big + 1 :] == u, axis=1))
    stats = json.loads(stats_file.read_text())
    assert stats["stalls"] >= 1 and stats["skipped_steps"] >= steps[big] - 1
    assert "behind the clock" in process.output()
