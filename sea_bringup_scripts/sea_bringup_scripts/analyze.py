"""``sea analyze``: the metrics and figures of ``sea sim``, computed from recorded runs.

:func:`analyze_bag` is the one path from a bag to metrics; ``sea run`` uses it on the bag it
has just recorded. A recorded run is sampled on the plant's steps: sample ``k`` is the
joint_states message of step ``k`` (``header.stamp = t_k``), the reference message with the
same stamp, and the torque applied over ``[t_k, t_k+1]``, read from the motor efforts of the
state of step ``k + 1`` (the plant reports there the command it integrated with). In lockstep
this is exactly the ``u[k]`` of :func:`sea_bringup_scripts.simulation.simulate`; it is also
right in real time, where the plant holds the latest command and a torque_command message
has no stamp to pair it with its state.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sea_bringup_scripts.arm_names import DEFAULT_NAMES, ArmNames, arm_names
from sea_bringup_scripts.bag_reader import BagReader
from sea_bringup_scripts.bag_repair import REPAIR_METADATA_NAME
from sea_bringup_scripts.bag_writer import LIBRARY
from sea_bringup_scripts.errors import InputError
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.recording import METADATA_NAME
from sea_bringup_scripts.run_data import RunData, load_run
from sea_bringup_scripts.sim import CONTROLLER_LABELS, format_table
from sea_controller import NODE_NAMES
from sea_controller.loop_stats import KEY_CLIPPED_MAGNITUDE, KEY_CLIPPED_RATE
from sea_plant.validation import ParameterError, check_scalar

#: A stamp further than this fraction of a period from the plant's grid is reported off-grid.
OFF_GRID_TOLERANCE = 0.1


@dataclass
class BagTrace:
    """A recorded run on the plant's steps, the arrays :func:`plots.plot_joints` draws.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Stamp of each sample, s since the trajectory's start (step 0).
    q, qd : ndarray, shape (K, N)
        Link angles (rad) and velocities (rad/s), from joint_states.
    q_ref, qd_ref : ndarray, shape (K, N)
        Reference angles (rad) and velocities (rad/s) stamped ``t``.
    u : ndarray, shape (K, N)
        Motor torque applied from ``t[k]`` to the next step (N m).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    u: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Link tracking error ``q_d - q`` (rad), shape (K, N)."""
        return self.q_ref - self.q


@dataclass(frozen=True)
class StampGap:
    """Plant steps missing from the recorded joint_states.

    Attributes
    ----------
    start : float
        Time of the first missing step, s since step 0.
    missing : int
        Number of consecutive plant steps without a recorded state.
    """

    start: float
    missing: int


@dataclass
class PlantSteps:
    """The plant's step sequence as recorded: where each joint_states message falls.

    Attributes
    ----------
    origin : float
        Stamp of step 0, s: the trajectory's start (its first reference sample), else the
        first state.
    period : float
        Plant sample period, s, fitted to the stamps.
    step : ndarray of int, shape (M,)
        Step index of each joint_states message; negative before the trajectory's start (a
        real-time plant runs, braked, until the trajectory node gets its first state).
    head : int
        Steps from step 0 to the first recorded state: states the trajectory node got but the
        recorder did not, before it matched the plant's publisher (0 when it was in time).
    gaps : list of StampGap
        Holes in the recorded sequence of steps, from its first state to its last.
    repeated : int
        Messages whose step was already recorded (a state republished, as the lockstep plant
        does while it waits for its first command).
    off_grid : int
        Messages whose stamp is off the plant's grid ``origin + k period`` by more than
        :data:`OFF_GRID_TOLERANCE` of a period.
    """

    origin: float
    period: float
    step: np.ndarray
    head: int = 0
    gaps: list[StampGap] = field(default_factory=list)
    repeated: int = 0
    off_grid: int = 0

    @property
    def missing(self) -> int:
        """Plant steps missing in all gaps."""
        return sum(g.missing for g in self.gaps)


def plant_steps(stamps: np.ndarray, origin: float | None = None) -> PlantSteps:
    """Step index of each state from its stamp, and the gaps of the sequence.

    The plant stamps state ``k`` with ``t_0 + k dt`` (its sequence number is implicit in the
    stamp). Consecutive stamps are rounded to whole periods of the median spacing (robust to
    the float resolution of wall-clock stamps, about 0.2 us), then ``dt`` is fitted to all of
    them by least squares.

    Parameters
    ----------
    stamps : ndarray, shape (M,)
        ``header.stamp`` of the joint_states messages in recorded order, s; M >= 2.
    origin : float, optional
        Stamp of the first reference sample, s: step 0 (the first state by default).

    Returns
    -------
    PlantSteps
    """
    stamps = np.asarray(stamps, dtype=float)
    spacing = np.diff(stamps)
    positive = spacing[spacing > 0]
    if positive.size == 0:
        raise ValueError("joint_states: fewer than two distinct stamps, no plant period")
    nominal = float(np.median(positive))
    step = np.concatenate([[0], np.cumsum(np.rint(spacing / nominal))]).astype(np.int64)
    rel = stamps - stamps[0]
    period = float(np.dot(step, rel) / np.dot(step, step)) if step.any() else nominal
    off_grid = int(np.sum(np.abs(rel / period - step) > OFF_GRID_TOLERANCE))
    shift = 0 if origin is None else round((origin - stamps[0]) / period)
    step -= shift
    ordered = np.unique(step)
    holes = np.flatnonzero(np.diff(ordered) > 1)
    gaps = [
        StampGap(float((ordered[i] + 1) * period), int(ordered[i + 1] - ordered[i] - 1))
        for i in holes
    ]
    return PlantSteps(
        origin=stamps[0] + shift * period,
        period=period,
        step=step,
        head=max(0, int(ordered[0])),
        gaps=gaps,
        repeated=int(step.size - ordered.size),
        off_grid=off_grid,
    )


def trace_from_run(run: RunData, steps: PlantSteps, duration: float | None = None) -> BagTrace:
    """The samples of a recorded run: states with their reference and applied torque.

    Parameters
    ----------
    run : RunData
        Arrays of the bag (:func:`run_data.load_run`).
    steps : PlantSteps
        Step index of each state of ``run`` (:func:`plant_steps`).
    duration : float, optional
        Keep the samples up to this time after step 0, s (``sea sim``'s
        ``round(duration / dt) + 1`` samples); all by default.

    Returns
    -------
    BagTrace
        One sample per step that has a state, a reference with the same stamp and a next state
        (for its torque); a republished state counts once, its last copy.
    """
    n = len(run.joint_names) // 2
    last = {int(k): i for i, k in enumerate(steps.step)}  # step -> its last message
    ref_steps = np.rint((run.reference_stamp - steps.origin) / steps.period)
    ref_index = {int(k): i for i, k in enumerate(ref_steps)}
    max_step = np.inf if duration is None else round(duration / steps.period)
    samples = [
        (k, last[k], last[k + 1], ref_index[k])
        for k in sorted(last)
        if 0 <= k <= max_step and k + 1 in last and k in ref_index
    ]
    if not samples:
        raise ValueError("no joint_states sample with a matching reference and a next state")
    k, state, following, ref = (np.array(col) for col in zip(*samples, strict=True))
    return BagTrace(
        t=k * steps.period,
        q=run.position[state, :n],
        qd=run.velocity[state, :n],
        q_ref=run.reference_position[ref],
        qd_ref=run.reference_velocity[ref],
        u=run.effort[following, n:],
    )


@dataclass
class BagAnalysis:
    """What ``sea analyze`` reports about one bag.

    Attributes
    ----------
    path : Path
        The bag.
    mode : {"lockstep", "realtime"}
        ``lockstep`` when the bag holds ``/clock``.
    controller : str
        The run's controller kind (named by the bag's diagnostics, or given).
    trace : BagTrace
        The samples the metrics are computed on.
    metrics : dict
        :func:`metrics.run_metrics` of ``trace`` (per-joint lists).
    steps : PlantSteps
        The plant's recorded step sequence (period, gaps).
    joint_states_rate : float
        joint_states messages per second of log (receive) time, Hz; the log time is the
        recorder's clock, sim time in lockstep.
    message_counts : dict of str to int
        Messages per topic in the bag.
    recorder_counts : dict of str to dict
        The recorder's ``{"received": n, "written": m}`` per topic (empty if not recorded).
    clipped_commands : int or None
        Commands the controller clipped to its ``torque_limit`` or ``torque_rate_limit``
        (every motor, the counts of its last diagnostics); None if the bag has none.
    truncation : str
        The reader's line on a file cut off before its end ("" for a complete bag).
    library : str
        The writer of the bag (:attr:`bag_reader.BagReader.library`).
    repaired_from : str
        The truncated file ``sea bag repair`` made the bag from ("" if it did not).
    """

    path: Path
    mode: str
    controller: str
    trace: BagTrace
    metrics: dict[str, list[float]]
    steps: PlantSteps
    joint_states_rate: float
    message_counts: dict[str, int]
    recorder_counts: dict[str, dict[str, int]]
    clipped_commands: int | None = None
    truncation: str = ""
    library: str = ""
    repaired_from: str = ""

    @property
    def lost(self) -> dict[str, int]:
        """Messages the recorder received but did not write, per topic (non-zero only)."""
        return {
            t: c["received"] - c["written"]
            for t, c in self.recorder_counts.items()
            if c["received"] != c["written"]
        }

    def settings(self, case: str | None = None) -> dict[str, object]:
        """The run's settings as ``sea sim --json`` writes them, plus what the bag tells."""
        return {
            "controller": self.controller,
            "case": case or self.mode,
            "bag": str(self.path),
            "mode": self.mode,
            "duration_s": float(self.trace.t[-1]),
            "control_period_s": self.steps.period,
            "samples": int(self.trace.t.size),
            "plant_gaps": [{"start_s": g.start, "missing": g.missing} for g in self.steps.gaps],
            "unrecorded_start_steps": self.steps.head,
            "joint_states_rate_hz": self.joint_states_rate,
            "message_counts": self.message_counts,
            "recorder_counts": self.recorder_counts,
            "clipped_commands": self.clipped_commands,
        }


