"""``sea sim``: the offline closed loop of the paper's runs, without ROS."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

from sea_bringup_scripts.config import build_experiment, load_config, resolve_config
from sea_bringup_scripts.metrics import Divergence, divergence, run_metrics
from sea_bringup_scripts.simulation import LoopFaults, SimResult, simulate
from sea_controller import NODE_NAMES
from sea_plant.safety import DEFAULT_TORQUE_LIMIT, DEFAULT_TORQUE_RATE_LIMIT
from sea_plant.validation import ParameterError
from sea_trajectory.window import (
    DEFAULT_MAX_EXTRAPOLATION_S,
    DEFAULT_WINDOW_SAMPLES,
    DEFAULT_WINDOW_STRIDE,
)

CASES = ("nominal", "param-error")
CONTROLLER_LABELS = {"bc": "BC", "dsc": "DSC-BC", "adaptive": "adaptive"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea sim``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLER_LABELS), default="dsc")
    parser.add_argument("--case", choices=CASES, default="nominal")
    parser.add_argument(
        "--error",
        type=float,
        help="relative model error of the param-error case, either sign (default 0.2: +20 %%)",
    )
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--json", help="write settings and metrics to this JSON file")
    parser.add_argument("--plot", help="write the figures to PNG files named after this path")
    parser.add_argument(
        "--all", action="store_true", help="the paper's four runs: BC and DSC-BC, both cases"
    )
    faults = parser.add_argument_group(
        "real-time faults",
        "reproduce, deterministically, what a real-time loop does (docs/robustness.md): each "
        "is drawn per sample with its probability P, seeded by --seed",
    )
    faults.add_argument(
        "--drop-states",
        type=float,
        default=0.0,
        metavar="P",
        help="a state the controller never sees (the plant holds the last torque)",
    )
    faults.add_argument(
        "--late-commands",
        type=float,
        default=0.0,
        metavar="P",
        help="a command applied one period late (the plant holds the last torque)",
    )
    faults.add_argument(
        "--late-references",
        type=float,
        default=0.0,
        metavar="P",
        help="a reference window that arrives after the next state",
    )
    faults.add_argument("--seed", type=int, default=0, help="seed of the fault draws")


def loop_faults(args: argparse.Namespace, config: dict, controller: str) -> LoopFaults | None:
    """The faults of the options, with the config's window and extrapolation; None: none."""
    probabilities = (args.drop_states, args.late_commands, args.late_references)
    if not any(probabilities):
        return None
    trajectory = config.get("trajectory_node", {})
    node = config.get(NODE_NAMES[controller], {})
    return LoopFaults(
        *probabilities,
        seed=args.seed,
        window_samples=int(trajectory.get("window_samples", DEFAULT_WINDOW_SAMPLES)),
        window_stride=int(trajectory.get("window_stride", DEFAULT_WINDOW_STRIDE)),
        max_extrapolation=float(node.get("max_extrapolation", DEFAULT_MAX_EXTRAPOLATION_S)),
    )


#: The model error of the param-error case when ``--error`` is not given.
DEFAULT_ERROR = 0.2


def run_case(
    config: dict,
    controller: str,
    case: str,
    error: float,
    duration: float | None,
    faults: LoopFaults | None = None,
):
    """One closed-loop run; returns its settings (with ``diverged``), result and metrics."""
    exp = build_experiment(config, controller, error if case == "param-error" else None, duration)
    start = time.perf_counter()
    result = simulate(
        exp.plant,
        exp.controller,
        exp.reference,
        exp.duration,
        exp.x0,
        exp.dt,
        exp.substeps,
        faults=faults,
    )
    diverged = divergence(result.t, result.x, result.u)
    settings = {
        "controller": controller,
        "case": case,
        "error": error if case == "param-error" else 0.0,
        "duration_s": exp.duration,
        "control_period_s": exp.dt,
        "substeps": exp.substeps,
        "nominal_model": exp.nominal.to_dict(),
        "gains": exp.controller.gains.to_dict(),
        "wall_time_s": time.perf_counter() - start,
        "diverged": None if diverged is None else asdict(diverged),
    }
    # A diverged run's metrics are inf/NaN by nature, not worth numpy's overflow warnings.
    with np.errstate(over="ignore", invalid="ignore"):
        metrics = run_metrics(result.error, result.u)
    if faults is not None:
        node = config.get(NODE_NAMES[controller], {})
        limits = (
            float(node.get("torque_limit", DEFAULT_TORQUE_LIMIT)),
            float(node.get("torque_rate_limit", DEFAULT_TORQUE_RATE_LIMIT)),
        )
        settings["faults"] = {
            "drop_states": faults.drop_states,
            "late_commands": faults.late_commands,
            "late_references": faults.late_references,
            "seed": faults.seed,
            "window_samples": faults.window_samples,
            "window_stride": faults.window_stride,
            "max_extrapolation_s": faults.max_extrapolation,
        }
        metrics["faults"] = {
            **result.faults.to_dict(),
            "clipped_commands": result.faults.clipped(*limits, exp.dt),
            "torque_limit": limits[0],
            "torque_rate_limit": limits[1],
        }
    return settings, result, metrics


