"""Fault injection core (sea_plant.faults): command delay and seeded drops, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from sea_plant.faults import CommandFaults
from sea_plant.validation import ParameterError

MS = 1_000_000  # ns


def _run(faults: CommandFaults, arrivals: np.ndarray, steps: np.ndarray) -> dict[int, int]:
    """Offer command j at ``arrivals[j]``; {step time: index of the command taken there}.

    The commands are their own indices (as arrays), and the plant asks at each step time.
    """
    taken, j = {}, 0
    for t in steps:
        while j < arrivals.size and arrivals[j] <= t:
            faults.put(int(arrivals[j]), np.array([float(j)]))
            j += 1
        u = faults.take(int(t))
        if u is not None:
            taken[int(t)] = int(u[0])
    return taken


def test_without_faults_every_command_passes_at_once(rng: np.random.Generator) -> None:
    faults = CommandFaults()
    assert not faults.active
    for t in np.cumsum(rng.integers(0, 5 * MS, 500)):
        u = rng.normal(size=3)
        assert faults.put(int(t), u)
        assert faults.take(int(t)) is u
    assert faults.dropped == 0 and faults.pending == 0


@pytest.mark.parametrize("delay_ms", [0.5, 1.0, 2.0, 5.0, 37.0])
def test_each_command_is_taken_exactly_delay_after_it_came(
    delay_ms: float, rng: np.random.Generator
) -> None:
    faults = CommandFaults(delay=delay_ms * 1e-3)
    assert faults.active
    steps = np.arange(0, 400 * MS, MS // 4)  # asked every 0.25 ms
    arrivals = np.sort(rng.choice(steps, 300, replace=False))
    taken = _run(faults, arrivals, steps)
    due = arrivals + round(delay_ms * MS)
    for t, j in taken.items():
        # The command taken is the newest one due: due by now, and the next one not yet.
        assert due[j] <= t
        assert j + 1 == due.size or due[j + 1] > t
    # Every due time within the run is a step, so each command is taken at its due time
    # unless a newer one was due at the same step.
    for j, d in enumerate(due):
        if d < steps[-1] and (j + 1 == due.size or due[j + 1] > d):
            assert taken[int(d)] == j


def test_same_seed_same_drops_and_the_drop_rate_is_the_probability(
    rng: np.random.Generator,
) -> None:
    n = 20_000
    for p in (0.1, 0.3, 0.9):
        seed = int(rng.integers(0, 2**31))
        patterns = []
        for _ in range(2):
            faults = CommandFaults(drop_probability=p, seed=seed)
            patterns.append([faults.put(k, np.zeros(1)) for k in range(n)])
        assert patterns[0] == patterns[1]
        dropped = n - sum(patterns[0])
        assert faults.dropped == dropped and faults.offered == n
        # Binomial(n, p): 6 standard deviations.
        assert abs(dropped - n * p) < 6 * np.sqrt(n * p * (1 - p))


def test_drops_grow_with_the_probability_for_one_seed(rng: np.random.Generator) -> None:
    seed = int(rng.integers(0, 2**31))
    kept = {}
    for p in (0.0, 0.1, 0.3, 1.0):
        faults = CommandFaults(drop_probability=p, seed=seed)
        kept[p] = np.array([faults.put(k, np.zeros(1)) for k in range(5000)])
    assert kept[0.0].all() and not kept[1.0].any()
    assert np.all(kept[0.3] <= kept[0.1])  # dropped with 0.1 -> dropped with 0.3


def test_other_seeds_drop_other_commands() -> None:
    patterns = set()
    for seed in range(5):
        faults = CommandFaults(drop_probability=0.5, seed=seed)
        patterns.add(tuple(faults.put(k, np.zeros(1)) for k in range(64)))
    assert len(patterns) == 5


def test_a_dropped_command_is_never_taken(rng: np.random.Generator) -> None:
    faults = CommandFaults(delay=2e-3, drop_probability=0.5, seed=7)
    kept = []
    for k in range(2000):
        if faults.put(k * MS, np.array([float(k)])):
            kept.append(k)
    seen = []
    for t in range(0, 2010 * MS, MS):
        u = faults.take(t)
        if u is not None:
            seen.append(int(u[0]))
    assert seen == kept  # one command per step at most, each kept one once, in order


def test_a_shorter_delay_set_at_run_time_never_reorders_commands() -> None:
    faults = CommandFaults(delay=10e-3)
    faults.put(0, np.array([0.0]))  # due at 10 ms
    faults.configure(delay=0.0)
    faults.put(1 * MS, np.array([1.0]))  # would be due at 1 ms: waits for the first
    assert faults.take(5 * MS) is None
    assert faults.take(10 * MS)[0] == 1.0  # both due: the newer supersedes
    assert faults.pending == 0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"delay": -1e-3}, "command_delay"),
        ({"delay": float("inf")}, "command_delay"),
        ({"drop_probability": 1.5}, "command_drop_probability"),
        ({"drop_probability": -0.1}, "command_drop_probability"),
        ({"drop_probability": float("nan")}, "command_drop_probability"),
    ],
)
def test_out_of_range_options_raise_naming_them(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError) as info:
        CommandFaults(**kwargs)
    assert info.value.name == name
    faults = CommandFaults()
    with pytest.raises(ParameterError):
        faults.configure(**kwargs)
