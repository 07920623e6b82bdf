"""The managed lifecycle of plant_node and of the driver skeleton (driver_node), as processes.

Each node is started with ``autostart:=false`` and driven through its ``lifecycle_msgs``
services (``change_state``, ``get_state``) from an in-process test node, in its own Context
and ROS domain. What is checked, for both executables where it is shared: the states go
unconfigured -> inactive -> active -> inactive -> unconfigured -> finalized (the process then
exits 0); torque commands received while inactive are counted and not applied (the motor
effort stays 0, the arm held); while active the effort follows the command; deactivate brings
it to 0 and holds the arm; a bad parameter still exits 2. Timeouts only bound hangs.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import TransitionCallbackReturn
from ros_helpers import (
    NodeProcess,
    assert_exits_naming_parameter,
    node_processes,
    rclpy_context,
    ros_domain,
    ros_env,
    wait_connected,
)
from sensor_msgs.msg import JointState
from test_plant_node import DT_NS, HOLD_TIMEOUT, RUN_TIMEOUT_S, PlantClient, state_arrays

from sea_plant import SeaModel, SeaParams
from sea_plant.ros_common import stamp_ns
from sea_plant.safety import NOT_ACTIVE, CommandWatchdog, TorqueGate, TorqueLimiter

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

#: The executables with plant_node's contract, by module, and their node names.
NODES = {"sea_plant.plant_node": "plant_node", "sea_plant.driver": "driver_node"}
MANAGED = ["-p", "autostart:=false"]
#: The node's topics the test subscribes to in both modes (/clock is lockstep only).
TOPICS = ("/joint_states", "/diagnostics")
#: States received in each phase before its checks (50 ms of the 1 kHz loop).
PHASE_STATES = 50
#: Commands sent while inactive, in each of the two inactive phases.
IGNORED_PER_PHASE = 4


class LifecycleClient(PlantClient):
    """:class:`PlantClient` plus the lifecycle services of the node under test.

    The change_state client is made before the get_state one: a get_state answer proves the
    node has matched both (announcements are processed in creation order), so no transition
    request is lost to a half-made match; get_state requests are repeated until answered.
    """

    def __init__(self, context, node_name: str, on_state=None) -> None:
        super().__init__(context, on_state)
        self.name = node_name
        self.messages: list[JointState] = []  # every joint_states message, repeats included
        self._change = self.node.create_client(ChangeState, f"/{node_name}/change_state")
        self._get = self.node.create_client(GetState, f"/{node_name}/get_state")

    def _state(self, msg: JointState) -> None:
        self.messages.append(msg)
        super()._state(msg)

    def _call(self, client, request, process: NodeProcess, retry_s: float | None):
        """The response to ``request``, re-sent every ``retry_s`` s until one comes (if set)."""
        self.wait(client.service_is_ready, process)
        futures, sent = [], [-math.inf]

        def answered() -> bool:
            if any(f.done() for f in futures):
                return True
            if not futures or (retry_s is not None and time.monotonic() - sent[0] > retry_s):
                sent[0] = time.monotonic()
                futures.append(client.call_async(request))
            return False

        self.wait(answered, process)
        return next(f.result() for f in futures if f.done())

    def state(self, process: NodeProcess) -> str:
        """Label of the node's current lifecycle state."""
        return self._call(self._get, GetState.Request(), process, 0.5).current_state.label

    def transition(self, label: str, process: NodeProcess) -> bool:
        """Request the transition ``label`` (e.g. ``"configure"``); whether it succeeded."""
        request = ChangeState.Request()
        request.transition.label = label
        return self._call(self._change, request, process, None).success

    def connect(self, process: NodeProcess) -> None:
        """Wait for both sides of the topic matches (once the node is configured)."""
        assert wait_connected(
            self.node,
            self.executor,
            f"/{self.name}",
            [self.pub, *(s for s in self.node.subscriptions if s.topic_name in TOPICS)],
            RUN_TIMEOUT_S,
            alive=lambda: process.running,
        ), process.output()


@pytest.fixture
def model() -> SeaModel:
    return SeaModel(SeaParams())


def motors(msg: JointState, n: int) -> np.ndarray:
    return np.array(msg.effort[n:])


