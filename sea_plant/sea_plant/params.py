"""Physical parameters of a planar serial SEA arm (numpy only).

:class:`SeaParams` is the single source of truth for the plant's physics: the plant node
declares its ROS parameters from :data:`SEA_PARAM_SPECS` and builds a ``SeaParams`` from
them, ``sea sim`` builds one from a YAML file, and the controllers build their nominal
model from another ``SeaParams``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

import numpy as np

from sea_plant.validation import ParameterError, check_scalar, check_vector


class ParamSpec(NamedTuple):
    """Description of one physical parameter: what it is, its unit and its allowed range."""

    description: str
    unit: str
    lo: float | None
    hi: float | None
    lo_open: bool
    per_joint: bool


#: Every field of :class:`SeaParams` with its description (paper symbol), unit and range.
SEA_PARAM_SPECS: dict[str, ParamSpec] = {
    "link_mass": ParamSpec("m_i, mass of link i", "kg", 0.0, None, True, True),
    "link_length": ParamSpec(
        "l_i, length of link i (joint i to joint i+1)", "m", 0.0, None, True, True
    ),
    "link_com": ParamSpec(
        "l_ci, distance from joint i to the centre of mass of link i", "m", 0.0, None, False, True
    ),
    "link_inertia": ParamSpec(
        "I_i, inertia of link i about its centre of mass (0: point mass, as in the paper)",
        "kg m^2",
        0.0,
        None,
        False,
        True,
    ),
    "spring_stiffness": ParamSpec(
        "K_i, stiffness of the spring of joint i", "N m/rad", 0.0, None, True, True
    ),
    "motor_inertia": ParamSpec(
        "J_i, rotor inertia of motor i (reflected to the joint)", "kg m^2", 0.0, None, True, True
    ),
    "gravity": ParamSpec(
        "g, gravitational acceleration along -y; q = 0 is the arm along +x (horizontal); 0 for a "
        "horizontal arm",
        "m/s^2",
        0.0,
        None,
        False,
        False,
    ),
}


def _default(values: list[float]):
    return field(default_factory=lambda: list(values))


def joint_count(physics: dict[str, list[float]]) -> int:
    """Number of joints N: the length that most per-joint parameters share.

    Ties go to the earliest parameter of :data:`SEA_PARAM_SPECS`, so that the one parameter
    given with a wrong length is the one reported.
    """
    lengths = [len(physics[name]) for name, spec in SEA_PARAM_SPECS.items() if spec.per_joint]
    return Counter(lengths).most_common(1)[0][0]


def params_from_values(physics: dict[str, object]) -> SeaParams:
    """:class:`SeaParams` from declared values (a node's physics parameters, by field name).

    Each per-joint list is first checked to have the length N of :func:`joint_count`, so that
    the one list of another length is the parameter reported.

    Raises
    ------
    ParameterError
        A list of another length, or a value :class:`SeaParams` rejects.
    """
    n = joint_count(physics)
    for name, spec in SEA_PARAM_SPECS.items():
        if spec.per_joint:
            check_vector(name, physics[name], n)
    return SeaParams(**physics)


@dataclass(frozen=True)
class SeaParams:
    """Validated physical parameters of an N-link planar SEA arm (defaults: the paper's Table 1).

    Each ``link_*``, ``spring_stiffness`` and ``motor_inertia`` field is a list with one value per
    link/joint; N is their common length. Units in :data:`SEA_PARAM_SPECS`. Construction validates
    every field and raises :class:`~sea_plant.validation.ParameterError` (a ``ValueError``) naming
    the field, the value and the allowed range. The paper's Table 1 prints K in N/m and J in
    kg/m^2; the consistent units are N m/rad and kg m^2 (``docs/model.md``).
    """

    link_mass: list[float] = _default([2.35, 1.53])
    link_length: list[float] = _default([0.25, 0.25])
    link_com: list[float] = _default([0.125, 0.125])
    link_inertia: list[float] | None = None
    spring_stiffness: list[float] = _default([40.0, 30.0])
    motor_inertia: list[float] = _default([0.0185, 0.0185])
    gravity: float = 9.81

    def __post_init__(self) -> None:
        n = len(check_vector("link_mass", self.link_mass))
        if self.link_inertia is None:
            object.__setattr__(self, "link_inertia", [0.0] * n)
        for name, spec in SEA_PARAM_SPECS.items():
            value = getattr(self, name)
            if spec.per_joint:
                arr = check_vector(name, value, n, spec.lo, spec.hi, lo_open=spec.lo_open)
                object.__setattr__(self, name, [float(v) for v in arr])
            else:
                object.__setattr__(
                    self, name, check_scalar(name, value, spec.lo, spec.hi, lo_open=spec.lo_open)
                )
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
        for name, spec in SEA_PARAM_SPECS.items()
        if spec.per_joint
    }
