"""ROS plumbing shared by the suite's nodes: parameters, ``--help``, stamps, spinning, ``main``.

A node lists its parameters once, as :class:`ParamDecl` entries (physics ones generated from
:data:`~sea_plant.params.SEA_PARAM_SPECS` by :func:`physics_decls`); the same list gives the
rcl_interfaces descriptors, the validation at start and the ``--help`` text. Every bad value,
whether rclpy rejects it (wrong type, out of the descriptor's range) or a core object does,
surfaces as one :class:`~sea_plant.validation.ParameterError`, which :func:`run_node` logs as
its one line before exiting with code 2. Stamps are integer nanoseconds (:func:`period_ns`,
:func:`stamp_msg`, :func:`stamp_ns`), so that ``t0 + k dt`` is exact.
"""

from __future__ import annotations

import argparse
import difflib
import gc
import math
import signal
import struct
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import NamedTuple

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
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
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sea_plant.params import SEA_PARAM_SPECS, SeaParams
from sea_plant.safety import DEFAULT_JOINT_POSITION_LIMIT
from sea_plant.urdf import ROBOT_NAME
from sea_plant.validation import (
    ParameterError,
    UnknownParameterError,
    check_name_list,
    check_scalar,
    check_vector,
    default_names,
    interval_text,
    names_allowed,
)

#: Exit code of a node started with an invalid parameter (argparse's code for bad usage).
EXIT_BAD_PARAMETER = 2

# Longest wait of one spin_once in spin_until_stopped, s: bounds the reaction to a stop.
_SPIN_TIMEOUT_S = 0.1
# IntegerRange needs both ends; this stands for "no upper bound".
_INT_MAX = 2**63 - 1


class ParamDecl(NamedTuple):
    """One ROS parameter of a node: name, default (its type too), meaning and allowed values.

    ``lo``/``hi``/``lo_open`` bound a number or every element of a number list (None:
    unbounded); ``choices`` lists the allowed strings. ``description`` says what it is and its
    unit.
    """

    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    read_only: bool = True
    #: A list of names (:func:`~sea_plant.validation.check_name_list`): as many as the default
    #: has, unique, non-empty.
    names: bool = False

    @property
    def interval(self) -> str:
        """The allowed interval of a number or of each element of a list, e.g. ``(0, inf)``."""
        return interval_text(self.lo, self.hi, self.lo_open, False)

    @property
    def allowed(self) -> str:
        """Human-readable allowed values, as in the ParameterError messages."""
        if self.choices is not None:
            return " | ".join(self.choices)
        if self.names:
            return names_allowed(len(self.default))
        if isinstance(self.default, bool):
            return "true | false"
        bounded = self.lo is not None or self.hi is not None
        within = f" in {self.interval}" if bounded else ""
        if isinstance(self.default, int):
            return f"an integer{within}"
        if isinstance(self.default, float):
            return f"a finite floating-point number{within}"
        if isinstance(self.default, list) and all(isinstance(v, float) for v in self.default):
            return f"a list of finite floating-point numbers{', each' if bounded else ''}{within}"
        return f"a {type(self.default).__name__}"


def physics_decls(
    prefix: str = "", defaults: SeaParams | None = None, what: str = ""
) -> list[ParamDecl]:
    """Declarations of the :class:`SeaParams` fields, from :data:`SEA_PARAM_SPECS`.

    Parameters
    ----------
    prefix : str
        Prepended to each field name (e.g. ``"nominal."`` for a controller's nominal model).
    defaults : SeaParams, optional
        Default values; the paper's Table 1 (``SeaParams()``) if omitted.
    what : str
        Prepended to each description (e.g. ``"nominal "``).
    """
    values = (defaults or SeaParams()).to_dict()
    decls = []
    for name, spec in SEA_PARAM_SPECS.items():
        per_joint = ", one per joint" if spec.per_joint else ""
        decls.append(
            ParamDecl(
                prefix + name,
                values[name],
                f"{what}{spec.description}, {spec.unit}{per_joint}",
                spec.lo,
                spec.hi,
                spec.lo_open,
            )
        )
    return decls


