"""The recorder's MCAP writer: crash-safe chunks, write-error accounting (no rclpy import).

The files are what ``ros2 bag record -s mcap`` writes on Jazzy, so ``ros2 bag info/play``,
Foxglove, rosbags and mcap_ros2 all read them:

- header profile ``ros2``; one schema per message type, encoding ``ros2msg``, name
  ``pkg/msg/Type``, data the full definition text of :func:`bag_types.message_definition`;
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2's
  YAML, version 9 spelling) and ``topic_type_hash`` (RIHS01);
- messages in chunks closed after at most ``chunk_duration`` seconds of log time or
  ``chunk_size`` bytes and flushed to the operating system, so a recorder killed with SIGKILL
  leaves a file readable up to its last closed chunk (:class:`bag_reader.BagReader` reads such
  files, ``sea bag repair`` completes them);
- summary, statistics, chunk and metadata indexes written by :meth:`McapRecordWriter.close`;
- on a write error (a full disk: ENOSPC), the writer stops writing, truncates the file to its
  last complete chunk (still readable, without summary) and counts the messages it lost.

mcap's writer builds the records; this module decides when a chunk closes and what reached
the disk, which mcap's writer does not track.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from sea_bringup_scripts.bag_types import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    cdr_size,
    full_type_name,
    message_definition,
    offered_qos_yaml,
    type_hash,
)
from sea_plant.validation import ParameterError, check_scalar

PROFILE = "ros2"
#: The header's ``library`` of the suite's bags (the module's first name; kept so that every
#: recorded bag is recognised).
LIBRARY = "sea_bringup_scripts.mcap_io"
# Size of an MCAP Message record around its payload (opcode, length, channel id, sequence,
# two timestamps), used to bound a chunk by bytes.
_MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4}


@dataclass
class ChannelCounts:
    """Per-topic message counts of a recording.

    Attributes
    ----------
    received : int
        Messages handed to the recorder.
    written : int
        Messages in the file (in a complete chunk, or in the open chunk that :meth:`close`
        writes).
    lost : int
        Messages not in the file because of a write error (their chunk failed, or they came
        after the error). ``received - written - lost`` messages were malformed.
    """

    received: int = 0
    written: int = 0
    lost: int = 0


class _FileSink:
    """The output file without user-space buffering, knowing how many bytes reached it.

    mcap's writer batches its records, so each ``write`` is one chunk or a few records; going
    straight to ``os.write`` means that after an error no buffered tail can be written later
    (at close, when space may be back) behind a truncated record.
    """

    def __init__(self, path: str | Path) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.offset = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self.fd, view)
            self.offset += written
            view = view[written:]
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        """Nothing buffered here: the bytes are the operating system's already."""

    def truncate(self, offset: int) -> None:
        os.ftruncate(self.fd, offset)
        os.lseek(self.fd, offset, os.SEEK_SET)
        self.offset = offset

    def close(self) -> None:
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


@dataclass
class _Channel:
    id: int
    topic: str
    type_name: str
    sequence: int = 0


