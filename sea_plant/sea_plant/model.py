"""Dynamics of a planar serial chain of N links driven through series springs, written once.

Equation (3) of the paper, for N links::

    D(q) q'' + C(q, q') q' + G(q) = K (theta - q)      (link side)
    J theta'' + K (theta - q)     = u                  (motor side)

with ``q`` the link angles (rad, joint i relative to link i-1, ``q = 0`` the arm stretched
along +x), ``theta`` the motor angles (rad, reflected to the joint side), ``K = diag(K_i)``
(N m/rad), ``J = diag(J_i)`` (kg m^2), ``u`` the motor torques (N m) and gravity ``g`` along -y.

The kinetic energy is written in absolute link angles ``phi = L q`` (``L`` lower-triangular
ones, ``phi_a = q_1 + ... + q_a``), where it has a constant-coefficient form::

    T = 1/2 phi'^T M(phi) phi',   M_ab = W_ab cos(phi_a - phi_b) + delta_ab I_a,
    W_ab = sum_k m_k r_ka r_kb,   r_ka = l_a (a < k), l_ck (a = k), 0 (a > k),

so that ``D = L^T M L``, the Christoffel-form Coriolis matrix is
``C = L^T [W_ab sin(phi_a - phi_b) phi'_b] L`` and ``G = L^T (g w_a cos phi_a)`` with
``w_a = sum_k m_k r_ka``. For N = 2 this is exactly the paper's D, C and G after the
corrections in ``docs/model.md``.

**One formulation for every scalar type.** The equations are written once, as the functions
:func:`link_terms`, :func:`coriolis_matrix`, :func:`link_acceleration`, :func:`dynamics` and
:func:`energy` over lists of scalars (loops over the joints, nested lists for matrices). A
scalar is a float, a numpy array holding one value per batch member, a traced
:class:`~sea_plant.codegen.Sym` or a truncated Taylor series
(:class:`sea_plant.taylor.Series`, with which the backstepping controller differentiates this
very code). :class:`SeaModel` is the array interface: it evaluates the functions on the
components of its arguments, and for the dynamics and the RK4 step it runs them compiled to
straight-line code (:mod:`sea_plant.codegen`, traced from the same functions), so a call costs
its float arithmetic (measured for N = 2: dynamics ~5 us, RK4 step ~7 us). The independent
check is the plain-numpy oracle ``tests/oracle.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import reduce
from operator import add
from typing import NamedTuple

import numpy as np

from sea_plant.codegen import Tape, Vector, arguments, compile_tape, cos, sin, stack, stack_matrix
from sea_plant.integrator import ZohIntegrator, rk4_step
from sea_plant.params import SeaParams, as_arrays


@dataclass(frozen=True)
class ModelConstants:
    """The constant coefficients of eq. (3) as nested lists of scalars.

    Leaves are floats (one arm), traced values (code generation) or (M,) arrays (a batch).

    Attributes
    ----------
    W : list of list
        ``W_ab = sum_k m_k r_ka r_kb`` (kg m^2), the coefficients of ``M(phi)``.
    gw : list
        ``g w_a`` (N m), the coefficients of ``G``.
    inertia : list
        Link inertias ``I_a`` about their centres of mass (kg m^2).
    K, J : list
        Spring stiffness ``K_i`` (N m/rad) and motor inertia ``J_i`` (kg m^2).
    """

    W: list
    gw: list
    inertia: list
    K: list
    J: list

    def leaves(self) -> list:
        """All leaves in a fixed order: ``W`` row by row, ``gw``, ``inertia``, ``K``, ``J``."""
        return [w for row in self.W for w in row] + self.gw + self.inertia + self.K + self.J

    @classmethod
    def from_leaves(cls, n: int, leaves: list) -> ModelConstants:
        """Inverse of :meth:`leaves` for N = ``n`` joints."""
        W = [leaves[a * n : (a + 1) * n] for a in range(n)]
        rest = [leaves[n * n + k * n : n * n + (k + 1) * n] for k in range(4)]
        return cls(W, *rest)


# -- the equations, for any scalar type --------------------------------------------------------
def _sum(terms):
    return reduce(add, terms)


def _cumsum(v: list) -> list:
    """``phi_a = v_1 + ... + v_a``: absolute link angles (or rates) from joint ones."""
    out = [v[0]]
    for x in v[1:]:
        out.append(out[-1] + x)
    return out


def _suffix_sums(v: list) -> list:
    """``s_i = v_i + ... + v_N``: the product with ``L^T``."""
    out = [v[-1]]
    for x in reversed(v[:-1]):
        out.append(x + out[-1])
    return out[::-1]


def _congruence(M: list, symmetric: bool) -> list:
    """``L^T M L``: entry ``(i, j)`` is the sum of ``M_ab`` over ``a >= i``, ``b >= j``.

    For a symmetric ``M`` only ``i <= j`` is computed and mirrored.
    """
    n = len(M)
    rows = [_suffix_sums(M[a]) for a in range(n)]
    out = [[0.0] * n for _ in range(n)]
    for j in range(n):
        column = _suffix_sums([rows[a][j] for a in range(n)])
        for i in range(j + 1 if symmetric else n):
            out[i][j] = column[i]
            if symmetric:
                out[j][i] = column[i]
    return out


def _angle_differences(phi: list) -> tuple[list, list]:
    """``cos(phi_a - phi_b)`` and ``sin(phi_a - phi_b)`` for all link pairs, nested lists."""
    n = len(phi)
    cos_d = [[1.0] * n for _ in range(n)]
    sin_d = [[0.0] * n for _ in range(n)]
    for a in range(n):
        for b in range(a + 1, n):
            d = phi[a] - phi[b]
            cos_d[a][b] = cos_d[b][a] = cos(d)
            sin_d[a][b] = sin(d)
            sin_d[b][a] = -sin_d[a][b]
    return cos_d, sin_d


def _mass_matrix(c: ModelConstants, cos_d: list) -> list:
    """``D = L^T M L`` with ``M_ab = W_ab cos(phi_a - phi_b) + delta_ab I_a`` (kg m^2)."""
    n = len(cos_d)
    M = [
        [c.W[a][b] * cos_d[a][b] + (c.inertia[a] if a == b else 0.0) for b in range(n)]
        for a in range(n)
    ]
    return _congruence(M, symmetric=True)


def link_terms(c: ModelConstants, q: list, qd: list) -> tuple[list, list]:
    """``D(q)`` (nested lists, kg m^2) and the bias torque ``C(q, q') q' + G(q)`` (N m).

    ``C q' + G = L^T [sum_b W_ab sin(phi_a - phi_b) phi'_b^2 + g w_a cos phi_a]``.
    """
    n = len(q)
    phi, phid = _cumsum(q), _cumsum(qd)
    cos_d, sin_d = _angle_differences(phi)
    D = _mass_matrix(c, cos_d)
    speed2 = [p * p for p in phid]
    h = [
        _sum(c.W[a][b] * sin_d[a][b] * speed2[b] for b in range(n)) + c.gw[a] * cos(phi[a])
        for a in range(n)
    ]
    return D, _suffix_sums(h)


def gravity(c: ModelConstants, q: list) -> list:
    """Gravity torque ``G(q) = dP/dq = L^T (g w_a cos phi_a)`` (N m)."""
    return _suffix_sums([gw * cos(p) for gw, p in zip(c.gw, _cumsum(q), strict=True)])


def coriolis_matrix(c: ModelConstants, q: list, qd: list) -> list:
    """``C(q, q') = L^T [W_ab sin(phi_a - phi_b) phi'_b] L`` (kg m^2/s), Christoffel form.

    ``D' - 2 C`` is skew-symmetric, and ``C q'`` is the Coriolis/centrifugal torque.
    """
    n = len(q)
    _, sin_d = _angle_differences(_cumsum(q))
    phid = _cumsum(qd)
    return _congruence(
        [[c.W[a][b] * sin_d[a][b] * phid[b] for b in range(n)] for a in range(n)], symmetric=False
    )


def solve_spd(D: list, b: list) -> list:
    """``x`` with ``D x = b`` for a symmetric positive definite ``D``: elimination, no pivoting."""
    n = len(b)
    A = [list(row) for row in D]
    y = list(b)
    for k in range(n):
        for i in range(k + 1, n):
            f = A[i][k] / A[k][k]
            for j in range(k + 1, n):
                A[i][j] = A[i][j] - f * A[k][j]
            y[i] = y[i] - f * y[k]
    x = [0.0] * n
    for i in reversed(range(n)):
        s = y[i]
        for j in range(i + 1, n):
            s = s - A[i][j] * x[j]
        x[i] = s / A[i][i]
    return x


def link_acceleration(c: ModelConstants, q: list, qd: list, theta: list) -> list:
    """``q'' = D^-1 (K (theta - q) - C q' - G)`` (rad/s^2), eq. (3) solved for ``q''``."""
    D, bias = link_terms(c, q, qd)
    rhs = [k * (t - p) - b for k, t, p, b in zip(c.K, theta, q, bias, strict=True)]
    return solve_spd(D, rhs)


def split(x: list) -> tuple[list, list, list, list]:
    """``q, q', theta, theta'`` from ``x = [q, q', theta, theta']`` (any sequence of 4N)."""
    n = len(x) // 4
    return x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]


