"""``sea bag``: tools on recorded bags (no ROS)."""

from __future__ import annotations

import argparse

from sea_bringup_scripts.bag_repair import repair_bag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The subcommands of ``sea bag``."""
    sub = parser.add_subparsers(dest="bag_command", required=True)
    repair = sub.add_parser(
        "repair",
        help="write a complete MCAP (summary, indexes) from a truncated one (a killed "
        "recorder's), readable by rosbags, mcap_ros2 and ros2 bag",
    )
    repair.add_argument("input", help="the truncated .mcap file")
    repair.add_argument("output", help="the repaired .mcap file to write (overwritten)")


def main(args: argparse.Namespace) -> int:
    """Run ``sea bag``; returns the exit code."""
    result = repair_bag(args.input, args.output)
    topics = ", ".join(f"{t} {n}" for t, n in sorted(result.messages.items())) or "none"
    print(
        f"sea bag repair: wrote {args.output}: {sum(result.messages.values())} messages "
        f"({topics}) from the complete records of {args.input} ({result.input_bytes} bytes)"
    )
    return 0
