"""``sea tune``: the command line of the gain search (:mod:`sea_bringup_scripts.tune`).

Options, the default storage next to the outputs, the Dask client, the progress bar and the
output files; the search and its objective are in :mod:`~sea_bringup_scripts.tune`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sea_bringup_scripts import study, tune
from sea_bringup_scripts.config import load_config, resolve_config
from sea_bringup_scripts.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea tune`` (the search itself: :mod:`sea_bringup_scripts.tune`)."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # the objective's paragraph
    parser.description = (
        "Search the gains of a controller (c1..c4, the robust terms, tau1..tau3 for DSC-BC, the "
        "adaptation gains for adaptive; one value for every joint) for the arm and reference of "
        "a configuration, with Optuna (ask-and-tell, TPE or CMA-ES) over a Monte Carlo of M "
        "random nominal models, each parameter off by U(+-E) as `sea study --seed S` draws "
        "them. The evaluations run on a Dask cluster (an embedded local one by default). "
        "The study is stored (--storage): a second run on it adds trials.\n\n" + tune.OBJECTIVE
    )
    parser.add_argument("--config", help="parameter YAML to tune (default: paper.yaml)")
    parser.add_argument(
        "--controller", default="dsc", help="controller kind: dsc, bc or adaptive (default dsc)"
    )
    parser.add_argument(
        "--error", type=float, default=0.5, help="E: each parameter off by U(+-E) (default 0.5)"
    )
    parser.add_argument(
        "--samples", type=int, default=32, help="M, random nominal models per trial (default 32)"
    )
    parser.add_argument("--trials", type=int, default=100, help="N, trials to add (default 100)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the draws and the optimiser (default 0)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler of an existing cluster, tcp://HOST:PORT (default: a local cluster "
        "of one worker process per core; in this process on one core)",
    )
    parser.add_argument(
        "--storage",
        help="Optuna storage URL (default: sqlite:///<output>.optuna.db next to --output, else "
        "--json, else ./sea_tune.optuna.db)",
    )
    parser.add_argument("--output", help="write the configuration with the best gains here (YAML)")
    parser.add_argument(
        "--json", help="write the best gains, their figures, evaluations and workers here"
    )
    parser.add_argument(
        "--plot", help="write the trials (error against stability margin, Pareto front) as PNG"
    )
    parser.add_argument(
        "--sampler", default="tpe", help=f"optimiser: {' or '.join(tune.SAMPLERS)} (default tpe)"
    )
    parser.add_argument(
        "--batch",
        type=int,
        default=tune.DEFAULT_BATCH,
        help="candidates asked and evaluated at once; the result depends on it, not on the "
        f"cluster (default {tune.DEFAULT_BATCH})",
    )
    parser.add_argument(
        "--max-error",
        type=float,
        default=study.DEFAULT_MAX_ERROR_RAD,
        help=f"stable: max |e| below this (rad, default {study.DEFAULT_MAX_ERROR_RAD})",
    )
    parser.add_argument(
        "--torque-limit",
        type=float,
        help="bound of max |u| (N m; default: the controller's torque_limit in the config, "
        "else the plant's, else none)",
    )
    parser.add_argument(
        "--max-variation",
        type=float,
        default=tune.DEFAULT_MAX_VARIATION_NM,
        help="bound of each joint's torque total variation over the run (N m, default "
        f"{tune.DEFAULT_MAX_VARIATION_NM:g})",
    )
    parser.add_argument(
        "--max-radius",
        type=float,
        default=tune.DEFAULT_MAX_RADIUS,
        help="reject a candidate whose sampled loop has a spectral radius at or above this "
        f"(default {tune.DEFAULT_MAX_RADIUS:g})",
    )
    parser.add_argument(
        "--target",
        action="append",
        default=[],
        metavar="E:B[,B...]",
        help="a single run the gains must pass too (repeatable): every nominal parameter "
        "scaled by 1 + E, each joint's max |e| below B rad (one B: every joint; a negative E "
        "as --target=-0.5:0.05)",
    )
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _default_storage(args: argparse.Namespace) -> str:
    for name in (args.output, args.json):
        if name:
            path = Path(name)
            return f"sqlite:///{path.with_name(path.stem + '.optuna.db')}"
    return "sqlite:///sea_tune.optuna.db"


def main(args: argparse.Namespace) -> int:
    """Run ``sea tune``; returns the exit code."""
    from sea_bringup_scripts.cluster import dask_client

    path = resolve_config(args.config)
    config = load_config(path)
    options = {
        "max_error": args.max_error,
        "torque_limit": args.torque_limit,
        "max_variation": args.max_variation,
        "max_radius": args.max_radius,
        "duration": args.duration,
        "targets": tuple(tune.parse_target(t) for t in args.target),
    }
    try:
        spec = tune.make_spec(
            config, args.controller, args.error, args.samples, args.seed, **options
        )
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not a complete run configuration ({exc!r})") from None
    tune.check_run_options(args.trials, args.batch, args.sampler)
    storage = args.storage or _default_storage(args)
    if storage.startswith("sqlite:///"):
        Path(storage.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=args.trials, desc=f"tune {args.controller}", unit="trial", leave=False)
    try:
        with dask_client(args.scheduler) as client:
            result = tune.run_tune(
                spec,
                args.trials,
                client,
                storage,
                sampler=args.sampler,
                batch=args.batch,
                progress=None if bar is None else bar.update,
            )
    except KeyboardInterrupt:
        print(
            f"sea tune: interrupted; the same command resumes the study in {storage}",
            file=sys.stderr,
        )
        return 130
    finally:
        if bar is not None:
            bar.close()
    result["settings"]["config"] = str(path)
    result["storage"] = storage
    print(f"config: {path}\nstorage: {storage}")
    print(f"{result['evaluations']} evaluations, {result['trials_stored']} trials stored")
    print(f"best: {tune.figures_text(result)}")
    print(
        "gains: "
        + ", ".join(
            f"{k} {v:.6g}" for k, v in result["best"]["gains"].items() if isinstance(v, float)
        )
    )
    if args.output:
        print(f"config written: {tune.write_config(path, result, Path(args.output))}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    if args.plot:
        print(f"plot: {tune.plot_trials(result, args.plot)}")
    return 0
