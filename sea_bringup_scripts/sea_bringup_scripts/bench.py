"""``sea bench``: the suite's performance figures, from benchmarks anyone can rerun.

``sea bench [--only NAME[,NAME]] [--json FILE]`` runs the benchmarks of :data:`BENCHMARKS` and
prints one line per benchmark; the JSON file holds a list with one object per benchmark:
``{"benchmark": name, "status": "ok", <its keys>...}``. Benchmarks report figures; nothing
here passes or fails on a timing.

Every figure is wall-clock time on this machine, with other load included: each result also
carries ``load_average`` (the 1-minute load average when it started) and, where it helps to
tell the code's cost from the machine's load, the process CPU time.

Adding a benchmark: write ``run(args) -> dict`` returning the benchmark's keys (and, if it
needs options, ``add_arguments(parser)``), and register it in :data:`BENCHMARKS`.

``loop`` and ``record`` run ``sea run --mode realtime`` (:func:`realtime_run`: all the nodes as
processes on this machine, the loop's under SCHED_FIFO when permitted) and read the figures
the run leaves next to its bag: the plant's loop statistics (``plant_stats.json``, measured at
the plant) and the nodes' CPU (``run_stats.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sea_bringup_scripts import bringup
from sea_bringup_scripts.analyze import analyze_bag
from sea_bringup_scripts.config import (
    build_experiment,
    load_config,
    physics_params,
    resolve_config,
)
from sea_bringup_scripts.nodes import DEFAULT_RT_PRIORITY
from sea_bringup_scripts.plan import plant_stats_path, run_stats_path
from sea_bringup_scripts.processes import set_realtime_priority
from sea_bringup_scripts.sim import run_case
from sea_bringup_scripts.simulation import SimResult, simulate, simulate_batch
from sea_bringup_scripts.study import perturbed_params
from sea_controller import make_controller
from sea_plant import SeaModel
from sea_plant.validation import default_names


@dataclass(frozen=True)
class Benchmark:
    """One entry of :data:`BENCHMARKS`.

    Attributes
    ----------
    name : str
        Its name, for ``--only``.
    description : str
        What it measures (one line).
    keys : tuple of str
        The keys its result has (besides ``benchmark``, ``status``, ``load_average``).
    run : callable or None
        ``run(args) -> dict`` with the parsed ``sea bench`` options; None: not written yet.
    add_arguments : callable or None
        Adds the benchmark's own options to the ``sea bench`` parser.
    """

    name: str
    description: str
    keys: tuple[str, ...]
    run: Callable[[argparse.Namespace], dict] | None = None
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


def _percentiles_us(ns: list[int]) -> tuple[float, float]:
    a = np.asarray(ns, dtype=float) * 1e-3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def time_steps(controller, states: np.ndarray, refs: np.ndarray, dt: float, count: int):
    """Wall time (ns) of ``count`` controller steps on recorded states and references.

    The steps cycle through ``states`` / ``refs`` (one per sample of a closed-loop run) with
    time advancing by ``dt``, so the controller sees a realistic, moving input.
    """
    clock = time.perf_counter_ns
    controller.reset(states[0], refs[0])
    out = []
    k_max = len(states)
    for k in range(count):
        x, ref, t = states[k % k_max], refs[k % k_max], k * dt
        start = clock()
        controller.step(t, x, ref)
        out.append(clock() - start)
    return out


def bench_step(args: argparse.Namespace) -> dict:
    """Controller compute time per step, DSC-BC and BC (compiled)."""
    config = load_config(args.config)
    result = {}
    for kind in ("dsc", "bc"):
        exp = build_experiment(config, kind)
        run = simulate(exp.plant, exp.controller, exp.reference, 1.0, exp.x0, exp.dt)
        ctrl = make_controller(kind, exp.nominal, exp.controller.gains.to_dict(), exp.dt)
        p50, p99 = _percentiles_us(time_steps(ctrl, run.x, run.reference, exp.dt, args.iterations))
        result[f"{kind}_us_p50"], result[f"{kind}_us_p99"] = p50, p99
    result["iterations"] = args.iterations
    return result


def _median_us(work: Callable[[int], object], count: int) -> float:
    """Median wall time (us) of ``work(k)`` over ``count`` calls (``k`` the call's number)."""
    clock = time.perf_counter_ns
    out = np.empty(count)
    for k in range(count):
        start = clock()
        work(k)
        out[k] = clock() - start
    return float(np.median(out) * 1e-3)


def bench_path(args: argparse.Namespace) -> dict:
    """What each step of one control period costs, in-process (us, median), DSC-BC, N = 2.

    The pieces of the path state -> controller -> command -> plant -> state, each timed on
    its own (hot: the same call over and over) with the objects the nodes use, the CDR
    codecs of :mod:`sea_plant.cdr` included (rclpy's own serialization, the path not taken,
    beside them); then the controller node's whole state callback in the loop's rhythm
    (:func:`time_controller_callback`: cold, as in a run, about twice the sum of its hot
    pieces). The transport and the executor's wake-ups are what the ``loop`` benchmark's
    latency adds on top.
    """
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from sea_plant.cdr import (
        Float64ArrayDecoder,
        Float64ArrayEncoder,
        JointStateDecoder,
        JointStateEncoder,
    )
    from sea_plant.safety import TorqueLimiter
    from sea_trajectory.window import DEFAULT_WINDOW_SAMPLES, ReferenceTrack
    from sea_trajectory.window_cdr import WindowDecoder, WindowEncoder

    config = load_config(args.config)
    exp = build_experiment(config, "dsc")
    run = simulate(exp.plant, exp.controller, exp.reference, 3.0, exp.x0, exp.dt)
    count, n, period = args.iterations, exp.plant.n, round(exp.dt * 1e9)
    states, rows = run.x, run.reference[:, :3]
    names = default_names("joint", n) + default_names("motor", n)
    offsets = [k * period for k in range(DEFAULT_WINDOW_SAMPLES + 1)]
    width = len(offsets)
    state_msg = JointState(name=names, position=[0.0] * 2 * n, velocity=[0.0] * 2 * n)
    state_msg.effort = [0.0] * 2 * n
    state_cdr, decode_state = JointStateEncoder(names), JointStateDecoder()
    zeros = np.zeros(2 * n)
    state_bytes = state_cdr.encode(0, zeros, zeros, zeros)
    command_cdr, decode_command = Float64ArrayEncoder("motors", n), Float64ArrayDecoder()
    command_bytes = command_cdr.encode(rows[0, 0])
    encoder, decoder = WindowEncoder(names[:n], offsets), WindowDecoder()
    windows = [encoder.encode(k * period, rows[k : k + width]) for k in range(len(rows) - width)]
    window_msg = deserialize_message(windows[0], JointTrajectory)
    integrator = exp.plant.integrator(exp.dt, exp.substeps)
    controller, limiter = exp.controller, TorqueLimiter(150.0, 1e5, exp.dt, n=n)
    controller.reset(states[0], run.reference[0])
    track = ReferenceTrack(n)
    command = Float64MultiArray(data=rows[0, 0].tolist())
    k_max = len(windows)

    def track_window(k: int) -> None:
        window = decoder(windows[k % k_max])
        track.add(window.times_ns, window.samples)

    held = ReferenceTrack(n)
    first = decoder(windows[0])
    held.add(first.times_ns, first.samples)

    def sample(k: int) -> None:  # the sample of a state within the held window
        held.sample((k % width) * period)

    figures = {
        "plant_integrate_us": _median_us(
            lambda k: integrator.step(states[k % 1000], rows[0, 0]), count
        ),
        "state_encode_us": _median_us(lambda k: state_cdr.encode(k, zeros, zeros, zeros), count),
        "state_decode_us": _median_us(lambda k: decode_state(state_bytes), count),
        "window_decode_and_hold_us": _median_us(track_window, count),
        "reference_sample_us": _median_us(sample, count),
        "controller_step_us": _median_us(
            lambda k: controller.step(k * exp.dt, states[k % 1000], run.reference[k % 1000]),
            count,
        ),
        "torque_limit_us": _median_us(lambda k: limiter.apply(rows[0, 0], exp.dt), count),
        "command_encode_us": _median_us(lambda k: command_cdr.encode(rows[0, 0]), count),
        "command_decode_us": _median_us(lambda k: decode_command(command_bytes), count),
        "window_encode_us": _median_us(
            lambda k: encoder.encode(k * period, rows[k % k_max : k % k_max + width]), count
        ),
        # The path not taken: rclpy's own (de)serialization of the same messages.
        "state_rclpy_serialize_us": _median_us(lambda k: serialize_message(state_msg), count),
        "command_rclpy_serialize_us": _median_us(lambda k: serialize_message(command), count),
        "window_rclpy_deserialize_us": _median_us(
            lambda k: deserialize_message(windows[k % k_max], JointTrajectory), count // 4
        ),
        "window_rclpy_serialize_us": _median_us(
            lambda k: serialize_message(window_msg), count // 4
        ),
        "window_points": width,
        "iterations": count,
    }
    # The whole state callback of a real node, over one run of the trajectory (3 s, paced).
    callback = time_controller_callback(
        resolve_config(args.config), run.x, run.reference[:, :3], period, args.domain_id
    )
    p50, p99 = _percentiles_us(callback)
    figures["controller_callback_us_p50"], figures["controller_callback_us_p99"] = p50, p99
    figures["controller_callbacks"] = int(callback.size)
    return figures


def time_controller_callback(
    config_path: Path, states: np.ndarray, rows: np.ndarray, period_ns: int, domain: int
) -> np.ndarray:
    """Wall time (ns) of a DSC-BC node's state callback, in-process, one per state.

    A real ``dsc_node`` (the config's parameters, realtime: no waiting for references) in
    its own context, fed the CDR bytes the plant and the trajectory node publish: the state
    ``states[k]`` stamped ``t_k`` when the system clock reaches ``t_k`` (its watchdog judges
    the age on that clock), a window of :data:`DEFAULT_WINDOW_SAMPLES` samples of ``rows``
    every :data:`DEFAULT_WINDOW_STRIDE` states. What the figure leaves out is what the loop
    benchmark adds: the transport and the wake-ups.
    """
    import rclpy
    from rclpy.context import Context

    from sea_controller.controller_node import ControllerNode
    from sea_plant.cdr import JointStateEncoder
    from sea_trajectory.window import DEFAULT_WINDOW_SAMPLES, DEFAULT_WINDOW_STRIDE
    from sea_trajectory.window_cdr import WindowEncoder

    n = rows.shape[-1]
    joints, motors = default_names("joint", n), default_names("motor", n)
    width = DEFAULT_WINDOW_SAMPLES + 1
    state_cdr = JointStateEncoder(joints + motors)
    window_cdr = WindowEncoder(joints, [k * period_ns for k in range(width)])
    context = Context()
    ros_args = ["--ros-args", "--params-file", str(config_path), "-p", "wait_for_reference:=false"]
    ros_args += ["--log-level", "warn"]
    rclpy.init(args=ros_args, context=context, domain_id=domain)
    node = ControllerNode("dsc", context=context)
    try:
        count = len(states) - width
        out = np.empty(count)
        clock = time.perf_counter_ns
        start_ns = (time.time_ns() // period_ns + 1) * period_ns
        for k in range(count):
            stamp = start_ns + k * period_ns
            if k % DEFAULT_WINDOW_STRIDE == 0:
                node.on_reference(window_cdr.encode(stamp, rows[k : k + width]))
            q, qd, theta, thetad = np.split(states[k], 4)
            data = state_cdr.encode(stamp, np.r_[q, theta], np.r_[qd, thetad], np.zeros(2 * n))
            while time.time_ns() < stamp:
                pass
            begin = clock()
            node.on_state(data)
            out[k] = clock() - begin
        if node.commands != count:
            raise RuntimeError(f"{node.commands} commands for {count} states: not timed")
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    return out


def simulate_solve_ivp(
    plant: SeaModel, controller, reference, duration: float, x0, dt: float, rtol, atol
) -> SimResult:
    """The closed loop of :func:`simulate`, with the plant integrated by ``solve_ivp``.

    The controller is sampled every ``dt`` s and its torque held in between (ZOH): one
    adaptive RK45 solve per sample interval of :meth:`SeaModel.dynamics` (the reference).
    The baseline of the ``sim`` benchmark.
    """
    from scipy.integrate import solve_ivp  # only the baseline needs scipy

    n_steps = int(round(duration / dt)) + 1
    t = np.arange(n_steps) * dt
    refs = reference.sample_many(t)
    xs = np.empty((n_steps, x0.size))
    us = np.empty((n_steps, plant.n))
    x = np.asarray(x0, dtype=float)
    controller.reset(x, refs[0])
    for k in range(n_steps):
        u = controller.step(t[k], x, refs[k])
        xs[k], us[k] = x, u
        sol = solve_ivp(
            lambda _, y, u=u: plant.dynamics(y, u), (t[k], t[k] + dt), x, rtol=rtol, atol=atol
        )
        x = sol.y[:, -1]
    return SimResult(t=t, x=xs, u=us, reference=refs)


def bench_sim(args: argparse.Namespace) -> dict:
    """Real-time factor of ``sea sim``'s DSC-BC run, and of the same loop with ``solve_ivp``."""
    config = load_config(args.config)
    walls, cpus, result = [], [], None
    for _ in range(args.repeats):
        cpu = time.process_time()
        settings, result, _ = run_case(config, "dsc", "nominal", 0.0, args.duration)
        cpus.append(time.process_time() - cpu)
        walls.append(settings["wall_time_s"])
    duration = settings["duration_s"]
    exp = build_experiment(config, "dsc", None, args.duration)
    rtol, atol = 1e-8, 1e-10
    start, cpu = time.perf_counter(), time.process_time()
    baseline = simulate_solve_ivp(
        exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt, rtol, atol
    )
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "realtime_factor": duration / float(np.median(walls)),
        "baseline_realtime_factor": duration / wall,
        "realtime_factor_best": duration / min(walls),
        "realtime_factor_cpu": duration / float(np.median(cpus)),
        "baseline_realtime_factor_cpu": duration / cpu,
        "duration_s": duration,
        "repeats": args.repeats,
        "baseline_rtol": rtol,
        "baseline_atol": atol,
        "baseline_max_state_difference": float(np.abs(baseline.x - result.x).max()),
    }


def bench_batch(args: argparse.Namespace) -> dict:
    """Seconds for ``--plants`` DSC-BC runs at once, each with its own +-20 % nominal model."""
    config = load_config(args.config)
    exp = build_experiment(config, "dsc", None, args.duration)
    rng = np.random.default_rng(0)
    true = physics_params(config["plant_node"])
    nominal = [perturbed_params(true, 0.2, rng)[0] for _ in range(args.plants)]
    start, cpu = time.perf_counter(), time.process_time()
    ctrl = make_controller("dsc", nominal, exp.controller.gains.to_dict(), exp.dt)
    with np.errstate(all="ignore"):  # a few of the perturbed arms diverge (see `sea study`)
        simulate_batch(exp.plant, ctrl, exp.reference, exp.duration, exp.x0, exp.dt, exp.substeps)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    steps = args.plants * (int(round(exp.duration / exp.dt)) + 1)
    return {
        "plants": args.plants,
        "seconds": seconds,
        "cpu_seconds": cpu,
        "duration_s": exp.duration,
        "controller": "dsc",
        "plant_steps_per_s": steps / seconds,
    }


def bench_tune(args: argparse.Namespace) -> dict:
    """``sea tune`` evaluations per second: in this process, on the local cluster, on two workers.

    The same tune (DSC-BC on the config, ``--tune-trials`` trials of ``--tune-samples``
    models at +-20 %, ``--duration`` s runs, one batch of all the trials) on each of: one
    worker thread in this process, the embedded local cluster (one worker process per core),
    and a spawned ``dask scheduler`` with two ``dask worker`` processes on loopback. Each
    from a fresh study; the cluster's start-up is not timed, the tasks' shipping is.
    """
    from sea_bringup_scripts import cluster, tune

    config = load_config(args.config)
    spec = tune.make_spec(config, "dsc", 0.2, args.tune_samples, 0, duration=args.duration)
    trials = args.tune_trials

    def rate(client, database: str) -> float:
        storage = f"sqlite:///{database}"
        start = time.perf_counter()
        tune.run_tune(spec, trials, client, storage, batch=trials)
        return trials / (time.perf_counter() - start)

    out = {"trials": trials, "samples": args.tune_samples, "duration_s": spec.duration}
    with tempfile.TemporaryDirectory() as folder:
        with cluster.dask_client(workers=1) as client:
            out["in_process_evaluations_per_s"] = rate(client, f"{folder}/a.db")
        with cluster.dask_client() as client:
            out["local_workers"] = len(client.scheduler_info(n_workers=-1)["workers"])
            out["local_cluster_evaluations_per_s"] = rate(client, f"{folder}/b.db")
        with cluster.spawned_cluster(2) as spawned, cluster.dask_client(spawned.address) as client:
            out["two_workers_evaluations_per_s"] = rate(client, f"{folder}/c.db")
    return out


def realtime_run(args: argparse.Namespace, duration: float, folder: Path) -> tuple[Path, dict]:
    """One ``sea run --mode realtime`` of ``duration`` s into ``folder``; its bag and figures.

    The figures: the plant's :meth:`~sea_plant.plant_node.PlantNode.loop_statistics` plus
    ``cpu_cores`` (CPU time of the four node processes over the loop's wall time). A run in
    which the machine stalled the plant past its ``command_timeout`` (``sea run`` exits 1 and
    warns, ``stalls`` > 0 in the statistics) is a figure too: the stalls are reported.

    Raises
    ------
    RuntimeError
        The run failed otherwise (its exit code and output are in ``folder``).
    """
    bag = folder / f"bench_{args.loop_controller}_realtime.mcap"
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    argv = ["--mode", "realtime", "--controller", args.loop_controller, "--bag", str(bag)]
    argv += ["--duration", str(duration), "--rt-priority", str(args.rt_priority)]
    if args.config:
        argv += ["--config", args.config]
    if args.domain_id is not None:
        argv += ["--domain-id", str(args.domain_id)]
    if args.composed:
        argv += ["--composed"]
    code = bringup.main(parser.parse_args(argv))
    stalled = code == bringup.EXIT_FAILED and bringup.stall_warning(plant_stats_path(bag))
    if code != 0 and not stalled:
        raise RuntimeError(f"sea run {' '.join(argv)} failed with exit code {code}")
    stats = json.loads(plant_stats_path(bag).read_text())
    stats.update(json.loads(run_stats_path(bag).read_text()))
    return bag, stats


def tracking_figures(bag: Path, duration: float, controller: str, config: str | None) -> dict:
    """Max |e| (rad), max |u| (N m) per joint and clipped commands of a real-time run's bag.

    Beside them those of its lockstep twin (``sea sim`` of the same experiment: what lockstep
    runs equal) and their ratios.
    """
    analysis = analyze_bag(bag, duration, controller)
    _, _, reference = run_case(
        load_config(resolve_config(config)), controller, "nominal", 0.0, duration
    )
    figures = {"clipped_commands": analysis.clipped_commands}
    for key, name in (("max_abs_error", "max_error_rad"), ("max_abs_torque", "max_torque_nm")):
        run, twin = np.asarray(analysis.metrics[key]), np.asarray(reference[key])
        figures[name] = run.tolist()
        figures[f"lockstep_{name}"] = twin.tolist()
        figures[f"{name}_ratio"] = (run / twin).tolist()
    return figures


def bench_loop(args: argparse.Namespace) -> dict:
    """``sea run --mode realtime`` with the recorder: rate, latency, misses, CPU, tracking."""
    with tempfile.TemporaryDirectory(prefix="sea_bench_loop_") as folder:
        bag, stats = realtime_run(args, args.loop_duration, Path(folder))
        tracking = tracking_figures(bag, args.loop_duration, args.loop_controller, args.config)
    keys = ("rate_hz", "latency_ms_p50", "latency_ms_p99", "latency_ms_max", "missed_fraction")
    result = {k: stats[k] for k in keys}
    result.update(
        cpu_cores=stats["cpu_cores"],
        **{f"cpu_cores_{name}": cores for name, cores in stats["node_cpu_cores"].items()},
        controller=args.loop_controller,
        duration_s=args.loop_duration,
        steps=stats["steps"],
        commands=stats["commands"],
        missed=stats["missed"],
        late_ticks=stats["late_ticks"],
        lateness_ms_max=stats["lateness_ms_max"],
        stalls=stats.get("stalls", 0),
        **tracking,
        rt_priority=args.rt_priority,
        composed=args.composed,
    )
    return result


def bench_record(args: argparse.Namespace) -> dict:
    """The recorder under a realtime run (3 topics at 1 kHz), and ``sea analyze``'s reading."""
    with tempfile.TemporaryDirectory(prefix="sea_bench_record_") as folder:
        bag, stats = realtime_run(args, args.record_duration, Path(folder))
        start, cpu = time.perf_counter(), time.process_time()
        analysis = analyze_bag(bag)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    counts = analysis.recorder_counts
    written = sum(c["written"] for c in counts.values())
    lost = sum(c["received"] - c["written"] for c in counts.values()) + analysis.steps.missing
    messages = sum(analysis.message_counts.values())
    return {
        "messages_per_s": written / stats["loop_wall_s"],
        "lost": lost,
        "read_messages_per_s": messages / seconds,
        "read_cpu_seconds": cpu,
        "messages": messages,
        "duration_s": args.record_duration,
        "note": "messages_per_s: the rate the realtime loop offers (3 topics at 1 kHz), "
        "not the recorder's limit",
    }


def timer_lateness(duration_s: float, period_s: float = 1e-3) -> dict:
    """A bare 1 kHz timer loop: how late this machine wakes a thread at absolute deadlines.

    The loop sleeps until ``t_0 + k period`` (``time.sleep`` on the remaining time, the timer
    slack at 1 us as in the plant) and does nothing else, so what it measures is the
    machine's own scheduling: the floor under any loop's missed cycles here, whatever the
    code. Returns ``late_fraction`` (ticks that started more than a period late),
    ``late_ms_p50``, ``late_ms_p99``, ``late_ms_max`` and ``ticks``.
    """
    from sea_plant.actuator_node import reduce_timer_slack

    reduce_timer_slack()
    ticks = int(round(duration_s / period_s))
    late = np.empty(ticks)
    start = time.monotonic()
    for k in range(ticks):
        deadline = start + (k + 1) * period_s
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        late[k] = time.monotonic() - deadline
    p50, p99, top = np.percentile(late, [50, 99, 100]) * 1e3
    return {
        "late_fraction": float(np.mean(late > period_s)),
        "late_ms_p50": float(p50),
        "late_ms_p99": float(p99),
        "late_ms_max": float(top),
        "ticks": ticks,
    }


def bench_timer(args: argparse.Namespace) -> dict:
    """:func:`timer_lateness` for ``--timer-duration`` s, under ``--rt-priority`` if allowed."""
    priority = args.rt_priority
    error = set_realtime_priority(os.getpid(), priority) if priority else None
    try:
        result = timer_lateness(args.timer_duration)
    finally:
        if priority and error is None:
            set_realtime_priority(os.getpid(), 0)
    result.update(duration_s=args.timer_duration, rt_priority=priority if error is None else 0)
    return result


def _add_timer_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--timer-duration", type=float, default=30.0, help="timer: run length, s (default 30)"
    )


