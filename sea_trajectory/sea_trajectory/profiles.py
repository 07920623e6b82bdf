"""Joint-space reference trajectories for the SEA arm (numpy only, no rclpy).

Every profile moves N independent joints from ``q0`` to ``qf`` (rad) on a common time
base (s): it holds ``q0`` before ``t_start``, moves during ``[t_start, t_end)`` and holds
``qf`` from ``t_end`` on. All joints share one normalised shape ``sigma(t)`` rising from
0 to 1, so that

    q(t) = q0 + (qf - q0) * sigma(t),    d^k q/dt^k = (qf - q0) * d^k sigma/dt^k,

and a sample is an outer product of the ``order + 1`` shape derivatives with the joint
distances. That keeps :meth:`Profile.sample` cheap enough for a 1 kHz control loop.

Sampling convention: the profiles are piecewise definitions and a sample taken exactly
at a breakpoint returns the value of the piece that starts there (right-continuous).
Derivatives that are continuous at a breakpoint are unaffected by that choice.

The paper [1]_ (Sec. 4) drives its 2-link SEA arm along a "2-1-2" trajectory from
``q0 = [0, 0]`` to ``q_c = [2.4, 2.6]`` rad; :class:`TrapezoidalProfile` with its default
timing reproduces it. The polynomial profiles give the smoother references the
backstepping controllers need, since they differentiate the reference up to four times;
they are the smoothstep polynomials of [2]_ (Sec. 2.1).

References
----------
.. [1] Dynamic surface control based on backstepping for a series elastic actuator
   robot, /work/shared/paper/dsc_backstepping_sea.md.
.. [2] L. Biagiotti and C. Melchiorri, *Trajectory Planning for Automatic Machines and
   Robots*, Springer, 2008, Sec. 2.1 (polynomials) and 3.2 (linear with parabolic blends).
"""

from __future__ import annotations

import math

import numpy as np

from sea_plant.validation import ParameterError, check_scalar, check_vector

#: Highest derivative a sample returns: position, velocity, acceleration, jerk, snap.
MAX_ORDER = 4

#: Start and goal joint angles of the paper's simulation (rad), Sec. 4 of [1].
PAPER_Q0_RAD = (0.0, 0.0)
PAPER_QF_RAD = (2.4, 2.6)

#: Names accepted by :func:`make_profile`; "2-1-2" is an alias of "lspb".
PROFILE_KINDS = ("lspb", "2-1-2", "quintic", "septic", "nonic")


def _check_order(order: int) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ParameterError("order", order, f"an integer in [0, {MAX_ORDER}]")
    if not 0 <= order <= MAX_ORDER:
        raise ParameterError("order", order, f"an integer in [0, {MAX_ORDER}]")
    return int(order)


