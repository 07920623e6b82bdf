"""Offline means no ROS (issue 11 item 6): the cores, ``sea sim``, ``sea analyze`` and ``sea
study`` run with no ``rclpy`` in ``sys.modules``.

Checked in a fresh interpreter, which imports every rclpy-free module and runs the three
commands through ``sea``'s entry point on small inputs; the bag ``sea analyze`` reads is
written here with rosbags' serializer (no rclpy either).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_typestore

from sea_bringup_scripts.bag_writer import McapRecordWriter

#: The modules that must import without rclpy: the numeric cores, the parameter tables, the
#: offline loop and analysis, ``sea``'s command line and sea run's plan.
CORE_MODULES = [
    "sea_plant",
    "sea_plant.model",
    "sea_plant.codegen",
    "sea_plant.integrator",
    "sea_plant.params",
    "sea_plant.param_table",
    "sea_plant.safety",
    "sea_plant.cdr",
    "sea_trajectory",
    "sea_trajectory.profiles",
    "sea_trajectory.schedule",
    "sea_trajectory.window",
    "sea_trajectory.window_cdr",
    "sea_controller",
    "sea_controller.backstepping",
    "sea_controller.laws",
    "sea_controller.taylor",
    "sea_controller.adaptive",
    "sea_bringup_scripts.config",
    "sea_bringup_scripts.simulation",
    "sea_bringup_scripts.metrics",
    "sea_bringup_scripts.bag_types",
    "sea_bringup_scripts.bag_writer",
    "sea_bringup_scripts.bag_reader",
    "sea_bringup_scripts.bag_repair",
    "sea_bringup_scripts.run_data",
    "sea_bringup_scripts.analyze",
    "sea_bringup_scripts.sim",
    "sea_bringup_scripts.study",
    "sea_bringup_scripts.nodes",
    "sea_bringup_scripts.plan",
    "sea_bringup_scripts.processes",
    "sea_bringup_scripts.check_driver_rules",
    "sea_bringup_scripts.recording",
    "sea_bringup_scripts.cli",
]

_CHILD = """
import importlib, json, sys
modules, sim_json, study_json, bag = json.loads(sys.argv[1])
for name in modules:
    importlib.import_module(name)
assert "rclpy" not in sys.modules, "imported by the modules"
from sea_bringup_scripts import cli
codes = [
    cli.main(["sim", "--duration", "0.05", "--json", sim_json]),
    cli.main(["study", "--samples", "2", "--duration", "0.05", "--no-progress",
              "--controllers", "dsc", "--json", study_json]),
    cli.main(["analyze", bag, "--controller", "dsc"]),
]
print(json.dumps({"codes": codes, "rclpy": sorted(m for m in sys.modules if "rclpy" in m)}))
"""


def write_small_bag(path: Path, steps: int = 50) -> None:
    """A lockstep-like bag: ``steps`` states, references and commands of a 2-link arm."""
    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Duration = store.types["builtin_interfaces/msg/Duration"]
    JointTrajectory = store.types["trajectory_msgs/msg/JointTrajectory"]
    Point = store.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    Float64MultiArray = store.types["std_msgs/msg/Float64MultiArray"]
    Layout = store.types["std_msgs/msg/MultiArrayLayout"]
    import numpy as np

    names = ["joint1", "joint2", "motor1", "motor2"]
    with McapRecordWriter(path) as writer:
        channels = {
            topic: writer.add_channel(topic, type_name, [])
            for topic, type_name in (
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/reference", "trajectory_msgs/msg/JointTrajectory"),
                ("/torque_command", "std_msgs/msg/Float64MultiArray"),
            )
        }
        for k in range(steps):
            stamp = Time(sec=0, nanosec=k * 1_000_000)
            header = Header(stamp=stamp, frame_id="")
            q = np.full(4, 1e-3 * k)
            state = JointState(header, names, q, np.zeros(4), np.zeros(4))
            point = Point(
                q[:2] + 1e-4,
                np.zeros(2),
                np.zeros(2),
                np.empty(0),
                Duration(sec=0, nanosec=k * 1_000_000),
            )
            reference = JointTrajectory(header, names[:2], [point])
            command = Float64MultiArray(Layout([], 0), np.array([0.1, -0.1]))
            log_time = 1_000_000_000 + k * 1_000_000
            for topic, msg, type_name in (
                ("/joint_states", state, "sensor_msgs/msg/JointState"),
                ("/reference", reference, "trajectory_msgs/msg/JointTrajectory"),
                ("/torque_command", command, "std_msgs/msg/Float64MultiArray"),
            ):
                writer.write(channels[topic], store.serialize_cdr(msg, type_name), log_time)


def test_cores_sim_analyze_and_study_run_without_rclpy(tmp_path):
    bag = tmp_path / "small.mcap"
    write_small_bag(bag)
    argv = [CORE_MODULES, str(tmp_path / "sim.json"), str(tmp_path / "study.json"), str(bag)]
    result = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(argv)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report == {"codes": [0, 0, 0], "rclpy": []}, result.stdout + result.stderr
    assert json.loads((tmp_path / "sim.json").read_text())
    assert json.loads((tmp_path / "study.json").read_text())["results"]["dsc"]
