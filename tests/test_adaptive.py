"""Adaptive DSC-BC: regressor, reduction to DSC-BC, projection, identification, closed loop."""

from __future__ import annotations

import numpy as np
import pytest
from arms import THREE_LINK
from oracle import OracleAdaptive, OracleModel

from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import simulate
from sea_controller import CONTROLLERS, make_controller
from sea_controller.adaptive import (
    ADAPTIVE_GAIN_DECLS,
    AdaptiveDscController,
    AdaptiveDscGains,
    LinkRegressor,
)
from sea_controller.backstepping import DscController, DscGains
from sea_plant import ParameterError, SeaModel, SeaParams, ZohIntegrator
from sea_plant.codegen import arguments, stack, stack_matrix
from sea_plant.model import link_terms
from sea_trajectory import make_profile

ONE_LINK = SeaParams(
    link_mass=[1.5],
    link_length=[0.3],
    link_com=[0.15],
    link_inertia=[0.004],
    spring_stiffness=[30.0],
    motor_inertia=[0.01],
)
ARMS = [ONE_LINK, SeaParams(), THREE_LINK]
ARM_IDS = ["one_link", "two_link", "three_link"]


def random_arm(rng: np.random.Generator, n: int) -> SeaParams:
    """A plausible random N-link arm (every physical parameter positive)."""
    length = rng.uniform(0.15, 0.4, n)
    return SeaParams(
        link_mass=rng.uniform(0.5, 3.0, n).tolist(),
        link_length=length.tolist(),
        link_com=(length * rng.uniform(0.2, 0.9, n)).tolist(),
        link_inertia=rng.uniform(0.0, 0.02, n).tolist(),
        spring_stiffness=rng.uniform(10.0, 80.0, n).tolist(),
        motor_inertia=rng.uniform(0.005, 0.03, n).tolist(),
    )


