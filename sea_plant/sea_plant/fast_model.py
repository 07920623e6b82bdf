"""The SEA model's dynamics and RK4 step compiled to straight-line code (plain Python floats).

:class:`sea_plant.SeaModel` is the clear reference: per-operation numpy on (N, N) matrices,
which for N = 2 spends almost all of its ~20 us per call in numpy's dispatch, not arithmetic.
This module writes the same equations as scalar code (:func:`link_terms`,
:func:`link_acceleration`, :func:`dynamics`: loops over joints, lists for matrices) and compiles
them once per model with :mod:`sea_plant.codegen`; :class:`FastSeaModel` is the one entry
point. Its results equal the reference's to rounding (``tests/test_fast_paths.py``).

The scalar functions accept floats, traced :class:`~sea_plant.codegen.Sym` values or any
number-like object with ``cos``/``sin`` methods (the Taylor series of
:mod:`sea_controller.fast`, which differentiates this very code).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce
from operator import add

import numpy as np

from sea_plant.codegen import Tape, Vector, columns, compile_tape, cos, sin, stack_columns
from sea_plant.integrator import ZohIntegrator, rk4_step
from sea_plant.model import SeaModel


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

    @classmethod
    def of(cls, model: SeaModel) -> ModelConstants:
        """The constants of ``model``: floats for one arm, (M,) arrays for a batch of M."""
        n = model.n

        def leaf(a):
            return float(a) if np.ndim(a) == 0 else np.ascontiguousarray(a)

        def vec(a):
            return [leaf(a[..., i]) for i in range(n)]

        inertia = np.diagonal(model._I, axis1=-2, axis2=-1)
        return cls(
            W=[vec(model._W[..., a, :]) for a in range(n)],
            gw=vec(model._gw),
            inertia=vec(inertia),
            K=vec(model.K),
            J=vec(model.J),
        )

    def leaves(self) -> list:
        """All leaves in a fixed order: ``W`` row by row, ``gw``, ``inertia``, ``K``, ``J``."""
        return [w for row in self.W for w in row] + self.gw + self.inertia + self.K + self.J

    @classmethod
    def from_leaves(cls, n: int, leaves: list) -> ModelConstants:
        """Inverse of :meth:`leaves` for N = ``n`` joints."""
        W = [leaves[a * n : (a + 1) * n] for a in range(n)]
        rest = [leaves[n * n + k * n : n * n + (k + 1) * n] for k in range(4)]
        return cls(W, *rest)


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


def link_terms(c: ModelConstants, q: list, qd: list) -> tuple[list, list]:
    """``D(q)`` (nested lists) and the bias torque ``C(q, q') q' + G(q)``, scalar form.

    The same formulas as :meth:`SeaModel.link_terms`: ``D = L^T M L`` with
    ``M_ab = W_ab cos(phi_a - phi_b) + delta_ab I_a`` and
    ``C q' + G = L^T [sum_b W_ab sin(phi_a - phi_b) phi'_b^2 + g w_a cos phi_a]``.
    """
    n = len(q)
    phi, phid = _cumsum(q), _cumsum(qd)
    cos_d = [[1.0] * n for _ in range(n)]
    sin_d = [[0.0] * n for _ in range(n)]
    for a in range(n):
        for b in range(a + 1, n):
            d = phi[a] - phi[b]
            cos_d[a][b] = cos_d[b][a] = cos(d)
            sin_d[a][b] = sin(d)
            sin_d[b][a] = -sin_d[a][b]
    M = [
        [c.W[a][b] * cos_d[a][b] + (c.inertia[a] if a == b else 0.0) for b in range(n)]
        for a in range(n)
    ]
    # D_ij = sum_(a >= i) sum_(b >= j) M_ab; D is symmetric, so only i <= j is computed.
    rows = [_suffix_sums(M[a]) for a in range(n)]
    D = [[0.0] * n for _ in range(n)]
    for j in range(n):
        column = _suffix_sums([rows[a][j] for a in range(n)])
        for i in range(j + 1):
            D[i][j] = D[j][i] = column[i]
    speed2 = [p * p for p in phid]
    h = [
        _sum(c.W[a][b] * sin_d[a][b] * speed2[b] for b in range(n)) + c.gw[a] * cos(phi[a])
        for a in range(n)
    ]
    return D, _suffix_sums(h)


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
    """``q'' = D^-1 (K (theta - q) - C q' - G)`` (rad/s^2), eq. (3), scalar form."""
    D, bias = link_terms(c, q, qd)
    rhs = [k * (t - p) - b for k, t, p, b in zip(c.K, theta, q, bias, strict=True)]
    return solve_spd(D, rhs)


def dynamics(c: ModelConstants, x: list, u: list) -> list:
    """``x' = f(x, u)`` of eq. (3) for ``x = [q, q', theta, theta']``, scalar form."""
    n = len(u)
    q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
    qdd = link_acceleration(c, q, qd, th)
    thdd = [(ui - k * (t - p)) / j for ui, k, t, p, j in zip(u, c.K, th, q, c.J, strict=True)]
    return qd + qdd + thd + thdd


class ModelKernel:
    """A scalar algorithm on one model, compiled on first use per backend.

    Parameters
    ----------
    model : SeaModel
        One arm (its constants are folded into the code) or a batch of M arms (its constants
        become an argument, (M,) arrays, and only the numpy backend applies).
    name : str
        Name of the generated function.
    build : callable
        ``build(constants, *placeholders) -> list of outputs``, traced once per backend.
    groups : dict
        Arguments after the constants: name -> size, or ``None`` for a scalar (see
        :func:`~sea_plant.codegen.compile_tape`).
    """

    def __init__(self, model: SeaModel, name: str, build, groups: dict[str, int | None]) -> None:
        self.model = model
        self.name = name
        self.build = build
        self.groups = groups
        self.batched = bool(model.batch_shape)
        self._constants = ModelConstants.of(model)
        self._leaves = self._constants.leaves()
        self._compiled: dict[str, object] = {}

    def function(self, backend: str):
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
            groups, constants, defaults = dict(self.groups), self._constants, ()
            if self.batched:
                groups["p"] = len(self._leaves)
                constants = ModelConstants.from_leaves(self.model.n, tape.inputs("p", groups["p"]))
                defaults = (self._leaves,)
            outputs = self.build(constants, *args)
            fn = compile_tape(self.name, tape, groups, outputs, backend, defaults)
            self._compiled[backend] = fn
        return fn

    def prepare(self, *arrays: np.ndarray):
        """The compiled function, leading shape and per-component arguments for ``arrays``.

        ``arrays`` have shapes (..., k). One arm with 1-D arrays takes the plain float path with
        no broadcasting (the common case, kept cheap); (M, k) arrays or a batch model take the
        numpy path. Returns None for other leading shapes (callers then use the reference).
        """
        if not self.batched and all(a.ndim == 1 for a in arrays):
            fn = self._compiled.get("math") or self.function("math")
            return fn, (), [a.tolist() for a in arrays]
        lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrays), self.model.batch_shape)
        if len(lead) != 1:
            return None
        cols = [columns(np.broadcast_to(a, lead + a.shape[-1:])) for a in arrays]
        return self.function("numpy"), lead, cols


