"""BC and DSC-BC with their control laws compiled to straight-line code (same results, faster).

:mod:`sea_controller.backstepping` is the clear reference and the test oracle. This module
writes the same chain, eq. (9)-(40), as scalar code over the joints (:func:`dsc_chain`,
:func:`bc_torque`) on the scalar model of :mod:`sea_plant.fast_model`, and compiles it once
per controller with :mod:`sea_plant.codegen`: for N = 2 a DSC-BC step is a few hundred float
operations instead of some forty numpy calls on 2x2 matrices.

BC needs ``F2b'`` and ``F2b''``: here they come from :class:`Series`, truncated Taylor series
of scalars whose coefficients are traced like any other value, so the Taylor-mode
differentiation of the reference (:mod:`sea_controller.taylor`) becomes straight-line code too,
with no finite differences and no symbolic algebra.

:class:`FastDscController` and :class:`FastBacksteppingController` subclass the reference
controllers (same constructor, validation, attributes and filter state ``_F``, ``_Fb``, ``_t``,
so the two can be swapped at any step); :func:`sea_controller.make_controller` returns them.
Their ``traced_step`` exposes a steady-state step as traced code, so that
:func:`sea_bringup_scripts.simulation.simulate` can compile controller and plant into one
function per sample.
"""

from __future__ import annotations

from functools import reduce
from math import factorial
from operator import add

import numpy as np

from sea_controller.backstepping import (
    BacksteppingController,
    BacksteppingGains,
    DscController,
    DscGains,
    reference_rows,
)
from sea_plant import SeaModel
from sea_plant.codegen import cos, exp, sign, sin, stack_columns, tanh
from sea_plant.fast_model import ModelConstants, ModelKernel, link_acceleration, link_terms


class Series:
    """Truncated Taylor series of a scalar signal, ``c[k] = x^(k)(t) / k!`` (scalar Jet).

    The scalar counterpart of :class:`sea_controller.taylor.Jet`, with the same recurrences;
    coefficients are floats or traced values. A result is known up to the lowest order of
    its operands.
    """

    __slots__ = ("c",)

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
        """Sin and cos by the recurrences s' = c u', c' = -s u' (as ``taylor._sin_cos``)."""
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
        """Tanh by t' = (1 - t^2) u' (as ``taylor._tanh``)."""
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


# -- the chain of eq. (9)-(40) in scalar form (floats, traced values or Series) ----------------
def robust(e, kind: str, width: float):
    """Switching term ``s(e)``: ``sgn(e)`` or ``tanh(e / width)``, as ``robust_term``."""
    return sign(e) if kind == "sign" else tanh(e / width)


def virtual_link_velocity(ref_pos: list, ref_vel: list, q: list, c1: list) -> list:
    """``F1b = x1d' + c1 (x1d - q)`` (rad/s), eq. (9), per joint."""
    return [v + k * (p - qi) for p, v, qi, k in zip(ref_pos, ref_vel, q, c1, strict=True)]


def virtual_motor_angle(
    c: ModelConstants, q, qd, dF1, e2, c2, delta_q, kind: str, width: float
) -> list:
    """``F2b = q + K^-1 (D (F1' + c2 e2) + C q' + G + dq s(e2))`` (rad), eq. (19)/(20)."""
    D, bias = link_terms(c, q, qd)
    v = [d + k * e for d, k, e in zip(dF1, c2, e2, strict=True)]
    n = len(q)
    torque = [
        reduce(add, (D[i][j] * v[j] for j in range(n)))
        + bias[i]
        + delta_q[i] * robust(e2[i], kind, width)
        for i in range(n)
    ]
    return [qi + t / k for qi, t, k in zip(q, torque, c.K, strict=True)]


def motor_torque(
    c: ModelConstants, q, theta, dF3, e4, c4, delta_theta, kind: str, width: float
) -> list:
    """``u = J (F3' + c4 e4) + K (theta - q) + dth s(e4)`` (N m), eq. (38)/(40)."""
    return [
        c.J[i] * (dF3[i] + c4[i] * e4[i])
        + c.K[i] * (theta[i] - q[i])
        + delta_theta[i] * robust(e4[i], kind, width)
        for i in range(len(q))
    ]


