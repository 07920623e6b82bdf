"""BC and DSC-BC: exact derivatives, filters, equilibrium and closed-loop tracking."""

from __future__ import annotations

import numpy as np
import pytest
from arms import THREE_LINK
from scipy.integrate import solve_ivp

from sea_bringup_scripts.config import build_experiment, config_dir, load_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import simulate
from sea_controller import make_controller
from sea_controller.backstepping import BacksteppingController, BacksteppingGains, DscGains
from sea_controller.laws import advance_filters, filter_lag
from sea_controller.taylor import Series
from sea_plant import ParameterError, SeaModel, SeaParams, ZohIntegrator
from sea_plant.codegen import cos, sin, tanh
from sea_plant.model import solve_spd
from sea_trajectory import make_profile

#: The DSC-BC gains a restart is checked on: paper.yaml's (sea tune's, c4 = 914.9) and the
#: earlier hand-tuned ones (the defaults of DscGains, c4 = 215).
RESTART_GAINS = {"paper": {}, "hand-tuned": DscGains(filter_start="input").to_dict()}


def central_derivatives(f, t: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives of f at t by 8th-order central differences."""
    c1 = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    c2 = np.array([-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560])
    values = np.array([f(t + k * h) for k in range(-4, 5)])
    return np.tensordot(c1, values, 1) / h, np.tensordot(c2, values, 1) / h**2


@pytest.mark.parametrize("params", [SeaParams(), THREE_LINK], ids=["two_link", "three_link"])
@pytest.mark.parametrize("robust", ["tanh", "sign"])
def test_bc_derivatives_match_finite_differences_along_a_trajectory(params, robust):
    """F2b' and F2b'' (Taylor mode) equal 8th-order finite differences of F2b(t).

    The plant is the controller's nominal model driven by a smooth torque, integrated to
    1e-12, so the finite differences of F2b along it are accurate to about 1e-7.
    """
    model = SeaModel(params)
    n = model.n
    gains = BacksteppingGains(
        c1=20.0, c2=15.0, c3=10.0, c4=30.0, delta_q=0.3, robust=robust, boundary_width=0.5
    )
    bc = BacksteppingController(model, gains)
    q0 = np.linspace(0.2, -0.3, n)
    x0 = model.held_state(q0)
    hold = model.gravity(q0)

    def torque(t):
        return hold + 0.5 * np.sin(3.0 * t + np.arange(n))

    sol = solve_ivp(
        lambda t, x: model.dynamics(x, torque(t)),
        (0.0, 1.2),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )
    profile = make_profile("nonic", q0, q0 + 1.0, duration=1.5)

    def f2b(t):
        return bc.motor_angle_derivatives(sol.sol(t), profile.sample(t))[0]

    for t in (0.3, 0.6, 0.9):
        d1, d2 = central_derivatives(f2b, t, 2e-3)
        jet = bc.motor_angle_derivatives(sol.sol(t), profile.sample(t))
        scale = 1.0 + np.abs(jet[2]).max()
        np.testing.assert_allclose(jet[1], d1, atol=1e-6 * scale)
        np.testing.assert_allclose(jet[2], d2, atol=1e-5 * scale)


def test_series_elementary_functions_match_finite_differences(rng):
    """Taylor coefficients of sin, cos, tanh, products and solve against finite differences."""
    c = rng.normal(size=(3, 2, 2))
    A0 = np.eye(2) * 3 + rng.normal(size=(2, 2)) * 0.3

    def path(t):
        return c[0] + c[1] * t + c[2] * t**2

    def f(x):  # x: 2 x 2 nested lists of floats or series
        A = [[A0[i, j] + sin(x[i][j]) for j in range(2)] for i in range(2)]
        return solve_spd(A, [tanh(x[i][0]) * cos(x[i][0]) for i in range(2)])

    def on_floats(x):
        return np.array(f(x.tolist()))

    series = f([[Series(c[:, i, j].tolist()) for j in range(2)] for i in range(2)])
    jet = np.array([s.derivatives() for s in series]).T
    d1, d2 = central_derivatives(lambda t: on_floats(path(t)), 0.0, 1e-2)
    np.testing.assert_allclose(jet[0], on_floats(c[0]), atol=1e-14)
    np.testing.assert_allclose(jet[1], d1, atol=1e-9)
    np.testing.assert_allclose(jet[2], d2, atol=1e-8)


@pytest.mark.parametrize("kind", ["bc", "dsc"])
@pytest.mark.parametrize("params", [SeaParams(), THREE_LINK], ids=["two_link", "three_link"])
def test_held_arm_stays_held(kind, params):
    """At rest on the held state with a constant reference, u = G(q0) exactly (no bump)."""
    model = SeaModel(params)
    q0 = np.linspace(0.4, -0.2, model.n)
    ctrl = make_controller(kind, params, {}, 1e-3)
    x0 = model.held_state(q0)
    ref = np.stack([q0, np.zeros(model.n)])
    ctrl.reset(x0, ref)
    for k in range(5):
        np.testing.assert_allclose(ctrl.step(k * 1e-3, x0, ref), model.gravity(q0), atol=1e-9)


def test_dsc_filters_start_at_their_inputs_and_decay_exactly():
    model = SeaModel(SeaParams())
    gains = DscGains(tau1=0.01, tau2=0.004, tau3=0.002, filter_start="input")
    ctrl = make_controller("dsc", SeaParams(), gains.to_dict(), 1e-3)
    x = model.held_state([0.1, 0.2])
    ref = np.array([[0.3, 0.1], [0.5, -0.2]])
    ctrl.reset(x, ref)
    F0 = ctrl.filter_states
    np.testing.assert_allclose(F0, ctrl.state.inputs)  # F_i(0) = F_i_bar(0), eq. (11)
    ctrl.step(0.0, x, ref)
    Fb = ctrl.state.inputs
    x2 = x + 0.01
    ctrl.step(0.0025, x2, ref)  # advances the filters over 2.5 ms with the held inputs
    tau = np.array([[0.01], [0.004], [0.002]])
    expected = Fb + (F0 - Fb) * np.exp(-0.0025 / tau)
    # The filter state after the advance is what the chain at x2 used (reconstructed).
    np.testing.assert_allclose(ctrl.state.outputs, expected, atol=1e-12)


def restart_steps(
    restart_s: float, filter_start: str, gains: dict | None = None
) -> tuple[float, float, float]:
    """The paper's DSC-BC run (paper.yaml with ``gains`` changed, no model error): the largest
    torque step of the run after its first 10 ms, the step when a new controller with
    ``filter_start`` takes over at ``restart_s``, and how far the new controller's first
    torque is from the one the running controller commands at that instant (N m, largest
    over the joints)."""
    config = load_config(config_dir() / "paper.yaml")
    config["dsc_node"].update(gains or {})
    exp = build_experiment(config, "dsc")
    config["dsc_node"]["filter_start"] = filter_start
    new = build_experiment(config, "dsc").controller
    integ = ZohIntegrator(exp.plant.dynamics, exp.dt, exp.substeps)
    x, us = exp.x0, []
    for k in range(round(restart_s / exp.dt)):
        us.append(exp.controller.step(k * exp.dt, x, exp.reference.sample(k * exp.dt, 4)))
        x = integ.step(x, us[-1])
    t = len(us) * exp.dt  # the restart: the new controller's first torque against the last
    reference = exp.reference.sample(t, 4)
    restarted = new.step(t, x, reference)
    running = exp.controller.step(t, x, reference)
    normal = np.abs(np.diff(us[10:], axis=0)).max()
    return (
        float(normal),
        float(np.abs(restarted - us[-1]).max()),
        float(np.abs(restarted - running).max()),
    )


@pytest.mark.parametrize("restart_s", [0.5, 1.0, 2.5])
def test_lagged_filter_start_makes_a_restart_bumpless(restart_s):
    """A DSC-BC started mid-motion with filter_start "lagged" steps the torque by less than
    the run's own largest step; the paper's Fi(0) = Fib(0) ("input") steps it several times
    more (it drops the feedforward Fi')."""
    normal, lagged, _ = restart_steps(restart_s, "lagged")
    _, at_input, _ = restart_steps(restart_s, "input")
    assert lagged < normal
    assert lagged < at_input / 4


@pytest.mark.parametrize("restart_s", [0.5, 1.0, 2.5, 4.5])
@pytest.mark.parametrize("gains", RESTART_GAINS.values(), ids=RESTART_GAINS.keys())
def test_lagged_restart_commands_what_the_running_controller_does(gains, restart_s):
    """A controller started mid-motion with filter_start "lagged" commands at once the torque
    of the controller that ran from the start, within 1/40 of the miss of the paper's start
    ("input"), in acceleration, cruise and deceleration: its filters start where the sampled
    filters are, one discrete lag ``h / (1 - exp(-h / tau))`` behind their inputs. With the
    continuous filter's lag ``tau`` the miss was 1/7 to 1/5 of the input start's, on the
    hand-tuned gains as on the tuned ones (a 1.6-3.2 N m step with c4 = 915)."""
    _, _, lagged = restart_steps(restart_s, "lagged", gains)
    _, _, at_input = restart_steps(restart_s, "input", gains)
    assert lagged < at_input / 40


@pytest.mark.parametrize("tau", [0.0011, 0.002, 0.015])
def test_filter_lag_is_the_sampled_filters_lag_behind_a_ramp(tau):
    """Stepped every h with its input held (advance_filters), the filter tracking a ramp
    input settles at Fi = Fib - L Fib' with L = filter_lag(tau, h), to rounding."""
    h, rate = 1e-3, 0.7
    F, Fb = [0.0], [0.0]
    for k in range(1, round(40 * tau / h) + 50):
        F, Fb = advance_filters(F, Fb, [tau], h, h), [rate * k * h]
    np.testing.assert_allclose(F[0], Fb[0] - filter_lag([tau], h)[0] * rate, rtol=0, atol=1e-12)
    assert filter_lag([tau], h)[0] > tau + 0.49 * h  # the continuous tau is short by ~h/2


@pytest.mark.parametrize("tau", [0.001, 0.0005])
def test_dsc_rejects_time_constant_not_above_control_period(tau):
    with pytest.raises(ParameterError, match="tau2"):
        make_controller("dsc", SeaParams(), {"tau2": tau}, 1e-3)


@pytest.mark.parametrize(("gain", "value"), [("c1", -1.0), ("c3", 0.0), ("delta_q", -0.1)])
def test_invalid_gains_are_refused(gain, value):
    with pytest.raises(ParameterError, match=gain):
        make_controller("bc", SeaParams(), {gain: value})


def test_unknown_gain_is_refused():
    with pytest.raises(ParameterError, match="tau1"):
        make_controller("bc", SeaParams(), {"tau1": 0.01})


def paper_run(kind: str, error: float | None, duration: float = 6.0, **gains):
    true = SeaParams()
    plant = SeaModel(true)
    nominal = true if error is None else true.scaled(error)
    ctrl = make_controller(kind, nominal, gains, 1e-3)
    profile = make_profile("lspb", [0.0, 0.0], [2.4, 2.6])
    result = simulate(plant, ctrl, profile, duration, plant.held_state([0.0, 0.0]))
    return result, run_metrics(result.error, result.u), profile


@pytest.mark.parametrize("kind", ["bc", "dsc"])
def test_exact_model_tracks_within_one_sample_of_motion(kind):
    """With the exact model the only error sources are sampling and the filters.

    Bound: the distance the arm's fastest joint moves in one control period,
    v_max * dt (0.87 mrad): a sampled loop cannot be asked to do better than that, and a
    correct one does.
    """
    result, m, profile = paper_run(kind, None)
    v_max = np.abs(profile.peak_velocity).max()
    assert max(m["max_abs_error"]) < v_max * 1e-3
    # The error at the end of the hold is far below it: convergence.
    assert np.abs(result.error[-1]).max() < 0.1 * v_max * 1e-3


@pytest.mark.parametrize("error", [0.2, -0.2])
def test_twenty_percent_error_stays_stable_and_dsc_beats_bc(error):
    """Both controllers stay bounded with a 20 % model error; DSC-BC tracks better.

    Bounds: the error stays below the 0.05 rad (3 deg) of a visibly failed tracking run;
    DSC-BC's torque stays below 3x the holding torque G(q0) (8.5 N m at joint 1), while BC's
    exact derivatives of a wrong model spike at the start (the "explosion of terms"): the
    comparisons DSC < BC are the paper's claims, measured.
    """
    hold = SeaModel(SeaParams()).gravity(np.zeros(2))[0]
    _, bc, _ = paper_run("bc", error)
    _, dsc, _ = paper_run("dsc", error)
    for m in (bc, dsc):
        assert np.all(np.isfinite(m["max_abs_error"]))
        assert max(m["max_abs_error"]) < 0.05
    assert max(dsc["max_abs_torque"]) < 3 * hold
    assert max(dsc["max_abs_torque"]) < max(bc["max_abs_torque"])
    assert max(dsc["max_abs_error"]) < max(bc["max_abs_error"])
    assert sum(dsc["torque_total_variation"]) < sum(bc["torque_total_variation"])


@pytest.mark.parametrize("kind", ["bc", "dsc"])
def test_batched_nominal_models_equal_single_controllers(kind, rng):
    """One controller over a batch of M nominal models equals M separate controllers."""
    errors = (-0.2, 0.1, 0.3)
    nominal = [SeaParams().scaled(e) for e in errors]
    batch = make_controller(kind, nominal, {}, 1e-3)  # the same gains on M nominal models
    singles = [make_controller(kind, p, {}, 1e-3) for p in nominal]
    plant = SeaModel(SeaParams())
    x = np.stack([plant.held_state([0.1, -0.2]) + rng.normal(scale=0.01, size=8) for _ in errors])
    profile = make_profile("quintic", [0.1, -0.2], [1.0, 0.5], duration=2.0)
    for k in range(4):
        t = 0.1 + k * 1e-3
        ref = profile.sample(t)
        u = batch.step(t, x, ref)
        for i, c in enumerate(singles):
            np.testing.assert_allclose(u[i], c.step(t, x[i], ref), atol=1e-10)
