"""MCAP recording and reading of the SEA closed loop (no rclpy import).

The files are what ``ros2 bag record -s mcap`` writes on Jazzy, so ``ros2 bag info/play``,
Foxglove, rosbags and mcap_ros2 all read them:

- header profile ``ros2``; one schema per message type, encoding ``ros2msg``, name
  ``pkg/msg/Type``, data the full definition text of :func:`message_definition`;
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2's
  YAML, version 9 spelling) and ``topic_type_hash`` (RIHS01);
- messages in chunks closed after at most ``chunk_duration`` seconds of log time or
  ``chunk_size`` bytes and flushed to the operating system, so a recorder killed with SIGKILL
  leaves a file readable up to its last closed chunk (:class:`BagReader` reads such files);
- summary, statistics, chunk and metadata indexes written by :meth:`McapRecordWriter.close`;
- on a write error (a full disk: ENOSPC), the writer stops writing, truncates the file to its
  last complete chunk (still readable, without summary) and counts the messages it lost.

Reading (:class:`BagReader`, :func:`read_bag`, :func:`load_run`) uses rosbags, with a type
store built from the definitions stored in the bag itself, and mcap's stream reader for files
without a footer.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import re
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np
import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from sea_plant.validation import ParameterError, check_scalar

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = "sea_bringup_scripts.mcap_io"
#: Separator line between the definitions in a ``ros2msg`` schema (rosbag2, 80 '=').
DEFINITION_SEPARATOR = "=" * 80

MCAP_MAGIC = b"\x89MCAP0\r\n"
# rosbag2's regular expression for the field types of a .msg text
# (rosbag2_cpp/message_definitions/local_message_definition_source.cpp).
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
    }
)
# Size of an MCAP Message record around its payload (opcode, length, channel id, sequence,
# two timestamps), used to bound a chunk by bytes.
_MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4}

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
REFERENCE_TYPE = "trajectory_msgs/msg/JointTrajectory"
TORQUE_COMMAND_TYPE = "std_msgs/msg/Float64MultiArray"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def _split_type_name(type_name: str) -> tuple[str, str, str]:
    """Return ``(package, interface, name)`` of ``pkg/msg/Type`` or ``pkg/Type``."""
    parts = type_name.split("/")
    if len(parts) == 2 and all(parts):
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    raise ParameterError("type_name", type_name, "'pkg/msg/Type' or 'pkg/Type'")


def full_type_name(type_name: str) -> str:
    """Return the ``pkg/msg/Type`` spelling of ``pkg/msg/Type`` or ``pkg/Type``."""
    return "/".join(_split_type_name(type_name))


def _interface_file(type_name: str, suffix: str) -> Path:
    """Path of the ``.msg`` or ``.json`` file of a type under its package's share directory."""
    package, interface, name = _split_type_name(type_name)
    try:
        share = Path(get_package_share_directory(package, print_warning=False))
    except (PackageNotFoundError, OSError) as exc:
        # OSError: AMENT_PREFIX_PATH unset; both mean the prefix path does not hold the package.
        raise LookupError(
            f"package of {type_name!r} not found via AMENT_PREFIX_PATH: {exc}"
        ) from exc
    path = share / interface / f"{name}{suffix}"
    if not path.is_file():
        raise LookupError(f"no {suffix} file for {type_name!r}: {path} does not exist")
    return path


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text as ``pkg/Type``, sorted like rosbag2's std::set."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        type_ = match.group(1)
        if type_ in _PRIMITIVE_TYPES:
            continue
        deps.add(type_ if "/" in type_ else f"{package}/{type_}")
    return sorted(deps)


@functools.cache
def message_definition(type_name: str) -> str:
    """Return the full ``ros2msg`` definition text of a message type, as rosbag2 builds it.

    The text is the root type's ``.msg`` file, then for each dependency (depth first, in sorted
    order, each type once) a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's
    ``.msg`` text, recursively. The files are read from ``<prefix>/share/<pkg>/msg/`` of the
    first prefix of ``AMENT_PREFIX_PATH`` that holds the package.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``), e.g. ``sensor_msgs/msg/JointState``.

    Returns
    -------
    str
        The concatenated definition, the data of an MCAP schema with encoding ``ros2msg``.

    Raises
    ------
    ParameterError
        If ``type_name`` is not of the form ``pkg/msg/Type``.
    LookupError
        If the package or its ``.msg`` file is not found.
    """
    seen: set[str] = set()

    def append_recursive(name: str) -> str:
        package = _split_type_name(name)[0]
        text = _interface_file(name, ".msg").read_text()
        for dep in _msg_dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                text += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + append_recursive(dep)
        return text

    return append_recursive(type_name)


