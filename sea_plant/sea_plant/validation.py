"""Validation helpers shared by every package of the suite (numpy only, no rclpy).

A bad value raises :class:`ParameterError`, a ``ValueError`` whose message names the
parameter, the value and the allowed range, so that a node can print it as its one
line of exit message and a library user can catch it as a ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class ParameterError(ValueError):
    """A parameter value outside its allowed range.

    Attributes
    ----------
    name : str
        Parameter (or dataclass field) name.
    value : object
        The rejected value.
    allowed : str
        Human-readable allowed range, e.g. ``"(0, inf)"``.
    """

    def __init__(self, name: str, value: object, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid parameter '{name}': {value!r} (allowed: {allowed})")

    def __reduce__(self):
        # Rebuild from the three fields (the default pickling passes only the message), so the
        # error survives a trip through a worker process.
        return (type(self), (self.name, self.value, self.allowed))


class UnknownParameterError(ParameterError):
    """A parameter given to a node (file or ``-p``) that the node does not have.

    ``allowed`` says which node and the nearest names; the message reads ``invalid parameter
    '<name>': unknown parameter (value <value>; <allowed>)``.
    """

    def __init__(self, name: str, value: object, allowed: str) -> None:
        super().__init__(name, value, allowed)
        self.args = (f"invalid parameter '{name}': unknown parameter (value {value!r}; {allowed})",)


def interval_text(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    """Format an interval such as ``(0, inf)`` or ``[0, 1]``."""
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def check_scalar(
    name: str,
    value: float,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as a float if it is finite and inside the interval, else raise.

    Parameters
    ----------
    name : str
        Name used in the error message.
    value : float
        Value to check.
    lo, hi : float or None
        Bounds; ``None`` means unbounded on that side.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    """
    allowed = interval_text(lo, hi, lo_open, hi_open)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, f"a number in {allowed}") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ParameterError(name, value, f"a finite number in {allowed}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ParameterError(name, value, allowed)
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ParameterError(name, value, allowed)
    return v


def check_vector(
    name: str,
    values: Sequence[float] | np.ndarray,
    length: int | None = None,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> np.ndarray:
    """Return ``values`` as a 1-D float array after checking its length and every element.

    ``length=None`` accepts any non-empty length.
    """
    arr = np.atleast_1d(np.asarray(values, dtype=object))
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(name, values, "a non-empty list of numbers")
    if length is not None and arr.size != length:
        raise ParameterError(name, list(arr), f"a list of {length} numbers")
    for i, v in enumerate(arr):
        check_scalar(f"{name}[{i}]", v, lo, hi, lo_open=lo_open, hi_open=hi_open)
    return arr.astype(float)


def default_names(prefix: str, n: int) -> list[str]:
    """``<prefix>1..<prefix>N``, e.g. ``joint1, joint2``: the suite's default names."""
    return [f"{prefix}{i + 1}" for i in range(n)]


def names_allowed(length: int) -> str:
    """The allowed-values text of a name list: ``length`` unique non-empty names."""
    return f"{length} unique non-empty names"


def check_name_list(name: str, values: Sequence[str], length: int) -> list[str]:
    """Return ``values`` as a list of ``length`` unique non-empty strings, else raise.

    Joint and motor names (``joint_names``, ``motor_names``): each name identifies one entry
    of a message's name list, so a duplicate or an empty one would make the mapping ambiguous.
    """
    names = list(values) if isinstance(values, (list, tuple)) else None
    if (
        names is None
        or len(names) != length
        or not all(isinstance(v, str) and v for v in names)
        or len(set(names)) != len(names)
    ):
        raise ParameterError(name, values, names_allowed(length))
    return names