def joint_range_decls() -> list[ParamDecl]:
    """``joint_position_min`` / ``joint_position_max`` (:class:`~sea_plant.safety.JointRange`).

    One declaration for the nodes that check positions against the joint range (controller:
    each reference; trajectory node: its targets at start), so that both read the same values
    from a parameter file.
    """
    limit = DEFAULT_JOINT_POSITION_LIMIT
    return [
        ParamDecl(
            f"joint_position_{end}",
            [sign * limit],
            f"{end}imum link angle q, rad: one value for every joint or one per joint "
            f"(default {sign * limit:.4g}: one turn centred on q = 0); a reference or target "
            "beyond it is rejected",
        )
        for end, sign in (("min", -1.0), ("max", 1.0))
    ]


#: The name-list parameters of :func:`name_decls`, declared once N is known.
NAME_PARAMETERS = ("joint_names", "motor_names")


def name_decls(n: int = 2, motors: bool = True) -> list[ParamDecl]:
    """``joint_names`` (and ``motor_names``): the names of an N-joint arm's joints and motors.

    One declaration for every node that publishes or reads them (plant, driver: the
    joint_states names; trajectory: the reference's joint_names; controllers: the names they
    look up), so that a driver's own names (those of its URDF) go in one parameter file. The
    defaults, ``joint1..N`` and ``motor1..N``, depend on N: a node declares these once it
    knows N (:func:`declare_names`); ``n`` here sets the defaults shown by ``--help``.
    """
    decls = [
        ParamDecl(
            "joint_names",
            default_names("joint", n),
            "names of the joints (links), one per joint, in joint order (default joint1..N)",
            names=True,
        )
    ]
    if motors:
        decls.append(
            ParamDecl(
                "motor_names",
                default_names("motor", n),
                "names of the motors, one per joint, in joint order (default motor1..N)",
                names=True,
            )
        )
    return decls


def frame_id_decl(topic: str) -> ParamDecl:
    """``frame_id``: the ``header.frame_id`` of the node's ``topic`` messages."""
    return ParamDecl(
        "frame_id",
        "",
        f"header.frame_id of {topic} (joint-space data: empty by default; e.g. the URDF's "
        "base link)",
    )


def declare_names(node: Node, n: int, motors: bool = True) -> dict[str, list[str]]:
    """Declare :func:`name_decls` for ``n`` joints on ``node``; ``{name: validated names}``.

    Raises
    ------
    ParameterError
        A list of another length than ``n``, with a duplicate or an empty name.
    """
    return declare_all(node, name_decls(n, motors))


def without_names(decls: Iterable[ParamDecl]) -> list[ParamDecl]:
    """``decls`` without :data:`NAME_PARAMETERS` (declared later, by :func:`declare_names`)."""
    return [d for d in decls if d.name not in NAME_PARAMETERS]