def case_label(settings: dict, controller: bool = True) -> str:
    """``DSC-BC error +20%``: a run's controller (optionally) and case, as the table names it."""
    case = settings["case"]
    if case == "param-error":
        case = f"error {settings['error']:+.0%}"
    return f"{CONTROLLER_LABELS[settings['controller']]} {case}" if controller else case


def format_table(rows: list[tuple[dict, dict]]) -> str:
    """A text table, one line per run and joint."""
    head = (
        f"{'controller':<10} {'case':<12} {'joint':>5} {'max|e| rad':>11} {'rms e rad':>11} "
        f"{'max|u| N m':>11} {'TV(u) N m':>11}"
    )
    lines = [head, "-" * len(head)]
    for settings, m in rows:
        case = case_label(settings, controller=False)
        for j in range(len(m["max_abs_error"])):
            lines.append(
                f"{CONTROLLER_LABELS[settings['controller']]:<10} {case:<12} {j + 1:>5} "
                f"{m['max_abs_error'][j]:>11.6f} {m['rms_error'][j]:>11.6f} "
                f"{m['max_abs_torque'][j]:>11.3f} {m['torque_total_variation'][j]:>11.2f}"
            )
    return "\n".join(lines)


def format_faults(settings: dict, counts: dict) -> str:
    """One line: what the real-time faults of a run did."""
    label = CONTROLLER_LABELS[settings["controller"]]
    return (
        f"{label} faults: {counts['dropped_states']} states dropped, {counts['late_commands']} "
        f"commands late, {counts['late_references']} reference windows late; "
        f"{counts['interpolated']} interpolated and {counts['extrapolated']} extrapolated "
        f"reference samples, {counts['no_reference']} states without one; "
        f"{counts['clipped_commands']} commands beyond the torque limits "
        f"({counts['torque_limit']:g} N m, {counts['torque_rate_limit']:g} N m/s)"
    )


def main(args: argparse.Namespace) -> int:
    """Run ``sea sim``; returns the exit code: 1 when a run diverged."""
    if args.error is not None and args.case != "param-error" and not args.all:
        raise ParameterError("error", args.error, "only with --case param-error (or --all)")
    error = DEFAULT_ERROR if args.error is None else args.error
    config_path = resolve_config(args.config)
    config = load_config(config_path)
    if args.all:
        plan = [(c, case) for case in CASES for c in ("bc", "dsc")]
    else:
        plan = [(args.controller, args.case)]
    # Validate in this process: a ParameterError raised in a worker does not survive the
    # trip back (its constructor takes three arguments, pickling replays one).
    faults = {}
    for c, case in plan:
        build_experiment(config, c, error if case == "param-error" else None, args.duration)
        faults[c] = loop_faults(args, config, c)
    # Independent runs: one process each (up to the core count), results in plan order.
    with ProcessPoolExecutor(max_workers=min(len(plan), os.cpu_count() or 1)) as pool:
        futures = [
            pool.submit(run_case, config, c, case, error, args.duration, faults[c])
            for c, case in plan
        ]
        runs: list[tuple[dict, SimResult, dict]] = [f.result() for f in futures]
    print(f"config: {config_path}")
    print(format_table([(s, m) for s, _, m in runs]))
    for s, _, m in runs:
        if "faults" in m:
            print(format_faults(s, m["faults"]))
    if args.json:
        payload = [{"settings": s, **m} for s, _, m in runs]
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload if args.all else payload[0], indent=2))
    if args.plot:
        from sea_bringup_scripts.plots import plot_joints

        for case in dict.fromkeys(s["case"] for s, _, _ in runs):
            group = {CONTROLLER_LABELS[s["controller"]]: r for s, r, _ in runs if s["case"] == case}
            tag = case if args.all else ""
            title = f"{' vs '.join(group)}, {case}"
            for path in plot_joints(group, args.plot, title=title, tag=tag):
                print(f"figure: {path}")
    diverged = [s for s, _, _ in runs if s["diverged"] is not None]
    for s in diverged:
        print(f"sea sim: {case_label(s)}: {Divergence(**s['diverged']).text()}", file=sys.stderr)
    return 1 if diverged else 0
