"""A node's parameter table, free of rclpy: declarations, validation, ``--help`` text.

A node lists its parameters once, as :class:`ParamDecl` entries (physics ones generated from
:data:`~sea_plant.params.SEA_PARAM_SPECS` by :func:`physics_decls`). The same list gives the
ROS declarations and descriptors (:mod:`sea_plant.ros_params`), the validation at start, the
``--help`` text, the README tables and the offline reading of a parameter file's section
(:func:`section_values`, what ``sea sim`` uses), so that a value means the same everywhere.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

from sea_plant.params import SEA_PARAM_SPECS, SeaParams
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


class ParamDecl(NamedTuple):
    """One ROS parameter of a node: name, default (its type too), meaning and allowed values.

    ``lo``/``hi``/``lo_open`` bound a number or every element of a number list (None:
    unbounded); ``choices`` lists the allowed strings. ``description`` says what it is and its
    unit.
    """

    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    read_only: bool = True
    #: A list of names (:func:`~sea_plant.validation.check_name_list`): as many as the default
    #: has, unique, non-empty.
    names: bool = False

    @property
    def interval(self) -> str:
        """The allowed interval of a number or of each element of a list, e.g. ``(0, inf)``."""
        return interval_text(self.lo, self.hi, self.lo_open, False)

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


def physics_decls(
    prefix: str = "", defaults: SeaParams | None = None, what: str = ""
) -> list[ParamDecl]:
    """Declarations of the :class:`SeaParams` fields, from :data:`SEA_PARAM_SPECS`.

    Parameters
    ----------
    prefix : str
        Prepended to each field name (e.g. ``"nominal."`` for a controller's nominal model).
    defaults : SeaParams, optional
        Default values; the paper's Table 1 (``SeaParams()``) if omitted.
    what : str
        Prepended to each description (e.g. ``"nominal "``).
    """
    values = (defaults or SeaParams()).to_dict()
    decls = []
    for name, spec in SEA_PARAM_SPECS.items():
        per_joint = ", one per joint" if spec.per_joint else ""
        decls.append(
            ParamDecl(
                prefix + name,
                values[name],
                f"{what}{spec.description}, {spec.unit}{per_joint}",
                spec.lo,
                spec.hi,
                spec.lo_open,
            )
        )
    return decls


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
        return check_scalar(decl.name, value, decl.lo, decl.hi, lo_open=decl.lo_open)
    if isinstance(decl.default, int) and not isinstance(decl.default, bool):
        check_scalar(decl.name, value, decl.lo, decl.hi, lo_open=decl.lo_open)
        return value
    if isinstance(decl.default, list) and all(isinstance(v, float) for v in decl.default):
        arr = check_vector(decl.name, value, None, decl.lo, decl.hi, lo_open=decl.lo_open)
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
        lines.append(f"      {d.description}; allowed: {d.allowed}")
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
