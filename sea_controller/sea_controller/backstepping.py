"""Backstepping (BC) and dynamic surface control based on backstepping (DSC-BC): the controllers.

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

The laws are written once, for any scalar type, in :mod:`sea_controller.laws`; this module
holds the gains and the controllers, which compile the laws (:mod:`sea_plant.codegen`: plain
float code for one arm, the same code on numpy arrays for a batch) and keep their state
explicit: ``start(x, reference) -> state``, ``advance(state, t, x, reference) -> (u, state)``
(a state is an immutable snapshot), ``continue_from(state)`` for a controller with other
gains, and ``reset``/``step`` for one loop, which keep it in ``state``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import partial
from typing import ClassVar, NamedTuple

import numpy as np

from sea_controller.laws import bc_torque, dsc_step, motor_angle_series, start_filters
from sea_plant import SeaModel
from sea_plant.codegen import arguments, stack
from sea_plant.model import ModelKernel, leading_shape, link_terms
from sea_plant.node_params import DEFAULT_SAMPLE_PERIOD_S
from sea_plant.param_table import ParamDecl
from sea_plant.validation import ParameterError, check_scalar, check_vector

ROBUST_KINDS = ("sign", "tanh")
#: How DSC-BC starts its filters (:func:`start_filters`): at their inputs, ``Fi(0) = Fib(0)``
#: (the paper's eq. 11), or one lag behind them (bumpless when started mid-motion).
FILTER_STARTS = ("input", "lagged")


def _positive_per_joint(name: str, default: float, what: str, unit: str) -> ParamDecl:
    """A gain > 0, one per joint: a decay rate ``c_i`` or a filter time constant ``tau_i``."""
    return ParamDecl(
        name, default, what, unit=unit, lo=0.0, lo_open=True, read_only=False, per_joint=True
    )


#: The gains table: every gain with its description (paper symbol), unit, range or choices
#: and default; changeable while a node runs. The gains classes take their fields' defaults
#: from it and validate against it; the controller nodes declare the fields of their class.
GAIN_DECLS: dict[str, ParamDecl] = {
    d.name: d
    for d in (
        _positive_per_joint(
            "c1", 180.0, "c1, decay rate of the link position error e1, eq. (9)", "1/s"
        ),
        _positive_per_joint(
            "c2", 170.0, "c2, decay rate of the link velocity error e2, eq. (19)", "1/s"
        ),
        _positive_per_joint(
            "c3", 36.0, "c3, decay rate of the motor angle error e3, eq. (28)", "1/s"
        ),
        _positive_per_joint(
            "c4", 215.0, "c4, decay rate of the motor velocity error e4, eq. (38)", "1/s"
        ),
        ParamDecl(
            "delta_q",
            0.2,
            "delta_q, robust gain on s(e2): bound of the link-side model error, eq. (19)",
            unit="N m",
            lo=0.0,
            read_only=False,
            per_joint=True,
        ),
        ParamDecl(
            "delta_theta",
            0.1,
            "delta_theta, robust gain on s(e4): bound of the motor-side model error, eq. (38)",
            unit="N m",
            lo=0.0,
            read_only=False,
            per_joint=True,
        ),
        ParamDecl(
            "robust",
            "tanh",
            "robust switching term s(e) of eq. (19), (38), 'sign' (the paper's sgn) or 'tanh' "
            "(boundary layer of width boundary_width)",
            choices=ROBUST_KINDS,
            read_only=False,
        ),
        ParamDecl(
            "boundary_width",
            0.5,
            "width of the tanh boundary layer of the robust terms (e2, e4 are velocity errors)",
            unit="rad/s",
            lo=0.0,
            lo_open=True,
            read_only=False,
        ),
        _positive_per_joint(
            "tau1", 0.015, "tau1, time constant of the filter of F1, eq. (11); DSC-BC only", "s"
        ),
        _positive_per_joint(
            "tau2", 0.003, "tau2, time constant of the filter of F2, eq. (21); DSC-BC only", "s"
        ),
        _positive_per_joint(
            "tau3", 0.0017, "tau3, time constant of the filter of F3, eq. (31); DSC-BC only", "s"
        ),
        ParamDecl(
            "filter_start",
            "lagged",
            "start of the DSC filters: 'input' (Fi(0) = Fib(0), the paper's eq. 11) or 'lagged' "
            "(Fi = Fib - tau_i Fib': a controller started mid-motion commands what a running "
            "one would, docs/safety.md); DSC-BC only",
            choices=FILTER_STARTS,
            read_only=False,
        ),
    )
}


@dataclass(frozen=True)
class BacksteppingGains:
    """Gains of the backstepping chain; units, ranges and defaults in :data:`GAIN_DECLS`.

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

    c1: list[float] | float = GAIN_DECLS["c1"].default
    c2: list[float] | float = GAIN_DECLS["c2"].default
    c3: list[float] | float = GAIN_DECLS["c3"].default
    c4: list[float] | float = GAIN_DECLS["c4"].default
    delta_q: list[float] | float = GAIN_DECLS["delta_q"].default
    delta_theta: list[float] | float = GAIN_DECLS["delta_theta"].default
    robust: str = GAIN_DECLS["robust"].default
    boundary_width: float = GAIN_DECLS["boundary_width"].default

    #: The table that validates the fields (one entry per field); a subclass with more gains
    #: extends it.
    decls: ClassVar[dict[str, ParamDecl]] = GAIN_DECLS

    def __post_init__(self) -> None:
        # A per-joint gain is one number (every joint) or a list; any other gain one number
        # or one of its choices.
        for f in fields(self):
            d = self.decls[f.name]
            value = getattr(self, f.name)
            if d.choices is not None:
                if value not in d.choices:
                    raise ParameterError(f.name, value, f"one of {list(d.choices)}")
            elif d.per_joint and not np.isscalar(value):
                check_vector(f.name, value, None, **d.bounds)
            else:
                check_scalar(f.name, value, **d.bounds)

    def per_joint(self, n: int) -> dict[str, np.ndarray]:
        """Validated per-joint gain arrays of shape (n,)."""
        out = {}
        for f in fields(self):
            d = self.decls[f.name]
            if not d.per_joint:
                continue
            value = getattr(self, f.name)
            values = [value] * n if np.isscalar(value) else value
            out[f.name] = check_vector(f.name, values, n, **d.bounds)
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

    tau1: list[float] | float = GAIN_DECLS["tau1"].default
    tau2: list[float] | float = GAIN_DECLS["tau2"].default
    tau3: list[float] | float = GAIN_DECLS["tau3"].default
    filter_start: str = GAIN_DECLS["filter_start"].default


