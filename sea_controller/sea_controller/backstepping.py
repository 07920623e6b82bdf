"""Backstepping (BC) and dynamic surface control based on backstepping (DSC-BC), numpy only.

Both controllers run the same four-step chain of the paper (section 3, eq. 9-40) on the
controller's *nominal* model (hats in the paper: ``D^, C^, G^, K^, J^``), which owns its own
parameters, never the plant's::

    e1  = x1d - q                                   tracking error (rad)
    F1b = x1d' + c1 e1                              virtual link velocity, eq. (9)
    e2  = F1 - q'                                   F1: F1b filtered (DSC) or F1b itself (BC)
    F2b = q + K^-1 (D (F1' + c2 e2) + C q' + G + dq s(e2))   virtual motor angle, eq. (19)/(20)
    e3  = F2 - theta
    F3b = F2' + c3 e3                               virtual motor velocity, eq. (28)/(30)
    e4  = F3 - theta'
    u   = J (F3' + c4 e4) + K (theta - q) + dth s(e4)         motor torque, eq. (38)/(40)

``s`` is the robust switching term: ``sgn`` exactly as printed, or the boundary-layer
``tanh(e / width)``.

* DSC-BC passes each virtual control ``Fib`` through a first-order filter
  ``tau_i Fi' + Fi = Fib`` (eq. 11, 21, 31 as corrected in ``docs/model.md``), so
  ``Fi' = (Fib - Fi) / tau_i`` is known without differentiation. The filters start at
  ``Fi(0) = Fib(0)`` as in the paper, or one lag behind (``filter_start``, bumpless).
* BC uses ``Fi = Fib`` and needs ``F1b'``, ``F2b'``, ``F2b''`` exactly: they are computed by
  Taylor-mode differentiation (:mod:`sea_controller.taylor`) of the very same formulas along
  the motion that the nominal model predicts from the measured state (``q''`` and ``q'''`` from
  eq. 3 with ``K^``, ``D^``...), never from the plant and never by finite differences.

The reference is an array of shape (R, N): rows position (rad), velocity (rad/s),
acceleration, jerk, snap; rows beyond R are taken as zero (DSC-BC uses rows 0-1, BC rows 0-4).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from sea_controller.taylor import Jet
from sea_plant import SeaModel
from sea_plant.params import ParamSpec
from sea_plant.validation import ParameterError, check_scalar, check_vector

ROBUST_KINDS = ("sign", "tanh")
#: How DSC-BC starts its filters (:func:`start_filters`): at their inputs, ``Fi(0) = Fib(0)``
#: (the paper's eq. 11), or one lag behind them (bumpless when started mid-motion).
FILTER_STARTS = ("input", "lagged")

#: The gains that take one of a few words: their choices and description.
CHOICE_GAINS: dict[str, tuple[tuple[str, ...], str]] = {
    "robust": (
        ROBUST_KINDS,
        "robust switching term s(e) of eq. (19), (38), 'sign' (the paper's sgn) or 'tanh' "
        "(boundary layer of width boundary_width)",
    ),
    "filter_start": (
        FILTER_STARTS,
        "start of the DSC filters: 'input' (Fi(0) = Fib(0), the paper's eq. 11) or 'lagged' "
        "(Fi = Fib - tau_i Fib': a controller started mid-motion commands what a running one "
        "would, docs/safety.md); DSC-BC only",
    ),
}


#: Every gain with its description (paper symbol), unit and range (``ParamSpec`` as for physics).
GAIN_SPECS: dict[str, ParamSpec] = {
    "c1": ParamSpec(
        "c1, decay rate of the link position error e1, eq. (9)", "1/s", 0.0, None, True, True
    ),
    "c2": ParamSpec(
        "c2, decay rate of the link velocity error e2, eq. (19)", "1/s", 0.0, None, True, True
    ),
    "c3": ParamSpec(
        "c3, decay rate of the motor angle error e3, eq. (28)", "1/s", 0.0, None, True, True
    ),
    "c4": ParamSpec(
        "c4, decay rate of the motor velocity error e4, eq. (38)", "1/s", 0.0, None, True, True
    ),
    "delta_q": ParamSpec(
        "delta_q, robust gain on s(e2): bound of the link-side model error, eq. (19)",
        "N m",
        0.0,
        None,
        False,
        True,
    ),
    "delta_theta": ParamSpec(
        "delta_theta, robust gain on s(e4): bound of the motor-side model error, eq. (38)",
        "N m",
        0.0,
        None,
        False,
        True,
    ),
    "boundary_width": ParamSpec(
        "width of the tanh boundary layer of the robust terms (e2, e4 are velocity errors)",
        "rad/s",
        0.0,
        None,
        True,
        False,
    ),
    "tau1": ParamSpec(
        "tau1, time constant of the filter of F1, eq. (11); DSC-BC only", "s", 0.0, None, True, True
    ),
    "tau2": ParamSpec(
        "tau2, time constant of the filter of F2, eq. (21); DSC-BC only", "s", 0.0, None, True, True
    ),
    "tau3": ParamSpec(
        "tau3, time constant of the filter of F3, eq. (31); DSC-BC only", "s", 0.0, None, True, True
    ),
}


@dataclass(frozen=True)
class BacksteppingGains:
    """Gains of the backstepping chain; units and ranges in :data:`GAIN_SPECS`.

    Per-joint gains are a list of length N or one scalar for every joint.

    Attributes
    ----------
    c1, c2, c3, c4 : float or list of float
        Error decay rates of steps 1, 3, 5, 7 (1/s), > 0.
    delta_q, delta_theta : float or list of float
        Robust gains ``dq``, ``dth`` of eq. (19) and (38) (N m), >= 0: bounds assumed on the
        link- and motor-side model errors ``|Delta e_q|``, ``|Delta e_theta|``.
    robust : str
        ``"sign"`` (the paper's ``sgn``) or ``"tanh"`` (boundary layer).
    boundary_width : float
        Width of the boundary layer (rad/s), > 0.
    """

    c1: list[float] | float = 180.0
    c2: list[float] | float = 170.0
    c3: list[float] | float = 36.0
    c4: list[float] | float = 215.0
    delta_q: list[float] | float = 0.2
    delta_theta: list[float] | float = 0.1
    robust: str = "tanh"
    boundary_width: float = 0.5

    #: The specs that validate the fields; a subclass with more gains extends it.
    specs: ClassVar[dict[str, ParamSpec]] = GAIN_SPECS

    def __post_init__(self) -> None:
        for name, (choices, _) in CHOICE_GAINS.items():
            value = getattr(self, name, None)
            if value is not None and value not in choices:
                raise ParameterError(name, value, f"one of {list(choices)}")
        for f in fields(self):
            spec = self.specs.get(f.name)
            value = getattr(self, f.name)
            if spec is None:
                continue
            if np.isscalar(value):
                check_scalar(f.name, value, spec.lo, spec.hi, lo_open=spec.lo_open)
            else:
                check_vector(f.name, value, None, spec.lo, spec.hi, lo_open=spec.lo_open)

    def per_joint(self, n: int) -> dict[str, np.ndarray]:
        """Validated per-joint gain arrays of shape (n,)."""
        out = {}
        for f in fields(self):
            spec = self.specs.get(f.name)
            if spec is None or not spec.per_joint:
                continue
            value = getattr(self, f.name)
            values = [value] * n if np.isscalar(value) else value
            out[f.name] = check_vector(f.name, values, n, spec.lo, spec.hi, lo_open=spec.lo_open)
        return out

    @classmethod
    def from_dict(cls, values: dict):
        """Build from a mapping; unknown keys raise ``ParameterError``."""
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise ParameterError(key, values[key], f"a known gain: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict:
        """Plain mapping of every field."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class DscGains(BacksteppingGains):
    """Backstepping gains plus the time constants ``tau1..tau3`` (s) of the DSC filters.

    Each ``tau_i`` must exceed the control period (checked by :class:`DscController`).
    ``filter_start`` is how the filters start (:data:`FILTER_STARTS`, :func:`start_filters`).
    """

    tau1: list[float] | float = 0.015
    tau2: list[float] | float = 0.003
    tau3: list[float] | float = 0.0017
    filter_start: str = "lagged"


# -- the formulas of the chain, shared by both controllers (they accept floats or jets) ------------
def robust_term(e, kind: str, width: float):
    """Switching term ``s(e)``: ``sgn(e)`` (eq. 19, 38 as printed) or ``tanh(e / width)``."""
    return np.sign(e) if kind == "sign" else np.tanh(e / width)


def virtual_link_velocity(ref_pos, ref_vel, q, c1):
    """``F1b = x1d' + c1 (x1d - q)`` (rad/s), eq. (9)."""
    return ref_vel + c1 * (ref_pos - q)


def virtual_motor_angle(model: SeaModel, q, qd, dF1, e2, c2, delta_q, kind: str, width: float):
    """``F2b = q + K^-1 (D (F1' + c2 e2) + C q' + G + dq s(e2))`` (rad), eq. (19)/(20)."""
    D, bias = model.link_terms(q, qd)
    v = dF1 + c2 * e2
    torque = (D @ v[..., :, None])[..., 0] + bias + delta_q * robust_term(e2, kind, width)
    return q + torque / model.K


def motor_torque(model: SeaModel, q, theta, dF3, e4, c4, delta_theta, kind: str, width: float):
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


def start_filters(model: SeaModel, g: dict[str, np.ndarray], gains, x, reference) -> np.ndarray:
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


class BacksteppingController:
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

    def __init__(self, model: SeaModel, gains: BacksteppingGains) -> None:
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


class DscController:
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

    def __init__(self, model: SeaModel, gains: DscGains, dt: float = 1e-3) -> None:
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
