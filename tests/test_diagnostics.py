"""Diagnostics as the ROS ecosystem reads them (issue 14 item 7).

Every node of the loop reports on the absolute ``/diagnostics`` (what diagnostic_aggregator and
rqt_robot_monitor read), also from a namespace, with statuses ``<node>: loop`` and
``<node>: inputs``, ``hardware_id`` set and keys in one style (snake_case, unit last); the
recorder records that topic, and ``sea analyze`` still finds the run's controller in it.
"""

from __future__ import annotations

import re
import signal

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import rclpy_context, spin_until

from sea_bringup_scripts.analyze import controller_of
from sea_bringup_scripts.config import config_dir
from sea_bringup_scripts.run_data import load_run
from sea_plant.ros_common import DIAGNOSTICS_QOS, DIAGNOSTICS_TOPIC

pytest_plugins = ["ros_helpers"]

NAMESPACE = "/arm1"
NODES = ("plant_node", "trajectory_node", "dsc_node")
PARTS = ("loop", "inputs")
#: snake_case; a unit, if any, is the last component (``rate_hz``, ``compute_p50_us``).
KEY = re.compile(r"^[a-z][a-z0-9]*(_[a-z0-9]+)*$")
UNITS = ("hz", "ms", "us", "s")
# Bound on a hang, not a timing threshold.
WAIT_S = 60.0


def test_every_node_reports_on_the_absolute_diagnostics_topic(ros_env, node_processes, tmp_path):
    assert DIAGNOSTICS_TOPIC == "/diagnostics"
    config = str(config_dir() / "paper.yaml")
    ros = ["--params-file", config, "-r", f"__ns:={NAMESPACE}"]
    bag = tmp_path / "diagnostics.mcap"
    recorder = node_processes.start(
        "sea_bringup_scripts.recorder_node", ["-r", f"__ns:={NAMESPACE}", "-p", f"output:={bag}"]
    )
    processes = [
        node_processes.start("sea_plant.plant_node", ros),
        node_processes.start("sea_trajectory.trajectory_node", ros),
        node_processes.start("sea_controller.controller_node", ros, name="dsc"),
    ]
    seen: dict[str, object] = {}
    with rclpy_context() as context:
        node = Node("diagnostics_listener", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def on_array(msg: DiagnosticArray) -> None:
            for status in msg.status:
                seen[status.name] = status

        node.create_subscription(DiagnosticArray, "/diagnostics", on_array, DIAGNOSTICS_QOS)
        wanted = {f"{n}: {p}" for n in NODES for p in PARTS}

        def trajectory_running() -> bool:
            status = seen.get("trajectory_node: loop")
            return status is not None and status.message == "running"

        done = spin_until(executor, lambda: wanted <= set(seen) and trajectory_running(), WAIT_S)
        node.destroy_node()
    output = "".join(p.output() for p in processes)
    assert done, f"{sorted(seen)}\n{output}"
    for name in wanted:
        status = seen[name]
        assert status.hardware_id == "sea_arm", name
        for kv in status.values:
            assert KEY.match(kv.key), (name, kv.key)
            # A unit is a suffix, never in parentheses or in the middle of another word.
            assert "(" not in kv.key and " " not in kv.key
    trajectory = {kv.key: kv.value for kv in seen["trajectory_node: loop"].values}
    assert int(trajectory["states"]) > 0 and int(trajectory["references"]) > 0
    assert trajectory["started"] == "true"
    plant = {kv.key for kv in seen["plant_node: loop"].values}
    assert {"lifecycle_state", "rate_hz", "steps"} <= plant
    assert any(kv.key.endswith("_" + UNITS[1]) for kv in seen["dsc_node: loop"].values)

    # The recorder (in the namespace too) records /diagnostics; sea analyze finds the controller.
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()
    run = load_run(bag)
    assert {r.name.split(": ")[0] for r in run.diagnostics} >= set(NODES)
    assert controller_of(run) == "dsc"