def dsc_chain(
    c: ModelConstants, g: dict[str, list], kind: str, width: float, x: list, ref: list, F: list
) -> tuple[list, list, list]:
    """The DSC-BC chain at state ``x`` with filter outputs ``F``.

    As ``DscController._chain``: ``ref`` is ``[x1d, x1d']`` (2N), ``F`` three lists of N
    (``F1, F2, F3``). Returns the torque ``u`` (N m), the filter outputs used and the filter
    inputs ``F1b, F2b, F3b``.
    """
    n = len(c.K)
    q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]

    def rate(Fb, Fi, tau):  # Fi' = (Fib - Fi) / tau_i, eq. (11), (21), (31)
        return [(b - f) / t for b, f, t in zip(Fb, Fi, tau, strict=True)]

    Fb1 = virtual_link_velocity(ref[:n], ref[n : 2 * n], q, g["c1"])
    F1, F2, F3 = F
    e2 = [f - v for f, v in zip(F1, qd, strict=True)]
    Fb2 = virtual_motor_angle(
        c, q, qd, rate(Fb1, F1, g["tau1"]), e2, g["c2"], g["delta_q"], kind, width
    )
    dF2 = rate(Fb2, F2, g["tau2"])
    Fb3 = [d + k * (f - t) for d, k, f, t in zip(dF2, g["c3"], F2, th, strict=True)]
    e4 = [f - v for f, v in zip(F3, thd, strict=True)]
    u = motor_torque(c, q, th, rate(Fb3, F3, g["tau3"]), e4, g["c4"], g["delta_theta"], kind, width)
    return u, [F1, F2, F3], [Fb1, Fb2, Fb3]


def bc_torque(
    c: ModelConstants, g: dict[str, list], kind: str, width: float, x: list, ref: list
) -> list:
    """The BC torque (N m) at state ``x``: as ``BacksteppingController.step``.

    ``ref`` holds the reference rows position to snap (5N). ``q''`` and ``q'''`` come from
    the nominal model (eq. 3, differentiated once along the motion with order-1 series), and
    ``F2b``, ``F2b'``, ``F2b''`` from the chain evaluated on series.
    """
    n = len(c.K)
    q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
    a0 = link_acceleration(c, q, qd, th)
    moving = [[Series(pair) for pair in zip(a, b, strict=True)] for a, b in ((q, qd), (qd, a0))]
    a1 = link_acceleration(c, *moving, [Series(p) for p in zip(th, thd, strict=True)])
    q_jet = [Series.from_derivatives(d) for d in zip(q, qd, a0, [s.c[1] for s in a1], strict=True)]
    ref_jet = [Series.from_derivatives(ref[i::n]) for i in range(n)]  # order 4
    F1b = virtual_link_velocity(
        [r.truncated(3) for r in ref_jet], [r.derivative() for r in ref_jet], q_jet, g["c1"]
    )
    qd_jet = [s.derivative() for s in q_jet]  # order 2
    F2b = virtual_motor_angle(
        c,
        [s.truncated(2) for s in q_jet],
        qd_jet,
        [f.derivative() for f in F1b],
        [f.truncated(2) - v for f, v in zip(F1b, qd_jet, strict=True)],
        g["c2"],
        g["delta_q"],
        kind,
        width,
    )
    dF3, e4 = [], []
    for i in range(n):
        F2, dF2, ddF2 = F2b[i].derivatives()
        F3 = dF2 + g["c3"][i] * (F2 - th[i])  # eq. (28)
        dF3.append(ddF2 + g["c3"][i] * (dF2 - thd[i]))
        e4.append(F3 - thd[i])
    return motor_torque(c, q, th, dF3, e4, g["c4"], g["delta_theta"], kind, width)


# -- the controllers ------------------------------------------------------------------------------
def _reference_components(reference, rows: int, n: int) -> list[float]:
    """``reference_rows(reference, rows, n)`` flattened row by row, without the copies."""
    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != n or ref.shape[0] < 2:
        reference_rows(ref, rows, n)  # raises its ValueError
    flat = ref[:rows].ravel().tolist()
    return flat + [0.0] * (rows * n - len(flat))


def _gain_lists(gains: dict[str, np.ndarray]) -> dict[str, list[float]]:
    return {k: [float(v) for v in a] for k, a in gains.items()}


