"""The control laws of BC and DSC-BC, eq. (9)-(40), written once for any scalar type.

Every function takes and returns lists of scalars, one per joint: floats (one arm), numpy
arrays holding one value per batch member, traced values of :mod:`sea_plant.codegen` (the
controllers of :mod:`sea_controller.backstepping` compile these very functions) or Taylor
series (:class:`sea_controller.taylor.Series`, BC's exact derivatives). The link side the
chain compensates comes in as a function ``terms(q, qd) -> (D, C q' + G)``: the nominal
model's :func:`sea_plant.model.link_terms`, or the adaptive controller's estimates
(:func:`sea_controller.adaptive.estimated_link_terms`). Symbols and corrections:
``docs/model.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial, reduce
from operator import add

from sea_controller.taylor import Series
from sea_plant.codegen import exp, sign, tanh
from sea_plant.model import ModelConstants, link_acceleration, link_terms, split

#: ``terms(q, qd) -> (D, C q' + G)`` of a model, nested lists of scalars: the link side the chain
#: compensates (the nominal model's :func:`sea_plant.model.link_terms`, or an estimated one).
LinkTerms = Callable[[list, list], tuple[list, list]]


def robust_term(e, kind: str, width: float):
    """Switching term ``s(e)``: ``sgn(e)`` (eq. 19, 38 as printed) or ``tanh(e / width)``."""
    return sign(e) if kind == "sign" else tanh(e / width)


def virtual_link_velocity(ref_pos: list, ref_vel: list, q: list, c1: list) -> list:
    """``F1b = x1d' + c1 (x1d - q)`` (rad/s), eq. (9), per joint."""
    return [v + k * (p - qi) for p, v, qi, k in zip(ref_pos, ref_vel, q, c1, strict=True)]


def virtual_motor_angle(
    terms: LinkTerms, K: list, q, qd, dF1, e2, c2, delta_q, kind: str, width: float
) -> list:
    """``F2b = q + K^-1 (D (F1' + c2 e2) + C q' + G + dq s(e2))`` (rad), eq. (19)/(20)."""
    D, bias = terms(q, qd)
    v = [d + k * e for d, k, e in zip(dF1, c2, e2, strict=True)]
    n = len(q)
    torque = [
        reduce(add, (D[i][j] * v[j] for j in range(n)))
        + bias[i]
        + delta_q[i] * robust_term(e2[i], kind, width)
        for i in range(n)
    ]
    return [qi + t / k for qi, t, k in zip(q, torque, K, strict=True)]


def virtual_motor_velocity(dF2: list, F2: list, theta: list, c3: list) -> list:
    """``F3b = F2' + c3 (F2 - theta)`` (rad/s), eq. (28)/(30)."""
    return [d + k * (f - t) for d, k, f, t in zip(dF2, c3, F2, theta, strict=True)]


def motor_torque(K: list, J: list, q, theta, dF3, e4, c4, delta_theta, kind: str, width: float):
    """``u = J (F3' + c4 e4) + K (theta - q) + dth s(e4)`` (N m), eq. (38)/(40)."""
    return [
        J[i] * (dF3[i] + c4[i] * e4[i])
        + K[i] * (theta[i] - q[i])
        + delta_theta[i] * robust_term(e4[i], kind, width)
        for i in range(len(q))
    ]


def _minus(a: list, b: list) -> list:
    return [x - y for x, y in zip(a, b, strict=True)]


def filter_rate(Fb: list, F: list, tau: list) -> list:
    """``Fi' = (Fib - Fi) / tau_i``, the derivative of the filter ``tau_i Fi' + Fi = Fib``."""
    return [(b - f) / t for b, f, t in zip(Fb, F, tau, strict=True)]


#: Longest step over which the DSC filters go on at their rate, s: a longer gap between two
#: states (the controller saw none, e.g. a stalled process) advances them this far only.
TREND_HORIZON_S = 0.05


