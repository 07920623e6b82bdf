"""The SEA closed loop on a full ROS 2 install: plant, trajectory, controller and recorder.

``ros2 launch sea_bringup_scripts sim.launch.py [controller:=dsc|bc|adaptive] [config:=FILE]
[mode:=lockstep|realtime] [bag:=FILE] [namespace:=NS] [rt_priority:=N]
[robot_state_publisher:=true]`` starts
the nodes of ``sea run``
(which needs no launch and also stops the run and prints its metrics), built by the same
function, :func:`sea_bringup_scripts.plan.plan_run`: the same parameters on top of
``config`` (default: the installed ``paper.yaml``), remappings and start conditions, but for
what only ``sea run`` does: the plant and the controller get ``autostart`` true (no lifecycle
manager here: they bring themselves to ``active``; ``ros2 lifecycle set`` still drives them
afterwards). Every node gets the suite's Fast DDS profile
(``config/fastdds.xml``) unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` names one. The run goes on
until Ctrl-C; ``sea analyze BAG`` then computes its metrics. With
``robot_state_publisher:=true`` it also starts robot_state_publisher (a full ROS 2 install
has it) with the arm's URDF, so that ``/tf`` follows ``joint_states`` (RViz: RobotModel on
``robot_description``, TF).
"""

import os
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from sea_bringup_scripts.config import dds_environment, load_config, namespaced_config
from sea_bringup_scripts.describe import description_from_config
from sea_bringup_scripts.nodes import CONTROLLER_SPECS, PLANT
from sea_bringup_scripts.plan import MODES, RunPlan, default_bag_path, make_run_folders, plan_run


def launch_nodes(context: object) -> list[Node]:
    """The nodes of the run, for the launch arguments' values in ``context``."""
    controller = LaunchConfiguration("controller").perform(context)
    config = LaunchConfiguration("config").perform(context)
    mode = LaunchConfiguration("mode").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    bag = LaunchConfiguration("bag").perform(context) or default_bag_path(controller, mode)
    # The bag's folder and its logs folder (the real-time plant writes its statistics there).
    logs = make_run_folders(bag)
    plan = plan_run(controller, mode, bag, namespace=namespace, launch_file=True)
    # The arm's URDF (read before the namespaced copy: load_config applies the sections in
    # the namespace as rcl does).
    description = None
    if LaunchConfiguration("robot_state_publisher").perform(context) == "true":
        description = description_from_config(load_config(config, plan.namespace))
    if plan.namespace:  # plain sections apply in the namespace, as in sea run
        config = str(namespaced_config(config, logs / "config.yaml"))
    env = dds_environment(os.environ)
    # Real time under SCHED_FIFO: each node at sea run's priority for it (chrt fails, and so
    # does the node's start, where the launching user may not set it: hence opt-in).
    rt_priority = int(LaunchConfiguration("rt_priority").perform(context))
    nodes = [
        Node(
            package=node.spec.package,
            executable=node.spec.executable,
            name=node.spec.name,
            namespace=plan.namespace,
            parameters=[config, node.parameters] if node.reads_config else [node.parameters],
            remappings=list(node.remappings),
            additional_env=env,
            output="screen",
            **fifo_prefix(node.spec.fifo_priority(rt_priority) if mode == "realtime" else 0),
        )
        for node in plan.nodes.values()
    ]
    if description is not None:
        nodes.append(robot_state_publisher_node(plan, description, mode == "lockstep", env))
    return nodes


def fifo_prefix(priority: int) -> dict[str, str]:
    """The ``prefix`` of a node under SCHED_FIFO ``priority`` (none for 0)."""
    return {"prefix": f"chrt --fifo {priority}"} if priority else {}


# -- robot_state_publisher:=true --------------------------------------------------------------
def robot_state_publisher_node(
    plan: RunPlan, description: str, lockstep: bool, env: dict[str, str]
) -> Node:
    """robot_state_publisher with the arm's URDF, in the run's namespace.

    Its ``robot_description`` parameter is ``sea urdf`` of ``config``, the text the plant
    publishes on the topic ``robot_description`` (robot_state_publisher publishes the same
    there); it reads ``joint_states`` (every joint and motor name is a joint of the URDF) and
    publishes ``/tf``, on sim time in lockstep like the other nodes, with their remappings
    (a namespaced lockstep arm's own clock).
    """
    return Node(
        package="robot_state_publisher",
        executable="robot_state_publisher",
        name="robot_state_publisher",
        namespace=plan.namespace,
        parameters=[{"robot_description": description, "use_sim_time": lockstep}],
        remappings=list(plan.nodes[PLANT.name].remappings),
        additional_env=env,
        output="screen",
    )


def generate_launch_description() -> LaunchDescription:
    """The launch arguments and the function that makes the nodes of their values.

    Arguments: ``controller``, ``config``, ``mode``, ``bag``, ``namespace``, ``rt_priority``,
    ``robot_state_publisher``.
    """
    share = Path(get_package_share_directory("sea_bringup_scripts"))
    kinds = sorted(CONTROLLER_SPECS)
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "controller",
                default_value="dsc",
                choices=kinds,
                description="controller node: "
                + ", ".join(f"{k} ({CONTROLLER_SPECS[k].name})" for k in kinds),
            ),
            DeclareLaunchArgument(
                "config",
                default_value=str(share / "config" / "paper.yaml"),
                description="ROS 2 parameter file of the run (sections plant_node, "
                "trajectory_node, " + ", ".join(CONTROLLER_SPECS[k].name for k in kinds) + ")",
            ),
            DeclareLaunchArgument(
                "mode",
                default_value="lockstep",
                choices=list(MODES),
                description="lockstep: one plant step per command, sim time; realtime: 1 kHz "
                "on the wall clock",
            ),
            DeclareLaunchArgument(
                "bag",
                default_value="",
                description="MCAP file the recorder writes (default: "
                "out/run_<controller>_<mode>_<time>.mcap); node logs and the real-time "
                "plant's statistics go to <bag>.logs/",
            ),
            DeclareLaunchArgument(
                "namespace",
                default_value="",
                description="ROS namespace of every node, e.g. /arm1 (lockstep: its own "
                "<namespace>/clock); default: none",
            ),
            DeclareLaunchArgument(
                "rt_priority",
                default_value="0",
                description="mode realtime: SCHED_FIFO priority of the plant, the other nodes "
                "below it as in sea run --rt-priority (chrt; needs CAP_SYS_NICE, e.g. an "
                "rtprio limit); 0: normal scheduling",
            ),
            DeclareLaunchArgument(
                "robot_state_publisher",
                default_value="false",
                choices=["true", "false"],
                description="true: also start robot_state_publisher with the arm's URDF "
                "(sea urdf of config), /tf from joint_states",
            ),
            OpaqueFunction(function=launch_nodes),
        ]
    )
