"""The analysis data model: the closed-loop topics of a recorded run as numpy arrays.

:func:`load_run` reads a bag (:class:`bag_reader.BagReader`) into a :class:`RunData`;
:func:`reference_samples` is the one place that reads the layout of a ``reference`` message.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sea_bringup_scripts.bag_reader import BagReader, TopicInfo
from sea_bringup_scripts.bag_types import (
    CLOCK_TYPE,
    DIAGNOSTICS_TYPE,
    JOINT_STATE_TYPE,
    REFERENCE_TYPE,
    TORQUE_COMMAND_TYPE,
)
from sea_bringup_scripts.errors import InputError
from sea_plant.validation import ParameterError


@dataclass(frozen=True)
class DiagnosticRecord:
    """One DiagnosticStatus of a recorded DiagnosticArray.

    Attributes
    ----------
    time : float
        Log time, s since :attr:`RunData.start_time_ns`.
    stamp : float
        ``header.stamp`` of the array, s.
    name, message, hardware_id : str
        DiagnosticStatus fields.
    level : int
        0 OK, 1 WARN, 2 ERROR, 3 STALE.
    values : dict of str to str
        The key/value pairs.
    """

    time: float
    stamp: float
    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]

    @property
    def node(self) -> str:
        """The node's name without its namespace (see :func:`status_node`)."""
        return status_node(self.name)[1]


def status_node(name: str) -> tuple[str, str]:
    """The namespace and node of a status named ``<node>: <part>``, e.g. ``("arm1", "dsc_node")``.

    The suite's nodes name their statuses by their namespace-qualified name without the
    leading slash (:func:`sea_plant.ros_common.diagnostic_status`): ``dsc_node: loop`` at the
    root, ``arm1/dsc_node: loop`` in ``/arm1``; older bags: ``dsc_node``.
    """
    node = name.split(": ")[0]
    namespace, _, base = node.rpartition("/")
    return namespace, base


def _empty(n: int) -> np.ndarray:
    return np.empty((0, n))


@dataclass
class RunData:
    """Arrays of a recorded closed-loop run, for analysis.

    Times ``*_time`` are log (receive) times in s since ``start_time_ns``, the earliest log time
    of the bag; ``*_stamp`` are the messages' ``header.stamp`` in s (sim time in lockstep mode).
    A joint_states/reference field left empty in a message is a row of NaN.

    Attributes
    ----------
    start_time_ns : int
        Earliest log time of the bag, ns (0 for an empty bag).
    joint_names : list of str
        The 2N names of joint_states (joint1..N, then motor1..N).
    joint_states_time, joint_states_stamp : ndarray, shape (K,)
        Log time and header stamp of every joint_states message, s.
    position, velocity, effort : ndarray, shape (K, 2N)
        rad, rad/s, N m.
    reference_joint_names : list of str
        The N names of the reference.
    reference_time, reference_stamp : ndarray, shape (K_r,)
        s: the log time of the window that brought each sample, and the time the sample is
        for (:func:`reference_samples`).
    reference_position, reference_velocity, reference_acceleration : ndarray, shape (K_r, N)
        Every sample of the recorded windows, once, rad, rad/s, rad/s^2.
    torque_command_time : ndarray, shape (K_u,)
        s.
    torque_command : ndarray, shape (K_u, N)
        N m.
    clock_time, clock : ndarray, shape (K_c,)
        Log time and value of /clock, s (empty when not recorded).
    diagnostics : list of DiagnosticRecord
        Every status of every diagnostics message, in order.
    """

    start_time_ns: int = 0
    joint_names: list[str] = field(default_factory=list)
    joint_states_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    joint_states_stamp: np.ndarray = field(default_factory=lambda: np.empty(0))
    position: np.ndarray = field(default_factory=lambda: _empty(0))
    velocity: np.ndarray = field(default_factory=lambda: _empty(0))
    effort: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_joint_names: list[str] = field(default_factory=list)
    reference_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    reference_stamp: np.ndarray = field(default_factory=lambda: np.empty(0))
    reference_position: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_velocity: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_acceleration: np.ndarray = field(default_factory=lambda: _empty(0))
    torque_command_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    torque_command: np.ndarray = field(default_factory=lambda: _empty(0))
    clock_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    clock: np.ndarray = field(default_factory=lambda: np.empty(0))
    diagnostics: list[DiagnosticRecord] = field(default_factory=list)