class Profile:
    """Base class of the point-to-point joint trajectories: hold ``q0``, move, hold ``qf``.

    The normalised shape ``sigma(t)`` is a piecewise polynomial: one piece per interval
    between consecutive :attr:`breakpoints`, plus the two holds. A subclass describes its
    motion pieces once, in :meth:`_set_pieces`; sampling is shared.

    Attributes
    ----------
    q0, qf : numpy.ndarray, shape (N,)
        Start and goal joint angles, rad (read-only arrays).
    n_joints : int
        Number of joints N.
    t_start : float
        Start of the motion, s.
    t_end : float
        End of the motion, s; the profile holds ``qf`` with zero derivatives from here on.
    breakpoints : tuple of float
        Sorted times, s, where the piecewise definition changes (``t_start`` first,
        ``t_end`` last); derivatives above :attr:`continuity` may jump there.
    continuity : int
        Highest derivative order that is continuous at every time (1 for C1, ...).
    """

    continuity: int

    def __init__(self, q0: np.ndarray, qf: np.ndarray, t_start: float) -> None:
        q0 = check_vector("q0", q0)
        qf = check_vector("qf", qf, length=q0.size)
        self.t_start = check_scalar("t_start", t_start)
        self.n_joints = q0.size
        # Read-only so that a caller cannot desynchronise q0/qf from the cached distance.
        q0.flags.writeable = False
        qf.flags.writeable = False
        self.q0 = q0
        self.qf = qf
        self._dq = qf - q0

    def _set_pieces(self, starts: list[float], t_end: float, polys: list[np.ndarray]) -> None:
        """Store the motion pieces of sigma and the tables :meth:`sample` evaluates.

        Parameters
        ----------
        starts : list of float
            Start time of each motion piece, s, non-decreasing, ``starts[0] = t_start``;
            a piece of zero length is dropped.
        t_end : float
            End of the last piece, s.
        polys : list of numpy.ndarray
            Coefficients of sigma on each piece in ascending powers of the time since the
            start of that piece; sigma must rise from 0 at ``t_start`` to 1 at ``t_end``.
        """
        ends = [*starts[1:], t_end]
        kept = [(s, p) for s, e, p in zip(starts, ends, polys, strict=True) if e > s]
        self.t_end = t_end
        self.breakpoints = tuple(s for s, _ in kept) + (t_end,)
        # Holds before and after the motion: constant 0 and constant 1.
        origins = [self.t_start, *(s for s, _ in kept), t_end]
        pos_polys = [np.zeros(1), *(p for _, p in kept), np.ones(1)]
        degree = max(p.size for p in pos_polys) - 1
        # _coeffs[piece, k, j]: coefficient of u^j in d^k sigma/dt^k, u = t - origin.
        self._coeffs = np.zeros((len(pos_polys), MAX_ORDER + 1, degree + 1))
        for i, c in enumerate(pos_polys):
            for k in range(MAX_ORDER + 1):
                self._coeffs[i, k, : c.size] = c
                c = np.polynomial.polynomial.polyder(c)
        self._origins = np.array(origins)
        # Local time is clipped to each piece, [0, 0] on the holds, so that u**degree cannot
        # overflow (0 * inf = nan) for times far from the motion.
        self._lengths = np.diff([*origins, t_end])
        self._powers = np.arange(degree + 1)

    def sample(self, t: float, order: int = MAX_ORDER) -> np.ndarray:
        """Return the reference and its time derivatives at one time.

        Parameters
        ----------
        t : float
            Time, s.
        order : int, optional
            Highest derivative returned, 0 to 4.

        Returns
        -------
        numpy.ndarray, shape (order + 1, N)
            Rows: position (rad), velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3),
            snap (rad/s^4), truncated to ``order + 1`` rows.
        """
        # One formula for one time and for many (bit for bit the same samples).
        return self.sample_many(np.array([check_scalar("t", t)]), order)[0]

    def sample_many(self, times: np.ndarray, order: int = MAX_ORDER) -> np.ndarray:
        """Return the reference and its time derivatives at many times, vectorised.

        Parameters
        ----------
        times : array_like, shape (M,)
            Times, s, in any order.
        order : int, optional
            Highest derivative returned, 0 to 4.

        Returns
        -------
        numpy.ndarray, shape (M, order + 1, N)
            ``out[i]`` equals ``sample(times[i], order)``.
        """
        times = np.asarray(times, dtype=float)
        if times.ndim != 1 or not np.all(np.isfinite(times)):
            raise ParameterError("times", times, "a 1-D array of finite numbers")
        order = _check_order(order)
        # side="right": a time on a breakpoint belongs to the piece that starts there.
        piece = np.searchsorted(self.breakpoints, times, side="right")
        u = np.clip(times - self._origins[piece], 0.0, self._lengths[piece])
        shape = np.einsum(
            "mkj,mj->mk", self._coeffs[piece, : order + 1], u[:, None] ** self._powers
        )
        out = shape[:, :, None] * self._dq
        out[:, 0, :] += self.q0
        return out


