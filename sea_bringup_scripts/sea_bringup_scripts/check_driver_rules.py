"""The rules of ``sea check-driver``: the driver contract's numbers and a verdict per check.

The rclpy-free part of the check (``docs/driver_interface.md``): the contract's numbers, the
samples the probe recorded (:mod:`sea_bringup_scripts.check_driver_probe`, the ROS side) and
the verdict of each check on them, so that the rules are tested without ROS. The command
line is :mod:`sea_bringup_scripts.check_driver`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sea_bringup_scripts.arm_names import DEFAULT_NAMES, ArmNames

#: The contract's publish rate of joint_states, Hz, and its tolerance on the median period of
#: the stamps (relative).
RATE_HZ = 1000.0
RATE_TOLERANCE = 0.05
#: Tolerance (relative) on the rate the checker receives, states per second of its own clock:
#: looser than the stamps' because it includes the transport's jitter on a loaded machine;
#: it catches a driver whose stamps say 1 kHz while it publishes slower.
RECEIVE_RATE_TOLERANCE = 0.2
#: Largest median (arrival - stamp) of the states, s: the stamps are on the ROS clock (the
#: system clock of the same host) and recent.
STAMP_LAG_MAX_S = 0.5
#: Motor effort equals a torque within this, N m.
TORQUE_TOLERANCE_NM = 1e-6
#: The watchdog's torque is safe within ``command_timeout`` plus this of the last command sent,
#: s: the contract gives the driver one period and a ramp of at most 10 ms; the rest covers the
#: command's transport on a loaded machine.
WATCHDOG_MARGIN_S = 0.1
#: Largest ``command_timeout`` the contract allows, s; the default when the driver declares none.
COMMAND_TIMEOUT_MAX_S = 0.1
#: Share of the states, while a command is being sent, whose motor effort must equal it; the
#: others may show the safe torque (:func:`check_follows`): on a loaded machine (load 4 on 2
#: cores) the checker's own commands came late enough for a 20 ms watchdog to trip in up to
#: half of the states of a window.
FOLLOW_FRACTION = 0.25
#: A state stamped this long after a command started or a transition returned shows its
#: effect, s (transport and one period).
SETTLE_S = 0.05

#: The checks, in the order run, with what each verifies (the table's rows).
CHECKS = {
    "node_appears": "the lifecycle services of the node appear",
    "starts_unconfigured": "with autostart:=false the node waits in 'unconfigured'",
    "configure": "configure -> inactive",
    "activate": "activate -> active, joint_states published",
    "joint_names": "names joint1..N and motor1..N (or --joint-names, --motor-names), each once",
    "joint_values": "position, velocity, effort: one finite value per name",
    "rate": f"stamps {RATE_HZ:g} Hz (median period within {RATE_TOLERANCE:.0%})",
    "stamps": "stamps strictly increasing, on the ROS clock",
    "follows_command": "motor effort equals the torque command",
    "rejects_bad_commands": "NaN and wrong-size commands: effort stays finite and safe, node up",
    "watchdog": f"safe torque within command_timeout + {WATCHDOG_MARGIN_S:g} s of the last command",
    "single_commander": "a second torque_command publisher: safe torque and diagnostics ERROR "
    "until one remains, then the command again",
    "joint_limits": "a link beyond its trip range (narrowed at run time): zero torque and ERROR, "
    "latched until re-activated",
    "deactivate_zero_torque": "deactivate -> inactive: zero motor effort, states go on",
    "shutdown": "cleanup, shutdown, process exits 0",
}


@dataclass(frozen=True)
class Sample:
    """One joint_states message as the checker received it.

    Attributes
    ----------
    arrival_ns : int
        System clock (``time.time_ns``) at its arrival, ns.
    stamp_ns : int
        ``header.stamp``, ns.
    name : tuple of str
    position, velocity, effort : tuple of float
        rad, rad/s, N m (joint spring torque, motor torque).
    """

    arrival_ns: int
    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


@dataclass(frozen=True)
class Verdict:
    """The outcome of one check: its name, passed or not, and why (or what was measured)."""

    name: str
    passed: bool
    reason: str = ""


def expected_names(n: int, arm: ArmNames = DEFAULT_NAMES) -> list[str]:
    """The names (and the plant's order) of joint_states: ``joint1..jointN, motor1..motorN``."""
    return arm.expected(n)


def joint_count(names: Sequence[str], arm: ArmNames = DEFAULT_NAMES) -> int:
    """N: the number of joints (:meth:`ArmNames.count`)."""
    return arm.count(names)


def names_error(names: Sequence[str], arm: ArmNames = DEFAULT_NAMES) -> str | None:
    """Why a joint_states name list breaks the contract, or None."""
    if len(set(names)) != len(names):
        return f"names {list(names)}: duplicates"
    n = joint_count(names, arm)
    missing = [w for w in expected_names(n, arm) if w not in names]
    if n == 0:
        return f"names {list(names)}: no joint1..jointN"
    if missing:
        return f"names {list(names)}: missing {missing}"
    return None


def check_names(samples: Sequence[Sample], arm: ArmNames = DEFAULT_NAMES) -> Verdict:
    """Every state names each joint and motor once (``arm``), the same list throughout."""
    if not samples:
        return Verdict("joint_names", False, "no joint_states received")
    for s in samples:
        reason = names_error(s.name, arm)
        if reason is not None:
            return Verdict("joint_names", False, reason)
        if s.name != samples[0].name:
            return Verdict("joint_names", False, f"names changed: {samples[0].name} -> {s.name}")
    return Verdict(
        "joint_names", True, f"N = {joint_count(samples[0].name, arm)}: {samples[0].name}"
    )


def check_values(samples: Sequence[Sample]) -> Verdict:
    """Position, velocity and effort have one finite value per name in every state."""
    if not samples:
        return Verdict("joint_values", False, "no joint_states received")
    for s in samples:
        for field in ("position", "velocity", "effort"):
            values = np.asarray(getattr(s, field), dtype=float)
            if values.size != len(s.name):
                return Verdict(
                    "joint_values",
                    False,
                    f"{field} has {values.size} values for {len(s.name)} names "
                    f"(stamp {s.stamp_ns} ns)",
                )
            if not np.isfinite(values).all():
                return Verdict(
                    "joint_values",
                    False,
                    f"non-finite {field} {values.tolist()} (stamp {s.stamp_ns} ns)",
                )
    return Verdict("joint_values", True, f"{len(samples)} states")


def motor_effort(sample: Sample, n: int, arm: ArmNames = DEFAULT_NAMES) -> np.ndarray:
    """The motor torques of a state, N m (by ``arm``'s motor names), NaN where missing or short."""
    out = np.full(n, np.nan)
    for i, name in enumerate(arm.motor_names(n)):
        if name in sample.name:
            k = sample.name.index(name)
            if k < len(sample.effort):
                out[i] = sample.effort[k]
    return out


def between(samples: Sequence[Sample], start_ns: int, end_ns: int) -> list[Sample]:
    """The samples stamped in ``[start_ns, end_ns]``."""
    return [s for s in samples if start_ns <= s.stamp_ns <= end_ns]


def check_rate(samples: Sequence[Sample]) -> Verdict:
    """Median stamp period within :data:`RATE_TOLERANCE` of 1/:data:`RATE_HZ`; received rate.

    ``samples``: the states of a window in which the checker kept receiving.
    """
    if len(samples) < 3:
        return Verdict("rate", False, f"{len(samples)} states in the window")
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    arrivals = np.array([s.arrival_ns for s in samples], dtype=np.int64)
    median = float(np.median(np.diff(stamps))) * 1e-9
    stamp_rate = 1.0 / median if median > 0 else float("inf")
    span = (arrivals[-1] - arrivals[0]) * 1e-9
    received = (len(samples) - 1) / span if span > 0 else float("inf")
    measured = f"stamps {stamp_rate:.1f} Hz (median period), received {received:.1f} states/s"
    if abs(median * RATE_HZ - 1.0) > RATE_TOLERANCE:
        return Verdict("rate", False, f"{measured}: expected {RATE_HZ:g} Hz")
    if abs(received / RATE_HZ - 1.0) > RECEIVE_RATE_TOLERANCE:
        return Verdict(
            "rate", False, f"{measured}: expected {RATE_HZ:g} within {RECEIVE_RATE_TOLERANCE:.0%}"
        )
    return Verdict("rate", True, measured)


def check_stamps(samples: Sequence[Sample]) -> Verdict:
    """Stamps strictly increasing; median (arrival - stamp) in [0, :data:`STAMP_LAG_MAX_S`]."""
    if len(samples) < 2:
        return Verdict("stamps", False, f"{len(samples)} states")
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    steps = np.diff(stamps)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        return Verdict(
            "stamps", False, f"stamp {stamps[k + 1]} ns after {stamps[k]} ns: not increasing"
        )
    lag = float(np.median([s.arrival_ns - s.stamp_ns for s in samples])) * 1e-9
    # A stamp a little ahead of the arrival: two clocks read in two processes; 10 ms of slack.
    if not -0.01 <= lag <= STAMP_LAG_MAX_S:
        return Verdict(
            "stamps",
            False,
            f"median arrival - stamp {lag:.3f} s: stamps not on this host's ROS clock "
            f"(allowed 0 to {STAMP_LAG_MAX_S:g} s)",
        )
    return Verdict("stamps", True, f"median arrival - stamp {lag * 1e3:.2f} ms")


def check_follows(
    samples: Sequence[Sample],
    command: np.ndarray,
    safe: np.ndarray,
    arm: ArmNames = DEFAULT_NAMES,
) -> Verdict:
    """The states show ``command`` (N m) as motor effort, or at times the safe torque.

    At least :data:`FOLLOW_FRACTION` of them equal ``command``; every one lies between it and
    ``safe`` (the driver's watchdog may trip when the probe's own commands come late on a
    loaded machine; anything else is not following).
    """
    if not samples:
        return Verdict("follows_command", False, "no joint_states while commanding")
    efforts = np.array([motor_effort(s, command.size, arm) for s in samples])
    hits = np.all(np.abs(efforts - command) <= TORQUE_TOLERANCE_NM, axis=1)
    share = float(hits.mean())
    lo = np.minimum(command, safe) - TORQUE_TOLERANCE_NM
    hi = np.maximum(command, safe) + TORQUE_TOLERANCE_NM
    outside = ~np.all((lo <= efforts) & (efforts <= hi), axis=1)  # NaN is outside too
    if share < FOLLOW_FRACTION or outside.any():
        shown = efforts[np.argmax(outside)] if outside.any() else np.median(efforts, axis=0)
        return Verdict(
            "follows_command",
            False,
            f"motor effort {shown.tolist()} N m for the command {command.tolist()} N m "
            f"(safe torque {safe.tolist()}): equal in {share:.0%} of {len(samples)} states",
        )
    return Verdict("follows_command", True, f"equal in {share:.0%} of {len(samples)} states")


def check_safe(
    name: str,
    samples: Sequence[Sample],
    safe: np.ndarray,
    what: str,
    after: str,
    arm: ArmNames = DEFAULT_NAMES,
) -> Verdict:
    """Every state shows ``safe`` (N m) as motor effort; there is at least one state."""
    if not samples:
        return Verdict(name, False, f"no joint_states {after}")
    for s in samples:
        effort = motor_effort(s, safe.size, arm)
        if not np.all(np.abs(effort - safe) <= TORQUE_TOLERANCE_NM):
            return Verdict(
                name,
                False,
                f"motor effort {effort.tolist()} N m {after} (stamp {s.stamp_ns} ns), "
                f"expected {what} {safe.tolist()} N m",
            )
    return Verdict(name, True, f"{what} in {len(samples)} states {after}")


def check_bad_commands(
    samples: Sequence[Sample],
    command: np.ndarray,
    safe: np.ndarray,
    alive: bool,
    arm: ArmNames = DEFAULT_NAMES,
) -> Verdict:
    """While bad commands come: effort finite, between the last valid command and ``safe``."""
    name = "rejects_bad_commands"
    if not alive:
        return Verdict(name, False, "the driver process exited on bad commands")
    if not samples:
        return Verdict(name, False, "no joint_states while bad commands were sent")
    lo = np.minimum(command, safe) - TORQUE_TOLERANCE_NM
    hi = np.maximum(command, safe) + TORQUE_TOLERANCE_NM
    for s in samples:
        effort = motor_effort(s, command.size, arm)
        if not (np.isfinite(effort).all() and np.all((lo <= effort) & (effort <= hi))):
            return Verdict(
                name,
                False,
                f"motor effort {effort.tolist()} N m after NaN / wrong-size commands (stamp "
                f"{s.stamp_ns} ns), expected between the last valid command "
                f"{command.tolist()} and the safe torque {safe.tolist()}",
            )
    return Verdict(name, True, f"{len(samples)} states finite and safe")


def check_single_commander(
    samples: Sequence[Sample],
    safe: np.ndarray,
    reached_safe: bool,
    error_reported: bool,
    recovered: bool,
) -> Verdict:
    """Two commanders: from the first state at ``safe`` on, every state safe; ERROR; recovery.

    ``samples``: the states from the first that showed the safe torque (none if it was never
    shown) until the second commander left; ``reached_safe``: whether one showed it within the
    wait; ``error_reported``: whether a diagnostics status at level ERROR came meanwhile;
    ``recovered``: whether the command was applied again once one commander remained.
    """
    name = "single_commander"
    if not reached_safe:
        return Verdict(
            name,
            False,
            f"no state showed the safe torque {safe.tolist()} N m while two commanders "
            "publish on torque_command",
        )
    verdict = check_safe(name, samples, safe, "the safe torque", "while two commanders publish")
    if not verdict.passed:
        return verdict
    if not error_reported:
        return Verdict(name, False, "no diagnostics status at level ERROR with two commanders")
    if not recovered:
        return Verdict(name, False, "the command was not applied again once one commander remained")
    return Verdict(name, True, f"{verdict.reason}, ERROR reported, command applied again after")


#: The driver's joint trip parameters the checker narrows (docs/driver_interface.md, L8).
LIMIT_PARAMETERS = ("joint_position_min", "joint_position_max", "joint_position_margin")


def trip_window(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
) -> tuple[list[float], list[float]]:
    """Joint limits that leave link 1 (at ``q[0]`` rad) well outside, the others as they are.

    Link 1's bound on its roomier side moves half-way from the link to the far limit, so that
    the link is outside without moving and cannot get back in while the checker looks (a
    hanging arm swings a tenth of a radian under the checker's commands); with the margin 0
    this range lies within ``[q_min, q_max]``.
    """
    lo, hi = q_min.astype(float).copy(), q_max.astype(float).copy()
    if hi[0] - q[0] >= q[0] - lo[0]:
        lo[0] = 0.5 * (q[0] + hi[0])
    else:
        hi[0] = 0.5 * (q[0] + lo[0])
    return lo.tolist(), hi.tolist()


def check_joint_limits(
    setup_error: str | None,
    tripped: Sequence[Sample],
    reached_zero: bool,
    error_reported: bool,
    latched: Sequence[Sample],
    recovered: bool,
) -> Verdict:
    """The trip: zero torque from the first zero state on, ERROR, latched, cleared by activation.

    ``setup_error``: why the range could not be narrowed (or None); ``tripped``: the states
    from the first at zero torque on while narrowed; ``latched``: the states after the start's
    range was set back, before the re-activation; ``recovered``: whether the command was
    applied again after deactivate and activate.
    """
    name = "joint_limits"
    if setup_error is not None:
        return Verdict(name, False, setup_error)
    if not reached_zero:
        return Verdict(name, False, "no state showed zero torque with link 1 outside its range")
    zero = (
        np.zeros(motor_effort(tripped[0], joint_count(tripped[0].name)).size) if tripped else None
    )
    if zero is None:
        return Verdict(name, False, "no joint_states after the trip")
    verdict = check_safe(name, tripped, zero, "zero torque", "with link 1 outside its range")
    if not verdict.passed:
        return verdict
    if not error_reported:
        return Verdict(name, False, "no diagnostics status at level ERROR after the trip")
    verdict = check_safe(name, latched, zero, "zero torque", "after the range was set back")
    if not verdict.passed:
        return Verdict(name, False, f"not latched: {verdict.reason}")
    if not recovered:
        return Verdict(name, False, "the command was not applied again after deactivate, activate")
    return Verdict(
        name,
        True,
        f"zero torque in {len(tripped)} states, ERROR, latched in {len(latched)} states, "
        "cleared by re-activation",
    )


def not_run(name: str, cause: str) -> Verdict:
    """A check that could not run because an earlier step failed."""
    return Verdict(name, False, f"not run: {cause}")


def all_verdicts(verdicts: Sequence[Verdict], cause: str) -> list[Verdict]:
    """``verdicts`` completed in :data:`CHECKS` order, the missing ones failed as not run."""
    done = {v.name: v for v in verdicts}
    return [done.get(name) or not_run(name, cause) for name in CHECKS]


def table(verdicts: Sequence[Verdict]) -> str:
    """The verdicts as a text table: check, PASS/FAIL, reason or measurement."""
    width = max(len(v.name) for v in verdicts)
    lines = [f"{'check':<{width}}  result  details", f"{'-' * width}  ------  -------"]
    for v in verdicts:
        lines.append(f"{v.name:<{width}}  {'PASS' if v.passed else 'FAIL':<6}  {v.reason}")
    passed = sum(v.passed for v in verdicts)
    lines.append(f"{passed} of {len(verdicts)} checks passed")
    return "\n".join(lines)


def write_json(path: str | Path, verdicts: Sequence[Verdict], command: Sequence[str]) -> None:
    """``{"command": [...], "passed": bool, "checks": [{name, passed, reason}, ...]}``."""
    Path(path).write_text(
        json.dumps(
            {
                "command": list(command),
                "passed": all(v.passed for v in verdicts),
                "checks": [asdict(v) for v in verdicts],
            },
            indent=2,
        )
    )