# -- the core: TorqueGate (no ROS) ----------------------------------------------------------------
def test_torque_gate_applies_torque_only_while_active_after_a_valid_command(rng):
    """Random transitions, commands and steps: zero torque unless active and released."""
    n, dt_ns, limit, rate = 2, 1_000_000, 5.0, 1000.0
    gate = TorqueGate(TorqueLimiter(limit, rate, dt_ns * 1e-9, n=n), CommandWatchdog(0.01))
    # The same limiter and watchdog, driven as the gate should drive them.
    limiter, watchdog = TorqueLimiter(limit, rate, dt_ns * 1e-9, n=n), CommandWatchdog(0.01)
    active = released = False
    latest, counts = np.zeros(n), {"commands": 0, "ignored": 0, "rejected": 0}
    now = 0
    events = ["activate", "deactivate", "valid", "invalid", "step"]
    for event in rng.choice(events, size=3000, p=[0.02, 0.02, 0.3, 0.06, 0.6]):
        if event == "activate":
            gate.activate()
            active = True
        elif event == "deactivate":
            gate.deactivate()
            active = released = False
            limiter.reset(None)
        elif event in ("valid", "invalid"):
            u = rng.uniform(-2 * limit, 2 * limit, n)
            if event == "invalid":
                u = u[:1] if rng.uniform() < 0.5 else np.where([True, False], np.nan, u)
            reason = gate.receive(u, now)
            counts["commands"] += 1
            if not active:
                assert reason == NOT_ACTIVE
                counts["ignored"] += 1
            elif event == "invalid":
                assert reason is not None and reason != NOT_ACTIVE
                counts["rejected"] += 1
            else:
                assert reason is None
                latest, released = u, True
                watchdog.feed(now)
        else:
            now += dt_ns
            applied = gate.torque(now)
            assert gate.braked == (not released)
            if released:
                expected = limiter.apply(watchdog.command(now, latest)[0])
                np.testing.assert_array_equal(applied, expected)
            else:
                np.testing.assert_array_equal(applied, 0.0)
            np.testing.assert_array_equal(gate.applied, applied)
        if not active:
            np.testing.assert_array_equal(gate.applied, 0.0)
    assert counts == {"commands": gate.commands, "ignored": gate.ignored, "rejected": gate.rejected}
    assert gate.ignored > 0 and gate.rejected > 0 and gate.limiter.samples > 0


@pytest.mark.parametrize("module", list(NODES))
def test_transitions_apply_torque_only_while_active(node_processes, model, module):
    n, name = model.n, NODES[module]
    q0 = np.array([0.3, -0.2])
    held = model.held_state(q0)
    u = model.gravity(q0) + np.array([0.4, -0.3])  # within torque_limit: applied bit for bit
    with rclpy_context() as context:
        client = LifecycleClient(context, name)
        node = node_processes.start(
            module, [*MANAGED, *HOLD_TIMEOUT, "-p", f"initial_position:={q0.tolist()}"]
        )
        assert client.state(node) == "unconfigured"
        assert client.transition("configure", node)
        assert client.state(node) == "inactive"
        client.connect(node)
        for _ in range(IGNORED_PER_PHASE):
            client.send(u)
        client.wait(lambda: client.last_diagnostics("ignored") == str(IGNORED_PER_PHASE), node)
        assert client.last_diagnostics("lifecycle_state") == "inactive"
        # The clock starts at the first activation: no state before it.
        assert not client.messages

        assert client.transition("activate", node)
        assert client.state(node) == "active"
        client.wait(lambda: len(client.states) >= PHASE_STATES, node)
        braked = dict(client.states)  # the commands of the inactive phase were not applied
        client.send(u)
        client.wait(lambda: np.array_equal(motors(client.messages[-1], n), u), node)
        client.wait(lambda: client.last_diagnostics("lifecycle_state") == "active", node)
        active_end = len(client.messages) - 1  # from the state that showed u

        assert client.transition("deactivate", node)
        assert client.state(node) == "inactive"
        deactivated = len(client.messages)
        for _ in range(IGNORED_PER_PHASE):
            client.send(u)
        client.wait(lambda: len(client.messages) >= deactivated + PHASE_STATES, node)
        client.wait(lambda: client.last_diagnostics("ignored") == str(2 * IGNORED_PER_PHASE), node)
        after = client.messages[active_end:]

        assert client.transition("cleanup", node)
        assert client.state(node) == "unconfigured"
        # Cleanup destroys the topics: joint_states loses its publisher.
        client.wait(lambda: client.node.count_publishers("/joint_states") == 0, node)
        assert client.transition("shutdown", node)
        assert node.popen.wait(timeout=RUN_TIMEOUT_S) == 0, node.output()
        client.close()

    for msg in braked.values():
        x, effort = state_arrays(msg, n)
        np.testing.assert_array_equal(effort[n:], 0.0)
        np.testing.assert_array_equal(x, held)
    # Inactive again: the effort drops to 0 and stays there, the arm locked where it is.
    last_torque = max(i for i, msg in enumerate(after) if motors(msg, n).any())
    inactive = after[last_torque + 1 :]
    assert len(inactive) >= PHASE_STATES - 1
    x_held = state_arrays(inactive[0], n)[0]
    np.testing.assert_array_equal(x_held[n : 2 * n], 0.0)  # link velocities
    np.testing.assert_array_equal(x_held[3 * n :], 0.0)  # motor velocities
    for msg in inactive:
        x, effort = state_arrays(msg, n)
        np.testing.assert_array_equal(effort[n:], 0.0)
        np.testing.assert_array_equal(x, x_held)
    # One clock through active and inactive: stamps one period apart (bar states lost).
    stamps = np.array([stamp_ns(m.header.stamp) for m in client.messages])
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(stamps) % DT_NS == 0)