# -- the controllers: the laws compiled, the state explicit --------------------------------------
def reference_components(reference, rows: int, n: int) -> list[float]:
    """The first ``rows`` rows of a reference (pos, vel, acc, jerk, snap), zero-padded, flat.

    Raises ValueError unless the reference has shape (R >= 2, N).
    """
    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != n or ref.shape[0] < 2:
        raise ValueError(f"reference must have shape (R >= 2, {n}), got {ref.shape}")
    flat = ref[:rows].ravel().tolist()
    return flat + [0.0] * (rows * n - len(flat))


def _gain_lists(gains: dict[str, np.ndarray]) -> dict[str, list[float]]:
    return {k: [float(v) for v in a] for k, a in gains.items()}


class _Law:
    """What every controller shares: the model, its gains and the explicit state.

    ``start(x, reference) -> state`` and ``advance(state, t, x, reference) -> (u, state)`` are
    pure: a state is an immutable snapshot that can be kept, handed to another controller of
    the same kind (:meth:`continue_from`) or restored. ``reset`` and ``step`` keep the state
    in :attr:`state` for callers that run one loop.
    """

    name: str
    #: Reference rows the law uses (position, velocity, acceleration, jerk, snap).
    reference_rows: int

    def __init__(self, model: SeaModel, gains: BacksteppingGains) -> None:
        self.model = model
        self.gains = gains
        self._g = gains.per_joint(model.n)
        self._gl = _gain_lists(self._g)
        self._batched = bool(model.batch_shape)
        #: The state after the last :meth:`reset` or :meth:`step` (None: not started).
        self.state = None

    def start(self, x, reference):
        """The state to start from at the measured state ``x`` and the reference."""
        raise NotImplementedError

    def advance(self, state, t: float, x, reference) -> tuple[np.ndarray, object]:
        """Torque (N m) and the next state, for ``state``, the state ``x`` at time ``t`` (s)."""
        raise NotImplementedError

    def continue_from(self, state):
        """``state`` of another controller of this kind (other gains), for this one to go on."""
        return state

    def reset(self, x, reference) -> None:
        """Start from the measured state ``x`` and the reference: :attr:`state` = :meth:`start`."""
        self.state = self.start(x, reference)

    def step(self, t: float, x, reference) -> np.ndarray:
        """Motor torque (N m), shape (..., N), at time ``t`` (s); advances :attr:`state`."""
        u, self.state = self.advance(self.state, t, x, reference)
        return u

    def _inputs(self, x, reference) -> tuple[tuple[int, ...], list, list[float]]:
        """Leading shape, state components and reference components of a step's inputs."""
        x = np.asarray(x, dtype=float)
        r = reference_components(reference, self.reference_rows, self.model.n)
        if x.ndim == 1 and not self._batched:  # one arm: the common case, kept cheap
            return (), x.tolist(), r
        lead = leading_shape(self.model.batch_shape, x)
        return lead, arguments(lead, x)[0], r


