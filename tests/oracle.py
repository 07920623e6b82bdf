"""Plain-numpy oracle of the model, BC, DSC-BC and adaptive DSC-BC: the packages' independent check.

The packages write each equation once, on scalars (``sea_plant.model``,
``sea_controller.backstepping``), and compile it. This module writes the same equations a
second, independent way, on numpy matrices: ``D = L^T M L`` as matrix products, ``np.linalg``
solves, Taylor-mode derivatives by a numpy-dispatching jet (:class:`Jet`), the chain of
eq. (9)-(40) on (N,)-vectors, the adaptive chain on a numpy estimated model whose inertia
matrix comes from the regressor's parameters, and the controllers' state in their attributes.
The tests compare the packages against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from math import factorial

import numpy as np

from sea_controller.adaptive import AdaptiveDscGains
from sea_controller.backstepping import BacksteppingGains, DscGains
from sea_controller.laws import TREND_HORIZON_S
from sea_plant.params import SeaParams, as_arrays
from sea_plant.validation import ParameterError, check_scalar


def _arr(v):
    """Leave arrays and array-like objects with numpy dispatch (Taylor series) as they are."""
    return v if hasattr(v, "__array_function__") else np.asarray(v, dtype=float)


class OracleModel:
    """Rigid-link, elastic-joint model of an N-link planar SEA arm, eq. (1)-(3).

    Parameters
    ----------
    params : SeaParams or sequence of SeaParams
        Physical parameters (masses kg, lengths m, K N m/rad, J kg m^2, g m/s^2). A sequence
        of M parameter sets (same N) makes a batch: every method then takes and returns
        arrays with a leading dimension M (states (M, 4N), torques (M, N)), for vectorised
        Monte Carlo runs.

    Notes
    -----
    The state is ``x = [q, q', theta, theta']`` stacked, shape (4N,) (or (..., 4N)), in rad and
    rad/s; the input ``u`` is the motor torque, shape (N,), in N m.
    """

    def __init__(self, params: SeaParams | Sequence[SeaParams]) -> None:
        batch = not isinstance(params, SeaParams)
        plist = list(params) if batch else [params]
        if not plist or len({p.n_joints for p in plist}) != 1:
            raise ValueError("a batch of SeaParams must be non-empty with one number of joints")
        self.params = plist if batch else params
        self.n = n = plist[0].n_joints
        # Per-joint arrays, shape (M, N) for a batch of M arms, (N,) for one.
        a = {k: np.stack([as_arrays(p)[k] for p in plist]) for k in as_arrays(plist[0])}
        if not batch:
            a = {k: v[0] for k, v in a.items()}
        # r[..., k, a]: lever arm of the centre of mass of link k along the direction of link a.
        lengths = a["link_length"][..., None, :] * np.tril(np.ones((n, n)), -1)
        r = lengths + a["link_com"][..., None, :] * np.eye(n)
        self._W = np.einsum("...k,...ka,...kb->...ab", a["link_mass"], r, r)
        g = np.array([p.gravity for p in plist]) if batch else plist[0].gravity
        self._gw = np.asarray(g)[..., None] * np.einsum("...k,...ka->...a", a["link_mass"], r)
        self._I = a["link_inertia"][..., None, :] * np.eye(n)
        self._L = np.tril(np.ones((n, n)))
        self._Lt = self._L.T.copy()
        #: Spring stiffness K_i (N m/rad), shape (N,) or (M, N).
        self.K = a["spring_stiffness"]
        #: Motor inertia J_i (kg m^2), shape (N,) or (M, N).
        self.J = a["motor_inertia"]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``(M,)`` for a batch of M arms, ``()`` for one."""
        return self.K.shape[:-1]

    # -- state helpers -------------------------------------------------------------------------
    def split(self, x):
        """Split ``x = [q, q', theta, theta']`` into its four (…, N) parts."""
        n = self.n
        return x[..., :n], x[..., n : 2 * n], x[..., 2 * n : 3 * n], x[..., 3 * n :]

    def _trig(self, q):
        """Cos and sin of ``phi_a - phi_b`` for all link pairs, (…, N, N)."""
        phi = q @ self._Lt
        c, s = np.cos(phi), np.sin(phi)
        cos_d = c[..., :, None] * c[..., None, :] + s[..., :, None] * s[..., None, :]
        sin_d = s[..., :, None] * c[..., None, :] - c[..., :, None] * s[..., None, :]
        return c, cos_d, sin_d

    # -- the terms of eq. (3) ------------------------------------------------------------------
    def mass_matrix(self, q):
        """Link inertia matrix ``D(q)`` (kg m^2), symmetric positive definite, (…, N, N)."""
        _, cos_d, _ = self._trig(_arr(q))
        return self._Lt @ (self._W * cos_d + self._I) @ self._L

    def coriolis_matrix(self, q, qd):
        """Coriolis/centrifugal matrix ``C(q, q')`` (kg m^2/s) in Christoffel form, (…, N, N).

        ``D' - 2 C`` is skew-symmetric, and ``C q'`` is the Coriolis/centrifugal torque.
        """
        _, _, sin_d = self._trig(_arr(q))
        phid = _arr(qd) @ self._Lt
        return self._Lt @ (self._W * sin_d * phid[..., None, :]) @ self._L

    def gravity(self, q):
        """Gravity torque ``G(q) = dP/dq`` (N m), (…, N)."""
        phi = _arr(q) @ self._Lt
        return (self._gw * np.cos(phi)) @ self._L

    def link_terms(self, q, qd):
        """``D(q)`` and the bias torque ``C(q, q') q' + G(q)`` from one trigonometric pass."""
        q, qd = _arr(q), _arr(qd)
        c, cos_d, sin_d = self._trig(q)
        phid = qd @ self._Lt
        D = self._Lt @ (self._W * cos_d + self._I) @ self._L
        # C q' = L^T [W sin(phi_a - phi_b) phi'_b] L q' = L^T [W sin_d phi'_b] phi'
        coriolis = ((self._W * sin_d) @ (phid * phid)[..., :, None])[..., 0] @ self._L
        return D, coriolis + (self._gw * c) @ self._L

    def link_acceleration(self, q, qd, theta):
        """``q'' = D^-1 (K (theta - q) - C q' - G)`` (rad/s^2), eq. (3) solved for ``q''``."""
        q = _arr(q)
        D, bias = self.link_terms(q, qd)
        rhs = self.K * (_arr(theta) - q) - bias
        return np.linalg.solve(D, rhs[..., None])[..., 0]

    def dynamics(self, x, u) -> np.ndarray:
        """State derivative ``x' = f(x, u)`` of eq. (3), shape like ``x``."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        q, qd, th, thd = self.split(x)
        qdd = self.link_acceleration(q, qd, th)
        thdd = (u - self.K * (th - q)) / self.J
        return np.concatenate([qd, qdd, thd, thdd], axis=-1)

    def energy(self, x) -> np.ndarray:
        """Total energy (J): kinetic (links, motors) + gravity and spring potential, eq. (1)-(2)."""
        x = np.asarray(x, dtype=float)
        q, qd, th, thd = self.split(x)
        D = self.mass_matrix(q)
        kinetic = 0.5 * np.einsum("...i,...ij,...j->...", qd, D, qd) + 0.5 * np.sum(
            self.J * thd**2, axis=-1
        )
        phi = q @ self._Lt
        potential = np.sum(self._gw * np.sin(phi), axis=-1) + 0.5 * np.sum(
            self.K * (th - q) ** 2, axis=-1
        )
        return kinetic + potential

    def spring_torque(self, x) -> np.ndarray:
        """Torque the springs transmit to the links, ``K (theta - q)`` (N m)."""
        q, _, th, _ = self.split(np.asarray(x, dtype=float))
        return self.K * (th - q)

    def held_state(self, q0) -> np.ndarray:
        """State at rest with the arm held at ``q0`` by its springs: ``theta0 = q0 + K^-1 G(q0)``.

        The motor torque that keeps it there is ``u = G(q0)``.
        """
        q0 = np.broadcast_to(np.asarray(q0, dtype=float), self.batch_shape + (self.n,))
        zeros = np.zeros_like(q0)
        return np.concatenate([q0, zeros, q0 + self.gravity(q0) / self.K, zeros], axis=-1)

    def at_rest(self, x) -> np.ndarray:
        """``x`` with both velocities set to zero, positions kept: what a holding brake keeps.

        The brake of the plant (and of the loopback device of the driver skeleton) locks links
        and motors where they are while no torque is applied.
        """
        q, _, theta, _ = self.split(np.asarray(x, dtype=float))
        zeros = np.zeros_like(q)
        return np.concatenate([q, zeros, theta, zeros], axis=-1)


# -- Taylor-mode jets ----------------------------------------------------------------------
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


# -- the chain, on numpy vectors (floats or jets) ---------------------------------------------
def robust_term(e, kind: str, width: float):
    """Switching term ``s(e)``: ``sgn(e)`` (eq. 19, 38 as printed) or ``tanh(e / width)``."""
    return np.sign(e) if kind == "sign" else np.tanh(e / width)


def virtual_link_velocity(ref_pos, ref_vel, q, c1):
    """``F1b = x1d' + c1 (x1d - q)`` (rad/s), eq. (9)."""
    return ref_vel + c1 * (ref_pos - q)


