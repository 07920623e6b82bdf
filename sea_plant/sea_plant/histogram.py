"""Whole-run distribution of a positive quantity (a latency) in bounded memory (numpy only).

A 1 kHz loop that kept every latency would grow by 8 bytes a millisecond, 0.7 GB a day. A
:class:`LogHistogram` keeps counts in logarithmically spaced bins instead: its percentiles are
exact to the bin's relative width (1 % by default) over a fixed range, whatever the run's
length, in a few thousand counters.
"""

from __future__ import annotations

import math

import numpy as np

from sea_plant.validation import check_scalar


class LogHistogram:
    """Counts of values in bins ``[lo r^i, lo r^(i+1))``, ``r = 1 + rel_width``.

    Values below ``lo`` count in the first bin, values at or above ``hi`` in the last one
    (percentiles there are clamped to the range); the exact maximum is kept apart.

    Parameters
    ----------
    lo, hi : float
        Range of the bins, ``0 < lo < hi`` (the unit is the caller's, e.g. s).
    rel_width : float
        Relative width of a bin, in (0, 1]: a percentile is within this fraction of the true
        value (for values in the range).
    """

    def __init__(self, lo: float, hi: float, rel_width: float = 0.01) -> None:
        self.lo = check_scalar("lo", lo, 0.0, None, lo_open=True)
        self.hi = check_scalar("hi", hi, self.lo, None, lo_open=True)
        check_scalar("rel_width", rel_width, 0.0, 1.0, lo_open=True)
        self._per_log = 1.0 / math.log1p(rel_width)
        self._counts = np.zeros(int(math.ceil(math.log(self.hi / self.lo) * self._per_log)) + 1)
        self.count = 0
        self.max = -math.inf

    @property
    def bins(self) -> int:
        """Number of bins (fixed at construction)."""
        return self._counts.size

    def add(self, value: float) -> None:
        """Count one value (any float; non-positive ones land in the first bin)."""
        if value > self.lo:
            index = min(int(math.log(value / self.lo) * self._per_log), self._counts.size - 1)
        else:
            index = 0
        self._counts[index] += 1
        self.count += 1
        self.max = max(self.max, value)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (``0 <= q <= 100``); NaN without values; 100 is the max.

        The value returned for a bin is its geometric centre, so its error is at most half a
        bin's relative width.
        """
        check_scalar("q", q, 0.0, 100.0)
        if self.count == 0:
            return math.nan
        if q == 100.0:
            return self.max
        rank = q / 100.0 * self.count
        index = int(np.searchsorted(np.cumsum(self._counts), max(rank, 1e-12)))
        return min(self.lo * math.exp((index + 0.5) / self._per_log), self.max)
