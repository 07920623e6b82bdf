"""``sea urdf``: the robot description (URDF) of the configured arm.

``sea urdf [--config FILE] [--output FILE]`` writes :func:`sea_plant.urdf.robot_description`
of the ``plant_node`` section of a parameter file (default ``paper.yaml``): its physics, its
``joint_names``, ``motor_names`` and ``torque_limit`` (the node's defaults where not set),
and ``joint_position_min/max`` if the section has them (else one turn centred on q = 0). It is
the text ``plant_node`` publishes on ``robot_description`` when started with that file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sea_bringup_scripts.config import load_config, physics_params
from sea_plant.safety import DEFAULT_JOINT_POSITION_LIMIT, JointRange
from sea_plant.urdf import robot_description
from sea_plant.validation import ParameterError

#: The section the arm is read from.
PLANT = "plant_node"


def description_from_config(config: dict[str, dict]) -> str:
    """The URDF of the ``plant_node`` section of a loaded configuration (:func:`load_config`).

    Raises
    ------
    ParameterError
        No ``plant_node`` section (no parameter for the plant), or a value of it out of
        range (names, physics, limits).
    """
    # The plant's torque_limit default; imported here: actuator_node needs rclpy.
    from sea_plant.safety import DEFAULT_TORQUE_LIMIT

    # load_config lists the suite's nodes whatever the file: one without a section that
    # applies to the plant sets none of its parameters.
    if not config.get(PLANT):
        raise ParameterError(PLANT, None, f"a {PLANT} section in the parameter file")
    plant = config[PLANT]
    params = physics_params(plant)
    limit = DEFAULT_JOINT_POSITION_LIMIT
    joint_range = JointRange(
        plant.get("joint_position_min", [-limit]),
        plant.get("joint_position_max", [limit]),
        params.n_joints,
    )
    return robot_description(
        params,
        plant.get("torque_limit", DEFAULT_TORQUE_LIMIT),
        plant.get("joint_names"),
        plant.get("motor_names"),
        joint_range,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea urdf``."""
    parser.add_argument(
        "--config", help="parameter file (default: paper.yaml of the installed configs)"
    )
    parser.add_argument("--output", help="write the URDF to this file (default: stdout)")


def main(args: argparse.Namespace) -> int:
    """Write the URDF; 0."""
    text = description_from_config(load_config(args.config))
    if args.output:
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0
