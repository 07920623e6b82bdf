"""MCAP recording, reading and replay (sea_bringup_scripts.bag_*, run_data, recorder_node,
replay).

The end-to-end tests run the recorder (and the replay) as real subprocesses in the test's own
ROS domain; the test process publishes or subscribes from an rclpy context of its own. Every
wait is bounded; no assertion is on a timing threshold (the replay's rate is reported).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as McapRos2Writer
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_helpers import NodeProcess, NodeProcesses, rclpy_context, spin_until, wait_until
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from rosbags.rosbag2.metadata import parse_qos
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from sea_bringup_scripts import replay as replay_module
from sea_bringup_scripts.bag_reader import BagReader
from sea_bringup_scripts.bag_types import (
    CLOCK_TYPE,
    DEFINITION_SEPARATOR,
    DIAGNOSTICS_TYPE,
    JOINT_STATE_TYPE,
    REFERENCE_TYPE,
    TORQUE_COMMAND_TYPE,
    cdr_size,
    message_definition,
    offered_qos_yaml,
    type_hash,
    typestore_for,
)
from sea_bringup_scripts.bag_writer import McapRecordWriter
from sea_bringup_scripts.recorder_node import RECORDER_QOS, qos_to_rosbag2
from sea_bringup_scripts.recording import DEFAULT_TOPICS, METADATA_NAME
from sea_bringup_scripts.replay import DEFAULT_QOS, message_class, replay_qos
from sea_bringup_scripts.run_data import load_run
from sea_plant.ros_common import LOOP_PUBLISHER_QOS, reliable_qos
from sea_plant.validation import ParameterError

# The fixtures ros_domain, ros_env and node_processes.
pytest_plugins = ("ros_helpers",)

RECORDER = "sea_bringup_scripts.recorder_node"
ALL_TYPES = [JOINT_STATE_TYPE, REFERENCE_TYPE, TORQUE_COMMAND_TYPE, DIAGNOSTICS_TYPE, CLOCK_TYPE]
N_JOINTS = 2
JOINT_NAMES = [f"joint{i + 1}" for i in range(N_JOINTS)] + [
    f"motor{i + 1}" for i in range(N_JOINTS)
]
# Bounds on hangs (s), not timing thresholds.
DISCOVERY_TIMEOUT_S = 30.0
ACK_TIMEOUT_S = 20.0
EXIT_TIMEOUT_S = 30.0
RECEIVE_TIMEOUT_S = 60.0

# The test publishers offer the loop's own QoS (RELIABLE, VOLATILE, KEEP_LAST 1000: a second of
# the recorder being starved of CPU on a busy machine is bridged; a KEEP_LAST writer drops
# samples a starved reader has not acknowledged yet).
LOOP_QOS = LOOP_PUBLISHER_QOS
DIAGNOSTICS_QOS = reliable_qos(10)


# --- messages -------------------------------------------------------------------------------


def make_message(type_name: str, rng: np.random.Generator, i: int) -> object:
    """Message number ``i`` of a type, with random values and a stamp of i ms."""
    sec, nanosec = divmod(i * 1_000_000, 1_000_000_000)
    if type_name == JOINT_STATE_TYPE:
        msg = JointState(name=JOINT_NAMES)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.position, msg.velocity, msg.effort = (rng.normal(size=2 * N_JOINTS) for _ in range(3))
        return msg
    if type_name == REFERENCE_TYPE:
        point = JointTrajectoryPoint(
            positions=rng.normal(size=N_JOINTS),
            velocities=rng.normal(size=N_JOINTS),
            accelerations=rng.normal(size=N_JOINTS),
            time_from_start=DurationMsg(sec=0, nanosec=0),  # the sample for the stamp
        )
        msg = JointTrajectory(joint_names=JOINT_NAMES[:N_JOINTS], points=[point])
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return msg
    if type_name == TORQUE_COMMAND_TYPE:
        return Float64MultiArray(data=rng.normal(size=N_JOINTS))
    if type_name == DIAGNOSTICS_TYPE:
        level = bytes([int(rng.integers(0, 4))])
        status = DiagnosticStatus(
            level=level,
            name=f"sea_plant: state {i}",
            message="ok" if level == b"\x00" else "degraded",
            hardware_id="sea",
            values=[KeyValue(key="step", value=str(i)), KeyValue(key="x", value=str(rng.random()))],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return msg
    if type_name == CLOCK_TYPE:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = sec, nanosec
        return msg
    raise AssertionError(type_name)


def _floats(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _byte(value: object) -> int:
    return value[0] if isinstance(value, bytes) else int(value)


def _time(t: object) -> tuple[int, int]:
    return int(t.sec), int(t.nanosec)


def plain(type_name: str, msg: object) -> tuple:
    """The content of a message as a tuple of Python values, whatever library decoded it
    (rclpy, rosbags, mcap_ros2): equal tuples mean equal messages, bit for bit.
    """
    if type_name == JOINT_STATE_TYPE:
        return (
            _time(msg.header.stamp),
            msg.header.frame_id,
            tuple(msg.name),
            _floats(msg.position),
            _floats(msg.velocity),
            _floats(msg.effort),
        )
    if type_name == REFERENCE_TYPE:
        points = tuple(
            (
                _floats(p.positions),
                _floats(p.velocities),
                _floats(p.accelerations),
                _floats(p.effort),
                _time(p.time_from_start),
            )
            for p in msg.points
        )
        return (_time(msg.header.stamp), tuple(msg.joint_names), points)
    if type_name == TORQUE_COMMAND_TYPE:
        dims = tuple((d.label, d.size, d.stride) for d in msg.layout.dim)
        return (dims, int(msg.layout.data_offset), _floats(msg.data))
    if type_name == DIAGNOSTICS_TYPE:
        statuses = tuple(
            (
                _byte(s.level),
                s.name,
                s.message,
                s.hardware_id,
                tuple((kv.key, kv.value) for kv in s.values),
            )
            for s in msg.status
        )
        return (_time(msg.header.stamp), statuses)
    if type_name == CLOCK_TYPE:
        return _time(msg.clock)
    raise AssertionError(type_name)


def to_dict(msg: object) -> object:
    """An rclpy message as nested dicts/lists of plain values (mcap_ros2's encoder input)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_dict(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, bytes) and len(msg) == 1:
        return msg[0]
    if isinstance(msg, (list, tuple)):
        return [to_dict(m) for m in msg]
    if hasattr(msg, "tolist"):  # array.array and numpy arrays of primitive sequences
        return msg.tolist()
    return msg


# --- message_definition ---------------------------------------------------------------------


@pytest.mark.parametrize("type_name", ALL_TYPES)
def test_message_definition_layout(type_name: str) -> None:
    text = message_definition(type_name)
    package, _, name = type_name.split("/")
    root = (Path(sys.prefix) / "share" / package / "msg" / f"{name}.msg").read_text()
    assert text.startswith(root)
    sections = text.split(f"\n{DEFINITION_SEPARATOR}\n")
    headers = [s.split("\n", 1)[0] for s in sections[1:]]
    assert all(h.startswith("MSG: ") and h.count("/") == 1 for h in headers)
    assert len(headers) == len(set(headers)), "each dependency once"


@pytest.mark.parametrize("type_name", ALL_TYPES)
def test_message_definition_parses_to_the_installed_type(type_name: str) -> None:
    # rosbags parses the text into types whose RIHS01 hash is the one rosidl generated for the
    # installed type: same fields, same types, same nesting.
    store = typestore_for([type_name])
    assert store.hash_rihs01(type_name) == type_hash(type_name)


@pytest.mark.parametrize("type_name", ALL_TYPES)
def test_type_hash_is_the_installed_types_rosidl_hash(type_name: str) -> None:
    # The independent check of rosbags' Jazzy store: the hash rosidl generated for the
    # installed interface, from its .json type description.
    package, _, name = type_name.split("/")
    description = json.loads(
        (Path(sys.prefix) / "share" / package / "msg" / f"{name}.json").read_text()
    )
    hashes = {e["type_name"]: e["hash_string"] for e in description["type_hashes"]}
    assert type_hash(type_name) == hashes[type_name]


def test_type_hash_of_a_type_jazzy_does_not_have() -> None:
    with pytest.raises(LookupError, match="not a message type of ROS 2 Jazzy"):
        type_hash("my_robot_msgs/msg/Gripper")


@pytest.mark.parametrize("type_name", ALL_TYPES)
def test_mcap_ros2_encoded_messages_decode_in_rosbags_and_rclpy(
    type_name: str, tmp_path: Path, rng: np.random.Generator
) -> None:
    from rclpy.serialization import deserialize_message

    sent = [make_message(type_name, rng, i) for i in range(20)]
    path = tmp_path / "mcap_ros2.mcap"
    with open(path, "wb") as f:
        writer = McapRos2Writer(f, compression=CompressionType.NONE)
        schema = writer.register_msgdef(type_name, message_definition(type_name))
        for i, msg in enumerate(sent):
            writer.write_message("/t", schema, to_dict(msg), log_time=i, publish_time=i)
        writer.finish()
    expected = [plain(type_name, m) for m in sent]
    with AnyReader([path]) as reader:
        rows = list(reader.messages())
        assert [plain(type_name, reader.deserialize(raw, type_name)) for _, _, raw in rows] == (
            expected
        )
    # The CDR bytes mcap_ros2 wrote from the definition are the installed type's encoding.
    cls = message_class(type_name)
    assert [plain(type_name, deserialize_message(raw, cls)) for _, _, raw in rows] == expected


# --- CDR size and the writer, offline ------------------------------------------------------


def _with_empty_arrays(type_name: str, msg: object) -> object:
    if type_name == JOINT_STATE_TYPE:
        msg.effort = []
    elif type_name == TORQUE_COMMAND_TYPE:
        msg.data = []
    elif type_name == REFERENCE_TYPE:
        msg.points[0].accelerations = []
    return msg


@pytest.mark.parametrize("type_name", ALL_TYPES)
@pytest.mark.parametrize("empty", [False, True])
def test_cdr_size_is_the_true_cdr_length(
    type_name: str, empty: bool, rng: np.random.Generator
) -> None:
    store = typestore_for([type_name])
    for i in range(10):
        msg = make_message(type_name, rng, i)
        if empty:
            msg = _with_empty_arrays(type_name, msg)
        data = serialize_message(msg)  # rclpy: may carry padding past the CDR data
        size = cdr_size(data, type_name, store)
        decoded = store.deserialize_cdr(data[:size], type_name)
        assert plain(type_name, decoded) == plain(type_name, msg)
        assert size == len(store.serialize_cdr(decoded, type_name))


def test_cdr_size_rejects_data_of_another_type() -> None:
    store = typestore_for([JOINT_STATE_TYPE])
    with pytest.raises(ValueError, match="JointState"):
        cdr_size(serialize_message(Float64MultiArray(data=[1.0])), JOINT_STATE_TYPE, store)
    with pytest.raises(ValueError, match="encapsulation"):
        cdr_size(b"\x07\x07\x00\x00", JOINT_STATE_TYPE, store)


def _write_bag(path: Path, topics: dict[str, str], rng: np.random.Generator, n: int, dt_ns: int):
    """Write ``n`` messages per topic, one every ``dt_ns``, as rclpy's serialized bytes
    (padded past the CDR data: each message has the empty arrays of ``_with_empty_arrays``).

    Returns ``{topic: [(log_time_ns, plain), ...]}``.
    """
    sent: dict[str, list[tuple[int, tuple]]] = {t: [] for t in topics}
    with McapRecordWriter(path, chunk_duration=0.05) as writer:
        channels = {
            t: writer.add_channel(t, ty, [qos_to_rosbag2(LOOP_QOS)]) for t, ty in topics.items()
        }
        for i in range(n):
            for topic, type_name in topics.items():
                msg = _with_empty_arrays(type_name, make_message(type_name, rng, i))
                log_time = 1_000_000_000 + i * dt_ns
                assert writer.write(channels[topic], serialize_message(msg), log_time)
                sent[topic].append((log_time, plain(type_name, msg)))
    return sent


def _read_plain(path: Path) -> dict[str, list[tuple[int, tuple]]]:
    got: dict[str, list[tuple[int, tuple]]] = {}
    with BagReader(path) as bag:
        for m in bag.messages():
            got.setdefault(m.topic, []).append(
                (m.log_time_ns, plain(bag.topics[m.topic].type_name, m.msg))
            )
    return got


def test_writer_round_trip_with_rclpy_padding(tmp_path: Path, rng: np.random.Generator) -> None:
    topics = {
        "/joint_states": JOINT_STATE_TYPE,
        "/torque_command": TORQUE_COMMAND_TYPE,
        "/reference": REFERENCE_TYPE,
        "/diagnostics": DIAGNOSTICS_TYPE,
        "/clock": CLOCK_TYPE,
    }
    path = tmp_path / "offline.mcap"
    sent = _write_bag(path, topics, rng, 200, 1_000_000)
    assert _read_plain(path) == sent
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    # Chunks are bounded by chunk_duration (0.05 s of log time).
    spans = [c.message_end_time - c.message_start_time for c in summary.chunk_indexes]
    assert len(spans) > 1
    assert max(spans) <= 50_000_000


def test_file_of_a_killed_writer_is_readable_up_to_its_last_chunk(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    path, copy = tmp_path / "live.mcap", tmp_path / "killed.mcap"
    writer = McapRecordWriter(path, chunk_duration=3600.0)
    channel = writer.add_channel("/torque_command", TORQUE_COMMAND_TYPE)
    msgs = [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(50)]
    for i, msg in enumerate(msgs[:30]):
        writer.write(channel, serialize_message(msg), i)
    writer.flush()  # what chunk_duration does after each chunk
    for i, msg in enumerate(msgs[30:], start=30):
        writer.write(channel, serialize_message(msg), i)
    shutil.copy(path, copy)  # the file as a SIGKILL would leave it: no summary, no footer
    writer.close()
    with BagReader(copy) as bag:
        assert not bag.complete
        assert bag.topics["/torque_command"].message_count == 30
        got = [plain(TORQUE_COMMAND_TYPE, m.msg) for m in bag.messages()]
    assert got == [plain(TORQUE_COMMAND_TYPE, m) for m in msgs[:30]]
    with BagReader(path) as bag:
        assert bag.complete
        assert bag.topics["/torque_command"].message_count == 50


# --- write errors (a full disk) ------------------------------------------------------------


@contextmanager
def small_tmpfs(directory: Path, size: str = "200k") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted on ``directory`` (a real full disk); skip without root."""
    directory.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (a full disk) needs root")
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
        capture_output=True,
        text=True,
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {mount.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], check=False)


def _fd_of(path: Path) -> int:
    """The file descriptor of this process open on ``path`` (Linux /proc)."""
    for entry in Path("/proc/self/fd").iterdir():
        try:
            if Path(os.readlink(entry)) == path:
                return int(entry.name)
        except OSError:  # the fd of the directory listing itself is gone
            continue
    raise AssertionError(f"{path} is not open")


def _chunks(path: Path) -> list[Chunk]:
    """The complete Chunk records of an MCAP file, up to where it was cut off."""
    chunks = []
    with open(path, "rb") as f:
        records = StreamReader(f, emit_chunks=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return chunks
            except (McapError, EOFError, ValueError, OSError):  # the cut-off record
                return chunks
            if isinstance(record, Chunk):
                chunks.append(record)


def _fill(writer: McapRecordWriter, rng: np.random.Generator, n: int) -> list[tuple]:
    """Write ``n`` random joint_states (1 ms apart) to a new channel; return them (plain)."""
    channel = writer.add_channel("/joint_states", JOINT_STATE_TYPE)
    sent = []
    for i in range(n):
        msg = make_message(JOINT_STATE_TYPE, rng, i)
        writer.write(channel, serialize_message(msg), 1_000_000_000 + i * 1_000_000)
        sent.append(plain(JOINT_STATE_TYPE, msg))
    return sent


def _check_stopped_file(path: Path, writer: McapRecordWriter, sent: list[tuple]) -> None:
    """The counts add up and the file holds exactly the written messages, a prefix of ``sent``."""
    counts = writer.counts["/joint_states"]
    assert counts.received == len(sent)
    assert counts.lost > 0 and counts.written + counts.lost == counts.received
    with BagReader(path) as bag:
        assert not bag.complete
        got = [plain(JOINT_STATE_TYPE, m.msg) for m in bag.messages()]
    assert got == sent[: counts.written]


def test_writer_on_a_full_disk_keeps_its_complete_chunks(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    with small_tmpfs(tmp_path / "small") as disk:
        path = disk / "full.mcap"
        writer = McapRecordWriter(path, chunk_duration=0.05)
        # 200 kB hold ~1300 random joint_states (lz4 barely compresses random floats).
        sent = _fill(writer, rng, 3000)
        assert writer.error is not None and writer.error.errno == errno.ENOSPC
        text = writer.error_text()
        assert str(path) in text and "ENOSPC" in text and "No space left" in text
        writer.close()  # no exception: the file is closed, without summary
        assert writer.closed
        _check_stopped_file(path, writer, sent)
        # Cut at the end of its last complete chunk, the size the error line reports.
        assert path.stat().st_size == int(re.search(r"\((\d+) bytes\)", text).group(1))


@pytest.mark.parametrize("phase", ["chunk", "summary"])
def test_writer_stops_at_an_injected_write_error(
    phase: str, tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "injected.mcap"
    writer = McapRecordWriter(path, chunk_duration=0.05)
    fd, real_write = _fd_of(path), os.write
    failing = threading.Event()

    def write(target: int, data: bytes) -> int:
        if target == fd and failing.is_set():
            raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))
        return real_write(target, data)

    monkeypatch.setattr(os, "write", write)
    sent = _fill(writer, rng, 200)
    assert writer.error is None
    failing.set()
    if phase == "chunk":
        sent += _fill_more(writer, rng, 200)
        assert writer.error is not None and writer.error.errno == errno.EDQUOT
        writer.close()
    else:
        writer.close()  # the open chunk and the summary fail
    assert writer.error is not None and "EDQUOT" in writer.error_text()
    monkeypatch.undo()
    _check_stopped_file(path, writer, sent)


def _fill_more(writer: McapRecordWriter, rng: np.random.Generator, n: int) -> list[tuple]:
    """Like :func:`_fill` on the existing channel, continuing its log times."""
    channel = writer.channel_id("/joint_states")
    start = writer.counts["/joint_states"].received
    sent = []
    for i in range(start, start + n):
        msg = make_message(JOINT_STATE_TYPE, rng, i)
        ok = writer.write(channel, serialize_message(msg), 1_000_000_000 + i * 1_000_000)
        assert ok == (writer.error is None)
        sent.append(plain(JOINT_STATE_TYPE, msg))
    return sent


def test_writer_that_cannot_start_raises_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(OSError) as info:
        McapRecordWriter("/dev/full")  # every write: ENOSPC
    assert info.value.errno == errno.ENOSPC and info.value.filename == "/dev/full"


def test_load_run_arrays(tmp_path: Path, rng: np.random.Generator) -> None:
    topics = {
        "/robot/joint_states": JOINT_STATE_TYPE,
        "/robot/torque_command": TORQUE_COMMAND_TYPE,
        "/robot/reference": REFERENCE_TYPE,
        "/robot/diagnostics": DIAGNOSTICS_TYPE,
    }
    path = tmp_path / "run.mcap"
    n, dt_ns = 100, 1_000_000
    sent = _write_bag(path, topics, rng, n, dt_ns)
    run = load_run(path)
    assert run.joint_names == JOINT_NAMES
    js = sent["/robot/joint_states"]
    np.testing.assert_allclose(run.joint_states_time, np.arange(n) * dt_ns * 1e-9, atol=1e-12)
    np.testing.assert_allclose(run.joint_states_stamp, np.arange(n) * 1e-3, atol=1e-12)
    np.testing.assert_allclose(run.position, [p[3] for _, p in js], rtol=0, atol=0)
    np.testing.assert_allclose(run.velocity, [p[4] for _, p in js], rtol=0, atol=0)
    assert run.effort.shape == (n, 2 * N_JOINTS) and np.isnan(run.effort).all()  # left empty
    ref = sent["/robot/reference"]
    np.testing.assert_allclose(run.reference_stamp, np.arange(n) * 1e-3, atol=1e-12)
    np.testing.assert_allclose(run.reference_position, [p[2][0][0] for _, p in ref], rtol=0)
    np.testing.assert_allclose(run.reference_velocity, [p[2][0][1] for _, p in ref], rtol=0)
    assert np.isnan(run.reference_acceleration).all()
    assert run.torque_command.shape == (n, 0)  # every command left empty
    diagnostics = [p[1][0] for _, p in sent["/robot/diagnostics"]]
    assert [(d.level, d.name, d.message, d.hardware_id) for d in run.diagnostics] == [
        status[:4] for status in diagnostics
    ]
    assert [d.values for d in run.diagnostics] == [dict(status[4]) for status in diagnostics]
    assert run.clock.size == 0
    assert load_run(path, namespace="/robot").joint_names == JOINT_NAMES
    assert load_run(path, namespace="/other").position.shape == (0, 0)


def test_load_run_needs_the_namespace_when_ambiguous(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    path = tmp_path / "two.mcap"
    topics = {"/a/joint_states": JOINT_STATE_TYPE, "/b/joint_states": JOINT_STATE_TYPE}
    _write_bag(path, topics, rng, 3, 1)
    with pytest.raises(ParameterError, match="namespace"):
        load_run(path)
    assert load_run(path, namespace="/b").position.shape == (3, 2 * N_JOINTS)


# --- the recorder node, end to end -----------------------------------------------------------


def _publish_loop(
    publishers: dict[str, rclpy.publisher.Publisher],
    messages: dict[str, list[object]],
    period_s: float,
) -> None:
    """Publish message k of every topic at start + k * period (absolute deadlines)."""
    n = max(len(m) for m in messages.values())
    start = time.monotonic()
    for k in range(n):
        delay = start + k * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for topic, msgs in messages.items():
            if k < len(msgs):
                publishers[topic].publish(msgs[k])


@contextmanager
def recorder_matches(node: Node) -> Iterator[Callable[[], dict[str, int]]]:
    """A function that asks the recorder's ``~/matched`` once: ``{topic: publishers}``.

    ``{}`` when it did not answer within a second (a server drops the response to a client it
    has not matched yet; the next call asks again).
    """
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, "/sea_recorder/matched")
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)

    def ask() -> dict[str, int]:
        if not client.wait_for_service(timeout_sec=0.1):
            return {}
        future = client.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=1.0)
        if not future.done():
            client.remove_pending_request(future)
            return {}
        return json.loads(future.result().message)

    try:
        yield ask
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_client(client)


def wait_recorder_matched(node: Node, topics: Iterable[str], recorder: NodeProcess) -> bool:
    """Until the recorder says it matched a publisher on each of ``topics`` (False if it died).

    Its own side of the match: a publisher's ``get_subscription_count`` says nothing of it,
    and what is published before is lost to the VOLATILE reader (685 of 3000 states once).
    """
    topics = list(topics)
    with recorder_matches(node) as ask:

        def matched() -> bool:
            answer = ask()
            return all(answer.get(t, 0) > 0 for t in topics)

        done = wait_until(lambda: not recorder.running or matched(), DISCOVERY_TIMEOUT_S)
    return done and recorder.running


def _record(
    node_processes: NodeProcesses,
    tmp_path: Path,
    messages: dict[str, list[object]],
    types: dict[str, type],
    stop_signal: int,
) -> Path:
    """Run the recorder while the test publishes ``messages``; return the closed bag."""
    bag = tmp_path / "recorded.mcap"
    recorder = node_processes.start(RECORDER, ["-p", f"output:={bag}"], name="recorder")
    with rclpy_context() as context:
        node = rclpy.create_node("test_publisher", context=context)
        publishers = {
            topic: node.create_publisher(
                types[topic], topic, DIAGNOSTICS_QOS if topic == "/diagnostics" else LOOP_QOS
            )
            for topic in messages
        }
        assert wait_recorder_matched(node, publishers, recorder), recorder.output()
        _publish_loop(publishers, messages, period_s=1e-3)
        unacked = [
            topic
            for topic, pub in publishers.items()
            if not pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        ]
        # The publishers outlive the recording, as the loop's do: the recorder reads their
        # offered QoS from the ROS graph when it handles a topic's first message.
        code = recorder.stop(stop_signal, timeout=EXIT_TIMEOUT_S)
        node.destroy_node()
    assert not unacked, f"not acknowledged: {unacked}\n{recorder.output()}"
    assert code == 0, recorder.output()
    return bag


def _loop_messages(rng: np.random.Generator, n: int) -> dict[str, list[object]]:
    return {
        "/joint_states": [make_message(JOINT_STATE_TYPE, rng, i) for i in range(n)],
        "/reference": [make_message(REFERENCE_TYPE, rng, i) for i in range(n)],
        "/torque_command": [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(n)],
        # ~1 Hz in the loop; a few, spread over the run, here.
        "/diagnostics": [make_message(DIAGNOSTICS_TYPE, rng, i) for i in range(3)],
    }


TYPE_OF = {
    "/joint_states": JOINT_STATE_TYPE,
    "/reference": REFERENCE_TYPE,
    "/torque_command": TORQUE_COMMAND_TYPE,
    "/diagnostics": DIAGNOSTICS_TYPE,
}
CLASS_OF = {t: message_class(ty) for t, ty in TYPE_OF.items()}


def _check_bag_holds(bag: Path, messages: dict[str, list[object]]) -> None:
    expected = {t: [plain(TYPE_OF[t], m) for m in msgs] for t, msgs in messages.items()}
    total = sum(len(m) for m in messages.values())
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == total
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            TYPE_OF[t]: "ros2msg" for t in messages
        }
        for schema in summary.schemas.values():
            assert schema.data.decode() == message_definition(schema.name)
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            offered = parse_qos(channel.metadata["offered_qos_profiles"])
            assert [q.reliability for q in offered] == [QosReliability.RELIABLE]
            assert channel.metadata["topic_type_hash"] == type_hash(TYPE_OF[channel.topic])
        decoded: dict[str, list[tuple]] = {t: [] for t in messages}
        for _, channel, _, msg in reader.iter_decoded_messages():
            decoded[channel.topic].append(plain(TYPE_OF[channel.topic], msg))
        assert decoded == expected, "mcap_ros2 decoding"
        counts = {r.name: r.metadata for r in reader.iter_metadata()}[METADATA_NAME]
    # Every default topic has counts; those never published (/clock here) have no channel.
    assert {t: json.loads(c) for t, c in counts.items()} == {
        **{"/" + t.lstrip("/"): {"received": 0, "written": 0, "lost": 0} for t in DEFAULT_TOPICS},
        **{t: {"received": len(m), "written": len(m), "lost": 0} for t, m in messages.items()},
    }
    with AnyReader([bag]) as reader:
        assert {c.topic for c in reader.connections} == set(messages)
        got: dict[str, list[tuple]] = {t: [] for t in messages}
        for conn, _, raw in reader.messages():
            got[conn.topic].append(
                plain(TYPE_OF[conn.topic], reader.deserialize(raw, conn.msgtype))
            )
    assert got == expected, "rosbags decoding"


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_writes_every_message(
    stop_signal: int,
    node_processes: NodeProcesses,
    tmp_path: Path,
    rng: np.random.Generator,
) -> None:
    messages = _loop_messages(rng, 1000)
    bag = _record(node_processes, tmp_path, messages, CLASS_OF, stop_signal)
    _check_bag_holds(bag, messages)


def test_recorder_killed_leaves_a_readable_file(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    chunk_duration = 0.2
    bag, snapshot = tmp_path / "killed.mcap", tmp_path / "snapshot.mcap"
    messages = {"/torque_command": [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(300)]}
    recorder = node_processes.start(
        RECORDER, ["-p", f"output:={bag}", "-p", f"chunk_duration:={chunk_duration}"]
    )
    with rclpy_context() as context:
        node = rclpy.create_node("test_publisher", context=context)
        pub = node.create_publisher(Float64MultiArray, "/torque_command", LOOP_QOS)
        assert wait_recorder_matched(node, [pub.topic_name], recorder), recorder.output()
        _publish_loop({"/torque_command": pub}, messages, period_s=1e-3)
        assert pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))

        def flushed() -> bool:
            # The recorder's timer closes the last chunk chunk_duration after its first message.
            shutil.copy(bag, snapshot)
            with BagReader(snapshot) as reader:
                info = reader.topics.get("/torque_command")
                return info is not None and info.message_count == 300

        assert wait_until(flushed, RECEIVE_TIMEOUT_S, poll=chunk_duration), recorder.output()
        recorder.send(signal.SIGKILL)
        assert recorder.popen.wait(timeout=EXIT_TIMEOUT_S) == -signal.SIGKILL
        node.destroy_node()
    with BagReader(bag) as reader:
        assert not reader.complete
        got = [plain(TORQUE_COMMAND_TYPE, m.msg) for m in reader.messages()]
    assert got == [plain(TORQUE_COMMAND_TYPE, m) for m in messages["/torque_command"]]


def test_recorder_reports_the_publishers_it_matched(
    node_processes: NodeProcesses, tmp_path: Path
) -> None:
    """``~/matched``: per topic, the publishers the recorder's subscription has matched."""
    node_processes.start(RECORDER, ["-p", f"output:={tmp_path / 'matched.mcap'}"])
    with rclpy_context() as context:
        node = rclpy.create_node("test_publisher", context=context)
        answer: dict[str, int] = {}
        with recorder_matches(node) as ask:

            def publishers(want: int) -> bool:
                answer.update(ask())
                return answer.get("/torque_command") == want

            assert wait_until(lambda: publishers(0), DISCOVERY_TIMEOUT_S), answer
            assert set(answer) >= {"/joint_states", "/reference", "/torque_command"}
            pub = node.create_publisher(Float64MultiArray, "/torque_command", LOOP_QOS)
            assert wait_until(lambda: publishers(1), DISCOVERY_TIMEOUT_S), answer
            assert answer["/joint_states"] == answer["/reference"] == 0
            node.destroy_publisher(pub)
            assert wait_until(lambda: publishers(0), DISCOVERY_TIMEOUT_S), answer
        node.destroy_node()


def test_recorder_on_a_full_disk_keeps_running_and_counts_what_it_lost(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    n = 3000  # 3 s at 1 kHz: the 200 kB disk is full after about a third
    messages = {"/joint_states": [make_message(JOINT_STATE_TYPE, rng, i) for i in range(n)]}
    with small_tmpfs(tmp_path / "small") as disk:
        bag = disk / "full.mcap"
        recorder = node_processes.start(
            RECORDER, ["-p", f"output:={bag}", "-p", "chunk_duration:=0.05"], name="recorder"
        )
        with rclpy_context() as context:
            node = rclpy.create_node("test_publisher", context=context)
            pub = node.create_publisher(JointState, "/joint_states", LOOP_QOS)
            assert wait_recorder_matched(node, [pub.topic_name], recorder), recorder.output()
            _publish_loop({"/joint_states": pub}, messages, period_s=1e-3)
            # The recorder went on acknowledging every message after the disk filled up: a
            # publisher of the loop is never held back by it.
            acked = pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
            running = recorder.running
            code = recorder.stop(signal.SIGINT, timeout=EXIT_TIMEOUT_S)
            node.destroy_node()
        assert acked and running, recorder.output()
        assert code == 1, recorder.output()
        log = recorder.stderr_path.read_text() + recorder.stdout_path.read_text()
        errors = [line for line in log.splitlines() if "cannot write" in line]
        assert len(errors) == 1, log  # one line, naming the file and the cause
        assert str(bag) in errors[0] and "No space left on device (ENOSPC)" in errors[0]
        counts = re.search(r"/joint_states: received (\d+), written (\d+), lost (\d+)", log)
        assert counts is not None, log
        received, written, lost = map(int, counts.groups())
        assert received == n and lost > 0 and written + lost == n
        print(
            f"full 200 kB disk: {n} published, {received} received, {written} written, {lost} lost"
        )
        with BagReader(bag) as reader:
            assert not reader.complete
            got = [plain(JOINT_STATE_TYPE, m.msg) for m in reader.messages()]
        assert got == [plain(JOINT_STATE_TYPE, m) for m in messages["/joint_states"][:written]]


def test_recorder_killed_mid_run_keeps_every_closed_chunk(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    # SIGKILL while messages keep coming: the open chunk is lost, every closed one is in the
    # file, and no chunk spans more than chunk_duration of log time.
    chunk_duration = 0.1
    bag, snapshot = tmp_path / "killed.mcap", tmp_path / "snapshot.mcap"
    messages = [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(4000)]
    recorder = node_processes.start(
        RECORDER, ["-p", f"output:={bag}", "-p", f"chunk_duration:={chunk_duration}"]
    )

    def chunks_written() -> bool:
        # About ten chunks: a quarter of the messages.
        shutil.copy(bag, snapshot)
        with BagReader(snapshot) as reader:
            info = reader.topics.get("/torque_command")
            return info is not None and info.message_count >= len(messages) // 4

    with rclpy_context() as context:
        node = rclpy.create_node("test_publisher", context=context)
        pub = node.create_publisher(Float64MultiArray, "/torque_command", LOOP_QOS)
        assert wait_recorder_matched(node, [pub.topic_name], recorder), recorder.output()
        publisher = threading.Thread(
            target=_publish_loop,
            args=({"/torque_command": pub}, {"/torque_command": messages}, 1e-3),
        )
        publisher.start()
        try:
            written = wait_until(chunks_written, RECEIVE_TIMEOUT_S, poll=chunk_duration)
            recorder.send(signal.SIGKILL)  # while the publisher is still publishing
            killed_while_publishing = publisher.is_alive()
        finally:
            publisher.join()
        assert recorder.popen.wait(timeout=EXIT_TIMEOUT_S) == -signal.SIGKILL
        node.destroy_node()
    assert written, recorder.output()
    with BagReader(bag) as reader:
        assert not reader.complete
        got = [plain(TORQUE_COMMAND_TYPE, m.msg) for m in reader.messages()]
    assert got and got == [plain(TORQUE_COMMAND_TYPE, m) for m in messages[: len(got)]]
    chunks = _chunks(bag)
    assert chunks
    assert max(c.message_end_time - c.message_start_time for c in chunks) <= chunk_duration * 1e9
    print(
        f"SIGKILL {'while publishing' if killed_while_publishing else 'after the last publish'}:"
        f" {len(got)} of {len(messages)} messages in {len(chunks)} chunks"
    )


def test_recorder_round_trips_empty_arrays_sent_as_rclpy_bytes(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    # Bytes from serialize_message carry padding past the CDR data when a float64 array is
    # empty; published as they are, they reach the recorder with it.
    objects = {
        "/joint_states": [
            _with_empty_arrays(JOINT_STATE_TYPE, make_message(JOINT_STATE_TYPE, rng, i))
            for i in range(20)
        ],
        "/torque_command": [Float64MultiArray(data=[]) for _ in range(10)]
        + [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(10)],
    }
    wire = {
        t: [serialize_message(m) if i % 2 else m for i, m in enumerate(msgs)]
        for t, msgs in objects.items()
    }
    bag = _record(node_processes, tmp_path, wire, CLASS_OF, signal.SIGINT)
    _check_bag_holds(bag, objects)
    run = load_run(bag)
    assert np.isnan(run.effort).all()
    assert np.isnan(run.torque_command[:10]).all()
    np.testing.assert_allclose(
        run.torque_command[10:], [m.data for m in objects["/torque_command"][10:]], rtol=0
    )


def test_recorder_parameters_are_described_and_read_only(tmp_path: Path, ros_env: dict) -> None:
    from rclpy.parameter import Parameter

    from sea_bringup_scripts.recorder_node import RecorderNode

    with rclpy_context() as context:
        node = RecorderNode(
            context=context,
            parameter_overrides=[Parameter("output", value=str(tmp_path / "sub" / "p.mcap"))],
        )
        try:
            descriptors = node.describe_parameters(["output", "topics", "chunk_duration"])
            assert all(d.read_only and d.description for d in descriptors)
            assert "chunk, s" in descriptors[2].description  # the unit
            result = node.set_parameters([Parameter("chunk_duration", value=1.0)])[0]
            assert not result.successful
            assert node.get_parameter("topics").value == DEFAULT_TOPICS
        finally:
            node.close()
            node.destroy_node()
    with BagReader(tmp_path / "sub" / "p.mcap") as bag:
        assert bag.complete and not bag.topics


def test_recorder_without_output_exits_with_the_parameter_named(
    node_processes: NodeProcesses,
) -> None:
    recorder = node_processes.start(RECORDER, name="recorder")
    assert wait_until(lambda: not recorder.running, EXIT_TIMEOUT_S)
    assert recorder.popen.returncode == 2
    assert "'output'" in recorder.stderr_path.read_text()


def test_recorder_that_cannot_create_its_file_exits_1_naming_it(
    node_processes: NodeProcesses,
) -> None:
    recorder = node_processes.start(RECORDER, ["-p", "output:=/dev/full"], name="recorder")
    assert wait_until(lambda: not recorder.running, EXIT_TIMEOUT_S)
    assert recorder.popen.returncode == 1, recorder.output()
    errors = [line for line in recorder.stderr_path.read_text().splitlines() if "/dev/full" in line]
    assert errors == ["recorder_node: cannot write /dev/full: No space left on device (ENOSPC)"]


# --- replay -----------------------------------------------------------------------------------


@pytest.mark.parametrize("reliability", [ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT])
@pytest.mark.parametrize(
    "durability", [DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL]
)
def test_replay_qos_restores_the_recorded_offer(
    reliability: ReliabilityPolicy, durability: DurabilityPolicy
) -> None:
    offered = QoSProfile(depth=7, reliability=reliability, durability=durability)
    recorded = parse_qos(offered_qos_yaml([qos_to_rosbag2(offered), qos_to_rosbag2(offered)]))
    qos = replay_qos(recorded)
    assert (qos.reliability, qos.durability, qos.depth) == (reliability, durability, 7)
    # DDS discovery reports no history: the default depth applies.
    unknown = parse_qos(
        offered_qos_yaml([{**qos_to_rosbag2(offered), "history": "unknown", "depth": 0}])
    )
    assert replay_qos(unknown).depth == DEFAULT_QOS.depth


def test_qos_to_rosbag2_is_rosbag2s_spelling() -> None:
    # What ros2 bag record writes for a RELIABLE, VOLATILE, KEEP_LAST 7 publisher on Jazzy.
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.RELIABLE)
    zero = {"sec": 0, "nsec": 0}
    expected = (
        "- history: keep_last\n  depth: 7\n  reliability: reliable\n  durability: volatile\n"
        "  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n"
        "  liveliness: system_default\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
        "  avoid_ros_namespace_conventions: false"
    )
    assert offered_qos_yaml([qos_to_rosbag2(profile)]) == expected
    assert qos_to_rosbag2(profile)["deadline"] == zero


def test_replay_qos_falls_back_on_mixed_or_missing_offers() -> None:
    mixed = parse_qos(
        offered_qos_yaml(
            [
                qos_to_rosbag2(QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)),
                qos_to_rosbag2(RECORDER_QOS),
            ]
        )
    )
    assert replay_qos(mixed) == DEFAULT_QOS
    assert replay_qos([]) == DEFAULT_QOS


class _FakeClock:
    """monotonic_ns and sleep of a clock that only moves when slept on."""

    def __init__(self) -> None:
        self.now_ns = 5_000_000_000

    def monotonic_ns(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.now_ns += max(1, round(seconds * 1e9))


@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0, 7.3])
def test_replay_publishes_at_absolute_deadlines(
    rate: float, tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "bag.mcap"
    sent = _write_bag(
        path, {"/clock": CLOCK_TYPE, "/torque_command": TORQUE_COMMAND_TYPE}, rng, 30, 3_000_000
    )
    clock = _FakeClock()
    monkeypatch.setattr(
        replay_module,
        "time",
        SimpleNamespace(
            monotonic_ns=clock.monotonic_ns,
            sleep=clock.sleep,
            monotonic=lambda: clock.now_ns * 1e-9,
        ),
    )
    published: list[tuple[str, int, bytes]] = []
    stop = threading.Event()

    class FakePublisher:
        def __init__(self, topic: str) -> None:
            self.topic = topic

        def publish(self, data: bytes) -> None:
            published.append((self.topic, clock.now_ns, data))
            if len(published) == 3 * 60 // 2:  # halfway through the second pass
                stop.set()

        def get_subscription_count(self) -> int:
            return 1

        def wait_for_all_acked(self, timeout: Duration) -> bool:
            return True

    node = SimpleNamespace(
        context=SimpleNamespace(ok=lambda: True),
        create_publisher=lambda cls, topic, qos: FakePublisher(topic),
        destroy_publisher=lambda pub: None,
    )
    total = replay_module.replay(path, rate=rate, loop=True, node=node, stop_event=stop)
    assert total == len(published) == 90
    first_pass = published[:60]
    log_times = [t for topic in ("/clock", "/torque_command") for t, _ in sent[topic]]
    log_times = sorted(log_times)
    t0 = first_pass[0][1]
    expected = [t0 + int((lt - log_times[0]) / rate) for lt in log_times]
    # The fake clock moves only by sleeping to the next deadline: publish times are the
    # deadlines, whatever the rate, with no accumulated rounding.
    assert [t for _, t, _ in first_pass] == expected
    with BagReader(path) as bag:
        assert [(r.topic, r.data) for r in bag.raw_messages()] == [(p[0], p[2]) for p in first_pass]


def test_replay_rejects_unknown_topics_and_rates(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "bag.mcap"
    _write_bag(path, {"/clock": CLOCK_TYPE}, rng, 3, 1)
    node = SimpleNamespace(create_publisher=lambda *a: None, destroy_publisher=lambda p: None)
    with pytest.raises(ParameterError, match="rate"):
        replay_module.replay(path, rate=0.0, node=node)
    with pytest.raises(ParameterError, match="topics"):
        replay_module.replay(path, topics=["/nope"], node=node)


_REPLAY = """
import sys
from sea_bringup_scripts.replay import replay
n = replay(sys.argv[1], rate=float(sys.argv[2]), wait_for_subscribers=float(sys.argv[3]))
print(f"published {n}")
"""


def test_replay_republishes_the_bag_in_order(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    rate, n, dt_ns = 2.0, 200, 5_000_000
    bag = tmp_path / "short.mcap"
    topics = {"/joint_states": JOINT_STATE_TYPE, "/clock": CLOCK_TYPE}
    sent = _write_bag(bag, topics, rng, n, dt_ns)
    received: dict[str, list[tuple[float, tuple]]] = {t: [] for t in topics}
    with rclpy_context() as context:
        node = rclpy.create_node("test_subscriber", context=context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, type_name in topics.items():
            node.create_subscription(
                message_class(type_name),
                topic,
                lambda msg, t=topic, ty=type_name: received[t].append(
                    (time.monotonic(), plain(ty, msg))
                ),
                qos,
            )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        player = node_processes.start_argv(
            [sys.executable, "-c", _REPLAY, str(bag), str(rate), str(DISCOVERY_TIMEOUT_S)],
            name="replay",
        )
        # The subscriber stays until the player exits: it waits for its messages to be acked.
        exited = spin_until(executor, lambda: not player.running, RECEIVE_TIMEOUT_S)
        executor.shutdown()
        node.destroy_node()
    assert exited, player.output()
    assert player.popen.returncode == 0, player.output()
    # (Fast DDS prints its own errors on stdout too.)
    assert f"published {2 * n}" in player.stdout_path.read_text().splitlines()
    for topic in topics:
        assert [p for _, p in received[topic]] == [p for _, p in sent[topic]]
    arrivals = np.array([t for t, _ in received["/joint_states"]])
    ratio = np.median(np.diff(arrivals)) / (dt_ns * 1e-9 / rate)
    print(f"replay at rate {rate}: median inter-arrival / expected = {ratio:.3f}")


# --- sea bag repair ------------------------------------------------------------------------


def test_bag_repair_of_a_recorder_killed_mid_run(
    node_processes: NodeProcesses, tmp_path: Path, rng: np.random.Generator
) -> None:
    # Issue 12 item 11: rosbags refused a killed recorder's file ("File end magic is invalid");
    # `sea bag repair` writes a complete copy with what the file holds.
    from rosbags.highlevel import AnyReaderError

    from sea_bringup_scripts import cli

    chunk_duration = 0.1
    bag, snapshot, repaired = (tmp_path / n for n in ("killed.mcap", "snap.mcap", "fixed.mcap"))
    messages = {
        "/joint_states": [make_message(JOINT_STATE_TYPE, rng, i) for i in range(3000)],
        "/torque_command": [make_message(TORQUE_COMMAND_TYPE, rng, i) for i in range(3000)],
    }
    recorder = node_processes.start(
        RECORDER, ["-p", f"output:={bag}", "-p", f"chunk_duration:={chunk_duration}"]
    )

    def chunks_written() -> bool:
        shutil.copy(bag, snapshot)
        with BagReader(snapshot) as reader:
            info = reader.topics.get("/joint_states")
            return info is not None and info.message_count >= 500

    with rclpy_context() as context:
        node = rclpy.create_node("test_publisher", context=context)
        pubs = {t: node.create_publisher(CLASS_OF[t], t, LOOP_QOS) for t in messages}
        assert wait_recorder_matched(node, pubs, recorder), recorder.output()
        publisher = threading.Thread(target=_publish_loop, args=(pubs, messages, 1e-3))
        publisher.start()
        try:
            written = wait_until(chunks_written, RECEIVE_TIMEOUT_S, poll=chunk_duration)
            recorder.send(signal.SIGKILL)
        finally:
            publisher.join()
        assert recorder.popen.wait(timeout=EXIT_TIMEOUT_S) == -signal.SIGKILL
        node.destroy_node()
    assert written, recorder.output()
    with pytest.raises(AnyReaderError, match="magic"), AnyReader([bag]):
        pass
    truncated = _read_plain(bag)
    assert cli.main(["bag", "repair", str(bag), str(repaired)]) == 0

    assert _read_plain(repaired) == truncated, "the same messages, times and order"
    with BagReader(repaired) as reader:
        assert reader.complete
    with open(repaired, "rb") as f:
        mcap = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = mcap.get_summary()
        assert summary.statistics.message_count == sum(len(m) for m in truncated.values())
        assert summary.chunk_indexes and all(c.message_index_offsets for c in summary.chunk_indexes)
        assert mcap.get_header().profile == "ros2"
        for channel in summary.channels.values():
            assert channel.metadata["topic_type_hash"] == type_hash(TYPE_OF[channel.topic])
            assert parse_qos(channel.metadata["offered_qos_profiles"])
        decoded: dict[str, list[tuple]] = {}
        for _, channel, message, msg in mcap.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append(
                (message.log_time, plain(TYPE_OF[channel.topic], msg))
            )
    assert decoded == truncated, "mcap_ros2 decoding"
    with AnyReader([repaired]) as reader:
        got: dict[str, list[tuple]] = {}
        for conn, log_time, raw in reader.messages():
            got.setdefault(conn.topic, []).append(
                (log_time, plain(conn.msgtype, reader.deserialize(raw, conn.msgtype)))
            )
    assert {t: sorted(m) for t, m in got.items()} == {t: sorted(m) for t, m in truncated.items()}
    assert set(truncated) == set(messages)
    print(
        f"SIGKILL mid-run: {bag.stat().st_size} bytes without summary; repaired "
        f"{summary.statistics.message_count} messages in {len(summary.chunk_indexes)} chunks"
    )
