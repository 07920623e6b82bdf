"""Decoding of serialized (CDR) sensor_msgs/JointState messages, free of rclpy.

What a ``raw=True`` subscription hands over is decoded here without building a message object:
the stamp alone (:func:`joint_state_stamp_ns`, 12 bytes read) or the fields the loop uses
(:func:`decode_joint_state`).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_CDR_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}
_CDR_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}

# Bytes before a CDR body: the encapsulation header (0x00, 0x00 big or 0x01 little endian, 2
# option bytes). Alignment counts from the body's start.
_CDR_HEADER = 4


class JointStateView(NamedTuple):
    """The fields of a sensor_msgs/JointState the loop uses, decoded from its CDR bytes.

    ``stamp_ns`` is ``header.stamp`` in integer nanoseconds; the sequences are tuples.
    """

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


def joint_state_stamp_ns(data: bytes) -> int:
    """``header.stamp`` (ns) of a serialized (CDR) sensor_msgs/JointState; reads 12 bytes.

    Any message that starts with a std_msgs/Header has its stamp there. Raises ValueError.
    """
    sec, nanosec = _CDR_STAMP[_cdr_little(data)].unpack_from(data, _CDR_HEADER)
    return sec * 1_000_000_000 + nanosec


def decode_joint_state(data: bytes) -> JointStateView:
    """Decode a serialized (CDR, as a ``raw=True`` subscription gives) sensor_msgs/JointState.

    About 3 times cheaper (6 vs 18 us, 2 joints) than rclpy's deserialization into a message
    object, which builds every field (and the frame id) through the C type support. The layout
    (OMG CDR, XCDR1 as Fast DDS writes it): stamp ``int32 sec, uint32 nanosec``; ``frame_id``
    and each name a ``uint32`` length (the terminating NUL included) and the bytes, 4-aligned;
    each float64 array a ``uint32`` count, then 8-aligned doubles.

    Raises
    ------
    ValueError
        The bytes are not a whole JointState.
    """
    try:
        return _decode_joint_state(data)
    except (struct.error, UnicodeDecodeError) as exc:  # out of the buffer, or not UTF-8
        raise ValueError(f"not a JointState: {exc}") from None


def _decode_joint_state(data: bytes) -> JointStateView:
    little = _cdr_little(data)
    u32, end = _CDR_U32[little], "<" if little else ">"
    sec, nanosec = _CDR_STAMP[little].unpack_from(data, _CDR_HEADER)
    pos = 8  # body offset after the stamp
    (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos = _align(pos + 4 + size, 4)  # frame_id skipped
    (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos += 4
    names = []
    for _ in range(count):
        (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
        start = _CDR_HEADER + pos + 4
        names.append(data[start : start + size - 1].decode())
        pos = _align(pos + 4 + size, 4)
    arrays = []
    for _ in range(3):
        pos = _align(pos, 4)
        (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
        pos = _align(pos + 4, 8) if count else pos + 4
        arrays.append(struct.unpack_from(f"{end}{count}d", data, _CDR_HEADER + pos))
        pos += 8 * count
    if _CDR_HEADER + pos > len(data):
        raise ValueError("truncated JointState CDR data")
    return JointStateView(sec * 1_000_000_000 + nanosec, tuple(names), *arrays)


def _cdr_little(data: bytes) -> int:
    if len(data) < _CDR_HEADER + 8 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"not a plain CDR message (header {bytes(data[:4])!r})")
    return data[1]


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size