def descriptor(decl: ParamDecl) -> ParameterDescriptor:
    """The rcl_interfaces descriptor of a declaration: description with range, ranges, read-only."""
    desc = ParameterDescriptor(
        name=decl.name,
        description=f"{decl.description}; allowed: {decl.allowed}",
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
        # Closed interval only: an open end (lo_open) is checked by validate_value.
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


def validate_value(decl: ParamDecl, value: object) -> object:
    """Check a value against its declaration; return it (numbers as float) or raise."""
    if decl.choices is not None:
        if value not in decl.choices:
            raise ParameterError(decl.name, value, decl.allowed)
        return value
    if decl.names:
        return check_name_list(decl.name, value, len(decl.default))
    if isinstance(decl.default, float):
        return check_scalar(decl.name, value, decl.lo, decl.hi, lo_open=decl.lo_open)
    if isinstance(decl.default, int) and not isinstance(decl.default, bool):
        check_scalar(decl.name, value, decl.lo, decl.hi, lo_open=decl.lo_open)
        return value
    if isinstance(decl.default, list) and all(isinstance(v, float) for v in decl.default):
        arr = check_vector(decl.name, value, None, decl.lo, decl.hi, lo_open=decl.lo_open)
        return [float(v) for v in arr]
    return value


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


def on_parameter_change(
    node: Node, decls: Sequence[ParamDecl], apply: Callable[[dict[str, object]], None]
) -> None:
    """Let the (not read-only) parameters of ``decls`` change at run time, validated.

    A new value is checked as at start (:func:`validate_value`); an invalid one is refused,
    with the :class:`~sea_plant.validation.ParameterError` text as the reason. Once rclpy has
    set them, ``apply`` gets ``{name: validated value}`` of the changed ones of ``decls``.
    """
    by_name = {d.name: d for d in decls}

    def changed(parameters: list) -> dict[str, object]:
        ours = [p for p in parameters if p.name in by_name]
        return {p.name: validate_value(by_name[p.name], p.value) for p in ours}

    def validate(parameters: list) -> SetParametersResult:
        try:
            changed(parameters)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def post(parameters: list) -> None:
        values = changed(parameters)
        if values:
            apply(values)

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


def help_text(decls: Sequence[ParamDecl]) -> str:
    """The parameter list of a ``--help`` text: name, type, default, meaning and range."""
    lines = ["parameters (set with --ros-args -p name:=value or --params-file FILE):"]
    for d in decls:
        if isinstance(d.default, list):
            kind = "string list" if d.default and isinstance(d.default[0], str) else "float list"
        else:
            kind = type(d.default).__name__
        ro = ", read-only" if d.read_only else ""
        lines.append(f"  {d.name} ({kind}{ro}, default {d.default!r})")
        lines.append(f"      {d.description}; allowed: {d.allowed}")
    return "\n".join(lines)


def parse_help(
    prog: str, description: str, decls: Sequence[ParamDecl], args: Sequence[str] | None
) -> None:
    """Answer ``--help`` (exit 0) before ROS starts; reject unknown non-ROS arguments (exit 2).

    ``args`` is the full command line (program name first), ``sys.argv`` if None; the ROS
    arguments (``--ros-args ...``) are left to rclpy.
    """
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        epilog=help_text(decls),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.parse_args(remove_ros_args(list(sys.argv if args is None else args))[1:])


def period_ns(name: str, seconds: float) -> int:
    """A period (s) as integer nanoseconds, so that stamps ``t0 + k dt`` are exact.

    Raises
    ------
    ParameterError
        ``seconds`` is not a whole number of nanoseconds (to 1 ppm).
    """
    ns = round(seconds * 1e9)
    if ns <= 0 or abs(ns - seconds * 1e9) > 1e-6 * seconds * 1e9:
        raise ParameterError(name, seconds, "a whole number of nanoseconds in (0, inf) s")
    return ns


def stamp_msg(ns: int) -> Time:
    """Integer nanoseconds as a builtin_interfaces/Time (``nanosec`` in [0, 1e9))."""
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def stamp_ns(stamp: Time) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


_CDR_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}
_CDR_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}
# Bytes before a CDR body: the encapsulation header (0x00, 0x00 big or 0x01 little endian, 2
# option bytes). Alignment counts from the body's start.
_CDR_HEADER = 4


class JointStateView(NamedTuple):
    """The fields of a sensor_msgs/JointState the loop uses, decoded from its CDR bytes.

    ``stamp_ns`` is ``header.stamp`` in integer nanoseconds; the sequences are tuples.
    """

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


def joint_state_stamp_ns(data: bytes) -> int:
    """``header.stamp`` (ns) of a serialized (CDR) sensor_msgs/JointState; reads 12 bytes.

    Any message that starts with a std_msgs/Header has its stamp there. Raises ValueError.
    """
    sec, nanosec = _CDR_STAMP[_cdr_little(data)].unpack_from(data, _CDR_HEADER)
    return sec * 1_000_000_000 + nanosec