class FastDscController(DscController):
    """:class:`~sea_controller.backstepping.DscController` with its chain compiled.

    Same parameters, validation, attributes and results. States of shape (4N,) run plain
    float code, (M, 4N) states or a batch of nominal models the same code on (M,) numpy
    arrays; any other shape falls back to the reference.

    Notes
    -----
    Between compiled steps the filter state stays in the flat form the compiled code takes
    (``_flat``); the reference's arrays ``_F``, ``_Fb`` of shape (3, ..., N) are built from it
    on first access, and setting them replaces it. So code written for ``DscController``
    (``filter_states``, carrying the filters over a gain change, the reference ``step``
    itself) reads and sets them as before, and steps of either class can follow each other.
    """

    #: Reference rows the chain uses (position and velocity).
    reference_rows = 2
    _flat: tuple | None = None  # (F components, Fb components, leading shape)
    _arrays: list | None = None  # [F, Fb] as arrays; authoritative while _flat is None

    def __init__(self, model: SeaModel, gains: DscGains, dt: float = 1e-3) -> None:
        super().__init__(model, gains, dt)
        n = model.n
        g = _gain_lists(self._g)
        kind, width = gains.robust, gains.boundary_width
        taus = [t for name in ("tau1", "tau2", "tau3") for t in g[name]]

        def rows(F):
            return [F[i * n : (i + 1) * n] for i in range(3)]

        def packed(u, F, Fb):
            return u + [v for row in F for v in row] + [v for row in Fb for v in row]

        def hold(c, x, r, F):
            return packed(*dsc_chain(c, g, kind, width, x, r, rows(F)))

        def advance(c, x, r, F, B, h):
            # Fi <- Fib + (Fi - Fib) exp(-h / tau_i): the exact ZOH filter update of step().
            decayed = [b + (f - b) * exp(-h / t) for f, b, t in zip(F, B, taus, strict=True)]
            return packed(*dsc_chain(c, g, kind, width, x, r, rows(decayed)))

        self._advance = advance
        x, r, f = 4 * n, 2 * n, 3 * n
        self._kernels = {
            "hold": ModelKernel(model, "dsc_hold", hold, {"x": x, "r": r, "F": f}),
            "advance": ModelKernel(
                model, "dsc_advance", advance, {"x": x, "r": r, "F": f, "B": f, "h": None}
            ),
        }

    # -- the reference's filter arrays, built from the flat state on access --------------------
    def _filter_arrays(self) -> list:
        if self._flat is not None:
            F, Fb, lead = self._flat
            self._flat = None
            self._arrays = [self._filters(F, lead), self._filters(Fb, lead)]
        elif self._arrays is None:
            self._arrays = [None, None]
        return self._arrays

    @property
    def _F(self):  # noqa: N802 - the reference's attribute
        return self._filter_arrays()[0]

    # The setters build a new list: a shallow copy of the controller (warmed_up's) keeps its own.
    @_F.setter
    def _F(self, value):  # noqa: N802
        self._arrays = [value, self._filter_arrays()[1]]

    @property
    def _Fb(self):  # noqa: N802 - the reference's attribute
        return self._filter_arrays()[1]

    @_Fb.setter
    def _Fb(self, value):  # noqa: N802
        self._arrays = [self._filter_arrays()[0], value]

    # -- control ---------------------------------------------------------------------------------
    def reset(self, x, reference) -> None:
        """Start the filters for this state and reference, as the reference."""
        self._flat = None
        self._t = None
        x = np.asarray(x, dtype=float)
        self._start_filters(x, reference)
        if self._run(x, reference, None) is None:
            super().reset(x, reference)

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (N,) or (M, N), at time ``t`` (s); as the reference."""
        x = np.asarray(x, dtype=float)
        if self._flat is None and self._filter_arrays()[0] is None:
            self._start_filters(x, reference)
        h = None
        if self._t is not None and t > self._t:
            h = float(t - self._t)
        u = self._run(x, reference, h)
        if u is None:  # a shape the compiled code does not cover
            return super().step(t, x, reference)
        self._t = t if self._t is None else max(t, self._t)
        return u

    def _run(self, x: np.ndarray, reference, h: float | None) -> np.ndarray | None:
        """The compiled chain, after advancing the filters over ``h`` s (None: no advance).

        Returns the torque, or None (and changes nothing) for a shape it does not cover.
        """
        n = self.model.n
        prepared = self._kernels["hold"].prepare(x)
        if prepared is None:
            return None
        _, lead, (xs,) = prepared
        backend = "numpy" if lead else "math"
        r = _reference_components(reference, 2, n)
        flat = self._flat
        if flat is not None and flat[2] == lead:
            F, Fb = flat[0], flat[1]
        else:
            F, Fb = (
                None if a is None else self._components(a, lead) for a in self._filter_arrays()
            )
        if h is None:
            out = self._kernels["hold"].function(backend)(xs, r, F)
        else:
            out = self._kernels["advance"].function(backend)(xs, r, F, Fb, h)
        self._flat, self._arrays = (out[n : 4 * n], out[4 * n :], lead), None
        return stack_columns(out[:n], lead)

    def _components(self, F: np.ndarray, lead: tuple[int, ...]):
        """Filter array (3, ..., N) -> its 3N components in ``(i, joint)`` order."""
        if not lead:
            return F.ravel().tolist()
        F = np.broadcast_to(F, (3,) + lead + F.shape[-1:])
        return np.ascontiguousarray(np.moveaxis(F, -1, 1)).reshape((3 * self.model.n,) + lead)

    def _filters(self, values, lead: tuple[int, ...]) -> np.ndarray:
        """Inverse of :meth:`_components`."""
        n = self.model.n
        if not lead:
            return np.array(values).reshape(3, n)
        return np.moveaxis(stack_columns(values, lead).reshape(lead + (3, n)), -2, 0)

    # -- the steady-state step as traced code, for a compiled closed loop --------------------------
    def loop_state(self) -> list:
        """The filter state after the last step as one flat list (``F`` then ``Fb``), one arm."""
        F, Fb = self._filter_arrays()
        return self._components(F, ()) + self._components(Fb, ())

    def set_loop_state(self, state, t: float) -> None:
        """Continue from a flat state of :meth:`loop_state` form, last stepped at ``t`` (s)."""
        f = 3 * self.model.n
        self._flat, self._arrays = (tuple(state[:f]), tuple(state[f:]), ()), None
        self._t = t

    def traced_step(self, x: list, r: list, state: list, h) -> tuple[list, list]:
        """One step after the first (filters advanced over ``h``), on traced values.

        ``x`` the state (4N), ``r`` the reference rows (2N), ``state`` as :meth:`loop_state`;
        returns the torque (N) and the new state.
        """
        n = self.model.n
        out = self._advance(ModelConstants.of(self.model), x, r, state[: 3 * n], state[3 * n :], h)
        return out[:n], out[n:]


class FastBacksteppingController(BacksteppingController):
    """:class:`~sea_controller.backstepping.BacksteppingController` with its law compiled.

    Same parameters and results. States of shape (4N,) run plain float code, (M, 4N) states
    or a batch of nominal models the same code on (M,) numpy arrays; any other shape falls
    back to the reference.
    """

    #: Reference rows the law uses (position to snap).
    reference_rows = 5

    def __init__(self, model: SeaModel, gains: BacksteppingGains) -> None:
        super().__init__(model, gains)
        n = model.n
        g = _gain_lists(self._g)
        kind, width = gains.robust, gains.boundary_width

        def torque(c, x, r):
            return bc_torque(c, g, kind, width, x, r)

        self._torque = torque
        self._kernel = ModelKernel(model, "bc_torque", torque, {"x": 4 * n, "r": 5 * n})

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (N,) or (M, N), for state ``x`` at time ``t`` (s)."""
        x = np.asarray(x, dtype=float)
        prepared = self._kernel.prepare(x)
        if prepared is None:
            return super().step(t, x, reference)
        fn, lead, (xs,) = prepared
        return stack_columns(fn(xs, _reference_components(reference, 5, self.model.n)), lead)

    def loop_state(self) -> list:
        """BC has no state: ``[]``."""
        return []

    def set_loop_state(self, state, t: float) -> None:
        """Nothing to set: BC has no state."""

    def traced_step(self, x: list, r: list, state: list, h) -> tuple[list, list]:
        """The torque (N) on traced values (``r`` the 5N reference rows), and ``[]``."""
        return self._torque(ModelConstants.of(self.model), x, r), []