@pytest.mark.parametrize("n", [1, 2, 3])
def test_regressor_equals_the_model(n, rng):
    """Y(q, q', v, a) p = D a + C v + G, Y_m p = D q', Y_b p = G - C^T q' (random arms, states)."""
    for _ in range(3):
        model = SeaModel(random_arm(rng, n))
        reg = LinkRegressor(n)
        p = reg.parameters(model)
        assert p.shape == (reg.n_params,) == (n * (n + 1) // 2 + n,)
        q, qd, v, a = rng.normal(scale=2.0, size=(4, 6, n))  # a batch of 6 states
        D, C = model.mass_matrix(q), model.coriolis_matrix(q, qd)
        expected = (D @ a[..., None])[..., 0] + (C @ v[..., None])[..., 0] + model.gravity(q)
        np.testing.assert_allclose(reg.regressor(q, qd, v, a) @ p, expected, atol=1e-12)
        Y_m, Y_b = reg.momentum_regressor(q, qd)
        np.testing.assert_allclose(Y_m @ p, (D @ qd[..., None])[..., 0], atol=1e-12)
        coriolis_t = (np.swapaxes(C, -1, -2) @ qd[..., None])[..., 0]
        np.testing.assert_allclose(Y_b @ p, model.gravity(q) - coriolis_t, atol=1e-12)
        D_p, bias_p = link_terms(reg.constants(p), *arguments(q.shape[:-1], q, qd))
        np.testing.assert_allclose(stack_matrix(D_p, q.shape[:-1]), D, atol=1e-12)
        bias = (C @ qd[..., None])[..., 0] + model.gravity(q)
        np.testing.assert_allclose(stack(bias_p, q.shape[:-1]), bias, atol=1e-12)


def test_regressor_parameters_of_the_paper_arm():
    """For two links p = [m1 lc1^2 + m2 l1^2, m2 l1 lc2, m2 lc2^2, g (m1 lc1 + m2 l1), g m2 lc2]."""
    m1, m2, l1, lc1, lc2, g = 2.35, 1.53, 0.25, 0.125, 0.125, 9.81
    expected = [m1 * lc1**2 + m2 * l1**2, m2 * l1 * lc2, m2 * lc2**2, g * (m1 * lc1 + m2 * l1)]
    reg = LinkRegressor(2)
    np.testing.assert_allclose(
        reg.parameters(SeaModel(SeaParams())), [*expected, g * m2 * lc2], rtol=1e-14
    )
    assert reg.names == ["W11+I1", "W12", "W22+I2", "gw1", "gw2"]


def drive(plant: SeaModel, controllers, profile, x0, steps: int, dt: float = 1e-3):
    """Run ``plant`` under the first controller, stepping all of them on the same states."""
    integ = ZohIntegrator(plant.dynamics, dt)
    x = x0
    for c in controllers:
        c.reset(x, profile.sample(0.0))
    for k in range(steps):
        t = k * dt
        ref = profile.sample(t)
        torques = [c.step(t, x, ref) for c in controllers]
        yield t, x, torques
        x = integ.step(x, torques[0])


@pytest.mark.parametrize("params", ARMS, ids=ARM_IDS)
def test_zero_adaptation_gain_is_dsc(params):
    """With adapt_gain = adapt_gain_motor = 0 the adaptive controller is DSC-BC, step by step.

    The identifier still runs (ident_gain > 0) but a zero least-squares gain never moves an
    estimate; the only difference left is rounding (the regressor vs SeaModel).
    """
    plant = SeaModel(params)
    nominal = params.scaled(0.2)
    dsc = DscController(SeaModel(nominal), DscGains())
    adaptive = make_controller("adaptive", nominal, {"adapt_gain": 0.0, "ident_gain": 5e3})
    q0 = np.linspace(0.3, -0.2, plant.n)
    profile = make_profile("quintic", q0, q0 + 0.8, duration=0.5)
    nominal_estimates = adaptive.estimates
    for _, _, (u_dsc, u_adaptive) in drive(
        plant, [dsc, adaptive], profile, plant.held_state(q0), 600
    ):
        np.testing.assert_allclose(u_adaptive, u_dsc, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(adaptive.estimates, nominal_estimates)


def test_estimates_stay_in_the_projection_box():
    """A box that excludes the true model (+30 % error, bound 5 %): estimates end on its faces.

    At every step each estimate is inside [lo, hi]; at the end some sit on a face, so the
    projection was exercised (the truth, outside the box, pulls them there). The initial
    least-squares gain scales with the box's width squared, so a 5 % box needs a larger
    adapt_gain (and the motor side on) to reach its faces within the run.
    """
    plant = SeaModel(SeaParams())
    ctrl = make_controller(
        "adaptive",
        SeaParams().scaled(0.3),
        {"adapt_bound": 0.05, "adapt_gain": 100.0, "adapt_gain_motor": 1.0},
    )
    lo, hi = ctrl.estimate_bounds
    assert np.all(lo <= ctrl.estimates) and np.all(ctrl.estimates <= hi)
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    for _, _, _ in drive(plant, [ctrl], profile, plant.held_state([0.0, 0.0]), 1500):
        est = ctrl.estimates
        assert np.all(est >= lo) and np.all(est <= hi)
    on_face = np.isclose(ctrl.estimates, lo, rtol=1e-12) | np.isclose(
        ctrl.estimates, hi, rtol=1e-12
    )
    assert on_face.any()


def test_projection_box_contains_the_truth_within_the_bound():
    """The box is "every nominal parameter within +-adapt_bound of the true one".

    A true arm whose nominal model is off by +-50 % in every parameter lies inside the box of
    bound 0.6 and outside the box of bound 0.3.
    """
    true = SeaModel(SeaParams())
    p = LinkRegressor(2).parameters(true)
    truth = np.concatenate([(p[None, :] / true.K[:, None]).ravel(), true.K, true.J])
    for error in (0.5, -0.5):
        nominal = SeaParams().scaled(error)
        for bound, inside in ((0.6, True), (0.3, False)):
            ctrl = make_controller("adaptive", nominal, {"adapt_bound": bound})
            lo, hi = ctrl.estimate_bounds
            within = (lo <= truth * (1 + 1e-12)) & (truth <= hi * (1 + 1e-12))
            # J is exact in SeaParams.scaled, so it is always inside; the rest decides.
            assert within[:-2].all() == inside


def test_prediction_error_vanishes_at_the_true_parameters():
    """The filtered link and motor equations the identifier regresses hold for the true model.

    Along a closed-loop run that starts at rest, the prediction errors evaluated at the true
    Theta, K, J stay at the discretisation level (1e-4 of the signals), while those of the
    controller's nominal (+30 %) model do not: the derivation's H[theta - q] = Psi Theta and
    H[u] = K H[theta - q] + J H[theta''].
    """
    plant = SeaModel(SeaParams())
    # The paper's filter start: no torque step at t = 0 (the lagged one steps by a few N m,
    # whose held-torque discretisation alone is 1e-4 of the signals).
    ctrl = make_controller(
        "adaptive", SeaParams().scaled(0.3), {"adapt_gain": 0.0, "filter_start": "input"}
    )
    p = ctrl.regressor.parameters(plant)
    theta_true = p[None, :] / plant.K[:, None]
    motor_true = np.stack([plant.K, plant.J], axis=-1)
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    worst_true, worst_nominal, worst_motor, scale, scale_u = 0.0, 0.0, 0.0, 0.0, 0.0
    for _, x, _ in drive(plant, [ctrl], profile, plant.held_state([0.0, 0.0]), 2500):
        w = ctrl.state.adaptation.filters  # the identifier's filter states after this step
        s = ctrl._identifier_inputs(x)
        Psi = ctrl.gains.ident_bandwidth * (s["Y_m"] - w["Y_m"]) + w["Y_b"]
        worst_true = max(worst_true, np.abs(w["deflection"] - np.sum(Psi * theta_true, -1)).max())
        worst_nominal = max(
            worst_nominal, np.abs(w["deflection"] - np.sum(Psi * ctrl.theta_nominal, -1)).max()
        )
        psi = np.stack(
            [w["deflection"], ctrl.gains.ident_bandwidth * (s["thd"] - w["thd"])], axis=-1
        )
        worst_motor = max(worst_motor, np.abs(w["u"] - np.sum(psi * motor_true, axis=-1)).max())
        scale = max(scale, np.abs(w["deflection"]).max())
        scale_u = max(scale_u, np.abs(w["u"]).max())
    assert worst_true < 1e-4 * scale
    assert worst_motor < 1e-4 * scale_u
    assert worst_nominal > 0.1 * scale


def test_least_squares_gain_never_increases(rng):
    """(P^-1)' = kappa Psi^T Psi >= 0: along a run P stays symmetric PSD and never grows."""
    plant = SeaModel(SeaParams())
    ctrl = make_controller("adaptive", SeaParams().scaled(-0.3), {"adapt_gain_motor": 1e-3})
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    previous = None
    for k, _ in enumerate(drive(plant, [ctrl], profile, plant.held_state([0.0, 0.0]), 800)):
        current = ctrl.state.adaptation.P
        for P in current:
            np.testing.assert_allclose(P, np.swapaxes(P, -1, -2), rtol=1e-9, atol=1e-18)
            scale = np.abs(P).max()
            assert np.linalg.eigvalsh(P).min() >= -1e-9 * scale
        if previous is not None and k % 20 == 0:
            for P_old, P_new in zip(previous, current, strict=True):
                drop = np.linalg.eigvalsh(P_old - P_new)
                assert drop.min() >= -1e-9 * np.abs(P_old).max()
        previous = current


def test_holding_with_a_wrong_model_dsc_error_and_its_removal():
    """One link held still, nominal model 40 % off, robust terms off.

    DSC-BC settles at the steady error its chain predicts: with ``e2 = c1 e1``, ``e4 = c3 e3``
    at rest, the motor side leaves ``e3 = (K - K^) (theta - q) / (J^ c3 c4)`` and the link side
    ``e1 = (K^ (G / K + e3) - G^) / (c1 c2 D^)``. The adaptive controller, with the motor side
    on, identifies the gravity term (the only one a still arm excites) and K, and drives the
    steady error below a tenth of DSC-BC's; the inertia term, not excited, stays near its
    nominal value (no persistency of excitation, no convergence).
    """
    true, nominal = ONE_LINK, ONE_LINK.scaled(0.4)
    plant, nom = SeaModel(true), SeaModel(nominal)
    q0 = [0.5]
    profile = make_profile("quintic", q0, q0, duration=1.0)
    gains = {"delta_q": 0.0, "delta_theta": 0.0}
    dsc = simulate(
        plant, make_controller("dsc", nominal, gains), profile, 3.0, plant.held_state(q0)
    )
    g = DscGains()
    q = dsc.q[-1]
    deflection = plant.gravity(q) / plant.K
    e3 = (plant.K - nom.K) * deflection / (nom.J * g.c3 * g.c4)
    d = nom.mass_matrix(q)[0, 0]
    e1 = (nom.K * (deflection + e3) - nom.gravity(q)) / (g.c1 * g.c2 * d)
    np.testing.assert_allclose(dsc.error[-1], e1, rtol=1e-6)

    ctrl = make_controller("adaptive", nominal, {**gains, "adapt_gain_motor": 1e-2})
    start = ctrl.estimates
    adaptive = simulate(plant, ctrl, profile, 3.0, plant.held_state(q0))
    assert abs(adaptive.error[-1, 0]) < 0.1 * abs(e1[0])
    p = ctrl.regressor.parameters(plant)
    truth = np.concatenate([p / plant.K, plant.K, plant.J])
    ratio = ctrl.estimates / truth
    assert abs(ratio[1] - 1.0) < 0.01  # g w1 / K1: excited by the held pose
    assert abs(ratio[2] - 1.0) < 0.1  # K1, from the spring torque
    np.testing.assert_allclose(ctrl.estimates[0], start[0], rtol=0.05)  # (W11+I1)/K1: not excited


def paper_run(kind: str, error: float, duration: float = 6.0, **gains):
    """The paper's 2-1-2 run with the nominal model scaled by 1 + error; the result or None."""
    plant = SeaModel(SeaParams())
    ctrl = make_controller(kind, SeaParams().scaled(error), gains)
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    with np.errstate(all="ignore"):
        try:
            result = simulate(plant, ctrl, profile, duration, plant.held_state([0.0, 0.0]))
        except (ValueError, OverflowError):  # a diverging run can overflow the integrator
            return None
    return result if np.all(np.isfinite(result.error)) else None


def test_fifty_percent_error_adaptive_stays_bounded_where_dsc_does_not():
    """+50 % model error on the paper's run: DSC-BC with the paper's gains diverges (the
    nominal D/K is 2.25 times the true one, and so is its link-velocity loop gain); the
    adaptive controller with the same gains stays below the 0.05 rad of a failed run.
    """
    dsc = paper_run("dsc", 0.5)
    assert dsc is None or np.abs(dsc.error).max() > 0.05
    adaptive = paper_run("adaptive", 0.5)
    assert adaptive is not None
    assert np.abs(adaptive.error).max() < 0.05


def test_minus_fifty_percent_error_adaptation_lowers_the_error_as_it_learns():
    """-50 % error, where DSC-BC is stable: the adaptive controller's error is lower on every
    joint in rms and, once the estimates have moved (second half of the run), at its peak."""
    dsc, adaptive = paper_run("dsc", -0.5), paper_run("adaptive", -0.5)
    rms = [run_metrics(r.error, r.u)["rms_error"] for r in (dsc, adaptive)]
    assert np.all(np.asarray(rms[1]) < np.asarray(rms[0]))
    half = dsc.t >= 3.0
    late = [np.abs(r.error[half]).max(axis=0) for r in (dsc, adaptive)]
    assert np.all(late[1] < late[0])


def test_batch_equals_single_controllers(rng):
    """One adaptive controller over M nominal models (and M states) equals M controllers."""
    errors = (-0.3, 0.1, 0.4)
    nominal = [SeaParams().scaled(e) for e in errors]
    gains = {"adapt_gain_motor": 1e-3}
    batch = make_controller("adaptive", nominal, gains)
    singles = [make_controller("adaptive", p, gains) for p in nominal]
    shared = make_controller("adaptive", SeaParams().scaled(0.2), gains)  # one model, M states
    shared_singles = [make_controller("adaptive", SeaParams().scaled(0.2), gains) for _ in errors]
    plant = SeaModel(SeaParams())
    x0 = np.stack([plant.held_state([0.1, -0.2]) for _ in errors])
    profile = make_profile("quintic", [0.1, -0.2], [1.0, 0.5], duration=1.0)
    for c in (batch, shared, *singles, *shared_singles):
        c.reset(x0 if c in (batch, shared) else x0[0], profile.sample(0.0))
    x = x0 + rng.normal(scale=1e-3, size=x0.shape)
    for k in range(60):
        t = k * 1e-3
        ref = profile.sample(t)
        x = x + rng.normal(scale=1e-4, size=x.shape)  # states that excite every estimate
        for many, group in ((batch, singles), (shared, shared_singles)):
            u = many.step(t, x, ref)
            assert u.shape == (len(errors), 2)
            for i, c in enumerate(group):
                np.testing.assert_allclose(u[i], c.step(t, x[i], ref), rtol=1e-10, atol=1e-10)
    assert batch.estimates.shape == (len(errors), 2 * 5 + 4)
    for i, c in enumerate(singles):
        np.testing.assert_allclose(batch.estimates[i], c.estimates, rtol=1e-10)
    assert not np.allclose(batch.estimates, make_controller("adaptive", nominal, gains).estimates)


def test_carried_filter_states_continue_and_estimates_restart():
    """A controller handed another's DSC filter states (as a node's gain change does) continues
    the filters and starts its estimates at the nominal model: it then equals a DSC-BC
    controller handed the same states, and differs from a fresh start."""
    plant = SeaModel(SeaParams())
    nominal = SeaParams().scaled(0.2)
    running = make_controller("adaptive", nominal, {})
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    *_, (t, x, _) = drive(plant, [running], profile, plant.held_state([0.0, 0.0]), 400)
    t_next = t + 1e-3
    ref = profile.sample(t_next)
    handed = make_controller("adaptive", nominal, {"adapt_gain": 0.05})
    dsc = DscController(SeaModel(nominal), DscGains())
    for c in (handed, dsc):
        c.state = c.continue_from(running.state.filters)
    u = handed.step(t_next, x, ref)
    np.testing.assert_allclose(u, dsc.step(t_next, x, ref), rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(
        handed.estimates, make_controller("adaptive", nominal, {}).estimates
    )
    fresh = make_controller("adaptive", nominal, {"adapt_gain": 0.05})
    assert not np.allclose(fresh.step(t_next, x, ref), u)


def test_registry_gains_and_estimate_names():
    assert CONTROLLERS["adaptive"] == (AdaptiveDscController, AdaptiveDscGains)
    ctrl = make_controller("adaptive", THREE_LINK, {})
    assert isinstance(ctrl, AdaptiveDscController)
    n, p = 3, 9
    assert ctrl.estimates.shape == (n * p + 2 * n,)
    assert len(ctrl.estimate_names) == ctrl.estimates.size
    assert ctrl.estimate_names[0] == "W11+I1/K1" and ctrl.estimate_names[-1] == "J3"
    lo, hi = ctrl.estimate_bounds
    assert np.all(lo <= ctrl.estimates) and np.all(ctrl.estimates <= hi)
    # Every gain of the class (choices included) has a declaration, so that a node can
    # declare it.
    names = set(AdaptiveDscGains().to_dict())
    assert names <= set(AdaptiveDscGains.decls)
    assert set(ADAPTIVE_GAIN_DECLS) <= names


@pytest.mark.parametrize(
    ("gain", "value"),
    [
        ("adapt_gain", -0.1),
        ("adapt_gain_motor", -1.0),
        ("ident_gain", -1.0),
        ("ident_bandwidth", 0.0),
        ("adapt_bound", 1.0),
        ("adapt_bound", -0.1),
    ],
)
def test_invalid_adaptive_gains_are_refused(gain, value):
    with pytest.raises(ParameterError, match=gain):
        make_controller("adaptive", SeaParams(), {gain: value})


def test_adaptive_gain_per_joint_list_and_unknown_gain():
    make_controller("adaptive", SeaParams(), {"adapt_gain": [0.1, 0.2]})
    with pytest.raises(ParameterError, match="adapt_gain"):
        make_controller("adaptive", SeaParams(), {"adapt_gain": [0.1, 0.2, 0.3]})
    with pytest.raises(ParameterError, match="adapt_rate"):
        make_controller("adaptive", SeaParams(), {"adapt_rate": 1.0})


def test_adaptive_state_is_a_snapshot():
    """A state from a run steps the same twice and after the controller went on (restored)."""
    plant = SeaModel(SeaParams())
    ctrl = make_controller("adaptive", SeaParams().scaled(0.2), {"adapt_gain_motor": 1e-3})
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    *_, (t, x, _) = drive(plant, [ctrl], profile, plant.held_state([0.0, 0.0]), 60)
    state, t_next, ref = ctrl.state, t + 1e-3, profile.sample(t + 1e-3)
    u, after = ctrl.advance(state, t_next, x, ref)
    again, _ = ctrl.advance(state, t_next, x, ref)
    np.testing.assert_array_equal(again, u)
    for k in range(5):  # the controller goes on; the snapshot does not move
        ctrl.step(t_next + k * 1e-3, x + 1e-3, ref)
    ctrl.state = state
    np.testing.assert_array_equal(ctrl.step(t_next, x, ref), u)
    np.testing.assert_array_equal(ctrl.state.adaptation.theta, after.adaptation.theta)
    assert not np.array_equal(after.adaptation.theta, state.adaptation.theta)  # it adapted


@pytest.mark.parametrize("params", ARMS, ids=ARM_IDS)
@pytest.mark.parametrize("batch", [False, True], ids=["one", "batch"])
def test_adaptive_equals_the_numpy_oracle(params, batch):
    """Along a closed loop (motor side adapting too) the torques and estimates equal the
    oracle's (tests/oracle.py), for one nominal model and a batch of three."""
    plant = SeaModel(params)
    gains = {"adapt_gain_motor": 1e-3, "filter_start": "lagged"}
    nominal = [params.scaled(e) for e in (0.2, -0.3, 0.1)] if batch else params.scaled(0.2)
    ctrl = make_controller("adaptive", nominal, gains)
    oracle = OracleAdaptive(OracleModel(nominal), AdaptiveDscGains.from_dict(gains), 1e-3)
    q0 = np.linspace(0.3, -0.2, plant.n)
    profile = make_profile("nonic", q0, q0 + 0.8, duration=0.3)
    x0 = np.broadcast_to(plant.held_state(q0), (3, 4 * plant.n)) if batch else plant.held_state(q0)
    for t, _, (u, u_oracle) in drive(plant, [ctrl, oracle], profile, x0, 300):
        scale = 1.0 + np.abs(u_oracle).max()
        np.testing.assert_allclose(u, u_oracle, rtol=0, atol=1e-9 * scale, err_msg=f"t = {t}")
    np.testing.assert_allclose(ctrl.estimates, oracle.estimates, rtol=1e-9, atol=1e-12)