@functools.cache
def type_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of a message type from its ``.json`` type description.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).

    Returns
    -------
    str
        ``RIHS01_<64 hex digits>``, the value rosbag2 stores as channel metadata
        ``topic_type_hash``.
    """
    full = full_type_name(type_name)
    description = json.loads(_interface_file(full, ".json").read_text())
    for entry in description["type_hashes"]:
        if entry["type_name"] == full:
            return entry["hash_string"]
    raise LookupError(f"no type hash for {full!r} in its .json type description")


def typestore_for(type_names: Sequence[str]) -> Typestore:
    """Return a rosbags type store holding the given types, parsed from :func:`message_definition`.

    Parameters
    ----------
    type_names : sequence of str
        ``pkg/msg/Type`` names.
    """
    store = get_typestore(Stores.EMPTY)
    for name in type_names:
        full = full_type_name(name)
        store.register(get_types_from_msg(message_definition(full), full))
    return store


def cdr_size(data: bytes | memoryview, type_name: str, typestore: Typestore) -> int:
    """Return the true size in bytes of a CDR-serialized message, encapsulation header included.

    Serialized buffers made by rclpy (``serialize_message``, and therefore bytes republished with
    ``publisher.publish(bytes)``) reserve worst-case alignment for empty float64 sequences and
    carry 4-12 uninitialised bytes past the end of the CDR data; rosbags rejects a message with
    more than 3 such bytes ("CDR message size mismatch"). Walking the data with the type's
    deserializer gives the end of the CDR data.

    Parameters
    ----------
    data : bytes or memoryview
        CDR data with its 4-byte encapsulation header.
    type_name : str
        ``pkg/msg/Type`` registered in ``typestore``.
    typestore : rosbags Typestore
        Type store holding the type, see :func:`typestore_for`.

    Raises
    ------
    ValueError
        If ``data`` is not a CDR encoding of ``type_name``.
    """
    view = memoryview(data)
    if len(view) < 4 or bytes(view[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise ValueError(f"{type_name}: not a CDR encapsulation header: {bytes(view[:4])!r}")
    msgdef = typestore.get_msgdef(type_name)
    func = msgdef.deserialize_cdr_le if view[1] else msgdef.deserialize_cdr_be
    try:
        _, end = func(view[4:], 0, msgdef.cls, typestore)
    except (SerdeError, struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
        raise ValueError(f"{type_name}: malformed CDR data: {exc!r}") from exc
    if 4 + end > len(view):
        raise ValueError(f"{type_name}: CDR data truncated ({len(view)} < {4 + end} bytes)")
    return 4 + end


def offered_qos_yaml(profiles: Sequence[Mapping[str, object]]) -> str:
    """Serialize offered QoS profiles as rosbag2's ``offered_qos_profiles`` YAML (Jazzy).

    Parameters
    ----------
    profiles : sequence of mappings
        One mapping per publisher with rosbag2's keys in its order: ``history`` (``keep_last``,
        ...), ``depth``, ``reliability`` (``reliable``, ``best_effort``, ...), ``durability``
        (``volatile``, ``transient_local``, ...), ``deadline``, ``lifespan`` (``{sec, nsec}``),
        ``liveliness`` (``automatic``, ...), ``liveliness_lease_duration`` (``{sec, nsec}``) and
        ``avoid_ros_namespace_conventions`` (bool).

    Returns
    -------
    str
        A YAML block sequence, or ``""`` for no profile (rosbag2's value for an empty list).
    """
    if not profiles:
        return ""
    return yaml.safe_dump([dict(p) for p in profiles], sort_keys=False).strip()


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


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag.

    Attributes
    ----------
    name : str
        Topic name as recorded.
    type_name : str
        ``pkg/msg/Type``.
    message_count : int
        Messages on the topic.
    offered_qos : tuple of rosbags ``Qos``
        QoS offered by the recorded publishers (empty when the bag has none).
    """

    name: str
    type_name: str
    message_count: int
    offered_qos: tuple[Qos, ...]


@dataclass(frozen=True)
class RawMessage:
    """A serialized message of a bag: topic, ``pkg/msg/Type``, log time (ns) and CDR bytes."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class BagMessage:
    """A decoded message of a bag: topic, log time (ns) and the rosbags message object."""

    topic: str
    log_time_ns: int
    msg: object


def is_complete(path: str | Path) -> bool:
    """Whether an MCAP file ends with its closing magic (was closed, not killed)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


class BagReader:
    """Reader of an MCAP bag, complete or cut off by a killed recorder.

    A complete file is read with rosbags' AnyReader (messages in log-time order, 80k-100k
    messages/s decoded); a file without footer is read record by record with mcap's stream
    reader up to its last complete chunk (messages in file order). Messages are decoded with a
    type store built from the bag's own ``ros2msg`` definitions.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.

    Examples
    --------
    >>> with BagReader("run.mcap") as bag:  # doctest: +SKIP
    ...     for m in bag.messages(["/joint_states"]):
    ...         print(m.log_time_ns, m.msg.position)
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no bag file {self.path}")
        self.complete = is_complete(self.path)
        self._any: AnyReader | None = None
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.typestore: Typestore = get_typestore(Stores.EMPTY)

    def open(self) -> None:
        """Read the bag's topics, definitions and metadata records."""
        if self.complete:
            self._any = AnyReader([self.path])
            self._any.open()
            self.typestore = self._any.typestore
            for name, info in self._any.topics.items():
                qos = ()
                if info.connections:
                    qos = tuple(info.connections[0].ext.offered_qos_profiles)
                self.topics[name] = TopicInfo(name, info.msgtype, info.msgcount, qos)
            with open(self.path, "rb") as f:
                for record in make_reader(f).iter_metadata():
                    self.metadata[record.name] = dict(record.metadata)
        else:
            self._scan_truncated()

    def close(self) -> None:
        """Release the file."""
        if self._any is not None:
            self._any.close()
            self._any = None

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _records(self) -> Iterator[Schema | Channel | Message | Metadata]:
        """Records of a file without footer, up to the first incomplete one."""
        with open(self.path, "rb") as f:
            records = StreamReader(f).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except (McapError, EOFError, ValueError, OSError):
                    # The file ends inside a record: what came before it is all there is.
                    return
                if isinstance(record, (Schema, Channel, Message, Metadata)):
                    yield record

    def _scan_truncated(self) -> None:
        schemas: dict[int, str] = {}
        channels: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        for record in self._records():
            if isinstance(record, Schema):
                schemas[record.id] = record.name
                self.typestore.register(get_types_from_msg(record.data.decode(), record.name))
            elif isinstance(record, Channel):
                channels[record.id] = record
                counts.setdefault(record.id, 0)
            elif isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            else:
                self.metadata[record.name] = dict(record.metadata)
        for cid, channel in channels.items():
            qos = tuple(parse_qos(channel.metadata.get("offered_qos_profiles", "")))
            self.topics[channel.topic] = TopicInfo(
                channel.topic, schemas[channel.schema_id], counts[cid], qos
            )

    def raw_messages(self, topics: Sequence[str] | None = None) -> Iterator[RawMessage]:
        """Iterate over the serialized messages, optionally of some topics only."""
        if self.complete:
            if self._any is None:
                raise RuntimeError("BagReader is not open")
            conns = [c for c in self._any.connections if topics is None or c.topic in topics]
            if not conns:
                return
            for conn, log_time, data in self._any.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, log_time, bytes(data))
            return
        channels: dict[int, tuple[str, str]] = {}
        schemas: dict[int, str] = {}
        for record in self._records():
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas[record.schema_id])
            elif isinstance(record, Message):
                topic, type_name = channels[record.channel_id]
                if topics is None or topic in topics:
                    yield RawMessage(topic, type_name, record.log_time, record.data)

    def messages(self, topics: Sequence[str] | None = None) -> Iterator[BagMessage]:
        """Iterate over the decoded messages, optionally of some topics only."""
        deserialize = self.typestore.deserialize_cdr
        for raw in self.raw_messages(topics):
            yield BagMessage(raw.topic, raw.log_time_ns, deserialize(raw.data, raw.type_name))