def _find_topic(
    topics: Mapping[str, TopicInfo], base: str, type_name: str, namespace: str | None
) -> str | None:
    """Name of the topic ``<namespace>/<base>`` of the type, or the only ``.../<base>``."""
    if namespace is not None:
        # /clock is global; so is /diagnostics (older bags: <namespace>/diagnostics).
        names = [namespace.rstrip("/") + "/" + base]
        if base == "clock":
            names = ["/clock"]
        elif base == "diagnostics":
            names.append("/diagnostics")
        for name in names:
            info = topics.get(name)
            if info is not None and info.type_name == type_name:
                return name
        return None
    found = [
        n for n, i in topics.items() if n.rsplit("/", 1)[-1] == base and i.type_name == type_name
    ]
    if len(found) > 1:
        raise ParameterError("namespace", None, f"one of the namespaces of {sorted(found)}")
    return found[0] if found else None


def _stamp_s(stamp: object) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def _row(values: np.ndarray, n: int, what: str) -> np.ndarray:
    """A field of length n, or NaN when left empty."""
    if len(values) == n:
        return values
    if len(values) == 0:
        return np.full(n, np.nan)
    raise InputError(f"{what} has {len(values)} values, expected {n}")


def reference_samples(
    messages: list[tuple[int, object]], n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every reference sample of the recorded windows, once, in time order.

    The one place that reads the layout of the ``reference`` messages: ``messages`` are
    ``(log time ns, JointTrajectory)`` with ``n`` joint names; point ``k`` of a message is the
    sample for ``header.stamp + time_from_start`` (a window, ``docs/model.md``), point 0 the
    sample of the state stamped ``header.stamp``. A time that several windows hold is taken
    from the first (the trajectory node never revises a sample).

    Returns
    -------
    log_ns, times_ns : ndarray of int, shape (K,)
        The log time of the message that brought each sample, and the time it is for (the
        stamp a state must have to be compared with it).
    rows : ndarray, shape (3, K, n)
        Position (rad), velocity (rad/s) and acceleration (rad/s^2); a field left empty is a
        row of NaN.

    Raises
    ------
    InputError
        If a field has neither ``n`` values nor none.
    """
    seen: dict[int, tuple[int, object]] = {}
    for log_ns, msg in messages:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for p in msg.points:
            t = stamp + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
            if t not in seen:
                seen[t] = (log_ns, p)
    times = np.array(sorted(seen), dtype=np.int64)
    log = np.array([seen[t][0] for t in times], dtype=np.int64)
    rows = np.empty((3, times.size, n))
    for j, name in enumerate(("positions", "velocities", "accelerations")):
        for i, t in enumerate(times):
            rows[j, i] = _row(getattr(seen[t][1], name), n, f"reference.{name}")
    return log, times, rows


def load_run(path: str | Path, namespace: str | None = None) -> RunData:
    """Load the closed-loop topics of a bag into numpy arrays.

    Parameters
    ----------
    path : str or Path
        The bag: an ``.mcap`` file or a rosbag2 folder.
    namespace : str, optional
        Namespace of the loop topics, e.g. ``/robot1``; by default each topic is the only one of
        the bag whose last name component is joint_states/reference/torque_command/diagnostics
        (with the right type). /clock is always global.

    Returns
    -------
    RunData

    Raises
    ------
    ParameterError
        If ``namespace`` is None and the bag holds a loop topic in several namespaces.
    InputError
        If the path is not a bag, or a message's arrays do not match its names (or joint
        names change during the run): the message names the file.
    """
    with BagReader(path) as bag:
        names = {
            base: _find_topic(bag.topics, base, type_name, namespace)
            for base, type_name in (
                ("joint_states", JOINT_STATE_TYPE),
                ("reference", REFERENCE_TYPE),
                ("torque_command", TORQUE_COMMAND_TYPE),
                ("diagnostics", DIAGNOSTICS_TYPE),
                ("clock", CLOCK_TYPE),
            )
        }
        by_topic: dict[str, list[tuple[int, object]]] = {n: [] for n in names.values() if n}
        start = None
        for m in bag.messages(list(by_topic)):
            by_topic[m.topic].append((m.log_time_ns, m.msg))
            start = m.log_time_ns if start is None else min(start, m.log_time_ns)
    try:
        return _run_data(by_topic, names, start or 0)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _run_data(
    by_topic: dict[str, list[tuple[int, object]]], names: dict[str, str | None], start_ns: int
) -> RunData:
    """The arrays of the loop topics' messages ``{topic: [(log_time_ns, msg), ...]}``."""
    run = RunData(start_time_ns=start_ns)

    def times(items: list[tuple[int, object]]) -> np.ndarray:
        return (np.array([t for t, _ in items], dtype=np.int64) - run.start_time_ns) * 1e-9

    js = by_topic.get(names["joint_states"] or "", [])
    if js:
        run.joint_names = list(js[0][1].name)
        n = len(run.joint_names)
        for t, msg in js:
            if list(msg.name) != run.joint_names:
                raise InputError(
                    f"joint_states names changed at log time {(t - run.start_time_ns) * 1e-9:.6f} "
                    f"s, from {run.joint_names} to {list(msg.name)}"
                )
        run.joint_states_time = times(js)
        run.joint_states_stamp = np.array([_stamp_s(m.header.stamp) for _, m in js])
        for attr in ("position", "velocity", "effort"):
            rows = [_row(getattr(m, attr), n, f"joint_states.{attr}") for _, m in js]
            setattr(run, attr, np.array(rows, dtype=float).reshape(len(js), n))

    ref = by_topic.get(names["reference"] or "", [])
    if ref:
        run.reference_joint_names = list(ref[0][1].joint_names)
        log_ns, stamp_ns, rows = reference_samples(ref, len(run.reference_joint_names))
        run.reference_time = (log_ns - run.start_time_ns) * 1e-9
        run.reference_stamp = stamp_ns * 1e-9
        run.reference_position, run.reference_velocity, run.reference_acceleration = rows

    tau = by_topic.get(names["torque_command"] or "", [])
    if tau:
        # Commands have no names: N is the longest command (an empty one is a row of NaN).
        n = max(len(m.data) for _, m in tau)
        run.torque_command_time = times(tau)
        rows = [_row(m.data, n, "torque_command.data") for _, m in tau]
        run.torque_command = np.array(rows, dtype=float).reshape(len(tau), n)

    clock = by_topic.get(names["clock"] or "", [])
    if clock:
        run.clock_time = times(clock)
        run.clock = np.array([_stamp_s(m.clock) for _, m in clock])

    diag = by_topic.get(names["diagnostics"] or "", [])
    # /diagnostics is shared by every arm of the domain: only the loop's namespace's statuses
    # are this run's (older bags recorded <namespace>/diagnostics, the arm's alone).
    shared = names["diagnostics"] == "/diagnostics"
    loop_namespace = (names["joint_states"] or "").rpartition("/")[0].lstrip("/")
    for t, (_, msg) in zip(times(diag), diag, strict=True):
        for status in msg.status:
            if shared and status_node(status.name)[0] != loop_namespace:
                continue
            run.diagnostics.append(
                DiagnosticRecord(
                    time=float(t),
                    stamp=_stamp_s(msg.header.stamp),
                    name=status.name,
                    level=int(status.level),
                    message=status.message,
                    hardware_id=status.hardware_id,
                    values={kv.key: kv.value for kv in status.values},
                )
            )
    return run
