"""Adaptive DSC-BC: the DSC-BC chain on model parameters estimated online (numpy only).

The paper's conclusion leaves "the adaptive DSC-BC" for future work. The derivation, the
stability argument and its assumptions are in ``docs/adaptive_dsc.md``; in short:

* **Regressor form.** The link side of eq. (3) is linear in the minimal inertial parameters
  ``p`` of the N-link chain (``docs/model.md``): the upper triangle of ``W + diag(I)`` and
  ``g w``, ``P = N (N + 1) / 2 + N`` numbers (5 for two links, 9 for three)::

      D(q) a + C(q, q') v + G(q) = Y(q, q', v, a) p                    (LinkRegressor)

* **K through the virtual control.** Row i of the virtual motor angle (19) is
  ``F2b_i = q_i + (Y_i p + dq s(e2_i)) / K_i``: linear in ``Theta_i = p / K_i``. The link side
  therefore adapts ``Theta`` (N x P, one copy of ``p / K_i`` per joint), which needs neither
  ``K^-1`` of an estimate nor a product of two estimates.
* **Motor side.** ``J theta'' + K (theta - q) = u`` is linear in ``(K_i, J_i)``; their
  estimates in (38)/(40) adapt too when ``adapt_gain_motor > 0`` (default 0: nominal K, J).
* **Composite update** (tracking error + prediction error), Lyapunov-derived, with
  least-squares gains ``P``::

      Theta^_i' = P_i (Y_i^T e2_i + kappa Psi_i^T eps_i),   (P_i^-1)' = kappa Psi_i^T Psi_i
      eps_i = H[theta_i - q_i] - Psi_i Theta^_i,   Psi = lambda (Y_m - H[Y_m]) + H[Y_b]

  ``Y = Y(q, q', q', F1' + c2 e2)`` is the regressor of the chain's own step (19); ``Psi``
  the link side filtered by ``H = lambda / (s + lambda)`` in momentum form (no ``q''``).
* **Projection** to the box where every physical parameter's nominal value is within
  ``+-adapt_bound`` of the true one.
* **Discretisation**: explicit Euler over the measured sample time, then clipping to the box;
  ``P`` by the exact rank-one update of its inverse; the identifier filters exact for inputs
  held over the sample.

The filters and the chain are :class:`~sea_controller.backstepping.DscController`'s own
(:func:`~sea_controller.backstepping.dsc_step`, evaluated on arrays): the controller hands the
chain the link terms of its estimates (:func:`estimated_link_terms`) instead of the nominal
model's. With zero
adaptation gains it is DSC-BC.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import ClassVar, NamedTuple

import numpy as np

from sea_controller.backstepping import (
    GAIN_DECLS,
    DscController,
    DscGains,
    FilterState,
)
from sea_plant import SeaModel, SeaParams
from sea_plant.model import ModelConstants, link_terms
from sea_plant.node_params import DEFAULT_SAMPLE_PERIOD_S
from sea_plant.param_table import ParamDecl

#: The gains the adaptive controller adds to DSC-BC's, as :data:`GAIN_DECLS` entries.
ADAPTIVE_GAIN_DECLS: dict[str, ParamDecl] = {
    d.name: d
    for d in (
        ParamDecl(
            "adapt_gain",
            0.1,
            "adaptation gain of the link-side estimates Theta_i = p / K_i of joint i: initial "
            "least-squares gain in units of each estimate's squared box half-width (0: DSC-BC)",
            unit="1/rad^2",
            lo=0.0,
            read_only=False,
            per_joint=True,
        ),
        ParamDecl(
            "ident_gain",
            1000.0,
            "weight of the filtered prediction error of the link and motor equations against "
            "the tracking errors e2, e4 in the updates",
            unit="1/s",
            lo=0.0,
            read_only=False,
        ),
        ParamDecl(
            "ident_bandwidth",
            50.0,
            "bandwidth lambda of the filter lambda / (s + lambda) of the prediction error",
            unit="rad/s",
            lo=0.0,
            lo_open=True,
            read_only=False,
        ),
        ParamDecl(
            "adapt_gain_motor",
            0.0,
            "adaptation gain of the motor-side estimates K_i, J_i of joint i, as adapt_gain "
            "(0: the nominal K, J in the torque law)",
            unit="1/(N m rad)",
            lo=0.0,
            read_only=False,
            per_joint=True,
        ),
        ParamDecl(
            "adapt_bound",
            0.6,
            "projection box: every nominal physical parameter within +-adapt_bound (relative, "
            "< 1) of the true one",
            unit="1",
            lo=0.0,
            hi=1.0,
            hi_open=True,
            read_only=False,
        ),
    )
}


class LinkRegressor:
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

    def parameters(self, model: SeaModel) -> np.ndarray:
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

    def constants(self, p) -> ModelConstants:
        """The model constants of the parameters ``p`` (..., P): leaves floats or arrays (...).

        ``W_ab + delta_ab I_a`` fill ``W`` (the inertias are in its diagonal), ``g w`` is
        ``gw``; ``K``, ``J`` are left empty (the link side does not use them).
        """
        leaves = p.tolist() if p.ndim == 1 else list(np.moveaxis(p, -1, 0))
        W = [[0.0] * self.n for _ in range(self.n)]
        for k, (a, b) in enumerate(zip(self._iu.tolist(), self._ju.tolist(), strict=True)):
            W[a][b] = W[b][a] = leaves[k]
        return ModelConstants(W, leaves[self.n_inertial :], [0.0] * self.n, [], [])


def estimated_link_terms(rows: list[ModelConstants], K: list, q: list, qd: list):
    """The link terms ``D^``, ``C^ q' + G^`` the adapted chain compensates (N m).

    Row i is ``K^_i`` times row i of the model of the parameters ``Theta^_i = p / K_i``
    (``rows[i]``, :meth:`LinkRegressor.constants`). So the chain's ``(D a + C q' + G) / K^``
    (eq. 19) is ``rows(Y Theta^)`` row by row: the adapted virtual motor angle, with neither
    ``K^-1`` of an estimate nor a product of two.
    """
    D, bias = [], []
    for i, c in enumerate(rows):
        D_i, bias_i = link_terms(c, q, qd)
        D.append([K[i] * d for d in D_i[i]])
        bias.append(K[i] * bias_i[i])
    return D, bias


@dataclass(frozen=True)
class AdaptiveDscGains(DscGains):
    """DSC-BC gains plus the adaptation gains and the projection bound.

    Units, ranges and defaults in :data:`ADAPTIVE_GAIN_DECLS`; tuning in ``docs/robustness.md``.

    Attributes
    ----------
    adapt_gain : float or list of float
        Link-side gain of each joint (1/rad^2), >= 0: the initial least-squares gain is
        ``adapt_gain_i`` times the squared half-width of each estimate's box. 0: DSC-BC.
    adapt_gain_motor : float or list of float
        The same for the motor-side estimates ``K_i, J_i`` (1/(N m rad)), >= 0; 0 keeps the
        nominal ``K, J`` in the torque law (38)/(40).
    ident_gain : float
        Weight ``kappa`` of the prediction errors against the tracking errors (1/s), >= 0.
    ident_bandwidth : float
        Bandwidth ``lambda`` of the identification filter ``lambda / (s + lambda)`` (rad/s).
    adapt_bound : float
        Projection box, in [0, 1): every physical parameter's nominal value is taken to be
        within ``+-adapt_bound`` of the true one.
    """

    adapt_gain: list[float] | float = ADAPTIVE_GAIN_DECLS["adapt_gain"].default
    adapt_gain_motor: list[float] | float = ADAPTIVE_GAIN_DECLS["adapt_gain_motor"].default
    ident_gain: float = ADAPTIVE_GAIN_DECLS["ident_gain"].default
    ident_bandwidth: float = ADAPTIVE_GAIN_DECLS["ident_bandwidth"].default
    adapt_bound: float = ADAPTIVE_GAIN_DECLS["adapt_bound"].default

    decls: ClassVar[dict[str, ParamDecl]] = {**GAIN_DECLS, **ADAPTIVE_GAIN_DECLS}


class Adaptation(NamedTuple):
    """The adaptation state of :class:`AdaptiveDscController` after a step (a snapshot).

    Attributes
    ----------
    theta, motor : ndarray
        Estimates ``Theta^`` (..., N, P) and ``[K^, J^]`` (..., N, 2).
    P : tuple of ndarray
        Least-squares gains (..., N, P, P) and (..., N, 2, 2).
    prior : tuple of ndarray
        The initial gains ``P`` started from (a gain change with another prior restarts ``P``).
    direction : tuple of ndarray or None
        ``Theta^'`` and ``[K^', J^']`` to apply over the time to the next step.
    excitation : tuple of ndarray or None
        Rows ``v`` of ``(P^-1)' = v^T v`` to apply with it.
    filters : dict or None
        Identification filter states (None: they start at zero at the next step).
    inputs : dict or None
        Their inputs at the last step (and the torque applied since).
    """

    theta: np.ndarray
    motor: np.ndarray
    P: tuple
    prior: tuple
    direction: tuple | None = None
    excitation: tuple | None = None
    filters: dict | None = None
    inputs: dict | None = None


class AdaptiveState(NamedTuple):
    """The state of :class:`AdaptiveDscController`: DSC-BC filters and adaptation.

    ``adaptation`` None (a state carried over from DSC-BC) starts the estimates at the
    nominal model at the next step.
    """

    filters: FilterState | None
    adaptation: Adaptation | None


class AdaptiveDscController(DscController):
    """Adaptive DSC-BC: the DSC-BC chain on projected online estimates of the model.

    Parameters
    ----------
    model : SeaModel
        The controller's nominal model: the initial estimates and the centre of the
        projection box (a batch model gives a batch of controllers).
    gains : AdaptiveDscGains
        DSC-BC gains, adaptation gains and projection bound.
    dt : float
        Nominal control period (s); every ``tau_i`` must exceed it.

    Notes
    -----
    The state is an :class:`AdaptiveState`. Estimates: ``Theta^`` (link side, ``p / K_i`` for
    each joint i) and ``K^, J^`` (motor side), see :attr:`estimates`. At each step the
    controller (1) moves the estimates by the update direction of the previous step times the
    measured time since it (explicit Euler), clips them to the box and updates the
    least-squares gains, (2) advances the identification filters, (3) runs the DSC-BC chain
    (:func:`~sea_controller.backstepping.dsc_step`) on the estimates and (4) computes the next
    update direction from the chain's errors and the prediction errors. States may carry
    leading batch dimensions (..., 4N); each batch element has its own estimates. ``start``
    starts the estimates at the nominal model and the identifier at zero.
    """

    name = "adaptive"
    #: Its chain runs on arrays of estimates that change every step: no traced step.
    traced_step = None

    def __init__(
        self, model: SeaModel, gains: AdaptiveDscGains, dt: float = DEFAULT_SAMPLE_PERIOD_S
    ) -> None:
        super().__init__(model, gains, dt)
        self.regressor = reg = LinkRegressor(model.n)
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
        #: Nominal estimates ``Theta^`` (..., N, P): where the adaptation starts.
        #: Nominal estimates ``Theta^`` (..., N, P): where the adaptation starts.
        self.theta_nominal = p_nom[..., None, :] / K[..., :, None]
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
        #: Initial least-squares gains, link side (..., N, P, P) and motor side (..., N, 2, 2).
        self.prior = (
            _diag(self._g["adapt_gain"][:, None] * half_theta**2),
            _diag(self._g["adapt_gain_motor"][:, None] * half_motor**2),
        )
        self._kappa = gains.ident_gain
        self._lam = gains.ident_bandwidth

    @property
    def estimates(self) -> np.ndarray:
        """Current estimates ``[Theta^ row by row, K^, J^]``, shape (..., N P + 2 N).

        Names and units in :attr:`estimate_names`; the nominal values before the first step.
        """
        ad = None if self.state is None else self.state.adaptation
        return _flat(*self._estimates(ad))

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

    @property
    def filter_states(self) -> np.ndarray | None:
        """DSC filter outputs ``F1, F2, F3`` of :attr:`state`, (3, ..., N), or None."""
        filters = None if self.state is None else self.state.filters
        return None if filters is None else filters.outputs

    def start(self, x, reference) -> AdaptiveState:
        """Estimates and gains nominal, identifier at zero, filters started as DSC-BC's."""
        x = np.asarray(x, dtype=float)
        adaptation = self._nominal_adaptation(x.shape[:-1])
        return AdaptiveState(self._started(x, reference, self._runner(adaptation)), adaptation)

    def continue_from(self, state) -> AdaptiveState | None:
        """``state`` of another adaptive controller (or DSC-BC's filters) for this one.

        The estimates are clipped to this controller's projection box (its ``adapt_bound`` may
        differ); the least-squares gains restart at this controller's prior if it differs from
        the one they started from (``adapt_gain``, ``adapt_gain_motor`` or ``adapt_bound``
        changed). A DSC-BC :class:`FilterState` continues the filters and starts the estimates
        at the nominal model.
        """
        if state is None or isinstance(state, FilterState):
            return None if state is None else AdaptiveState(state, None)
        ad = state.adaptation
        if ad is None:
            return state
        same_prior = all(np.array_equal(a, b) for a, b in zip(ad.prior, self.prior, strict=True))
        batch = ad.theta.shape[:-2]
        P = ad.P if same_prior else self._prior_for(batch)
        return AdaptiveState(
            state.filters,
            ad._replace(
                theta=np.clip(ad.theta, *self._theta_box),
                motor=np.clip(ad.motor, *self._motor_box),
                P=P,
                prior=self.prior,
            ),
        )

    def advance(self, state: AdaptiveState | None, t: float, x, reference):
        """Torque (N m), shape (..., N), and the next :class:`AdaptiveState` at ``t`` (s).

        ``None`` starts first (:meth:`start`); a state without adaptation (carried over from
        DSC-BC) continues its filters and starts the estimates at the nominal model.
        """
        x = np.asarray(x, dtype=float)
        if state is None:
            state = self.start(x, reference)
        ad = state.adaptation or self._nominal_adaptation(x.shape[:-1])
        last = None if state.filters is None else state.filters.t
        h = t - last if last is not None and t > last else 0.0
        theta, motor, P = ad.theta, ad.motor, ad.P
        if h > 0.0 and ad.direction is not None:
            d_theta, d_motor = ad.direction
            theta = np.clip(theta + h * d_theta, *self._theta_box)
            motor = np.clip(motor + h * d_motor, *self._motor_box)
            P = tuple(_rank_one_update(Pk, v, h) for Pk, v in zip(P, ad.excitation, strict=True))
        signals = self._identifier_inputs(x)
        ident = self._advance_identifier(ad.filters, ad.inputs, signals, h)
        ad = ad._replace(theta=theta, motor=motor, P=P, filters=ident)
        u, filters = self._advanced(state.filters, t, x, reference, self._runner(ad))
        direction, excitation = self._update_direction(x, signals, filters, ad)
        ad = ad._replace(direction=direction, excitation=excitation, inputs={**signals, "u": u})
        return u, AdaptiveState(filters, ad)

    def _prior_for(self, batch: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        n, p = self.model.n, self.regressor.n_params
        return (
            np.broadcast_to(self.prior[0], batch + (n, p, p)).copy(),
            np.broadcast_to(self.prior[1], batch + (n, 2, 2)).copy(),
        )

    def _nominal_adaptation(self, batch: tuple[int, ...]) -> Adaptation:
        """Estimates and gains at their nominal values for states of batch shape ``batch``."""
        n, p = self.model.n, self.regressor.n_params
        return Adaptation(
            theta=np.broadcast_to(self.theta_nominal, batch + (n, p)).copy(),
            motor=np.broadcast_to(self._motor_nom, batch + (n, 2)).copy(),
            P=self._prior_for(batch),
            prior=self.prior,
        )

    def _estimates(self, ad: Adaptation | None) -> tuple[np.ndarray, np.ndarray]:
        return (self.theta_nominal, self._motor_nom) if ad is None else (ad.theta, ad.motor)

    def _runner(self, ad: Adaptation) -> Callable:
        """The DSC step (as ``DscController._run``) on the estimates of ``ad``."""
        n = self.model.n
        theta, motor = self._estimates(ad)

        def run(lead, xs, r, F, Fb, h):
            th, mo = (np.broadcast_to(a, lead + a.shape[-2:]) for a in (theta, motor))
            rows = [self.regressor.constants(th[..., i, :]) for i in range(n)]
            K, J = (
                mo[..., k].tolist() if not lead else list(np.moveaxis(mo[..., k], -1, 0))
                for k in (0, 1)
            )
            terms = partial(estimated_link_terms, rows, K)
            return self._step(terms, K, J, x=xs, ref=r, F=F, Fb=Fb, h=h)

        return run

    def _identifier_inputs(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The measured signals the identification filters smooth."""
        q, qd, th, thd = self.model.split(x)
        Y_m, Y_b = self.regressor.momentum_regressor(q, qd)
        return {"Y_m": Y_m, "Y_b": Y_b, "deflection": th - q, "thd": thd}

    def _advance_identifier(self, filters, inputs, signals, h: float) -> dict[str, np.ndarray]:
        """Advance ``H = lambda / (s + lambda)`` over ``h`` (s) for every identifier signal.

        The filters start at zero, which makes the filtered equations exact for an arm that
        starts at rest (``q' = theta' = 0``). Over a sample a measured signal is held at the
        mean of its two end samples (no half-sample lag), the torque at its held value; the
        filter is then advanced exactly.
        """
        if filters is None:
            filters = {k: np.zeros_like(v) for k, v in signals.items()}
            filters["u"] = np.zeros_like(signals["thd"])
            return filters
        if h <= 0.0 or inputs is None:
            return filters
        decay = np.exp(-self._lam * h)
        out = {}
        for k, w in filters.items():
            held = inputs[k] if k == "u" else 0.5 * (inputs[k] + signals[k])
            out[k] = held + (w - held) * decay
        return out

    def _update_direction(
        self, x: np.ndarray, signals, filters: FilterState, ad: Adaptation
    ) -> tuple[tuple, tuple]:
        """``Theta^'``, ``[K^', J^']`` of the composite law and the excitation rows of ``P``.

        See ``docs/adaptive_dsc.md``.
        """
        g, lam, w, kappa = self._g, self._lam, ad.filters, self._kappa
        q, qd, th, thd = self.model.split(x)
        F, Fb = filters.outputs, filters.inputs
        # Link side: the tracking error e2 with the regressor of the chain's step (19) ...
        e2 = F[0] - qd
        Y = self.regressor.regressor(q, qd, qd, (Fb[0] - F[0]) / g["tau1"] + g["c2"] * e2)
        # ... and the prediction error of H[theta - q] = Psi Theta (momentum form, no q'').
        Psi = lam * (signals["Y_m"] - w["Y_m"]) + w["Y_b"]
        eps = w["deflection"] - np.sum(Psi * ad.theta, axis=-1)
        v_link = Y * e2[..., :, None] + kappa * Psi * eps[..., :, None]
        # Motor side: e4 with the regressor of the torque law (38) ...
        e4 = F[2] - thd
        a4 = (Fb[2] - F[2]) / g["tau3"] + g["c4"] * e4  # F3' + c4 e4
        phi = np.stack([th - q, a4], axis=-1)
        # ... and the prediction error of H[u] = K H[theta - q] + J H[theta''], in N m.
        psi = np.stack([w["deflection"], lam * (thd - w["thd"])], axis=-1)
        eps_m = w["u"] - np.sum(psi * ad.motor, axis=-1)
        weight = kappa / self._motor_nom[..., 0]  # kappa / K_nom: N m of error as rad of e4
        v_motor = phi * e4[..., None] + (weight * eps_m)[..., None] * psi
        P_link, P_motor = ad.P
        excitation = (np.sqrt(kappa) * Psi, np.sqrt(weight)[..., None] * psi)
        return (_matvec(P_link, v_link), _matvec(P_motor, v_motor)), excitation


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


def _scaled_model(model: SeaModel, error: float) -> SeaModel:
    """The model with every physical parameter but J and g scaled by ``1 + error``."""
    params = model.params
    if isinstance(params, SeaParams):
        return SeaModel(params.scaled(error))
    return SeaModel([p.scaled(error) for p in params])
