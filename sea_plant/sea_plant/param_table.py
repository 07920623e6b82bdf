"""The one parameter table of a node, free of rclpy: declarations, validation, ``--help`` text.

A node lists its parameters once, as :class:`ParamDecl` entries: name, default (its type
too), description, unit, range or choices, read-only. The core objects' tables are made of
the same entries (the physics, :data:`sea_plant.params.PHYSICS_DECLS`; the gains,
:data:`sea_controller.backstepping.GAIN_DECLS`), which validate the core objects too. The
node's list gives the ROS declarations and descriptors (:mod:`sea_plant.ros_params`), the
validation at start and at run time, the ``--help`` text, the README tables
(``tools/readme_params.py``) and the offline reading of a parameter file's section
(:func:`section_values`, what ``sea sim`` uses), so that a value means the same everywhere.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, replace

from sea_plant.safety import DEFAULT_JOINT_POSITION_LIMIT
from sea_plant.validation import (
    ParameterError,
    check_name_list,
    check_scalar,
    check_vector,
    default_names,
    interval_text,
    names_allowed,
)

#: The parameters rclpy declares on every node itself (a parameter file may set them).
RCLPY_PARAMETERS = ("use_sim_time",)


@dataclass(frozen=True)
class ParamDecl:
    """One parameter: name, default (its type too), meaning, unit and allowed values.

    Everything after ``description`` is keyword-only. ``lo``/``hi`` bound a number or every
    element of a number list (None: unbounded; ``lo_open``/``hi_open``: the end excluded);
    ``choices`` lists the allowed strings. ``per_joint``: the value is one per joint (a list)
    or, for a gain, one value for every joint.
    """

    name: str
    default: object
    description: str
    _: KW_ONLY
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None
    read_only: bool = True
    per_joint: bool = False
    #: A list of names (:func:`~sea_plant.validation.check_name_list`): as many as the default
    #: has, unique, non-empty.
    names: bool = False

    @property
    def meaning(self) -> str:
        """The description with the unit (and ``one per joint`` for a per-joint list)."""
        unit = f", {self.unit}" if self.unit else ""
        per_joint = ", one per joint" if self.per_joint and isinstance(self.default, list) else ""
        return f"{self.description}{unit}{per_joint}"

    @property
    def bounds(self) -> dict[str, object]:
        """The range as the keywords of ``check_scalar`` and ``check_vector``."""
        return {"lo": self.lo, "hi": self.hi, "lo_open": self.lo_open, "hi_open": self.hi_open}

    @property
    def interval(self) -> str:
        """The allowed interval of a number or of each element of a list, e.g. ``(0, inf)``."""
        return interval_text(self.lo, self.hi, self.lo_open, self.hi_open)

    @property
    def allowed(self) -> str:
        """Human-readable allowed values, as in the ParameterError messages."""
        if self.choices is not None:
            return " | ".join(self.choices)
        if self.names:
            return names_allowed(len(self.default))
        if isinstance(self.default, bool):
            return "true | false"
        bounded = self.lo is not None or self.hi is not None
        within = f" in {self.interval}" if bounded else ""
        if isinstance(self.default, int):
            return f"an integer{within}"
        if isinstance(self.default, float):
            return f"a finite floating-point number{within}"
        if isinstance(self.default, list) and all(isinstance(v, float) for v in self.default):
            return f"a list of finite floating-point numbers{', each' if bounded else ''}{within}"
        return f"a {type(self.default).__name__}"


def prefixed(decls: Iterable[ParamDecl], prefix: str, what: str = "") -> list[ParamDecl]:
    """``decls`` named ``prefix + name``, described ``what + description`` (a node's view).

    E.g. the physics table as a controller's nominal model (``"nominal."``, "nominal model:
    "), or the gains table as a node's gains (``"gain: "``).
    """
    return [replace(d, name=prefix + d.name, description=what + d.description) for d in decls]


def joint_range_decls() -> list[ParamDecl]:
    """``joint_position_min`` / ``joint_position_max`` (:class:`~sea_plant.safety.JointRange`).

    One declaration for the nodes that check positions against the joint range (controller:
    each reference; trajectory node: its targets at start), so that both read the same values
    from a parameter file.
    """
    limit = DEFAULT_JOINT_POSITION_LIMIT
    return [
        ParamDecl(
            f"joint_position_{end}",
            [sign * limit],
            f"{end}imum link angle q, rad: one value for every joint or one per joint "
            f"(default {sign * limit:.4g}: one turn centred on q = 0); a reference or target "
            "beyond it is rejected",
        )
        for end, sign in (("min", -1.0), ("max", 1.0))
    ]


#: The name-list parameters of :func:`name_decls`, declared once N is known.
NAME_PARAMETERS = ("joint_names", "motor_names")


def name_decls(n: int = 2, motors: bool = True) -> list[ParamDecl]:
    """``joint_names`` (and ``motor_names``): the names of an N-joint arm's joints and motors.

    One declaration for every node that publishes or reads them (plant, driver: the
    joint_states names; trajectory: the reference's joint_names; controllers: the names they
    look up), so that a driver's own names (those of its URDF) go in one parameter file. The
    defaults, ``joint1..N`` and ``motor1..N``, depend on N: a node declares these once it
    knows N (:func:`sea_plant.ros_params.declare_names`); ``n`` here sets the defaults shown
    by ``--help``.
    """
    decls = [
        ParamDecl(
            "joint_names",
            default_names("joint", n),
            "names of the joints (links), one per joint, in joint order (default joint1..N)",
            names=True,
        )
    ]
    if motors:
        decls.append(
            ParamDecl(
                "motor_names",
                default_names("motor", n),
                "names of the motors, one per joint, in joint order (default motor1..N)",
                names=True,
            )
        )
    return decls


def frame_id_decl(topic: str) -> ParamDecl:
    """``frame_id``: the ``header.frame_id`` of the node's ``topic`` messages."""
    return ParamDecl(
        "frame_id",
        "",
        f"header.frame_id of {topic} (joint-space data: empty by default; e.g. the URDF's "
        "base link)",
    )


#: The lifecycle's start parameter of every managed node (``docs/driver_interface.md``).
AUTOSTART_DECL = ParamDecl(
    "autostart",
    True,
    "true: configure and activate at start; false: wait in the lifecycle state "
    "unconfigured for a manager (sea run, sea check-driver) to drive the transitions",
)


def without_names(decls: Iterable[ParamDecl]) -> list[ParamDecl]:
    """``decls`` without :data:`NAME_PARAMETERS` (declared later, by ``declare_names``)."""
    return [d for d in decls if d.name not in NAME_PARAMETERS]


def validate_value(decl: ParamDecl, value: object) -> object:
    """Check a value against its declaration; return it (numbers as float) or raise."""
    if decl.choices is not None:
        if value not in decl.choices:
            raise ParameterError(decl.name, value, decl.allowed)
        return value
    if decl.names:
        return check_name_list(decl.name, value, len(decl.default))
    if isinstance(decl.default, float):
        return check_scalar(decl.name, value, **decl.bounds)
    if isinstance(decl.default, int) and not isinstance(decl.default, bool):
        check_scalar(decl.name, value, **decl.bounds)
        return value
    if isinstance(decl.default, list) and all(isinstance(v, float) for v in decl.default):
        arr = check_vector(decl.name, value, None, **decl.bounds)
        return [float(v) for v in arr]
    return value


def help_text(decls: Sequence[ParamDecl]) -> str:
    """The parameter list of a ``--help`` text: name, type, default, meaning and range."""
    lines = ["parameters (set with --ros-args -p name:=value or --params-file FILE):"]
    for d in decls:
        if isinstance(d.default, list):
            kind = "string list" if d.default and isinstance(d.default[0], str) else "float list"
        else:
            kind = type(d.default).__name__
        ro = ", read-only" if d.read_only else ""
        lines.append(f"  {d.name} ({kind}{ro}, default {d.default!r})")
        lines.append(f"      {d.meaning}; allowed: {d.allowed}")
    return "\n".join(lines)


def section_values(decls: Sequence[ParamDecl], section: Mapping[str, object]) -> dict[str, object]:
    """The validated values a node of ``decls`` takes from a parameter file's ``section``.

    What the node's declarations give (:func:`sea_plant.ros_params.declare_all`) for the same
    section: the default of each parameter the section does not set, every value checked by
    :func:`validate_value`. Keys of the section that are not in ``decls`` are left out (the
    node itself refuses them, :func:`sea_plant.ros_params.check_known_parameters`).

    Raises
    ------
    ParameterError
        A value out of its declaration's range.
    """
    return {d.name: validate_value(d, section.get(d.name, d.default)) for d in decls}
