"""The closed loop's three nodes in one process, one thread, one executor (``sea run --composed``).

``python -m sea_bringup_scripts.composed --controller dsc --ros-args --params-file FILE ...``
(``ros2 run sea_bringup_scripts composed_loop ...``) builds the plant, trajectory and controller
nodes in one rclpy context and runs them in one executor, which the plant's real-time loop
services between its deadlines (:meth:`sea_plant.plant_node.PlantNode.spin`), much like a ROS 2
component container. Names, topics, parameters and the parameter file's sections are those of
the separate nodes, so the rest of the graph (the recorder, ``sea run``'s watcher, a replay)
cannot tell the difference.

Why: on a 2-core machine the loop as three processes ran five Python interpreters for 1.6
cores (README, Performance), and each hop between processes costs a wake-up of another
process. In one process a state is delivered to the controller by Fast DDS's intra-process
path and answered within the same thread, with no context switch; what remains is rclpy's
serialisation and the executor. The price: the three nodes share one interpreter, so a slow
callback of one delays the others, and a crash takes all three down (``sea run`` then stops
the run, as for any node).

Node-specific parameters go in a parameter file with one section per node name (a ``-p`` on
the command line would be set on all three nodes).
"""

from __future__ import annotations

import argparse
import sys

from rclpy.node import Node

from sea_controller import NODE_NAMES
from sea_controller.controller_node import ControllerNode
from sea_plant.plant_node import PlantNode
from sea_plant.ros_common import make_executor, run_node
from sea_plant.ros_params import strip_ros_args
from sea_trajectory.trajectory_node import TrajectoryNode

NAME = "composed_loop"


class ComposedLoop:
    """The three nodes of the loop, built in the controller, trajectory, plant order.

    The subscribers come first so that they exist when the plant publishes its first state.
    The controller before the trajectory node: the executor then runs the controller's state
    callback first, and the plant's command callback comes before the window the trajectory
    node publishes on every ``window_stride``-th state and the controller's reading of it
    (0.2-0.3 ms in the one thread). Measured on 2026-12-22, six pairs of 15 s real-time
    composed runs, the other order each time right after: missed cycles 0.04-1.4 % against
    0.2-7.9 %, latency p99 0.63-0.82 against 0.71-1.15 ms.
    """

    def __init__(self, kind: str) -> None:
        self.nodes: list[Node] = []
        try:
            self.nodes.append(ControllerNode(kind))
            self.nodes.append(TrajectoryNode())
            self.plant = PlantNode()
        except BaseException:
            self.destroy_node()
            raise
        self.nodes.append(self.plant)

    def spin(self) -> None:
        """Run every node in one executor, paced by the plant's loop, until stopped."""
        executor = make_executor(self.plant.context)
        for node in self.nodes[:-1]:
            executor.add_node(node)
        self.plant.spin(executor)

    def destroy_node(self) -> None:
        """Destroy the nodes, last built first (the name :func:`run_node` calls)."""
        while self.nodes:
            self.nodes.pop().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point: ``--controller dsc|bc|adaptive`` and ROS arguments; exit code as a node's.

    0 after SIGINT/SIGTERM, 2 when a node's parameter is invalid (one line naming it).
    """
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog=NAME,
        description="The plant, trajectory and controller nodes in one process and executor.",
        epilog="Parameters: those of plant_node, trajectory_node and the controller node, each "
        "in its node's section of a --params-file (see their --help).",
    )
    parser.add_argument("--controller", choices=sorted(NODE_NAMES), default="dsc")
    kind = parser.parse_args(strip_ros_args(NAME, argv)[1:]).controller
    return run_node(NODE_NAMES[kind], lambda: ComposedLoop(kind), ComposedLoop.spin, argv)


if __name__ == "__main__":
    sys.exit(main())
