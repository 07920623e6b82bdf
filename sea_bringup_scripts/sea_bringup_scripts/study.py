"""``sea study``: Monte Carlo over random model errors of the controllers' nominal model.

Each sample draws a nominal model whose parameters are each independently off by a relative
error uniform in ``[-error, +error]`` (masses, lengths, centre-of-mass distances, link
inertias, spring stiffnesses; the motor inertia too with ``--vary-motor-inertia``, exact by
default as in the paper), runs the configuration's experiment (true plant, reference, gains)
for every sample at once with :func:`~sea_bringup_scripts.simulation.simulate_batch`, and
reports per controller how many runs stay stable and the spread of their tracking error and
torque. Every controller sees the same samples.
``--sweep`` repeats this at a range of error levels, one batch per level (:func:`run_sweep`),
and plots the stable fraction and the 95th-percentile max error against the level.

A run counts as **stable** when its state and torque stay finite and its largest tracking
error ``max_t,i |q_d,i - q_i|`` stays below ``--max-error`` (default 0.05 rad, 3 deg: a visibly
failed tracking run), the definition of ``docs/robustness.md``. ``--torque-limit`` (none by
default) adds a bound on the largest torque ``max_t,i |u_i|``: pass an actuator's real limit to
count saturating runs as failures too. A diverging member (overflow, NaN) is counted as unstable
with infinite maxima; it does not stop the other members of its batch.
"""

from __future__ import annotations

import argparse
import json
import math
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

import numpy as np

from sea_bringup_scripts.cluster import dask_client
from sea_bringup_scripts.config import (
    build_experiment,
    load_config,
    physics_params,
    resolve_config,
)
from sea_bringup_scripts.plots import pyplot, save_figure
from sea_bringup_scripts.simulation import batch_metrics, simulate_batch
from sea_controller import NODE_NAMES, make_controller
from sea_plant import SeaParams
from sea_plant.validation import ParameterError, check_scalar

#: Parameters a sample perturbs; ``motor_inertia`` joins them with ``vary_motor_inertia``.
PERTURBED = ("link_mass", "link_length", "link_com", "link_inertia", "spring_stiffness")
#: Most arms simulated in one batch (bounds memory: a 6 s run keeps ~0.5 MB per arm).
CHUNK = 1000
#: Default stability threshold: largest tracking error (rad); no torque limit by default.
DEFAULT_MAX_ERROR_RAD = 0.05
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


def _experiments(config: dict, controllers: list[str], duration: float | None) -> dict:
    """The experiment of each controller kind (validated), with its gains and sample count."""
    if not controllers:
        raise ParameterError("controllers", controllers, "at least one controller")
    for kind in controllers:
        if kind not in NODE_NAMES:
            raise ParameterError("controllers", kind, f"among {sorted(NODE_NAMES)}")
    return {kind: build_experiment(config, kind, None, duration) for kind in controllers}


def _check_options(samples: int, max_error: float, torque_limit: float | None) -> tuple:
    """``samples``, ``max_error`` and ``torque_limit`` validated (ParameterError if not)."""
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ParameterError("samples", samples, "an integer >= 1")
    max_error = check_scalar("max_error", max_error, 0.0, None, lo_open=True)
    if torque_limit is not None:
        torque_limit = check_scalar("torque_limit", torque_limit, 0.0, None, lo_open=True)
    return int(samples), max_error, torque_limit


def _steps(exp) -> int:
    """Samples of one run of ``exp`` (what the progress bar counts per chunk)."""
    return int(round(exp.duration / exp.dt)) + 1