def dynamics(c: ModelConstants, x: list, u: list) -> list:
    """``x' = f(x, u)`` of eq. (3) for ``x = [q, q', theta, theta']``."""
    q, qd, th, thd = split(list(x))
    qdd = link_acceleration(c, q, qd, th)
    thdd = [(ui - k * (t - p)) / j for ui, k, t, p, j in zip(u, c.K, th, q, c.J, strict=True)]
    return qd + qdd + thd + thdd


def energy(c: ModelConstants, x: list):
    """Total energy (J): kinetic (links, motors) + gravity and spring potential, eq. (1)-(2)."""
    q, qd, th, thd = split(list(x))
    n = len(q)
    phi = _cumsum(q)
    D = _mass_matrix(c, _angle_differences(phi)[0])
    links = _sum(qd[i] * D[i][j] * qd[j] for i in range(n) for j in range(n))
    motors = _sum(j * v * v for j, v in zip(c.J, thd, strict=True))
    springs = _sum(k * (t - p) * (t - p) for k, t, p in zip(c.K, th, q, strict=True))
    lift = _sum(gw * sin(p) for gw, p in zip(c.gw, phi, strict=True))
    return 0.5 * links + 0.5 * motors + lift + 0.5 * springs


# -- compiled, and on arrays -------------------------------------------------------------------
class ModelKernel:
    """A function of scalars on one model, compiled on first use per backend.

    Parameters
    ----------
    constants : ModelConstants
        The model's constants: floats (one arm, folded into the code) or (M,) arrays (a
        batch: then they become an argument and only the numpy backend applies).
    name : str
        Name of the generated function.
    build : callable
        ``build(constants, *placeholders) -> list of outputs``, traced once per backend.
    groups : dict
        Arguments after the constants: name -> size, or ``None`` for a scalar (see
        :func:`~sea_plant.codegen.compile_tape`).
    """

    def __init__(
        self, constants: ModelConstants, name: str, build: Callable, groups: dict[str, int | None]
    ) -> None:
        self.constants = constants
        self.name = name
        self.build = build
        self.groups = groups
        self._leaves = constants.leaves()
        self.batched = any(isinstance(v, np.ndarray) for v in self._leaves)
        self._compiled: dict[str, Callable] = {}

    def function(self, backend: str) -> Callable:
        """The compiled ``f(*args) -> tuple`` for ``backend`` ("math" or "numpy").

        A batch's constants are bound as the default of a last argument ``p``.
        """
        fn = self._compiled.get(backend)
        if fn is None:
            tape = Tape()
            args = [
                tape.scalar_input(g) if size is None else tape.inputs(g, size)
                for g, size in self.groups.items()
            ]
            groups, constants, defaults = dict(self.groups), self.constants, ()
            if self.batched:
                groups["p"] = len(self._leaves)
                n = len(constants.K)
                constants = ModelConstants.from_leaves(n, tape.inputs("p", groups["p"]))
                defaults = (self._leaves,)
            outputs = self.build(constants, *args)
            fn = compile_tape(self.name, tape, groups, outputs, backend, defaults)
            self._compiled[backend] = fn
        return fn

    def for_shape(self, lead: tuple[int, ...]) -> Callable:
        """The function for arguments of leading shape ``lead``: floats for ``()`` and one arm."""
        if lead or self.batched:
            return self.function("numpy")
        return self._compiled.get("math") or self.function("math")


