"""``sea run``: the closed loop as separate ROS 2 processes, recorded to MCAP, then analysed.

A run starts four processes, each ``python -m <module> --ros-args --params-file <config>
-p ...`` (ros2 launch is not on PyPI; ``launch/sim.launch.py`` does the same on a full ROS
install): the recorder, the controller, the trajectory node and the plant; with
``--composed``, two: the recorder and :mod:`sea_bringup_scripts.composed` (trajectory,
controller and plant in one process, their parameters in a file of per-node sections). Each
process runs in its own process group, with its output in ``<bag>.logs/<process>.log``.

The plant and the controller are lifecycle nodes started with ``autostart:=false``; ``sea
run`` drives them through their ``change_state`` services
(:mod:`sea_bringup_scripts.lifecycle_client`): the controller is configured, then the plant
once every other node's ``joint_states`` subscription shows in the ROS graph (so that the
recorder is there for the first state); then the controller is activated, then the plant
(whose clock starts then). After the run: deactivate the controller, then the
plant, clean up and shut down both (they exit 0), then stop the other processes. A refused or
unanswered transition stops the run like a dead node, with a message naming the node and the
transition; after a failure the processes are stopped by signals only.

A small in-process node (:class:`~sea_bringup_scripts.supervisor.LoopWatcher`) follows the
stamps of the loop: the run lasts ``duration`` seconds of plant time from the trajectory's
start (sim time in lockstep, which may take more or less wall time; wall time in real time)
plus :data:`~sea_bringup_scripts.supervisor.STOP_MARGIN_S`, so that the state after the last
analysed sample (it carries that sample's torque) is recorded too. Then every process is
stopped, the loop's nodes first and the recorder last: a node shut down through its lifecycle
is given time to exit by itself, the others get SIGINT to their process group, then SIGTERM,
then SIGKILL, each after a timeout. A node that dies early, a SIGINT/SIGTERM to ``sea run``
itself, a start-up timeout or a stalled loop stop the run the same way, with a non-zero exit.
After a clean run the bag is analysed like ``sea sim`` (:func:`analyze.analyze_bag`, with the
plant section's ``joint_names`` and ``motor_names``).

This module is the command line; the run's nodes are :mod:`~sea_bringup_scripts.nodes`, their
parameters :mod:`~sea_bringup_scripts.plan`, the processes
:mod:`~sea_bringup_scripts.processes` and the supervision
:mod:`~sea_bringup_scripts.supervisor`.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

from sea_bringup_scripts.analyze import (
    BagAnalysis,
    analyze_bag,
    print_analysis,
    realtime_warnings,
)
from sea_bringup_scripts.arm_names import ArmNames
from sea_bringup_scripts.config import (
    build_experiment,
    load_config,
    namespaced_config,
    resolve_config,
)
from sea_bringup_scripts.nodes import CONTROLLER_SPECS, DEFAULT_RT_PRIORITY, WATCHER
from sea_bringup_scripts.plan import (
    MODES,
    check_namespace,
    default_bag_path,
    make_run_folders,
    plan_run,
    plant_stats_path,
    process_command,
    run_environment,
    run_stats_path,
)
from sea_bringup_scripts.processes import set_realtime_priority
from sea_bringup_scripts.sim import run_case
from sea_bringup_scripts.supervisor import EXIT_FAILED, LoopWatcher, RunError, Supervisor
from sea_plant.validation import check_scalar


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea run``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLER_SPECS), default="dsc")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument(
        "--duration", type=float, help="run length in s of plant time (default: config)"
    )
    parser.add_argument(
        "--bag", help="output .mcap (default: out/run_<controller>_<mode>_<time>.mcap)"
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: inherited)")
    parser.add_argument(
        "--namespace",
        default="",
        help="ROS namespace of every node of the run, e.g. /arm1 (lockstep: its own "
        "<namespace>/clock); the config's plain sections apply in it (default: none)",
    )
    parser.add_argument(
        "--composed",
        action="store_true",
        help="run plant, trajectory and controller in one process and executor (composed_loop)",
    )
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=60.0,
        help="wall time allowed for the nodes to come up, s (default 60)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=DEFAULT_RT_PRIORITY,
        help="realtime mode: SCHED_FIFO priority of the plant (controller one less, trajectory "
        "two less, recorder three less) where permitted (CAP_SYS_NICE: root, or an rtprio "
        "limit), else normal scheduling, said in each 'started' line; 0: normal scheduling "
        f"(default {DEFAULT_RT_PRIORITY}, as ros2_control's controller_manager; README "
        "Performance)",
    )
    parser.add_argument(
        "--stall-timeout",
        type=float,
        default=10.0,
        help="wall time without a new state after which the run fails, s (default 10)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``sea run``; returns the exit code."""
    config_path = resolve_config(args.config).resolve()
    # The offline experiment of the same file: validates it before any process starts and
    # gives the duration sea sim would use.
    namespace = check_namespace(args.namespace)
    config = load_config(config_path, namespace)
    experiment = build_experiment(config, args.controller, None, args.duration)
    duration = check_scalar("duration", experiment.duration, 0.0, None, lo_open=True)
    if args.domain_id is not None:
        check_scalar("domain-id", args.domain_id, 0, 232)
    bag = Path(args.bag or default_bag_path(args.controller, args.mode)).resolve()
    log_dir = make_run_folders(bag)
    plant_stats_path(bag).unlink(missing_ok=True)  # a former run's: no stale stall warning
    plan = plan_run(args.controller, args.mode, bag, composed=args.composed, namespace=namespace)
    if namespace:  # the nodes read it as the offline run did (plain sections apply there)
        config_path = namespaced_config(config_path, log_dir / "config.yaml")
    commands = {s.name: process_command(plan, s, config_path, log_dir) for s in plan.processes}
    env = run_environment(args.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    print(
        f"sea run: {args.controller} controller, {args.mode}, {duration:g} s, config "
        f"{config_path}, bag {bag}, ROS_DOMAIN_ID {env.get('ROS_DOMAIN_ID', '0 (default)')}",
        flush=True,
    )
    watcher = LoopWatcher(args.domain_id, namespace)
    supervisor = Supervisor(plan, commands, log_dir, env, watcher)
    if args.mode == "realtime":
        supervisor.rt_priority = int(check_scalar("rt-priority", args.rt_priority, 0, 97))
    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, supervisor.on_signal) for s in handled}
    failure: RunError | None = None
    if supervisor.rt_priority:  # the watcher's threads (Fast DDS's), until the analysis
        set_realtime_priority(os.getpid(), WATCHER.fifo_priority(supervisor.rt_priority))
    try:
        supervisor.run(duration, args.startup_timeout, args.stall_timeout)
    except RunError as exc:
        failure = exc
    finally:
        supervisor.close()
        endings = supervisor.stop()
        watcher.close()
        if supervisor.rt_priority:
            set_realtime_priority(os.getpid(), 0)
        for s, handler in previous.items():
            signal.signal(s, handler)
    if failure is not None:
        print(f"sea run: {failure}", file=sys.stderr)
    # After a failure, nodes stopped while starting up end uncleanly: only escalations count.
    # A managed node shut down through its lifecycle exits 0 before the stop. One whose
    # teardown hung past its bound did stop (its work is done, its outputs written): it is
    # said so, with where its log shows the hang, and does not fail the run.
    unclean = {
        name: ending
        for name, ending in endings.items()
        if not (
            ending.clean
            or ending.hung_in_teardown
            or (supervisor.ended_by_shutdown(name) and ending.code == 0)
        )
        and (failure is None or ending.escalated)
    }
    for name, ending in unclean.items():
        print(f"sea run: {name} did not stop cleanly ({ending})", file=sys.stderr)
    for name, ending in endings.items():
        if ending.hung_in_teardown:
            log = supervisor.processes[name].log_path
            print(
                f"sea run: warning: {name} stopped, then {ending}; its threads' tracebacks "
                f"are at the end of {log}",
                file=sys.stderr,
            )
    if failure is not None:
        return failure.exit_code
    cores = supervisor.node_cpu_cores
    run_stats_path(bag).write_text(
        json.dumps(
            {
                "cpu_cores": sum(cores.values()),
                "node_cpu_cores": cores,
                "loop_wall_s": supervisor.loop_wall_s,
            }
        )
    )
    # The arm's names, as the plant publishes them (the config's, else the defaults).
    names = ArmNames.of_parameters(config["plant_node"])
    analysis = analyze_bag(bag, duration, args.controller, names)
    print_analysis([analysis])
    stalled = None
    if args.mode == "realtime":  # lockstep equals sea sim: only real time can fall short
        print_realtime_warnings(analysis, config, duration)
        stalled = stall_warning(plant_stats_path(bag))
        if stalled is not None:
            print(stalled, file=sys.stderr)
    return EXIT_FAILED if unclean or stalled else 0


