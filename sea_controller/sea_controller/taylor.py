"""Truncated Taylor series ("jets") for exact time derivatives (Taylor-mode forward AD, numpy only).

A :class:`Jet` holds the normalised Taylor coefficients ``x_k = x^(k)(t) / k!`` of a
signal, ``k = 0..order``, each coefficient an array of the signal's shape. Arithmetic on jets
propagates all derivatives exactly (no finite differences), so evaluating
:class:`sea_plant.SeaModel` on jets of ``q(t)`` gives the exact time derivatives of ``D``,
``C q'`` and ``G`` along the motion. This is what the conventional backstepping controller
needs for the derivatives of its virtual controls.

Supported: ``+ - *``, division by a constant, ``@``, indexing, ``np.cos``, ``np.sin``,
``np.tanh``, ``np.sign`` (derivative zero, the a.e. derivative), ``np.linalg.solve``.
"""

from __future__ import annotations

from functools import cache
from math import factorial

import numpy as np


class Jet:
    """Truncated Taylor series of an array-valued signal.

    Parameters
    ----------
    coeffs : array_like, shape (order + 1, ...)
        ``coeffs[k]`` is the k-th normalised Taylor coefficient ``x^(k) / k!``.
    """

    __slots__ = ("c",)

    def __init__(self, coeffs) -> None:
        self.c = np.asarray(coeffs, dtype=float)

    @classmethod
    def from_derivatives(cls, derivatives) -> Jet:
        """Jet from the value and its time derivatives ``[x, x', x'', ...]``."""
        d = np.asarray(derivatives, dtype=float)
        scale = np.array([1.0 / factorial(k) for k in range(d.shape[0])])
        return cls(d * scale.reshape((-1,) + (1,) * (d.ndim - 1)))

    @property
    def order(self) -> int:
        """Highest derivative carried."""
        return self.c.shape[0] - 1

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the signal (without the coefficient axis)."""
        return self.c.shape[1:]

    def derivatives(self) -> np.ndarray:
        """``[x, x', x'', ...]`` stacked along axis 0."""
        scale = np.array([float(factorial(k)) for k in range(self.order + 1)])
        return self.c * scale.reshape((-1,) + (1,) * (self.c.ndim - 1))

    def derivative(self) -> Jet:
        """The jet of ``x'`` (one order less)."""
        k = np.arange(1, self.order + 1, dtype=float)
        return Jet(self.c[1:] * k.reshape((-1,) + (1,) * (self.c.ndim - 1)))

    def __getitem__(self, key) -> Jet:
        key = key if isinstance(key, tuple) else (key,)
        return Jet(self.c[(slice(None),) + key])

    def __repr__(self) -> str:
        return f"Jet(order={self.order}, shape={self.shape})"

    # -- numpy dispatch ------------------------------------------------------------------------
    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        if method != "__call__" or kwargs:
            return NotImplemented
        handler = _UFUNCS.get(ufunc)
        if handler is None:
            return NotImplemented
        return handler(*inputs)

    def __array_function__(self, func, types, args, kwargs):
        if func is np.linalg.solve and not kwargs:
            return _solve(*args)
        return NotImplemented

    def __add__(self, other):
        return _add(self, other)

    __radd__ = __add__

    def __sub__(self, other):
        return _sub(self, other)

    def __rsub__(self, other):
        return _sub(other, self)

    def __mul__(self, other):
        return _bilinear(np.multiply, self, other)

    def __rmul__(self, other):
        return _bilinear(np.multiply, other, self)

    def __truediv__(self, other):
        if isinstance(other, Jet):
            return NotImplemented
        return Jet(self.c / np.asarray(other))

    def __matmul__(self, other):
        return _bilinear(np.matmul, self, other)

    def __rmatmul__(self, other):
        return _bilinear(np.matmul, other, self)

    def __neg__(self) -> Jet:
        return Jet(-self.c)


def _coeffs(a) -> list:
    """Coefficient bodies of a jet, or a constant as ``[a]`` (its higher coefficients are 0)."""
    return list(a.c) if isinstance(a, Jet) else [np.asarray(a, dtype=float)]


def _order(*xs) -> int:
    """Order of a result: truncated series are known only up to the lowest order involved."""
    return min(x.order for x in xs if isinstance(x, Jet))


def _aligned(a: Jet, b: Jet) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of two jets truncated to a common order, bodies padded to equal ndim.

    The coefficient axis stays first, so bodies broadcast like plain arrays (e.g. a (N,)
    reference against a (M, N) batch of states).
    """
    n = _order(a, b) + 1
    d = max(a.c.ndim, b.c.ndim)
    ca, cb = a.c[:n], b.c[:n]
    ca = ca.reshape((n,) + (1,) * (d - ca.ndim) + ca.shape[1:])
    cb = cb.reshape((n,) + (1,) * (d - cb.ndim) + cb.shape[1:])
    return ca, cb


def _add(a, b) -> Jet:
    if isinstance(a, Jet) and isinstance(b, Jet):
        ca, cb = _aligned(a, b)
        return Jet(ca + cb)
    jet, const = (a, b) if isinstance(a, Jet) else (b, a)
    c = [jet.c[0] + const] + [np.broadcast_to(ck, np.shape(jet.c[0] + const)) for ck in jet.c[1:]]
    return Jet(np.stack(c))


def _sub(a, b) -> Jet:
    return _add(a, -b if isinstance(b, Jet) else -np.asarray(b))


@cache
def _cauchy_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs (i, j) with i + j < n, sorted by k = i + j, and where each k starts."""
    pairs = sorted(((i, k - i) for k in range(n) for i in range(k + 1)), key=sum)
    i, j = (np.array(v) for v in zip(*pairs, strict=True))
    return i, j, np.searchsorted(i + j, np.arange(n))


def _with_const(op, a, b) -> Jet:
    """``a op b`` with one operand constant: the op applies to each coefficient."""
    if isinstance(a, Jet):
        const = np.asarray(b, dtype=float)
        c = a.c
        if op is np.matmul:
            return Jet(np.matmul(c, const))
    else:
        const = np.asarray(a, dtype=float)
        c = b.c
        if op is np.matmul:
            vec = c.ndim == 2
            out = np.matmul(const, c[..., None] if vec else c)
            return Jet(out[..., 0] if vec else out)
    extra = const.ndim - (c.ndim - 1)
    if extra > 0:  # align the coefficient axis in front of the broadcast body
        c = c.reshape((c.shape[0],) + (1,) * extra + c.shape[1:])
    return Jet(op(c, const) if isinstance(a, Jet) else op(const, c))


def _bilinear(op, a, b) -> Jet:
    """Cauchy product ``(a op b)_k = sum_j a_j op b_(k-j)`` of a bilinear ``op`` (``*``, ``@``)."""
    if not (isinstance(a, Jet) and isinstance(b, Jet)):
        return _with_const(op, a, b)
    n = _order(a, b) + 1
    if op is np.matmul and min(a.c.ndim, b.c.ndim) < 3:  # a vector body: per-pair products
        out = [sum(op(a.c[j], b.c[k - j]) for j in range(k + 1)) for k in range(n)]
        return Jet(np.stack(out))
    i, j, starts = _cauchy_index(n)
    ca, cb = _aligned(a, b)
    products = op(ca[i], cb[j])
    return Jet(np.add.reduceat(products, starts, axis=0))


def _sin_cos(u: Jet) -> tuple[Jet, Jet]:
    """Sin and cos of a jet by the recurrences s' = c u', c' = -s u'."""
    uc = u.c
    s, c = [np.sin(uc[0])], [np.cos(uc[0])]
    for k in range(1, u.order + 1):
        s.append(sum(j * uc[j] * c[k - j] for j in range(1, k + 1)) / k)
        c.append(-sum(j * uc[j] * s[k - j] for j in range(1, k + 1)) / k)
    return Jet(np.stack(s)), Jet(np.stack(c))


def _tanh(u: Jet) -> Jet:
    """Tanh of a jet by t' = (1 - t^2) u'."""
    uc = u.c
    t = [np.tanh(uc[0])]
    w = [1.0 - t[0] ** 2]  # Taylor coefficients of 1 - t^2
    for k in range(1, u.order + 1):
        t.append(sum(j * uc[j] * w[k - j] for j in range(1, k + 1)) / k)
        w.append(-sum(t[j] * t[k - j] for j in range(k + 1)))
    return Jet(np.stack(t))


def _sign(u: Jet) -> Jet:
    c = np.zeros_like(u.c)
    c[0] = np.sign(u.c[0])
    return Jet(c)


def _solve(A, b) -> Jet:
    """``x`` with ``A x = b`` for jets: ``x_k = A_0^-1 (b_k - sum_(j>=1) A_j x_(k-j))``."""
    n = _order(A, b) + 1
    ca, cb = _coeffs(A), _coeffs(b)
    x = []
    for k in range(n):
        rhs = cb[k] if k < len(cb) else np.zeros_like(cb[0])
        for j in range(1, min(k, len(ca) - 1) + 1):
            rhs = rhs - ca[j] @ x[k - j]
        x.append(np.linalg.solve(ca[0], rhs))
    return Jet(np.stack(x))


_UFUNCS = {
    np.add: _add,
    np.subtract: _sub,
    np.multiply: lambda a, b: _bilinear(np.multiply, a, b),
    np.matmul: lambda a, b: _bilinear(np.matmul, a, b),
    np.negative: lambda a: -a,
    np.sin: lambda u: _sin_cos(u)[0],
    np.cos: lambda u: _sin_cos(u)[1],
    np.tanh: _tanh,
    np.sign: _sign,
}
