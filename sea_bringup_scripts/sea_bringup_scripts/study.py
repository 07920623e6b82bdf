"""``sea study``: Monte Carlo over random model errors of the controllers' nominal model.

Each sample draws a nominal model whose parameters are each independently off by a relative
error uniform in ``[-error, +error]`` (masses, lengths, centre-of-mass distances, link
inertias, spring stiffnesses; the motor inertia too with ``--vary-motor-inertia``, exact by
default as in the paper), runs the configuration's experiment (true plant, reference, gains)
for every sample at once with :func:`~sea_bringup_scripts.simulation.simulate_batch`, and
reports per controller how many runs stay stable and the spread of their tracking error and
torque. Every controller sees the same samples.

A run counts as **stable** when its state and torque stay finite, its largest tracking error
``max_t,i |q_d,i - q_i|`` stays below ``--max-error`` (default 0.1 rad) and its largest torque
``max_t,i |u_i|`` below ``--torque-limit`` (default 500 N m). The default limit flags a runaway,
not saturation: a bounded run of the paper's arm with +-20 % errors peaks at about 300 N m (BC's
start-up transient; DSC-BC stays near 20 N m), a diverging one leaves every bound behind. Pass an
actuator's real torque limit to count saturating runs as failures too.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from sea_bringup_scripts.config import (
    CONTROLLER_NODES,
    build_experiment,
    load_config,
    physics_params,
    resolve_config,
)
from sea_bringup_scripts.simulation import batch_metrics, simulate_batch
from sea_controller import make_controller
from sea_plant import SeaParams
from sea_plant.validation import ParameterError, check_scalar

#: Parameters a sample perturbs; ``motor_inertia`` joins them with ``vary_motor_inertia``.
PERTURBED = ("link_mass", "link_length", "link_com", "link_inertia", "spring_stiffness")
#: Most arms simulated in one batch (bounds memory: a 6 s run keeps ~0.5 MB per arm).
CHUNK = 1000
#: Default stability thresholds: largest tracking error (rad) and largest |torque| (N m).
DEFAULT_MAX_ERROR_RAD = 0.1
DEFAULT_TORQUE_LIMIT_NM = 500.0
#: Quantiles reported for the error and the torque.
SUMMARY = {"median": 0.5, "p95": 0.95, "max": 1.0}


def perturbed_params(
    params: SeaParams, error: float, rng: np.random.Generator, vary_motor_inertia: bool = False
) -> tuple[SeaParams, dict[str, list[float]]]:
    """``params`` with each perturbed parameter scaled by ``1 + U(-error, error)``.

    Returns the perturbed parameters and the relative errors applied, per field and joint.
    A centre of mass pushed beyond the end of its link is put back at the end (``l_ci <= l_i``
    is a constraint of the model).
    """
    names = PERTURBED + (("motor_inertia",) if vary_motor_inertia else ())
    n = params.n_joints
    relative = {name: rng.uniform(-error, error, n).tolist() for name in names}
    values = {
        name: [v * (1.0 + e) for v, e in zip(getattr(params, name), relative[name], strict=True)]
        for name in names
    }
    lengths = values["link_length"]
    values["link_com"] = [min(c, le) for c, le in zip(values["link_com"], lengths, strict=True)]
    return replace(params, **values), relative


def summarize(max_error: np.ndarray, max_torque: np.ndarray, stable: np.ndarray) -> dict:
    """Stable fraction and median / p95 / max of the per-run maxima (non-finite as inf)."""

    def quantiles(values):
        v = np.where(np.isfinite(values), values, np.inf)
        return {k: float(np.quantile(v, q, method="inverted_cdf")) for k, q in SUMMARY.items()}

    return {
        "samples": int(stable.size),
        "stable": int(stable.sum()),
        "stable_fraction": float(stable.mean()),
        "max_error_rad": quantiles(max_error),
        "max_torque_Nm": quantiles(max_torque),
    }


def run_study(
    config: dict,
    controllers: list[str],
    error: float,
    samples: int,
    seed: int,
    *,
    vary_motor_inertia: bool = False,
    max_error: float = DEFAULT_MAX_ERROR_RAD,
    torque_limit: float = DEFAULT_TORQUE_LIMIT_NM,
    duration: float | None = None,
    progress: bool = False,
) -> dict:
    """Run the study; returns its settings, per-controller summaries and per-sample values.

    Parameters
    ----------
    config : dict
        A loaded configuration (:func:`~sea_bringup_scripts.config.load_config`): true plant,
        reference, gains and control period.
    controllers : list of str
        Controller kinds, e.g. ``["dsc", "bc"]``.
    error : float
        Bound of the relative error of each parameter, in [0, 1).
    samples : int
        Number of random nominal models (>= 1).
    seed : int
        Seed of the random draws.
    vary_motor_inertia : bool
        Perturb the motor inertia too (exact by default).
    max_error, torque_limit : float
        Stability thresholds: tracking error (rad) and torque (N m), > 0.
    duration : float, optional
        Run length (s); default the configuration's.
    progress : bool
        Show a progress bar per controller (tqdm, on stderr).
    """
    error = check_scalar("error", error, 0.0, 1.0, hi_open=True)
    max_error = check_scalar("max_error", max_error, 0.0, None, lo_open=True)
    torque_limit = check_scalar("torque_limit", torque_limit, 0.0, None, lo_open=True)
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ParameterError("samples", samples, "an integer >= 1")
    if not controllers:
        raise ParameterError("controllers", controllers, "at least one controller")
    for kind in controllers:
        if kind not in CONTROLLER_NODES:
            raise ParameterError("controllers", kind, f"among {sorted(CONTROLLER_NODES)}")
    rng = np.random.default_rng(seed)
    true = physics_params(config["plant_node"])
    draws = [perturbed_params(true, error, rng, vary_motor_inertia) for _ in range(samples)]
    results = {}
    for kind in controllers:
        exp = build_experiment(config, kind, None, duration)
        gains = exp.controller.gains.to_dict()
        n_steps = int(round(exp.duration / exp.dt)) + 1
        chunks = [draws[i : i + CHUNK] for i in range(0, samples, CHUNK)]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_steps * len(chunks), desc=kind, unit="step", leave=False)
        per_run = {"max_error_rad": [], "max_torque_Nm": [], "stable": []}
        try:
            for chunk in chunks:
                controller = make_controller(kind, [p for p, _ in chunk], gains, exp.dt)
                with np.errstate(all="ignore"):  # diverging runs overflow; they are counted
                    run = simulate_batch(
                        exp.plant,
                        controller,
                        exp.profile,
                        exp.duration,
                        exp.x0,
                        exp.dt,
                        exp.substeps,
                        progress=None if bar is None else bar.update,
                    )
                    m = batch_metrics(run)
                    finite = np.isfinite(run.x).all(axis=(0, 2))
                    finite &= np.isfinite(run.u).all(axis=(0, 2))
                    err = np.where(finite, m["max_abs_error"].max(axis=1), np.inf)
                    torque = np.where(finite, m["max_abs_torque"].max(axis=1), np.inf)
                per_run["max_error_rad"] += err.tolist()
                per_run["max_torque_Nm"] += torque.tolist()
                per_run["stable"] += ((err < max_error) & (torque < torque_limit)).tolist()
        finally:
            if bar is not None:
                bar.close()
        summary = summarize(
            np.array(per_run["max_error_rad"]),
            np.array(per_run["max_torque_Nm"]),
            np.array(per_run["stable"]),
        )
        results[kind] = {**summary, "per_sample": per_run}
    return {
        "settings": {
            "controllers": controllers,
            "error": error,
            "samples": samples,
            "seed": seed,
            "vary_motor_inertia": vary_motor_inertia,
            "perturbed": list(PERTURBED) + (["motor_inertia"] if vary_motor_inertia else []),
            "max_error_rad": max_error,
            "torque_limit_Nm": torque_limit,
            "duration_s": exp.duration,
            "stable_definition": (
                "state and torque finite, max tracking error < max_error_rad and max |torque| "
                "< torque_limit_Nm over the whole run and every joint"
            ),
        },
        "results": results,
        "parameter_errors": [rel for _, rel in draws],
    }


def _json_value(v):
    """JSON has no infinity: a diverged run's maxima are written as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_value(x) for x in v]
    return v


