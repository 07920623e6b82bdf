"""Recorder node: the SEA closed-loop topics into one MCAP file (a thin adapter over bag_writer).

Run it with ``ros2 run sea_bringup_scripts recorder_node --ros-args -p output:=run.mcap`` or
``python -m sea_bringup_scripts.recorder_node --ros-args -p output:=run.mcap``; stop it with
SIGINT (Ctrl-C) or SIGTERM. It prints one line per topic with the received, written and lost
counts. Exit codes: 0, 1 after a write error (e.g. a full disk), 2 on a bad parameter.
"""

from __future__ import annotations

import errno
import json
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import TransitionEvent
from rclpy.callback_groups import CallbackGroup
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from sea_bringup_scripts.bag_writer import ChannelCounts, McapRecordWriter
from sea_bringup_scripts.recording import DEFAULT_TOPICS, METADATA_NAME
from sea_plant.param_table import ParamDecl
from sea_plant.ros_common import ThrottledLogger, bound_exit, release_ros, reliable_qos
from sea_plant.ros_params import check_known_parameters, declare_all, parse_help
from sea_plant.validation import ParameterError

#: Subscription QoS of every recorded topic. RELIABLE so that no message offered by the loop's
#: RELIABLE publishers (KEEP_LAST 1000) is lost; depth 10000 (10 s of a 1 kHz topic) because
#: a recorder that stalls wakes to a backlog: a KEEP_LAST reader queue replaces its oldest
#: unread samples without telling anyone (depth 1000 lost hundreds of states after two
#: 0.6 s stalls, docs/safety.md); VOLATILE because nothing published before the recorder
#: started is wanted. A BEST_EFFORT publisher does not match it (rclpy logs "incompatible QoS").
RECORDER_QOS = reliable_qos(10000)

#: Message type of each known topic, by the last component of its name.
TOPIC_TYPES: dict[str, type] = {
    "joint_states": JointState,
    "reference": JointTrajectory,
    "torque_command": Float64MultiArray,
    "estimates": Float64MultiArray,
    "diagnostics": DiagnosticArray,
    "clock": Clock,
    "transition_event": TransitionEvent,
}


# After a stop request, callbacks keep running until no message arrived for this long (s), so
# that messages already delivered to the process are written; at most for _DRAIN_MAX_S.
_DRAIN_IDLE_S = 0.1
_DRAIN_MAX_S = 2.0
#: Longest wait between two takes of the recorded messages, s (wall time). The loop's
#: messages wait in the subscriptions' queues (depth 10000) meanwhile: the recorder wakes up
#: 200 times a second instead of 3000, off the loop's cores (README, Performance).
POLL_PERIOD_S = 0.005


class PolledGroup(CallbackGroup):
    """A callback group no executor runs: the node takes its subscriptions' messages itself.

    :meth:`RecorderNode.take_all` empties the queues in one go, every
    :data:`POLL_PERIOD_S`; an executor would wake up and run one Python callback per
    message (80-200 us each at 3000 messages a second, measured), which took half a core
    of the two that the real-time loop runs on.
    """

    def can_execute(self, entity: object) -> bool:
        """Never: the executor does not wait on, nor take, these entities."""
        return False

    def beginning_execution(self, entity: object) -> bool:
        """Never (see :meth:`can_execute`)."""
        return False

    def ending_execution(self, entity: object) -> None:
        """Nothing to release."""


def _qos_time(d: Duration) -> QosTime:
    return QosTime(*divmod(d.nanoseconds, 1_000_000_000))


def qos_to_rosbag2(profile: QoSProfile) -> dict[str, object]:
    """Return a QoS profile as rosbag2 writes it into ``offered_qos_profiles`` (Jazzy).

    The profile becomes a rosbags ``Qos`` (the policies by their rmw names), which rosbags'
    ``dump_qos_v9`` spells as rosbag2 does: lower-case policy names (``keep_last``,
    ``reliable``, ``volatile``, ``automatic``), durations ``{sec, nsec}``, infinite being
    ``{9223372036, 854775807}``.
    """
    qos = Qos(
        history=QosHistory[profile.history.name],
        depth=profile.depth,
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness[profile.liveliness.name],
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )
    return dict(dump_qos_v9([qos])[0])


