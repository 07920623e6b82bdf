"""Physical parameters of a planar serial SEA arm (numpy only).

:data:`PHYSICS_DECLS` is the one table of the arm's physics (description, unit, range,
default): the plant node declares its ROS parameters from it, a controller node its nominal
model, and :class:`SeaParams` validates against it. Both nodes build their ``SeaParams``
with :func:`params_from_values`; ``sea sim`` builds one from a YAML file.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

from sea_plant.param_table import ParamDecl
from sea_plant.validation import ParameterError, check_scalar, check_vector

#: The physics table: every field of :class:`SeaParams` with its description (paper symbol),
#: unit, range and default (the paper's Table 1). The plant declares it as is, a controller
#: as its nominal model (``nominal.<field>``); :class:`SeaParams` validates against it.
PHYSICS_DECLS: dict[str, ParamDecl] = {
    d.name: d
    for d in (
        ParamDecl(
            "link_mass",
            [2.35, 1.53],
            "m_i, mass of link i",
            unit="kg",
            lo=0.0,
            lo_open=True,
            per_joint=True,
        ),
        ParamDecl(
            "link_length",
            [0.25, 0.25],
            "l_i, length of link i (joint i to joint i+1)",
            unit="m",
            lo=0.0,
            lo_open=True,
            per_joint=True,
        ),
        ParamDecl(
            "link_com",
            [0.125, 0.125],
            "l_ci, distance from joint i to the centre of mass of link i",
            unit="m",
            lo=0.0,
            per_joint=True,
        ),
        ParamDecl(
            "link_inertia",
            [0.0, 0.0],
            "I_i, inertia of link i about its centre of mass (0: point mass, as in the paper)",
            unit="kg m^2",
            lo=0.0,
            per_joint=True,
        ),
        ParamDecl(
            "spring_stiffness",
            [40.0, 30.0],
            "K_i, stiffness of the spring of joint i",
            unit="N m/rad",
            lo=0.0,
            lo_open=True,
            per_joint=True,
        ),
        ParamDecl(
            "motor_inertia",
            [0.0185, 0.0185],
            "J_i, rotor inertia of motor i (reflected to the joint)",
            unit="kg m^2",
            lo=0.0,
            lo_open=True,
            per_joint=True,
        ),
        ParamDecl(
            "gravity",
            9.81,
            "g, gravitational acceleration along -y; q = 0 is the arm along +x (horizontal); 0 "
            "for a horizontal arm",
            unit="m/s^2",
            lo=0.0,
        ),
    )
}


def _default(name: str):
    return field(default_factory=lambda: list(PHYSICS_DECLS[name].default))


def joint_count(physics: Mapping[str, list[float]]) -> int:
    """Number of joints N: the length that most per-joint parameters share.

    Ties go to the earliest parameter of :data:`PHYSICS_DECLS`, so that the one parameter
    given with a wrong length is the one reported.
    """
    lengths = [len(physics[name]) for name, d in PHYSICS_DECLS.items() if d.per_joint]
    return Counter(lengths).most_common(1)[0][0]


def params_from_values(values: Mapping[str, object], prefix: str = "") -> SeaParams:
    """:class:`SeaParams` from a node's declared physics values ``{prefix + field: value}``.

    Each per-joint list is first checked to have the length N of :func:`joint_count`, so that
    the one list of another length is the parameter reported. ``prefix`` is that of the
    node's names (``"nominal."`` for a controller's nominal model); errors name the node's
    parameter.

    Raises
    ------
    ParameterError
        A list of another length, or a value :class:`SeaParams` rejects.
    """
    physics = {name: values[prefix + name] for name in PHYSICS_DECLS}
    try:
        n = joint_count(physics)
        for name, d in PHYSICS_DECLS.items():
            if d.per_joint:
                check_vector(name, physics[name], n)
        return SeaParams(**physics)
    except ParameterError as exc:
        if not prefix:
            raise
        raise ParameterError(prefix + exc.name, exc.value, exc.allowed) from None


@dataclass(frozen=True)
class SeaParams:
    """Validated physical parameters of an N-link planar SEA arm (defaults: the paper's Table 1).

    Each ``link_*``, ``spring_stiffness`` and ``motor_inertia`` field is a list with one value per
    link/joint; N is their common length. Units, ranges and defaults in :data:`PHYSICS_DECLS`.
    Construction validates every field and raises :class:`~sea_plant.validation.ParameterError`
    (a ``ValueError``) naming the field, the value and the allowed range. The paper's Table 1
    prints K in N/m and J in kg/m^2; the consistent units are N m/rad and kg m^2
    (``docs/model.md``).
    """

    link_mass: list[float] = _default("link_mass")
    link_length: list[float] = _default("link_length")
    link_com: list[float] = _default("link_com")
    #: None: point masses (zeros) for any N.
    link_inertia: list[float] | None = None
    spring_stiffness: list[float] = _default("spring_stiffness")
    motor_inertia: list[float] = _default("motor_inertia")
    gravity: float = PHYSICS_DECLS["gravity"].default

    def __post_init__(self) -> None:
        n = len(check_vector("link_mass", self.link_mass))
        if self.link_inertia is None:
            object.__setattr__(self, "link_inertia", [0.0] * n)
        for name, d in PHYSICS_DECLS.items():
            value = getattr(self, name)
            if d.per_joint:
                arr = check_vector(name, value, n, **d.bounds)
                object.__setattr__(self, name, [float(v) for v in arr])
            else:
                object.__setattr__(self, name, check_scalar(name, value, **d.bounds))
        for i, (lc, length) in enumerate(zip(self.link_com, self.link_length, strict=True)):
            if lc > length:
                raise ParameterError(
                    f"link_com[{i}]", lc, f"[0, link_length[{i}]] = [0, {length:g}]"
                )

    @property
    def n_joints(self) -> int:
        """Number of links (= joints = springs = motors)."""
        return len(self.link_mass)

    @classmethod
    def from_dict(cls, values: dict) -> SeaParams:
        """Build from a mapping of field names; unknown keys raise ``ParameterError``."""
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise ParameterError(key, values[key], f"a known parameter: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict:
        """Plain mapping of every field (lists and floats), e.g. for YAML or JSON."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def scaled(self, error: float) -> SeaParams:
        """Parameters with every model parameter except motor inertia and g scaled by ``1 + error``.

        This is the paper's "20 % parameter error" (section 4.2): masses, lengths, centre-of-mass
        distances, link inertias and spring stiffnesses are all off by the same relative
        ``error`` (either sign); the motor inertia J is known exactly; g is a constant of nature,
        not a model parameter. ``error`` must lie in (-1, inf).
        """
        s = 1.0 + check_scalar("error", error, -1.0, None, lo_open=True)
        return replace(
            self,
            link_mass=[s * v for v in self.link_mass],
            link_length=[s * v for v in self.link_length],
            link_com=[s * v for v in self.link_com],
            link_inertia=[s * v for v in self.link_inertia],
            spring_stiffness=[s * v for v in self.spring_stiffness],
        )


def as_arrays(params: SeaParams) -> dict[str, np.ndarray]:
    """Per-joint fields of ``params`` as float arrays of shape (N,)."""
    return {
        name: np.asarray(getattr(params, name), dtype=float)
        for name, d in PHYSICS_DECLS.items()
        if d.per_joint
    }
