"""The reference windows as the controller holds them (sea_trajectory.window), without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from sea_trajectory import make_profile
from sea_trajectory.window import (
    EXACT,
    EXTRAPOLATED,
    INTERPOLATED,
    ReferenceTrack,
    hermite_quintic,
)
from sea_trajectory.window_cdr import WindowDecoder, WindowEncoder, decode_window

DT_NS = 1_000_000


def polynomial_rows(coeffs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rows pos, vel, acc of per-joint polynomials ``coeffs`` (N, degree + 1) at times t."""
    rows = []
    for order in range(3):
        rows.append([np.polyval(np.polyder(c[::-1], order), t) for c in coeffs])
    return np.moveaxis(np.array(rows), -1, 0) if np.ndim(t) else np.array(rows)


def test_the_quintic_hermite_is_exact_for_quintics(rng):
    coeffs = rng.normal(size=(3, 6))  # three joints, degree 5 (lowest order first)
    h = 0.004
    lo, hi = polynomial_rows(coeffs, 0.0), polynomial_rows(coeffs, h)
    for s in rng.uniform(0.0, h, 10):
        np.testing.assert_allclose(
            hermite_quintic(*lo, *hi, h, s), polynomial_rows(coeffs, s), rtol=1e-9, atol=1e-9
        )


def test_interpolation_error_falls_as_the_sixth_power_of_the_spacing():
    """Off the grid, a smooth profile (nonic) is interpolated to O(h^6)."""
    profile = make_profile("nonic", [0.0, 0.0], [2.4, 2.6], duration=1.0)
    errors = []
    for h in (0.02, 0.01):
        t0 = 0.3
        lo, hi = profile.sample(t0, 2), profile.sample(t0 + h, 2)
        mid = hermite_quintic(*lo, *hi, h, h / 2)
        errors.append(np.abs(mid[0] - profile.sample(t0 + h / 2, 2)[0]).max())
    assert 40 < errors[0] / errors[1] < 100  # 2^6 = 64


def window(track: ReferenceTrack, stamp: int, profile, samples: int) -> None:
    times = stamp + DT_NS * np.arange(samples + 1)
    track.add(times, np.array([profile.sample(t * 1e-9, 2) for t in times]))


def test_every_state_within_a_late_window_gets_its_own_sample(rng):
    """The window of state k holds the samples of the next states: exact, not a stale one."""
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    track = ReferenceTrack(2)
    window(track, 100 * DT_NS, profile, 20)
    for k in range(101, 121):  # the windows of states 101..120 never came
        sample = track.sample(k * DT_NS)
        assert sample.how == EXACT
        np.testing.assert_array_equal(sample.rows[:3], profile.sample(k * DT_NS * 1e-9, 2))
        np.testing.assert_array_equal(sample.rows[3:], 0.0)
        track.drop_before(k * DT_NS)
    assert len(track) == 1


def test_extrapolation_is_bounded_and_can_be_refused():
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    track = ReferenceTrack(2, max_extrapolation=0.003)
    window(track, 0, profile, 5)  # samples for 0..5 ms
    last = profile.sample(0.005, 2)
    sample = track.sample(7 * DT_NS)
    assert sample.how == EXTRAPOLATED
    s = 0.002
    np.testing.assert_allclose(sample.rows[0], last[0] + s * last[1] + 0.5 * s * s * last[2])
    np.testing.assert_allclose(sample.rows[1], last[1] + s * last[2])
    assert track.sample(7 * DT_NS, exact=True) is None
    assert track.sample(5 * DT_NS, exact=True).how == EXACT
    assert track.sample(9 * DT_NS) is None  # 4 ms past the last: beyond the bound
    assert ReferenceTrack(2).sample(0) is None  # nothing held
    assert track.sample(-DT_NS) is None  # before every held sample


