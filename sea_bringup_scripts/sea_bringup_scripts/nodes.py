"""The one table of the suite's nodes: names, executables, modules, real-time priorities.

Every place that names a node of a run takes it from here: ``sea run``'s plan and
supervisor, the launch file; each node carries its real-time priority. The controllers' node
names are :data:`sea_controller.NODE_NAMES` (the nodes themselves read it). Free of rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sea_controller import NODE_NAMES
from sea_plant.validation import ParameterError

#: ``sea run --rt-priority``'s default, the plant's SCHED_FIFO priority: ros2_control's
#: controller_manager default (``thread_priority`` 50). Measured on this project's 2-vCPU VM
#: (README, Performance, 2026-12-22): missed cycles 0.02-0.07 % under it, 6-15 % without.
DEFAULT_RT_PRIORITY = 50


@dataclass(frozen=True)
class NodeSpec:
    """One process of a run.

    Attributes
    ----------
    name : str
        Node name: the section of the parameter file and the log file's name.
    package, executable : str
        ``ros2 run <package> <executable>`` (the launch file's ``Node``).
    module : str
        ``python -m <module>`` starts it.
    rt_priority_offset : int
        Real time: its SCHED_FIFO priority relative to ``sea run --rt-priority`` (the
        plant's): every node has one (the order and its reason: below the class).
    reads_states : bool
        It subscribes to ``joint_states``: the plant waits for it before its first state
        (``min_subscribers``).
    args : tuple of str
        Options before ``--ros-args``.
    parts : tuple of NodeSpec
        A composition (``sea run --composed``): the nodes the process runs, each with its
        section of the parameter file; empty for a process of one node (``name``).
    """

    name: str
    package: str
    executable: str
    module: str
    rt_priority_offset: int
    reads_states: bool
    args: tuple[str, ...] = ()
    parts: tuple[NodeSpec, ...] = ()

    @property
    def nodes(self) -> tuple[NodeSpec, ...]:
        """The nodes the process runs: its ``parts``, or itself."""
        return self.parts or (self,)

    def fifo_priority(self, rt_priority: int) -> int:
        """Its SCHED_FIFO priority in a run at ``rt_priority`` (the plant's); 0: normal.

        The offset on top of ``rt_priority``, never below 1 (SCHED_FIFO's lowest): ``sea
        run`` and the launch file (``rt_priority:=N``) both take it from here.
        """
        return max(1, rt_priority + self.rt_priority_offset) if rt_priority > 0 else 0


# Real time: the plant's clock first, then the controller, then the trajectory node, which
# has a period of slack; the recorder and ``sea run``'s own watcher last. These two read the
# plant's states too: left at normal priority, starved by the others, they held Fast DDS's
# shared-memory locks while preempted and blocked the plant's publish for up to 25 ms
# (measured: plant ticks late by up to 25 ms, then 11 ms with the recorder under FIFO).
# Under normal scheduling (the default) they all run at the launcher's niceness: a reader of
# joint_states niced (tried: trajectory 5, recorder 10) is preempted more often while it
# holds its Fast DDS port, which is what stalls the plant's publish; the recorder and the
# trajectory node cost little since they stopped waking for every message (README,
# Performance).
PLANT = NodeSpec("plant_node", "sea_plant", "plant_node", "sea_plant.plant_node", 0, False)
TRAJECTORY = NodeSpec(
    "trajectory_node",
    "sea_trajectory",
    "trajectory_node",
    "sea_trajectory.trajectory_node",
    -2,
    True,
)
CONTROLLER_SPECS = {
    kind: NodeSpec(
        name,
        "sea_controller",
        name,
        "sea_controller.controller_node",
        -1,
        True,
        ("--controller", kind),
    )
    for kind, name in NODE_NAMES.items()
}
RECORDER = NodeSpec(
    "sea_recorder",
    "sea_bringup_scripts",
    "recorder_node",
    "sea_bringup_scripts.recorder_node",
    -3,
    True,
)
#: ``sea run``'s own in-process node following the loop's stamps
#: (:class:`~sea_bringup_scripts.supervisor.LoopWatcher`): not a process of the run.
WATCHER = NodeSpec(
    "sea_run_watcher", "sea_bringup_scripts", "sea", "sea_bringup_scripts.cli", -4, False
)
#: ``sea run --composed``: trajectory, controller and plant in one process
#: (:mod:`sea_bringup_scripts.composed`), one per controller kind, at the plant's priority.
COMPOSED_SPECS = {
    kind: NodeSpec(
        "composed_loop",
        "sea_bringup_scripts",
        "composed_loop",
        "sea_bringup_scripts.composed",
        PLANT.rt_priority_offset,
        True,
        ("--controller", kind),
        (TRAJECTORY, spec, PLANT),
    )
    for kind, spec in CONTROLLER_SPECS.items()
}


def run_nodes(controller: str, composed: bool = False) -> tuple[NodeSpec, ...]:
    """The processes of a run with ``controller`` (``dsc``, ``bc``, ...), in start order.

    Recorder, controller, trajectory, plant; or, ``composed``, the recorder and one process
    with the other three.
    """
    if controller not in CONTROLLER_SPECS:
        raise ParameterError("controller", controller, f"one of {sorted(CONTROLLER_SPECS)}")
    if composed:
        return (RECORDER, COMPOSED_SPECS[controller])
    return (RECORDER, CONTROLLER_SPECS[controller], TRAJECTORY, PLANT)


def managed_nodes(specs: Sequence[NodeSpec]) -> list[NodeSpec]:
    """The lifecycle nodes of a run's processes, whose transitions ``sea run`` drives.

    The controller and the plant, in the order they are configured (controller first).
    """
    nodes = [n for s in specs for n in s.nodes if n == PLANT or n.package == "sea_controller"]
    return sorted(nodes, key=lambda n: n == PLANT)
