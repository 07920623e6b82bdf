"""``sea check-driver``: does a driver node meet ``docs/driver_interface.md``? The command line.

``sea check-driver [--timeout S] -- COMMAND [ARGS...]`` starts ``COMMAND ARGS --ros-args -p
autostart:=false`` in an isolated ROS domain (a free ``ROS_DOMAIN_ID`` unless
``--domain-id``; discovery on loopback), drives its lifecycle and probes its topics
(:mod:`sea_bringup_scripts.check_driver_probe`, the ROS side), then judges what it recorded
(:mod:`sea_bringup_scripts.check_driver_rules`) and prints one line per check, with the
reason of each failure. Exit code 0 only when every check passes, 1 otherwise (2: bad usage).
Imports go one way: this module -> probe -> rules.
"""

from __future__ import annotations

import argparse

from sea_bringup_scripts.arm_names import arm_names
from sea_bringup_scripts.check_driver_rules import table, write_json
from sea_plant.validation import ParameterError, check_scalar


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea check-driver``."""
    parser.add_argument(
        "--timeout",
        type=float,
        default=30.0,
        help="wall time allowed for the node to appear and for each transition, s (default 30)",
    )
    parser.add_argument("--node", default="plant_node", help="driver node name (plant_node)")
    parser.add_argument(
        "--domain-id", type=int, help="ROS_DOMAIN_ID (default: a free one, not the inherited)"
    )
    parser.add_argument(
        "--rate-window",
        type=float,
        default=2.0,
        help="wall time of the rate and command-following measurement, s (default 2)",
    )
    parser.add_argument(
        "--joint-names",
        help="the driver's joint names, comma-separated (its joint_names parameter, e.g. its "
        "URDF's; default joint1..N)",
    )
    parser.add_argument(
        "--motor-names",
        help="the driver's motor names, comma-separated (its motor_names parameter; default "
        "motor1..N)",
    )
    parser.add_argument("--json", help="also write the verdicts to this JSON file")
    parser.add_argument(
        "--log", help="driver output file (default: <temp dir>/sea_check_driver.log)"
    )
    parser.add_argument(
        "driver", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]: the driver to start"
    )


def main(args: argparse.Namespace) -> int:
    """Run ``sea check-driver``; 0 when every check passes, else 1."""
    arm = arm_names(args.joint_names, args.motor_names)
    command = list(args.driver)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        raise ParameterError("COMMAND", "", "a driver command after --")
    check_scalar("timeout", args.timeout, 0.0, None, lo_open=True)
    check_scalar("rate-window", args.rate_window, 0.0, None, lo_open=True)
    if args.domain_id is not None:
        check_scalar("domain-id", args.domain_id, 0, 232)

    from sea_bringup_scripts.check_driver_probe import probe_driver

    verdicts = probe_driver(
        command,
        node=args.node,
        timeout_s=args.timeout,
        rate_window_s=args.rate_window,
        domain_id=args.domain_id,
        log_path=args.log,
        arm=arm,
    )
    print(table(verdicts))
    if args.json:
        write_json(args.json, verdicts, command)
    return 0 if all(v.passed for v in verdicts) else 1
