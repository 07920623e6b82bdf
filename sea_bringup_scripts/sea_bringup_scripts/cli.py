"""The ``sea`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys

from sea_bringup_scripts import sim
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
    return parser


COMMANDS = {"sim": sim.main}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sea``; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (ParameterError, FileNotFoundError) as exc:
        print(f"sea {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
