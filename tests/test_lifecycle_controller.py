"""The controller nodes' managed lifecycle, driven through the lifecycle_msgs services.

A controller started with ``autostart:=false`` waits in ``unconfigured``; the test node (its
own rclpy Context and ROS domain) plays plant and trajectory (``test_controller_node``'s
LoopDriver) and calls ``change_state`` with :class:`sea_bringup_scripts.lifecycle_client.
LifecycleClient`. Commands carry no stamp, but one publisher's messages arrive in order: a
command published for a state sent while inactive would arrive before the one of the state
sent after the activation, so "exactly one new command, equal to that state's" proves that
none was published while inactive. Timeouts only bound hangs.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from ros_helpers import node_processes, rclpy_context, ros_domain, ros_env
from test_controller_node import (
    DT,
    DT_NS,
    EXIT_TIMEOUT_S,
    MODULE,
    NO_LIMITS,
    START_TIMEOUT_S,
    ClosedLoop,
    LoopDriver,
    ros_arguments,
)

from sea_bringup_scripts.lifecycle_client import LifecycleClient, LifecycleError
from sea_controller import make_controller
from sea_controller.controller_node import KEY_LIFECYCLE, NODE_NAMES
from sea_plant import SeaParams

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]


class ManagedController:
    """A controller process started unconfigured, its loop driver and a lifecycle client."""

    def __init__(self, context, node_processes, kind: str) -> None:
        params = {**NO_LIMITS, "autostart": False, "wait_for_reference": True}
        params["diagnostics_period"] = 0.05
        argv = [sys.executable, "-m", MODULE, "--controller", kind, "--ros-args"]
        self.process = node_processes.start_argv(
            argv + ros_arguments(params), name=NODE_NAMES[kind]
        )
        self.name = f"/{NODE_NAMES[kind]}"
        self.driver = LoopDriver(context, kind, self.process)
        self.lifecycle = LifecycleClient(context, "lifecycle_test_manager")
        assert self.lifecycle.wait_for_node(self.name, START_TIMEOUT_S), self.process.output()

    def change(self, transition: str) -> str:
        return self.lifecycle.change_state(self.name, transition, START_TIMEOUT_S)

    def wait_diagnostic_state(self, label: str) -> None:
        self.driver.wait(lambda: self.driver.last_diagnostic(KEY_LIFECYCLE) == label)

    def send_silent_states(self, loop: ClosedLoop, steps: range) -> None:
        """States and references while the node must not answer; the arm does not move."""
        for k in steps:
            loop_stamp = k * DT_NS
            self.driver.send_reference(loop_stamp, loop.reference(loop_stamp))
            self.driver.send_state(loop_stamp, loop.x)

    def close(self) -> None:
        self.lifecycle.close()
        self.driver.close()


@pytest.fixture
def managed(node_processes):
    """``start(kind) -> ManagedController``, closed at teardown."""
    started = []
    with rclpy_context() as context:

        def start(kind: str) -> ManagedController:
            controller = ManagedController(context, node_processes, kind)
            started.append(controller)
            return controller

        try:
            yield start
        finally:
            for controller in started:
                controller.close()


@pytest.mark.parametrize("kind", ["dsc", "adaptive"])
def test_commands_only_while_active_and_activation_is_bumpless(managed, kind, rng):
    node = managed(kind)
    driver = node.driver
    assert node.lifecycle.get_state(node.name) == "unconfigured"
    assert node.change("configure") == "inactive"
    driver.wait_ready()
    node.wait_diagnostic_state("inactive")
    loop = ClosedLoop(kind, rng)

    # Inactive: states and references are not answered.
    node.send_silent_states(loop, range(0, 20))
    assert node.change("activate") == "active"
    node.wait_diagnostic_state("active")
    # The first command after the activation answers the first state sent after it.
    loop.run(driver, range(20, 80), rng)
    assert len(driver.commands) == 60

    # Deactivated: nothing more, while the states go on. The test plant's brake holds the arm
    # at rest where the reference ends (0.21 s), so that the loop resumes without an error.
    assert node.change("deactivate") == "inactive"
    node.wait_diagnostic_state("inactive")
    pause = range(80, 280)  # 0.2 s of states without commands
    loop.x = loop.plant.held_state(loop.reference(pause.stop * DT_NS)[0])
    node.send_silent_states(loop, pause)

    # Re-activated: the first command equals a freshly started controller's for that state.
    assert node.change("activate") == "active"
    k = pause.stop
    stamp = k * DT_NS
    continued = loop.controller.step(stamp * 1e-9, loop.x, loop.reference(stamp))
    fresh = make_controller(kind, SeaParams(), {}, DT)
    expected = fresh.step(stamp * 1e-9, loop.x, loop.reference(stamp))
    driver.send_reference(stamp, loop.reference(stamp))
    driver.send_state(stamp, loop.x)
    u = driver.next_command(60)
    assert len(driver.commands) == 61  # none for the states sent while inactive
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-9)
    # A controller carrying its filters over the pause would have given another torque.
    assert np.max(np.abs(continued - expected)) > 1e-6
    # And the node goes on from there as the fresh controller does.
    loop.controller = fresh
    loop.x = loop.integrator.step(loop.x, u)
    loop.run(driver, range(k + 1, k + 30), rng)

    for transition in ("deactivate", "cleanup", "shutdown"):
        node.change(transition)
    assert node.process.popen.wait(timeout=EXIT_TIMEOUT_S) == 0, node.process.output()


def test_refused_transition_names_the_node_and_the_transition(managed):
    node = managed("bc")
    with pytest.raises(LifecycleError) as raised:
        node.change("activate")  # not from unconfigured
    assert raised.value.node == node.name and raised.value.transition == "activate"
    assert "now unconfigured" in str(raised.value)
    assert node.change("shutdown") == "finalized"
    assert node.process.popen.wait(timeout=EXIT_TIMEOUT_S) == 0, node.process.output()


def test_diagnostics_timer_event_queued_before_a_cleanup_does_nothing_after_it():
    """As the plant's: rclpy's EventsExecutor may run the diagnostics timer's event after the
    cleanup that destroyed the timer and the publisher; it must then be a no-op."""
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from sea_controller.controller_node import ControllerNode

    with rclpy_context() as context:
        node = ControllerNode(
            "dsc", context=context, parameter_overrides=[Parameter("autostart", value=False)]
        )
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        node.publish_diagnostics()  # the late event: nothing raised
        node.destroy_node()
