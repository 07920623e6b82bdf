"""The names of an arm's joints and motors as the command line takes them (free of rclpy).

``sea check-driver`` and ``sea analyze`` take an arm's own names with ``--joint-names`` and
``--motor-names`` (comma-separated; the nodes' ``joint_names`` / ``motor_names``
parameters, :func:`sea_plant.param_table.name_decls`); one :class:`ArmNames` holds them and
gives the defaults ``joint1..N`` / ``motor1..N`` for a list not given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from sea_plant.validation import ParameterError, check_name_list, default_names


@dataclass(frozen=True)
class ArmNames:
    """The names an arm's joint_states (and reference) carry: the given ones, or the defaults.

    ``joints`` and ``motors`` are the ``joint_names`` / ``motor_names`` the nodes were given
    (``--joint-names``, ``--motor-names``); None: ``joint1..N`` / ``motor1..N``, with N the
    length of the other list if given (:attr:`given_count`), else taken from the data.
    """

    joints: tuple[str, ...] | None = None
    motors: tuple[str, ...] | None = None

    @classmethod
    def of_parameters(cls, params: Mapping[str, object]) -> ArmNames:
        """The ``joint_names`` / ``motor_names`` of a node's parameters (a config section)."""
        joints, motors = params.get("joint_names"), params.get("motor_names")
        return cls(
            None if joints is None else tuple(joints), None if motors is None else tuple(motors)
        )

    @property
    def given_count(self) -> int | None:
        """N: the length of a given list; None when neither is given."""
        given = self.joints if self.joints is not None else self.motors
        return None if given is None else len(given)

    def count(self, names: Sequence[str]) -> int:
        """N: :attr:`given_count`, else the number of ``jointK`` names of ``names`` (0 if none)."""
        if self.given_count is not None:
            return self.given_count
        return sum(1 for name in names if name.startswith("joint") and name[5:].isdigit())

    def expected(self, n: int) -> list[str]:
        """The joint names, then the motor names (the plant's order) of an N-joint arm."""
        return [*self.joint_names(n), *self.motor_names(n)]

    def joint_names(self, n: int) -> list[str]:
        """The joints' names: the given ones, or ``joint1..N``."""
        return list(self.joints) if self.joints is not None else default_names("joint", n)

    def motor_names(self, n: int) -> list[str]:
        """The motors' names: the given ones, or ``motor1..N``."""
        return list(self.motors) if self.motors is not None else default_names("motor", n)


#: joint1..N, motor1..N (nodes started without name parameters).
DEFAULT_NAMES = ArmNames()


def arm_names(joints: str | None, motors: str | None) -> ArmNames:
    """The names of ``--joint-names`` and ``--motor-names`` (comma-separated lists).

    Raises
    ------
    ParameterError
        A list with an empty or a repeated name, or the two of different lengths.
    """
    lists = {}
    for option, text in (("joint-names", joints), ("motor-names", motors)):
        if text is not None:
            names = [name.strip() for name in text.split(",")]
            lists[option] = tuple(check_name_list(option, names, len(names)))
    if len({len(v) for v in lists.values()}) > 1:
        raise ParameterError("motor-names", motors, f"{len(lists['joint-names'])} names")
    return ArmNames(lists.get("joint-names"), lists.get("motor-names"))
