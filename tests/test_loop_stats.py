"""Loop timing statistics (sea_controller.loop_stats): ring buffer, percentiles, stamp gaps."""

from __future__ import annotations

import numpy as np
import pytest

from sea_controller.loop_stats import GAP_FACTOR, RingBuffer, StampMonitor, summarize
from sea_plant.validation import ParameterError

PERIOD_NS = 1_000_000


@pytest.mark.parametrize("capacity", [1, 7, 64])
def test_ring_buffer_keeps_the_latest_values_in_order(rng, capacity):
    buffer = RingBuffer(capacity)
    values = rng.normal(size=int(rng.integers(0, 3 * capacity + 2)))
    for i, v in enumerate(values):
        buffer.append(v)
        assert len(buffer) == min(i + 1, capacity)
    np.testing.assert_array_equal(buffer.values(), values[max(0, values.size - capacity) :])
    buffer.clear()
    assert len(buffer) == 0 and buffer.values().size == 0
    buffer.append(1.5)
    np.testing.assert_array_equal(buffer.values(), [1.5])


def test_ring_buffer_values_are_a_copy():
    buffer = RingBuffer(3)
    buffer.append(2.0)
    buffer.values()[0] = -1.0
    np.testing.assert_array_equal(buffer.values(), [2.0])


@pytest.mark.parametrize("capacity", [0, -1, float("nan")])
def test_ring_buffer_rejects_a_bad_capacity(capacity):
    with pytest.raises(ParameterError, match="capacity"):
        RingBuffer(capacity)


@pytest.mark.parametrize("size", [1, 2, 3, 101, 500])
def test_summary_is_ordered_scaled_and_matches_numpy(rng, size):
    values = rng.exponential(size=size)
    s = summarize(values, scale=1e-3)
    assert s.count == values.size
    assert s.p50 <= s.p99 <= s.max
    np.testing.assert_allclose(
        [s.p50, s.p99, s.max], np.percentile(values * 1e-3, [50, 99, 100]), rtol=1e-12
    )


def test_summary_of_nothing_is_nan():
    s = summarize(np.array([]))
    assert s.count == 0 and np.isnan([s.p50, s.p99, s.max]).all()


def test_stamp_monitor_counts_the_samples_missing_from_gaps(rng):
    stamps = np.arange(1000) * PERIOD_NS + 10**18  # wall-clock sized stamps, exact in ns
    kept = np.sort(rng.choice(stamps, size=700, replace=False))
    monitor = StampMonitor(PERIOD_NS * 1e-9)
    reported = [monitor.add(int(s)) for s in kept]
    # Every sample between the first and the last kept one is either kept or counted missing.
    assert monitor.missing == sum(reported) == (kept[-1] - kept[0]) // PERIOD_NS + 1 - kept.size
    assert monitor.out_of_order == 0


def test_stamp_monitor_tolerates_jitter_below_the_gap_factor(rng):
    jitter = rng.uniform(-0.2, 0.2, 500) * (GAP_FACTOR - 1.0) * PERIOD_NS
    stamps = (np.arange(500) * PERIOD_NS + jitter).astype(np.int64)
    monitor = StampMonitor(PERIOD_NS * 1e-9)
    for s in stamps:
        monitor.add(int(s))
    assert monitor.missing == 0


def test_stamp_monitor_rate_per_window(rng):
    monitor = StampMonitor(PERIOD_NS * 1e-9)
    assert np.isnan(monitor.pop_rate())
    spacing = int(rng.integers(1, 5)) * PERIOD_NS
    stamp = 0
    for _window in range(3):
        for _ in range(int(rng.integers(2, 50))):
            stamp += spacing
            monitor.add(stamp)
        np.testing.assert_allclose(monitor.pop_rate(), 1e9 / spacing, rtol=1e-12)
    # No new stamp: no rate; a single stamp after the window's start gives one interval.
    assert np.isnan(monitor.pop_rate())
    monitor.add(stamp + spacing)
    np.testing.assert_allclose(monitor.pop_rate(), 1e9 / spacing, rtol=1e-12)


def test_stamp_monitor_counts_stamps_going_back():
    monitor = StampMonitor(1e-3)
    for s in (0, PERIOD_NS, PERIOD_NS, 0, PERIOD_NS):
        monitor.add(s)
    assert monitor.out_of_order == 2
    assert monitor.missing == 0
