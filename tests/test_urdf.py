"""The robot description (issue 14 item 5): forward kinematics, the URDF against the model.

The URDF is parsed with yourdfpy (an independent URDF library from PyPI): its frames at random
joint angles must be where :meth:`SeaModel.forward_kinematics` puts the joints and centres of
mass, and its masses and inertias those of :class:`SeaParams`.
"""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
import yourdfpy
from ros_helpers import rclpy_context, spin_until
from std_msgs.msg import String

from sea_bringup_scripts.config import config_dir, load_config
from sea_bringup_scripts.describe import description_from_config
from sea_plant import SeaModel, SeaParams
from sea_plant.safety import JointRange
from sea_plant.urdf import robot_description
from sea_plant.validation import ParameterError

pytest_plugins = ["ros_helpers"]

SHIPPED = config_dir().parent / "urdf" / "paper.urdf"
# Bound on a hang, not a timing threshold.
WAIT_S = 30.0


def random_params(rng: np.random.Generator, n: int) -> SeaParams:
    length = rng.uniform(0.1, 1.0, n)
    return SeaParams(
        link_mass=rng.uniform(0.5, 5.0, n).tolist(),
        link_length=length.tolist(),
        link_com=(length * rng.uniform(0.0, 1.0, n)).tolist(),
        link_inertia=rng.uniform(0.0, 0.1, n).tolist(),
        spring_stiffness=rng.uniform(10.0, 100.0, n).tolist(),
        motor_inertia=rng.uniform(0.001, 0.05, n).tolist(),
        gravity=float(rng.uniform(0.0, 10.0)),
    )


def parse(text: str) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        io.StringIO(text),
        load_meshes=False,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
    )


@pytest.mark.parametrize("n", [1, 2, 3])
def test_forward_kinematics_is_the_models_potential_and_link_geometry(rng, n):
    """p(q) = g sum m_k y_k (the energy's lever arms); |joint_k+1 - joint_k| = l_k."""
    for _ in range(10):
        params = random_params(rng, n)
        model = SeaModel(params)
        q = rng.uniform(-np.pi, np.pi, n)
        kin = model.forward_kinematics(q)
        assert kin.joints.shape == (n + 1, 2) and kin.coms.shape == (n, 2)
        x = np.concatenate([q, np.zeros(n), q, np.zeros(n)])  # at rest, springs relaxed
        potential = params.gravity * np.dot(params.link_mass, kin.coms[:, 1])
        np.testing.assert_allclose(model.energy(x), potential, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kin.joints[0], [0.0, 0.0])
        steps = np.diff(kin.joints, axis=0)
        np.testing.assert_allclose(np.hypot(*steps.T), params.link_length, rtol=1e-12)
        # Each centre of mass on its link, l_ck from the joint.
        np.testing.assert_allclose(
            np.hypot(*(kin.coms - kin.joints[:-1]).T), params.link_com, rtol=1e-12, atol=1e-15
        )
    # q = 0: the arm along +x.
    kin = SeaModel(SeaParams()).forward_kinematics([0.0, 0.0])
    np.testing.assert_allclose(kin.joints, [[0, 0], [0.25, 0], [0.5, 0]], atol=1e-15)