def _add_loop_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--loop-duration", type=float, default=30.0, help="loop: run length, s (default 30)"
    )
    parser.add_argument(
        "--loop-controller", choices=("dsc", "bc"), default="dsc", help="loop, record: controller"
    )
    parser.add_argument("--domain-id", type=int, help="loop, record: ROS_DOMAIN_ID")
    parser.add_argument(
        "--composed",
        action="store_true",
        help="loop, record: plant, trajectory and controller in one process (sea run --composed)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=DEFAULT_RT_PRIORITY,
        help="loop, record: SCHED_FIFO priority of the plant (sea run --rt-priority; 0: none; "
        f"default {DEFAULT_RT_PRIORITY}, as sea run's); timer: of the timer loop",
    )


def _add_record_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--record-duration", type=float, default=10.0, help="record: run length, s (default 10)"
    )


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be >= 1")
    return value


def _add_step_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--iterations",
        type=_positive_int,
        default=20000,
        help="step: timed steps per controller (the reference ones get 1/20 of them); path: "
        "calls timed per piece",
    )


def _add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=_positive_int, default=3, help="sim: runs timed (median)")


def _add_batch_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plants", type=_positive_int, default=1000, help="batch: arms at once")


def _add_tune_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tune-trials", type=_positive_int, default=16, help="tune: trials per cluster kind"
    )
    parser.add_argument(
        "--tune-samples", type=_positive_int, default=8, help="tune: models per trial"
    )