def decode_joint_state(data: bytes) -> JointStateView:
    """Decode a serialized (CDR, as a ``raw=True`` subscription gives) sensor_msgs/JointState.

    About 3 times cheaper (6 vs 18 us, 2 joints) than rclpy's deserialization into a message
    object, which builds every field (and the frame id) through the C type support. The layout
    (OMG CDR, XCDR1 as Fast DDS writes it): stamp ``int32 sec, uint32 nanosec``; ``frame_id``
    and each name a ``uint32`` length (the terminating NUL included) and the bytes, 4-aligned;
    each float64 array a ``uint32`` count, then 8-aligned doubles.

    Raises
    ------
    ValueError
        The bytes are not a whole JointState.
    """
    try:
        return _decode_joint_state(data)
    except (struct.error, UnicodeDecodeError) as exc:  # out of the buffer, or not UTF-8
        raise ValueError(f"not a JointState: {exc}") from None


def _decode_joint_state(data: bytes) -> JointStateView:
    little = _cdr_little(data)
    u32, end = _CDR_U32[little], "<" if little else ">"
    sec, nanosec = _CDR_STAMP[little].unpack_from(data, _CDR_HEADER)
    pos = 8  # body offset after the stamp
    (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos = _align(pos + 4 + size, 4)  # frame_id skipped
    (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos += 4
    names = []
    for _ in range(count):
        (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
        start = _CDR_HEADER + pos + 4
        names.append(data[start : start + size - 1].decode())
        pos = _align(pos + 4 + size, 4)
    arrays = []
    for _ in range(3):
        pos = _align(pos, 4)
        (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
        pos = _align(pos + 4, 8) if count else pos + 4
        arrays.append(struct.unpack_from(f"{end}{count}d", data, _CDR_HEADER + pos))
        pos += 8 * count
    if _CDR_HEADER + pos > len(data):
        raise ValueError("truncated JointState CDR data")
    return JointStateView(sec * 1_000_000_000 + nanosec, tuple(names), *arrays)


def _cdr_little(data: bytes) -> int:
    if len(data) < _CDR_HEADER + 8 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"not a plain CDR message (header {bytes(data[:4])!r})")
    return data[1]


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


def make_executor(context: rclpy.context.Context | None = None) -> Executor:
    """A single-threaded executor: rclpy's EventsExecutor if available, else the classic one.

    The EventsExecutor costs less CPU per callback; both run callbacks one at a time in the
    calling thread, so a node's state needs no locking.
    """
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


class StopRequest:
    """SIGINT and SIGTERM handlers that only note the request, checked by the node's loop.

    rclpy's own handlers chain to Python's, which raises KeyboardInterrupt wherever the main
    thread is, possibly inside a callback, half-way through a step; with these the loop ends
    between two callbacks. Install after ``rclpy.init`` (they replace rclpy's handlers).
    """

    def __init__(self) -> None:
        self.requested = False
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, _signum: int, _frame: object) -> None:
        self.requested = True


def spin_until_stopped(
    executor: Executor,
    context: rclpy.context.Context | None = None,
    done: Callable[[], bool] = lambda: False,
) -> None:
    """Run callbacks until SIGINT, SIGTERM (see :class:`StopRequest`), context shutdown or done.

    A loop of bounded ``spin_once``: the EventsExecutor's ``spin()`` does not return on SIGINT
    (rclpy 7.1), and the stop flag is checked between two waits. ``done()`` is checked there
    too (e.g. a lifecycle node's ``finalized``).
    """
    stop = StopRequest()
    context = context or rclpy.get_default_context()
    while not stop.requested and context.ok() and not done():
        executor.spin_once(timeout_sec=_SPIN_TIMEOUT_S)


def run_node(
    name: str,
    make_node: Callable[[], Node],
    spin: Callable[[Node], None],
    args: Sequence[str] | None = None,
) -> int:
    """Init rclpy, build the node, spin it until SIGINT/SIGTERM, shut down; the exit code.

    Returns 0 after a clean stop and :data:`EXIT_BAD_PARAMETER` (2) when ``make_node`` raises
    :class:`ParameterError`, whose text (``invalid parameter '<name>': <value> (allowed:
    <range>)``) is logged as one error line, or when the node was given a parameter it does
    not declare (:func:`check_known_parameters`). ``make_node`` may also build a composition
    of nodes run by one ``spin``: an object with ``destroy_node()`` and a ``nodes`` list.
    """
    rclpy.init(args=None if args is None else list(args))
    node = None
    try:
        node = make_node()
        for each in getattr(node, "nodes", (node,)):
            check_known_parameters(each)
        # The start-up objects (modules, types, compiled code: ~10^5) would be traversed by
        # every full collection, a pause of several ms in the 1 kHz loop; frozen, they are not.
        gc.freeze()
        spin(node)
        return 0
    except ParameterError as exc:
        rclpy.logging.get_logger(name).error(str(exc))
        return EXIT_BAD_PARAMETER
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def lifecycle_state(node: Node) -> str:
    """Label of a lifecycle node's current state (``unconfigured``, ``inactive``, ...).

    rclpy 7.1 (Jazzy) has no public accessor; its state machine is what ``get_state`` answers
    from.
    """
    return node._state_machine.current_state[1]


def reliable_qos(depth: int) -> QoSProfile:
    """RELIABLE, KEEP_LAST ``depth``, VOLATILE: the QoS of every topic of the suite.

    Only the depth differs between uses: deep on publishers (the recorder must get every
    message, KEEP_LAST never blocks the publisher), shallow on control-path subscriptions
    (act on the newest sample, never on a backlog). Each node states its depths and why.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


#: Topic of every node's diagnostics: absolute, as diagnostic_aggregator and
#: rqt_robot_monitor read it (a namespaced loop still reports there).
DIAGNOSTICS_TOPIC = "/diagnostics"
#: QoS of the diagnostics (~1 Hz): RELIABLE, KEEP_LAST 10.
DIAGNOSTICS_QOS = reliable_qos(10)
#: Period of the diagnostics of the plant, the driver and the trajectory node, wall s.
DIAGNOSTICS_PERIOD_S = 1.0
#: ``hardware_id`` of every status: the arm the nodes serve (the URDF's robot name).
HARDWARE_ID = ROBOT_NAME


def format_value(value: object) -> str:
    """A diagnostics value as text: floats to 6 significant digits, bools ``true``/``false``."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def diagnostic_status(
    node: Node, part: str, level: bytes, message: str, values: dict[str, object]
) -> DiagnosticStatus:
    """One status of ``node`` in the ecosystem's form: named ``<node>: <part>``, with hardware_id.

    ``part`` is ``loop`` (timing, counts of the node's own work) or ``inputs`` (what it
    received and rejected, limited or timed out on); ``values`` are keyed in the suite's one
    style, snake_case with the unit last (``rate_hz``, ``latency_arrival_to_publish_p50_ms``;
    counts without one).
    """
    return DiagnosticStatus(
        level=level,
        name=f"{node.get_name()}: {part}",
        message=message,
        hardware_id=HARDWARE_ID,
        values=[KeyValue(key=k, value=format_value(v)) for k, v in values.items()],
    )


#: QoS of the loop's 1 kHz publishers (joint_states, reference, torque_command): RELIABLE,
#: KEEP_LAST 1000 (1 s at 1 kHz), VOLATILE. KEEP_LAST never blocks the publisher, and a
#: subscriber that stalls for up to a second (the recorder at start-up or under load) still
#: gets every message; a late joiner wants the current sample, not the history.
LOOP_PUBLISHER_QOS = reliable_qos(1000)