def leading_shape(batch_shape: tuple[int, ...], *arrays: np.ndarray) -> tuple[int, ...]:
    """The broadcast leading shape of arrays (..., k) and a model's batch shape."""
    if not batch_shape and all(a.ndim == 1 for a in arrays):
        return ()  # one arm: the common case, kept cheap
    return np.broadcast_shapes(*(a.shape[:-1] for a in arrays), batch_shape)


class Kinematics(NamedTuple):
    """Positions in the plane of the arm (m), x along ``q = 0``, y up (gravity along -y).

    Attributes
    ----------
    joints : ndarray, shape (..., N + 1, 2)
        The axes of joints 1..N (joint 1 at the origin), then the tip of link N.
    coms : ndarray, shape (..., N, 2)
        The centres of mass of links 1..N.
    """

    joints: np.ndarray
    coms: np.ndarray


class SeaModel:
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
    rad/s; the input ``u`` is the motor torque, shape (N,), in N m. Every method evaluates the
    scalar functions of this module on the components of its arguments.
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
        # Kept for forward_kinematics: the centres of mass, and the lever arms of joints
        # 1..N and of the tip (l_a for every link a before the point).
        self._r = r
        self._joint_arms = a["link_length"][..., None, :] * np.tril(np.ones((n + 1, n)), -1)
        W = np.einsum("...k,...ka,...kb->...ab", a["link_mass"], r, r)
        g = np.array([p.gravity for p in plist]) if batch else plist[0].gravity
        gw = np.asarray(g)[..., None] * np.einsum("...k,...ka->...a", a["link_mass"], r)
        #: Spring stiffness K_i (N m/rad), shape (N,) or (M, N).
        self.K = a["spring_stiffness"]
        #: Motor inertia J_i (kg m^2), shape (N,) or (M, N).
        self.J = a["motor_inertia"]

        def vec(v):
            return [
                float(v[i]) if v.ndim == 1 else np.ascontiguousarray(v[..., i]) for i in range(n)
            ]

        #: The coefficients of eq. (3), leaves floats (one arm) or (M,) arrays (a batch).
        self.constants = ModelConstants(
            W=[vec(W[..., i, :]) for i in range(n)],
            gw=vec(gw),
            inertia=vec(a["link_inertia"]),
            K=vec(self.K),
            J=vec(self.J),
        )
        self._dynamics = ModelKernel(self.constants, "sea_dynamics", dynamics, {"x": 4 * n, "u": n})

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``(M,)`` for a batch of M arms, ``()`` for one."""
        return self.K.shape[:-1]

    # -- state helpers -------------------------------------------------------------------------
    def split(self, x):
        """Split ``x = [q, q', theta, theta']`` into its four (…, N) parts."""
        n = self.n
        return x[..., :n], x[..., n : 2 * n], x[..., 2 * n : 3 * n], x[..., 3 * n :]

    def _evaluate(self, f: Callable, *arrays) -> tuple[tuple[int, ...], object]:
        """``f(constants, *components)`` on the components of ``arrays``, and the leading shape."""
        arrays = [np.asarray(a, dtype=float) for a in arrays]
        lead = leading_shape(self.batch_shape, *arrays)
        if lead:
            return lead, f(self.constants, *arguments(lead, *arrays))
        # numpy scalars, not floats: numpy's functions and NaN/inf semantics, never a raise
        return lead, f(self.constants, *(list(a) for a in arrays))

    # -- the terms of eq. (3) ------------------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """Link inertia matrix ``D(q)`` (kg m^2), symmetric positive definite, (…, N, N)."""
        lead, (D, _) = self._evaluate(lambda c, q: link_terms(c, q, [0.0] * len(q)), q)
        return stack_matrix(D, lead)

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Coriolis/centrifugal matrix ``C(q, q')`` (kg m^2/s), Christoffel form, (…, N, N)."""
        lead, C = self._evaluate(coriolis_matrix, q, qd)
        return stack_matrix(C, lead)

    def gravity(self, q) -> np.ndarray:
        """Gravity torque ``G(q) = dP/dq`` (N m), (…, N)."""
        lead, G = self._evaluate(gravity, q)
        return stack(G, lead)

    def link_terms(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """``D(q)`` (…, N, N) and the bias torque ``C(q, q') q' + G(q)`` (…, N)."""
        lead, (D, bias) = self._evaluate(link_terms, q, qd)
        return stack_matrix(D, lead), stack(bias, lead)

    def link_acceleration(self, q, qd, theta) -> np.ndarray:
        """``q'' = D^-1 (K (theta - q) - C q' - G)`` (rad/s^2), eq. (3) solved for ``q''``."""
        lead, qdd = self._evaluate(link_acceleration, q, qd, theta)
        return stack(qdd, lead)

    def dynamics(self, x, u) -> np.ndarray:
        """State derivative ``x' = f(x, u)`` of eq. (3), shape like ``x`` (compiled)."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        lead = leading_shape(self.batch_shape, x, u)
        return stack(self._dynamics.for_shape(lead)(*arguments(lead, x, u)), lead)

    def energy(self, x) -> np.ndarray:
        """Total energy (J): kinetic (links, motors) + gravity and spring potential, eq. (1)-(2)."""
        lead, e = self._evaluate(energy, x)
        return np.broadcast_to(np.asarray(e, dtype=float), lead)

    def forward_kinematics(self, q) -> Kinematics:
        """Joint, tip and centre-of-mass positions (m) at link angles ``q`` (rad), (…, N).

        With ``phi = L q`` the absolute link angles and ``e_a = [cos phi_a, sin phi_a]``, the
        centre of mass of link k is at ``sum_a r_ka e_a`` (the lever arms of the energy, so
        that ``p(q) = g sum_k m_k y_k``) and joint k at ``sum_{a < k} l_a e_a``.
        """
        phi = np.cumsum(np.asarray(q, dtype=float), axis=-1)
        e = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        return Kinematics(self._joint_arms @ e, self._r @ e)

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

    # -- integration ---------------------------------------------------------------------------
    def integrator(self, dt: float, substeps: int = 1) -> ZohIntegrator:
        """A :class:`~sea_plant.ZohIntegrator` of :meth:`dynamics` whose RK4 step is compiled.

        Same numbers as ``ZohIntegrator(model.dynamics, dt, substeps)``: the compiled step is
        :func:`~sea_plant.integrator.rk4_step` itself, traced on :func:`dynamics`.
        """
        return _CompiledZohIntegrator(self, dt, substeps)

    def source(self) -> str:
        """The generated Python source of the dynamics (math backend), for reading."""
        return self._dynamics.function("math").source


def traced_rk4_step(c: ModelConstants, x: list, u: list, h) -> list:
    """:func:`~sea_plant.integrator.rk4_step` of :func:`dynamics` on lists of scalars."""

    def f(xv: Vector, uv: Vector) -> Vector:
        return Vector(dynamics(c, xv.items, uv.items))

    return rk4_step(f, Vector(x), Vector(u), h).items


class _CompiledZohIntegrator(ZohIntegrator):
    """ZohIntegrator whose RK4 step over ``dt / substeps`` is one compiled function."""

    def __init__(self, model: SeaModel, dt: float, substeps: int) -> None:
        super().__init__(model.dynamics, dt, substeps)
        self._batch_shape = model.batch_shape
        h = self._h
        self._rk4 = ModelKernel(
            model.constants,
            "sea_rk4_step",
            lambda c, x, u: traced_rk4_step(c, x, u, h),
            {"x": 4 * model.n, "u": model.n},
        )

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State one sample period later, with ``u`` (N m) applied over the whole period."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        lead = leading_shape(self._batch_shape, x, u)
        fn = self._rk4.for_shape(lead)
        xs, us = arguments(lead, x, u)
        for _ in range(self.substeps):
            xs = fn(xs, us)
        return stack(xs, lead)