#: The benchmarks of ``sea bench``, in the order they run.
BENCHMARKS: dict[str, Benchmark] = {
    b.name: b
    for b in (
        Benchmark(
            "timer",
            "a bare 1 kHz timer loop (sleep to absolute deadlines, no work): the machine's "
            "own wake-up lateness, the floor under the loop's missed cycles",
            ("late_fraction", "late_ms_p50", "late_ms_p99", "late_ms_max"),
            bench_timer,
            _add_timer_arguments,
        ),
        Benchmark(
            "loop",
            "30 s of `sea run --mode realtime` with the recorder: rate and state-to-command "
            "latency at the plant, missed cycles, CPU of all nodes",
            (
                "rate_hz",
                "latency_ms_p50",
                "latency_ms_p99",
                "latency_ms_max",
                "missed_fraction",
                "cpu_cores",
            ),
            bench_loop,
            _add_loop_arguments,
        ),
        Benchmark(
            "path",
            "what each step of one control period costs in-process, us (median): plant, "
            "state message, window, reference sample, controller, limits, command; the "
            "controller node's whole state callback (p50, p99)",
            (
                "plant_integrate_us",
                "state_decode_us",
                "window_decode_and_hold_us",
                "controller_step_us",
                "window_encode_us",
                "window_rclpy_deserialize_us",
                "controller_callback_us_p50",
                "controller_callback_us_p99",
            ),
            bench_path,
            lambda parser: None,  # --iterations, step's
        ),
        Benchmark(
            "step",
            "controller compute time per step (compiled)",
            ("dsc_us_p50", "dsc_us_p99", "bc_us_p50", "bc_us_p99"),
            bench_step,
            _add_step_arguments,
        ),
        Benchmark(
            "sim",
            "offline closed loop of `sea sim` (DSC-BC, paper run) vs the same loop on solve_ivp",
            ("realtime_factor", "baseline_realtime_factor"),
            bench_sim,
            _add_sim_arguments,
        ),
        Benchmark(
            "batch",
            "vectorised simulation of M perturbed arms at once (the engine of `sea study`)",
            ("plants", "seconds"),
            bench_batch,
            _add_batch_arguments,
        ),
        Benchmark(
            "tune",
            "`sea tune` evaluations per second: in-process, local cluster, two-worker cluster",
            (
                "in_process_evaluations_per_s",
                "local_cluster_evaluations_per_s",
                "two_workers_evaluations_per_s",
            ),
            bench_tune,
            _add_tune_arguments,
        ),
        Benchmark(
            "record",
            "recorder sustained messages/s with none lost, and `sea analyze` decode speed",
            ("messages_per_s", "lost", "read_messages_per_s"),
            bench_record,
            _add_record_arguments,
        ),
    )
}


