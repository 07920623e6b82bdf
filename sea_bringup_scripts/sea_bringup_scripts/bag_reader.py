"""Reading the suite's bags, and anyone's (no rclpy import).

A bag is an MCAP file (complete, or cut off by a killed recorder) or a rosbag2 folder
(``metadata.yaml`` with ``.mcap`` or ``.db3`` files, as ``ros2 bag record`` writes it). rosbags
reads complete files and folders, with a type store built from the bag's own definitions;
mcap's stream reader reads a file without footer up to its last complete chunk. Anything else
is an :class:`~sea_bringup_scripts.errors.InputError`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from sea_bringup_scripts.errors import InputError, one_line

MCAP_MAGIC = b"\x89MCAP0\r\n"
# What rosbags and mcap raise on a complete-looking file whose records are corrupt (a bad
# length: MemoryError or EOFError; a chunk that does not decompress: RuntimeError; ...): caught
# around their reading calls only, and reported as a bag that cannot be read.
_CORRUPT = (
    AnyReaderError,
    McapError,
    RuntimeError,
    MemoryError,
    EOFError,
    struct.error,
    ValueError,
    KeyError,
    IndexError,
    UnicodeDecodeError,
)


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


def check_mcap_start(path: str | Path) -> None:
    """Raise :class:`InputError` unless the file starts as an MCAP file: magic, then a header.

    A file with that start and no end is a truncated bag (a recorder killed); anything else
    (empty, random bytes, another format, the magic alone) is not a bag.
    """
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC) + 1 + 8)
    if len(head) == 0:
        raise InputError(f"{path}: not an MCAP file (empty)")
    if head[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise InputError(f"{path}: not an MCAP file (starts with {head[:8]!r})")
    if len(head) < len(MCAP_MAGIC) + 1 + 8 or head[len(MCAP_MAGIC)] != Opcode.HEADER:
        raise InputError(f"{path}: not an MCAP file (the MCAP magic without a header record)")


def stream_records(path: Path) -> Iterator[Header | Schema | Channel | Message | Metadata]:
    """Records of an MCAP file read from its start, up to the first incomplete one."""
    with open(path, "rb") as f:
        records = StreamReader(f).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, OSError, RuntimeError):
                # The file ends inside a record (or a chunk there does not decompress, lz4's
                # RuntimeError): what came before it is all there is.
                return
            if isinstance(record, (Header, Schema, Channel, Message, Metadata)):
                yield record


def _rosbag2_folder(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


class BagReader:
    """Reader of a bag: an MCAP file or a rosbag2 folder.

    The file may be complete or cut off by a killed recorder; the folder is what ``ros2 bag
    record`` writes (``metadata.yaml`` with its ``.mcap`` or ``.db3`` files).
    A complete file and a folder are read with rosbags' AnyReader (messages in log-time order,
    80k-100k messages/s decoded); a file without footer is read record by record with mcap's
    stream reader up to its last complete chunk (messages in file order). Messages are decoded
    with a type store built from the bag's own ``ros2msg`` definitions.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file or the rosbag2 folder.

    Raises
    ------
    FileNotFoundError
        If there is no such file or folder.
    InputError
        If the path is not a bag (not an MCAP start, a folder without ``metadata.yaml``, a
        file rosbags refuses); raised by the constructor and :meth:`open`.

    Attributes
    ----------
    complete : bool
        False for an MCAP file without its end (summary and footer): read to its last chunk.
    folder : bool
        Whether the bag is a rosbag2 folder.
    library : str
        The writer that wrote the bag: the MCAP header's ``library`` (this module's
        :data:`LIBRARY` for the recorder's), ``rosbag2 <storage>`` for a folder.

    Examples
    --------
    >>> with BagReader("run.mcap") as bag:  # doctest: +SKIP
    ...     for m in bag.messages(["/joint_states"]):
    ...         print(m.log_time_ns, m.msg.position)
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.folder = self.path.is_dir()
        if self.folder:
            if not _rosbag2_folder(self.path):
                raise InputError(f"{self.path}: a folder without metadata.yaml, not a rosbag2 bag")
            self.complete = True
        elif not self.path.is_file():
            raise FileNotFoundError(f"no bag file or folder {self.path}")
        else:
            check_mcap_start(self.path)
            self.complete = is_complete(self.path)
        self.library = ""
        self._any: AnyReader | None = None
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.typestore: Typestore = get_typestore(Stores.EMPTY)

    def open(self) -> None:
        """Read the bag's topics, definitions and metadata records."""
        if not self.complete:
            self._scan_truncated()
            return
        reader = AnyReader([self.path])
        try:
            reader.open()
        except _CORRUPT as exc:
            raise InputError(
                f"{self.path}: not a readable bag (corrupt?): {one_line(exc)}"
            ) from None
        self._any = reader
        try:
            self._read_summary()
        except _CORRUPT as exc:
            self.close()
            raise InputError(
                f"{self.path}: not a readable bag (corrupt?): {one_line(exc)}"
            ) from None

    def _read_summary(self) -> None:
        """Topics, definitions and metadata records of the open complete bag."""
        self.typestore = self._any.typestore
        for name, info in self._any.topics.items():
            qos = ()
            if info.connections:
                qos = tuple(info.connections[0].ext.offered_qos_profiles)
            self.topics[name] = TopicInfo(name, info.msgtype, info.msgcount, qos)
        if self.folder:
            # AnyReader has read and checked metadata.yaml: its keys are there.
            info = yaml.safe_load((self.path / "metadata.yaml").read_text())
            info = info["rosbag2_bagfile_information"]
            self.library = f"rosbag2 {info['storage_identifier']}"
            files = [
                self.path / name for name in info["relative_file_paths"] if name.endswith(".mcap")
            ]
        else:
            files = [self.path]
        for file in sorted(files):
            with open(file, "rb") as f:
                reader = make_reader(f)
                if not self.folder:
                    self.library = reader.get_header().library
                for record in reader.iter_metadata():
                    self.metadata[record.name] = dict(record.metadata)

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

    def _scan_truncated(self) -> None:
        schemas: dict[int, str] = {}
        channels: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        for record in stream_records(self.path):
            if isinstance(record, Header):
                self.library = record.library
            elif isinstance(record, Schema):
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

    def truncation_note(self) -> str:
        """One line saying that the file was cut off ("" for a complete bag)."""
        if self.complete:
            return ""
        count = sum(t.message_count for t in self.topics.values())
        return (
            f"{self.path}: truncated MCAP (no summary or footer: its recorder was killed?), "
            f"read up to its last complete chunk: {count} messages; "
            "`sea bag repair` writes a complete copy"
        )

    def raw_messages(self, topics: Sequence[str] | None = None) -> Iterator[RawMessage]:
        """Iterate over the serialized messages, optionally of some topics only."""
        if self.complete:
            if self._any is None:
                raise RuntimeError("BagReader is not open")
            conns = [c for c in self._any.connections if topics is None or c.topic in topics]
            if not conns:
                return
            try:
                for conn, log_time, data in self._any.messages(connections=conns):
                    yield RawMessage(conn.topic, conn.msgtype, log_time, bytes(data))
            except _CORRUPT as exc:
                raise InputError(f"{self.path}: corrupt bag: {one_line(exc)}") from None
            return
        channels: dict[int, tuple[str, str]] = {}
        schemas: dict[int, str] = {}
        for record in stream_records(self.path):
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
            try:
                msg = deserialize(raw.data, raw.type_name)
            except (SerdeError, struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
                raise InputError(
                    f"{self.path}: {raw.topic} message at log time {raw.log_time_ns} ns is not "
                    f"a {raw.type_name}: {one_line(exc)}"
                ) from None
            yield BagMessage(raw.topic, raw.log_time_ns, msg)


def read_bag(path: str | Path, topics: Sequence[str] | None = None) -> dict[str, list[tuple]]:
    """Read a whole bag into memory.

    Parameters
    ----------
    path : str or Path
        The bag: an ``.mcap`` file or a rosbag2 folder.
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