def virtual_motor_angle(model: OracleModel, q, qd, dF1, e2, c2, delta_q, kind: str, width: float):
    """``F2b = q + K^-1 (D (F1' + c2 e2) + C q' + G + dq s(e2))`` (rad), eq. (19)/(20)."""
    D, bias = model.link_terms(q, qd)
    v = dF1 + c2 * e2
    torque = (D @ v[..., :, None])[..., 0] + bias + delta_q * robust_term(e2, kind, width)
    return q + torque / model.K


def motor_torque(model: OracleModel, q, theta, dF3, e4, c4, delta_theta, kind: str, width: float):
    """``u = J (F3' + c4 e4) + K (theta - q) + dth s(e4)`` (N m), eq. (38)/(40)."""
    return (
        model.J * (dF3 + c4 * e4)
        + model.K * (theta - q)
        + delta_theta * robust_term(e4, kind, width)
    )


def reference_rows(reference, rows: int, n: int) -> np.ndarray:
    """First ``rows`` rows of a reference (pos, vel, acc, jerk, snap), zero-padded: (rows, n)."""
    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != n or ref.shape[0] < 2:
        raise ValueError(f"reference must have shape (R >= 2, {n}), got {ref.shape}")
    out = np.zeros((rows, n))
    k = min(rows, ref.shape[0])
    out[:k] = ref[:k]
    return out


