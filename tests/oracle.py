"""Plain-numpy oracle of the model and of BC and DSC-BC: the independent check of the packages.

The packages write each equation once, on scalars (``sea_plant.model``,
``sea_controller.backstepping``), and compile it. This module writes the same equations a
second, independent way, on numpy matrices: ``D = L^T M L`` as matrix products, ``np.linalg``
solves, Taylor-mode derivatives by a numpy-dispatching jet (:class:`Jet`), the chain of
eq. (9)-(40) on (N,)-vectors. The tests compare the packages against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from math import factorial

import numpy as np

from sea_controller.backstepping import BacksteppingGains, DscGains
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


def start_filters(model: OracleModel, g: dict[str, np.ndarray], gains, x, reference) -> np.ndarray:
    """Filter outputs ``F1, F2, F3`` (rad/s, rad, rad/s) to start DSC-BC with, shape (3, ..., N).

    ``gains.filter_start``:

    - ``"input"``: each filter at its input for the measured state ``x``, ``Fi(0) = Fib(0)``
      (eq. 11, 21, 31), so every ``Fi' = 0`` at the start: right for an arm at rest, but a
      controller started mid-motion drops the feedforward ``Fi'`` (a torque step).
    - ``"lagged"``: one lag behind its input, ``Fi = Fib - tau_i Fib'`` (the first-order
      steady state of ``tau_i Fi' + Fi = Fib``), so that ``(Fib - Fi) / tau_i = Fib'`` at once
      and a restarted controller commands what a running one would. ``F1b' = x1d'' + c1 (x1d'
      - q')`` is exact. ``F2b'``, ``F2b''`` are taken along the reference motion, where ``e1 =
      e2 = 0`` and ``F2b = x1d + K^-1 (D x1d'' + C x1d' + G)`` (nominal model; exact
      derivatives from the reference up to its 4th derivative), and ``F3b' = F2b'' + c3 (F2b'
      - theta')``. Not along the motion the nominal model predicts from ``x``, as BC does: with
      a model error that prediction is far off (a 98.5 N m peak torque in the paper's +20 %
      run, against 16 N m).

    ``g`` holds the per-joint gains with ``tau1..tau3``.
    """
    m, kind, width = model, gains.robust, gains.boundary_width
    q, qd, th, thd = m.split(np.asarray(x, dtype=float))
    ref = reference_rows(reference, 5, m.n)
    lagged = gains.filter_start == "lagged"
    dFb1 = ref[2] + g["c1"] * (ref[1] - qd) if lagged else np.zeros_like(q)
    dFb2 = ddFb2 = np.zeros_like(q)
    if lagged:
        pos = Jet.from_derivatives(ref)  # order 4
        vel, acc = pos.derivative(), pos.derivative().derivative()
        zero = _truncate(vel, 2) * 0.0
        desired = virtual_motor_angle(
            m, _truncate(pos, 2), _truncate(vel, 2), acc, zero, g["c2"], g["delta_q"], kind, width
        )
        _, dFb2, ddFb2 = desired.derivatives()
    F = np.zeros((3,) + q.shape)
    F[0] = virtual_link_velocity(ref[0], ref[1], q, g["c1"]) - g["tau1"] * dFb1
    Fb2 = virtual_motor_angle(m, q, qd, dFb1, F[0] - qd, g["c2"], g["delta_q"], kind, width)
    F[1] = Fb2 - g["tau2"] * dFb2
    dFb3 = ddFb2 + g["c3"] * (dFb2 - thd) if lagged else np.zeros_like(q)
    F[2] = dFb2 + g["c3"] * (F[1] - th) - g["tau3"] * dFb3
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
    exponential, ``Fi <- Fib + (Fi - Fib) exp(-h / tau_i)``), advanced at each step over the
    measured time ``h`` since the previous step. Unlike forward Euler (unstable for
    ``h > 2 tau``) or Tustin (oscillating pole for ``h > 2 tau``) it is stable and free of
    ringing for every ``tau > 0``, and it is exact for the zero-order-hold signals of a sampled
    loop. ``Fi' = (Fib - Fi) / tau_i`` is the filter's own derivative at the sample instant.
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
            tau = self._tau.reshape((3,) + (1,) * (self._F.ndim - 2) + (self.model.n,))
            decay = np.exp(-(t - self._t) / tau)
            self._F = self._Fb + (self._F - self._Fb) * decay
        self._t = t if self._t is None else max(t, self._t)
        return self._chain(x, ref)

    def _start_filters(self, x: np.ndarray, reference) -> None:
        """Filters started by :func:`start_filters` on the nominal model; their inputs to come."""
        self._F = start_filters(self.model, self._g, self.gains, x, reference)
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
