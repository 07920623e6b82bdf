"""The CDR codecs of the loop's messages (:mod:`sea_plant.cdr`) against rclpy's own."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from sea_plant.cdr import (
    Float64ArrayDecoder,
    Float64ArrayEncoder,
    JointStateDecoder,
    JointStateEncoder,
    decode_joint_state,
    joint_state_stamp_ns,
)
from sea_plant.ros_common import stamp_ns


def random_joint_state(rng, n: int | None = None) -> JointState:
    n = int(rng.integers(0, 6)) if n is None else n
    msg = JointState(name=[f"{'j' * int(rng.integers(0, 8))}{i}" for i in range(n)])
    msg.header.stamp.sec = int(rng.integers(0, 2**31))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    msg.header.frame_id = "f" * int(rng.integers(0, 9))
    msg.position = rng.normal(size=int(rng.choice([0, n]))).tolist()
    msg.velocity = rng.normal(size=int(rng.integers(0, n + 2))).tolist()
    msg.effort = rng.normal(size=int(rng.integers(0, 5))).tolist()
    return msg


def assert_view_is(view, msg: JointState) -> None:
    assert view.stamp_ns == stamp_ns(msg.header.stamp)
    assert list(view.name) == list(msg.name)
    for field in ("position", "velocity", "effort"):
        np.testing.assert_array_equal(getattr(view, field), getattr(msg, field))


def test_decode_joint_state_equals_rclpy_deserialization(rng):
    for _ in range(200):
        msg = random_joint_state(rng)
        data = serialize_message(msg)
        assert_view_is(decode_joint_state(data), msg)
        assert joint_state_stamp_ns(data) == stamp_ns(msg.header.stamp)


def test_decode_joint_state_rejects_what_is_not_one(rng):
    msg = random_joint_state(rng)
    msg.effort = [1.0, 2.0]
    data = serialize_message(msg)
    decoder = JointStateDecoder()
    decoder(data)  # its layout is the one cached
    for decode in (decode_joint_state, decoder):
        with pytest.raises(ValueError):
            decode(data[: len(data) - 16])  # the last array cut short
        with pytest.raises(ValueError):
            decode(b"\x00\x07" + data[2:])  # not plain CDR
    with pytest.raises(ValueError):
        joint_state_stamp_ns(data[:6])


def test_state_decoder_on_a_stream_equals_the_full_decode(rng):
    """Runs of one layout with new values, then another layout, changed padding, sizes."""
    decoder = JointStateDecoder()
    for _ in range(60):
        msg = random_joint_state(rng)
        for _ in range(int(rng.integers(1, 6))):  # the same layout, new stamps and values
            msg.header.stamp.sec = int(rng.integers(0, 2**31))
            msg.position = rng.normal(size=len(msg.position)).tolist()
            msg.velocity = rng.normal(size=len(msg.velocity)).tolist()
            msg.effort = rng.normal(size=len(msg.effort)).tolist()
            data = serialize_message(msg)
            assert decoder(data) == decode_joint_state(data)
            assert_view_is(decoder(data), msg)
        # Other names of the same lengths: the same layout but for the names' bytes.
        if msg.name:
            msg.name = ["x" + msg.name[0][1:], *msg.name[1:]]
            data = serialize_message(msg)
            assert_view_is(decoder(data), msg)
        # The same size, another array split (a velocity moved to effort): read anew.
        if msg.velocity:
            msg.effort = [*msg.effort, msg.velocity[-1]]
            msg.velocity = msg.velocity[:-1]
            data = serialize_message(msg)
            assert_view_is(decoder(data), msg)
        # Other padding bytes (undefined in CDR): the same values.
        data = bytearray(serialize_message(msg))
        name_end = 4 + 8 + 4 + len(msg.header.frame_id) + 1  # frame_id's first padding byte
        if name_end % 4:
            data[name_end] ^= 0xFF
            assert_view_is(decoder(bytes(data)), msg)


def test_state_encoder_writes_what_rclpy_reads(rng):
    for n in (0, 1, 2, 4):
        msg = random_joint_state(rng, n)
        encoder = JointStateEncoder(list(msg.name), msg.header.frame_id)
        decoder = JointStateDecoder()
        for _ in range(3):
            values = rng.normal(size=(3, n))
            stamp = int(rng.integers(0, 2**31 * 10**9))
            data = encoder.encode(stamp, *values)
            back = deserialize_message(data, JointState)
            assert stamp_ns(back.header.stamp) == stamp
            assert list(back.name) == list(msg.name)
            assert back.header.frame_id == msg.header.frame_id
            for field, row in zip(("position", "velocity", "effort"), values, strict=True):
                np.testing.assert_array_equal(getattr(back, field), row)
            assert decoder(data) == decode_joint_state(data)
            assert data == serialize_message(back)[:4] + data[4:]  # one encapsulation


def random_array(rng) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(
            label="d" * int(rng.integers(0, 9)),
            size=int(rng.integers(0, 9)),
            stride=int(rng.integers(0, 9)),
        )
        for _ in range(int(rng.integers(0, 3)))
    ]
    msg.layout.data_offset = int(rng.integers(0, 4))
    msg.data = rng.normal(size=int(rng.integers(0, 6))).tolist()
    return msg


def test_array_decoder_reads_what_rclpy_writes_on_a_stream(rng):
    decoder = Float64ArrayDecoder()
    for _ in range(100):
        msg = random_array(rng)
        for _ in range(int(rng.integers(1, 4))):  # the same layout, new values
            msg.data = rng.normal(size=len(msg.data)).tolist()
            np.testing.assert_array_equal(decoder(serialize_message(msg)), msg.data)
    data = serialize_message(msg)
    for bad in (data[:6], data[: len(data) - 4] if msg.data else data[:-5], b"\x00\x07" + data[2:]):
        with pytest.raises(ValueError):
            Float64ArrayDecoder()(bad)


@pytest.mark.parametrize("size", [0, 1, 2, 5])
def test_array_encoder_writes_what_rclpy_reads(rng, size):
    encoder, decoder = Float64ArrayEncoder("motors", size), Float64ArrayDecoder()
    for _ in range(3):
        values = rng.normal(size=size)
        data = encoder.encode(values)
        back = deserialize_message(data, Float64MultiArray)
        np.testing.assert_array_equal(back.data, values)
        assert [(d.label, d.size, d.stride) for d in back.layout.dim] == [("motors", size, size)]
        assert back.layout.data_offset == 0
        np.testing.assert_array_equal(decoder(data), values)