def test_lockstep_plant_steps_only_while_active(node_processes, model):
    n, steps = model.n, 20
    u = model.gravity(np.zeros(n))
    answering = {"on": True}
    with rclpy_context() as context:

        def answer(stamp: int, _msg) -> None:
            if answering["on"] and stamp < steps * DT_NS:
                client.send(u)

        client = LifecycleClient(context, "plant_node", answer)
        plant = node_processes.start("sea_plant.plant_node", [*MANAGED, "-p", "mode:=lockstep"])
        assert client.transition("configure", plant)
        client.connect(plant)
        answering["on"] = False
        for _ in range(IGNORED_PER_PHASE):
            client.send(u)
        client.wait(lambda: client.last_diagnostics("ignored") == str(IGNORED_PER_PHASE), plant)
        assert not client.messages  # no state, no step before the first activation

        answering["on"] = True
        assert client.transition("activate", plant)
        client.wait(lambda: steps * DT_NS in client.states, plant)
        assert client.transition("deactivate", plant)
        for _ in range(IGNORED_PER_PHASE):
            client.send(u)
        # Inactive: the state t_K is re-sent with motor effort 0 and nothing steps.
        client.wait(lambda: not motors(client.messages[-1], n).any(), plant)
        client.wait(lambda: client.last_diagnostics("ignored") == str(2 * IGNORED_PER_PHASE), plant)
        assert max(client.states) == steps * DT_NS
        assert client.last_diagnostics("steps") == str(steps)

        assert client.transition("activate", plant)
        client.send(u)  # active again: one command, one step
        client.wait(lambda: (steps + 1) * DT_NS in client.states, plant)
        assert client.transition("shutdown", plant)  # from active
        assert plant.popen.wait(timeout=RUN_TIMEOUT_S) == 0, plant.output()
        client.close()

    assert sorted(client.states) == [k * DT_NS for k in range(steps + 2)]
    resent = [m for m in client.messages if stamp_ns(m.header.stamp) == steps * DT_NS]
    assert not motors(resent[-1], n).any()
    assert client.clock == sorted(client.clock)


@pytest.mark.parametrize("module", list(NODES))
def test_autostart_activates_and_shutdown_from_active_exits_0(node_processes, model, module):
    with rclpy_context() as context:
        client = LifecycleClient(context, NODES[module])
        node = node_processes.start(module)
        assert client.state(node) == "active"
        client.wait_ready(node)
        client.wait(lambda: client.last_diagnostics("lifecycle_state") == "active", node)
        assert client.transition("shutdown", node)
        assert node.popen.wait(timeout=RUN_TIMEOUT_S) == 0, node.output()
        client.close()


@pytest.mark.parametrize("module", list(NODES))
@pytest.mark.parametrize(
    ("param", "name"),
    [
        ("torque_limit:=0.0", "torque_limit"),
        ("safe_torque:=[25.0, 0.0]", "safe_torque[0]"),
        ("link_mass:=[1.0]", "link_mass"),
        ("autostart:=3", "autostart"),
    ],
)
def test_bad_parameter_exits_2_in_both_autostart_modes(node_processes, module, param, name):
    # A parameter given twice takes its first value: the bad autostart is tried once.
    modes = [[]] if name == "autostart" else [["-p", "autostart:=true"], MANAGED]
    for autostart in modes:
        node = node_processes.start(module, [*autostart, "-p", param])
        assert_exits_naming_parameter(node, name, RUN_TIMEOUT_S)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_timer_events_queued_before_a_cleanup_do_nothing_after_it(mode):
    """rclpy's EventsExecutor runs a timer event queued before the transition that destroyed
    the timer: after a cleanup, the plant's hold and diagnostics callbacks must be no-ops (a
    lockstep ``sea run`` lost its plant to "'NoneType' object has no attribute 'publish'")."""
    from rclpy.parameter import Parameter

    from sea_plant.plant_node import PlantNode

    with rclpy_context() as context:
        node = PlantNode(
            context=context,
            parameter_overrides=[
                Parameter("mode", value=mode),
                Parameter("autostart", value=False),
            ],
        )
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        node._hold()  # the late events: nothing to publish on, nothing raised
        node._publish_diagnostics()
        node.destroy_node()