def advance_filters(F: list, Fb: list, tau: list, h, period: float) -> list:
    """``Fi <- Fi + ri min(h, H)``, ``ri = (Fib - Fi) / Li``: the filters over a step of ``h`` s.

    ``Li`` is the sampled filter's lag of ``period`` (:func:`filter_lag`), ``H``
    :data:`TREND_HORIZON_S`. Over one period this is the filter's exact step for its input
    held, ``Fi <- Fib + (Fi - Fib) exp(-period / tau_i)`` (``period / Li = 1 - exp(-period /
    tau_i)``). Over ``m`` periods it is exactly ``m`` such steps on inputs that go on along
    their trend, ``Fib + ri period j`` over period ``j``: the rate ``ri`` is the one the
    filter's lag shows (a filter that tracks a ramp input sits at ``Fi = Fib - Li Fib'``), and
    on such a ramp the filter goes on at the ramp's rate. Holding the inputs instead over
    several missed states, as the matched exponential of one period would, brings each
    ``Fi`` to its old input, and the chain's ``Fi' = (Fib - Fi) / tau_i`` at the next state
    then carries the whole change of the gap divided by ``tau_i``: a torque spike that grows
    with the gap (offline, 10 missed states cost 3-7 x the clean run's max |u|, 40 cost
    10-35 x; with this step 1.00 x up to 20 and 1.0-4.8 x at 40: ``docs/robustness.md``,
    Bursts). Between two stamps closer than a period (a jittery driver) the step is linear
    in ``h``, from ``Fi`` at ``h = 0``.
    """
    # min(h, H) with the operations the compiled code has (sea_plant.codegen: no min).
    step = 0.5 * (h + TREND_HORIZON_S - (h - TREND_HORIZON_S) * sign(h - TREND_HORIZON_S))
    lags = filter_lag(tau, period)
    return [f + (b - f) * (step / lag) for f, b, lag in zip(F, Fb, lags, strict=True)]


def dsc_chain(terms: LinkTerms, K, J, g: dict, kind: str, width: float, x, ref, F):
    """The DSC-BC chain at state ``x`` (4N) with filter outputs ``F = [F1, F2, F3]``.

    ``ref`` holds the reference rows position and velocity (2N). Returns the torque ``u``
    (N m) and the filter inputs ``[F1b, F2b, F3b]``.
    """
    q, qd, th, thd = split(list(x))
    n = len(q)
    F1, F2, F3 = F
    Fb1 = virtual_link_velocity(ref[:n], ref[n : 2 * n], q, g["c1"])
    dF1 = filter_rate(Fb1, F1, g["tau1"])
    Fb2 = virtual_motor_angle(
        terms, K, q, qd, dF1, _minus(F1, qd), g["c2"], g["delta_q"], kind, width
    )
    Fb3 = virtual_motor_velocity(filter_rate(Fb2, F2, g["tau2"]), F2, th, g["c3"])
    dF3 = filter_rate(Fb3, F3, g["tau3"])
    u = motor_torque(K, J, q, th, dF3, _minus(F3, thd), g["c4"], g["delta_theta"], kind, width)
    return u, [Fb1, Fb2, Fb3]


def dsc_step(
    terms: LinkTerms, K, J, g: dict, kind, width, x, ref, F, Fb=None, h=None, period=None
) -> list:
    """One DSC-BC step: the filters advanced over ``h`` s (if given), then :func:`dsc_chain`.

    ``F``, ``Fb`` are the 3N filter outputs and inputs (``F1, F2, F3`` joint by joint);
    ``period`` is the control period (s, :func:`advance_filters`). Returns ``u + F + Fb``
    (N + 3N + 3N): the torque and the filter state after the step.
    """
    n = len(K)
    if h is not None:
        taus = g["tau1"] + g["tau2"] + g["tau3"]
        F = advance_filters(list(F), list(Fb), taus, h, period)
    u, inputs = dsc_chain(
        terms, K, J, g, kind, width, x, ref, [F[i * n : (i + 1) * n] for i in range(3)]
    )
    return u + list(F) + [v for row in inputs for v in row]