def read_bag(path: str | Path, topics: Sequence[str] | None = None) -> dict[str, list[tuple]]:
    """Read a whole bag into memory.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.
    topics : sequence of str, optional
        Topics to read; all by default.

    Returns
    -------
    dict
        ``{topic: [(log_time_ns, msg), ...]}`` with rosbags message objects, in log-time order.
    """
    out: dict[str, list[tuple]] = {}
    with BagReader(path) as bag:
        for name in bag.topics:
            if topics is None or name in topics:
                out[name] = []
        for m in bag.messages(topics):
            out[m.topic].append((m.log_time_ns, m.msg))
    return out


@dataclass(frozen=True)
class DiagnosticRecord:
    """One DiagnosticStatus of a recorded DiagnosticArray.

    Attributes
    ----------
    time : float
        Log time, s since :attr:`RunData.start_time_ns`.
    stamp : float
        ``header.stamp`` of the array, s.
    name, message, hardware_id : str
        DiagnosticStatus fields.
    level : int
        0 OK, 1 WARN, 2 ERROR, 3 STALE.
    values : dict of str to str
        The key/value pairs.
    """

    time: float
    stamp: float
    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]


def _empty(n: int) -> np.ndarray:
    return np.empty((0, n))


@dataclass
class RunData:
    """Arrays of a recorded closed-loop run, for analysis.

    Times ``*_time`` are log (receive) times in s since ``start_time_ns``, the earliest log time
    of the bag; ``*_stamp`` are the messages' ``header.stamp`` in s (sim time in lockstep mode).
    A joint_states/reference field left empty in a message is a row of NaN.

    Attributes
    ----------
    start_time_ns : int
        Earliest log time of the bag, ns (0 for an empty bag).
    joint_names : list of str
        The 2N names of joint_states (joint1..N, then motor1..N).
    joint_states_time, joint_states_stamp : ndarray, shape (K,)
        Log time and header stamp of every joint_states message, s.
    position, velocity, effort : ndarray, shape (K, 2N)
        rad, rad/s, N m.
    reference_joint_names : list of str
        The N names of the reference.
    reference_time, reference_stamp : ndarray, shape (K_r,)
        s.
    reference_position, reference_velocity, reference_acceleration : ndarray, shape (K_r, N)
        First trajectory point, rad, rad/s, rad/s^2.
    torque_command_time : ndarray, shape (K_u,)
        s.
    torque_command : ndarray, shape (K_u, N)
        N m.
    clock_time, clock : ndarray, shape (K_c,)
        Log time and value of /clock, s (empty when not recorded).
    diagnostics : list of DiagnosticRecord
        Every status of every diagnostics message, in order.
    """

    start_time_ns: int = 0
    joint_names: list[str] = field(default_factory=list)
    joint_states_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    joint_states_stamp: np.ndarray = field(default_factory=lambda: np.empty(0))
    position: np.ndarray = field(default_factory=lambda: _empty(0))
    velocity: np.ndarray = field(default_factory=lambda: _empty(0))
    effort: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_joint_names: list[str] = field(default_factory=list)
    reference_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    reference_stamp: np.ndarray = field(default_factory=lambda: np.empty(0))
    reference_position: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_velocity: np.ndarray = field(default_factory=lambda: _empty(0))
    reference_acceleration: np.ndarray = field(default_factory=lambda: _empty(0))
    torque_command_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    torque_command: np.ndarray = field(default_factory=lambda: _empty(0))
    clock_time: np.ndarray = field(default_factory=lambda: np.empty(0))
    clock: np.ndarray = field(default_factory=lambda: np.empty(0))
    diagnostics: list[DiagnosticRecord] = field(default_factory=list)