def start_filters(
    model: OracleModel, g: dict[str, np.ndarray], gains, dt: float, x, reference
) -> np.ndarray:
    """Filter outputs ``F1, F2, F3`` (rad/s, rad, rad/s) to start DSC-BC with, shape (3, ..., N).

    ``gains.filter_start``:

    - ``"input"``: each filter at its input for the measured state ``x``, ``Fi(0) = Fib(0)``
      (eq. 11, 21, 31), so every ``Fi' = 0`` at the start: right for an arm at rest, but a
      controller started mid-motion drops the feedforward ``Fi'`` (a torque step).
    - ``"lagged"``: where the filter sampled every ``dt`` s is while it tracks its input:
      ``Fi = Fib - Li Fib'`` with ``Li = dt / (1 - exp(-dt / tau_i))``, the lag of
      ``Fi[k+1] = a Fi[k] + (1 - a) Fib[k]`` (``a = exp(-dt / tau_i)``) behind a ramp, so
      that the chain's ``(Fib - Fi) / tau_i = (Li / tau_i) Fib'`` is what a running chain
      computes. ``F1b' = x1d'' + c1 (x1d' - q')``; ``F2b'``, ``F2b''`` along the reference
      motion (``e1 = 0``) with the lagging ``F1`` of a running chain (``F1' = (L1 / tau1)
      x1d''``, ``e2 = -L1 x1d''``, nominal model); ``F3b' = (L2 / tau2) F2b'' + c3 (F2b' -
      theta')``. Each ``Fib`` is the chain's input at ``x`` with the filters below started.

    ``g`` holds the per-joint gains with ``tau1..tau3``.
    """
    m, kind, width = model, gains.robust, gains.boundary_width
    q, qd, th, thd = m.split(np.asarray(x, dtype=float))
    ref = reference_rows(reference, 5, m.n)
    tau = np.stack([g["tau1"], g["tau2"], g["tau3"]])
    zero = np.zeros_like(q)
    lag, dFb1, dFb2, dFb3 = np.zeros_like(tau), zero, zero, zero
    if gains.filter_start == "lagged":
        lag = dt / -np.expm1(-dt / tau)
        pos = Jet.from_derivatives(ref)  # order 4
        vel, acc = pos.derivative(), pos.derivative().derivative()
        F2b = virtual_motor_angle(
            m,
            _truncate(pos, 2),
            _truncate(vel, 2),
            acc * (lag[0] / tau[0]),
            acc * -lag[0],
            g["c2"],
            g["delta_q"],
            kind,
            width,
        )
        _, dFb2, ddFb2 = F2b.derivatives()
        dFb1 = ref[2] + g["c1"] * (ref[1] - qd)
        dFb3 = ddFb2 * (lag[1] / tau[1]) + g["c3"] * (dFb2 - thd)
    F = np.zeros((3,) + q.shape)
    Fb1 = virtual_link_velocity(ref[0], ref[1], q, g["c1"])
    F[0] = Fb1 - lag[0] * dFb1
    dF1 = (Fb1 - F[0]) / tau[0]
    Fb2 = virtual_motor_angle(m, q, qd, dF1, F[0] - qd, g["c2"], g["delta_q"], kind, width)
    F[1] = Fb2 - lag[1] * dFb2
    F[2] = (Fb2 - F[1]) / tau[1] + g["c3"] * (F[1] - th) - lag[2] * dFb3
    return F


