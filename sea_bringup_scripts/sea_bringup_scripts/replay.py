"""Replay of a recorded MCAP bag onto its topics, with the recorded timing and QoS.

The messages are republished as the recorded CDR bytes (no deserialization), each at the
absolute deadline ``start + (log_time - first_log_time) / rate`` so that sleep errors do not
accumulate. ``/clock``, when recorded (lockstep mode), is republished like any other topic, so
nodes with ``use_sim_time`` follow the recorded sim time. The command line ``sea replay`` is
:func:`add_arguments` and :func:`main`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from sea_bringup_scripts.bag_reader import BagReader, TopicInfo
from sea_bringup_scripts.config import dds_environment
from sea_plant.ros_common import LOOP_PUBLISHER_QOS, ros_context
from sea_plant.validation import ParameterError, check_scalar

#: Publisher QoS of a topic recorded without offered QoS, and the history depth used when the
#: recorded history is not KEEP_LAST with a depth (DDS discovery does not carry the history, so
#: rosbag2 and the recorder store ``unknown``/0): the loop's own.
DEFAULT_QOS = LOOP_PUBLISHER_QOS

_RELIABILITY = {
    QosReliability.RELIABLE: ReliabilityPolicy.RELIABLE,
    QosReliability.BEST_EFFORT: ReliabilityPolicy.BEST_EFFORT,
}
_DURABILITY = {
    QosDurability.VOLATILE: DurabilityPolicy.VOLATILE,
    QosDurability.TRANSIENT_LOCAL: DurabilityPolicy.TRANSIENT_LOCAL,
}
# Where a truncated bag is said to be one: the last-resort handler prints it on stderr.
_log = logging.getLogger(__name__)
# After the last message, how long to wait for RELIABLE subscribers to acknowledge it (s).
_ACK_TIMEOUT_S = 2.0
# Longest single sleep (s): bounds the reaction time to a stop request or a context shutdown.
_MAX_SLEEP_S = 0.1


def replay_qos(offered: Sequence[Qos]) -> QoSProfile:
    """Return the publisher QoS that reproduces the recorded offers of a topic.

    Reliability and durability are the recorded ones when all publishers agreed on them (as in
    rosbag2's ``adapt_offer_to_recorded_offers``), else :data:`DEFAULT_QOS` applies. Deadline,
    lifespan and liveliness are left at their defaults: they describe the original publishers'
    timing, which a replay at another rate does not keep.

    Parameters
    ----------
    offered : sequence of rosbags ``Qos``
        :attr:`TopicInfo.offered_qos` of the topic.
    """
    if not offered or len({(q.reliability, q.durability) for q in offered}) != 1:
        return DEFAULT_QOS
    q = offered[0]
    keep_last = q.history == QosHistory.KEEP_LAST and q.depth > 0
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=q.depth if keep_last else DEFAULT_QOS.depth,
        reliability=_RELIABILITY.get(q.reliability, DEFAULT_QOS.reliability),
        durability=_DURABILITY.get(q.durability, DEFAULT_QOS.durability),
    )


def message_class(type_name: str) -> type:
    """Import the rosidl Python class of ``pkg/msg/Type``."""
    package, interface, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{interface}"), name)


def _wait_for_subscribers(
    publishers: Sequence[Publisher], timeout_s: float, stop_event: threading.Event
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop_event.is_set():
        if all(p.get_subscription_count() > 0 for p in publishers):
            return
        stop_event.wait(0.01)


def _play_once(
    bag: BagReader,
    topics: Sequence[str],
    publishers: dict[str, Publisher],
    rate: float,
    stop_event: threading.Event,
    context: Context,
) -> int:
    """Publish one pass of the bag; return the number of messages published."""
    count = 0
    start_ns = first_ns = None
    for raw in bag.raw_messages(topics):
        if start_ns is None:
            start_ns, first_ns = time.monotonic_ns(), raw.log_time_ns
        deadline_ns = start_ns + int((raw.log_time_ns - first_ns) / rate)
        while (remaining := deadline_ns - time.monotonic_ns()) > 0:
            if stop_event.is_set() or not context.ok():
                return count
            time.sleep(min(remaining * 1e-9, _MAX_SLEEP_S))
        if stop_event.is_set() or not context.ok():
            return count
        publishers[raw.topic].publish(raw.data)
        count += 1
    return count


def replay(
    path: str | Path,
    rate: float = 1.0,
    topics: Sequence[str] | None = None,
    loop: bool = False,
    node: Node | None = None,
    *,
    wait_for_subscribers: float = 0.0,
    stop_event: threading.Event | None = None,
) -> int:
    """Republish a recorded bag on its recorded topics with the recorded timing.

    Parameters
    ----------
    path : str or Path
        The bag: an ``.mcap`` file (complete, or cut off by a killed recorder, which is said
        on stderr) or a rosbag2 folder.
    rate : float
        Playback speed factor in (0, 1000]: log-time differences are divided by it
        (2.0 plays twice as fast).
    topics : sequence of str, optional
        Recorded topic names to replay (e.g. ``["/joint_states", "/clock"]``); all by default,
        including ``/clock`` when recorded. Names not in the bag raise ParameterError.
    loop : bool
        Start again at the end, until ``stop_event`` is set or the context shuts down.
    node : rclpy Node, optional
        Node to publish from; by default a node ``sea_replay`` in a new context, shut down at
        the end. Publishers are created with :func:`replay_qos` and destroyed at the end.
    wait_for_subscribers : float
        Wait up to this long, s, until every topic has a subscriber before starting (messages
        published before discovery completes reach nobody).
    stop_event : threading.Event, optional
        Set it (from another thread or a signal handler) to stop the replay.

    Returns
    -------
    int
        Number of messages published.

    Raises
    ------
    InputError
        If ``path`` is not a bag (a file without the MCAP start: empty, random bytes, ...).
    ParameterError
        If a topic is not in the bag, or ``rate`` is out of range.

    Notes
    -----
    With its own context, rclpy's signal handlers are installed: SIGINT shuts the context down,
    which stops the replay, and raises KeyboardInterrupt in the caller after the cleanup.
    """
    rate = check_scalar("rate", rate, 0.0, 1000.0, lo_open=True)
    check_scalar("wait_for_subscribers", wait_for_subscribers, 0.0, 3600.0)
    stop_event = stop_event or threading.Event()
    own_context = None
    if node is None:
        own_context = Context()
        rclpy.init(context=own_context)
        node = rclpy.create_node("sea_replay", context=own_context)
    publishers: dict[str, Publisher] = {}
    try:
        with BagReader(path) as bag:
            if not bag.complete:
                _log.warning("sea replay: %s", bag.truncation_note())
            selected = list(bag.topics) if topics is None else list(topics)
            for name in selected:
                info: TopicInfo | None = bag.topics.get(name)
                if info is None:
                    allowed = "topics of the bag: " + ", ".join(bag.topics)
                    raise ParameterError("topics", name, allowed)
                publishers[name] = node.create_publisher(
                    message_class(info.type_name), name, replay_qos(info.offered_qos)
                )
            _wait_for_subscribers(list(publishers.values()), wait_for_subscribers, stop_event)
            total = 0
            while True:
                published = _play_once(bag, selected, publishers, rate, stop_event, node.context)
                total += published
                if not (loop and published) or stop_event.is_set() or not node.context.ok():
                    break
        if node.context.ok():
            for pub in publishers.values():
                pub.wait_for_all_acked(Duration(seconds=_ACK_TIMEOUT_S))
        return total
    finally:
        for pub in publishers.values():
            node.destroy_publisher(pub)
        if own_context is not None:
            node.destroy_node()
            rclpy.try_shutdown(context=own_context)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sea replay``."""
    parser.add_argument("bag", help="recorded run (.mcap)")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="speed factor of the recorded timing (default 1)"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument(
        "--topic",
        action="append",
        dest="topics",
        help="replay this recorded topic only (repeatable; default: all, /clock included)",
    )
    parser.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every topic before starting",
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: inherited)")


def main(args: argparse.Namespace) -> int:
    """Run ``sea replay`` (:func:`replay`) until the end or SIGINT/SIGTERM; exit code 0."""
    if args.domain_id is not None:
        check_scalar("domain-id", args.domain_id, 0, 232)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.update(dds_environment(os.environ))  # before the context: Fast DDS reads it once
    stop = threading.Event()
    handled = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda _signum, _frame: stop.set()) for s in handled}
    context = ros_context(args.domain_id)
    node = rclpy.create_node("sea_replay", context=context)
    try:
        count = replay(
            args.bag,
            args.rate,
            args.topics,
            args.loop,
            node,
            wait_for_subscribers=args.wait_for_subscribers,
            stop_event=stop,
        )
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"sea replay: {count} messages published from {args.bag}")
    return 0
