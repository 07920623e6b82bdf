"""The CDR bytes of a reference window (a trajectory_msgs/JointTrajectory), without rclpy.

rclpy's (de)serialization of a ``JointTrajectory`` builds a Python object per point and per
field: at the default 21 points it cost the controller about 0.27 ms per message to
deserialize and another 0.1 ms to turn into arrays, and the trajectory node 0.09 ms to
serialize (``sea bench``'s figures, process time on this project's 2-vCPU machine), a good
part of a 1 ms period. A window has a fixed layout for fixed joint names and window length,
so :class:`WindowEncoder` writes only its stamp and its samples into a prepared buffer (one
numpy assignment), and :func:`decode_window` reads any JointTrajectory, with the samples
of its points as arrays, walking the CDR with ``struct`` (the points' values are read only
for the points asked for).

The layout (OMG CDR, XCDR1 as Fast DDS writes it; alignment from the body's start, after the
4-byte encapsulation header): ``header`` (stamp ``int32 sec, uint32 nanosec``; ``frame_id``
as a ``uint32`` length with the NUL, the bytes, 4-aligned), ``joint_names`` (``uint32``
count, then each name like ``frame_id``), ``points`` (``uint32`` count, then each point:
``positions``, ``velocities``, ``accelerations``, ``effort`` each a ``uint32`` count then
8-aligned float64s, and ``time_from_start`` ``int32 sec, uint32 nanosec``).
``tests/test_window.py`` checks both against rclpy's own serialization.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

from sea_plant.cdr import LITTLE_CDR, align, read_stamped_names, stamped_names_body

_HEADER = 4
_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}
_I32_U32 = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}
_NS = 1_000_000_000


class Window(NamedTuple):
    """A decoded JointTrajectory: its stamp, names and points' times and samples."""

    #: ``header.stamp``, ns.
    stamp_ns: int
    joint_names: tuple[str, ...]
    #: Time of each point, ``header.stamp + time_from_start`` (ns), shape (P,).
    times_ns: np.ndarray
    #: Point sizes: (positions, velocities, accelerations) counts of each point, shape (P, 3).
    sizes: np.ndarray
    #: Rows positions, velocities, accelerations of the points asked for (:func:`decode_window`
    #: ``first``), one row per name, zeros where a point has no accelerations: (P', 3, names).
    samples: np.ndarray


def decode_window(data: bytes, first: int = 0) -> Window:
    """Decode a serialized trajectory_msgs/JointTrajectory; samples of points ``first`` on.

    The samples are read only for the points from index ``first`` (a controller needs the
    points it does not hold yet); every point's times and sizes are read. A point whose
    positions or velocities do not have one value per name, or whose accelerations have
    neither that nor none, has NaN samples (the caller rejects it with its sizes).
    :class:`WindowDecoder` is the same, faster for a stream of windows of one layout.

    Raises
    ------
    ValueError
        The bytes are not a whole plain-CDR JointTrajectory.
    """
    return _checked(_decode, data, first)[0]


def _checked(decode, *args):
    try:
        return decode(*args)
    except (struct.error, UnicodeDecodeError, IndexError, ValueError) as exc:
        raise ValueError(f"not a JointTrajectory: {exc}") from None


class _Layout(NamedTuple):
    """Where the fields of one JointTrajectory layout are, to read the next ones directly."""

    size: int  # bytes of the message
    little: int
    prefix: bytes  # from frame_id's length to the points' count: the same names, counts
    counts: np.ndarray  # uint32 index (from the body's start) of each count, its value
    expected: np.ndarray
    doubles: np.ndarray  # float64 index of each value, (P, 3, N); -1: none (zero)
    times: np.ndarray  # int32 index of each time_from_start sec (nanosec follows)
    joint_names: tuple[str, ...]
    sizes: np.ndarray
    safe_doubles: np.ndarray  # doubles, with 0 for none
    zeros: np.ndarray  # (P, 3): the rows with no values
    bad: np.ndarray  # (P, 3): the rows with a wrong size (NaN)