class McapRecordWriter:
    """Writer of serialized ROS 2 messages into an MCAP file that rosbag2 tools read.

    Parameters
    ----------
    path : str or Path
        Output file (overwritten).
    chunk_duration : float
        Log-time span of a chunk, s, in (0, 3600]: a chunk spans less. It is closed and written
        to the operating system before a message that comes this long after the chunk's first
        one, or by :meth:`flush_if_due`.
    chunk_size : int
        Largest uncompressed chunk, bytes, in [1024, 2**30].
    compression : {"lz4", "none"}
        Chunk compression.

    Raises
    ------
    OSError
        If the file cannot be created or its header written (e.g. a full disk at start).

    Notes
    -----
    Payloads are trimmed to their true CDR size (:func:`cdr_size`); a payload that is not a CDR
    encoding of its channel's type is counted as received but not written.

    Write errors: the first ``OSError`` of the file (ENOSPC on a full disk, EIO, EDQUOT, ...)
    stops the recording. It is kept in :attr:`error`; the file is truncated to the end of the
    last chunk written completely (readable by :class:`BagReader`, without summary); the
    messages of the failed chunk and every later one are counted as ``lost``; later calls
    return at once without touching the file (so the caller's callbacks stay fast), and
    :meth:`close` only closes the file. Nothing raises after the constructor.

    Not thread safe: call it from one thread (the recorder's executor).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_duration: float = 0.5,
        chunk_size: int = 1 << 20,
        compression: str = "lz4",
    ) -> None:
        duration_s = check_scalar("chunk_duration", chunk_duration, 0.0, 3600.0, lo_open=True)
        check_scalar("chunk_size", chunk_size, 1024, 2**30)
        if compression not in _COMPRESSION:
            raise ParameterError("compression", compression, "one of " + ", ".join(_COMPRESSION))
        self._chunk_duration_ns = int(duration_s * 1e9)
        self._chunk_size = int(chunk_size)
        self.path = Path(path)
        self._stream = _FileSink(path)  # closed by close()
        # Chunks are closed by this class (size and duration), never by mcap's own size check.
        self._writer = Writer(self._stream, chunk_size=2**62, compression=_COMPRESSION[compression])
        try:
            self._writer.start(profile=PROFILE, library=LIBRARY)
        except OSError as exc:
            self._stream.close()
            exc.filename = exc.filename or str(path)  # os.write does not name the file
            raise
        #: End of the last chunk written completely (where a write error truncates to), bytes.
        self._good_offset = self._stream.tell()
        self._error: OSError | None = None
        # Messages per topic in the open chunk: written if it is, lost if its write fails.
        self._in_chunk: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, _Channel] = {}
        self._topics: dict[str, int] = {}
        self._typestore = get_typestore(Stores.EMPTY)
        self._counts: dict[str, ChannelCounts] = {}
        self._chunk_start_ns: int | None = None
        self._chunk_bytes = 0
        self._closed = False

    @property
    def counts(self) -> dict[str, ChannelCounts]:
        """Received, written and lost message counts per topic (a copy)."""
        return {t: ChannelCounts(c.received, c.written, c.lost) for t, c in self._counts.items()}

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    @property
    def error(self) -> OSError | None:
        """The write error that stopped the recording, or None."""
        return self._error

    def error_text(self) -> str:
        """One line naming the file and the cause of :attr:`error` ("" without an error)."""
        if self._error is None:
            return ""
        code = errno.errorcode.get(self._error.errno or 0, "?")
        return (
            f"cannot write {self.path}: {self._error.strerror or self._error} ({code}); "
            f"recording stopped, file truncated to its last complete chunk "
            f"({self._good_offset} bytes)"
        )

    def _fail(self, exc: OSError) -> None:
        """Stop recording after a write error: count the open chunk lost, cut the file."""
        self._error = exc
        for topic, k in self._in_chunk.items():
            self._counts[topic].written -= k
            self._counts[topic].lost += k
        self._in_chunk.clear()
        try:
            # Drops the partial record and gives the space back.
            self._stream.truncate(self._good_offset)
        except OSError:
            pass  # the file then ends in a partial record, which BagReader stops before

    def add_channel(
        self, topic: str, type_name: str, offered_qos: Sequence[Mapping[str, object]] = ()
    ) -> int:
        """Register a topic and return its channel id.

        Parameters
        ----------
        topic : str
            Fully qualified topic name, e.g. ``/joint_states``.
        type_name : str
            ``pkg/msg/Type`` of its messages.
        offered_qos : sequence of mappings
            QoS offered by each publisher of the topic, see :func:`offered_qos_yaml`.
        """
        if topic in self._topics:
            raise ParameterError("topic", topic, "a topic not registered yet")
        full = full_type_name(type_name)
        if full not in self._schemas:
            definition = message_definition(full)
            self._typestore.register(get_types_from_msg(definition, full))
            self._schemas[full] = self._writer.register_schema(
                name=full, encoding=SCHEMA_ENCODING, data=definition.encode()
            )
        metadata = {
            "offered_qos_profiles": offered_qos_yaml(offered_qos),
            "topic_type_hash": type_hash(full),
        }
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding=MESSAGE_ENCODING,
            schema_id=self._schemas[full],
            metadata=metadata,
        )
        self._channels[channel_id] = _Channel(channel_id, topic, full)
        self._topics[topic] = channel_id
        self._counts[topic] = ChannelCounts()
        return channel_id

    def channel_id(self, topic: str) -> int | None:
        """Channel id of a registered topic, or None."""
        return self._topics.get(topic)

    def write(
        self,
        channel_id: int,
        data: bytes | memoryview,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> bool:
        """Write one serialized message; return whether it was written.

        Parameters
        ----------
        channel_id : int
            Id from :meth:`add_channel`.
        data : bytes or memoryview
            CDR data with encapsulation header (as a raw rclpy subscription hands it over).
        log_time_ns : int
            Receive time, ns.
        publish_time_ns : int, optional
            Publish time, ns; defaults to ``log_time_ns``.
        """
        channel = self._channels[channel_id]
        counts = self._counts[channel.topic]
        counts.received += 1
        if self._error is not None:
            counts.lost += 1
            return False
        try:
            size = cdr_size(data, channel.type_name, self._typestore)
        except ValueError:
            return False
        payload = bytes(memoryview(data)[:size])
        # A message chunk_duration or more after the chunk's first one starts the next chunk:
        # a chunk spans less than chunk_duration of log time.
        self.flush_if_due(log_time_ns)
        if self._error is not None:
            counts.lost += 1
            return False
        channel.sequence += 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=payload,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=channel.sequence,
        )
        counts.written += 1
        self._in_chunk[channel.topic] = self._in_chunk.get(channel.topic, 0) + 1
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time_ns
        self._chunk_bytes += size + _MESSAGE_RECORD_OVERHEAD
        if self._chunk_bytes >= self._chunk_size:
            self.flush()
        return self._error is None

    def flush_if_due(self, now_ns: int) -> None:
        """Close the open chunk if it spans ``chunk_duration`` up to ``now_ns`` (log time, ns)."""
        if self._chunk_start_ns is not None and (
            now_ns - self._chunk_start_ns >= self._chunk_duration_ns
        ):
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if any) and write it to the operating system.

        A write error stops the recording (see the class notes); nothing is raised.
        """
        self._chunk_start_ns = None
        self._chunk_bytes = 0
        if self._error is not None:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            self._fail(exc)
            return
        self._good_offset = self._stream.tell()
        self._in_chunk.clear()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record (string keys and values); skipped after a write error.

        The open chunk is written first, so that the record follows every message so far.
        """
        self.flush()
        if self._error is not None:
            return
        try:
            self._writer.add_metadata(name, dict(data))
        except OSError as exc:
            self._fail(exc)
            return
        self._good_offset = self._stream.tell()

    def close(self) -> None:
        """Write the summary (schemas, channels, statistics, indexes) and close the file.

        After a write error (before or during the summary) the file is only closed, ending
        with its last complete chunk. Idempotent; nothing is raised.
        """
        if self._closed:
            return
        self._closed = True
        self.flush()
        try:
            if self._error is None:
                self._writer.finish()
        except OSError as exc:
            self._fail(exc)
        finally:
            self._stream.close()

    def __enter__(self) -> McapRecordWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