class BacksteppingController(_Law):
    """Conventional backstepping (BC): the chain with exact derivatives of the virtual controls.

    Parameters
    ----------
    model : SeaModel
        The controller's nominal model (its own parameters, e.g. ``SeaParams().scaled(0.2)``).
    gains : BacksteppingGains
        c1..c4 (1/s), robust gains (N m) and robust-term kind.

    Notes
    -----
    Stateless: its state is ``None``. The derivatives ``F1b'``, ``F2b'``, ``F2b''`` need the
    reference up to its 4th derivative and ``q''``, ``q'''``, which come from the nominal model
    at the measured state (:func:`motor_angle_series`). With ``robust="sign"`` the derivative
    of ``sgn`` is taken as zero (its a.e. value). The law (:func:`bc_torque`) runs compiled:
    plain float code for one arm, the same code on numpy arrays for a batch.
    """

    name = "bc"
    reference_rows = 5

    def __init__(self, model: SeaModel, gains: BacksteppingGains) -> None:
        super().__init__(model, gains)
        n, g, kind, width = model.n, self._gl, gains.robust, gains.boundary_width
        self._torque = partial(bc_torque, g=g, kind=kind, width=width)
        self._kernel = ModelKernel(
            model.constants,
            "bc_torque",
            lambda c, x, r: self._torque(c, x=x, ref=r),
            {"x": 4 * n, "r": 5 * n},
        )

    def start(self, x, reference) -> None:
        """BC has no state: ``None``."""
        return None

    def advance(self, state, t: float, x, reference) -> tuple[np.ndarray, None]:
        """Motor torque (N m), shape (..., N), for state ``x`` at time ``t`` (s), and ``None``."""
        lead, xs, r = self._inputs(x, reference)
        return stack(self._kernel.for_shape(lead)(xs, r), lead), None

    def motor_angle_derivatives(self, x, reference) -> np.ndarray:
        """``F2b, F2b', F2b''`` (rad, rad/s, rad/s^2), shape (3, ..., N), at state ``x``."""
        lead, xs, r = self._inputs(x, reference)
        series = motor_angle_series(
            self.model.constants, self._gl, self.gains.robust, self.gains.boundary_width, xs, r
        )
        return np.stack([stack([s.derivatives()[k] for s in series], lead) for k in range(3)])

    def pack(self, state) -> list:
        """The state as a flat list of scalars, for a compiled loop: ``[]``."""
        return []

    def unpack(self, values, t: float) -> None:
        """Inverse of :meth:`pack`, the last step at ``t`` (s)."""
        return None

    def traced_step(self, x: list, r: list, state: list, h) -> tuple[list, list]:
        """One step on traced values (``r`` the 5N reference rows): the torque (N) and ``[]``."""
        return self._torque(self.model.constants, x=x, ref=r), []


