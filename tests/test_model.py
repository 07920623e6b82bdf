"""Properties of the SEA model: structure of D and C, energy, equilibrium, closed form, N links."""

from __future__ import annotations

import numpy as np
import pytest
from arms import ONE_LINK, THREE_LINK
from oracle import OracleModel

from sea_plant import ParameterError, SeaModel, SeaParams, ZohIntegrator

MODELS = {
    "paper": SeaParams(),
    "one_link": ONE_LINK,
    "three_link": THREE_LINK,
    "horizontal": SeaParams(gravity=0.0, link_inertia=[0.003, 0.002]),
}


@pytest.fixture(params=sorted(MODELS))
def model(request) -> SeaModel:
    return SeaModel(MODELS[request.param])


def random_states(model: SeaModel, rng: np.random.Generator, count: int = 20) -> np.ndarray:
    return rng.uniform(-3.0, 3.0, size=(count, 4 * model.n))


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("batch", [False, True])
def test_terms_equal_the_numpy_oracle(name, batch, rng):
    """D, C, G, the dynamics and the energy equal the matrix formulation of tests/oracle.py,
    for one arm (floats) and a batch of three perturbed arms (arrays)."""
    params = MODELS[name]
    members = [params.scaled(e) for e in (0.0, 0.1, -0.2)] if batch else params
    model, oracle = SeaModel(members), OracleModel(members)
    x = random_states(model, rng, 3)
    if not batch:
        x = x[0]
    u = rng.normal(size=x.shape[:-1] + (model.n,))
    q, qd = x[..., : model.n], x[..., model.n : 2 * model.n]
    pairs = [
        (model.mass_matrix(q), oracle.mass_matrix(q)),
        (model.coriolis_matrix(q, qd), oracle.coriolis_matrix(q, qd)),
        (model.gravity(q), oracle.gravity(q)),
        (model.link_terms(q, qd)[1], oracle.link_terms(q, qd)[1]),
        (model.dynamics(x, u), oracle.dynamics(x, u)),
        (model.energy(x), oracle.energy(x)),
        (model.held_state(q), oracle.held_state(q)),
    ]
    for actual, desired in pairs:
        assert actual.shape == desired.shape
        np.testing.assert_allclose(actual, desired, rtol=1e-12, atol=1e-12 * np.abs(desired).max())


def test_mass_matrix_symmetric_positive_definite(model, rng):
    for x in random_states(model, rng):
        D = model.mass_matrix(x[: model.n])
        np.testing.assert_allclose(D, D.T, atol=1e-14)
        assert np.linalg.eigvalsh(D).min() > 0.0


def test_d_dot_minus_2c_is_skew_symmetric(model, rng):
    h = 1e-6
    for x in random_states(model, rng):
        q, qd = x[: model.n], x[model.n : 2 * model.n]
        d_dot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
        N = d_dot - 2.0 * model.coriolis_matrix(q, qd)
        np.testing.assert_allclose(N, -N.T, atol=1e-8)


def test_gravity_is_gradient_of_potential(model, rng):
    """G = dP/dq: compare with finite differences of the energy at rest with theta = q."""
    h = 1e-6
    n = model.n
    for x in random_states(model, rng, 5):
        q = x[:n]
        grad = []
        for i in range(n):
            e = np.zeros(n)
            e[i] = h
            up = model.energy(np.concatenate([q + e, np.zeros(n), q + e, np.zeros(n)]))
            dn = model.energy(np.concatenate([q - e, np.zeros(n), q - e, np.zeros(n)]))
            grad.append((up - dn) / (2 * h))
        np.testing.assert_allclose(model.gravity(q), grad, atol=1e-7)


def test_energy_conserved_without_torque(model, rng):
    integ = ZohIntegrator(model.dynamics, 1e-3, substeps=4)
    x = random_states(model, rng, 1)[0] * 0.5
    e0 = model.energy(x)
    u = np.zeros(model.n)
    energies = []
    for _ in range(2000):
        x = integ.step(x, u)
        energies.append(model.energy(x))
    scale = max(abs(e0), 1.0)
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-6 * scale


def test_energy_rate_equals_motor_power(model, rng):
    """dE/dt = u . theta' for any torque (the only external power enters through the motors)."""
    for x in random_states(model, rng, 5):
        u = rng.normal(size=model.n)
        xdot = model.dynamics(x, u)
        h = 1e-7
        rate = (model.energy(x + h * xdot) - model.energy(x - h * xdot)) / (2 * h)
        np.testing.assert_allclose(rate, u @ x[3 * model.n :], rtol=1e-6, atol=1e-6)


def test_held_state_is_static_equilibrium(model, rng):
    for q0 in rng.uniform(-2, 2, size=(5, model.n)):
        x0 = model.held_state(q0)
        np.testing.assert_allclose(model.dynamics(x0, model.gravity(q0)), 0.0, atol=1e-12)
        np.testing.assert_allclose(model.spring_torque(x0), model.gravity(q0), atol=1e-12)


