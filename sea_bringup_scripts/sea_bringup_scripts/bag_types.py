"""The message types of the suite's bags, as rosbag2 writes them on Jazzy (no rclpy import).

- :func:`message_definition`: the ``ros2msg`` schema text rosbag2 stores, built from the
  installed ``.msg`` files with their comments (rosbags' ``Typestore.generate_msgdef`` drops
  them, and the text would differ from ``ros2 bag record``'s);
- :func:`type_hash`: the RIHS01 hash of rosbags' Jazzy type store;
- :func:`typestore_for`: a rosbags type store parsed from those definitions (what a reader of
  the bag builds from its schemas);
- :func:`cdr_size`: the true end of rclpy's padded CDR buffers;
- :func:`offered_qos_yaml`: the ``offered_qos_profiles`` channel metadata.
"""

from __future__ import annotations

import functools
import re
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from sea_plant.validation import ParameterError

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
#: Separator line between the definitions in a ``ros2msg`` schema (rosbag2, 80 '=').
DEFINITION_SEPARATOR = "=" * 80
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

#: rosbags' type store of the ROS 2 Jazzy interfaces.
JAZZY_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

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


def _msg_file(type_name: str) -> Path:
    """Path of the ``.msg`` file of a type under its package's share directory."""
    package, interface, name = _split_type_name(type_name)
    try:
        share = Path(get_package_share_directory(package, print_warning=False))
    except (PackageNotFoundError, OSError) as exc:
        # OSError: AMENT_PREFIX_PATH unset; both mean the prefix path does not hold the package.
        raise LookupError(
            f"package of {type_name!r} not found via AMENT_PREFIX_PATH: {exc}"
        ) from exc
    path = share / interface / f"{name}.msg"
    if not path.is_file():
        raise LookupError(f"no .msg file for {type_name!r}: {path} does not exist")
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
        text = _msg_file(name).read_text()
        for dep in _msg_dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                text += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + append_recursive(dep)
        return text

    return append_recursive(type_name)


def type_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of a message type, from rosbags' Jazzy type store.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).

    Returns
    -------
    str
        ``RIHS01_<64 hex digits>``, the value rosbag2 stores as channel metadata
        ``topic_type_hash`` (rosidl's, for the Jazzy interfaces).

    Raises
    ------
    LookupError
        If the type is not one of Jazzy's.
    """
    full = full_type_name(type_name)
    if full not in JAZZY_TYPESTORE.fielddefs:
        raise LookupError(f"{full!r} is not a message type of ROS 2 Jazzy")
    return JAZZY_TYPESTORE.hash_rihs01(full)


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
