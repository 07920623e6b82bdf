"""The SEA closed loop on a full ROS 2 install: plant, trajectory, controller and recorder.

``ros2 launch sea_bringup_scripts sim.launch.py [controller:=dsc|bc] [config:=FILE]
[mode:=lockstep|realtime] [bag:=FILE] [robot_state_publisher:=true]`` starts the same four
nodes with the same parameters as ``sea run`` (which needs no launch and also stops the run
and prints its metrics): each node reads ``config`` (default: the installed ``paper.yaml``),
then the mode's parameters of :func:`sea_bringup_scripts.bringup.node_parameters` on top,
with ``autostart`` true (the plant and the controller bring themselves to ``active``;
``ros2 lifecycle set`` still drives them afterwards), and with the suite's Fast DDS profile
(``config/fastdds.xml``) unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` names one. The run goes
on until Ctrl-C; ``sea analyze BAG`` then computes its metrics. With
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

from sea_bringup_scripts.bringup import (
    CONTROLLER_SPECS,
    MODES,
    PLANT,
    RECORDER,
    TRAJECTORY,
    default_bag_path,
    node_parameters,
)
from sea_bringup_scripts.config import dds_environment, load_config
from sea_bringup_scripts.describe import description_from_config


def self_managed(params: dict[str, object]) -> dict[str, object]:
    """``params`` with ``autostart`` true where it is set (the plant's and the controller's).

    No lifecycle manager drives the nodes here (``sea run`` does), so they configure and
    activate themselves.
    """
    return {**params, "autostart": True} if "autostart" in params else params


def launch_nodes(context: object) -> list[Node]:
    """The four nodes, for the launch arguments' values in ``context``."""
    controller = LaunchConfiguration("controller").perform(context)
    config = LaunchConfiguration("config").perform(context)
    mode = LaunchConfiguration("mode").perform(context)
    bag = LaunchConfiguration("bag").perform(context) or default_bag_path(controller, mode)
    Path(bag).parent.mkdir(parents=True, exist_ok=True)
    controller_spec = CONTROLLER_SPECS[controller]
    env = dds_environment(os.environ)
    return [
        Node(
            package="sea_bringup_scripts",
            executable="recorder_node",
            name=RECORDER.name,
            parameters=[node_parameters(RECORDER, mode, bag)],
            additional_env=env,
            output="screen",
        ),
        Node(
            package="sea_controller",
            executable=controller_spec.executable,
            name=controller_spec.name,
            parameters=[config, self_managed(node_parameters(controller_spec, mode, bag))],
            additional_env=env,
            output="screen",
        ),
        Node(
            package="sea_trajectory",
            executable="trajectory_node",
            name=TRAJECTORY.name,
            parameters=[config, self_managed(node_parameters(TRAJECTORY, mode, bag))],
            additional_env=env,
            output="screen",
        ),
        Node(
            package="sea_plant",
            executable="plant_node",
            name=PLANT.name,
            parameters=[config, self_managed(node_parameters(PLANT, mode, bag))],
            additional_env=env,
            output="screen",
        ),
    ]


# -- robot_state_publisher:=true --------------------------------------------------------------
def robot_state_publisher_nodes(context: object) -> list[Node]:
    """robot_state_publisher with the arm's URDF when ``robot_state_publisher:=true``, else none.

    Its ``robot_description`` parameter is ``sea urdf`` of ``config``, the text the plant
    publishes on the topic ``robot_description`` (robot_state_publisher publishes the same
    there); it reads ``joint_states`` (every joint and motor name is a joint of the URDF) and
    publishes ``/tf``, on sim time in lockstep like the other nodes.
    """
    if LaunchConfiguration("robot_state_publisher").perform(context) != "true":
        return []
    config = LaunchConfiguration("config").perform(context)
    lockstep = LaunchConfiguration("mode").perform(context) == "lockstep"
    description = description_from_config(load_config(config))
    env = dds_environment(os.environ)
    return [
        Node(
            package="robot_state_publisher",
            executable="robot_state_publisher",
            name="robot_state_publisher",
            parameters=[{"robot_description": description, "use_sim_time": lockstep}],
            additional_env=env,
            output="screen",
        )
    ]


def generate_launch_description() -> LaunchDescription:
    """Launch arguments (``robot_state_publisher`` too), the four nodes, the optional one."""
    share = Path(get_package_share_directory("sea_bringup_scripts"))
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "controller",
                default_value="dsc",
                choices=sorted(CONTROLLER_SPECS),
                description="controller node: dsc (DSC-BC) or bc (backstepping)",
            ),
            DeclareLaunchArgument(
                "config",
                default_value=str(share / "config" / "paper.yaml"),
                description="ROS 2 parameter file of the run (sections plant_node, "
                "trajectory_node, dsc_node, bc_node)",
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
                "out/run_<controller>_<mode>_<time>.mcap)",
            ),
            OpaqueFunction(function=launch_nodes),
            DeclareLaunchArgument(
                "robot_state_publisher",
                default_value="false",
                choices=["true", "false"],
                description="true: also start robot_state_publisher with the arm's URDF "
                "(sea urdf of config), /tf from joint_states",
            ),
            OpaqueFunction(function=robot_state_publisher_nodes),
        ]
    )