def test_forward_kinematics_of_a_batch_equals_each_arm(rng):
    arms = [random_params(rng, 2) for _ in range(4)]
    q = rng.uniform(-np.pi, np.pi, (4, 2))
    batch = SeaModel(arms).forward_kinematics(q)
    for i, params in enumerate(arms):
        one = SeaModel(params).forward_kinematics(q[i])
        np.testing.assert_allclose(batch.joints[i], one.joints, rtol=1e-12)
        np.testing.assert_allclose(batch.coms[i], one.coms, rtol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_urdf_frames_are_the_models_kinematics(rng, n):
    params = random_params(rng, n)
    joints = [f"j{i}" for i in range(n)]
    motors = [f"m{i}" for i in range(n)]
    urdf = parse(robot_description(params, 7.5, joints, motors))
    # Every joint_states name is a joint robot_state_publisher can take.
    assert set(urdf.actuated_joint_names) == set(joints + motors)
    model = SeaModel(params)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        theta = q + rng.normal(0.0, 0.1, n)
        urdf.update_cfg(dict(zip(joints + motors, [*q, *theta], strict=True)))
        kin = model.forward_kinematics(q)
        phi = np.cumsum(q)
        for k in range(n):
            link = f"link{k + 1}"
            frame = urdf.get_transform(link, "arm_base")
            np.testing.assert_allclose(frame[:3, 3], [*kin.joints[k], 0.0], atol=1e-12)
            com = frame @ urdf.link_map[link].inertial.origin
            np.testing.assert_allclose(com[:3, 3], [*kin.coms[k], 0.0], atol=1e-12)
            # Its orientation: the absolute link angle about z.
            np.testing.assert_allclose(frame[:2, 0], [np.cos(phi[k]), np.sin(phi[k])], atol=1e-12)
            # The rotor on the axis of its joint, turned by the motor angle theta (joint side).
            rotor = urdf.get_transform(f"rotor{k + 1}", "arm_base")
            np.testing.assert_allclose(rotor[:3, 3], [*kin.joints[k], 0.0], atol=1e-12)
            turned = phi[k] - q[k] + theta[k]
            np.testing.assert_allclose(rotor[:2, 0], [np.cos(turned), np.sin(turned)], atol=1e-12)
        tip = urdf.get_transform("tip", "arm_base")
        np.testing.assert_allclose(tip[:3, 3], [*kin.joints[n], 0.0], atol=1e-12)
        # In base_link (ROS: z up) the arm's plane is x-z and its "up" (-gravity) is +z.
        world = urdf.get_transform("tip", "base_link")
        np.testing.assert_allclose(
            world[:3, 3], [kin.joints[n][0], 0.0, kin.joints[n][1]], atol=1e-12
        )


def test_urdf_masses_inertias_and_limits_are_the_parameters(rng):
    params = random_params(rng, 3)
    joint_range = JointRange([-1.0, -2.0, -0.5], [1.5, 2.0, 0.5], 3)
    urdf = parse(robot_description(params, [10.0, 20.0, 30.0], joint_range=joint_range))
    for k in range(3):
        link = urdf.link_map[f"link{k + 1}"].inertial
        assert link.mass == params.link_mass[k]
        assert link.inertia[2, 2] == params.link_inertia[k]
        rotor = urdf.link_map[f"rotor{k + 1}"].inertial
        assert rotor.mass == 0.0 and rotor.inertia[2, 2] == params.motor_inertia[k]
        for inertia in (link.inertia, rotor.inertia):  # a physical inertia: triangle inequality
            d = np.diag(inertia)
            assert np.all(d.sum() - d >= d)
        joint = urdf.joint_map[f"joint{k + 1}"]
        assert joint.type == "revolute" and urdf.joint_map[f"motor{k + 1}"].type == "continuous"
        assert (joint.limit.lower, joint.limit.upper) == (
            joint_range.q_min[k],
            joint_range.q_max[k],
        )
        assert joint.limit.effort == [10.0, 20.0, 30.0][k]


def test_urdf_refuses_bad_names():
    with pytest.raises(ParameterError, match="joint_names"):
        robot_description(SeaParams(), 20.0, ["a", "a"])
    with pytest.raises(ParameterError, match="motor_names"):
        robot_description(SeaParams(), 20.0, None, ["m1"])


def test_shipped_urdf_is_sea_urdf_of_paper_yaml(tmp_path):
    out = tmp_path / "paper.urdf"
    result = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "urdf", "--config", "paper.yaml"]
        + ["--output", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert SHIPPED.read_text() == out.read_text() == description_from_config(load_config())
    stdout = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "urdf"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert stdout == SHIPPED.read_text()


def test_plant_publishes_its_description_to_late_joiners(ros_env, node_processes):
    """robot_description: TRANSIENT_LOCAL, so a subscriber started after the plant gets it."""
    from rclpy.node import Node

    from sea_plant.plant_node import DESCRIPTION_QOS

    config = config_dir() / "paper.yaml"
    plant = node_processes.start(
        "sea_plant.plant_node", ["--params-file", str(config), "-p", "autostart:=false"]
    )
    with rclpy_context() as context:
        from rclpy.executors import SingleThreadedExecutor

        node = Node("description_listener", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        # Join late: once the plant's publisher is in the graph.
        assert spin_until(executor, lambda: node.count_publishers("/robot_description") > 0, WAIT_S)
        received: list[str] = []
        node.create_subscription(
            String, "robot_description", lambda m: received.append(m.data), DESCRIPTION_QOS
        )
        assert spin_until(executor, lambda: bool(received), WAIT_S), plant.output()
        node.destroy_node()
    assert received == [SHIPPED.read_text()]


@pytest.mark.parametrize(
    "section,reason",
    [
        ("trajectory_node:\n  ros__parameters:\n    t_start: 0.0\n", "plant_node section"),
        (
            "plant_node:\n  ros__parameters:\n    joint_names: [a, a]\n",
            "'joint_names'",
        ),
    ],
)
def test_sea_urdf_bad_config_is_one_line_and_exit_2(tmp_path, section, reason):
    path = tmp_path / "bad.yaml"
    path.write_text(section)
    result = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "urdf", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and reason in result.stderr, result.stderr
    assert result.stdout == ""
