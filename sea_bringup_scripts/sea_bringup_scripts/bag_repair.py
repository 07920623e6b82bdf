"""``sea bag repair``: a complete MCAP file from a truncated one (no rclpy import)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from sea_bringup_scripts.bag_reader import check_mcap_start, stream_records
from sea_bringup_scripts.errors import InputError

#: Name of the metadata record :func:`repair_bag` adds: where the repaired file came from.
REPAIR_METADATA_NAME = "sea_bag_repair"


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair_bag` wrote.

    Attributes
    ----------
    messages : dict of str to int
        Messages per topic in the repaired file: every message of the input's complete chunks.
    input_bytes : int
        Size of the input file, bytes.
    """

    messages: dict[str, int]
    input_bytes: int


def repair_bag(source: str | Path, target: str | Path) -> RepairResult:
    """Write a complete MCAP file (summary, statistics, indexes) from a truncated one.

    Every record of the input up to its first incomplete one (a recorder killed with SIGKILL
    leaves its open chunk half written) is copied: the header's profile and library, the
    schemas, the channels with their metadata (offered QoS, type hash), the messages with
    their times and sequence numbers, and the metadata records; the output is closed by mcap's
    writer, so rosbags, mcap_ros2 and ``ros2 bag`` read it. A metadata record
    :data:`REPAIR_METADATA_NAME` names the input.

    Parameters
    ----------
    source : str or Path
        The truncated (or complete) ``.mcap`` file.
    target : str or Path
        The repaired file (overwritten; not ``source``).

    Raises
    ------
    InputError
        If ``source`` is not an MCAP file or ``target`` is ``source``.
    FileNotFoundError
        If ``source`` does not exist.
    """
    source, target = Path(source), Path(target)
    if not source.is_file():
        raise FileNotFoundError(f"no bag file {source}")
    check_mcap_start(source)
    if target.exists() and target.resolve() == source.resolve():
        raise InputError(f"{target}: the repaired file must not overwrite its input")
    schemas: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}
    counts: dict[str, int] = {}
    with open(target, "wb") as out:
        writer: Writer | None = None
        for record in stream_records(source):
            if isinstance(record, Header):
                writer = Writer(out, compression=CompressionType.LZ4)
                writer.start(profile=record.profile, library=record.library)
            elif writer is None:
                continue  # not reached: an MCAP's first record is its header
            elif isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channels:
                channel_id = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schemas[record.schema_id],
                    dict(record.metadata),
                )
                channels[record.id] = (channel_id, record.topic)
                counts.setdefault(record.topic, 0)
            elif isinstance(record, Message):
                channel_id, topic = channels[record.channel_id]
                writer.add_message(
                    channel_id, record.log_time, record.data, record.publish_time, record.sequence
                )
                counts[topic] += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
        if writer is None:
            out.close()
            target.unlink()
            raise InputError(f"{source}: no complete MCAP header record, nothing to repair")
        writer.add_metadata(REPAIR_METADATA_NAME, {"source": str(source)})
        writer.finish()
    return RepairResult(counts, source.stat().st_size)