def filter_lag(tau: list, h) -> list:
    """``Li = h / (1 - exp(-h / tau_i))`` (s): how far the sampled filter lags a ramp input.

    The filter of :func:`advance_filters`, stepped every ``h`` s with its input held, tracks
    an input rising at ``Fib'`` with ``Fi = Fib - Li Fib'`` (``Fi[k+1] = a Fi[k] + (1 - a)
    Fib[k]``, ``a = exp(-h / tau_i)``: the steady state of a ramp). ``Li`` tends to ``tau_i``
    (the continuous filter's lag) as ``h`` -> 0 and to ``tau_i + h / 2`` for ``h << tau_i``;
    at ``h = tau_i`` it is 1.58 ``tau_i``. The chain's ``Fi' = (Fib - Fi) / tau_i`` is then
    ``(Li / tau_i) Fib'``.
    """
    return [h / (1.0 - exp(-h / t)) for t in tau]


def start_filters(terms: LinkTerms, K, g: dict, kind, width, lagged: bool, h, x, ref) -> list:
    """Filter outputs ``F1, F2, F3`` (rad/s, rad, rad/s) to start DSC-BC with, 3N scalars.

    ``ref`` holds the reference rows position to snap (5N), ``h`` the control period (s).
    ``lagged`` False (``"input"``): each filter at its input for the measured state ``x``,
    ``Fi(0) = Fib(0)`` (eq. 11, 21, 31), so every ``Fi' = 0`` at the start: right for an arm
    at rest, but a controller started mid-motion drops the feedforward ``Fi'`` (a torque
    step). ``lagged`` True: where the sampled filter is while it tracks its input,
    ``Fi = Fib - Li Fib'`` with the discrete lag ``Li`` of :func:`filter_lag` (the continuous
    filter's ``tau_i`` falls short by about ``h / 2``, which the chain's ``1 / tau_i`` and
    ``c4`` amplify into a torque step), so that a restarted controller commands what a running
    one would. Each ``Fib`` is the chain's input at ``x`` with the filters below it started
    (as :func:`dsc_chain` computes it), and each rate the one a chain that tracks the
    reference sees: ``F1b' = x1d'' + c1 (x1d' - q')``, exact; ``F2b'``, ``F2b''`` along the
    reference motion, where ``e1 = 0`` and ``F2b = x1d + K^-1 (D (F1' + c2 e2) + C x1d' + G +
    dq s(e2))`` with the lagging ``F1`` of a running chain, ``F1' = (L1 / tau1) x1d''`` and
    ``e2 = -L1 x1d''`` (nominal model; exact derivatives from the reference up to its 4th
    derivative); ``F3b' = (L2 / tau2) F2b'' + c3 (F2b' - theta')``. Not along the motion the
    nominal model predicts from ``x``, as BC does, nor along the measured ``q'`` going on with
    the reference's acceleration: with a model error, or in a transient the arm does not
    track, those are far off (a 98.5 N m peak torque in the paper's +20 % run against 16 N m;
    a restart 2.3 x farther from the running controller in a fast motion).
    """
    q, qd, th, thd = split(list(x))
    n = len(q)
    rows = [ref[k * n : (k + 1) * n] for k in range(5)]
    tau1, tau2, tau3 = g["tau1"], g["tau2"], g["tau3"]
    lag1 = lag2 = lag3 = dFb1 = dFb2 = dFb3 = [0.0] * n
    if lagged:
        lag1, lag2, lag3 = (filter_lag(t, h) for t in (tau1, tau2, tau3))
        dFb1 = [a + k * (v - w) for a, k, v, w in zip(rows[2], g["c1"], rows[1], qd, strict=True)]
        pos = [Series.from_derivatives(rows[k][i] for k in range(5)) for i in range(n)]
        vel = [p.derivative() for p in pos]
        acc = [v.derivative() for v in vel]  # F1b' along the motion (e1 = 0), order 2
        F2b = virtual_motor_angle(
            terms,
            K,
            [p.truncated(2) for p in pos],
            [v.truncated(2) for v in vel],
            [a * (L / t) for a, L, t in zip(acc, lag1, tau1, strict=True)],
            [a * -L for a, L in zip(acc, lag1, strict=True)],
            g["c2"],
            g["delta_q"],
            kind,
            width,
        )
        dFb2, ddFb2 = ([d.derivatives()[k] for d in F2b] for k in (1, 2))
        ddF2 = [d * (L / t) for d, L, t in zip(ddFb2, lag2, tau2, strict=True)]
        dFb3 = virtual_motor_velocity(ddF2, dFb2, thd, g["c3"])
    Fb1 = virtual_link_velocity(rows[0], rows[1], q, g["c1"])
    F1 = _lagging(Fb1, lag1, dFb1)
    dF1 = filter_rate(Fb1, F1, tau1)
    Fb2 = virtual_motor_angle(
        terms, K, q, qd, dF1, _minus(F1, qd), g["c2"], g["delta_q"], kind, width
    )
    F2 = _lagging(Fb2, lag2, dFb2)
    F3 = _lagging(virtual_motor_velocity(filter_rate(Fb2, F2, tau2), F2, th, g["c3"]), lag3, dFb3)
    return F1 + F2 + F3