def controller_of(run: RunData) -> str | None:
    """The controller kind of the one controller node that published diagnostics, else None.

    A controller node names its diagnostic statuses after itself
    (:data:`sea_controller.NODE_NAMES`): ``<node>: loop``, ``<node>: inputs`` (namespaced:
    ``<namespace>/<node>: ...``; older bags: ``<node>``).
    """
    found = {
        kind
        for record in run.diagnostics
        for kind, node in NODE_NAMES.items()
        if record.node == node
    }
    return found.pop() if len(found) == 1 else None


def clipped_commands(run: RunData, controller: str) -> int | None:
    """Commands the controller clipped (magnitude and rate, every motor) by its last report."""
    reports = [r for r in run.diagnostics if r.node == NODE_NAMES[controller]]
    for record in reversed(reports):
        counts = [record.values.get(k) for k in (KEY_CLIPPED_MAGNITUDE, KEY_CLIPPED_RATE)]
        if None not in counts:
            return int(sum(sum(json.loads(c)) for c in counts))
    return None


#: ``sea run`` warns when a real-time run's max tracking error exceeds the lockstep (offline)
#: run's by more than this factor (issue 10: a real-time run should track as lockstep does).
ERROR_WARNING_FACTOR = 3.0
#: ... and when its max torque exceeds the lockstep run's by more than this factor (issue 10's
#: bound for a real-time run): a burst of late commands can cost torque and no error.
TORQUE_WARNING_FACTOR = 1.2