class OracleBC:
    """Conventional backstepping (BC): the chain with exact derivatives of the virtual controls.

    Parameters
    ----------
    model : SeaModel
        The controller's nominal model (its own parameters, e.g. ``SeaParams().scaled(0.2)``).
    gains : BacksteppingGains
        c1..c4 (1/s), robust gains (N m) and robust-term kind.

    Notes
    -----
    Stateless apart from the last output; ``reset`` exists for a uniform interface. The
    derivatives ``F1b'``, ``F2b'``, ``F2b''`` need the reference up to its 4th derivative and
    ``q''``, ``q'''``, which come from the nominal model at the measured state (``q'''`` needs
    ``theta'`` only, so no algebraic loop with ``u``). With ``robust="sign"`` the derivative of
    ``sgn`` is taken as zero (its a.e. value).
    """

    name = "bc"

    def __init__(self, model: OracleModel, gains: BacksteppingGains) -> None:
        self.model = model
        self.gains = gains
        self._g = gains.per_joint(model.n)

    def reset(self, x, reference) -> None:
        """Nothing to reset: BC has no internal state."""

    def motor_angle_jet(self, x, reference) -> Jet:
        """Virtual motor angle ``F2b`` (rad) with its first two time derivatives, as a jet.

        ``F2b'`` and ``F2b''`` follow the motion the nominal model predicts from the measured
        state ``x`` (link acceleration and jerk from eq. 3) and the reference up to its 4th
        derivative.
        """
        m, g, gn = self.model, self._g, self.gains
        q, qd, th, thd = m.split(np.asarray(x, dtype=float))
        ref = reference_rows(reference, 5, m.n)
        a0 = m.link_acceleration(q, qd, th)
        a1 = m.link_acceleration(Jet([q, qd]), Jet([qd, a0]), Jet([th, thd])).c[1]
        q_jet = Jet.from_derivatives([q, qd, a0, a1])  # order 3
        ref_jet = Jet.from_derivatives(ref)  # order 4
        F1b = virtual_link_velocity(_truncate(ref_jet, 3), ref_jet.derivative(), q_jet, g["c1"])
        qd_jet = q_jet.derivative()  # order 2
        return virtual_motor_angle(
            m,
            _truncate(q_jet, 2),
            qd_jet,
            F1b.derivative(),
            _truncate(F1b, 2) - qd_jet,
            g["c2"],
            g["delta_q"],
            gn.robust,
            gn.boundary_width,
        )

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (N,), for state ``x`` and reference at time ``t`` (s)."""
        m, g, gn = self.model, self._g, self.gains
        x = np.asarray(x, dtype=float)
        q, _, th, thd = m.split(x)
        F2, dF2, ddF2 = self.motor_angle_jet(x, reference).derivatives()
        F3 = dF2 + g["c3"] * (F2 - th)
        dF3 = ddF2 + g["c3"] * (dF2 - thd)
        return motor_torque(
            m, q, th, dF3, F3 - thd, g["c4"], g["delta_theta"], gn.robust, gn.boundary_width
        )


class OracleDsc:
    """Dynamic surface control based on backstepping (DSC-BC), eq. (9)-(40).

    Parameters
    ----------
    model : SeaModel
        The controller's nominal model.
    gains : DscGains
        c1..c4 (1/s), tau1..tau3 (s), robust gains (N m) and robust-term kind.
    dt : float
        Nominal control period (s); every ``tau_i`` must exceed it.

    Notes
    -----
    The filters are discretised exactly for an input held over the sample (matched
    exponential, ``Fi <- Fib + (Fi - Fib) exp(-dt / tau_i)``), advanced at each step over the
    measured time ``h`` since the previous step, at their rate over a gap of several
    periods. Unlike forward Euler (unstable for ``h > 2 tau``) or Tustin (oscillating pole
    for ``h > 2 tau``) it is stable and free of ringing for every ``tau > 0``, and it is
    exact for the zero-order-hold signals of a sampled loop. ``Fi' = (Fib - Fi) / tau_i`` is
    the filter's own derivative at the sample instant.
    """

    name = "dsc"

    def __init__(self, model: OracleModel, gains: DscGains, dt: float = 1e-3) -> None:
        self.model = model
        self.gains = gains
        self.dt = check_scalar("control_period", dt, 0.0, None, lo_open=True)
        self._g = gains.per_joint(model.n)
        for name in ("tau1", "tau2", "tau3"):
            tau = self._g[name]
            if np.any(tau <= self.dt):
                raise ParameterError(
                    name, gains.to_dict()[name], f"({self.dt:g}, inf) s: > control period"
                )
        self._tau = np.stack([self._g["tau1"], self._g["tau2"], self._g["tau3"]])
        self._F: np.ndarray | None = None  # filter states F1, F2, F3, shape (3, ..., N)
        self._Fb: np.ndarray | None = None  # their inputs at the last step
        self._t: float | None = None

    @property
    def filter_states(self) -> np.ndarray | None:
        """Current filter outputs ``F1, F2, F3`` (rad/s, rad, rad/s), shape (3, ..., N), or None."""
        return None if self._F is None else self._F.copy()

    def reset(self, x, reference) -> None:
        """Start the filters for this state and reference (:meth:`_start_filters`)."""
        x = np.asarray(x, dtype=float)
        self._start_filters(x, reference)
        self._t = None
        self._chain(x, reference_rows(reference, 2, self.model.n))

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (N,), at time ``t`` (s); starts the filters at the first."""
        x = np.asarray(x, dtype=float)
        if self._F is None:
            self._start_filters(x, reference)
        ref = reference_rows(reference, 2, self.model.n)
        if self._t is not None and t > self._t:
            # Each filter output goes on at its rate (Fb - F) / L, L the sampled filter's lag
            # behind a ramp: one period is the matched exponential of a held input, a gap the
            # steps of inputs that keep their trend (up to TREND_HORIZON_S).
            tau = self._tau.reshape((3,) + (1,) * (self._F.ndim - 2) + (self.model.n,))
            lag = self.dt / -np.expm1(-self.dt / tau)
            self._F = self._F + (self._Fb - self._F) * (min(t - self._t, TREND_HORIZON_S) / lag)
        self._t = t if self._t is None else max(t, self._t)
        return self._chain(x, ref)

    def _start_filters(self, x: np.ndarray, reference) -> None:
        """Filters started by :func:`start_filters` on the nominal model; their inputs to come."""
        self._F = start_filters(self.model, self._g, self.gains, self.dt, x, reference)
        self._Fb = np.zeros_like(self._F)

    def _chain_model(self):
        """The model the chain evaluates: the nominal one (an adaptive subclass: its estimates)."""
        return self.model

    def _chain(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Evaluate the chain with the current filter outputs; store the filter inputs."""
        m, g, gn = self._chain_model(), self._g, self.gains
        q, qd, th, thd = m.split(x)
        F, Fb = self._F, self._Fb  # states may carry batch dimensions: filters (3, ..., N)
        Fb[0] = virtual_link_velocity(ref[0], ref[1], q, g["c1"])
        dF1 = (Fb[0] - F[0]) / self._tau[0]
        Fb[1] = virtual_motor_angle(
            m, q, qd, dF1, F[0] - qd, g["c2"], g["delta_q"], gn.robust, gn.boundary_width
        )
        dF2 = (Fb[1] - F[1]) / self._tau[1]
        Fb[2] = dF2 + g["c3"] * (F[1] - th)
        dF3 = (Fb[2] - F[2]) / self._tau[2]
        return motor_torque(
            m, q, th, dF3, F[2] - thd, g["c4"], g["delta_theta"], gn.robust, gn.boundary_width
        )


def _truncate(jet: Jet, order: int) -> Jet:
    """The jet without its coefficients above ``order``."""
    return Jet(jet.c[: order + 1])


# -- adaptive DSC-BC ---------------------------------------------------------------------------
class OracleRegressor:
    """The link side of eq. (3) as ``Y(q, q', v, a) p``, linear in the inertial parameters.

    Parameters
    ----------
    n : int
        Number of links N.

    Notes
    -----
    With absolute angles ``phi = L q`` (and ``phid = L q'``, ``nu = L v``, ``alpha = L a``) the
    link torques of ``docs/model.md`` are ``L^T tau_phi`` with::

        tau_phi_r = sum_b W_rb (cos(phi_r - phi_b) alpha_b + sin(phi_r - phi_b) phid_b nu_b)
                    + I_r alpha_r + g w_r cos(phi_r)

    ``W`` is symmetric and ``I_r`` only appears next to ``W_rr`` (``cos 0 = 1``, ``sin 0 = 0``),
    so the identifiable parameters are ``p = [W_ab + delta_ab I_a for a <= b (row-major upper
    triangle), g w_1 .. g w_N]`` (kg m^2, then N m). ``v`` is the velocity the Coriolis matrix
    multiplies (``v = q'`` in the DSC chain), ``a`` the acceleration ``D`` multiplies.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._iu, self._ju = np.triu_indices(n)
        self.n_inertial = self._iu.size
        #: Number of parameters P = N (N + 1) / 2 + N.
        self.n_params = self.n_inertial + n
        self._L = np.tril(np.ones((n, n)))
        self._Lt = self._L.T.copy()
        self._Linv = np.linalg.inv(self._L)  # exact: ones on the diagonal, -1 below it

    @property
    def names(self) -> list[str]:
        """Parameter names, 1-based: ``W11+I1, W12, ..., gw1, ...``."""
        w = [
            f"W{a + 1}{b + 1}" + (f"+I{a + 1}" if a == b else "")
            for a, b in zip(self._iu, self._ju, strict=True)
        ]
        return w + [f"gw{a + 1}" for a in range(self.n)]

    def parameters(self, model: OracleModel) -> np.ndarray:
        """The parameters ``p`` of a model, shape (P,) (or (M, P) for a batch model).

        At ``q = 0`` every ``cos(phi_a - phi_b)`` is 1, so ``D(0) = L^T (W + diag I) L`` and
        ``G(0) = L^T g w``: the parameters follow from the model's public terms.
        """
        zero = np.zeros(self.n)
        m0 = self._Linv.T @ model.mass_matrix(zero) @ self._Linv
        gw = model.gravity(zero) @ self._Linv
        return np.concatenate([m0[..., self._iu, self._ju], gw], axis=-1)

    def _angles(self, q):
        phi = np.asarray(q, dtype=float) @ self._Lt
        diff = phi[..., :, None] - phi[..., None, :]
        return phi, np.cos(diff), np.sin(diff)

    def _scatter(self, E, gravity) -> np.ndarray:
        """``L^T Y_phi`` for ``tau_phi_r = sum_b W_rb E[r, b] + g w_r gravity_r``, (..., N, P)."""
        Y = np.zeros(
            np.broadcast_shapes(E.shape[:-2], gravity.shape[:-1]) + (self.n, self.n_params)
        )
        k = np.arange(self.n_inertial)
        iu, ju = self._iu, self._ju
        Y[..., iu, k] = E[..., iu, ju]  # W_ab in row a (with I_a when a = b) ...
        off = iu != ju
        Y[..., ju[off], k[off]] += E[..., ju[off], iu[off]]  # ... and W_ba = W_ab in row b
        r = np.arange(self.n)
        Y[..., r, self.n_inertial + r] = gravity
        return self._Lt @ Y

    def regressor(self, q, qd, v, a) -> np.ndarray:
        """``Y(q, q', v, a)``, shape (..., N, P): ``Y p = D(q) a + C(q, q') v + G(q)`` (N m)."""
        phi, cos_d, sin_d = self._angles(q)
        phid, nu, alpha = (np.asarray(z, dtype=float) @ self._Lt for z in (qd, v, a))
        E = cos_d * alpha[..., None, :] + sin_d * (phid * nu)[..., None, :]
        return self._scatter(E, np.cos(phi))

    def momentum_regressor(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """``Y_m, Y_b`` (..., N, P) with ``Y_m p = D q'`` and ``Y_b p = G - C^T q'``.

        Since ``D' = C + C^T``, the link side of eq. (3) reads
        ``d/dt (Y_m p) + Y_b p = K (theta - q)``: linear in ``p`` without the link
        acceleration, which is what a filtered prediction error needs.
        """
        phi, cos_d, sin_d = self._angles(q)
        phid = np.asarray(qd, dtype=float) @ self._Lt
        Y_m = self._scatter(cos_d * phid[..., None, :], np.zeros_like(phi))
        Y_b = self._scatter(sin_d * phid[..., :, None] * phid[..., None, :], np.cos(phi))
        return Y_m, Y_b

    def mass_matrix(self, p, q) -> np.ndarray:
        """``D(q)`` of the parameters ``p`` (..., P), shape (..., N, N) (kg m^2)."""
        p = np.asarray(p, dtype=float)
        W = np.zeros(p.shape[:-1] + (self.n, self.n))
        W[..., self._iu, self._ju] = p[..., : self.n_inertial]
        W[..., self._ju, self._iu] = p[..., : self.n_inertial]
        _, cos_d, _ = self._angles(q)
        return self._Lt @ (W * cos_d) @ self._L


class OracleEstimatedModel:
    """The model the adaptive chain evaluates: link side from ``Theta^``, motor side ``K^, J^``.

    It offers what :class:`OracleDsc` asks of a model
    (``n``, ``split``, ``link_terms``, ``K``, ``J``), so the DSC chain runs unchanged on the
    estimates. ``link_terms`` returns the link torque ``K^ rows(Y Theta^)`` split into its
    acceleration and bias parts, so that the chain's ``(D a + bias) / K^`` is
    ``rows(Y Theta^)``, the adapted virtual motor angle.

    Parameters
    ----------
    nominal : OracleModel
        The nominal model (state layout, N).
    regressor : OracleRegressor
        Regressor of the N-link chain.
    theta, K, J : ndarray
        Estimates ``Theta^`` (..., N, P), ``K^`` (..., N) (N m/rad), ``J^`` (..., N) (kg m^2).
    """

    def __init__(self, nominal: OracleModel, regressor: OracleRegressor, theta, K, J) -> None:
        self.n = nominal.n
        self.split = nominal.split
        self.regressor = regressor
        self.theta = theta
        self.K = K
        self.J = J

    def link_terms(self, q, qd):
        """``D^`` (..., N, N) and bias (..., N) (N m) with ``D^ a + bias = K^ rows(Y Theta^)``."""
        # Row i of D^ is K^_i times row i of the inertia matrix of the parameters Theta^_i.
        D_rows = self.regressor.mass_matrix(self.theta, np.asarray(q)[..., None, :])
        i = np.arange(self.n)
        D = self.K[..., :, None] * D_rows[..., i, i, :]
        Y0 = self.regressor.regressor(q, qd, qd, np.zeros_like(qd))
        return D, self.K * np.sum(Y0 * self.theta, axis=-1)


class OracleAdaptive(OracleDsc):
    """Adaptive DSC-BC: the DSC-BC chain on projected online estimates of the model.

    Parameters
    ----------
    model : OracleModel
        The controller's nominal model: the initial estimates and the centre of the
        projection box (a batch model gives a batch of controllers).
    gains : AdaptiveDscGains
        DSC-BC gains, adaptation gains and projection bound.
    dt : float
        Nominal control period (s); every ``tau_i`` must exceed it.

    Notes
    -----
    Estimates: ``Theta^`` (link side, ``p / K_i`` for each joint i) and ``K^, J^`` (motor
    side), see :attr:`estimates`. At each step the controller (1) moves the estimates by the
    update direction of the previous step times the measured time since it (explicit Euler),
    clips them to the box and updates the least-squares gains, (2) advances the
    identification filters, (3) runs the DSC-BC chain on the estimates and (4) computes the
    next update direction from the chain's errors and the prediction errors. States may
    carry leading batch dimensions (..., 4N); each batch element has its own estimates.
    ``reset`` restarts the estimates at the nominal model and the identifier at zero.
    """

    name = "adaptive"

    def __init__(self, model: OracleModel, gains: AdaptiveDscGains, dt: float = 1e-3) -> None:
        super().__init__(model, gains, dt)
        self.regressor = reg = OracleRegressor(model.n)
        b = gains.adapt_bound
        # The nominal value of every physical parameter is within +-b of the true one, so the
        # true one lies in [nominal / (1 + b), nominal / (1 - b)]; Theta_ij = p_j / K_i grows
        # with every mass, length and inertia and falls with K_i, so the box's corners are the
        # nominal model scaled to those two ends.
        s_lo, s_hi = 1.0 / (1.0 + b), 1.0 / (1.0 - b)
        p_lo, p_nom, p_hi = (
            reg.parameters(_scaled_model(model, s - 1.0)) for s in (s_lo, 1.0, s_hi)
        )
        K, J = model.K, model.J
        self._theta_nom = p_nom[..., None, :] / K[..., :, None]
        self._theta_box = (
            p_lo[..., None, :] / (s_hi * K)[..., :, None],
            p_hi[..., None, :] / (s_lo * K)[..., :, None],
        )
        self._motor_nom = np.stack([K, J], axis=-1)  # (..., N, 2): K_i, J_i
        self._motor_box = (s_lo * self._motor_nom, s_hi * self._motor_nom)
        # Initial least-squares gains: adapt_gain times the squared half-width of each box,
        # a prior as wide as the box (an inertia term and a gravity term then adapt alike).
        half_theta = 0.5 * (self._theta_box[1] - self._theta_box[0])
        half_motor = 0.5 * (self._motor_box[1] - self._motor_box[0])
        self._P0 = _diag(self._g["adapt_gain"][:, None] * half_theta**2)
        self._P0_motor = _diag(self._g["adapt_gain_motor"][:, None] * half_motor**2)
        self._kappa = gains.ident_gain
        self._lam = gains.ident_bandwidth
        self._theta: np.ndarray | None = None  # Theta^, (..., N, P)
        self._motor: np.ndarray | None = None  # K^, J^, (..., N, 2)
        self._P: tuple[np.ndarray, np.ndarray] | None = None  # gains (..., N, P, P), (..., N, 2, 2)
        self._direction: tuple[np.ndarray, np.ndarray] | None = None
        self._excitation: tuple[np.ndarray, np.ndarray] | None = None  # rows v: (P^-1)' = v^T v
        self._filters: dict[str, np.ndarray] | None = None  # identification filter states
        self._inputs: dict[str, np.ndarray] | None = None  # their inputs at the last step

    @property
    def estimates(self) -> np.ndarray:
        """Current estimates ``[Theta^ row by row, K^, J^]``, shape (..., N P + 2 N).

        Names and units in :attr:`estimate_names`; the nominal values before the first step.
        """
        theta = self._theta_nom if self._theta is None else self._theta
        motor = self._motor_nom if self._motor is None else self._motor
        return _flat(theta, motor)

    @property
    def estimate_names(self) -> list[str]:
        """Names of :attr:`estimates`, row by row.

        ``"<p_j>/K<i>"`` is ``Theta_ij`` (kg m^2 or N m, over N m/rad), then come ``K<i>``
        (N m/rad) and ``J<i>`` (kg m^2).
        """
        n = self.model.n
        theta = [f"{name}/K{i + 1}" for i in range(n) for name in self.regressor.names]
        return theta + [f"K{i + 1}" for i in range(n)] + [f"J{i + 1}" for i in range(n)]

    @property
    def estimate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper projection bounds of :attr:`estimates`, each (..., N P + 2 N)."""
        lo, hi = (_flat(t, m) for t, m in zip(self._theta_box, self._motor_box, strict=True))
        return lo, hi

    def reset(self, x, reference) -> None:
        """Estimates and gains back to nominal, identifier at zero, filters started as DSC-BC's."""
        x = np.asarray(x, dtype=float)
        self._start_adaptation(x.shape[:-1])
        super().reset(x, reference)

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (..., N), at time ``t`` (s); resets on the first call.

        A controller that was handed only DSC filter states (``_F``, ``_Fb``, ``_t``, as a
        gain change does) continues them and starts its estimates at the nominal model.
        """
        x = np.asarray(x, dtype=float)
        if self._theta is None:
            self._start_adaptation(x.shape[:-1])
        h = t - self._t if self._t is not None and t > self._t else 0.0
        if h > 0.0 and self._direction is not None:
            d_theta, d_motor = self._direction
            self._theta = np.clip(self._theta + h * d_theta, *self._theta_box)
            self._motor = np.clip(self._motor + h * d_motor, *self._motor_box)
            self._P = tuple(
                _rank_one_update(P, v, h) for P, v in zip(self._P, self._excitation, strict=True)
            )
        signals = self._identifier_inputs(x)
        self._advance_filters(signals, h)
        u = super().step(t, x, reference)
        self._direction = self._update_direction(x, signals)
        self._inputs = {**signals, "u": u}
        return u

    def _start_adaptation(self, batch: tuple[int, ...]) -> None:
        """Estimates and gains at their nominal values for states of batch shape ``batch``."""
        n, p = self.model.n, self.regressor.n_params
        self._theta = np.broadcast_to(self._theta_nom, batch + (n, p)).copy()
        self._motor = np.broadcast_to(self._motor_nom, batch + (n, 2)).copy()
        self._P = (
            np.broadcast_to(self._P0, batch + (n, p, p)).copy(),
            np.broadcast_to(self._P0_motor, batch + (n, 2, 2)).copy(),
        )
        self._direction = self._excitation = self._filters = self._inputs = None

    def _chain_model(self) -> OracleEstimatedModel:
        """The chain runs on the current estimates (the nominal values before a reset)."""
        theta = self._theta_nom if self._theta is None else self._theta
        motor = self._motor_nom if self._motor is None else self._motor
        return OracleEstimatedModel(self.model, self.regressor, theta, motor[..., 0], motor[..., 1])

    def _identifier_inputs(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The measured signals the identification filters smooth."""
        q, qd, th, thd = self.model.split(x)
        Y_m, Y_b = self.regressor.momentum_regressor(q, qd)
        return {"Y_m": Y_m, "Y_b": Y_b, "deflection": th - q, "thd": thd}

    def _advance_filters(self, signals: dict[str, np.ndarray], h: float) -> None:
        """Advance ``H = lambda / (s + lambda)`` over ``h`` (s) for every identifier signal.

        The filters start at zero, which makes the filtered equations exact for an arm that
        starts at rest (``q' = theta' = 0``). Over a sample a measured signal is held at the
        mean of its two end samples (no half-sample lag), the torque at its held value; the
        filter is then advanced exactly.
        """
        if self._filters is None:
            self._filters = {k: np.zeros_like(v) for k, v in signals.items()}
            self._filters["u"] = np.zeros_like(signals["thd"])
            return
        if h <= 0.0 or self._inputs is None:
            return
        decay = np.exp(-self._lam * h)
        for k, w in self._filters.items():
            held = self._inputs[k] if k == "u" else 0.5 * (self._inputs[k] + signals[k])
            self._filters[k] = held + (w - held) * decay

    def _update_direction(self, x: np.ndarray, signals) -> tuple[np.ndarray, np.ndarray]:
        """``Theta^'`` and ``[K^', J^']`` of the composite law (``docs/adaptive_dsc.md``)."""
        g, lam, w, kappa = self._g, self._lam, self._filters, self._kappa
        q, qd, th, thd = self.model.split(x)
        F, Fb = self._F, self._Fb
        # Link side: the tracking error e2 with the regressor of the chain's step (19) ...
        e2 = F[0] - qd
        Y = self.regressor.regressor(q, qd, qd, (Fb[0] - F[0]) / self._tau[0] + g["c2"] * e2)
        # ... and the prediction error of H[theta - q] = Psi Theta (momentum form, no q'').
        Psi = lam * (signals["Y_m"] - w["Y_m"]) + w["Y_b"]
        eps = w["deflection"] - np.sum(Psi * self._theta, axis=-1)
        v_link = Y * e2[..., :, None] + kappa * Psi * eps[..., :, None]
        # Motor side: e4 with the regressor of the torque law (38) ...
        e4 = F[2] - thd
        a4 = (Fb[2] - F[2]) / self._tau[2] + g["c4"] * e4  # F3' + c4 e4
        phi = np.stack([th - q, a4], axis=-1)
        # ... and the prediction error of H[u] = K H[theta - q] + J H[theta''], in N m.
        psi = np.stack([w["deflection"], lam * (thd - w["thd"])], axis=-1)
        eps_m = w["u"] - np.sum(psi * self._motor, axis=-1)
        weight = kappa / self._motor_nom[..., 0]  # kappa / K_nom: N m of error as rad of e4
        v_motor = phi * e4[..., None] + (weight * eps_m)[..., None] * psi
        P_link, P_motor = self._P
        self._excitation = (np.sqrt(kappa) * Psi, np.sqrt(weight)[..., None] * psi)
        return _matvec(P_link, v_link), _matvec(P_motor, v_motor)


def _matvec(P: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``P v`` over the last two axes (…, k, k) x (…, k)."""
    return np.einsum("...ij,...j->...i", P, v)


def _diag(v: np.ndarray) -> np.ndarray:
    """Diagonal matrices (..., k, k) from their diagonals (..., k)."""
    return v[..., :, None] * np.eye(v.shape[-1])


def _rank_one_update(P: np.ndarray, v: np.ndarray, h: float) -> np.ndarray:
    """``(P^-1 + h v v^T)^-1`` for every row (Sherman-Morrison), without inverting ``P``.

    The exact increment of ``(P^-1)' = v v^T`` over ``h`` with ``v`` held; it keeps ``P``
    symmetric positive semi-definite and never increases it.
    """
    Pv = _matvec(P, v)
    denominator = 1.0 + h * np.sum(v * Pv, axis=-1)
    return P - h * Pv[..., :, None] * Pv[..., None, :] / denominator[..., None, None]


def _flat(theta: np.ndarray, motor: np.ndarray) -> np.ndarray:
    """``[Theta row by row, K, J]`` as one array (..., N P + 2 N)."""
    flat = theta.reshape(theta.shape[:-2] + (-1,))
    return np.concatenate([flat, motor[..., 0], motor[..., 1]], axis=-1)


def _scaled_model(model: OracleModel, error: float) -> OracleModel:
    """The model with every physical parameter but J and g scaled by ``1 + error``."""
    params = model.params
    if isinstance(params, SeaParams):
        return OracleModel(params.scaled(error))
    return OracleModel([p.scaled(error) for p in params])
