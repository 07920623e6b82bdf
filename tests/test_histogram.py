"""LogHistogram: percentiles within half a bin of numpy's over any sample, bounded memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sea_plant.histogram import LogHistogram
from sea_plant.validation import ParameterError


@pytest.mark.parametrize("rel_width", [0.01, 0.05])
@pytest.mark.parametrize("scale", [1e-4, 1e-2])
def test_percentiles_are_within_half_a_bin_of_the_exact_ones(rng, rel_width, scale):
    values = rng.lognormal(np.log(scale), 1.0, size=5000)
    hist = LogHistogram(1e-6, 10.0, rel_width)
    for v in values:
        hist.add(float(v))
    assert hist.count == values.size
    assert hist.percentile(100) == values.max()
    for q in (1, 50, 90, 99, 99.9):
        # The exact order statistic that the histogram's rank lands on.
        sorted_values = np.sort(values)
        rank = math.ceil(q / 100 * values.size) - 1
        exact = sorted_values[max(rank, 0)]
        got = hist.percentile(q)
        # The bin's geometric centre: within a factor sqrt(1 + rel_width) of any value in it.
        assert abs(math.log(got / exact)) <= 0.5 * math.log1p(rel_width) + 1e-12, (q, got, exact)


def test_values_outside_the_range_are_clamped_into_the_end_bins():
    hist = LogHistogram(1e-3, 1.0)
    for v in (-1.0, 0.0, 1e-9, 5.0, 50.0):
        hist.add(v)
    assert hist.percentile(0) == pytest.approx(1e-3, rel=0.01)
    assert hist.percentile(99) == pytest.approx(1.0, rel=0.02)
    assert hist.percentile(100) == 50.0


def test_memory_does_not_grow_with_the_values(rng):
    hist = LogHistogram(1e-6, 1.0)
    bins = hist.bins
    for v in rng.uniform(0, 1, 20000):
        hist.add(float(v))
    assert hist.bins == bins < 2000


def test_empty_histogram_has_no_percentile():
    assert math.isnan(LogHistogram(1e-6, 1.0).percentile(50))


@pytest.mark.parametrize(
    ("args", "name"),
    [((0.0, 1.0), "lo"), ((1.0, 0.5), "hi"), ((1e-6, 1.0, 0.0), "rel_width")],
)
def test_bad_ranges_name_the_argument(args, name):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        LogHistogram(*args)
