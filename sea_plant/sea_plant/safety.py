"""Safety core of the suite: torque limits, watchdogs, input checks (numpy only, no rclpy).

The plant and controller nodes call these classes from their callbacks (see
``docs/safety.md``); everything here is plain state plus arithmetic, so it is tested without
ROS and costs a few microseconds per sample.

- :class:`TorqueLimiter`: per-motor torque magnitude and rate limits, with per-motor counts of
  the clipped samples.
- :class:`CommandWatchdog`: the plant's fallback to a safe torque when no valid command came
  for ``timeout``, with logged transitions.
- :class:`TorqueGate`: the whole path of a torque command to the motors (checks, brake,
  watchdog, limits, lifecycle state, interlocks), shared by the plant node and the driver
  skeleton.
- :class:`CommanderCheck`: more than one commander on ``torque_command`` is a fault.
- :func:`stall_periods`: how many periods a real-time loop that fell behind skips.
- :class:`StateWatchdog`: the controller's detection of a silent plant, and its filter of stale
  or out-of-order state stamps.
- :func:`validate_command`, :func:`validate_state`: why an input array is unusable, or None.
- :class:`JointRange`: the configured joint position range, and why a reference is outside it.
- :class:`JointLimits`: the actuator's trip range (the joint range plus a margin), narrowed
  at run time only.

Times given to the watchdogs are integer nanoseconds (ROS time or a monotonic clock, one clock
per watchdog); time constants are seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from sea_plant.faults import CommandFaults
from sea_plant.validation import ParameterError, check_scalar, check_vector

#: Default ``command_timeout`` of the plant's watchdog, s (issue 5: 20 ms).
DEFAULT_COMMAND_TIMEOUT_S = 0.02
#: Watchdog transition kinds, as recorded in :class:`WatchdogEvent`.
TRIPPED = "tripped"
RECOVERED = "recovered"
#: Default joint position range, rad: [-pi, pi] on every joint, one turn centred on q = 0.
#: The paper's arm has no stated joint limits; its motion (0 to [2.4, 2.6] rad, section 4)
#: stays within it with 0.5 rad to spare, and a reference beyond half a turn from the
#: zero is for this planar arm a runaway or wrapped angle, not a motion to follow. A real
#: arm's end stops set it.
DEFAULT_JOINT_POSITION_LIMIT = math.pi
#: Default ``joint_position_margin`` of the plant and driver, rad: how far beyond the joint
#: range (where the controller already refuses references) a link may go before the actuator
#: trips. Half a radian holds the paper's DSC-BC tracking error (below 1e-4 rad) with room for
#: any controller that tracks at all, and trips a runaway (8.7 and 31 rad were measured) at
#: 3.64 rad, within a turn of the zero.
#: Default torque limits of the plant, the driver and the controllers (parameters
#: ``torque_limit``, N m, and ``torque_rate_limit``, N m/s): one value for every place.
DEFAULT_TORQUE_LIMIT = 20.0
DEFAULT_TORQUE_RATE_LIMIT = 5000.0
DEFAULT_JOINT_POSITION_MARGIN = 0.5


def array_error(values: Sequence[float] | np.ndarray, size: int, what: str) -> str | None:
    """Why ``values`` is not ``size`` finite numbers, or None when it is.

    Parameters
    ----------
    values : sequence of float or ndarray
        The array to check (e.g. a message field).
    size : int
        Required number of values.
    what : str
        Name of the array in the reason, e.g. ``"torque_command"``.

    Returns
    -------
    str or None
        A reason such as ``"torque_command has 3 values, expected 2"``; None if usable.
    """
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return f"{what} is not an array of numbers"
    if arr.ndim != 1:
        return f"{what} has shape {arr.shape}, expected ({size},)"
    if arr.size != size:
        return f"{what} has {arr.size} values, expected {size}"
    # A finite sum means finite values (one reduction, where np.isfinite costs two calls); an
    # infinite or NaN sum, or one that overflowed, is checked value by value. Python's sum of
    # the list: numpy's warns at inf - inf, and these arrays have a few values.
    if not math.isfinite(sum(arr.tolist())) and not np.isfinite(arr).all():
        bad = [i for i in range(size) if not np.isfinite(arr[i])]
        return f"{what} has non-finite values at {bad}: {arr.tolist()}"
    return None


def validate_command(u: Sequence[float] | np.ndarray, n: int) -> str | None:
    """Why a torque command is unusable (N finite motor torques, N m), or None.

    The check of the plant on each ``torque_command`` and of the controller on each torque it
    computed before publishing it (a non-finite torque is never forwarded).
    """
    return array_error(u, n, "torque_command")


def validate_state(
    position: Sequence[float] | np.ndarray,
    velocity: Sequence[float] | np.ndarray,
    size: int,
) -> str | None:
    """Why the arrays of a joint_states message are unusable, or None.

    Parameters
    ----------
    position, velocity : sequence of float or ndarray
        ``JointState.position`` (rad) and ``.velocity`` (rad/s).
    size : int
        Number of names of the message: each array must have one finite value per name.
    """
    return array_error(position, size, "position") or array_error(velocity, size, "velocity")


class JointRange:
    """Per-joint position range ``[q_min_i, q_max_i]`` (rad) of references and targets.

    Parameters
    ----------
    q_min, q_max : sequence of float
        Finite bounds (rad), one per joint or one for every joint, ``q_min_i < q_max_i``;
        checked as the parameters ``joint_position_min`` and ``joint_position_max`` (a bad one
        raises :class:`~sea_plant.validation.ParameterError` naming ``joint_position_max[i]``).
    n : int
        Number of joints.
    """

    def __init__(self, q_min: Sequence[float], q_max: Sequence[float], n: int) -> None:
        self.q_min = _per_joint("joint_position_min", q_min, n)
        self.q_max = _per_joint("joint_position_max", q_max, n)
        for i in range(n):
            check_scalar(f"joint_position_max[{i}]", self.q_max[i], self.q_min[i], lo_open=True)

    def error(self, q: Sequence[float] | np.ndarray, what: str = "position") -> str | None:
        """Why positions ``q`` (rad, finite) are outside the range, or None.

        ``q`` is one position per joint, or rows of them (shape (W, N), e.g. the points of a
        reference window, checked in one call): the reason names the first row outside.
        """
        q = np.asarray(q, dtype=float)
        beyond = (q < self.q_min) | (q > self.q_max)
        if not beyond.any():
            return None
        if beyond.ndim == 2:
            row = int(np.argmax(beyond.any(axis=1)))
            q, beyond = q[row], beyond[row]
        outside = np.flatnonzero(beyond)
        return "; ".join(
            f"{what} {q[i]:g} rad of joint{i + 1} outside [{self.q_min[i]:g}, "
            f"{self.q_max[i]:g}] (joint_position_min/max)"
            for i in outside
        )

    def check(self, name: str, q: Sequence[float] | np.ndarray) -> None:
        """Raise :class:`~sea_plant.validation.ParameterError` naming ``name[i]`` if outside."""
        for i, value in enumerate(np.asarray(q, dtype=float)):
            check_scalar(f"{name}[{i}]", value, self.q_min[i], self.q_max[i])


class JointLimits:
    """The actuator's joint trip: a link beyond ``[q_min_i - margin, q_max_i + margin]`` (rad).

    Parameters
    ----------
    q_min, q_max : sequence of float
        ``joint_position_min`` / ``joint_position_max``, rad, one for every joint or one per
        joint (checked as :class:`JointRange`).
    margin : float
        ``joint_position_margin``, rad, in [0, inf).
    n : int
        Number of joints.
    """

    def __init__(
        self, q_min: Sequence[float], q_max: Sequence[float], margin: float, n: int
    ) -> None:
        self.range = JointRange(q_min, q_max, n)
        self.margin = check_scalar("joint_position_margin", margin, 0.0, None)
        self.lower = self.range.q_min - self.margin
        self.upper = self.range.q_max + self.margin
        self._lower, self._upper = self.lower.tolist(), self.upper.tolist()

    def error(self, q: Sequence[float] | np.ndarray) -> str | None:
        """Why link angles ``q`` (rad, one per joint) trip the actuator, or None.

        A non-finite angle trips too (it is outside every range). About 2 us for two joints
        inside (the check of every plant step): Python floats, not numpy, on so few values.
        """
        values = q.tolist() if isinstance(q, np.ndarray) else list(q)
        if all(a <= v <= b for a, v, b in zip(self._lower, values, self._upper, strict=True)):
            return None
        q = np.asarray(q, dtype=float)
        outside = np.flatnonzero(~((q >= self.lower) & (q <= self.upper)))
        if outside.size == 0:
            return None
        return "; ".join(
            f"joint{i + 1} at {q[i]:.6g} rad, beyond [{self.lower[i]:.6g}, {self.upper[i]:.6g}] "
            f"(joint_position_min/max {self.range.q_min[i]:g}/{self.range.q_max[i]:g} "
            f"and joint_position_margin {self.margin:g})"
            for i in outside
        )

    def narrowed(
        self, values: dict[str, object], current: JointLimits | None = None
    ) -> JointLimits:
        """``current`` (default: these) with some of the three parameters changed, within these.

        These limits are the ones set at start; at run time the trip range can only be
        narrowed within them (a test window, a tighter work cell), and widened back to them.

        Parameters
        ----------
        values : dict
            New values by parameter name (``joint_position_min``, ``joint_position_max``,
            ``joint_position_margin``; the others are kept from ``current``).
        current : JointLimits, optional
            The limits in force.

        Raises
        ------
        ParameterError
            A new value is invalid, or the trip range would leave these limits' on some joint
            (wider needs a restart with the new values).
        """
        current = current or self
        new = JointLimits(
            values.get("joint_position_min", current.range.q_min.tolist()),
            values.get("joint_position_max", current.range.q_max.tolist()),
            values.get("joint_position_margin", current.margin),
            self.range.q_min.size,
        )
        for name, beyond, bounds in (
            ("joint_position_min", new.lower < self.lower, self.lower),
            ("joint_position_max", new.upper > self.upper, self.upper),
        ):
            if beyond.any():
                i = int(np.argmax(beyond))
                shown = name if name in values else "joint_position_margin"
                raise ParameterError(
                    shown,
                    values[shown],
                    f"at run time a trip range within the one set at start: joint{i + 1} "
                    f"{'above' if name.endswith('min') else 'below'} {bounds[i]:.6g} rad "
                    "(limit and margin)",
                )
        return new


def _per_joint(name: str, values: Sequence[float], n: int) -> np.ndarray:
    """``values`` (one for every joint, or one per joint) as n finite values."""
    return check_vector(name, list(values) * n if len(values) == 1 else values, n)


def _per_motor(name: str, value: float | Sequence[float], n: int) -> np.ndarray:
    """``value`` (a scalar for every motor, or one per motor) as n values in (0, inf)."""
    values = [value] * n if np.ndim(value) == 0 else value
    return check_vector(name, values, n, 0.0, None, lo_open=True)


class TorqueLimiter:
    """Per-motor torque magnitude and rate limits, counting what they clip.

    ``apply`` returns ``u_k = clip(v, u_{k-1} - R h, u_{k-1} + R h)`` with ``v = clip(u, -L, L)``
    element-wise, so ``|u_k| <= L`` and ``|u_k - u_{k-1}| <= R h`` always hold (``u_{k-1}``
    itself is within ``[-L, L]``, so is the clipped rate step).

    Parameters
    ----------
    limit : float or sequence of float
        ``L``, largest torque magnitude per motor, N m, each in (0, inf).
    rate_limit : float or sequence of float
        ``R``, largest torque rate per motor, N m/s, each in (0, inf).
    dt : float
        Nominal time between two samples, s, in (0, inf): the ``h`` of :meth:`apply` by default.
    n : int, optional
        Number of motors; needed only when both limits are scalars (default: their length).

    Attributes
    ----------
    clipped_magnitude : ndarray of int, shape (n,)
        Samples per motor whose magnitude was limited.
    clipped_rate : ndarray of int, shape (n,)
        Samples per motor whose change was limited (after the magnitude limit).
    samples : int
        Samples applied.

    Notes
    -----
    Until the first sample (or after ``reset(None)``) there is no previous torque: the first
    sample is magnitude-limited only. ``reset(u0)`` makes ``u0`` the previous torque (e.g. the
    zero torque a plant applies before the first command), so that the first command is also
    rate-limited from it.
    """

    def __init__(
        self,
        limit: float | Sequence[float],
        rate_limit: float | Sequence[float],
        dt: float,
        *,
        n: int | None = None,
    ) -> None:
        sizes = [np.size(v) for v in (limit, rate_limit) if np.ndim(v) > 0]
        if n is None:
            n = sizes[0] if sizes else 1
        self.n = int(check_scalar("n", n, 1, None))
        self.limit = _per_motor("torque_limit", limit, self.n)
        self.rate_limit = _per_motor("torque_rate_limit", rate_limit, self.n)
        self.dt = check_scalar("dt", dt, 0.0, None, lo_open=True)
        # Per motor as Python floats: a step limits n numbers, where numpy's per-call cost on
        # arrays of n ~ 2 made the limits the dearest piece of the controller's callback
        # (18 us in the loop, in-process; this way 7).
        self._bounds = list(zip(self.limit.tolist(), self.rate_limit.tolist(), strict=True))
        self.clipped_magnitude = np.zeros(self.n, dtype=np.int64)
        self.clipped_rate = np.zeros(self.n, dtype=np.int64)
        self.samples = 0
        self._previous: list[float] | None = None

    def reset(self, u: Sequence[float] | np.ndarray | None = None) -> None:
        """Set the previous torque (N m, magnitude-limited first), or forget it with None.

        The counters are kept: they count since construction.
        """
        if u is None:
            self._previous = None
            return
        reason = validate_command(u, self.n)
        if reason is not None:
            raise ParameterError("u", u, f"{self.n} finite torques (N m)")
        self._previous = np.clip(np.asarray(u, dtype=float), -self.limit, self.limit).tolist()

    def apply(self, u: Sequence[float] | np.ndarray, h: float | None = None) -> np.ndarray:
        """The torque to apply, N m: ``u`` limited in magnitude, then in change since the last.

        Parameters
        ----------
        u : array_like, shape (n,)
            Requested torques, N m, finite (check them with :func:`validate_command` first:
            a non-finite value raises ValueError here rather than reaching a motor).
        h : float, optional
            Time since the previous sample, s, in [0, inf); default ``dt``.

        Returns
        -------
        ndarray, shape (n,)
            A new array (the previous torque of the next call).
        """
        reason = validate_command(u, self.n)
        if reason is not None:
            raise ValueError(reason)
        values = np.asarray(u, dtype=float).tolist()
        if h is None:
            h = self.dt
        elif not h >= 0.0:  # also rejects NaN
            raise ParameterError("h", h, "[0, inf)")
        previous = self._previous
        out = []
        for i, (value, (limit, rate)) in enumerate(zip(values, self._bounds, strict=True)):
            # The magnitude limit, then the change since the previous torque: as one interval,
            # since clipping to [-L, L] and then to [u_prev -+ R h] is clipping to their
            # intersection, which is never empty (|u_prev| <= L, R h >= 0).
            low, high = -limit, limit
            if previous is not None:
                step = rate * h
                low, high = max(previous[i] - step, low), min(previous[i] + step, high)
            limited = min(max(value, low), high)
            if limited != value:  # a limit acted: count which (the magnitude's first)
                magnitude = min(max(value, -limit), limit)
                self.clipped_magnitude[i] += magnitude != value
                self.clipped_rate[i] += magnitude != limited
            out.append(limited)
        self.samples += 1
        self._previous = out
        return np.array(out)


class WatchdogEvent(NamedTuple):
    """A watchdog transition, for the node to log once.

    Attributes
    ----------
    kind : str
        :data:`TRIPPED` or :data:`RECOVERED`.
    time_ns : int
        When it was detected (the ``now_ns`` of that call), ns.
    last_ns : int
        Time of the last input fed before the transition (for a trip: the silence is
        ``time_ns - last_ns``), ns.
    """

    kind: str
    time_ns: int
    last_ns: int


class _Silence:
    """Time since the last input against a timeout, with its transitions (shared core)."""

    def __init__(self, name: str, timeout: float) -> None:
        self.timeout = check_scalar(name, timeout, 0.0, None, lo_open=True)
        self.timeout_ns = round(self.timeout * 1e9)
        self.last_ns: int | None = None
        self.tripped = False
        self.trips = 0
        self.events: list[WatchdogEvent] = []

    def fed(self, now_ns: int) -> None:
        if self.tripped:
            self.tripped = False
            self.events.append(WatchdogEvent(RECOVERED, now_ns, self.last_ns))
        self.last_ns = now_ns

    def silent(self, now_ns: int) -> bool:
        """True when nothing was fed yet or more than ``timeout`` passed since the last input."""
        if self.last_ns is None:
            return True
        if not self.tripped and now_ns - self.last_ns > self.timeout_ns:
            self.tripped = True
            self.trips += 1
            self.events.append(WatchdogEvent(TRIPPED, now_ns, self.last_ns))
        return self.tripped

    def pop_events(self) -> list[WatchdogEvent]:
        events, self.events = self.events, []
        return events


class CommandWatchdog:
    """The plant's command watchdog: a safe torque when no valid command came for ``timeout``.

    Parameters
    ----------
    timeout : float
        ``command_timeout``, s, in (0, inf); default 0.02 (issue 5).
    safe_torque : float or sequence of float, optional
        Torque applied while tripped, N m, one per motor (a scalar for every motor); default
        zeros of the command's size.

    Notes
    -----
    Call :meth:`feed` on each valid command and :meth:`command` at each step of the plant.
    The watchdog trips at the first :meth:`command` more than ``timeout`` after the last feed
    (a silence of exactly ``timeout`` does not trip) and recovers at the next :meth:`feed`.
    Before the first feed it returns the safe torque but reports nothing (a plant holds the
    arm until its first command anyway). Each transition is appended once to ``events``;
    :meth:`pop_events` hands them to the node to log.
    """

    def __init__(
        self,
        timeout: float = DEFAULT_COMMAND_TIMEOUT_S,
        safe_torque: float | Sequence[float] | None = None,
    ) -> None:
        self._silence = _Silence("command_timeout", timeout)
        self.timeout = self._silence.timeout
        self.timeout_ns = self._silence.timeout_ns
        self.safe_torque = None if safe_torque is None else check_vector("safe_torque", safe_torque)

    @property
    def tripped(self) -> bool:
        """Whether the safe torque is applied because the commands stopped."""
        return self._silence.tripped

    @property
    def trips(self) -> int:
        """Number of trips since construction."""
        return self._silence.trips

    @property
    def last_command_ns(self) -> int | None:
        """Time of the last valid command, ns (None before the first)."""
        return self._silence.last_ns

    def feed(self, now_ns: int) -> None:
        """Note a valid command received at ``now_ns`` (ns); recovers a tripped watchdog."""
        self._silence.fed(now_ns)

    def command(self, now_ns: int, u_latest: np.ndarray) -> tuple[np.ndarray, bool]:
        """The torque to apply at ``now_ns`` (ns): ``u_latest`` or, when silent, the safe one.

        Parameters
        ----------
        now_ns : int
            Current time, ns, on the clock of :meth:`feed`.
        u_latest : ndarray, shape (n,)
            The latest valid command, N m.

        Returns
        -------
        u : ndarray, shape (n,)
            ``u_latest`` itself, or the safe torque (a new array).
        silent : bool
            True when the safe torque is returned (tripped, or no command yet).
        """
        if not self._silence.silent(now_ns):
            return u_latest, False
        return self.safe(np.size(u_latest)), True

    def safe(self, n: int) -> np.ndarray:
        """The safe torque for ``n`` motors, N m (a new array; zeros by default)."""
        if self.safe_torque is None:
            return np.zeros(n)
        return np.broadcast_to(self.safe_torque, (n,)).copy()

    def pop_events(self) -> list[WatchdogEvent]:
        """The transitions since the previous call, oldest first (each is returned once)."""
        return self._silence.pop_events()


def stall_periods(late_ns: int, dt_ns: int, timeout_ns: int) -> int:
    """Periods a real-time loop skips when it is ``late_ns`` behind a deadline, or 0.

    A loop up to ``timeout_ns`` (the command watchdog's ``command_timeout``) late catches up
    step by step: its states are late but still usable. Beyond, it fell behind: the states it
    would catch up with are all older than the watchdogs allow, and on a loaded machine it may
    never catch up (one such plant stayed 3 s behind and the controller never commanded
    again). It then skips the whole periods it is late, so that its next deadline is the
    latest one due, and its stamps jump to the present.

    Parameters
    ----------
    late_ns : int
        Time since the deadline of the next step, ns.
    dt_ns : int
        Period, ns, > 0.
    timeout_ns : int
        Largest lateness caught up, ns.
    """
    if late_ns <= timeout_ns:
        return 0
    return late_ns // dt_ns


def clock_jump_left(left_ns: int, offset_change_ns: int, late_ns: int, max_ns: int) -> int:
    """How much of a real-time loop's lateness forward steps of its clock account for, ns.

    The loop runs on the ROS (system) clock; a step of that clock makes it late without the
    process being late, and :func:`stall_periods` should see only the process's own lateness:
    ``late_ns`` minus the returned value.

    Parameters
    ----------
    left_ns : int
        The value returned at the previous tick (0 at the start).
    offset_change_ns : int
        Change of the clock's offset from the monotonic clock since the previous tick (a
        forward step or slew: > 0; a backward one: < 0).
    late_ns : int
        The loop's lateness at this tick, on the clock.
    max_ns : int
        Largest step caught up: beyond, 0 (the loop then stalls as when it fell behind).

    Returns
    -------
    int
        The steps added up, never below 0 nor above the lateness left, so the account
        empties as the loop catches up (and a process that falls behind by itself is not
        excused by it).
    """
    left = min(max(left_ns + offset_change_ns, 0), max(late_ns, 0))
    return 0 if left > max_ns else left


#: Reason :meth:`TorqueGate.receive` gives for a command that came while not active.
NOT_ACTIVE = "torque is applied only in the active state"


class CommanderCheck:
    """More than one publisher matched on ``torque_command`` is a fault, unless allowed.

    Two commanders (a second controller, a forgotten ``ros2 topic pub``, a replayed bag) make
    the actuator apply whichever command came last. The node hands over the number of
    publishers its command subscription has matched (:meth:`update`, at each step and each
    command); while more than one is matched and ``allow_multiple`` is false, :attr:`blocking`
    is True and the gate applies the safe torque and refuses every command.

    Parameters
    ----------
    allow_multiple : bool
        ``allow_multiple_commanders``: True lets several commanders through (a deliberate
        hand-over); they are still counted and reported.

    Attributes
    ----------
    count : int
        Publishers matched at the last :meth:`update` (0 before the first).
    faults : int
        Times the count went from at most one to more than one.
    events : list of tuple(int, int)
        ``(old count, new count)`` of each change across one commander, for the node to log
        once (:meth:`pop_events`).
    """

    def __init__(self, allow_multiple: bool = False) -> None:
        self.allow_multiple = bool(allow_multiple)
        self.count = 0
        self.faults = 0
        self.events: list[tuple[int, int]] = []

    @property
    def several(self) -> bool:
        """Whether more than one commander is matched."""
        return self.count > 1

    @property
    def blocking(self) -> bool:
        """Whether the commands are refused: several commanders and not allowed."""
        return self.count > 1 and not self.allow_multiple

    def update(self, count: int) -> None:
        """Take the number of publishers matched now; a change across one is an event."""
        if (count > 1) != (self.count > 1):
            self.events.append((self.count, count))
            if count > 1:
                self.faults += 1
        self.count = count

    def reason(self) -> str:
        """Why commands are refused (meaningful while :attr:`blocking`)."""
        return (
            f"{self.count} publishers on torque_command (one commander allowed; "
            "allow_multiple_commanders false): applying the safe torque until one remains"
        )

    def pop_events(self) -> list[tuple[int, int]]:
        """The changes since the previous call, oldest first (each is returned once)."""
        events, self.events = self.events, []
        return events


class TorqueGate:
    """The path of each torque command to the motors: checks, brake, watchdog, limits, state.

    What the plant node and the driver skeleton both do with ``torque_command``: a command is
    applied only while the gate is active (the node's lifecycle state ``active``); a valid one
    (:func:`validate_command`) becomes the latest command and feeds the watchdog; at each step
    :meth:`torque` gives ``limiter.apply(watchdog.command(t_k, u_latest))``. A valid command
    goes through :attr:`faults` (:class:`~sea_plant.faults.CommandFaults`: injected delay and
    drops; none by default) before it becomes the latest one. From construction
    and from each :meth:`deactivate` until the first valid command received while active, the
    brake is engaged: no torque (zeros), the arm held.

    Interlocks: while :attr:`commanders` is blocking (several publishers on
    ``torque_command``) the watchdog's safe torque is applied (through the limits) and every
    command is refused, until one commander remains. :meth:`trip` (a joint beyond its limits)
    engages the brake and refuses every command until the next :meth:`activate`;
    :meth:`brake` (the plant fell behind its clock) engages the brake until the next valid
    command. Refused commands are counted in ``interlocked``.

    Parameters
    ----------
    limiter : TorqueLimiter
        Magnitude and rate limits, N m and N m/s, one per motor.
    watchdog : CommandWatchdog
        The command watchdog, on the clock of the ``now_ns`` arguments.

    Attributes
    ----------
    active : bool
        Whether commands are applied (False until :meth:`activate`).
    braked : bool
        Whether the brake is engaged (no valid command since the last activation).
    command : ndarray, shape (n,)
        Latest valid command, N m (zeros before the first).
    applied : ndarray, shape (n,)
        Torque returned by the last :meth:`torque` call, N m (zeros while braked).
    commands, rejected, ignored, interlocked : int
        Commands received (all of them), rejected as unusable while active, ignored because
        the gate was not active, and refused by an interlock.
    faults : CommandFaults
        Fault injection on the valid commands (settable; the default injects nothing).
    commanders : CommanderCheck
        The check of the number of commanders (settable; default: one allowed).
    trip_reason : str or None
        Why the gate tripped (:meth:`trip`), until the next :meth:`activate`.
    """

    def __init__(self, limiter: TorqueLimiter, watchdog: CommandWatchdog) -> None:
        self.limiter = limiter
        self.watchdog = watchdog
        self.n = limiter.n
        self.active = False
        self.braked = True
        self.command = np.zeros(self.n)
        self.applied = np.zeros(self.n)
        self.commands = 0
        self.rejected = 0
        self.ignored = 0
        self.interlocked = 0
        self.faults = CommandFaults()
        self.commanders = CommanderCheck()
        self.trip_reason: str | None = None

    def activate(self) -> None:
        """Let valid commands through (a trip is cleared); the brake holds until the first."""
        self.active = True
        self.trip_reason = None

    def brake(self) -> None:
        """Engage the brake at once (zero torque); the next valid command releases it.

        As after an activation: the limiter forgets its previous torque, delayed commands of
        the fault injection are dropped.
        """
        self.braked = True
        self.applied = np.zeros(self.n)
        self.limiter.reset(None)
        self.faults.clear()

    def trip(self, reason: str) -> None:
        """Engage the brake and refuse every command until the next :meth:`activate`."""
        self.trip_reason = reason
        self.brake()

    def deactivate(self) -> None:
        """Engage the brake at once: zero torque, commands ignored until :meth:`activate`.

        The limiter forgets its previous torque (zero was applied since), so the first command
        after the next activation is magnitude-limited only, as the very first one.
        """
        self.active = False
        self.brake()

    def receive(self, u: Sequence[float] | np.ndarray, now_ns: int) -> str | None:
        """Take a command received at ``now_ns`` (ns); None if it will be applied, else why not.

        Returns
        -------
        str or None
            :data:`NOT_ACTIVE` (counted in ``ignored``) while not active; the interlock's
            reason (counted in ``interlocked``) while tripped or with several commanders; the
            reason of :func:`validate_command` (counted in ``rejected``; the latest valid
            command stays) for an unusable one; None for a valid one, which releases the brake
            when :attr:`faults` hands it out (at once without a fault; later, or never if
            dropped).
        """
        self.commands += 1
        if not self.active:
            self.ignored += 1
            return NOT_ACTIVE
        interlock = self.interlock()
        if interlock is not None:
            self.interlocked += 1
            return interlock
        reason = validate_command(u, self.n)
        if reason is not None:
            self.rejected += 1
            return reason
        self.faults.put(now_ns, np.asarray(u, dtype=float))
        self._take_due(now_ns)
        return None

    def interlock(self) -> str | None:
        """Why commands are refused now (a trip, several commanders), or None."""
        if self.trip_reason is not None:
            return f"tripped ({self.trip_reason}); re-activate to clear"
        if self.commanders.blocking:
            return self.commanders.reason()
        return None

    def _take_due(self, now_ns: int) -> None:
        """Make the newest command that :attr:`faults` hands out at ``now_ns`` the latest."""
        u = self.faults.take(now_ns)
        if u is not None and self.interlock() is None:
            self.command = u
            self.braked = False
            self.watchdog.feed(now_ns)

    def torque(self, now_ns: int) -> np.ndarray:
        """The torque to apply from step time ``now_ns`` (ns) on, N m: zeros while braked.

        With several commanders (and not allowed) the safe torque, through the limits.
        """
        if self.active:
            self._take_due(now_ns)
        if not self.braked:
            if self.commanders.blocking:
                u = self.watchdog.safe(self.n)
            else:
                u, _ = self.watchdog.command(now_ns, self.command)
            self.applied = self.limiter.apply(u)
        return self.applied


class StateWatchdog:
    """The controller's state watchdog: stale when no new state came for ``timeout``.

    Parameters
    ----------
    timeout : float
        ``state_timeout``, s, in (0, inf). A stamp more than this ahead of the arrival time
        is rejected too (a clock error or a forged message), so that one state from the
        future cannot make every normal state after it look out of order.

    Attributes
    ----------
    accepted : int
        States accepted.
    out_of_order : int
        States rejected because their stamp was not newer than the last accepted one (a
        repeat or a reordered message).
    stale : int
        States rejected because their stamp was older than ``timeout`` when they arrived.
    future : int
        States rejected because their stamp was more than ``timeout`` ahead of their arrival.

    Notes
    -----
    :meth:`check` each state on arrival, then :meth:`commit` it once it has proved valid
    (:meth:`accept` does both): only a valid state moves the watchdog, so a malformed state
    with a bad stamp leaves no trace. Call :meth:`expired` (e.g. from a timer, and before
    commanding) to know whether states stopped; the transitions are in ``events`` as for
    :class:`CommandWatchdog`. An accepted state after an expiry records the recovery.
    :meth:`reset` forgets the last stamp (a controller's activation).
    """

    def __init__(self, timeout: float) -> None:
        self._silence = _Silence("state_timeout", timeout)
        self.timeout = self._silence.timeout
        self.last_stamp_ns: int | None = None
        self.accepted = 0
        self.out_of_order = 0
        self.stale = 0
        self.future = 0

    @property
    def tripped(self) -> bool:
        """Whether the last :meth:`expired` call found the states stopped."""
        return self._silence.tripped

    @property
    def trips(self) -> int:
        """Number of expiries since construction."""
        return self._silence.trips

    def check(self, stamp_ns: int, now_ns: int | None = None) -> bool:
        """Whether a state with ``stamp_ns`` arriving at ``now_ns`` is new, fresh and not ahead.

        Parameters
        ----------
        stamp_ns : int
            ``header.stamp`` of the state, ns.
        now_ns : int, optional
            Arrival time on the stamps' clock (ROS time, sim time in lockstep), ns; without it
            the age is not checked (clocks of plant and controller not comparable).

        Returns
        -------
        bool
            False, and counted, for a stamp not newer than the last accepted (``out_of_order``),
            older than ``timeout`` at ``now_ns`` (``stale``) or more than ``timeout`` ahead of
            it (``future``). Nothing moves: :meth:`commit` a state that proves valid.
        """
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self.out_of_order += 1
            return False
        if now_ns is not None and now_ns - stamp_ns > self._silence.timeout_ns:
            self.stale += 1
            return False
        if now_ns is not None and stamp_ns - now_ns > self._silence.timeout_ns:
            self.future += 1
            return False
        return True

    def commit(self, stamp_ns: int, now_ns: int | None = None) -> None:
        """Record a checked, valid state: its stamp is the last, the silence ends at arrival."""
        self.last_stamp_ns = stamp_ns
        self.accepted += 1
        self._silence.fed(stamp_ns if now_ns is None else now_ns)

    def accept(self, stamp_ns: int, now_ns: int | None = None) -> bool:
        """:meth:`check`, then :meth:`commit` if it passed; whether it passed."""
        if not self.check(stamp_ns, now_ns):
            return False
        self.commit(stamp_ns, now_ns)
        return True

    def reset(self) -> None:
        """Forget the last stamp: any stamp is new again (counts and the silence stay)."""
        self.last_stamp_ns = None

    def expired(self, now_ns: int) -> bool:
        """True when no state was accepted yet, or none in the ``timeout`` before ``now_ns``."""
        return self._silence.silent(now_ns)

    def pop_events(self) -> list[WatchdogEvent]:
        """The transitions since the previous call, oldest first (each is returned once)."""
        return self._silence.pop_events()