def realtime_warnings(analysis: BagAnalysis, lockstep: Mapping[str, Sequence[float]]) -> list[str]:
    """What a real-time run did that its lockstep twin would not: clipped, more error or torque.

    ``lockstep`` holds the per-joint ``max_abs_error`` (rad) and ``max_abs_torque`` (N m) of
    ``sea sim`` on the same experiment (:func:`~sea_bringup_scripts.metrics.run_metrics`):
    lockstep runs equal them.
    """
    warnings = []
    if analysis.clipped_commands:
        warnings.append(
            f"{analysis.clipped_commands} torque commands were clipped to the controller's "
            "torque_limit or torque_rate_limit"
        )
    for key, factor, what, unit in (
        ("max_abs_error", ERROR_WARNING_FACTOR, "max tracking error", "rad"),
        ("max_abs_torque", TORQUE_WARNING_FACTOR, "max torque", "N m"),
    ):
        value = np.asarray(analysis.metrics[key], dtype=float)
        twin = np.asarray(lockstep[key], dtype=float)
        if not np.all(value <= factor * twin):  # a NaN warns too
            warnings.append(
                f"{what} {np.array2string(value, precision=3)} {unit} exceeds {factor:g} x the "
                f"lockstep run's {np.array2string(twin, precision=3)} {unit}"
            )
    return warnings


def expected_names(run: RunData, arm: ArmNames = DEFAULT_NAMES) -> tuple[list[str], list[str]]:
    """The link and motor names a run of this arm carries: the given ones, or the defaults.

    Parameters
    ----------
    run : RunData
        The recorded arrays; N is the length of a list of ``arm`` if given, else the number
        of the reference's joints, else half the joint_states names.
    arm : ArmNames
        The arm's link joint names (its ``joint_names``) and motor names (``motor_names``);
        ``joint1..N`` and ``motor1..N`` for a list not given.

    Returns
    -------
    tuple of list of str
        The N link names (joint_states' first N and the reference's) and the N motor names
        (joint_states' last N).
    """
    n = arm.given_count
    if n is None:
        n = len(run.reference_joint_names) or len(run.joint_names) // 2
    return arm.joint_names(n), arm.motor_names(n)


