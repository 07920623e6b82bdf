"""The CDR bytes of the loop's messages, free of rclpy: JointState and Float64MultiArray.

What a ``raw=True`` subscription hands over is decoded here without building a message object:
the stamp alone (:func:`joint_state_stamp_ns`, 12 bytes read), the fields the loop uses
(:func:`decode_joint_state`; :class:`JointStateDecoder` for a stream of one layout) or a
command's values (:class:`Float64ArrayDecoder`). :func:`read_stamped_names` reads the start
every message of the loop that carries names has (a std_msgs/Header, then a sequence of
strings): the reference windows' decoder (:mod:`sea_trajectory.window_cdr`) starts with it
too. :class:`JointStateEncoder` and :class:`Float64ArrayEncoder` write the messages of a fixed
layout (the same names, the same sizes) into prepared bytes, for a publisher's raw publish.

Why: in the running loop (cold caches, measured in-process with the controller's callback)
rclpy's conversion of a message costs 15-25 us each way and the generic walk of a JointState
15 us, where a period's whole budget for the controller is a few hundred.

The layout (OMG CDR, XCDR1 as Fast DDS writes it; alignment counts from the body's start,
after the 4-byte encapsulation header): a string is a ``uint32`` length (the NUL included)
and its bytes, 4-aligned; a sequence a ``uint32`` count, then its elements, float64s
8-aligned. The padding bytes are not defined (Fast DDS leaves what its buffer held): a
decoder reads past them, the encoders write zeros.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_CDR_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}
_CDR_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}

# Bytes before a CDR body: the encapsulation header (0x00, 0x00 big or 0x01 little endian, 2
# option bytes). Alignment counts from the body's start.
_CDR_HEADER = 4
#: The encapsulation header of little-endian plain CDR, what the encoders write.
LITTLE_CDR = b"\x00\x01\x00\x00"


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
    return _checked_joint_state(data, False)[0]


class StampedNames(NamedTuple):
    """The start of a message that begins with a std_msgs/Header and a sequence of strings."""

    #: 1 for little-endian CDR, 0 for big-endian.
    little: int
    #: ``header.stamp``, ns.
    stamp_ns: int
    names: tuple[str, ...]
    #: Offset of what follows, from the body's start (after the 4-byte encapsulation header).
    end: int


def read_stamped_names(data: bytes) -> StampedNames:
    """The stamp and the names (JointState ``name``, JointTrajectory ``joint_names``) of a message.

    The layout (OMG CDR, XCDR1 as Fast DDS writes it; alignment from the body's start): stamp
    ``int32 sec, uint32 nanosec``; ``frame_id`` (skipped) and each name a ``uint32`` length (the
    terminating NUL included) and the bytes, 4-aligned. Raises ValueError (not plain CDR) or
    struct.error / UnicodeDecodeError (out of the buffer, not UTF-8).
    """
    little = _cdr_little(data)
    u32 = _CDR_U32[little]
    sec, nanosec = _CDR_STAMP[little].unpack_from(data, _CDR_HEADER)
    pos = 8  # body offset after the stamp
    (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos = align(pos + 4 + size, 4)  # frame_id skipped
    (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
    pos += 4
    names = []
    for _ in range(count):
        (size,) = u32.unpack_from(data, _CDR_HEADER + pos)
        start = _CDR_HEADER + pos + 4
        names.append(data[start : start + size - 1].decode())
        pos = align(pos + 4 + size, 4)
    return StampedNames(little, sec * 1_000_000_000 + nanosec, tuple(names), pos)


class _StateLayout(NamedTuple):
    """Where the arrays of one JointState layout are, to read the next ones directly."""

    size: int  # bytes of the message
    little: int
    prefix: bytes  # from frame_id's length to the first position value: frame id, names
    values: struct.Struct  # from there to the end: the values and the counts between them
    counts: tuple[int, int, int]  # position, velocity, effort counts
    names: tuple[str, ...]


def _decode_joint_state(
    data: bytes, layout: bool = False
) -> tuple[JointStateView, _StateLayout | None]:
    little, stamp, names, pos = read_stamped_names(data)
    u32, end = _CDR_U32[little], "<" if little else ">"
    arrays, counts = [], []
    rest = end  # struct format of what follows the first count (and its padding)
    for field in range(3):
        pad = align(pos, 4) - pos
        (count,) = u32.unpack_from(data, _CDR_HEADER + pos + pad)
        after = align(pos + pad + 4, 8) if count else pos + pad + 4
        if field == 0:
            first = after
        else:
            rest += "x" * pad + "I" + "x" * (after - pos - pad - 4)
        pos = after
        arrays.append(struct.unpack_from(f"{end}{count}d", data, _CDR_HEADER + pos))
        rest += f"{count}d"
        counts.append(count)
        pos += 8 * count
    if _CDR_HEADER + pos > len(data):
        raise ValueError("truncated JointState CDR data")
    view = JointStateView(stamp, names, *arrays)
    if not layout:
        return view, None
    return view, _StateLayout(
        len(data),
        little,
        bytes(data[_CDR_HEADER + 8 : _CDR_HEADER + first]),
        struct.Struct(rest),
        tuple(counts),
        names,
    )


def _checked_joint_state(data: bytes, layout: bool) -> tuple[JointStateView, _StateLayout | None]:
    """:func:`_decode_joint_state`, its failures as ValueError."""
    try:
        return _decode_joint_state(data, layout)
    except (struct.error, UnicodeDecodeError) as exc:  # out of the buffer, or not UTF-8
        raise ValueError(f"not a JointState: {exc}") from None


class JointStateDecoder:
    """:func:`decode_joint_state` for a stream of states, fast for states of one layout.

    A state with the layout of the previous one (the same size, frame id, names and array
    sizes, padding included: compared on the bytes and on each count) is read with one
    ``struct`` call at the places the previous one had its values (about 2 us against 6,
    and its names are the previous tuple, so that a name lookup cached on them is one
    comparison); any other is decoded in full, and its layout is kept for the next. The
    results are :func:`decode_joint_state`'s.
    """

    def __init__(self) -> None:
        self._layout: _StateLayout | None = None

    def __call__(self, data: bytes) -> JointStateView:
        """The decoded state (see :func:`decode_joint_state`); raises ValueError."""
        layout = self._layout
        if (
            layout is not None
            and len(data) == layout.size
            and data[0] == 0
            and data[1] == layout.little
            and data[_CDR_HEADER + 8 : _CDR_HEADER + 8 + len(layout.prefix)] == layout.prefix
        ):
            p, v, e = layout.counts
            values = layout.values.unpack_from(data, _CDR_HEADER + 8 + len(layout.prefix))
            if values[p] == v and values[p + 1 + v] == e:
                sec, nanosec = _CDR_STAMP[layout.little].unpack_from(data, _CDR_HEADER)
                return JointStateView(
                    sec * 1_000_000_000 + nanosec,
                    layout.names,
                    values[:p],
                    values[p + 1 : p + 1 + v],
                    values[p + 2 + v :],
                )
        view, self._layout = _checked_joint_state(data, True)
        return view


class JointStateEncoder:
    """Writes sensor_msgs/JointState messages of fixed names as CDR bytes (little endian).

    Parameters
    ----------
    names : list of str
        ``name`` of every message; position, velocity and effort each carry one value per
        name.
    frame_id : str
        ``header.frame_id`` of every message.

    Notes
    -----
    The bytes are laid out once (frame id, names, counts); :meth:`encode` writes the stamp
    and the values at their fixed places with one ``struct`` call.
    """

    def __init__(self, names: list[str], frame_id: str = "") -> None:
        m = len(names)
        body = stamped_names_body(frame_id, names)  # the stamp written by encode
        fmt = "<"
        for field in range(3):  # position, velocity, effort
            pad = align(len(body), 4) - len(body)
            body += bytes(pad) + struct.pack("<I", m)
            pad8 = align(len(body), 8) - len(body) if m else 0
            body += bytes(pad8)
            if field == 0:
                self._start = _CDR_HEADER + len(body)
            else:
                fmt += "x" * pad + "I" + "x" * pad8
            body += bytes(8 * m)
            fmt += f"{m}d"
        self.names = tuple(names)
        self._buffer = bytearray(LITTLE_CDR) + body
        self._values = struct.Struct(fmt)
        self._m = m

    def encode(self, stamp_ns: int, position, velocity, effort) -> bytes:
        """The bytes of the state stamped ``stamp_ns`` (ns): each array one value per name."""
        _CDR_STAMP[1].pack_into(self._buffer, _CDR_HEADER, *divmod(int(stamp_ns), 1_000_000_000))
        m = self._m
        self._values.pack_into(self._buffer, self._start, *position, m, *velocity, m, *effort)
        return bytes(self._buffer)


class Float64ArrayEncoder:
    """Writes std_msgs/Float64MultiArray messages of one dimension as CDR bytes (little endian).

    Parameters
    ----------
    label : str
        ``layout.dim[0].label`` (size and stride: ``size``); ``data_offset`` is 0.
    size : int
        Values per message.
    """

    def __init__(self, label: str, size: int) -> None:
        body = bytearray(struct.pack("<I", 1))
        put_string(body, label)
        body += struct.pack("<III", size, size, 0)  # size, stride, data_offset
        body += struct.pack("<I", size)
        body += bytes((align(len(body), 8) - len(body)) if size else 0)
        self._prefix = LITTLE_CDR + bytes(body)
        self._values = struct.Struct(f"<{size}d")

    def encode(self, values) -> bytes:
        """The bytes of the message with ``data = values`` (``size`` floats)."""
        return self._prefix + self._values.pack(*values)


class Float64ArrayDecoder:
    """The ``data`` of serialized std_msgs/Float64MultiArray messages, fast for one layout.

    A message with the layout (the bytes before ``data``'s values, padding included) and the
    size of the previous one is read with one ``struct`` call; any other is walked in full
    (the layout's dimensions and ``data_offset`` are skipped: the loop's commands have one
    dimension, and the values are what is checked), and its layout is kept.
    """

    def __init__(self) -> None:
        self._layout: tuple[int, bytes, struct.Struct] | None = None

    def __call__(self, data: bytes) -> tuple[float, ...]:
        """``data`` of the message; raises ValueError when the bytes are not one."""
        layout = self._layout
        if layout is not None and len(data) == layout[0] and data[: len(layout[1])] == layout[1]:
            return layout[2].unpack_from(data, len(layout[1]))
        try:
            values, self._layout = self._decode(data)
        except (struct.error, UnicodeDecodeError) as exc:
            raise ValueError(f"not a Float64MultiArray: {exc}") from None
        return values

    @staticmethod
    def _decode(data: bytes) -> tuple[tuple[float, ...], tuple[int, bytes, struct.Struct]]:
        little = _cdr_little(data)
        u32, end = _CDR_U32[little], "<" if little else ">"
        (dims,) = u32.unpack_from(data, _CDR_HEADER)
        pos = 4
        for _ in range(dims):  # label, size, stride
            (length,) = u32.unpack_from(data, _CDR_HEADER + pos)
            pos = align(pos + 4 + length, 4) + 8
        pos += 4  # data_offset
        (count,) = u32.unpack_from(data, _CDR_HEADER + pos)
        pos = align(pos + 4, 8) if count else pos + 4
        values = struct.Struct(f"{end}{count}d")
        if _CDR_HEADER + pos + values.size > len(data):
            raise ValueError("truncated Float64MultiArray CDR data")
        start = _CDR_HEADER + pos
        return values.unpack_from(data, start), (len(data), bytes(data[:start]), values)


def stamped_names_body(frame_id: str, names: list[str]) -> bytearray:
    """What :func:`read_stamped_names` reads, written: a std_msgs/Header and a string sequence.

    The body (no encapsulation header) of a message that starts so, up to its names' end: the
    stamp's 8 bytes zero (an encoder writes them), ``frame_id``, then ``names``.
    """
    body = bytearray(8)
    put_string(body, frame_id)
    body += struct.pack("<I", len(names))
    for name in names:
        put_string(body, name)
    return body


def put_string(body: bytearray, text: str) -> None:
    """Append a CDR string (its length counts the NUL) and its padding to 4 bytes to ``body``.

    ``body`` starts at the body's start (after the encapsulation header): the alignment.
    """
    raw = text.encode() + b"\x00"
    body += struct.pack("<I", len(raw)) + raw
    body += bytes(align(len(body), 4) - len(body))


def _cdr_little(data: bytes) -> int:
    if len(data) < _CDR_HEADER + 8 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"not a plain CDR message (header {bytes(data[:4])!r})")
    return data[1]


def align(pos: int, size: int) -> int:
    """``pos`` rounded up to a multiple of ``size`` (CDR alignment of a ``size``-byte field)."""
    return (pos + size - 1) // size * size
