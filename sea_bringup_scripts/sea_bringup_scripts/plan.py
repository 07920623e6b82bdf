"""The plan of a run: which nodes, with which parameters, remappings and start conditions.

One function, :func:`plan_run`, gives what ``sea run`` starts and what
``launch/sim.launch.py`` launches for the same arguments; the two differ only where they
must: ``sea run`` drives the lifecycle of the plant and the controller (``autostart``
false) and adds its own watcher among the plant's ``joint_states`` readers; the launch file
has no lifecycle manager (they configure and activate themselves) and no watcher. Every
parameter here is set on top of the run's config file. Free of rclpy.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from sea_bringup_scripts.config import dds_environment
from sea_bringup_scripts.nodes import (
    PLANT,
    RECORDER,
    TRAJECTORY,
    NodeSpec,
    managed_nodes,
    run_nodes,
)
from sea_bringup_scripts.recording import DEFAULT_TOPICS
from sea_plant.validation import ParameterError

MODES = ("lockstep", "realtime")
#: The loop's 1 kHz topics (relative to the run's namespace), recorded from their first
#: message on.
LOOP_TOPICS = ("joint_states", "reference", "torque_command")


def check_namespace(namespace: str) -> str:
    """A ROS namespace as ``/a/b`` (``""`` for the root); ParameterError if not a valid one.

    Tokens of letters, digits and underscores, not starting with a digit.
    """
    tokens = [t for t in namespace.strip("/").split("/") if t] if namespace else []
    for token in tokens:
        if not (token.replace("_", "a").isalnum() and token.isascii()) or token[0].isdigit():
            raise ParameterError("namespace", namespace, "a ROS namespace such as /arm1")
    return "".join(f"/{t}" for t in tokens)


@dataclass(frozen=True)
class PlannedNode:
    """One node of a run as it is started.

    Attributes
    ----------
    spec : NodeSpec
        The node.
    parameters : dict
        Parameters set on top of the config file.
    remappings : tuple of (str, str)
        ``from:=to`` name remappings of the node.
    reads_config : bool
        It reads the run's config file (all but the recorder).
    """

    spec: NodeSpec
    parameters: dict[str, object]
    remappings: tuple[tuple[str, str], ...]
    reads_config: bool


@dataclass(frozen=True)
class RunPlan:
    """Every process and node of a run (:func:`plan_run`).

    Attributes
    ----------
    processes : tuple of NodeSpec
        The processes in start order (:func:`~sea_bringup_scripts.nodes.run_nodes`).
    nodes : dict
        Node name -> :class:`PlannedNode`, for every node of every process.
    managed : list of NodeSpec
        The lifecycle nodes ``sea run`` drives (configured in this order); empty for the
        launch file, where they activate themselves.
    namespace : str
        The run's ROS namespace, ``/a/b`` or ``""``.
    """

    processes: tuple[NodeSpec, ...]
    nodes: dict[str, PlannedNode]
    managed: list[NodeSpec]
    namespace: str

    def name(self, relative: str) -> str:
        """The fully qualified name of a node, topic or service name relative to the run."""
        return f"{self.namespace}/{relative}"

    def state_readers(self) -> list[str]:
        """The ``joint_states`` subscribers the plant waits for (node names).

        The started nodes' that read states (``sea run``'s watcher reads the reference only).
        """
        return [n for n, p in self.nodes.items() if p.spec.reads_states]


def transition_event_topic(plan: RunPlan, spec: NodeSpec) -> str:
    """The lifecycle transition topic of a managed node, ``<ns>/<node>/transition_event``."""
    return plan.name(f"{spec.name}/transition_event")


def plan_run(
    controller: str,
    mode: str,
    bag: str | Path,
    *,
    composed: bool = False,
    namespace: str = "",
    launch_file: bool = False,
) -> RunPlan:
    """The nodes of a run with ``controller`` in ``mode``, recorded to ``bag``.

    Lockstep: the plant steps once per command and publishes ``/clock``; every other node
    uses sim time and the controller waits for the reference sample of each state. Real
    time: wall clock everywhere, the controller takes the newest older sample if one is late,
    and the plant writes its loop statistics into the logs folder (:func:`plant_stats_path`).
    Start conditions: the plant's clock starts once every ``joint_states`` reader of the run
    (:meth:`RunPlan.state_readers`) is matched; the trajectory starts on the first state
    (lockstep) or the first command (real time); the plant and the controller are driven by
    ``sea run`` (``autostart`` false) or, ``launch_file``, activate themselves. The recorder
    writes ``bag``, with the transition events of the lifecycle nodes.

    In a ``namespace`` every node runs in it; a lockstep arm's ``/clock`` is remapped to
    ``<namespace>/clock`` in all its nodes (the plant's publisher, the time source of the
    others, the recorder), so that arms in different namespaces keep their own clocks.
    """
    if mode not in MODES:
        raise ParameterError("mode", mode, f"one of {list(MODES)}")
    namespace = check_namespace(namespace)
    processes = run_nodes(controller, composed)
    managed = managed_nodes(processes)
    lockstep = mode == "lockstep"
    remappings = (("/clock", f"{namespace}/clock"),) if namespace and lockstep else ()
    plan = RunPlan(processes, {}, [] if launch_file else managed, namespace)
    for spec in (n for s in processes for n in s.nodes):
        params: dict[str, object] = {}
        if spec == PLANT:
            params = {"mode": mode, "autostart": launch_file}
            if not lockstep:
                params["stats_output"] = str(plant_stats_path(bag))
        else:
            params["use_sim_time"] = lockstep
        if spec.package == "sea_controller":
            params["wait_for_reference"] = lockstep
            params["autostart"] = launch_file
        if spec == TRAJECTORY:
            # Real time: the plant runs (braked) before the controller's first command;
            # starting the reference then would hand the controller a step. Lockstep: t0 is
            # the first state.
            params["start_on"] = "first_state" if lockstep else "first_command"
        if spec == RECORDER:
            params["output"] = str(bag)
            params["topics"] = DEFAULT_TOPICS + [transition_event_topic(plan, m) for m in managed]
        plan.nodes[spec.name] = PlannedNode(spec, params, remappings, spec != RECORDER)
    plan.nodes[PLANT.name].parameters["min_subscribers"] = len(plan.state_readers())
    return plan


def ros_args(
    config: str | Path | None,
    params: Mapping[str, object],
    remappings: Sequence[tuple[str, str]] = (),
    namespace: str = "",
) -> list[str]:
    """``--ros-args [-r __ns:=NS] [-r from:=to ...] --params-file <config> -p name:=value ...``.

    Values are written as YAML (rcl parses them so): JSON spelling, so a string stays a string
    whatever it looks like (``"123"``, ``"true"``).
    """
    out = ["--ros-args"]
    if namespace:
        out += ["-r", f"__ns:={namespace}"]
    for old, new in remappings:
        out += ["-r", f"{old}:={new}"]
    if config is not None:
        out += ["--params-file", str(config)]
    for name, value in params.items():
        out += ["-p", f"{name}:={json.dumps(value)}"]
    return out


def node_command(
    spec: NodeSpec,
    config: str | Path | None,
    params: Mapping[str, object],
    remappings: Sequence[tuple[str, str]] = (),
    namespace: str = "",
) -> list[str]:
    """The command line of one node process (this interpreter, ``-m``)."""
    args = ros_args(config, params, remappings, namespace)
    return [sys.executable, "-m", spec.module, *spec.args, *args]


def process_command(plan: RunPlan, spec: NodeSpec, config: Path, log_dir: Path) -> list[str]:
    """The command line of one process of a run, with its nodes' planned parameters.

    A composition gets them in a parameter file of its own, one section per node, written
    into ``log_dir`` (a ``-p`` would set a parameter on each of its nodes).
    """
    node = plan.nodes[spec.nodes[0].name]
    if not spec.parts:
        file = config if node.reads_config else None
        return node_command(spec, file, node.parameters, node.remappings, plan.namespace)
    sections = {
        plan.name(n.name): {"ros__parameters": plan.nodes[n.name].parameters} for n in spec.parts
    }
    overrides = log_dir / f"{spec.name}.params.yaml"
    overrides.write_text(json.dumps(sections, indent=2))  # JSON is YAML
    command = node_command(spec, config, {}, node.remappings, plan.namespace)
    return command + ["--params-file", str(overrides)]


def default_bag_path(controller: str, mode: str, now: datetime.datetime | None = None) -> Path:
    """``out/run_<controller>_<mode>_<YYYYmmdd-HHMMSS>.mcap`` (local time)."""
    stamp = (now or datetime.datetime.now()).strftime("%Y%m%d-%H%M%S")
    return Path("out") / f"run_{controller}_{mode}_{stamp}.mcap"


def logs_dir(bag: str | Path) -> Path:
    """Folder of a run's node logs: ``<bag>.logs``."""
    return Path(f"{bag}.logs")


def make_run_folders(bag: str | Path) -> Path:
    """Create the folders a run writes into (the bag's, its logs folder); the logs folder.

    ``sea run`` and the launch file both call it: the real-time plant writes its statistics
    into the logs folder at its stop.
    """
    folder = logs_dir(bag)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def run_stats_path(bag: str | Path) -> Path:
    """``sea run``'s own figures of a run (``cpu_cores``: CPU of the nodes / wall time)."""
    return logs_dir(bag) / "run_stats.json"


def plant_stats_path(bag: str | Path) -> Path:
    """The real-time plant's loop statistics of a run (its ``stats_output``), in the logs folder."""
    return logs_dir(bag) / "plant_stats.json"


def run_environment(domain_id: int | None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of the node processes.

    Discovery stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``);
    ``ROS_DOMAIN_ID`` is ``domain_id`` or inherited; the suite's Fast DDS profile is loaded
    unless one is set (:func:`~sea_bringup_scripts.config.dds_environment`); Python output is
    unbuffered so that a dead node's log is complete.
    """
    env = dict(os.environ if base is None else base)
    env.update(dds_environment(env))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env