class TrapezoidalProfile(Profile):
    """Linear segment with parabolic blends (LSPB), the paper's "2-1-2" trajectory.

    Every joint accelerates uniformly for ``t_accel``, cruises at its peak velocity for
    ``t_cruise`` and decelerates uniformly for ``t_decel`` (paper Sec. 4; Biagiotti and
    Melchiorri Sec. 3.2, see the module docstring). The velocity is trapezoidal
    (triangular if ``t_cruise = 0``) with peak

        v = (qf - q0) / (t_accel / 2 + t_cruise + t_decel / 2)    (rad/s),

    and the acceleration is ``v / t_accel`` then 0 then ``-v / t_decel`` (rad/s^2).

    Position and velocity are continuous (C1). The acceleration is piecewise constant and
    jumps at each breakpoint, so jerk and snap are zero inside each piece and carry Dirac
    impulses at the breakpoints that a sample cannot represent: the samples return 0
    jerk and snap everywhere.

    Parameters
    ----------
    q0, qf : array_like, shape (N,)
        Start and goal joint angles, rad; the paper uses ``[0, 0]`` and ``[2.4, 2.6]``
        (:data:`PAPER_Q0_RAD`, :data:`PAPER_QF_RAD`).
    t_accel : float, optional
        Duration of the constant-acceleration blend, s, > 0.
    t_cruise : float, optional
        Duration of the constant-velocity segment, s, >= 0.
    t_decel : float, optional
        Duration of the constant-deceleration blend, s, > 0.
    t_start : float, optional
        Start of the motion, s.
    """

    continuity = 1

    def __init__(
        self,
        q0: np.ndarray,
        qf: np.ndarray,
        t_accel: float = 2.0,
        t_cruise: float = 1.0,
        t_decel: float = 2.0,
        t_start: float = 0.0,
    ) -> None:
        super().__init__(q0, qf, t_start)
        self.t_accel = check_scalar("t_accel", t_accel, 0.0, lo_open=True)
        self.t_cruise = check_scalar("t_cruise", t_cruise, 0.0)
        self.t_decel = check_scalar("t_decel", t_decel, 0.0, lo_open=True)
        # Unit shape: peak velocity (1/s) such that the area under the trapezoid is 1.
        self._v_unit = 1.0 / (0.5 * self.t_accel + self.t_cruise + 0.5 * self.t_decel)
        a = self._v_unit / self.t_accel
        d = self._v_unit / self.t_decel
        sigma_cruise = 0.5 * self._v_unit * self.t_accel
        sigma_decel = sigma_cruise + self._v_unit * self.t_cruise
        t_cruise_start = self.t_start + self.t_accel
        t_decel_start = t_cruise_start + self.t_cruise
        self._set_pieces(
            [self.t_start, t_cruise_start, t_decel_start],
            t_decel_start + self.t_decel,
            [
                np.array([0.0, 0.0, 0.5 * a]),
                np.array([sigma_cruise, self._v_unit]),
                np.array([sigma_decel, self._v_unit, -0.5 * d]),
            ],
        )

    @property
    def peak_velocity(self) -> np.ndarray:
        """Cruise velocity of each joint, rad/s, shape (N,)."""
        return self._v_unit * self._dq

    @property
    def acceleration(self) -> np.ndarray:
        """Acceleration of each joint during the first blend, rad/s^2, shape (N,)."""
        return self.peak_velocity / self.t_accel

    @property
    def deceleration(self) -> np.ndarray:
        """Deceleration of each joint during the last blend, rad/s^2, shape (N,).

        ``v / t_decel``; the acceleration in the last blend is ``-deceleration``.
        """
        return self.peak_velocity / self.t_decel


def _smoothstep_coefficients(m: int) -> np.ndarray:
    """Coefficients, ascending powers, of the degree-(2m+1) smoothstep on [0, 1].

    ``s(tau) = tau^(m+1) * sum_{k=0}^{m} C(m+k, k) (1 - tau)^k`` is the unique polynomial
    of degree 2m+1 with s(0) = 0, s(1) = 1 and derivatives 1..m zero at both ends.
    """
    coeffs = np.zeros(2 * m + 2)
    for k in range(m + 1):
        for j in range(k + 1):
            coeffs[m + 1 + j] += math.comb(m + k, k) * math.comb(k, j) * (-1) ** j
    return coeffs


