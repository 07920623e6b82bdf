"""A run's stop after the lifecycle ``shutdown`` (issue 12 item 1).

A node shut down through its lifecycle exits by itself, 0.2 s later (its linger); ``sea
run`` waits for that exit before it signals anyone, and a signal that still comes while a node
exits (a user's Ctrl-C) does not turn its exit into a hang or a kill.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from ros_helpers import rclpy_context, wait_until

from sea_bringup_scripts.lifecycle_client import LifecycleClient
from sea_bringup_scripts.nodes import CONTROLLER_SPECS, NodeSpec
from sea_bringup_scripts.plan import plan_run
from sea_bringup_scripts.processes import Ending, NodeProcess
from sea_bringup_scripts.supervisor import Supervisor
from sea_plant.ros_common import EXIT_BOUND_S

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


# -- a node process's teardown: the participant freed in run_node, the exit bounded ----------

# Threads of a DDS participant (Fast DDS 2.14 names them); the shared-memory watchdog is a
# process-wide singleton that lives to the exit.
PARTICIPANT_THREADS = ("dds.ev.", "dds.udp.", "dds.shm.", "dds.asyn.")
# Built and stopped at once by run_node; each process builds one of the suite's node types.
NODE_MAKERS = {
    "controller": "from sea_controller.controller_node import ControllerNode as N\n"
    "make = lambda: N('dsc')",
    "plant": "from sea_plant.plant_node import PlantNode as N\nmake = N",
    "driver": "from sea_plant.driver import DriverNode as N, LoopbackTransport as T\n"
    "make = lambda: N(T)",
    "trajectory": "from sea_trajectory.trajectory_node import TrajectoryNode as N\nmake = N",
    "composed_loop": "from sea_bringup_scripts.composed import ComposedLoop as N\n"
    "make = lambda: N('bc')",
}
PROBE = """
import os, sys
from sea_plant.ros_common import run_node
{maker}

def participant_threads():
    tasks = os.listdir("/proc/self/task")
    names = [open(f"/proc/self/task/{{t}}/comm").read().strip() for t in tasks]
    return sorted(n for n in names if n.startswith({threads!r}) and n != "dds.shm.wdog")

def spin(node):
    print("while spinning:", participant_threads(), flush=True)

code = run_node("probe", make, spin, sys.argv[:1])
print("after run_node:", participant_threads(), flush=True)
sys.exit(code)
"""


@pytest.mark.parametrize("kind", sorted(NODE_MAKERS))
def test_run_node_deletes_the_dds_participant_before_the_exit(ros_env, kind):
    """Not left to Fast DDS's static destructors in exit(), where nothing bounds a hang."""
    script = PROBE.format(maker=NODE_MAKERS[kind], threads=PARTICIPANT_THREADS)
    proc = subprocess.run(
        [sys.executable, "-c", script],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    during = re.search(r"while spinning: \[(.*)\]", proc.stdout)
    assert during and "dds.ev." in during.group(1), output  # the participant was there
    assert "after run_node: []" in proc.stdout, output


# Hangs of a node's teardown: in destroy_node with the GIL held (a C call that never
# returns), in Python's finalisation (a destructor), a non-daemon thread that never ends.
HANGING_NODE = """
import ctypes, sys, threading, time
from rclpy.node import Node
from sea_plant.ros_common import run_node

HANG = sys.argv[1]
sleep_holding_the_gil = ctypes.PyDLL(None).sleep  # PyDLL: the call keeps the GIL


class HangingNode(Node):
    def destroy_node(self):
        super().destroy_node()
        if HANG == "destroy_node":
            sleep_holding_the_gil(600)


class HangsWhenFinalised:
    def __del__(self):
        sleep_holding_the_gil(600)


def spin(node):
    if HANG == "finalisation":
        globals()["left_for_the_exit"] = HangsWhenFinalised()
    elif HANG == "thread":
        threading.Thread(target=time.sleep, args=(600,), name="never_ends").start()
    print("stopping", flush=True)


sys.exit(run_node("hanging_node", lambda: HangingNode("hanging_node"), spin, sys.argv[:1]))
"""


@pytest.mark.parametrize("where", ["destroy_node", "finalisation", "thread"])
def test_a_teardown_that_hangs_ends_the_process_at_its_exit_bound(ros_env, tmp_path, where):
    """Killed by SIGALRM (stopped, then hung), every thread's traceback in its output."""
    log = tmp_path / "node.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-c", HANGING_NODE, where],
            env=ros_env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        code = proc.wait(timeout=EXIT_BOUND_S + EXIT_S)
    except subprocess.TimeoutExpired:
        code = None
    finally:
        with contextlib.suppress(ProcessLookupError):  # anything left in its group
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    text = log.read_text(errors="replace")
    assert code == -signal.SIGALRM, text
    assert "stopping" in text and "most recent call first" in text, text
    if where == "destroy_node":
        assert "in destroy_node" in text, text
    ending = Ending(code, None)
    assert ending.hung_in_teardown and "hung in its teardown" in str(ending)
