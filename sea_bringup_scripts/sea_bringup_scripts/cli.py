"""The ``sea`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from sea_bringup_scripts import analyze, bag, bench, bringup, check_driver, sim, study, tune
from sea_bringup_scripts.config import load_config, resolve_config
from sea_bringup_scripts.errors import InputError
from sea_plant.validation import ParameterError


# -- sea tune ------------------------------------------------------------------------------------
def add_tune_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea tune`` (the search itself: :mod:`sea_bringup_scripts.tune`)."""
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
    parser.add_argument("--duration", type=float, help="run length in s (default: config)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _default_storage(args: argparse.Namespace) -> str:
    for name in (args.output, args.json):
        if name:
            path = Path(name)
            return f"sqlite:///{path.with_name(path.stem + '.optuna.db')}"
    return "sqlite:///sea_tune.optuna.db"


def tune_main(args: argparse.Namespace) -> int:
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


def build_parser() -> argparse.ArgumentParser:
    """The ``sea`` parser with its subcommands."""
    parser = argparse.ArgumentParser(
        prog="sea", description="SEA control suite: simulate, run, record and analyse."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim.add_arguments(
        sub.add_parser("sim", help="offline closed loop at 1 kHz without ROS (the paper's runs)")
    )
    bringup.add_arguments(
        sub.add_parser(
            "run",
            help="the closed loop as ROS 2 processes (plant, trajectory, controller, "
            "recorder), recorded to MCAP and analysed",
        )
    )
    analyze.add_arguments(
        sub.add_parser("analyze", help="metrics and figures of recorded runs, side by side")
    )
    bringup.add_replay_arguments(
        sub.add_parser("replay", help="republish a recorded run on its topics, as recorded")
    )
    bag.add_arguments(sub.add_parser("bag", help="tools on recorded bags: repair"))
    study.add_arguments(
        sub.add_parser(
            "study", help="Monte Carlo over random model errors (batch simulation, no ROS)"
        )
    )
    add_tune_arguments(
        sub.add_parser(
            "tune",
            help="search a controller's gains over random model errors (Optuna on Dask)",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
    )
    bench.add_arguments(sub.add_parser("bench", help="the performance benchmarks"))
    check_driver.add_arguments(
        sub.add_parser(
            "check-driver",
            help="start a driver node and check it against docs/driver_interface.md",
            usage="sea check-driver [options] -- COMMAND [ARGS...]",
        )
    )
    return parser


COMMANDS = {
    "sim": sim.main,
    "run": bringup.main,
    "analyze": analyze.main,
    "replay": bringup.replay_main,
    "bag": bag.main,
    "study": study.main,
    "tune": tune_main,
    "bench": bench.main,
    "check-driver": check_driver.main,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sea``; returns the exit code.

    Run from a prefix that has an ament index (the ``.venv`` of the README) without
    ``AMENT_PREFIX_PATH`` set, ``sea`` sets it to that prefix, for itself and the nodes it
    starts, as sourcing a ROS 2 install would: the packages' share files (configs, message
    definitions) are found through it.
    """
    index = Path(sys.prefix) / "share" / "ament_index"
    if not os.environ.get("AMENT_PREFIX_PATH") and index.is_dir():
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (ParameterError, InputError, FileNotFoundError) as exc:
        command = " ".join(filter(None, (args.command, getattr(args, "bag_command", None))))
        print(f"sea {command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
