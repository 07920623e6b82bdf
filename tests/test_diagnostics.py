"""Diagnostics as the ROS ecosystem reads them (issue 14 item 7).

Every node of the loop reports on the absolute ``/diagnostics`` (what diagnostic_aggregator and
rqt_robot_monitor read), also from a namespace, with statuses ``<node>: loop`` and
``<node>: inputs`` (``<node>`` qualified by the namespace: ``arm1/dsc_node``), ``hardware_id``
set and keys in one style (snake_case, unit last); the recorder records that topic, and
``sea analyze`` still finds the run's controller in it, among its own namespace's statuses.
"""

from __future__ import annotations

import re
import signal
from types import SimpleNamespace

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import rclpy_context, spin_until

from sea_bringup_scripts.analyze import controller_of
from sea_bringup_scripts.config import config_dir
from sea_bringup_scripts.run_data import _run_data, load_run, status_node
from sea_plant.ros_common import DIAGNOSTICS_QOS, DIAGNOSTICS_TOPIC

pytest_plugins = ["ros_helpers"]

NAMESPACE = "/arm1"
#: The nodes' status names start with their namespace, without the leading slash.
PREFIX = NAMESPACE.lstrip("/") + "/"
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
    reports: dict[str, int] = {}
    with rclpy_context() as context:
        node = Node("diagnostics_listener", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def on_array(msg: DiagnosticArray) -> None:
            for status in msg.status:
                seen[status.name] = status
                reports[status.name] = reports.get(status.name, 0) + 1

        node.create_subscription(DiagnosticArray, "/diagnostics", on_array, DIAGNOSTICS_QOS)
        # Named by the namespace-qualified node: every arm reports on the one /diagnostics.
        wanted = {f"{PREFIX}{n}: {p}" for n in NODES for p in PARTS}

        def trajectory_running() -> bool:
            status = seen.get(f"{PREFIX}trajectory_node: loop")
            return status is not None and status.message == "running"

        done = spin_until(executor, lambda: wanted <= set(seen) and trajectory_running(), WAIT_S)
        # The recorder's subscription matches each node's publisher on its own, not when this
        # listener's does: in a loaded CI run it had matched the trajectory node's only after
        # the listener had its reports, and the bag lacked them. Two more reports of every
        # node (a second apart) before the recorder stops.
        loops = [f"{PREFIX}{n}: loop" for n in NODES]
        target = {name: reports.get(name, 0) + 2 for name in loops}
        more = spin_until(
            executor, lambda: all(reports.get(n, 0) >= target[n] for n in loops), WAIT_S
        )
        node.destroy_node()
    output = "".join(p.output() for p in processes)
    assert done, f"{sorted(seen)}\n{output}"
    assert more, f"{reports}\n{output}"
    for name in wanted:
        status = seen[name]
        assert status.hardware_id == "sea_arm", name
        for kv in status.values:
            assert KEY.match(kv.key), (name, kv.key)
            # A unit is a suffix, never in parentheses or in the middle of another word.
            assert "(" not in kv.key and " " not in kv.key
    trajectory = {kv.key: kv.value for kv in seen[f"{PREFIX}trajectory_node: loop"].values}
    assert int(trajectory["states"]) > 0 and int(trajectory["references"]) > 0
    assert trajectory["started"] == "true"
    plant = {kv.key for kv in seen[f"{PREFIX}plant_node: loop"].values}
    assert {"lifecycle_state", "rate_hz", "steps"} <= plant
    assert any(kv.key.endswith("_" + UNITS[1]) for kv in seen[f"{PREFIX}dsc_node: loop"].values)

    # The recorder (in the namespace too) records /diagnostics; sea analyze finds the controller.
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()
    run = load_run(bag)
    assert {r.name.split(": ")[0] for r in run.diagnostics} >= {PREFIX + n for n in NODES}
    assert {r.node for r in run.diagnostics} >= set(NODES)
    assert controller_of(run) == "dsc"


def _array(*names: str) -> SimpleNamespace:
    status = [
        SimpleNamespace(name=n, level=0, message="ok", hardware_id="sea_arm", values=[])
        for n in names
    ]
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0)), status=status
    )


@pytest.mark.parametrize(
    "loop_namespace,diagnostics_topic,kept",
    [
        ("/arm1", "/diagnostics", ["arm1/dsc_node: loop", "arm1/dsc_node: inputs"]),
        ("", "/diagnostics", ["bc_node: loop"]),
        # An older bag: <namespace>/diagnostics held the arm's statuses alone, by node name.
        (
            "/arm1",
            "/arm1/diagnostics",
            ["arm1/dsc_node: loop", "arm1/dsc_node: inputs", "bc_node: loop", "arm2/bc_node: loop"],
        ),
    ],
)
def test_a_run_keeps_the_statuses_of_its_own_namespace(loop_namespace, diagnostics_topic, kept):
    """Two arms in one domain share /diagnostics: a bag's run keeps its loop's statuses."""
    array = _array(
        "arm1/dsc_node: loop", "arm1/dsc_node: inputs", "bc_node: loop", "arm2/bc_node: loop"
    )
    names = dict.fromkeys(("reference", "torque_command", "clock"))
    names |= {"joint_states": f"{loop_namespace}/joint_states", "diagnostics": diagnostics_topic}
    run = _run_data({diagnostics_topic: [(0, array)]}, names, 0)
    assert [r.name for r in run.diagnostics] == kept
    assert status_node("arm1/dsc_node: loop") == ("arm1", "dsc_node")
    assert status_node("dsc_node") == ("", "dsc_node")