def topic_type(name: str) -> type:
    """Message class of a known topic name (relative or absolute), else ParameterError."""
    msg_type = TOPIC_TYPES.get(name.rstrip("/").rsplit("/", 1)[-1])
    if msg_type is None:
        raise ParameterError("topics", name, "names ending in one of " + ", ".join(TOPIC_TYPES))
    return msg_type


def _type_name(msg_type: type) -> str:
    # rosidl classes live in pkg.msg._module: their __module__ gives the package.
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


#: The recorder's parameters (all read-only).
RECORDER_DECLS = (
    ParamDecl("output", "", "path of the .mcap file to write (overwritten); required"),
    ParamDecl(
        "topics", list(DEFAULT_TOPICS), "topics to record (names ending in a known topic name)"
    ),
    ParamDecl(
        "chunk_duration",
        0.5,
        "longest log-time span of an MCAP chunk",
        unit="s",
        lo=0.0,
        hi=3600.0,
        lo_open=True,
    ),
)


class RecorderNode(Node):
    """Records the closed-loop topics into an MCAP file readable by rosbag2, rosbags, Foxglove.

    Subscribed topics (names relative to the node's namespace but ``/diagnostics`` and
    ``/clock``, remappable; QoS
    :data:`RECORDER_QOS`: RELIABLE, KEEP_LAST 10000, VOLATILE; raw CDR, no deserialization;
    taken by :meth:`take_all` every :data:`POLL_PERIOD_S` at most, not by an executor):

    - ``joint_states`` (sensor_msgs/msg/JointState, 1 kHz)
    - ``reference`` (trajectory_msgs/msg/JointTrajectory, 1 kHz)
    - ``torque_command`` (std_msgs/msg/Float64MultiArray, 1 kHz)
    - ``estimates`` (std_msgs/msg/Float64MultiArray, 1 kHz, ``adaptive_dsc_node`` only)
    - ``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray, ~1 Hz, every node's reports)
    - ``/clock`` (rosgraph_msgs/msg/Clock, lockstep mode only)

    and any other topic of ``topics`` whose name ends in one of :data:`TOPIC_TYPES`, e.g. the
    lifecycle events ``/plant_node/transition_event`` (lifecycle_msgs/msg/TransitionEvent)
    that ``sea run`` adds.

    Service ``~/matched`` (std_srvs/srv/Trigger): ``message`` is the JSON ``{topic: n}`` of
    the publishers each subscription has matched, so that a launcher can wait until the
    recorder is connected before it starts the loop (``sea run`` does).

    A topic's channel is created in the file on its first message, with the QoS offered by the
    publishers the ROS graph lists at that moment as channel metadata (none if they are gone by
    then); a topic that never publishes (``/clock`` outside lockstep mode) is not in the file.

    Log time and publish time, as rosbag2 records them: the reception and the source
    timestamps of the middleware (system clock, ns); with ``use_sim_time``, the node clock
    (sim time) when the messages are taken (each /clock message wakes the node, so that is
    the sim time at reception). The messages of a take are written in the order of their
    reception, across topics.

    Parameters (ROS, read-only)
    ---------------------------
    output : string, required
        Path of the .mcap file to write (overwritten).
    topics : string array, default ``DEFAULT_TOPICS``
        Topics to record; each name must end in a known topic name.
    chunk_duration : double, default 0.5
        Longest log-time span of an MCAP chunk, s, in (0, 3600]. A SIGKILL loses the messages
        of the open chunk: those of the last 1.5 chunk_duration at most.

    :meth:`close` writes the MCAP metadata record ``sea_recorder``: one key per topic, value the
    JSON ``{"received": n, "written": m, "lost": k}``.

    Write errors (a full disk, ENOSPC): the recording stops at the first one, with one error
    log line naming the file and the cause; the file is cut to its last complete chunk (readable
    by :class:`~sea_bringup_scripts.bag_reader.BagReader`); the node keeps running and receiving,
    so its publishers (the control loop) see a subscriber that keeps acknowledging, and counts
    each message it could not write as ``lost``. At the stop it closes the file (no summary)
    and logs the counts; the process exits with code 1.
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__("sea_recorder", **kwargs)
        values = declare_all(self, RECORDER_DECLS)
        check_known_parameters(self)  # a misspelt key stops it before the file is made
        output, topics = values["output"], values["topics"]
        chunk_duration = values["chunk_duration"]
        if not output:
            raise ParameterError("output", output, "a non-empty file path")
        types = {name: topic_type(name) for name in topics}
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        Path(output).parent.mkdir(parents=True, exist_ok=True)
        self._writer = McapRecordWriter(output, chunk_duration=chunk_duration)
        self.output = Path(output)
        self._types: dict[str, str] = {}  # resolved topic -> pkg/msg/Type
        self._subscriptions_by_topic: dict[str, Subscription] = {}
        polled = PolledGroup()
        for name, msg_type in types.items():
            resolved = self.resolve_topic_name(name)  # namespace and remappings applied
            self._types[resolved] = _type_name(msg_type)
            self._subscriptions_by_topic[resolved] = self.create_subscription(
                msg_type, name, _taken_by_take_all, RECORDER_QOS, raw=True, callback_group=polled
            )
        self.create_service(Trigger, "~/matched", self._on_matched)
        # Closes the chunk of a topic gone quiet: a chunk stays open 1.5 chunk_duration at most.
        self._timer = self.create_timer(chunk_duration / 2, self._on_timer)
        self.received = 0
        self._error_logged = False
        self.throttled = ThrottledLogger(self.get_logger())
        self.get_logger().info(f"recording {', '.join(self._types)} to {output}")

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def take_all(self) -> int:
        """Take every message waiting in the subscriptions and write them; return how many.

        They are written in the order of their reception (the middleware's timestamp).
        """
        taken: list[tuple[int, int, str, bytes]] = []
        for topic, subscription in self._subscriptions_by_topic.items():
            handle = subscription.handle
            with handle:
                while (message := handle.take_message(subscription.msg_type, True)) is not None:
                    data, info = message
                    received, sent = info["received_timestamp"], info["source_timestamp"]
                    taken.append((received, sent, topic, data))
        taken.sort(key=lambda m: m[0])
        now = self._now_ns() if self._sim_time else None
        for received, sent, topic, data in taken:
            self._write(topic, data, received if now is None else now, sent if now is None else now)
        return len(taken)

    def _write(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        self.received += 1
        channel = self._writer.channel_id(topic)
        if channel is None:
            publishers = self.get_publishers_info_by_topic(topic)
            offered = [qos_to_rosbag2(p.qos_profile) for p in publishers]
            channel = self._writer.add_channel(topic, self._types[topic], offered)
        if not self._writer.write(channel, data, log_time, publish_time):
            if self._writer.error is not None:
                self._log_write_error()
            else:
                self.throttled.warning(
                    topic, f"{topic}: dropped a message that is not a CDR {self._types[topic]}"
                )

    def matched_publishers(self) -> dict[str, int]:
        """Publishers each subscription has matched, by resolved topic name."""
        return {t: s.get_publisher_count() for t, s in self._subscriptions_by_topic.items()}

    def _on_matched(self, _request: Trigger.Request, response: Trigger.Response) -> object:
        response.success = True
        response.message = json.dumps(self.matched_publishers())
        return response

    def _on_timer(self) -> None:
        self._writer.flush_if_due(self._now_ns())
        if self._writer.error is not None:
            self._log_write_error()

    def _log_write_error(self) -> None:
        """Log the write error once: every later message is only counted as lost."""
        if not self._error_logged:
            self._error_logged = True
            self.get_logger().error(
                f"{self._writer.error_text()}; still receiving, counting the lost messages"
            )

    @property
    def error(self) -> OSError | None:
        """The write error that stopped the recording, or None."""
        return self._writer.error

    def close(self) -> dict[str, dict[str, int]]:
        """Write the counts record and the summary, close the file and log the counts.

        Returns
        -------
        dict
            ``{topic: {"received": n, "written": m, "lost": k}}`` for every subscribed topic.
        """
        if not self._writer.closed:
            self._writer.add_metadata(
                METADATA_NAME, {t: json.dumps(c) for t, c in self.counts.items()}
            )
            self._writer.close()
            if self._writer.error is not None:
                self._log_write_error()  # also when the summary was what failed
            for topic, c in self.counts.items():
                self.get_logger().info(
                    f"{topic}: received {c['received']}, written {c['written']}, lost {c['lost']}"
                )
            if self._writer.error is None:
                self.get_logger().info(f"closed {self.output}")
            else:
                lost = sum(c["lost"] for c in self.counts.values())
                self.get_logger().error(
                    f"closed {self.output} without summary after a write error: {lost} messages "
                    "lost"
                )
        return self.counts

    @property
    def counts(self) -> dict[str, dict[str, int]]:
        """``{topic: {"received": n, "written": m, "lost": k}}`` of every subscribed topic."""
        counts = self._writer.counts
        return {t: asdict(counts.get(t, ChannelCounts())) for t in self._types}


def _taken_by_take_all(_data: bytes) -> None:
    """The subscriptions' callback, which no executor calls (:class:`PolledGroup`)."""


def spin_until_stopped(
    executor: Executor, stop: Callable[[], bool], take: Callable[[], int]
) -> None:
    """Spin and ``take()`` until ``stop()``, then until ``take()`` finds nothing for a short time.

    ``executor`` runs the timer and the services (and, with sim time, /clock); ``take``
    writes the recorded messages. The second phase writes the messages already delivered to
    the process when the stop request came (bounded to a few seconds if publishers keep
    publishing).
    """
    while not stop():
        executor.spin_once(timeout_sec=POLL_PERIOD_S)
        take()
    deadline = time.monotonic() + _DRAIN_MAX_S
    idle_since = time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - idle_since < _DRAIN_IDLE_S:
        executor.spin_once(timeout_sec=POLL_PERIOD_S)
        if take():
            idle_since = time.monotonic()


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM, then close the file with its summary.

    Returns 0, or 1 when a write error stopped the recording (or the file cannot be created),
    2 on a bad parameter.
    """
    # rclpy's own handlers would shut the context down at once, losing the messages still in
    # the subscription queues; ours only request the stop and the loop drains the queues first.
    parse_help(
        "recorder_node",
        "Record the closed-loop topics to one MCAP file until SIGINT or SIGTERM.",
        RECORDER_DECLS,
        args,
    )
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping: list[int] = []

    def request_stop(signum: int, _frame: object) -> None:
        stopping.append(signum)

    def stop_requested() -> bool:
        return bool(stopping) or not rclpy.ok()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    node = None
    error = None
    try:
        node = RecorderNode()
        # Not the EventsExecutor of the loop's nodes: it ignores callback groups (measured: it
        # runs a PolledGroup's callbacks, and the messages would be lost).
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_stopped(executor, stop_requested, node.take_all)
    except (ParameterError, InvalidParameterTypeException) as exc:
        print(f"recorder_node: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file cannot be created or its header written
        cause = f"{exc.strerror} ({errno.errorcode.get(exc.errno or 0, '?')})"
        print(f"recorder_node: cannot write {exc.filename}: {cause}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.close()
            error = node.error
            bound_exit()  # once the file is complete: the teardown cannot cut it short
            node.destroy_node()
        node = executor = None  # the last references: release_ros frees them
        release_ros()
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