def test_a_newer_window_adds_its_new_samples_and_revises_none():
    track = ReferenceTrack(1)
    ones = np.ones((3, 3, 1))
    track.add(np.array([0, 1, 2]) * DT_NS, 0 * ones)
    track.add(np.array([1, 2, 3]) * DT_NS, ones)
    assert [track.sample(k * DT_NS).rows[0, 0] for k in range(4)] == [0.0, 0.0, 0.0, 1.0]
    track.add(np.array([0, 1]) * DT_NS, ones[:2])  # nothing new
    assert len(track) == 4
    assert track.sample(DT_NS - 500).how == EXACT  # within the tolerance of 1 us
    assert track.sample(DT_NS // 2).how == INTERPOLATED
    assert track.sample(DT_NS // 2, exact=True) is None
    capped = ReferenceTrack(1, capacity=4)
    for k in range(3):
        capped.add(np.array([2 * k, 2 * k + 1]) * DT_NS, ones[:2])
    assert len(capped) == 4 and capped.sample(0) is None  # the oldest went


@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_a_bad_extrapolation_bound_is_refused(bad):
    with pytest.raises(ValueError, match="max_extrapolation"):
        ReferenceTrack(2, max_extrapolation=bad)


# -- the wire format of a window -------------------------------------------------------------
def trajectory_message(names, stamp, offsets, samples, frame_id=""):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from sea_plant.ros_common import stamp_msg

    points = [
        JointTrajectoryPoint(
            positions=s[0].tolist(),
            velocities=s[1].tolist(),
            accelerations=s[2].tolist(),
            time_from_start=Duration(sec=o // 10**9, nanosec=o % 10**9),
        )
        for o, s in zip(offsets, samples, strict=True)
    ]
    msg = JointTrajectory(joint_names=names, points=points)
    msg.header.stamp = stamp_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("frame_id", ["", "base_link"])
def test_encoded_windows_are_what_rclpy_serializes(rng, n, frame_id):
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    names = [f"j{i}" * (i + 1) for i in range(n)]  # names of several lengths: padding
    offsets = [k * DT_NS for k in range(7)]
    encoder = WindowEncoder(names, offsets, frame_id)
    for stamp in (0, 1_234_567_891_011, -5 * DT_NS):
        samples = rng.normal(size=(7, 3, n))
        data = encoder.encode(stamp, samples)
        msg = trajectory_message(names, stamp, offsets, samples, frame_id)
        assert deserialize_message(data, JointTrajectory) == msg
        # Byte for byte but the padding (rclpy leaves it uninitialised, and pads past the end).
        expected = serialize_message(msg)
        assert len(expected) >= len(data) == len(serialize_message(msg)[: len(data)])
        assert decode_window(data).samples.tolist() == samples.tolist()


def test_decoded_windows_are_what_rclpy_serialized(rng):
    from rclpy.serialization import serialize_message

    names = ["joint2", "joint1"]
    offsets = [0, 3 * DT_NS, 10**9 + 7]
    samples = rng.normal(size=(3, 3, 2))
    msg = trajectory_message(names, 42 * DT_NS, offsets, samples, "world")
    msg.points[1].accelerations = []  # none: zeros
    msg.points[2].velocities = [1.0]  # a wrong size: NaN, for the caller to reject
    window = decode_window(serialize_message(msg), first=1)
    assert window.stamp_ns == 42 * DT_NS and window.joint_names == tuple(names)
    np.testing.assert_array_equal(window.times_ns, 42 * DT_NS + np.array(offsets))
    np.testing.assert_array_equal(window.sizes, [[2, 2, 2], [2, 2, 0], [2, 1, 2]])
    assert window.samples.shape == (2, 3, 2)
    np.testing.assert_array_equal(window.samples[0, :2], samples[1, :2])
    np.testing.assert_array_equal(window.samples[0, 2], 0.0)
    assert np.isnan(window.samples[1, 1]).all()
    np.testing.assert_array_equal(window.samples[1, [0, 2]], samples[2, [0, 2]])
    with pytest.raises(ValueError, match="JointTrajectory"):
        decode_window(serialize_message(msg)[:60])
    with pytest.raises(ValueError, match="CDR"):
        decode_window(b"\x07" * 40)


def test_the_stream_decoder_equals_the_full_decode(rng):
    """Windows of one layout take the fast path; any change falls back, and is learnt."""
    from rclpy.serialization import serialize_message

    decoder = WindowDecoder()
    offsets = [k * DT_NS for k in range(5)]
    encoder = WindowEncoder(["joint1", "joint2"], offsets)
    messages = [encoder.encode(k * DT_NS, rng.normal(size=(5, 3, 2))) for k in range(3)]
    other = trajectory_message(["joint1", "joint2"], 7, offsets[:2], rng.normal(size=(2, 3, 2)))
    other.points[1].accelerations = []
    messages += [serialize_message(other), serialize_message(other), messages[0]]
    bad = trajectory_message(["joint1", "joint2"], 8, offsets[:2], rng.normal(size=(2, 3, 2)))
    bad.points[0].positions = [0.0]  # another layout: a wrong size
    messages += [serialize_message(bad), serialize_message(bad)]
    for data in messages:
        for first in (0, 1):
            got, expected = decoder(data, first), decode_window(data, first)
            assert got.stamp_ns == expected.stamp_ns and got.joint_names == expected.joint_names
            for field in ("times_ns", "sizes", "samples"):
                np.testing.assert_array_equal(getattr(got, field), getattr(expected, field))
    with pytest.raises(ValueError, match="JointTrajectory"):
        decoder(messages[0][:50])
