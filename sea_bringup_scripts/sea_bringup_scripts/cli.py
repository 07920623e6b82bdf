"""The ``sea`` command line: one entry point, one subcommand per job.

Each subcommand is a module with ``add_arguments(parser)`` and ``main(args)``, imported only
when its command runs (or its ``--help`` is asked): ``sea sim``, ``sea analyze`` and ``sea
study`` load no rclpy, and no command pays for the imports of the others.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from sea_bringup_scripts.errors import InputError
from sea_plant.validation import ParameterError

#: Subcommand -> (module, help, usage or None).
COMMANDS = {
    "sim": (
        "sea_bringup_scripts.sim",
        "offline closed loop at 1 kHz without ROS (the paper's runs)",
        None,
    ),
    "run": (
        "sea_bringup_scripts.bringup",
        "the closed loop as ROS 2 processes (plant, trajectory, controller, recorder), "
        "recorded to MCAP and analysed",
        None,
    ),
    "analyze": (
        "sea_bringup_scripts.analyze",
        "metrics and figures of recorded runs, side by side",
        None,
    ),
    "replay": (
        "sea_bringup_scripts.replay",
        "republish a recorded run on its topics, as recorded",
        None,
    ),
    "bag": ("sea_bringup_scripts.bag", "tools on recorded bags: repair", None),
    "study": (
        "sea_bringup_scripts.study",
        "Monte Carlo over random model errors (batch simulation, no ROS)",
        None,
    ),
    "tune": (
        "sea_bringup_scripts.tune_cli",
        "search a controller's gains over random model errors (Optuna on Dask, no ROS)",
        None,
    ),
    "bench": ("sea_bringup_scripts.bench", "the performance benchmarks", None),
    "check-driver": (
        "sea_bringup_scripts.check_driver",
        "start a driver node and check it against docs/driver_interface.md",
        "sea check-driver [options] -- COMMAND [ARGS...]",
    ),
    "urdf": (
        "sea_bringup_scripts.describe",
        "write the robot description (URDF) of the configured arm",
        None,
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``sea`` parser; the options of subcommand ``command`` (if one) added to it."""
    parser = argparse.ArgumentParser(
        prog="sea", description="SEA control suite: simulate, run, record and analyse."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text, usage) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, usage=usage)
        if name == command:
            importlib.import_module(module).add_arguments(sub_parser)
    return parser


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
    argv = sys.argv[1:] if argv is None else list(argv)
    # The subcommand is the first argument that is not an option (``sea`` has only --help).
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command).parse_args(argv)
    try:
        return importlib.import_module(COMMANDS[args.command][0]).main(args)
    except (ParameterError, InputError, FileNotFoundError) as exc:
        command = " ".join(filter(None, (args.command, getattr(args, "bag_command", None))))
        print(f"sea {command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
