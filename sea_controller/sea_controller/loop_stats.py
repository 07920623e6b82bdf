"""Timing statistics of a sampled loop: ring buffers, percentile summaries, stamp gaps (numpy only).

The nodes of the suite run at 1 kHz and report their timing on ``diagnostics`` about once a
second. This module holds the bookkeeping, free of rclpy so that it is tested directly and
reused by any node: a :class:`RingBuffer` of the latest samples of a quantity (a latency, a
compute time), :func:`summarize` into p50/p99/max, and a :class:`StampMonitor` that derives the
loop rate and the missing samples of a periodic stream from its stamps alone. The ``KEY_*``
constants are the keys of the controller nodes' diagnostics values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sea_plant.validation import check_scalar

#: A gap between consecutive stamps longer than this many periods means samples were lost.
GAP_FACTOR = 1.5

# Keys of the values of the controller nodes' statuses ``<node>: loop`` and ``<node>: inputs``
# (windows: since the previous report; counts: since the start), here so that a bag's
# analysis reads them without rclpy. The suite's one style: snake_case, the unit last. The
# stamp -> publish latency is reported only on the ROS (wall) clock.
# <node>: loop
KEY_LIFECYCLE = "lifecycle_state"
KEY_RATE = "rate_hz"  # of the state stamps
KEY_STATES = "states"  # received
KEY_COMMANDS = "commands"  # published
KEY_MISSED = "missed"  # cycles: states without command plus states missing from stamp gaps
KEY_UNANSWERED = "unanswered"  # states without command
KEY_GAPS = "gaps"  # states missing from stamp gaps
KEY_STATE_TIMEOUTS = "state_timeouts"
KEY_ARRIVAL = "latency_arrival_to_publish_{}_ms"
KEY_STAMP = "latency_stamp_to_publish_{}_ms"
KEY_COMPUTE = "compute_{}_us"
# <node>: inputs
KEY_REFERENCES = "references"  # received (valid)
KEY_REJECTED = "rejected"  # states and references
KEY_NO_REFERENCE = "no_reference"  # states without a reference sample for their stamp
KEY_INTERPOLATED = "interpolated"  # states answered from an interpolated reference
KEY_EXTRAPOLATED = "extrapolated"  # states answered from an extrapolated reference
KEY_REPEATED = "not_newer"  # states not newer than the previous (ignored)
KEY_STALE = "stale"  # states older than state_timeout on arrival (ignored)
KEY_FUTURE = "future"  # states stamped more than state_timeout ahead (ignored)
KEY_BEYOND_LIMITS = "beyond_joint_limits"  # states with links beyond the plant's trip range
KEY_CLIPPED_MAGNITUDE = "clipped_magnitude"  # torques clipped to torque_limit, per motor
KEY_CLIPPED_RATE = "clipped_rate"  # torques clipped to torque_rate_limit, per motor


class RingBuffer:
    """The latest ``capacity`` values of a float quantity; older ones are overwritten.

    Parameters
    ----------
    capacity : int
        Number of values kept (>= 1), e.g. a few seconds of a 1 kHz loop.
    """

    def __init__(self, capacity: int) -> None:
        self._data = np.empty(int(check_scalar("capacity", capacity, 1, None)))
        self._next = 0  # index of the slot written next
        self._size = 0

    @property
    def capacity(self) -> int:
        """Number of values the buffer holds at most."""
        return self._data.size

    def __len__(self) -> int:
        """Number of values held (at most ``capacity``)."""
        return self._size

    def append(self, value: float) -> None:
        """Add one value, dropping the oldest when full."""
        self._data[self._next] = value
        self._next = (self._next + 1) % self._data.size
        self._size = min(self._size + 1, self._data.size)

    def values(self) -> np.ndarray:
        """Copy of the held values, oldest first, shape (len,)."""
        if self._size < self._data.size:
            return self._data[: self._size].copy()
        return np.concatenate([self._data[self._next :], self._data[: self._next]])

    def clear(self) -> None:
        """Forget every value (e.g. at the start of a new reporting window)."""
        self._next = 0
        self._size = 0


@dataclass(frozen=True)
class Summary:
    """Median, 99th percentile and maximum of a set of samples (NaN when there are none).

    Attributes
    ----------
    count : int
        Number of samples summarized.
    p50, p99, max : float
        In the unit of the samples (times ``scale`` of :func:`summarize`).
    """

    count: int
    p50: float
    p99: float
    max: float


def summarize(values: np.ndarray, scale: float = 1.0) -> Summary:
    """Summary of ``values`` multiplied by ``scale`` (e.g. 1e-6 for ns -> ms).

    Percentiles interpolate linearly between order statistics (numpy's default method),
    computed on one sort: ``np.percentile`` costs about 60 us a call here, and 15 ms on its
    first call in a process (its lazy imports), which the controller's first report at 1 kHz
    made a 12 ms gap in its commands (measured).
    """
    v = np.sort(np.asarray(values, dtype=float)) * scale
    if v.size == 0:
        return Summary(0, float("nan"), float("nan"), float("nan"))
    return Summary(int(v.size), _order_statistic(v, 0.5), _order_statistic(v, 0.99), float(v[-1]))


def _order_statistic(ordered: np.ndarray, q: float) -> float:
    """Quantile ``q`` in [0, 1] of the sorted ``ordered``, linear between order statistics."""
    position = q * (ordered.size - 1)
    below = int(position)
    above = min(below + 1, ordered.size - 1)
    return float(ordered[below] + (ordered[above] - ordered[below]) * (position - below))


class StampMonitor:
    """Rate and losses of a stream of stamps that should be ``period`` apart.

    Parameters
    ----------
    period : float
        Nominal spacing of the stamps (s), > 0.

    Notes
    -----
    Stamps are integer nanoseconds, so that a 1 ms period is exact. A step between consecutive
    stamps longer than :data:`GAP_FACTOR` periods counts ``round(step / period) - 1`` missing
    samples (at least 1). A stamp not later than the previous one (a restarted source, a
    duplicate) counts in :attr:`out_of_order` and restarts the rate window.
    """

    def __init__(self, period: float) -> None:
        self.period_ns = check_scalar("period", period, 0.0, None, lo_open=True) * 1e9
        self.missing = 0  #: samples missing from gaps, since the start
        self.out_of_order = 0  #: stamps not later than their predecessor, since the start
        self._last: int | None = None
        self._window_first: int | None = None
        self._window_count = 0

    def add(self, stamp_ns: int) -> int:
        """Account for one stamp (ns); return the number of samples missing just before it."""
        missing = 0
        if self._last is not None and stamp_ns <= self._last:
            self.out_of_order += 1
            self._window_first, self._window_count = stamp_ns, 0
        elif self._last is not None and stamp_ns - self._last > GAP_FACTOR * self.period_ns:
            missing = round((stamp_ns - self._last) / self.period_ns) - 1
            self.missing += missing
        if self._window_first is None:
            self._window_first = stamp_ns
        self._window_count += 1
        self._last = stamp_ns
        return missing

    def pop_rate(self) -> float:
        """Sample rate (Hz, in the stamps' time) since the last call; NaN with < 2 stamps.

        The next window starts at the latest stamp, so consecutive windows share no interval
        and lose none.
        """
        if self._window_first is None or self._last is None or self._last <= self._window_first:
            rate = float("nan")
        else:
            rate = (self._window_count - 1) * 1e9 / (self._last - self._window_first)
        self._window_first = self._last
        self._window_count = 0 if self._last is None else 1
        return rate