def test_two_link_equals_closed_form(rng):
    """The paper's two-link D, C, G (with the corrections of docs/model.md), written out by hand."""
    p = SeaParams(link_inertia=[0.004, 0.003])
    model = SeaModel(p)
    m1, m2 = p.link_mass
    l1, _ = p.link_length
    lc1, lc2 = p.link_com
    i1, i2 = p.link_inertia
    g = p.gravity
    for q1, q2, qd1, qd2 in rng.uniform(-3, 3, size=(10, 4)):
        a = l1 * lc2 * np.cos(q2)
        D = np.array(
            [
                [m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * a) + i1 + i2, m2 * (lc2**2 + a) + i2],
                [m2 * (lc2**2 + a) + i2, m2 * lc2**2 + i2],
            ]
        )
        h = -m2 * l1 * lc2 * np.sin(q2)
        C = np.array([[h * qd2, h * (qd1 + qd2)], [-h * qd1, 0.0]])
        G = np.array(
            [
                (m1 * lc1 + m2 * l1) * g * np.cos(q1) + m2 * g * lc2 * np.cos(q1 + q2),
                m2 * g * lc2 * np.cos(q1 + q2),
            ]
        )
        q, qd = np.array([q1, q2]), np.array([qd1, qd2])
        np.testing.assert_allclose(model.mass_matrix(q), D, atol=1e-14)
        np.testing.assert_allclose(model.coriolis_matrix(q, qd), C, atol=1e-14)
        np.testing.assert_allclose(model.gravity(q), G, atol=1e-13)
        D2, bias = model.link_terms(q, qd)
        np.testing.assert_allclose(D2, D, atol=1e-14)
        np.testing.assert_allclose(bias, C @ qd + G, atol=1e-13)


def test_paper_holding_torque():
    """Holding the paper's arm horizontal (q = 0) takes G(0): about 8.5 N m at joint 1."""
    G = SeaModel(SeaParams()).gravity(np.zeros(2))
    np.testing.assert_allclose(
        G, [(2.35 * 0.125 + 1.53 * 0.25 + 1.53 * 0.125) * 9.81, 1.53 * 0.125 * 9.81]
    )


def test_batch_dimensions_match_single(model, rng):
    xs = random_states(model, rng, 6)
    us = rng.normal(size=(6, model.n))
    batch = model.dynamics(xs, us)
    for x, u, xdot in zip(xs, us, batch, strict=True):
        np.testing.assert_allclose(model.dynamics(x, u), xdot, atol=1e-12)


def test_rk4_converges_at_fourth_order(rng):
    model = SeaModel(SeaParams())
    x0 = model.held_state([0.3, -0.4]) + 0.1
    u = np.array([1.0, -0.5])

    def final(substeps: int) -> np.ndarray:
        integ = ZohIntegrator(model.dynamics, 0.05, substeps)
        return integ.step(x0, u)

    ref = final(256)
    err = [np.linalg.norm(final(s) - ref) for s in (2, 4, 8)]
    rates = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert np.all(rates > 3.5), rates


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("link_mass", [-1.0, 1.0]),
        ("spring_stiffness", [0.0, 30.0]),
        ("motor_inertia", [0.01]),
        ("link_com", [0.3, 0.1]),
        ("gravity", float("nan")),
        ("link_length", [0.25, float("inf")]),
    ],
)
def test_invalid_parameters_name_field_value_and_range(field, value):
    with pytest.raises(ParameterError) as info:
        SeaParams(**{field: value})
    assert field in str(info.value)
    assert info.value.allowed
    assert isinstance(info.value, ValueError)


def test_unknown_key_rejected():
    with pytest.raises(ParameterError, match="stiffnes"):
        SeaParams.from_dict({"stiffnes": [1.0, 2.0]})


def test_scaled_keeps_motor_inertia_and_gravity():
    p = SeaParams()
    s = p.scaled(-0.2)
    assert s.motor_inertia == p.motor_inertia
    assert s.gravity == p.gravity
    np.testing.assert_allclose(s.spring_stiffness, 0.8 * np.array(p.spring_stiffness))
    np.testing.assert_allclose(s.link_mass, 0.8 * np.array(p.link_mass))


def test_batch_of_arms_equals_each_arm(rng):
    """A SeaModel over M parameter sets computes what M single models compute."""
    plist = [SeaParams().scaled(e) for e in (-0.3, 0.0, 0.25)] + [
        SeaParams(gravity=0.0, link_inertia=[0.01, 0.002])
    ]
    batch = SeaModel(plist)
    assert batch.batch_shape == (4,)
    xs = random_states(batch, rng, 4)
    us = rng.normal(size=(4, 2))
    xdot = batch.dynamics(xs, us)
    energy = batch.energy(xs)
    held = batch.held_state(np.array([[0.1, 0.2]] * 4))
    for i, p in enumerate(plist):
        single = SeaModel(p)
        np.testing.assert_allclose(xdot[i], single.dynamics(xs[i], us[i]), atol=1e-12)
        np.testing.assert_allclose(energy[i], single.energy(xs[i]), atol=1e-12)
        np.testing.assert_allclose(held[i], single.held_state([0.1, 0.2]), atol=1e-15)
