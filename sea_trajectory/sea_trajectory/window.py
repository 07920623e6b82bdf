"""The reference as the controller holds it: samples for future instants, sampled at any time.

The trajectory node publishes, on a state stamped ``t``, a *window*: the samples of the
reference (position, velocity, acceleration of every joint) for ``t, t + dt, ..., t + W dt``
(``docs/model.md``, "The reference window"), on every ``S``-th state (:func:`window_due`).
The controller keeps what the windows brought (:class:`ReferenceTrack`) and, for each
state, takes the sample at the state's own stamp, never one for another instant: a window
that comes late still holds the sample of the states that overtook it. This is how
ros2_controllers' joint_trajectory_controller samples the trajectory it holds at the
controller's own time.

Sampling (:meth:`ReferenceTrack.sample`), in order of preference:

- ``EXACT``: a held sample within :data:`STAMP_TOLERANCE_NS` of the time (the normal case:
  states and windows lie on the same grid of integer nanoseconds);
- ``INTERPOLATED``: between two held samples, the quintic Hermite polynomial matching
  position, velocity and acceleration at both (exact for polynomials up to degree five: a
  driver whose stamps are off the trajectory's grid);
- ``EXTRAPOLATED``: past the last held sample by at most ``max_extrapolation`` s, the
  constant-acceleration continuation of the last sample (the documented last resort, for a
  trajectory node that fell more than a window behind; counted by the node);
- none (``None``): before every held sample, or further past the last one.

numpy only: the controller node (:mod:`sea_controller.controller_node`) and the offline fault
simulation (:mod:`sea_bringup_scripts.simulation`) hold their references in the same class.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sea_plant.validation import ParameterError, check_scalar

#: A held sample is for a time when they differ by at most this (ns): exact for
#: integer-nanosecond stamps, tolerant to a publisher that rounds a float time to the ns.
STAMP_TOLERANCE_NS = 1_000
#: Default of ``max_extrapolation``, s.
DEFAULT_MAX_EXTRAPOLATION_S = 0.01
#: Default samples of a window after the state's own (``window_samples`` of the trajectory
#: node): 20 periods, 20 ms at 1 kHz, the default ``state_timeout`` of the controller, so that
#: a reference message may be as late as a state may be old.
DEFAULT_WINDOW_SAMPLES = 20
#: Default states between two windows (``window_stride``): a window every 10 ms at 1 kHz, each
#: reaching 10 periods past the next one's state, so one late or lost window costs nothing. A
#: window on every state cost the real-time loop a message, a wake-up of the controller and of
#: the recorder per period (README, Performance).
DEFAULT_WINDOW_STRIDE = 10
#: Largest window (samples after the state's own): a bound on the message size.
MAX_WINDOW_SAMPLES = 1000
#: Rows of a sample handed to a controller: position, velocity, acceleration, jerk, snap.
REFERENCE_ROWS = 5

EXACT = "exact"
INTERPOLATED = "interpolated"
EXTRAPOLATED = "extrapolated"


class Sample(NamedTuple):
    """A reference sample for one instant and how it was obtained."""

    #: Rows position (rad), velocity (rad/s), acceleration (rad/s^2), jerk, snap: (5, N);
    #: read-only when it is a held sample (the track's own). Jerk and snap are zero: the
    #: window carries up to the acceleration (exact for the paper's piecewise-quadratic 2-1-2
    #: profile away from its switching instants).
    rows: np.ndarray
    #: :data:`EXACT`, :data:`INTERPOLATED` or :data:`EXTRAPOLATED`.
    how: str


def hermite_quintic(p0, v0, a0, p1, v1, a1, h: float, s: float) -> np.ndarray:
    """Position, velocity, acceleration at ``s`` in ``[0, h]`` of the quintic through both ends.

    The polynomial ``p(s) = sum_k c_k s^k`` with ``p, p', p''`` equal to ``p0, v0, a0`` at
    ``s = 0`` and ``p1, v1, a1`` at ``s = h`` (s); arrays of shape (N,). Returns (3, N).
    """
    # What the quadratic of the start values misses at the end, in each derivative.
    d = p1 - p0 - h * (v0 + 0.5 * h * a0)
    dv = (v1 - v0 - h * a0) * h
    da = (a1 - a0) * h * h
    c2 = 0.5 * a0
    c3 = (10.0 * d - 4.0 * dv + 0.5 * da) / h**3
    c4 = (-15.0 * d + 7.0 * dv - da) / h**4
    c5 = (6.0 * d - 3.0 * dv + 0.5 * da) / h**5
    position = p0 + s * (v0 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    velocity = v0 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
    acceleration = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
    return np.stack([position, velocity, acceleration])


def window_margin_ns(window_samples: int, window_stride: int, period_ns: int) -> int:
    """The lead ``margin_ns`` of :func:`window_due`: ``(window_samples - window_stride)`` periods.

    Raises
    ------
    ParameterError
        ``window_samples`` outside ``[1, MAX_WINDOW_SAMPLES]`` or ``window_stride`` outside
        ``[1, window_samples]``.
    """
    if not 1 <= window_samples <= MAX_WINDOW_SAMPLES:
        raise ParameterError("window_samples", window_samples, f"[1, {MAX_WINDOW_SAMPLES}]")
    if not 1 <= window_stride <= window_samples:
        raise ParameterError(
            "window_stride", window_stride, f"[1, window_samples = {window_samples}]"
        )
    return (window_samples - window_stride) * period_ns


def window_due(
    stamp_ns: int, previous_ns: int | None, published_end_ns: int | None, margin_ns: int
) -> bool:
    """Whether the state stamped ``stamp_ns`` gets a window (the trajectory node's schedule).

    A window is due on the first state; on a state re-sent with the previous one's stamp
    (the lockstep plant re-sends ``t_0`` until a command comes, for a controller that started
    after the first window); and when the samples published so far reach at most
    ``margin_ns`` past the state: ``margin_ns = (window_samples - window_stride) dt`` makes it
    every ``window_stride``-th state when no state is missing, and the next state after a gap.

    Parameters
    ----------
    stamp_ns, previous_ns : int, int or None
        The state's stamp and the previous state's (None for the first), ns.
    published_end_ns : int or None
        Time of the last sample published, ns (None before the first window).
    margin_ns : int
        Lead kept, ns, >= 0.
    """
    return (
        published_end_ns is None
        or stamp_ns == previous_ns
        or published_end_ns - stamp_ns <= margin_ns
    )


class ReferenceTrack:
    """The reference samples a controller holds, from the windows it received, by time.

    Parameters
    ----------
    n : int
        Joints.
    capacity : int
        Samples held at most (the oldest go first); a few windows' worth.
    max_extrapolation : float
        How far past its last held sample the reference may be continued, s, >= 0 (0: never).
    """

    def __init__(
        self,
        n: int,
        capacity: int = 256,
        max_extrapolation: float = DEFAULT_MAX_EXTRAPOLATION_S,
    ) -> None:
        self.n = n
        self.capacity = capacity
        self.max_extrapolation_ns = round(
            check_scalar("max_extrapolation", max_extrapolation, 0.0) * 1e9
        )
        self._times = np.empty(0, dtype=np.int64)  # ns, increasing
        # Rows pos, vel, acc, jerk = 0, snap = 0 per time (read-only): a held sample is the
        # reference rows as they are, with no copy per state.
        self._samples = np.empty((0, REFERENCE_ROWS, n))

    def __len__(self) -> int:
        """Number of samples held."""
        return self._times.size

    @property
    def last_time_ns(self) -> int | None:
        """Time of the newest held sample (ns), or None."""
        return int(self._times[-1]) if self._times.size else None

    def add(self, times_ns: np.ndarray, samples: np.ndarray) -> None:
        """Hold a window: ``samples`` (W, 3, N) for the increasing ``times_ns`` (W,) (ns).

        Only the samples after the newest held one are taken: a held sample is never revised
        (the trajectory node never revises a published one), so a window that overlaps the
        previous one adds its new end; the held samples stay, for a state that comes after
        a window but is stamped before it (composed nodes in one thread).
        """
        times_ns = np.asarray(times_ns, dtype=np.int64)
        samples = np.asarray(samples, dtype=float)
        if self._times.size:
            new = times_ns > self._times[-1] + STAMP_TOLERANCE_NS
            times_ns, samples = times_ns[new], samples[new]
        if times_ns.size == 0:
            return
        self._times = np.concatenate([self._times, times_ns])[-self.capacity :]
        self._samples = np.concatenate([self._samples, self._rows(samples)])[-self.capacity :]
        self._samples.flags.writeable = False

    def drop_before(self, time_ns: int) -> None:
        """Forget what no state at or after ``time_ns`` can use (states only move forward).

        The newest sample at or before ``time_ns`` stays: it bounds an interpolation.
        """
        i = int(np.searchsorted(self._times, time_ns + STAMP_TOLERANCE_NS, side="right")) - 1
        if i > 0:
            self._times, self._samples = self._times[i:], self._samples[i:]

    def clear(self) -> None:
        """Forget every sample."""
        self._times = self._times[:0]
        self._samples = self._samples[:0]

    def sample(self, time_ns: int, exact: bool = False) -> Sample | None:
        """The reference at ``time_ns`` (see the module notes), or None.

        ``exact=True`` takes only a held sample for that time (a lockstep controller waits
        for the window that holds it: the run then equals the offline one).
        """
        times = self._times
        if times.size == 0:
            return None
        i = int(np.searchsorted(times, time_ns))
        for j in (i - 1, i):
            if 0 <= j < times.size and abs(int(times[j]) - time_ns) <= STAMP_TOLERANCE_NS:
                return Sample(self._samples[j], EXACT)
        if i == 0 or exact:
            return None
        if i < times.size:
            h = (int(times[i]) - int(times[i - 1])) * 1e-9
            s = (time_ns - int(times[i - 1])) * 1e-9
            lo, hi = self._samples[i - 1, :3], self._samples[i, :3]
            return Sample(
                self._rows(hermite_quintic(*lo, *hi, h, s)),
                INTERPOLATED,
            )
        beyond = time_ns - int(times[-1])
        if beyond > self.max_extrapolation_ns:
            return None
        s = beyond * 1e-9
        p, v, a = self._samples[-1, :3]
        return Sample(self._rows(np.stack([p + s * (v + 0.5 * s * a), v + s * a, a])), EXTRAPOLATED)

    def _rows(self, samples: np.ndarray) -> np.ndarray:
        """Rows pos, vel, acc of ``samples`` (..., 3, N) with jerk = snap = 0: (..., 5, N)."""
        rows = np.zeros((*samples.shape[:-2], REFERENCE_ROWS, self.n))
        rows[..., :3, :] = samples
        return rows
