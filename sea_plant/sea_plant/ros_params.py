"""A node's parameters in ROS: declarations with descriptors, run-time changes, ``--help``.

The table of a node's parameters is a list of :class:`~sea_plant.param_table.ParamDecl`
(:mod:`sea_plant.param_table`, free of rclpy); this module declares it on a node. Every bad
value, whether rclpy rejects it (wrong type, out of the descriptor's range) or a core object
does, surfaces as one :class:`~sea_plant.validation.ParameterError`, which
:func:`sea_plant.ros_common.run_node` logs as its one line before exiting with code 2.
"""

from __future__ import annotations

import argparse
import difflib
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node

from sea_plant.param_table import ParamDecl, help_text, name_decls, validate_value
from sea_plant.validation import ParameterError, UnknownParameterError

#: Exit code of a node started with an invalid parameter or bad ROS arguments (argparse's
#: code for bad usage).
EXIT_BAD_PARAMETER = 2
#: What rcl raises for arguments or a context it cannot make (RCLInvalidROSArgsError and
#: others derive from it).
RCLError = rclpy_implementation.RCLError

# IntegerRange needs both ends; this stands for "no upper bound".
_INT_MAX = 2**63 - 1


def descriptor(decl: ParamDecl) -> ParameterDescriptor:
    """The rcl_interfaces descriptor of a declaration: description with range, ranges, read-only."""
    desc = ParameterDescriptor(
        name=decl.name,
        description=f"{decl.meaning}; allowed: {decl.allowed}",
        read_only=decl.read_only,
    )
    if decl.choices is not None:
        desc.additional_constraints = f"one of: {', '.join(decl.choices)}"
    elif isinstance(decl.default, bool):
        pass
    elif isinstance(decl.default, int):
        desc.integer_range = [
            IntegerRange(
                from_value=int(-_INT_MAX if decl.lo is None else decl.lo),
                to_value=int(_INT_MAX if decl.hi is None else decl.hi),
                step=1,
            )
        ]
    elif isinstance(decl.default, float) and (decl.lo is not None or decl.hi is not None):
        # Closed interval only: an open end (lo_open, hi_open) is checked by validate_value.
        desc.floating_point_range = [
            FloatingPointRange(
                from_value=-math.inf if decl.lo is None else float(decl.lo),
                to_value=math.inf if decl.hi is None else float(decl.hi),
                step=0.0,
            )
        ]
    elif isinstance(decl.default, list) and (decl.lo is not None or decl.hi is not None):
        desc.additional_constraints = f"each element in {decl.interval}"
    return desc


def declare(node: Node, decl: ParamDecl) -> object:
    """Declare one parameter on ``node`` and return its validated value.

    Raises
    ------
    ParameterError
        The value given (override or file) has the wrong type or is out of range.
    """
    try:
        value = node.declare_parameter(decl.name, decl.default, descriptor(decl)).value
    except (InvalidParameterTypeException, InvalidParameterValueException):
        # rclpy's exceptions do not carry the rejected value; a dynamically typed declaration
        # without a range returns it, so that the message can show it like any other.
        rejected = node.declare_parameter(
            decl.name, None, ParameterDescriptor(dynamic_typing=True)
        ).value
        raise ParameterError(decl.name, rejected, decl.allowed) from None
    return validate_value(decl, value)


def declare_all(node: Node, decls: Sequence[ParamDecl]) -> dict[str, object]:
    """Declare every parameter of ``decls``; ``{name: validated value}``."""
    return {d.name: declare(node, d) for d in decls}


def declare_names(node: Node, n: int, motors: bool = True) -> dict[str, list[str]]:
    """Declare :func:`~sea_plant.param_table.name_decls` for ``n`` joints on ``node``.

    Returns ``{name: validated names}``.

    Raises
    ------
    ParameterError
        A list of another length than ``n``, with a duplicate or an empty name.
    """
    return declare_all(node, name_decls(n, motors))


