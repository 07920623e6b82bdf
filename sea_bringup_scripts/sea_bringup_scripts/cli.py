"""The ``sea`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from sea_bringup_scripts import analyze, bench, bringup, check_driver, describe, sim, study
from sea_plant.validation import ParameterError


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
    study.add_arguments(
        sub.add_parser(
            "study", help="Monte Carlo over random model errors (batch simulation, no ROS)"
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
    describe.add_arguments(
        sub.add_parser("urdf", help="write the robot description (URDF) of the configured arm")
    )
    return parser


COMMANDS = {
    "sim": sim.main,
    "run": bringup.main,
    "analyze": analyze.main,
    "replay": bringup.replay_main,
    "study": study.main,
    "bench": bench.main,
    "check-driver": check_driver.main,
    "urdf": describe.main,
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
    except (ParameterError, FileNotFoundError) as exc:
        print(f"sea {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