def stall_warning(stats_path: str | Path) -> str | None:
    """The warning line of a real-time run whose plant fell behind its clock, or None.

    ``stats_path``: the plant's loop statistics (:func:`plant_stats_path`); none (a plant
    that did not write them) is no warning. Such a run exits 1: the plant braked and skipped
    periods (docs/safety.md, "A plant that fell behind its clock").
    """
    try:
        stats = json.loads(Path(stats_path).read_text())
    except (OSError, ValueError):
        return None
    stalls = int(stats.get("stalls", 0))
    if stalls == 0:
        return None
    return (
        f"sea run: WARNING: the plant fell behind its clock {stalls} time(s) by more than "
        f"command_timeout (longest {stats.get('stall_ms_max', float('nan')):.0f} ms, "
        f"{stats.get('skipped_steps', 0)} periods skipped with the brake engaged): the run is "
        "not the experiment (docs/safety.md, 'A plant that fell behind its clock')"
    )


def print_realtime_warnings(analysis: BagAnalysis, config: dict, duration: float) -> None:
    """A warning line (stderr) for each way a real-time run fell short of its lockstep twin."""
    _, _, reference = run_case(config, analysis.controller, "nominal", 0.0, duration)
    for warning in realtime_warnings(analysis, reference):
        print(f"sea run: WARNING: {warning}", file=sys.stderr)