def format_table(study: dict) -> str:
    """One line per controller: stable fraction and the spread of error and torque."""
    s = study["settings"]
    head = (
        f"{'controller':<10} {'stable':>12} {'max|e| rad: median':>19} {'p95':>9} {'max':>9} "
        f"{'max|u| N m: median':>19} {'p95':>8} {'max':>8}"
    )
    lines = [
        f"{s['samples']} nominal models, each parameter off by U(+-{s['error']:.0%})"
        f"{' incl. motor inertia' if s['vary_motor_inertia'] else ' (motor inertia exact)'}, "
        f"seed {s['seed']}; stable: finite, max|e| < {s['max_error_rad']:g} rad, "
        f"max|u| < {s['torque_limit_Nm']:g} N m",
        head,
        "-" * len(head),
    ]
    for kind, r in study["results"].items():
        e, u = r["max_error_rad"], r["max_torque_Nm"]
        lines.append(
            f"{kind:<10} {r['stable']:>5}/{r['samples']:<6} {e['median']:>19.5f} {e['p95']:>9.5f} "
            f"{e['max']:>9.4g} {u['median']:>19.2f} {u['p95']:>8.2f} {u['max']:>8.4g}"
        )
    return "\n".join(lines)


def _controller_list(text: str) -> list[str]:
    return [c.strip() for c in text.split(",") if c.strip()]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea study``."""
    parser.add_argument(
        "--controllers",
        type=_controller_list,
        default=["dsc", "bc"],
        help="comma-separated controller kinds (default dsc,bc)",
    )
    parser.add_argument(
        "--error",
        type=float,
        default=0.2,
        help="each parameter off by a relative error uniform in +-ERROR (default 0.2)",
    )
    parser.add_argument("--samples", type=int, default=1000, help="random models (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    parser.add_argument("--json", help="write settings, summaries and per-sample values here")
    parser.add_argument(
        "--vary-motor-inertia",
        action="store_true",
        help="perturb the motor inertia J too (default: exact, as in the paper)",
    )
    parser.add_argument(
        "--max-error",
        type=float,
        default=DEFAULT_MAX_ERROR_RAD,
        help=f"stable: largest tracking error below this (rad, default {DEFAULT_MAX_ERROR_RAD})",
    )
    parser.add_argument(
        "--torque-limit",
        type=float,
        default=DEFAULT_TORQUE_LIMIT_NM,
        help=f"stable: largest |torque| below this (N m, default {DEFAULT_TORQUE_LIMIT_NM:g}: "
        "a runaway, not saturation)",
    )
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    """Run ``sea study``; returns the exit code."""
    config_path = resolve_config(args.config)
    study = run_study(
        load_config(config_path),
        args.controllers,
        args.error,
        args.samples,
        args.seed,
        vary_motor_inertia=args.vary_motor_inertia,
        max_error=args.max_error,
        torque_limit=args.torque_limit,
        duration=args.duration,
        progress=not args.no_progress,
    )
    study["settings"]["config"] = str(config_path)
    print(f"config: {config_path}")
    print(format_table(study))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(_json_value(study), indent=1))
    return 0
