"""Small closed-loop bags written without ROS, for the tests of the bag readers and `sea analyze`.

The messages are the loop's (joint_states, reference, torque_command, diagnostics of a DSC-BC
node) on a 1 ms grid, serialized with rosbags' Jazzy type store; they go to an MCAP file through
the recorder's writer, or to a rosbag2 folder through rosbags' own writer (as a conversion or
``ros2 bag record`` leaves one).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from sea_bringup_scripts.bag_writer import McapRecordWriter

STORE = get_typestore(Stores.ROS2_JAZZY)
N_JOINTS = 2
JOINT_NAMES = [f"joint{i + 1}" for i in range(N_JOINTS)] + [
    f"motor{i + 1}" for i in range(N_JOINTS)
]
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/reference": "trajectory_msgs/msg/JointTrajectory",
    "/torque_command": "std_msgs/msg/Float64MultiArray",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
START_NS = 1_000_000_000
DT_NS = 1_000_000

#: ``names(i)``: the joint_states names of message ``i``.
Names = Callable[[int], Sequence[str]]


def _header(ns: int) -> object:
    sec, nanosec = divmod(ns, 1_000_000_000)
    return STORE.types["std_msgs/msg/Header"](
        stamp=STORE.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
    )


def loop_messages(
    n: int,
    rng: np.random.Generator,
    names: Names = lambda _i: JOINT_NAMES,
    reference_names: Sequence[str] = JOINT_NAMES[:N_JOINTS],
) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log_time_ns, cdr)`` of ``n`` loop periods, in log-time order."""
    types = STORE.types
    for i in range(n):
        t_ns = START_NS + i * DT_NS
        state = types["sensor_msgs/msg/JointState"](
            header=_header(t_ns),
            name=list(names(i)),
            position=rng.normal(size=2 * N_JOINTS),
            velocity=rng.normal(size=2 * N_JOINTS),
            effort=rng.normal(size=2 * N_JOINTS),
        )
        point = types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=rng.normal(size=N_JOINTS),
            velocities=rng.normal(size=N_JOINTS),
            accelerations=rng.normal(size=N_JOINTS),
            effort=np.empty(0),
            time_from_start=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        )
        reference = types["trajectory_msgs/msg/JointTrajectory"](
            header=_header(t_ns), joint_names=list(reference_names), points=[point]
        )
        command = types["std_msgs/msg/Float64MultiArray"](
            layout=types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
            data=rng.normal(size=N_JOINTS),
        )
        yield "/joint_states", t_ns, STORE.serialize_cdr(state, TOPICS["/joint_states"])
        yield "/reference", t_ns, STORE.serialize_cdr(reference, TOPICS["/reference"])
        yield "/torque_command", t_ns, STORE.serialize_cdr(command, TOPICS["/torque_command"])
        if i % 100 == 0:
            status = types["diagnostic_msgs/msg/DiagnosticStatus"](
                level=0, name="dsc_node", message="ok", hardware_id="sea", values=[]
            )
            diag = types["diagnostic_msgs/msg/DiagnosticArray"](
                header=_header(t_ns), status=[status]
            )
            yield "/diagnostics", t_ns, STORE.serialize_cdr(diag, TOPICS["/diagnostics"])


def write_loop_mcap(
    path: Path,
    n: int,
    rng: np.random.Generator,
    names: Names = lambda _i: JOINT_NAMES,
    reference_names: Sequence[str] = JOINT_NAMES[:N_JOINTS],
) -> Path:
    """An MCAP file of ``n`` loop periods, written by the recorder's writer."""
    with McapRecordWriter(path, chunk_duration=0.05) as writer:
        channels = {t: writer.add_channel(t, ty) for t, ty in TOPICS.items()}
        for topic, t_ns, data in loop_messages(n, rng, names, reference_names):
            assert writer.write(channels[topic], data, t_ns)
    return path


def write_loop_rosbag2(
    folder: Path, n: int, rng: np.random.Generator, storage: str = "mcap"
) -> Path:
    """A rosbag2 folder (``metadata.yaml`` and one ``.mcap`` or ``.db3``) by rosbags' writer."""
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        connections = {t: writer.add_connection(t, ty, typestore=STORE) for t, ty in TOPICS.items()}
        for topic, t_ns, data in loop_messages(n, rng):
            writer.write(connections[topic], t_ns, data)
    return folder