class _SmoothstepProfile(Profile):
    """Polynomial point to point with derivatives 1..m zero at both ends, m = continuity.

    ``sigma(t) = s((t - t_start) / duration)``, ``s`` from :func:`_smoothstep_coefficients`.
    """

    def __init__(
        self, q0: np.ndarray, qf: np.ndarray, duration: float, t_start: float = 0.0
    ) -> None:
        super().__init__(q0, qf, t_start)
        self.duration = check_scalar("duration", duration, 0.0, lo_open=True)
        coeffs = _smoothstep_coefficients(self.continuity)
        # In powers of u = t - t_start instead of tau = u / duration.
        local = coeffs / self.duration ** np.arange(coeffs.size)
        self._set_pieces([self.t_start], self.t_start + self.duration, [local])


class QuinticProfile(_SmoothstepProfile):
    """Minimum-jerk quintic point to point: zero velocity and acceleration at both ends.

    ``q(t) = q0 + (qf - q0) (10 tau^3 - 15 tau^4 + 6 tau^5)``,
    ``tau = (t - t_start) / duration`` (Biagiotti and Melchiorri, Sec. 2.1). With the holds
    it is C2: the jerk jumps from 0 to ``60 (qf - q0) / duration^3`` at ``t_start`` and back
    from that value to 0 at ``t_end``; the snap jumps at both ends too.

    Parameters
    ----------
    q0, qf : array_like, shape (N,)
        Start and goal joint angles, rad.
    duration : float
        Duration of the motion, s, > 0.
    t_start : float, optional
        Start of the motion, s.
    """

    continuity = 2


class SepticProfile(_SmoothstepProfile):
    """Septic (7th-order) point to point: zero velocity, acceleration and jerk at both ends.

    ``q(t) = q0 + (qf - q0) (35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7)``,
    ``tau = (t - t_start) / duration`` (Biagiotti and Melchiorri, Sec. 2.1). Smooth inside
    the motion and C3 with the holds; the snap jumps from 0 to ``840 (qf - q0) / duration^4``
    at ``t_start`` and from ``-840 (qf - q0) / duration^4`` to 0 at ``t_end``. A 7th-order
    polynomial cannot also zero the snap at both ends; use :class:`NonicProfile` for a C4
    reference.

    Parameters
    ----------
    q0, qf : array_like, shape (N,)
        Start and goal joint angles, rad.
    duration : float
        Duration of the motion, s, > 0.
    t_start : float, optional
        Start of the motion, s.
    """

    continuity = 3


class NonicProfile(_SmoothstepProfile):
    """Nonic (9th-order) point to point: derivatives 1 to 4 zero at both ends, C4-smooth.

    ``q(t) = q0 + (qf - q0) (126 tau^5 - 420 tau^6 + 540 tau^7 - 315 tau^8 + 70 tau^9)``,
    ``tau = (t - t_start) / duration``. Position, velocity, acceleration, jerk and snap are
    all continuous, also across the holds, so a controller that differentiates the
    reference four times sees no jumps; the 5th derivative (not sampled) jumps at the ends.

    Parameters
    ----------
    q0, qf : array_like, shape (N,)
        Start and goal joint angles, rad.
    duration : float
        Duration of the motion, s, > 0.
    t_start : float, optional
        Start of the motion, s.
    """

    continuity = 4


_KIND_CLASSES: dict[str, type[Profile]] = {
    "lspb": TrapezoidalProfile,
    "2-1-2": TrapezoidalProfile,
    "quintic": QuinticProfile,
    "septic": SepticProfile,
    "nonic": NonicProfile,
}


def make_profile(kind: str, q0: np.ndarray, qf: np.ndarray, **timing: float) -> Profile:
    """Build a profile by name.

    Parameters
    ----------
    kind : str
        One of :data:`PROFILE_KINDS`.
    q0, qf : array_like, shape (N,)
        Start and goal joint angles, rad.
    **timing : float
        Timing keywords of the chosen class, s: ``t_accel``, ``t_cruise``, ``t_decel``,
        ``t_start`` for "lspb"/"2-1-2"; ``duration``, ``t_start`` for the polynomials.

    Returns
    -------
    Profile

    Raises
    ------
    ParameterError
        Unknown ``kind`` or an invalid value.
    TypeError
        A timing keyword the chosen class does not take.
    """
    try:
        cls = _KIND_CLASSES[kind]
    except (KeyError, TypeError):
        raise ParameterError("kind", kind, " | ".join(PROFILE_KINDS)) from None
    return cls(q0, qf, **timing)