def check_names(run: RunData, arm: ArmNames = DEFAULT_NAMES) -> None:
    """Refuse a run whose joint_states or reference names are not this arm's.

    The analysis reads the arrays by position (links first, then motors, as the plant
    publishes them): a bag of another arm or driver, or of this one in another order, would
    be analysed as the wrong joints.

    Raises
    ------
    InputError
        Naming the names found and the ones expected (see :func:`expected_names`).
    """
    links, motor_names = expected_names(run, arm)
    hint = "give the arm's names with --joint-names/--motor-names"
    if run.joint_names != links + motor_names:
        raise InputError(
            f"joint_states names {run.joint_names}, expected {links + motor_names} ({hint})"
        )
    if run.reference_joint_names != links:
        raise InputError(
            f"reference joint names {run.reference_joint_names}, expected {links} ({hint})"
        )


def analyze_bag(
    path: str | Path,
    duration: float | None = None,
    controller: str | None = None,
    names: ArmNames = DEFAULT_NAMES,
) -> BagAnalysis:
    """Metrics of a recorded closed-loop run, computed as ``sea sim`` computes them.

    Parameters
    ----------
    path : str or Path
        The bag of a run (``sea run``, the recorder node, ``ros2 bag record``): an ``.mcap``
        file or a rosbag2 folder.
    duration : float, optional
        Analyse the first ``duration`` seconds after step 0 (the trajectory's start), s, as
        ``sea sim --duration`` does; the whole recording by default.
    controller : str, optional
        The run's controller (a key of :data:`sea_controller.NODE_NAMES`); by default the one
        the bag's diagnostics name.
    names : ArmNames
        The arm's names, which the bag's joint_states and reference must carry (see
        :func:`check_names`); ``joint1..N``, ``motor1..N`` by default.

    Returns
    -------
    BagAnalysis

    Raises
    ------
    InputError
        If the path is not a bag, the bag holds no closed-loop samples (joint_states with
        matching references), or its names are not the arm's.
    ParameterError
        If ``controller`` is not given and the diagnostics name none (or both).
    """
    if duration is not None:
        duration = check_scalar("duration", duration, 0.0, None)
    if controller is not None and controller not in NODE_NAMES:
        raise ParameterError("controller", controller, " | ".join(NODE_NAMES))
    path = Path(path)
    with BagReader(path) as bag:
        message_counts = {name: info.message_count for name, info in bag.topics.items()}
        recorded = bag.metadata.get(METADATA_NAME, {})
        truncation, library = bag.truncation_note(), bag.library
        repaired_from = bag.metadata.get(REPAIR_METADATA_NAME, {}).get("source", "")
    run = load_run(path)
    if run.joint_states_stamp.size < 2 or run.reference_stamp.size == 0:
        raise InputError(
            f"{path}: no closed loop recorded (joint_states and reference needed; "
            f"{_counts_text(message_counts)})"
        )
    try:
        check_names(run, names)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    try:
        steps = plant_steps(run.joint_states_stamp, float(run.reference_stamp.min()))
        trace = trace_from_run(run, steps, duration)
    except ValueError as exc:  # their documented "no loop in these arrays"
        raise InputError(f"{path}: {exc}") from None
    controller = controller or controller_of(run)
    if controller is None:
        raise ParameterError(
            "controller", None, f"{' | '.join(NODE_NAMES)}: {path} names none, give it"
        )
    log_span = run.joint_states_time[-1] - run.joint_states_time[0]
    return BagAnalysis(
        path=path,
        mode="lockstep" if run.clock.size else "realtime",
        controller=controller,
        trace=trace,
        metrics=run_metrics(trace.error, trace.u),
        steps=steps,
        joint_states_rate=(run.joint_states_time.size - 1) / log_span if log_span > 0 else 0.0,
        message_counts=message_counts,
        recorder_counts={t: json.loads(c) for t, c in recorded.items()},
        clipped_commands=clipped_commands(run, controller),
        truncation=truncation,
        library=library,
        repaired_from=repaired_from,
    )


def _counts_text(message_counts: dict[str, int]) -> str:
    """``topic count, ...`` of a bag, or ``no messages``."""
    if not message_counts:
        return "no messages"
    return ", ".join(f"{t} {c}" for t, c in sorted(message_counts.items()))