def on_parameter_change(
    node: Node,
    decls: Sequence[ParamDecl],
    apply: Callable[[object], None],
    prepare: Callable[[dict[str, object]], object] | None = None,
) -> None:
    """Let the (not read-only) parameters of ``decls`` change at run time, validated.

    A new value is checked as at start (:func:`validate_value`); then ``prepare``, if given,
    gets ``{name: validated value}`` of the changed ones of ``decls`` and returns what
    ``apply`` needs, or raises :class:`~sea_plant.validation.ParameterError` for a change
    the values alone do not show to be invalid (e.g. a controller built with the new full set
    of gains). A refused change keeps every value, with the ParameterError text as the
    reason. Once rclpy has set them, ``apply`` gets what ``prepare`` returned (without
    ``prepare``: the validated values).
    """
    by_name = {d.name: d for d in decls}
    staged: list[object] = []  # what validate prepared for the post callback

    def validate(parameters: list) -> SetParametersResult:
        staged.clear()
        try:
            values = {
                p.name: validate_value(by_name[p.name], p.value)
                for p in parameters
                if p.name in by_name
            }
            if values:
                staged.append(values if prepare is None else prepare(values))
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def post(parameters: list) -> None:
        if staged:
            apply(staged.pop())

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(post)


def check_known_parameters(node: Node) -> None:
    """Raise for a parameter given to ``node`` (file or ``-p``) that it did not declare.

    rclpy keeps every override it was given for the node (its own section and ``/**`` of a
    file, ``-p``) and ignores those never declared, so a misspelt key would silently leave a
    default in force; call this once every parameter is declared. The standard ones
    (``use_sim_time``, ...) are declared by rclpy itself. A key of a ``/**`` section must be a
    parameter of every node that reads the file.

    Raises
    ------
    UnknownParameterError
        For the first unknown name (sorted), with the node's name and the nearest declared
        names.
    """
    # rclpy has no public accessor for the overrides: _parameter_overrides is the dict that
    # declare_parameter reads them from (rclpy 7.1, Jazzy).
    declared = set(node._parameters)
    unknown = sorted(set(node._parameter_overrides) - declared)
    if unknown:
        name = unknown[0]
        near = difflib.get_close_matches(name, sorted(declared), n=3)
        hint = f"did you mean {' or '.join(repr(n) for n in near)}? " if near else ""
        raise UnknownParameterError(
            name,
            node._parameter_overrides[name].value,
            f"{node.get_name()} has no such parameter; {hint}--help lists them",
        )


def ros_arguments_error(args: Sequence[str]) -> str | None:
    """Why rcl cannot take the ROS arguments of ``args`` (e.g. a ``--params-file``), or None.

    A missing parameter file is named as such; anything else rcl refuses (a file that is not
    YAML, or not a parameter file, a malformed ``-p`` or remap) with rcl's own reason, on one
    line (without the C source locations rcl appends).
    """
    from rclpy.utilities import remove_ros_args

    args = list(args)
    ros = args[args.index("--ros-args") :] if "--ros-args" in args else []
    for flag, value in zip(ros, ros[1:], strict=False):
        if flag == "--params-file" and not Path(value).is_file():
            return f"--params-file {value}: no such file"
    try:
        remove_ros_args(args)
    except RCLError as exc:
        reason = re.sub(r",? at /[^,]*:\d+", "", str(exc)).strip()
        return reason.removeprefix("Failed to parse ROS arguments: ")
    return None


def strip_ros_args(prog: str, args: Sequence[str] | None) -> list[str]:
    """The command line ``args`` (``sys.argv`` if None) without its ROS arguments.

    ROS arguments that rcl cannot take (:func:`ros_arguments_error`: a missing or unparsable
    ``--params-file``) stop the program here, before anything starts: one line
    ``<prog>: invalid ROS arguments: <reason>`` on stderr, exit code
    :data:`EXIT_BAD_PARAMETER`, never a traceback.
    """
    from rclpy.utilities import remove_ros_args

    args = list(sys.argv if args is None else args)
    reason = ros_arguments_error(args)
    if reason is not None:
        print(f"{prog}: invalid ROS arguments: {reason}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_PARAMETER)
    return remove_ros_args(args)


def parse_help(
    prog: str, description: str, decls: Sequence[ParamDecl], args: Sequence[str] | None
) -> None:
    """Answer ``--help`` (exit 0) before ROS starts; reject unknown non-ROS arguments (exit 2).

    ``args`` is the full command line (program name first), ``sys.argv`` if None; the ROS
    arguments (``--ros-args ...``) are left to rclpy, once they are known to parse
    (:func:`strip_ros_args`: a bad ``--params-file`` exits 2 with one line).
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        epilog=help_text(decls),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.parse_args(strip_ros_args(prog, args)[1:])
