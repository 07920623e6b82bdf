"""Joint and motor names as parameters (issue 14 item 4): validation, check-driver, a whole run."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from ros_helpers import sea_run_lockstep
from rosbags.highlevel import AnyReader

from sea_bringup_scripts.analyze import analyze_bag
from sea_bringup_scripts.arm_names import ArmNames, arm_names
from sea_bringup_scripts.check_driver_rules import (
    Sample,
    check_follows,
    check_names,
    motor_effort,
)
from sea_bringup_scripts.config import build_experiment, config_dir, load_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import simulate
from sea_controller.controller_node import parameter_decls
from sea_plant.driver import LoopbackTransport, driver_decls
from sea_plant.param_table import NAME_PARAMETERS, name_decls, validate_value
from sea_plant.plant_node import plant_decls
from sea_plant.validation import ParameterError, check_name_list
from sea_trajectory.schedule import trajectory_decls

JOINTS = ["shoulder_joint", "elbow_joint"]
MOTORS = ["shoulder_motor", "elbow_motor"]


def random_names(rng: np.random.Generator, n: int) -> list[str]:
    return [f"j{int(v)}_{i}" for i, v in enumerate(rng.integers(0, 1000, n))]


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_name_lists_of_n_unique_non_empty_names_pass_unchanged(rng, n):
    for _ in range(20):
        names = random_names(rng, n)
        assert check_name_list("joint_names", names, n) == names
        decl = name_decls(n)[0]
        assert validate_value(decl, names) == names


@pytest.mark.parametrize("n", [1, 2, 3])
def test_name_lists_of_another_length_with_duplicates_or_empty_names_are_refused(rng, n):
    names = random_names(rng, n)
    bad = [
        names[:-1],  # one short
        [*names, "extra"],  # one too many
        [*names[:-1], ""],  # an empty name
        [names[0]] * n if n > 1 else [""],  # duplicates
        "joint1",  # not a list
    ]
    for value in bad:
        with pytest.raises(ParameterError, match=f"invalid parameter 'motor_names'.*{n} unique"):
            validate_value(name_decls(n)[1], value)


def test_every_node_declares_the_same_name_parameters():
    """One declaration (param_table.name_decls) in the plant, driver, trajectory, controllers."""
    joint_decl, motor_decl = name_decls()
    for decls in (
        plant_decls(),
        driver_decls(LoopbackTransport),
        *(parameter_decls(k) for k in ("dsc", "bc", "adaptive")),
    ):
        named = {d.name: d for d in decls if d.name in NAME_PARAMETERS}
        assert named == {"joint_names": joint_decl, "motor_names": motor_decl}
    assert [d for d in trajectory_decls() if d.name in NAME_PARAMETERS] == [joint_decl]
    assert joint_decl.default == ["joint1", "joint2"] and motor_decl.default == ["motor1", "motor2"]
    assert all(any(d.name == "frame_id" for d in ds) for ds in (plant_decls(), trajectory_decls()))


def sample(names, effort) -> Sample:
    k = len(names)
    return Sample(0, 0, tuple(names), (0.0,) * k, (0.0,) * k, tuple(effort))


def test_check_driver_takes_the_drivers_own_names():
    arm = arm_names(",".join(JOINTS), " shoulder_motor, elbow_motor")
    assert arm == ArmNames(tuple(JOINTS), tuple(MOTORS))
    # Another order than the plant's: names are looked up, not positions.
    names = [MOTORS[1], JOINTS[0], MOTORS[0], JOINTS[1]]
    s = sample(names, [2.0, 0.1, 1.0, 0.2])
    assert check_names([s], arm).passed
    np.testing.assert_array_equal(motor_effort(s, 2, arm), [1.0, 2.0])
    assert check_follows([s], np.array([1.0, 2.0]), np.zeros(2), arm).passed
    # The default names are not the driver's: the check fails, naming what is missing.
    verdict = check_names([s])
    assert not verdict.passed and "no joint1..jointN" in verdict.reason
    default = sample(["joint1", "joint2", "motor1", "motor2"], [0.0] * 4)
    verdict = check_names([default], arm)
    assert not verdict.passed and "missing ['shoulder_joint'" in verdict.reason
    # Only --joint-names: the motors are motor1..N, N from the joints.
    assert check_names([sample(["a", "b", "motor1", "motor2"], [0.0] * 4)], arm_names("a,b", None))


@pytest.mark.parametrize(
    "joints,motors", [("a,,b", None), ("a,a", None), ("a,b", "m1"), (None, "m,m")]
)
def test_check_driver_refuses_bad_name_lists(joints, motors):
    with pytest.raises(ParameterError):
        arm_names(joints, motors)


def test_a_lockstep_run_with_the_drivers_names_is_the_offline_run(tmp_path):
    """plant, trajectory and controller given other names (and a frame) run the same loop."""
    config = yaml.safe_load((config_dir() / "paper.yaml").read_text())
    frame = "base_link"
    # Each list a copy: a shared one would be written as a YAML alias, which rcl refuses.
    config["plant_node"]["ros__parameters"].update(
        joint_names=list(JOINTS), motor_names=list(MOTORS), frame_id=frame
    )
    config["trajectory_node"]["ros__parameters"].update(joint_names=list(JOINTS), frame_id=frame)
    config["dsc_node"]["ros__parameters"].update(joint_names=list(JOINTS), motor_names=list(MOTORS))
    path = tmp_path / "named.yaml"
    path.write_text(yaml.safe_dump(config))
    bag = tmp_path / "named.mcap"
    duration = 0.3
    sea_run_lockstep(path, duration, bag)
    exp = build_experiment(load_config(path), "dsc", None, duration)
    sim = simulate(exp.plant, exp.controller, exp.profile, exp.duration, exp.x0, exp.dt)
    # The bag carries the driver's names: analysed by them (sea run passes the config's).
    analysis = analyze_bag(bag, duration, names=ArmNames(tuple(JOINTS), tuple(MOTORS)))
    np.testing.assert_allclose(
        analysis.metrics["max_abs_error"],
        run_metrics(sim.error, sim.u)["max_abs_error"],
        rtol=0,
        atol=1e-6,
    )
    with AnyReader([bag]) as reader:
        seen = {}
        for connection, _t, raw in reader.messages():
            if connection.topic in ("/joint_states", "/reference") and connection.topic not in seen:
                seen[connection.topic] = reader.deserialize(raw, connection.msgtype)
    assert list(seen["/joint_states"].name) == JOINTS + MOTORS
    assert seen["/joint_states"].header.frame_id == frame
    assert list(seen["/reference"].joint_names) == JOINTS
    assert seen["/reference"].header.frame_id == frame
