"""A run's stop after the lifecycle ``shutdown`` (issue 12 item 1).

A node shut down through its lifecycle exits by itself, 0.2 s later (its linger); ``sea
run`` waits for that exit before it signals anyone, and a signal that still comes while a node
exits (a user's Ctrl-C) does not turn its exit into a hang or a kill.
"""

from __future__ import annotations

import signal
import sys
import time

import pytest
from ros_helpers import rclpy_context, wait_until

from sea_bringup_scripts.lifecycle_client import LifecycleClient
from sea_bringup_scripts.nodes import CONTROLLER_SPECS, NodeSpec
from sea_bringup_scripts.plan import plan_run
from sea_bringup_scripts.processes import NodeProcess
from sea_bringup_scripts.supervisor import Supervisor

pytest_plugins = ["ros_helpers"]

# Bounds on hangs, not timing requirements.
TIMEOUT_S = 60.0
EXIT_S = 20.0


def test_stop_waits_for_a_shut_down_process_to_exit_by_itself(tmp_path):
    """No signal reaches a process whose nodes went through shutdown while it exits."""
    spec = CONTROLLER_SPECS["bc"]
    # Exits 0 by itself 1 s after start; 3 if a SIGINT reaches it (as a teardown would fail).
    code = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGINT, lambda *a: sys.exit(3))\n"
        "print('ready', flush=True)\ntime.sleep(1.0)\n"
    )
    plan = plan_run("bc", "lockstep", tmp_path / "b.mcap")
    supervisor = Supervisor(plan, {spec.name: [sys.executable, "-c", code]}, tmp_path, {}, None)
    process = supervisor.start(spec)
    assert wait_until(lambda: "ready" in process.log_path.read_text(), TIMEOUT_S)
    supervisor.shut_down.add(spec.name)
    endings = supervisor.stop()
    assert endings[spec.name].code == 0 and endings[spec.name].signal is None


@pytest.mark.parametrize("delay_s", [0.19, 0.21, 0.23, 0.25, 0.3])
def test_sigint_while_a_node_exits_after_shutdown_ends_it_cleanly(
    ros_env, ros_domain, tmp_path, delay_s
):
    """The case that failed 31 of 36 times: SIGINT 0.2-0.3 s after the shutdown response."""
    spec = CONTROLLER_SPECS["bc"]
    command = [
        sys.executable,
        "-m",
        spec.module,
        *spec.args,
        "--ros-args",
        "-p",
        "autostart:=true",
    ]
    node = NodeProcess(
        NodeSpec(spec.name, spec.package, spec.executable, spec.module, 0, True),
        command,
        tmp_path / "node.log",
        ros_env,
    )
    try:
        with rclpy_context(ros_domain) as context:
            client = LifecycleClient(context, "stop_test")
            try:
                client.change_state(f"/{spec.name}", "shutdown", TIMEOUT_S)
            finally:
                client.close()
            time.sleep(delay_s)
            node.signal_group(signal.SIGINT)
        assert wait_until(lambda: node.poll() is not None, EXIT_S), node.tail()
        assert node.poll() == 0, node.tail()
    finally:
        node.signal_group(signal.SIGKILL)
        node.popen.wait()
