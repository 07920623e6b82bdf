"""The robot description (URDF) of the N-link planar SEA arm, from its parameters (no rclpy).

:func:`robot_description` writes the arm that :class:`~sea_plant.SeaModel` integrates, so
that robot_state_publisher, RViz or a URDF library see the same kinematics and inertias:

- ``base_link``: the root, ROS convention (z up). A fixed joint ``arm_mount`` turns the arm's
  plane into it: ``arm_base`` is ``base_link`` rotated by +90 degrees about x, so the model's
  plane (x along ``q = 0``, y up, gravity along -y, ``docs/model.md``) is the x-z plane of
  ``base_link`` and gravity is along its -z.
- ``link1..linkN``: revolute joints named ``joint_names`` (axis z of ``arm_base``, positive
  counter-clockwise as ``q``), joint 1 at the origin of ``arm_base``, joint k+1 at
  ``(l_k, 0, 0)`` of link k; ``limit``: ``joint_position_min/max`` (rad), the motor torque
  limit as effort (N m), :data:`VELOCITY_LIMIT` (rad/s). Inertial: mass ``m_k`` at
  ``(l_ck, 0, 0)``, ``I_k`` about z (a thin rod along the link: ``iyy = izz = I_k``,
  ``ixx = 0``).
- ``tip``: a fixed joint ``tip_joint`` at ``(l_N, 0, 0)`` of link N.
- The motors: ``rotor1..rotorN``, each on a continuous joint named ``motor_names`` on the
  axis of its joint (child of that joint's parent link), its angle the motor angle theta
  reflected to the joint side (the ``joint_states`` position of the motor); inertial: ``J_i``
  about the axis (a thin disc: ``ixx = iyy = J_i / 2``), mass 0 (the model counts the motors'
  mass in the link masses). So every name of ``joint_states`` is a joint of the description,
  and robot_state_publisher places the links and the rotors from it.

The springs (``K``) and gravity (``g``) are no URDF elements; they are stated in a comment.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from xml.etree import ElementTree

import numpy as np

from sea_plant.params import SeaParams
from sea_plant.safety import DEFAULT_JOINT_POSITION_LIMIT, JointRange
from sea_plant.validation import check_name_list, default_names

#: The robot's name in the description, also the ``hardware_id`` of the nodes' diagnostics.
ROBOT_NAME = "sea_arm"
#: Velocity limit of every joint in the description, rad/s: URDF requires one and the model
#: has none; far above the paper's runs (below 2 rad/s).
VELOCITY_LIMIT = 100.0
#: Rotation of ``arm_base`` in ``base_link`` (roll, rad): the model's y (up) onto ROS's z.
MOUNT_ROLL = math.pi / 2


def _num(value: float) -> str:
    """A float as its shortest exact text (``repr``), ``-0.0`` as ``0.0``: stable output."""
    return repr(float(value) + 0.0)


def _xyz(*values: float) -> str:
    return " ".join(_num(v) for v in values)


def robot_description(
    params: SeaParams,
    effort_limit: float | Sequence[float],
    joint_names: Sequence[str] | None = None,
    motor_names: Sequence[str] | None = None,
    joint_range: JointRange | None = None,
    name: str = ROBOT_NAME,
) -> str:
    """The URDF text of the arm of ``params`` (see the module docstring).

    Parameters
    ----------
    params : SeaParams
        The arm (N links).
    effort_limit : float or sequence of float
        The motors' torque limit (``torque_limit``), one for all or one per motor, N m: the
        effort limit of each joint and its motor.
    joint_names, motor_names : sequence of str, optional
        N unique non-empty names each; default ``joint1..N``, ``motor1..N``.
    joint_range : JointRange, optional
        The joints' limits (``joint_position_min/max``, rad); default one turn centred on
        ``q = 0``.
    name : str
        The robot's name.

    Raises
    ------
    ParameterError
        A name list of another length than N, with a duplicate or an empty name.
    """
    n = params.n_joints
    if joint_names is None:
        joint_names = default_names("joint", n)
    if motor_names is None:
        motor_names = default_names("motor", n)
    joints = check_name_list("joint_names", joint_names, n)
    motors = check_name_list("motor_names", motor_names, n)
    if joint_range is None:
        limit = DEFAULT_JOINT_POSITION_LIMIT
        joint_range = JointRange([-limit], [limit], n)
    lower, upper = joint_range.q_min, joint_range.q_max
    effort = np.broadcast_to(np.asarray(effort_limit, dtype=float), (n,))

    robot = ElementTree.Element("robot", name=name)
    robot.append(
        ElementTree.Comment(
            " Written by sea_plant/urdf.py (sea urdf, plant_node's robot_description) from the "
            "arm's parameters. Not in the URDF: the series springs K = "
            f"[{', '.join(_num(k) for k in params.spring_stiffness)}] N m/rad between each "
            f"motor and its link, and gravity g = {_num(params.gravity)} m/s^2 along -z of "
            "base_link. "
        )
    )
    ElementTree.SubElement(robot, "link", name="base_link")
    _joint(robot, "arm_mount", "fixed", "base_link", "arm_base", (0.0, 0.0, 0.0), MOUNT_ROLL)
    ElementTree.SubElement(robot, "link", name="arm_base")
    parent, offset = "arm_base", 0.0
    for i in range(n):
        link, rotor = f"link{i + 1}", f"rotor{i + 1}"
        joint = _joint(robot, joints[i], "revolute", parent, link, (offset, 0.0, 0.0))
        ElementTree.SubElement(
            joint,
            "limit",
            lower=_num(lower[i]),
            upper=_num(upper[i]),
            effort=_num(effort[i]),
            velocity=_num(VELOCITY_LIMIT),
        )
        inertia = params.link_inertia[i]
        _link(robot, link, params.link_mass[i], params.link_com[i], (0.0, inertia, inertia))
        motor = _joint(robot, motors[i], "continuous", parent, rotor, (offset, 0.0, 0.0))
        ElementTree.SubElement(
            motor, "limit", effort=_num(effort[i]), velocity=_num(VELOCITY_LIMIT)
        )
        J = params.motor_inertia[i]
        _link(robot, rotor, 0.0, 0.0, (J / 2, J / 2, J))
        parent, offset = link, params.link_length[i]
    _joint(robot, "tip_joint", "fixed", parent, "tip", (offset, 0.0, 0.0))
    ElementTree.SubElement(robot, "link", name="tip")
    ElementTree.indent(robot)
    return '<?xml version="1.0"?>\n' + ElementTree.tostring(robot, encoding="unicode") + "\n"


def _joint(
    robot: ElementTree.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    roll: float = 0.0,
) -> ElementTree.Element:
    joint = ElementTree.SubElement(robot, "joint", name=name, type=kind)
    ElementTree.SubElement(joint, "parent", link=parent)
    ElementTree.SubElement(joint, "child", link=child)
    ElementTree.SubElement(joint, "origin", xyz=_xyz(*xyz), rpy=_xyz(roll, 0.0, 0.0))
    if kind != "fixed":
        ElementTree.SubElement(joint, "axis", xyz="0 0 1")
    return joint


def _link(
    robot: ElementTree.Element,
    name: str,
    mass: float,
    com_x: float,
    diagonal: tuple[float, float, float],
) -> None:
    link = ElementTree.SubElement(robot, "link", name=name)
    inertial = ElementTree.SubElement(link, "inertial")
    ElementTree.SubElement(inertial, "origin", xyz=_xyz(com_x, 0.0, 0.0), rpy="0 0 0")
    ElementTree.SubElement(inertial, "mass", value=_num(mass))
    ixx, iyy, izz = diagonal
    ElementTree.SubElement(
        inertial,
        "inertia",
        ixx=_num(ixx),
        ixy="0",
        ixz="0",
        iyy=_num(iyy),
        iyz="0",
        izz=_num(izz),
    )