class FastSeaModel:
    """:meth:`SeaModel.dynamics` and the RK4 zero-order-hold step, compiled (same results).

    Parameters
    ----------
    model : SeaModel
        The model to compile: one arm, or a batch of M arms (then states are (M, 4N)).

    Notes
    -----
    One arm with a state of shape (4N,) runs plain Python float code; states of shape (M, 4N)
    (or a batch model) run the same code on (M,) numpy arrays, one operation per scalar of the
    formulas instead of the reference's (M, N, N) matrix operations. Measured for N = 2 (on a
    loaded 2-core machine): dynamics 43 -> 5 us, RK4 step 135 -> 7 us; for M = 1000 arms,
    dynamics 0.59 -> 0.08 ms, RK4 step 3.7 -> 0.41 ms. Other shapes fall back to the reference.
    """

    def __init__(self, model: SeaModel) -> None:
        self.model = model
        n = model.n
        self._dynamics = ModelKernel(
            model,
            "sea_dynamics",
            lambda c, x, u: dynamics(c, x, u),
            {"x": 4 * n, "u": n},
        )

    def dynamics(self, x, u) -> np.ndarray:
        """State derivative ``x' = f(x, u)`` of eq. (3); as :meth:`SeaModel.dynamics`."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        prepared = self._dynamics.prepare(x, u)
        if prepared is None:
            return self.model.dynamics(x, u)
        fn, lead, (xs, us) = prepared
        return stack_columns(fn(xs, us), lead)

    def integrator(self, dt: float, substeps: int = 1) -> ZohIntegrator:
        """A :class:`~sea_plant.ZohIntegrator` for this model whose RK4 step is compiled.

        Drop-in for ``ZohIntegrator(model.dynamics, dt, substeps)``: the compiled step is
        :func:`~sea_plant.integrator.rk4_step` itself, traced on this model's dynamics.
        """
        return _CompiledZohIntegrator(self, dt, substeps)

    def source(self, what: str = "dynamics") -> str:
        """The generated Python source of ``"dynamics"`` (math backend), for reading."""
        if what != "dynamics":
            raise ValueError(f"unknown generated function {what!r}: 'dynamics'")
        return self._dynamics.function("math").source


class _CompiledZohIntegrator(ZohIntegrator):
    """ZohIntegrator whose RK4 step over ``dt / substeps`` is one compiled function."""

    def __init__(self, fast: FastSeaModel, dt: float, substeps: int) -> None:
        super().__init__(fast.dynamics, dt, substeps)
        n, h = fast.model.n, self._h

        def build(c, x, u):
            def f(xv: Vector, uv: Vector) -> Vector:
                return Vector(dynamics(c, xv.items, uv.items))

            return rk4_step(f, Vector(x), Vector(u), h).items

        self._rk4 = ModelKernel(fast.model, "sea_rk4_step", build, {"x": 4 * n, "u": n})

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State one sample period later, with ``u`` (N m) applied over the whole period."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        prepared = self._rk4.prepare(x, u)
        if prepared is None:
            return super().step(x, u)
        fn, lead, (xs, us) = prepared
        for _ in range(self.substeps):
            xs = fn(xs, us)
        return stack_columns(xs, lead)