def _lagging(Fb: list, lag: list, rate: list) -> list:
    """``Fi = Fib - Li Fib'``: a filter output lagging its input ``Fb`` that rises at ``rate``."""
    return [f - L * r for f, L, r in zip(Fb, lag, rate, strict=True)]


def motor_angle_series(c: ModelConstants, g: dict, kind: str, width: float, x, ref) -> list:
    """BC's virtual motor angle ``F2b`` (rad) as one order-2 :class:`Series` per joint.

    ``F2b'`` and ``F2b''`` follow the motion the nominal model (constants ``c``) predicts from
    the measured state ``x`` (link acceleration and jerk from eq. 3: the jerk needs
    ``theta'`` but not ``u``, so no algebraic loop) and the reference rows position to snap
    (``ref``, 5N).
    """
    q, qd, th, thd = split(list(x))
    n = len(q)
    a0 = link_acceleration(c, q, qd, th)
    moving = [[Series(pair) for pair in zip(a, b, strict=True)] for a, b in ((q, qd), (qd, a0))]
    a1 = link_acceleration(c, *moving, [Series(p) for p in zip(th, thd, strict=True)])
    q_jet = [Series.from_derivatives(d) for d in zip(q, qd, a0, [s.c[1] for s in a1], strict=True)]
    ref_jet = [Series.from_derivatives(ref[i::n]) for i in range(n)]  # order 4
    F1b = virtual_link_velocity(
        [r.truncated(3) for r in ref_jet], [r.derivative() for r in ref_jet], q_jet, g["c1"]
    )
    qd_jet = [s.derivative() for s in q_jet]  # order 2
    return virtual_motor_angle(
        partial(link_terms, c),
        c.K,
        [s.truncated(2) for s in q_jet],
        qd_jet,
        [f.derivative() for f in F1b],
        [f.truncated(2) - v for f, v in zip(F1b, qd_jet, strict=True)],
        g["c2"],
        g["delta_q"],
        kind,
        width,
    )


def bc_torque(c: ModelConstants, g: dict, kind: str, width: float, x, ref) -> list:
    """The BC torque (N m) at state ``x``: the chain with ``Fi = Fib`` and exact derivatives.

    ``ref`` holds the reference rows position to snap (5N); ``F2b``, ``F2b'``, ``F2b''`` come
    from :func:`motor_angle_series`, ``F3b = F2b' + c3 (F2b - theta)`` and its derivative.
    """
    q, _, th, thd = split(list(x))
    dF3, e4 = [], []
    for i, F2b in enumerate(motor_angle_series(c, g, kind, width, x, ref)):
        F2, dF2, ddF2 = F2b.derivatives()
        F3 = dF2 + g["c3"][i] * (F2 - th[i])  # eq. (28)
        dF3.append(ddF2 + g["c3"][i] * (dF2 - thd[i]))
        e4.append(F3 - thd[i])
    return motor_torque(c.K, c.J, q, th, dF3, e4, g["c4"], g["delta_theta"], kind, width)