def format_report(analysis: BagAnalysis, label: str = "") -> str:
    """Message counts, the plant's step sequence and the recorder's counts of one bag."""
    steps = analysis.steps
    clock = "sim" if analysis.mode == "lockstep" else "wall"
    lines = [
        f"bag{' ' + label if label else ''}: {analysis.path} "
        f"({CONTROLLER_LABELS[analysis.controller]}, {analysis.mode})",
        "  messages: " + _counts_text(analysis.message_counts),
        f"  joint_states: {steps.step.size} states, period {steps.period * 1e3:.6f} ms, "
        f"received at {analysis.joint_states_rate:.1f} per s of {clock} time",
    ]
    if steps.gaps:
        where = ", ".join(f"{g.missing} from t={g.start:.3f} s" for g in steps.gaps[:5])
        lines.append(
            f"  GAP: {steps.missing} plant steps missing in {len(steps.gaps)} gaps ({where})"
        )
    else:
        lines.append("  plant steps: no gap")
    if steps.head:
        lines.append(
            f"  START: the first {steps.head} plant steps after the trajectory's start were "
            "not recorded (the recorder matched the plant late)"
        )
    if steps.repeated or steps.off_grid:
        lines.append(f"  plant steps: {steps.repeated} repeated, {steps.off_grid} off the grid")
    if analysis.truncation:
        lines.append(f"  TRUNCATED: {analysis.truncation}")
    if analysis.recorder_counts:
        received = sum(c["received"] for c in analysis.recorder_counts.values())
        written = sum(c["written"] for c in analysis.recorder_counts.values())
        lost = ", ".join(f"{t} {n}" for t, n in analysis.lost.items())
        lines.append(
            f"  recorder: received {received}, written {written}"
            + (f", NOT WRITTEN: {lost}" if lost else "")
        )
    elif analysis.repaired_from:
        lines.append(
            f"  recorder: no counts in the bag (repaired from {analysis.repaired_from}, "
            "a truncated file: its recorder was killed?)"
        )
    elif analysis.library == LIBRARY and not analysis.truncation:
        lines.append("  recorder: no counts in the bag (written offline, not by the recorder)")
    elif analysis.library != LIBRARY:
        writer = analysis.library or "an unnamed writer"
        lines.append(f"  recorder: none of this suite's counts (written by {writer})")
    return "\n".join(lines)


def table_rows(analyses: list[BagAnalysis]) -> list[tuple[dict, dict]]:
    """Rows of :func:`sim.format_table`: case = mode, and the bag's letter when comparing."""
    letters = "AB" if len(analyses) > 1 else ""
    return [
        (a.settings(f"{a.mode} ({letters[i]})" if letters else None), a.metrics)
        for i, a in enumerate(analyses)
    ]


def print_analysis(analyses: list[BagAnalysis]) -> None:
    """Print each bag's report, then the metrics table of ``sea sim`` with a row per bag."""
    letters = "AB" if len(analyses) > 1 else ""
    for i, a in enumerate(analyses):
        print(format_report(a, letters[i] if letters else ""))
    print(format_table(table_rows(analyses)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea analyze``."""
    parser.add_argument("bag", help="recorded run: an .mcap file or a rosbag2 folder")
    parser.add_argument("bag2", nargs="?", help="a second run, compared side by side")
    parser.add_argument(
        "--duration", type=float, help="analyse the first S seconds of each run (default: all)"
    )
    parser.add_argument(
        "--controller",
        choices=sorted(NODE_NAMES),
        help="the runs' controller, if the bags' diagnostics do not name it",
    )
    parser.add_argument(
        "--joint-names",
        help="the arm's link joint names, comma-separated, as its joint_states and reference "
        "carry them (default joint1..N)",
    )
    parser.add_argument(
        "--motor-names",
        help="the arm's motor names, comma-separated (default motor1..N)",
    )
    parser.add_argument("--json", help="write settings and metrics to this JSON file")
    parser.add_argument("--plot", help="write the figures to PNG files named after this path")


def main(args: argparse.Namespace) -> int:
    """Run ``sea analyze``; returns the exit code."""
    paths = [p for p in (args.bag, args.bag2) if p is not None]
    names = arm_names(args.joint_names, args.motor_names)
    analyses = [analyze_bag(p, args.duration, args.controller, names) for p in paths]
    print_analysis(analyses)
    rows = table_rows(analyses)
    if args.json:
        payload = [{"settings": s, **m} for s, m in rows]
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload if args.bag2 else payload[0], indent=2))
    if args.plot:
        from sea_bringup_scripts.plots import plot_joints

        group = {
            f"{CONTROLLER_LABELS[s['controller']]} {s['case']}": a.trace
            for a, (s, _) in zip(analyses, rows, strict=True)
        }
        for path in plot_joints(group, args.plot, title=" vs ".join(group)):
            print(f"figure: {path}")
    return 0
