"""Safety core (sea_plant.safety): limits, watchdogs and input checks, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from sea_plant.safety import (
    RECOVERED,
    TRIPPED,
    CommandWatchdog,
    JointRange,
    StateWatchdog,
    TorqueLimiter,
    validate_command,
    validate_state,
)
from sea_plant.validation import ParameterError

MS = 1_000_000  # ns


# --- TorqueLimiter ---------------------------------------------------------------------------


def _random_limiter(rng: np.random.Generator, n: int) -> TorqueLimiter:
    return TorqueLimiter(rng.uniform(0.1, 20.0, n), rng.uniform(1.0, 5000.0, n), 1e-3)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_limiter_never_exceeds_the_magnitude_or_rate_limit(
    n: int, rng: np.random.Generator
) -> None:
    limiter = _random_limiter(rng, n)
    previous = None
    for _ in range(2000):
        # Requests far beyond the limits, and irregular sample intervals (h = 0 included).
        u = rng.normal(0.0, 50.0, n) * rng.choice([0.0, 0.1, 1.0, 100.0])
        h = float(rng.choice([0.0, 1e-4, 1e-3, 5e-3]))
        out = limiter.apply(u, h)
        assert np.all(np.abs(out) <= limiter.limit)
        if previous is not None:
            # The bound up to rounding of the last bit (u_{k-1} + R h is a sum of floats).
            assert np.all(np.abs(out - previous) <= limiter.rate_limit * h * (1 + 1e-12) + 1e-12)
        previous = out


def test_limiter_passes_what_is_within_limits_and_counts_what_it_clips(
    rng: np.random.Generator,
) -> None:
    n, dt = 3, 1e-3
    limit = rng.uniform(0.1, 20.0, n)
    # Rate limits of 5-50 % of the range per sample, so that both limits bind on every motor.
    limiter = TorqueLimiter(limit, limit * rng.uniform(50.0, 500.0, n), dt)
    expected_magnitude = np.zeros(n, dtype=int)
    expected_rate = np.zeros(n, dtype=int)
    previous = None
    for _ in range(3000):
        u = rng.normal(0.0, 1.0, n) * limiter.limit
        out = limiter.apply(u)
        magnitude = np.clip(u, -limiter.limit, limiter.limit)
        expected_magnitude += np.abs(u) > limiter.limit
        if previous is not None:
            # Oracle of the rate limit: a change larger than R dt is cut to exactly R dt.
            step = limiter.rate_limit * dt
            change = magnitude - previous
            over = np.abs(change) > step
            expected_rate += over
            np.testing.assert_allclose(
                out,
                np.where(over, previous + np.sign(change) * step, magnitude),
                rtol=1e-12,
                atol=1e-12,
            )
        else:
            np.testing.assert_array_equal(out, magnitude)
        previous = out
    np.testing.assert_array_equal(limiter.clipped_magnitude, expected_magnitude)
    np.testing.assert_array_equal(limiter.clipped_rate, expected_rate)
    assert limiter.samples == 3000
    assert expected_magnitude.min() > 0 and expected_rate.min() > 0  # both limits exercised


def test_limiter_reset_sets_the_previous_torque() -> None:
    limiter = TorqueLimiter(10.0, 100.0, 1e-3, n=2)
    limiter.reset([0.0, 0.0])
    np.testing.assert_allclose(limiter.apply([5.0, -5.0]), [0.1, -0.1])
    assert limiter.clipped_rate.tolist() == [1, 1]
    limiter.reset(None)  # no previous torque: magnitude limit only
    np.testing.assert_allclose(limiter.apply([50.0, -5.0]), [10.0, -5.0])
    assert limiter.clipped_magnitude.tolist() == [1, 0]
    assert limiter.clipped_rate.tolist() == [1, 1]
    limiter.reset([50.0, 0.0])  # a previous torque beyond the limit is limited first
    np.testing.assert_allclose(limiter.apply([10.0, 0.0], h=0.0), [10.0, 0.0])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"limit": [1.0, -1.0], "rate_limit": 1.0, "dt": 1e-3}, "torque_limit[1]"),
        ({"limit": 1.0, "rate_limit": 0.0, "dt": 1e-3, "n": 2}, "torque_rate_limit[0]"),
        ({"limit": [1.0, 1.0], "rate_limit": [1.0], "dt": 1e-3}, "torque_rate_limit"),
        ({"limit": float("nan"), "rate_limit": 1.0, "dt": 1e-3}, "torque_limit[0]"),
        ({"limit": 1.0, "rate_limit": 1.0, "dt": 0.0}, "dt"),
        ({"limit": 1.0, "rate_limit": 1.0, "dt": 1e-3, "n": 0}, "n"),
    ],
)
def test_limiter_rejects_bad_limits(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError) as info:
        TorqueLimiter(**kwargs)
    assert info.value.name == name


def test_limiter_refuses_non_finite_or_missized_torques_and_negative_intervals() -> None:
    limiter = TorqueLimiter([1.0, 1.0], 10.0, 1e-3)
    for bad in ([np.nan, 0.0], [np.inf, 0.0], [0.0], [0.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="torque_command"):
            limiter.apply(bad)
    with pytest.raises(ParameterError, match="'h'"):
        limiter.apply([0.0, 0.0], h=-1e-3)
    assert limiter.samples == 0


# --- CommandWatchdog -------------------------------------------------------------------------


@pytest.mark.parametrize("timeout", [0.02, 0.001, 0.5])
def test_command_watchdog_trips_exactly_after_the_timeout_and_recovers(
    timeout: float, rng: np.random.Generator
) -> None:
    watchdog = CommandWatchdog(timeout)
    timeout_ns = round(timeout * 1e9)
    u = rng.normal(size=2)
    t = int(rng.integers(0, 10**12))
    u0, silent = watchdog.command(t, u)  # before any command: safe torque, no transition
    assert silent and not u0.any() and watchdog.pop_events() == []
    for _ in range(20):
        watchdog.feed(t)
        # A silence of exactly the timeout keeps the command; one nanosecond more trips.
        out, silent = watchdog.command(t + timeout_ns, u)
        assert not silent and out is u
        out, silent = watchdog.command(t + timeout_ns + 1, u)
        assert silent and watchdog.tripped
        np.testing.assert_array_equal(out, np.zeros(2))
        assert watchdog.command(t + 10 * timeout_ns, u)[1]  # stays tripped, no new event
        t_back = t + 10 * timeout_ns + int(rng.integers(1, MS))
        watchdog.feed(t_back)
        out, silent = watchdog.command(t_back, u)
        assert not silent and out is u
        assert watchdog.pop_events() == [
            (TRIPPED, t + timeout_ns + 1, t),
            (RECOVERED, t_back, t),
        ]
        t = t_back + int(rng.integers(0, timeout_ns))
    assert watchdog.trips == 20
    assert watchdog.pop_events() == []  # each transition is handed out once


def test_command_watchdog_without_gaps_never_trips(rng: np.random.Generator) -> None:
    watchdog = CommandWatchdog()  # the default 20 ms
    assert watchdog.timeout == 0.02
    t = 0
    for _ in range(5000):
        watchdog.feed(t)
        t += int(rng.integers(0, 20 * MS + 1))
        assert not watchdog.command(t, np.ones(3))[1]
    assert watchdog.trips == 0 and watchdog.pop_events() == []


def test_command_watchdog_applies_the_configured_safe_torque() -> None:
    watchdog = CommandWatchdog(0.01, safe_torque=[0.5, -0.25])
    watchdog.feed(0)
    out, silent = watchdog.command(11 * MS, np.array([3.0, 4.0]))
    assert silent
    np.testing.assert_array_equal(out, [0.5, -0.25])
    out[0] = 9.0  # a copy: the configured torque is unchanged
    np.testing.assert_array_equal(watchdog.command(12 * MS, np.zeros(2))[0], [0.5, -0.25])
    scalar = CommandWatchdog(0.01, safe_torque=1.5)
    np.testing.assert_array_equal(scalar.command(0, np.zeros(3))[0], [1.5, 1.5, 1.5])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"timeout": 0.0}, "command_timeout"),
        ({"timeout": -1.0}, "command_timeout"),
        ({"timeout": float("inf")}, "command_timeout"),
        ({"safe_torque": [0.0, float("nan")]}, "safe_torque[1]"),
    ],
)
def test_command_watchdog_rejects_bad_settings(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError) as info:
        CommandWatchdog(**kwargs)
    assert info.value.name == name


# --- StateWatchdog ---------------------------------------------------------------------------


def test_state_watchdog_rejects_stale_and_out_of_order_stamps(rng: np.random.Generator) -> None:
    watchdog = StateWatchdog(0.005)
    stamps = np.cumsum(rng.integers(1, 2 * MS, 500))
    # Arrival delays: mostly small, some beyond the timeout; and repeats or reordered stamps.
    delays = np.where(rng.random(500) < 0.1, 6 * MS, rng.integers(0, 5 * MS + 1, 500))
    newest = None
    expected = {"accepted": 0, "out_of_order": 0, "stale": 0}
    for k, (stamp, delay) in enumerate(zip(stamps, delays, strict=True)):
        if k and rng.random() < 0.2:
            stamp = stamps[int(rng.integers(0, k))]  # a repeated or older stamp
        if newest is not None and stamp <= newest:
            kind = "out_of_order"
        elif delay > 5 * MS:
            kind = "stale"
        else:
            kind = "accepted"
            newest = stamp
        expected[kind] += 1
        assert watchdog.accept(int(stamp), int(stamp + delay)) == (kind == "accepted")
    assert {k: getattr(watchdog, k) for k in expected} == expected
    assert watchdog.last_stamp_ns == newest
    assert min(expected.values()) > 0  # every case exercised


def test_state_watchdog_expires_after_the_timeout_and_recovers() -> None:
    watchdog = StateWatchdog(0.01)
    assert watchdog.expired(0) and watchdog.pop_events() == []  # no state yet: not a transition
    assert watchdog.accept(1 * MS, 2 * MS)
    assert not watchdog.expired(12 * MS)  # exactly the timeout after the arrival
    assert watchdog.expired(12 * MS + 1)
    assert watchdog.expired(50 * MS)
    assert watchdog.accept(60 * MS, 61 * MS)
    assert not watchdog.expired(61 * MS)
    assert watchdog.pop_events() == [(TRIPPED, 12 * MS + 1, 2 * MS), (RECOVERED, 61 * MS, 2 * MS)]
    assert watchdog.trips == 1
    # Without an arrival time the stamps are the clock: no age check.
    clockless = StateWatchdog(0.01)
    assert clockless.accept(5 * MS) and not clockless.expired(15 * MS)
    assert clockless.expired(15 * MS + 1)
    with pytest.raises(ParameterError, match="state_timeout"):
        StateWatchdog(0.0)


def test_state_watchdog_rejects_future_stamps_and_moves_only_on_commit() -> None:
    watchdog = StateWatchdog(0.01)
    hour = 3600 * 1000 * MS
    assert not watchdog.check(hour, 0) and watchdog.future == 1  # an hour ahead
    assert watchdog.check(10 * MS, 0)  # exactly the tolerance ahead: accepted
    assert watchdog.last_stamp_ns is None and watchdog.accepted == 0  # checked, not moved
    assert watchdog.check(3 * MS, 2 * MS)  # a state that fails validation is never committed
    assert watchdog.accept(2 * MS, 2 * MS) and watchdog.last_stamp_ns == 2 * MS
    assert not watchdog.accept(2 * MS, 3 * MS) and watchdog.out_of_order == 1
    watchdog.reset()  # an activation: the stamp seen before blocks nothing after it
    assert watchdog.accept(1 * MS, 3 * MS) and watchdog.accepted == 2


# --- input checks ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("u", "fragment"),
    [
        ([1.0, np.nan], "non-finite values at [1]"),
        ([np.inf, -np.inf], "non-finite values at [0, 1]"),
        ([1.0], "has 1 values, expected 2"),
        ([1.0, 2.0, 3.0], "has 3 values, expected 2"),
        ([], "has 0 values, expected 2"),
        ([[1.0, 2.0]], "has shape (1, 2), expected (2,)"),
        (1.0, "has shape (), expected (2,)"),
        (["a", "b"], "not an array of numbers"),
    ],
)
def test_validate_command_names_the_problem(u: object, fragment: str) -> None:
    reason = validate_command(u, 2)
    assert reason is not None and "torque_command" in reason and fragment in reason


def test_validate_command_and_state_accept_finite_arrays(rng: np.random.Generator) -> None:
    for n in (1, 2, 7):
        assert validate_command(rng.normal(size=n) * 1e6, n) is None
        assert validate_command(list(rng.normal(size=n)), n) is None
        assert validate_state(rng.normal(size=2 * n), rng.normal(size=2 * n), 2 * n) is None


def test_validate_state_checks_both_arrays_against_the_names() -> None:
    good = [0.0, 0.1, 0.2, 0.3]
    assert "position has 3 values, expected 4" in validate_state(good[:3], good, 4)
    assert "velocity has 5 values, expected 4" in validate_state(good, [*good, 0.0], 4)
    assert "velocity has non-finite values at [2]" in validate_state(
        good, [0.0, 0.0, np.nan, 0.0], 4
    )
    assert "position" in validate_state([np.inf, 0, 0, 0], [np.nan, 0, 0, 0], 4)


# --- JointRange ------------------------------------------------------------------------------


def test_joint_range_rejects_exactly_the_positions_outside(rng: np.random.Generator) -> None:
    for _ in range(200):
        n = int(rng.integers(1, 5))
        q_min = rng.uniform(-3.0, 0.0, n)
        q_max = q_min + rng.uniform(1e-3, 4.0, n)
        joints = JointRange(q_min, q_max, n)
        q = rng.uniform(q_min - 1.0, q_max + 1.0)
        # Some positions exactly at a bound (inside).
        q = np.where(rng.random(n) < 0.2, q_min, np.where(rng.random(n) < 0.2, q_max, q))
        outside = (q < q_min) | (q > q_max)
        reason = joints.error(q)
        assert (reason is None) == (not outside.any())
        for i in range(n):
            assert (f"joint{i + 1} outside" in (reason or "")) == outside[i]
        if outside.any():
            with pytest.raises(ParameterError) as info:
                joints.check("goal_position", q)
            assert info.value.name == f"goal_position[{int(np.argmax(outside))}]"
        else:
            joints.check("goal_position", q)  # the bounds themselves are inside


def test_joint_range_checks_rows_at_once_and_names_the_first_row_outside(
    rng: np.random.Generator,
) -> None:
    """Rows of positions (a reference window's points): the reason of the first row outside."""
    for _ in range(100):
        n, rows = int(rng.integers(1, 4)), int(rng.integers(1, 25))
        q_min = rng.uniform(-3.0, 0.0, n)
        q_max = q_min + rng.uniform(1e-3, 4.0, n)
        joints = JointRange(q_min, q_max, n)
        q = rng.uniform(q_min - 0.2, q_max + 0.2, size=(rows, n))
        reasons = [joints.error(row) for row in q]
        first = next((r for r in reasons if r is not None), None)
        assert joints.error(q) == first


def test_joint_range_one_value_is_every_joints_and_bad_ranges_raise() -> None:
    joints = JointRange([-1.0], [2.0], 3)
    np.testing.assert_array_equal(joints.q_min, [-1.0] * 3)
    np.testing.assert_array_equal(joints.q_max, [2.0] * 3)
    for q_min, q_max, name in [
        ([0.0, 1.0], [1.0, 1.0], "joint_position_max[1]"),
        ([0.0], [float("inf")], "joint_position_max[0]"),
        ([0.0, 0.0, 0.0, 0.0], [1.0], "joint_position_min"),
    ]:
        with pytest.raises(ParameterError) as info:
            JointRange(q_min, q_max, 2)
        assert info.value.name == name