class FilterState(NamedTuple):
    """The state of the DSC-BC filters after a step: an immutable snapshot.

    Attributes
    ----------
    F, Fb : tuple
        Filter outputs ``F1, F2, F3`` and their inputs ``F1b, F2b, F3b`` at the last step, 3N
        components each (joint by joint): floats for one arm, arrays of shape ``shape`` for a
        batch. rad/s, rad, rad/s.
    t : float or None
        Time of the last step (s); None before the first (the filters then do not advance).
    shape : tuple of int
        Leading (batch) shape of the components, ``()`` for one arm.
    """

    F: tuple
    Fb: tuple
    t: float | None
    shape: tuple[int, ...] = ()

    @property
    def outputs(self) -> np.ndarray:
        """``F1, F2, F3`` as an array (3, ..., N)."""
        return self._array(self.F)

    @property
    def inputs(self) -> np.ndarray:
        """``F1b, F2b, F3b`` as an array (3, ..., N)."""
        return self._array(self.Fb)

    def _array(self, values) -> np.ndarray:
        n = len(values) // 3
        if not self.shape:
            return np.array(values, dtype=float).reshape(3, n)
        return np.moveaxis(stack(values, self.shape).reshape(self.shape + (3, n)), -2, 0)

    @classmethod
    def from_arrays(cls, F, Fb, t: float | None) -> FilterState:
        """A state from filter outputs and inputs of shape (3, ..., N), last stepped at ``t``."""
        F, Fb = np.broadcast_arrays(np.asarray(F, dtype=float), np.asarray(Fb, dtype=float))
        lead = F.shape[1:-1]
        return cls(*(tuple(_filter_components(a, lead)) for a in (F, Fb)), t, lead)

    def for_shape(self, lead: tuple[int, ...]) -> tuple[list, list]:
        """``F``, ``Fb`` as components of leading shape ``lead`` (broadcast if needed)."""
        if lead == self.shape:
            return self.F, self.Fb
        shape = (3,) + lead + (len(self.F) // 3,)
        return [
            _filter_components(np.broadcast_to(a, shape), lead) for a in (self.outputs, self.inputs)
        ]


def _filter_components(a: np.ndarray, lead: tuple[int, ...]) -> list:
    """Filter array (3, ..., N) -> its 3N components in ``(i, joint)`` order."""
    if not lead:
        return a.ravel().tolist()
    return list(np.ascontiguousarray(np.moveaxis(a, -1, 1)).reshape((-1,) + lead))


class DscController(_Law):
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
    The state is a :class:`FilterState`. The filters are discretised exactly for an input
    held over the sample (matched exponential, ``Fi <- Fib + (Fi - Fib) exp(-dt / tau_i)``),
    advanced at each step over the measured time ``h`` since the previous step: over a gap of
    several periods each goes on at its rate, exactly as steps on inputs that keep their
    trend (:func:`~sea_controller.laws.advance_filters`). Unlike forward Euler (unstable for
    ``h > 2 tau``) or Tustin (oscillating pole for ``h > 2 tau``) the period's step is stable
    and free of ringing for every ``tau > 0``, and it is exact for the zero-order-hold signals
    of a sampled loop. ``Fi' = (Fib - Fi) / tau_i`` is the filter's
    own derivative at the sample instant. The step (:func:`dsc_step`) runs compiled: plain
    float code for one arm, the same code on numpy arrays for a batch.
    """

    name = "dsc"
    reference_rows = 2

    def __init__(
        self, model: SeaModel, gains: DscGains, dt: float = DEFAULT_SAMPLE_PERIOD_S
    ) -> None:
        super().__init__(model, gains)
        self.dt = check_scalar("control_period", dt, 0.0, None, lo_open=True)
        for name in ("tau1", "tau2", "tau3"):
            if np.any(self._g[name] <= self.dt):
                raise ParameterError(
                    name, gains.to_dict()[name], f"({self.dt:g}, inf) s: > control period"
                )
        n, c = model.n, model.constants
        self._step = partial(
            dsc_step, g=self._gl, kind=gains.robust, width=gains.boundary_width, period=self.dt
        )

        def hold(c, x, r, F):
            return self._step(partial(link_terms, c), c.K, c.J, x=x, ref=r, F=F)

        def advance(c, x, r, F, B, h):
            return self._step(partial(link_terms, c), c.K, c.J, x=x, ref=r, F=F, Fb=B, h=h)

        x, r, f = 4 * n, 2 * n, 3 * n
        self._hold = ModelKernel(c, "dsc_hold", hold, {"x": x, "r": r, "F": f})
        self._advance = ModelKernel(
            c, "dsc_advance", advance, {"x": x, "r": r, "F": f, "B": f, "h": None}
        )
        # The start runs once per start: evaluated directly (a compile would cost 1-10 ms).
        self._start = partial(
            start_filters,
            partial(link_terms, c),
            c.K,
            self._gl,
            gains.robust,
            gains.boundary_width,
            gains.filter_start == "lagged",
            self.dt,
        )

    @property
    def filter_states(self) -> np.ndarray | None:
        """Filter outputs ``F1, F2, F3`` (rad/s, rad, rad/s) of :attr:`state`, (3, ..., N)."""
        return None if self.state is None else self.state.outputs

    def continue_from(self, state) -> FilterState | None:
        """``state`` of another DSC-BC controller for this one; of an adaptive one, its filters."""
        return getattr(state, "filters", state)

    def start(self, x, reference) -> FilterState:
        """The filters started (``filter_start``, :func:`start_filters`) and their inputs."""
        return self._started(x, reference, self._run)

    def advance(self, state: FilterState | None, t: float, x, reference):
        """Torque (N m), shape (..., N), and the next :class:`FilterState` at time ``t`` (s).

        ``None`` starts the filters first (:meth:`start`). The filters advance over
        ``h = t - state.t`` when it is positive; a repeated or earlier time holds them.
        """
        return self._advanced(state, t, x, reference, self._run)

    def _started(self, x, reference, run: Callable) -> FilterState:
        """:meth:`start` with the chain evaluated by ``run`` (as :meth:`_run`)."""
        lead, xs, r = self._inputs(x, reference)
        r5 = reference_components(reference, 5, self.model.n)
        try:
            F = self._start(xs, r5)
        except (ValueError, OverflowError, ZeroDivisionError):
            # math raises on a diverged state (cos(inf), 1/0): numpy's NaN and inf instead,
            # as the compiled code gives (sea_plant.codegen)
            with np.errstate(all="ignore"):
                F = self._start([np.float64(v) for v in xs], r5)
        return self._state(lead, run(lead, xs, r, F, None, None), None)

    def _advanced(self, state: FilterState | None, t: float, x, reference, run: Callable):
        """:meth:`advance` with the chain evaluated by ``run`` (as :meth:`_run`)."""
        if state is None:
            state = self._started(x, reference, run)
        lead, xs, r = self._inputs(x, reference)
        F, Fb = (state.F, state.Fb) if lead == state.shape else state.for_shape(lead)
        last = state.t
        if last is None:
            out, t_next = run(lead, xs, r, F, None, None), t
        else:
            h = float(t - last) if t > last else None
            out, t_next = run(lead, xs, r, F, Fb, h), max(t, last)
        return stack(out[: self.model.n], lead), self._state(lead, out, t_next)

    def _run(self, lead, xs, r, F, Fb, h) -> list:
        """:func:`dsc_step` compiled for ``lead``: torque, filter outputs and inputs (7N).

        ``r`` holds the 2N reference components; ``h`` None holds the filters.
        """
        if h is None:
            return self._hold.for_shape(lead)(xs, r, F)
        return self._advance.for_shape(lead)(xs, r, F, Fb, h)

    def _state(self, lead, out: list, t: float | None) -> FilterState:
        n = self.model.n
        return FilterState(tuple(out[n : 4 * n]), tuple(out[4 * n :]), t, lead)

    def pack(self, state: FilterState) -> list:
        """One arm's state as a flat list of scalars (``F`` then ``Fb``), for a compiled loop."""
        return list(state.F) + list(state.Fb)

    def unpack(self, values, t: float) -> FilterState:
        """Inverse of :meth:`pack`, the last step at ``t`` (s)."""
        f = 3 * self.model.n
        return FilterState(tuple(values[:f]), tuple(values[f:]), t, ())

    def traced_step(self, x: list, r: list, state: list, h) -> tuple[list, list]:
        """One step after the first (filters advanced over ``h``), on traced values.

        ``x`` the state (4N), ``r`` the reference rows (2N), ``state`` as :meth:`pack`;
        returns the torque (N) and the new state.
        """
        n, c = self.model.n, self.model.constants
        f = 3 * n
        out = self._step(
            partial(link_terms, c), c.K, c.J, x=x, ref=r, F=state[:f], Fb=state[f:], h=h
        )
        return out[:n], out[n:]
