"""``sea sim``: the offline closed loop of the paper's runs, without ROS."""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from sea_bringup_scripts.config import build_experiment, load_config, resolve_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import SimResult, simulate

CASES = ("nominal", "param-error")
CONTROLLER_LABELS = {"bc": "BC", "dsc": "DSC-BC", "adaptive": "adaptive"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea sim``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLER_LABELS), default="dsc")
    parser.add_argument("--case", choices=CASES, default="nominal")
    parser.add_argument(
        "--error",
        type=float,
        default=0.2,
        help="relative model error of the param-error case, either sign (default 0.2: +20 %%)",
    )
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--json", help="write settings and metrics to this JSON file")
    parser.add_argument("--plot", help="write the figures to PNG files named after this path")
    parser.add_argument(
        "--all", action="store_true", help="the paper's four runs: BC and DSC-BC, both cases"
    )


def run_case(config: dict, controller: str, case: str, error: float, duration: float | None):
    """One closed-loop run; returns its settings, result and metrics."""
    exp = build_experiment(config, controller, error if case == "param-error" else None, duration)
    start = time.perf_counter()
    result = simulate(
        exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt, exp.substeps
    )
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
    }
    return settings, result, run_metrics(result.error, result.u)


def format_table(rows: list[tuple[dict, dict]]) -> str:
    """A text table, one line per run and joint."""
    head = (
        f"{'controller':<10} {'case':<12} {'joint':>5} {'max|e| rad':>11} {'rms e rad':>11} "
        f"{'max|u| N m':>11} {'TV(u) N m':>11}"
    )
    lines = [head, "-" * len(head)]
    for settings, m in rows:
        case = settings["case"]
        if case == "param-error":
            case = f"error {settings['error']:+.0%}"
        for j in range(len(m["max_abs_error"])):
            lines.append(
                f"{CONTROLLER_LABELS[settings['controller']]:<10} {case:<12} {j + 1:>5} "
                f"{m['max_abs_error'][j]:>11.6f} {m['rms_error'][j]:>11.6f} "
                f"{m['max_abs_torque'][j]:>11.3f} {m['torque_total_variation'][j]:>11.2f}"
            )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run ``sea sim``; returns the exit code."""
    config_path = resolve_config(args.config)
    config = load_config(config_path)
    if args.all:
        plan = [(c, case) for case in CASES for c in ("bc", "dsc")]
    else:
        plan = [(args.controller, args.case)]
    # Validate in this process: a ParameterError raised in a worker does not survive the
    # trip back (its constructor takes three arguments, pickling replays one).
    for c, case in plan:
        build_experiment(config, c, args.error if case == "param-error" else None, args.duration)
    # Independent runs: one process each (up to the core count), results in plan order.
    with ProcessPoolExecutor(max_workers=min(len(plan), os.cpu_count() or 1)) as pool:
        futures = [
            pool.submit(run_case, config, c, case, args.error, args.duration) for c, case in plan
        ]
        runs: list[tuple[dict, SimResult, dict]] = [f.result() for f in futures]
    print(f"config: {config_path}")
    print(format_table([(s, m) for s, _, m in runs]))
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
    return 0