def _chunks(samples: int) -> int:
    return -(-samples // CHUNK)


def run_members(
    exp, kind: str, nominal: list[SeaParams], progress=None, joints: bool = False
) -> tuple:
    """Max tracking error (rad), max |torque| and max torque variation (N m) of each model.

    Each an array of shape (M,), the maximum over the joints (the variation is the total
    variation ``sum_k |u[k+1] - u[k]|`` of each joint's torque over the run), inf if the run
    diverged; with ``joints`` the error per joint, shape (M, N). All members in one
    :func:`simulate_batch` per :data:`CHUNK`; a member whose state or torque leaves the
    finite numbers is marked with infinite maxima (numpy carries its NaN/inf on without
    touching the others).
    """
    err, torque, variation = [], [], []
    for i in range(0, len(nominal), CHUNK):
        controller = make_controller(
            kind, nominal[i : i + CHUNK], exp.controller.gains.to_dict(), exp.dt
        )
        with np.errstate(all="ignore"):  # diverging runs overflow; they are counted
            run = simulate_batch(
                exp.plant,
                controller,
                exp.reference,
                exp.duration,
                exp.x0,
                exp.dt,
                exp.substeps,
                progress=progress,
            )
            m = batch_metrics(run)
            finite = np.isfinite(run.x).all(axis=(0, 2)) & np.isfinite(run.u).all(axis=(0, 2))
            e = m["max_abs_error"] if joints else m["max_abs_error"].max(axis=1)
            err += np.where(finite[:, None] if joints else finite, e, np.inf).tolist()
            torque += np.where(finite, m["max_abs_torque"].max(axis=1), np.inf).tolist()
            tv = m["torque_total_variation"].max(axis=1)
            variation += np.where(finite, tv, np.inf).tolist()
    return np.array(err), np.array(torque), np.array(variation)


def member_maxima(config: dict, kind: str, duration: float | None, nominal: list) -> tuple:
    """:func:`run_members` of a share of the models, from the configuration: a Dask task."""
    return run_members(build_experiment(config, kind, None, duration), kind, nominal)


#: Shares of a Monte Carlo per worker of a cluster (a few, so a slow worker is not the tail).
SHARES_PER_WORKER = 2


def _maxima(exp, kind: str, nominal: list, progress, cluster) -> tuple:
    """Max error and torque of each model: here, or split into shares over ``cluster``.

    ``cluster`` is None or ``(client, config, duration)``: the models are cut into
    :data:`SHARES_PER_WORKER` shares per worker, each one :func:`member_maxima` task; the
    maxima come back in model order, the same numbers as a run here.
    """
    if cluster is None:
        return run_members(exp, kind, nominal, progress)[:2]
    client, config, duration = cluster
    shares = max(1, SHARES_PER_WORKER * len(client.scheduler_info(n_workers=-1)["workers"]))
    bounds = np.linspace(0, len(nominal), min(shares, len(nominal)) + 1).astype(int)
    futures = [
        client.submit(member_maxima, config, kind, duration, nominal[a:b], pure=False)
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    parts = []
    for future, (a, b) in zip(futures, zip(bounds[:-1], bounds[1:], strict=True), strict=True):
        parts.append(future.result())
        if progress is not None:
            progress(_steps(exp) * _chunks(len(nominal)) * (b - a) // len(nominal))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(2))


def _stable(err: np.ndarray, torque: np.ndarray, max_error: float, limit: float | None):
    """The stability test of the module docstring, per run."""
    ok = np.isfinite(torque) & (err < max_error)
    return ok if limit is None else ok & (torque < limit)


def _settings(
    controllers, samples, seed, vary_motor_inertia, max_error, torque_limit, experiments
) -> dict:
    return {
        "controllers": controllers,
        "samples": samples,
        "seed": seed,
        "vary_motor_inertia": vary_motor_inertia,
        "perturbed": list(PERTURBED) + (["motor_inertia"] if vary_motor_inertia else []),
        "max_error_rad": max_error,
        "torque_limit_Nm": torque_limit,
        "duration_s": next(iter(experiments.values())).duration,
        "stable_definition": STABLE_DEFINITION,
    }


#: The stability test, as written into the JSON.
STABLE_DEFINITION = (
    "state and torque finite, max tracking error < max_error_rad (and max |torque| < "
    "torque_limit_Nm unless null) over the whole run and every joint"
)


def _progress_bar(enabled: bool, total: int, desc: str):
    """A tqdm bar on stderr counting simulated samples, or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", leave=False)


def run_study(
    config: dict,
    controllers: list[str],
    error: float,
    samples: int,
    seed: int,
    *,
    vary_motor_inertia: bool = False,
    max_error: float = DEFAULT_MAX_ERROR_RAD,
    torque_limit: float | None = None,
    duration: float | None = None,
    progress: bool = False,
    client=None,
) -> dict:
    """Run the study; returns its settings, per-controller summaries and per-sample values.

    Parameters
    ----------
    config : dict
        A loaded configuration (:func:`~sea_bringup_scripts.config.load_config`): true plant,
        reference, gains and control period.
    controllers : list of str
        Controller kinds, e.g. ``["dsc", "bc", "adaptive"]``.
    error : float
        Bound of the relative error of each parameter, in [0, 1).
    samples : int
        Number of random nominal models (>= 1).
    seed : int
        Seed of the random draws.
    vary_motor_inertia : bool
        Perturb the motor inertia too (exact by default).
    max_error : float
        Stability threshold of the tracking error (rad), > 0.
    torque_limit : float, optional
        Stability threshold of the torque (N m), > 0; none by default.
    duration : float, optional
        Run length (s); default the configuration's.
    progress : bool
        Show a progress bar per controller (tqdm, on stderr).
    client : distributed.Client, optional
        Split each controller's Monte Carlo into shares, one Dask task each, on this client's
        cluster (:func:`~sea_bringup_scripts.cluster.dask_client`); default: here.
    """
    error = check_scalar("error", error, 0.0, 1.0, hi_open=True)
    samples, max_error, torque_limit = _check_options(samples, max_error, torque_limit)
    experiments = _experiments(config, controllers, duration)
    rng = np.random.default_rng(seed)
    true = physics_params(config["plant_node"])
    draws = [perturbed_params(true, error, rng, vary_motor_inertia) for _ in range(samples)]
    results = {}
    for kind, exp in experiments.items():
        bar = _progress_bar(progress, _steps(exp) * _chunks(samples), kind)
        try:
            err, torque = _maxima(
                exp,
                kind,
                [p for p, _ in draws],
                None if bar is None else bar.update,
                None if client is None else (client, config, duration),
            )
        finally:
            if bar is not None:
                bar.close()
        stable = _stable(err, torque, max_error, torque_limit)
        per_run = {
            "max_error_rad": err.tolist(),
            "max_torque_Nm": torque.tolist(),
            "stable": stable.tolist(),
        }
        results[kind] = {**summarize(err, torque, stable), "per_sample": per_run}
    settings = _settings(
        controllers, samples, seed, vary_motor_inertia, max_error, torque_limit, experiments
    )
    return {
        "settings": {**settings, "error": error},
        "results": results,
        "parameter_errors": [rel for _, rel in draws],
    }


def sweep_levels(text: str) -> list[float]:
    """``"start:stop:step"`` -> the error levels ``start, start + step, ..., stop`` (inclusive).

    Raises ParameterError for a malformed text, a step <= 0 or levels outside [0, 1).
    """
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        raise ParameterError("sweep", text, "start:stop:step, e.g. 0:0.6:0.05") from None
    start = check_scalar("sweep start", start, 0.0, 1.0, hi_open=True)
    stop = check_scalar("sweep stop", stop, start, 1.0, hi_open=True)
    step = check_scalar("sweep step", step, 0.0, None, lo_open=True)
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [round(start + i * step, 12) for i in range(count)]


def run_sweep(
    config: dict,
    controllers: list[str],
    levels: list[float],
    samples: int,
    seed: int,
    *,
    vary_motor_inertia: bool = False,
    max_error: float = DEFAULT_MAX_ERROR_RAD,
    torque_limit: float | None = None,
    duration: float | None = None,
    progress: bool = False,
    client=None,
) -> dict:
    """:func:`run_study` at each error level: one batch of ``samples`` models per level.

    Every level draws with the same ``seed`` (common random numbers: the same random
    directions, scaled), so the curves against the level are smooth. Parameters as for
    :func:`run_study`, with ``levels`` the error bounds (each in [0, 1)). Returns the
    settings, ``levels`` and per controller a list of summaries (:func:`summarize`), one per
    level.
    """
    levels = [check_scalar("sweep level", e, 0.0, 1.0, hi_open=True) for e in levels]
    if not levels:
        raise ParameterError("sweep", levels, "at least one level")
    samples, max_error, torque_limit = _check_options(samples, max_error, torque_limit)
    experiments = _experiments(config, controllers, duration)
    true = physics_params(config["plant_node"])
    total = sum(_steps(exp) for exp in experiments.values()) * _chunks(samples) * len(levels)
    bar = _progress_bar(progress, total, "sweep")
    results = {kind: [] for kind in experiments}
    try:
        for error in levels:
            rng = np.random.default_rng(seed)
            draws = [
                perturbed_params(true, error, rng, vary_motor_inertia)[0] for _ in range(samples)
            ]
            for kind, exp in experiments.items():
                if bar is not None:
                    bar.set_description(f"{kind} +-{error:.0%}")
                err, torque = _maxima(
                    exp,
                    kind,
                    draws,
                    None if bar is None else bar.update,
                    None if client is None else (client, config, duration),
                )
                stable = _stable(err, torque, max_error, torque_limit)
                results[kind].append({"error": error, **summarize(err, torque, stable)})
    finally:
        if bar is not None:
            bar.close()
    settings = _settings(
        controllers, samples, seed, vary_motor_inertia, max_error, torque_limit, experiments
    )
    return {"settings": {**settings, "levels": levels}, "results": results}


def plot_study(study: dict, path: str | Path) -> Path:
    """Distributions of one study: empirical CDF of max error and of max torque per controller.

    Diverged runs are off the (log) axes: each curve ends at its stable-or-bounded fraction.
    """
    plt = pyplot()
    fig, (ax_e, ax_u) = plt.subplots(1, 2, figsize=(11, 4.5))
    for kind, r in study["results"].items():
        for ax, key in ((ax_e, "max_error_rad"), (ax_u, "max_torque_Nm")):
            v = np.sort(np.array(r["per_sample"][key], dtype=float))
            frac = np.arange(1, v.size + 1) / v.size
            ax.step(v[np.isfinite(v)], frac[np.isfinite(v)], where="post", label=kind)
    ax_e.axvline(study["settings"]["max_error_rad"], color="k", ls=":", lw=1, label="stable limit")
    for ax, label in ((ax_e, "max tracking error (rad)"), (ax_u, "max |torque| (N m)")):
        ax.set_xscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of runs <= x")
        ax.set_ylim(0, 1.02)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    s = study["settings"]
    fig.suptitle(f"{s['samples']} models, parameter error +-{s['error']:.0%}, seed {s['seed']}")
    return save_figure(fig, path)


def plot_sweep(sweep: dict, path: str | Path) -> Path:
    """Stable fraction and p95 max tracking error (log) against the error level.

    A diverged 95th percentile (more than 5 % of runs diverged) is not drawn: its line stops.
    """
    plt = pyplot()
    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(11, 4.5), sharex=True)
    levels = 100 * np.array(sweep["settings"]["levels"])
    for kind, rows in sweep["results"].items():
        ax_s.plot(levels, [r["stable_fraction"] for r in rows], "o-", label=kind)
        p95 = np.array([r["max_error_rad"]["p95"] for r in rows], dtype=float)
        ax_e.plot(levels, np.where(np.isfinite(p95), p95, np.nan), "o-", label=kind)
    ax_e.axhline(sweep["settings"]["max_error_rad"], color="k", ls=":", lw=1, label="stable limit")
    ax_e.set_yscale("log")
    ax_s.set_ylim(-0.02, 1.02)
    for ax, label in ((ax_s, "stable fraction"), (ax_e, "p95 of max tracking error (rad)")):
        ax.set_xlabel("parameter error bound (%)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    s = sweep["settings"]
    fig.suptitle(f"{s['samples']} models per level, seed {s['seed']}")
    return save_figure(fig, path)


def _json_value(v):
    """JSON has no infinity: a diverged run's maxima are written as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_value(x) for x in v]
    return v


def _stable_text(s: dict) -> str:
    limit = s["torque_limit_Nm"]
    torque = "" if limit is None else f", max|u| < {limit:g} N m"
    return f"stable: finite, max|e| < {s['max_error_rad']:g} rad{torque}"


def _row(label: str, r: dict) -> str:
    e, u = r["max_error_rad"], r["max_torque_Nm"]
    return (
        f"{label:<14} {r['stable']:>5}/{r['samples']:<6} {e['median']:>19.5f} {e['p95']:>9.5f} "
        f"{e['max']:>9.4g} {u['median']:>19.2f} {u['p95']:>8.2f} {u['max']:>8.4g}"
    )


_HEAD = (
    f"{'':<14} {'stable':>12} {'max|e| rad: median':>19} {'p95':>9} {'max':>9} "
    f"{'max|u| N m: median':>19} {'p95':>8} {'max':>8}"
)


def format_table(study: dict) -> str:
    """One line per controller (a sweep: per controller and level): stable count and spreads."""
    s = study["settings"]
    motor = " incl. motor inertia" if s["vary_motor_inertia"] else " (motor inertia exact)"
    if "levels" in s:
        lines = [f"{s['samples']} nominal models per level{motor}, seed {s['seed']}; "]
        rows = [
            _row(f"{kind} +-{r['error']:.0%}", r)
            for kind, per_level in study["results"].items()
            for r in per_level
        ]
    else:
        lines = [
            f"{s['samples']} nominal models, each parameter off by U(+-{s['error']:.0%}){motor}, "
        ]
        lines[0] += f"seed {s['seed']}; "
        rows = [_row(kind, r) for kind, r in study["results"].items()]
    lines[0] += _stable_text(s)
    return "\n".join([*lines, _HEAD, "-" * len(_HEAD), *rows])


def _controller_list(text: str) -> list[str]:
    return [c.strip() for c in text.split(",") if c.strip()]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea study``."""
    parser.description = (
        "Monte Carlo over random errors of the controllers' nominal model, on the batch "
        "simulator. A run is stable when its state and torque stay finite and its largest "
        f"tracking error stays below --max-error (default {DEFAULT_MAX_ERROR_RAD} rad), and "
        "its largest |torque| below --torque-limit if one is given (the definition of "
        "docs/robustness.md). Reports per controller the stable fraction and the median, 95th "
        "percentile and max of the runs' max tracking error and max torque (a diverged run "
        "counts as infinite)."
    )
    parser.add_argument(
        "--controllers",
        type=_controller_list,
        default=list(NODE_NAMES),
        help="comma-separated controller kinds among dsc, bc, adaptive (default: all three)",
    )
    parser.add_argument(
        "--error",
        type=float,
        default=0.2,
        help="each parameter off by a relative error uniform in +-ERROR (default 0.2)",
    )
    parser.add_argument(
        "--sweep",
        metavar="START:STOP:STEP",
        help="instead of --error: one batch per error level START, START+STEP, ..., STOP",
    )
    parser.add_argument(
        "--samples", type=int, default=1000, help="random models (per level; default 1000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    parser.add_argument("--json", help="write settings and summaries (and per-sample values) here")
    parser.add_argument(
        "--plot",
        help="write a PNG here: the CDFs of max error and torque, or for --sweep the stable "
        "fraction and the p95 max error against the error level",
    )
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
        help="stable: largest |torque| below this too (N m; default: no limit)",
    )
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--config", help="parameter YAML (default: paper.yaml)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="split the Monte Carlo over the Dask cluster of this scheduler (tcp://HOST:PORT; "
        "README, Cluster); default: in this process",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``sea study``; returns the exit code."""
    config_path = resolve_config(args.config)
    options = {
        "vary_motor_inertia": args.vary_motor_inertia,
        "max_error": args.max_error,
        "torque_limit": args.torque_limit,
        "duration": args.duration,
        "progress": not args.no_progress,
    }
    config = load_config(config_path)
    with ExitStack() as stack:
        if args.scheduler is not None:
            options["client"] = stack.enter_context(dask_client(args.scheduler))
        if args.sweep is not None:
            levels = sweep_levels(args.sweep)
            study = run_sweep(config, args.controllers, levels, args.samples, args.seed, **options)
        else:
            study = run_study(
                config, args.controllers, args.error, args.samples, args.seed, **options
            )
    study["settings"]["config"] = str(config_path)
    print(f"config: {config_path}")
    print(format_table(study))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(_json_value(study), indent=1))
    if args.plot:
        plotted = (plot_sweep if args.sweep is not None else plot_study)(study, args.plot)
        print(f"plot: {plotted}")
    return 0