def _decode(data: bytes, first: int, layout: bool = False) -> tuple[Window, _Layout | None]:
    little, stamp, names, pos = read_stamped_names(data)
    u32, i32_u32 = _U32[little], _I32_U32[little]
    f64 = np.dtype("<f8" if little else ">f8")
    n = len(names)
    (points,) = u32.unpack_from(data, _HEADER + pos)
    pos += 4
    prefix_end = pos
    times = np.empty(points, dtype=np.int64)
    sizes = np.empty((points, 3), dtype=np.int64)
    samples = np.zeros((max(points - first, 0), 3, n))
    counts, doubles, time_places = [], np.full((points, 3, n), -1, dtype=np.intp), []
    for k in range(points):
        for field in range(4):  # positions, velocities, accelerations, effort
            pos = align(pos, 4)
            (count,) = u32.unpack_from(data, _HEADER + pos)
            counts.append((pos // 4, count))
            pos = align(pos + 4, 8) if count else pos + 4
            if field < 3:
                sizes[k, field] = count
                if count == n:
                    doubles[k, field] = np.arange(pos // 8, pos // 8 + n)
                    if k >= first:
                        samples[k - first, field] = np.frombuffer(data, f64, count, _HEADER + pos)
                elif (count or field < 2) and k >= first:  # empty accelerations: zeros
                    samples[k - first, field] = np.nan
            pos += 8 * count
        pos = align(pos, 4)
        sec, nanosec = i32_u32.unpack_from(data, _HEADER + pos)
        time_places.append(pos // 4)
        times[k] = stamp + sec * _NS + nanosec
        pos += 8
    if _HEADER + pos > len(data):
        raise ValueError("truncated JointTrajectory CDR data")
    window = Window(stamp, names, times, sizes, samples)
    if not layout:
        return window, None
    places = np.array(counts, dtype=np.intp).reshape(-1, 2)
    return window, _Layout(
        _HEADER + pos,
        little,
        bytes(data[_HEADER + 8 : _HEADER + prefix_end]),
        places[:, 0],
        places[:, 1].astype(np.uint32),
        doubles,
        np.array(time_places, dtype=np.intp),
        window.joint_names,
        sizes,
        np.maximum(doubles, 0),
        sizes != n,
        (sizes != n) & ((sizes > 0) | (np.arange(3) < 2)),
    )


class WindowDecoder:
    """:func:`decode_window` for a stream of windows, fast for windows of one layout.

    A window with the layout of the previous one (the same size, frame id, names, point
    count and array sizes: checked on the bytes of every count) is read with a few numpy
    gathers at the places the previous one had them; any other is decoded in full, and its
    layout is kept for the next. The results are :func:`decode_window`'s.
    """

    def __init__(self) -> None:
        self._layout: _Layout | None = None

    def __call__(self, data: bytes, first: int = 0) -> Window:
        """The decoded window (see :func:`decode_window`)."""
        layout = self._layout
        if layout is not None and self._matches(layout, data):
            return self._fast(layout, data, first)
        window, self._layout = _checked(_decode, data, first, True)
        return window

    @staticmethod
    def _matches(layout: _Layout, data: bytes) -> bool:
        if len(data) < layout.size or data[1] != layout.little or data[0] != 0:
            return False
        end = _HEADER + 8 + len(layout.prefix)
        if data[_HEADER + 8 : end] != layout.prefix:
            return False
        u32 = np.frombuffer(data, "<u4" if layout.little else ">u4", (layout.size - 4) // 4, 4)
        return bool(np.array_equal(u32[layout.counts], layout.expected))

    @staticmethod
    def _fast(layout: _Layout, data: bytes, first: int) -> Window:
        end = "<" if layout.little else ">"
        sec, nanosec = _I32_U32[layout.little].unpack_from(data, _HEADER)
        stamp = sec * _NS + nanosec
        words = np.frombuffer(data, f"{end}u4", (layout.size - 4) // 4, 4)
        times = stamp + words[layout.times].astype(np.int64) * _NS + words[layout.times + 1]
        if np.any(words[layout.times] >= 2**31):  # negative seconds: int32
            secs = words[layout.times].astype(np.int64)
            times = stamp + (secs - (secs >= 2**31) * 2**32) * _NS + words[layout.times + 1]
        values = np.frombuffer(data, f"{end}f8", (layout.size - 4) // 8, 4)
        samples = values[layout.safe_doubles[first:]]
        if layout.zeros.any():
            # Empty accelerations are zeros; a wrong size reads NaN, as the full decode does.
            samples[layout.zeros[first:]] = 0.0
            samples[layout.bad[first:]] = np.nan
        return Window(stamp, layout.joint_names, times, layout.sizes, samples)


class WindowEncoder:
    """Writes reference windows of a fixed shape as the CDR bytes of a JointTrajectory.

    Parameters
    ----------
    joint_names : list of str
        ``joint_names`` of every window (N names).
    offsets_ns : sequence of int
        ``time_from_start`` of each point (ns), the same for every window.
    frame_id : str
        ``header.frame_id`` of every window.

    Notes
    -----
    The buffer is laid out once (names, counts, the points' ``time_from_start``); each
    :meth:`encode` writes the stamp and the float64s, positions, velocities and accelerations
    of every point, at their fixed places, in one numpy assignment. ``effort`` is empty.
    """

    def __init__(self, joint_names: list[str], offsets_ns, frame_id: str = "") -> None:
        n = len(joint_names)
        body = stamped_names_body(frame_id, joint_names)  # the stamp written by encode
        body += struct.pack("<I", len(offsets_ns))
        places = []  # index (in float64 units from the body's start) of each double
        for offset in offsets_ns:
            for field in range(4):
                count = n if field < 3 else 0
                body += bytes(align(len(body), 4) - len(body))
                body += struct.pack("<I", count)
                if count:
                    body += bytes(align(len(body), 8) - len(body))
                    places.extend(range(len(body) // 8, len(body) // 8 + n))
                    body += bytes(8 * n)
            body += bytes(align(len(body), 4) - len(body))
            body += struct.pack("<iI", *divmod(int(offset), _NS))
        self.n = n
        self.points = len(offsets_ns)
        self._buffer = bytearray(LITTLE_CDR) + body
        # Every double is 8-aligned from the body's start: one float64 view of the body.
        self._doubles = np.frombuffer(self._buffer, "<f8", len(body) // 8, _HEADER)
        self._places = np.array(places, dtype=np.intp)
        self._stamp = struct.Struct("<iI")

    def encode(self, stamp_ns: int, samples: np.ndarray) -> bytes:
        """The bytes of the window stamped ``stamp_ns`` (ns) with ``samples`` (P, 3, N)."""
        self._stamp.pack_into(self._buffer, _HEADER, *divmod(int(stamp_ns), _NS))
        self._doubles[self._places] = np.asarray(samples, dtype=float).reshape(-1)
        return bytes(self._buffer)