def _find_topic(
    topics: Mapping[str, TopicInfo], base: str, type_name: str, namespace: str | None
) -> str | None:
    """Name of the topic ``<namespace>/<base>`` of the type, or the only ``.../<base>``."""
    if namespace is not None:
        # /clock is global; so is /diagnostics (older bags: <namespace>/diagnostics).
        names = [namespace.rstrip("/") + "/" + base]
        if base == "clock":
            names = ["/clock"]
        elif base == "diagnostics":
            names.append("/diagnostics")
        for name in names:
            info = topics.get(name)
            if info is not None and info.type_name == type_name:
                return name
        return None
    found = [
        n for n, i in topics.items() if n.rsplit("/", 1)[-1] == base and i.type_name == type_name
    ]
    if len(found) > 1:
        raise ParameterError("namespace", None, f"one of the namespaces of {sorted(found)}")
    return found[0] if found else None


def _stamp_s(stamp: object) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def _row(values: np.ndarray, n: int, what: str) -> np.ndarray:
    """A field of length n, or NaN when left empty."""
    if len(values) == n:
        return values
    if len(values) == 0:
        return np.full(n, np.nan)
    raise ValueError(f"{what} has {len(values)} values, expected {n}")


def load_run(path: str | Path, namespace: str | None = None) -> RunData:
    """Load the closed-loop topics of a bag into numpy arrays.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.
    namespace : str, optional
        Namespace of the loop topics, e.g. ``/robot1``; by default each topic is the only one of
        the bag whose last name component is joint_states/reference/torque_command/diagnostics
        (with the right type). /clock is always global.

    Returns
    -------
    RunData

    Raises
    ------
    ParameterError
        If ``namespace`` is None and the bag holds a loop topic in several namespaces.
    ValueError
        If a message's arrays do not match its names (or joint names change during the run).
    """
    with BagReader(path) as bag:
        names = {
            base: _find_topic(bag.topics, base, type_name, namespace)
            for base, type_name in (
                ("joint_states", JOINT_STATE_TYPE),
                ("reference", REFERENCE_TYPE),
                ("torque_command", TORQUE_COMMAND_TYPE),
                ("diagnostics", DIAGNOSTICS_TYPE),
                ("clock", CLOCK_TYPE),
            )
        }
        by_topic: dict[str, list[tuple[int, object]]] = {n: [] for n in names.values() if n}
        start = None
        for m in bag.messages(list(by_topic)):
            by_topic[m.topic].append((m.log_time_ns, m.msg))
            start = m.log_time_ns if start is None else min(start, m.log_time_ns)
    run = RunData(start_time_ns=start or 0)

    def times(items: list[tuple[int, object]]) -> np.ndarray:
        return (np.array([t for t, _ in items], dtype=np.int64) - run.start_time_ns) * 1e-9

    js = by_topic.get(names["joint_states"] or "", [])
    if js:
        run.joint_names = list(js[0][1].name)
        n = len(run.joint_names)
        for _, msg in js:
            if list(msg.name) != run.joint_names:
                raise ValueError(f"joint_states names changed from {run.joint_names} to {msg.name}")
        run.joint_states_time = times(js)
        run.joint_states_stamp = np.array([_stamp_s(m.header.stamp) for _, m in js])
        for attr in ("position", "velocity", "effort"):
            rows = [_row(getattr(m, attr), n, f"joint_states.{attr}") for _, m in js]
            setattr(run, attr, np.array(rows, dtype=float).reshape(len(js), n))

    ref = by_topic.get(names["reference"] or "", [])
    if ref:
        run.reference_joint_names = list(ref[0][1].joint_names)
        n = len(run.reference_joint_names)
        run.reference_time = times(ref)
        run.reference_stamp = np.array([_stamp_s(m.header.stamp) for _, m in ref])
        for field_name, attr in (
            ("positions", "reference_position"),
            ("velocities", "reference_velocity"),
            ("accelerations", "reference_acceleration"),
        ):
            rows = [
                _row(getattr(m.points[0], field_name) if m.points else (), n, field_name)
                for _, m in ref
            ]
            setattr(run, attr, np.array(rows, dtype=float).reshape(len(ref), n))

    tau = by_topic.get(names["torque_command"] or "", [])
    if tau:
        # Commands have no names: N is the longest command (an empty one is a row of NaN).
        n = max(len(m.data) for _, m in tau)
        run.torque_command_time = times(tau)
        rows = [_row(m.data, n, "torque_command.data") for _, m in tau]
        run.torque_command = np.array(rows, dtype=float).reshape(len(tau), n)

    clock = by_topic.get(names["clock"] or "", [])
    if clock:
        run.clock_time = times(clock)
        run.clock = np.array([_stamp_s(m.clock) for _, m in clock])

    diag = by_topic.get(names["diagnostics"] or "", [])
    for t, (_, msg) in zip(times(diag), diag, strict=True):
        for status in msg.status:
            run.diagnostics.append(
                DiagnosticRecord(
                    time=float(t),
                    stamp=_stamp_s(msg.header.stamp),
                    name=status.name,
                    level=int(status.level),
                    message=status.message,
                    hardware_id=status.hardware_id,
                    values={kv.key: kv.value for kv in status.values},
                )
            )
    return run
