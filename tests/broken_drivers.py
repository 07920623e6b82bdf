"""Small lifecycle driver nodes for ``sea check-driver``: a conforming one and broken ones.

``python tests/broken_drivers.py --fault FAULT --ros-args ...`` runs a node named
``plant_node`` that stands in for the plant as ``docs/driver_interface.md`` says, except for
the one contract rule its ``--fault`` breaks (``none``: none). No physics: the joints stay at
zero and the motor effort is the torque applied. Stamps are ``t0 + k dt`` from the first
activation, published on a 1 ms timer that catches up on missed periods (as the plant's loop
does), so that a loaded machine does not change the rate.

Faults
------
none            conforms
wrong_names     names ``j1.., m1..`` instead of ``joint1.., motor1..``
no_watchdog     keeps applying the last command when commands stop
wrong_rate      publishes at 100 Hz (stamps 10 ms apart)
nan_accepted    applies a NaN command (no finite check)
torque_inactive applies commands while inactive too
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sea_plant.ros_common import StopRequest, reliable_qos, stamp_msg

FAULTS = ("none", "wrong_names", "no_watchdog", "wrong_rate", "nan_accepted", "torque_inactive")
N = 2
#: Wall time the process stays up after ``shutdown``, s (see controller_node).
SHUTDOWN_LINGER_S = 0.2


class TestDriver(LifecycleNode):
    """A 2-joint driver node with one deliberate fault (see the module docstring)."""

    def __init__(self, fault: str) -> None:
        super().__init__("plant_node")
        self.fault = fault
        self.autostart = self.declare_parameter("autostart", True).value
        self.timeout_ns = round(self.declare_parameter("command_timeout", 0.02).value * 1e9)
        self.dt_ns = 10_000_000 if fault == "wrong_rate" else 1_000_000
        prefixes = ("j", "m") if fault == "wrong_names" else ("joint", "motor")
        self.names = [f"{p}{i + 1}" for p in prefixes for i in range(N)]
        self.active = False
        self.finalized = False
        self.command = [0.0] * N
        self.last_command_ns: int | None = None
        self.t0_ns: int | None = None
        self.steps = 0
        self.configured = False

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.publisher = self.create_publisher(JointState, "joint_states", reliable_qos(1000))
        self.subscription = self.create_subscription(
            Float64MultiArray, "torque_command", self._on_command, reliable_qos(10)
        )
        self.timer = self.create_timer(1e-3, self._tick)
        self.configured = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.t0_ns is None:  # the clock starts on the first activation
            self.t0_ns = self.get_clock().now().nanoseconds
        self.active = True
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.configured:
            self.destroy_publisher(self.publisher)
            self.destroy_subscription(self.subscription)
            self.destroy_timer(self.timer)
            self.configured = False
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.on_cleanup(state)
        self.finalized = True
        return TransitionCallbackReturn.SUCCESS

    def _on_command(self, msg: Float64MultiArray) -> None:
        if len(msg.data) != N:
            return
        if self.fault != "nan_accepted" and not all(math.isfinite(v) for v in msg.data):
            return
        self.command = list(msg.data)
        self.last_command_ns = self.get_clock().now().nanoseconds

    def _applied(self, now_ns: int) -> list[float]:
        if not self.active and self.fault != "torque_inactive":
            return [0.0] * N
        if self.last_command_ns is None:
            return [0.0] * N
        if self.fault != "no_watchdog" and now_ns - self.last_command_ns > self.timeout_ns:
            return [0.0] * N
        return self.command

    def _tick(self) -> None:
        if self.t0_ns is None:
            return
        now = self.get_clock().now().nanoseconds
        while self.t0_ns + self.steps * self.dt_ns <= now:
            stamp = self.t0_ns + self.steps * self.dt_ns
            msg = JointState(
                name=self.names,
                position=[0.0] * (2 * N),
                velocity=[0.0] * (2 * N),
                effort=[0.0] * N + self._applied(stamp),
            )
            msg.header.stamp = stamp_msg(stamp)
            self.publisher.publish(msg)
            self.steps += 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fault", choices=FAULTS, default="none")
    fault = parser.parse_args(remove_ros_args(sys.argv)[1:]).fault
    rclpy.init()
    try:
        node = TestDriver(fault)
        if node.autostart:
            node.trigger_configure()
            node.trigger_activate()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stop = StopRequest()
        while not (stop.requested or node.finalized) and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if node.finalized:  # the shutdown response is in flight: let DDS deliver it
            time.sleep(SHUTDOWN_LINGER_S)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
