"""Dynamics of a planar serial chain of N links driven through series springs (numpy only).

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

The functions only use numpy ufuncs, ``@`` and ``np.linalg.solve``, so they also accept the
Taylor-series objects of ``sea_controller.taylor`` (the backstepping controller differentiates
this very model) and arrays with leading batch dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from sea_plant.params import SeaParams, as_arrays


def _arr(v):
    """Leave arrays and array-like objects with numpy dispatch (Taylor series) as they are."""
    return v if hasattr(v, "__array_function__") else np.asarray(v, dtype=float)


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
        self._r = r
        # Lever arms of joints 1..N and of the tip: l_a for every link a before the point.
        self._joint_arms = a["link_length"][..., None, :] * np.tril(np.ones((n + 1, n)), -1)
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

    def forward_kinematics(self, q) -> Kinematics:
        """Joint, tip and centre-of-mass positions (m) at link angles ``q`` (rad), (…, N).

        With ``phi = L q`` the absolute link angles and ``e_a = [cos phi_a, sin phi_a]``, the
        centre of mass of link k is at ``sum_a r_ka e_a`` (the lever arms of the energy, so
        that ``p(q) = g sum_k m_k y_k``) and joint k at ``sum_{a < k} l_a e_a``.
        """
        phi = np.asarray(q, dtype=float) @ self._Lt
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
