"""Truncated Taylor series of scalars for exact time derivatives (Taylor-mode forward AD).

A :class:`Series` holds the normalised Taylor coefficients ``x_k = x^(k)(t) / k!`` of a scalar
signal, ``k = 0..order``. Arithmetic on series propagates all derivatives exactly (no finite
differences), so evaluating the model of :mod:`sea_plant.model` on series of ``q(t)`` gives
the exact time derivatives of ``D``, ``C q'`` and ``G`` along the motion: what the
conventional backstepping controller needs for the derivatives of its virtual controls.

Supported: ``+ - * /``, ``sin``, ``cos``, ``tanh`` and ``sign`` (derivative zero, the a.e.
derivative) through :mod:`sea_plant.codegen`'s functions, so :func:`sea_plant.model.solve_spd`
and every function of the model accept series.
"""

from __future__ import annotations

from functools import reduce
from math import factorial
from operator import add

from sea_plant.codegen import cos, sign, sin, tanh


class Series:
    """Truncated Taylor series of a scalar signal, ``c[k] = x^(k)(t) / k!``.

    Coefficients are any scalars of :mod:`sea_plant.codegen`'s kind: floats, numpy arrays
    (one value per batch member) or traced values, so differentiating code written on scalars
    gives straight-line code too. A result is known up to the lowest order of its operands.
    """

    __slots__ = ("c",)
    #: numpy arrays defer to the series' own operators (an array plus a series is a series).
    __array_ufunc__ = None

    def __init__(self, coeffs) -> None:
        self.c = list(coeffs)

    @classmethod
    def from_derivatives(cls, derivatives) -> Series:
        """Series from ``[x, x', x'', ...]``."""
        return cls(d * (1.0 / factorial(k)) for k, d in enumerate(derivatives))

    @property
    def order(self) -> int:
        """Highest derivative carried."""
        return len(self.c) - 1

    def derivatives(self) -> list:
        """``[x, x', x'', ...]``."""
        return [ck * float(factorial(k)) for k, ck in enumerate(self.c)]

    def derivative(self) -> Series:
        """The series of ``x'`` (one order less)."""
        return Series(self.c[k] * float(k) for k in range(1, len(self.c)))

    def truncated(self, order: int) -> Series:
        """The series without its coefficients above ``order``."""
        return Series(self.c[: order + 1])

    def __add__(self, other):
        if isinstance(other, Series):
            return Series(a + b for a, b in zip(self.c, other.c, strict=False))
        return Series([self.c[0] + other, *self.c[1:]])

    __radd__ = __add__

    def __neg__(self) -> Series:
        return Series(-a for a in self.c)

    def __sub__(self, other):
        return self + (-other)

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, other):
        if isinstance(other, Series):
            n = min(len(self.c), len(other.c))
            return Series(
                reduce(add, (self.c[j] * other.c[k - j] for j in range(k + 1))) for k in range(n)
            )
        return Series(a * other for a in self.c)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, Series):
            return Series(a / other for a in self.c)
        # (a / b)_k = (a_k - sum_(j=1..k) b_j (a / b)_(k-j)) / b_0
        n = min(len(self.c), len(other.c))
        out: list = []
        for k in range(n):
            s = self.c[k]
            for j in range(1, k + 1):
                s = s - other.c[j] * out[k - j]
            out.append(s / other.c[0])
        return Series(out)

    def _sin_cos(self) -> tuple[list, list]:
        """Sin and cos by the recurrences s' = c u', c' = -s u'."""
        u = self.c
        s, c = [sin(u[0])], [cos(u[0])]
        for k in range(1, len(u)):
            s.append(reduce(add, (j * u[j] * c[k - j] for j in range(1, k + 1))) / k)
            c.append(-reduce(add, (j * u[j] * s[k - j] for j in range(1, k + 1))) / k)
        return s, c

    def sin(self) -> Series:
        """Sin of the series."""
        return Series(self._sin_cos()[0])

    def cos(self) -> Series:
        """Cos of the series."""
        return Series(self._sin_cos()[1])

    def tanh(self) -> Series:
        """Tanh by t' = (1 - t^2) u'."""
        u = self.c
        t = [tanh(u[0])]
        w = [1.0 - t[0] * t[0]]  # Taylor coefficients of 1 - t^2
        for k in range(1, len(u)):
            t.append(reduce(add, (j * u[j] * w[k - j] for j in range(1, k + 1))) / k)
            w.append(-reduce(add, (t[j] * t[k - j] for j in range(k + 1))))
        return Series(t)

    def sign(self) -> Series:
        """``sgn`` with zero derivatives (its a.e. derivative)."""
        return Series([sign(self.c[0])] + [0.0] * self.order)