def _only(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown benchmark {unknown}: one of {list(BENCHMARKS)}")
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea bench``: the common ones and each benchmark's own."""
    parser.add_argument(
        "--only", type=_only, help=f"comma-separated benchmarks among {', '.join(BENCHMARKS)}"
    )
    parser.add_argument("--json", help="write the results to this JSON file")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument(
        "--duration", type=float, help="sim, batch, tune: run length in s (default: config, 6 s)"
    )
    for b in BENCHMARKS.values():
        if b.add_arguments is not None:
            b.add_arguments(parser)


def run_benchmarks(names: list[str], args: argparse.Namespace) -> list[dict]:
    """Run the named benchmarks in registry order; one result object each."""
    results = []
    for name in (n for n in BENCHMARKS if n in names):
        b = BENCHMARKS[name]
        entry = {"benchmark": name, "load_average": os.getloadavg()[0]}
        if b.run is None:
            entry.update(status="not implemented", **dict.fromkeys(b.keys))
        else:
            entry.update(status="ok", **b.run(args))
        results.append(entry)
    return results


def format_results(results: list[dict]) -> str:
    """One line per benchmark: its keys and values."""

    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = []
    for r in results:
        b = BENCHMARKS[r["benchmark"]]
        if r["status"] != "ok":
            lines.append(f"{b.name:<7} {r['status']} (keys: {', '.join(b.keys)})")
            continue
        main = [f"{k}={fmt(r[k])}" for k in b.keys]
        extra = [f"{k}={fmt(v)}" for k, v in r.items() if k not in (*b.keys, "benchmark")]
        lines.append(f"{b.name:<7} {' '.join(main)}  [{' '.join(extra)}]")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run ``sea bench``; returns the exit code."""
    results = run_benchmarks(args.only or list(BENCHMARKS), args)
    print(format_results(results))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0
