"""The compiled laws equal the plain-numpy oracle (``tests/oracle.py``) and the scalar code."""

from __future__ import annotations

import numpy as np
import pytest
from arms import ONE_LINK, THREE_LINK
from oracle import Jet, OracleBC, OracleDsc, OracleModel

from sea_bringup_scripts.simulation import simulate
from sea_controller import make_controller
from sea_controller.backstepping import BacksteppingGains, DscController, DscGains
from sea_controller.taylor import Series
from sea_plant import SeaModel, SeaParams, ZohIntegrator
from sea_plant.codegen import Tape, compile_tape
from sea_plant.model import dynamics
from sea_trajectory import make_profile

ARMS = {
    "one_link": ONE_LINK,
    "paper": SeaParams(),
    "three_link": THREE_LINK,
    "horizontal_with_inertia": SeaParams(gravity=0.0, link_inertia=[0.003, 0.002]),
}
RTOL = 1e-10


@pytest.fixture(params=sorted(ARMS))
def params(request) -> SeaParams:
    return ARMS[request.param]


def assert_close(actual, desired):
    """Equal to ``RTOL`` relative to the size of the reference values."""
    desired = np.asarray(desired)
    np.testing.assert_allclose(
        actual, desired, rtol=RTOL, atol=RTOL * (1.0 + np.abs(desired).max())
    )


def perturbed(params: SeaParams, rng: np.random.Generator, count: int) -> list[SeaParams]:
    return [params.scaled(e) for e in rng.uniform(-0.3, 0.3, count)]


def random_states(n: int, rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.uniform(-3.0, 3.0, size=(count, 4 * n))


# -- plant -----------------------------------------------------------------------------------
def oracle_controller(kind: str, nominal, gains: dict):
    """The oracle's BC or DSC-BC on the nominal model(s) ``nominal``."""
    model = OracleModel(nominal)
    if kind == "bc":
        return OracleBC(model, BacksteppingGains.from_dict(gains))
    return OracleDsc(model, DscGains.from_dict(gains), 1e-3)


def test_fast_dynamics_equal_reference_on_random_states(params, rng):
    fast = SeaModel(params)
    model = OracleModel(params)
    x = random_states(model.n, rng, 50)
    u = rng.normal(scale=5.0, size=(50, model.n))
    for xi, ui in zip(x, u, strict=True):  # one arm, plain floats
        assert_close(fast.dynamics(xi, ui), model.dynamics(xi, ui))
    assert_close(fast.dynamics(x, u), model.dynamics(x, u))  # (M, 4N) states, numpy backend
    assert_close(fast.dynamics(x, u[0]), model.dynamics(x, u[0]))  # broadcast torque


def test_fast_dynamics_of_a_batch_model_equal_reference(params, rng):
    members = perturbed(params, rng, 7)
    batch, fast = OracleModel(members), SeaModel(members)
    x = random_states(batch.n, rng, 7)
    u = rng.normal(size=(7, batch.n))
    assert_close(fast.dynamics(x, u), batch.dynamics(x, u))
    one = fast.dynamics(x[0], u[0])  # one state for every member
    assert_close(one, batch.dynamics(np.tile(x[0], (7, 1)), np.tile(u[0], (7, 1))))


def test_any_leading_shape_runs_the_compiled_code(rng):
    model, oracle = SeaModel(SeaParams()), OracleModel(SeaParams())
    x = random_states(2, rng, 6).reshape(2, 3, 8)
    u = rng.normal(size=(2, 3, 2))
    assert_close(model.dynamics(x, u), oracle.dynamics(x, u))
    reference = ZohIntegrator(oracle.dynamics, 1e-3)
    assert_close(model.integrator(1e-3).step(x, u), reference.step(x, u))


@pytest.mark.parametrize("substeps", [1, 3])
def test_compiled_rk4_step_equals_zoh_integrator(params, rng, substeps):
    model = SeaModel(params)
    fast = model.integrator(2e-3, substeps)
    reference = ZohIntegrator(OracleModel(params).dynamics, 2e-3, substeps)
    x = random_states(model.n, rng, 20)
    u = rng.normal(scale=5.0, size=(20, model.n))
    assert isinstance(fast, ZohIntegrator)
    for xi, ui in zip(x, u, strict=True):
        assert_close(fast.step(xi, ui), reference.step(xi, ui))
    assert_close(fast.step(x, u), reference.step(x, u))


def test_generated_code_equals_the_scalar_code_it_was_traced_from(params, rng):
    """The tracer is exact: compiled code and the scalar source on floats agree to rounding."""
    fast = SeaModel(params)
    for x in random_states(fast.n, rng, 20):
        u = rng.normal(size=fast.n)
        direct = dynamics(fast.constants, x.tolist(), u.tolist())
        np.testing.assert_allclose(fast.dynamics(x, u), direct, rtol=1e-15, atol=1e-15)


def test_tracing_shares_subexpressions_and_drops_unused_ones():
    tape = Tape()
    a, b = tape.inputs("x", 2)
    unused = a / b  # noqa: F841 - recorded on the tape, not an output
    out = a * b + b * a + 0.0 * b
    fn = compile_tape("f", tape, {"x": 2}, [out])
    body = fn.source.splitlines()[2:-1]
    assert [line.count("*") for line in body] == [1, 0]  # one product, one sum, no division
    assert fn([3.0, 4.0]) == (24.0,)
    with pytest.raises(TypeError, match="truth value"):
        bool(a)


# -- Taylor series ---------------------------------------------------------------------------
def test_scalar_series_equal_the_numpy_jets(rng):
    a, b = rng.normal(size=4), rng.normal(size=4) + np.array([3.0, 0, 0, 0])
    sa, sb = Series(a.tolist()), Series(b.tolist())
    ja, jb = Jet(a), Jet(b)
    pairs = [
        (sa * sb, ja * jb),
        (sa.sin(), np.sin(ja)),
        (sa.cos(), np.cos(ja)),
        (sa.tanh(), np.tanh(ja)),
        (sa - 2.0 * sb, ja - 2.0 * jb),
    ]
    for series, jet in pairs:
        np.testing.assert_allclose(series.c, jet.c, rtol=1e-13, atol=1e-13)
    # Division: (a / b) * b = a.
    np.testing.assert_allclose(((sa / sb) * sb).c, a, rtol=1e-13, atol=1e-13)


# -- controllers -----------------------------------------------------------------------------
def run_sequence(ctrl, x, ref, times):
    """Torques and (for DSC) filter states of a sequence of steps on the given inputs."""
    out = []
    ctrl.reset(x[0], ref[0])
    for k, t in enumerate(times):
        u = ctrl.step(t, x[k], ref[k])
        out.append(
            (u, ctrl.filter_states if isinstance(ctrl, (DscController, OracleDsc)) else None)
        )
    return out


@pytest.mark.parametrize("kind", ["dsc", "bc"])
@pytest.mark.parametrize("robust", ["tanh", "sign"])
def test_fast_controllers_equal_reference(params, kind, robust, rng):
    """Random states and references; repeated and backward times exercise the filter logic."""
    nominal = params.scaled(0.1)
    n = params.n_joints
    gains = {"robust": robust, "c3": 20.0}
    fast = make_controller(kind, nominal, gains, 1e-3)
    reference = oracle_controller(kind, nominal, gains)
    model = SeaModel(params)
    steps = 12
    x = np.stack([model.held_state(rng.uniform(-1, 1, n)) for _ in range(steps)])
    x += rng.normal(scale=0.05, size=x.shape)
    ref = rng.normal(size=(steps, 5, n))
    times = np.array([0.0, 0.0, 1e-3, 2.5e-3, 2e-3, 4e-3, 5e-3, 6e-3, 6e-3, 9e-3, 1e-2, 1.1e-2])
    for (uf, Ff), (ur, Fr) in zip(
        run_sequence(fast, x, ref, times), run_sequence(reference, x, ref, times), strict=True
    ):
        assert_close(uf, ur)
        if Fr is not None:
            assert_close(Ff, Fr)


@pytest.mark.parametrize("kind", ["dsc", "bc"])
def test_fast_controllers_on_batches_equal_reference(kind, rng):
    """A batch of nominal models, and one nominal model on a batch of states."""
    plant = SeaModel(SeaParams())
    x = np.stack([plant.held_state(rng.uniform(-1, 1, 2)) for _ in range(5)])
    x += rng.normal(scale=0.05, size=x.shape)
    ref = rng.normal(size=(5, 2))
    for nominal in (perturbed(SeaParams(), rng, 5), SeaParams().scaled(-0.1)):
        fast = make_controller(kind, nominal, {}, 1e-3)
        reference = oracle_controller(kind, nominal, {})
        fast.reset(x, ref)
        reference.reset(x, ref)
        for k in range(4):
            xk = x + 0.01 * k
            assert_close(fast.step(k * 1e-3, xk, ref), reference.step(k * 1e-3, xk, ref))
        if kind == "dsc":
            assert_close(fast.filter_states, reference.filter_states)


def test_dsc_state_is_a_snapshot_that_carries_over(rng):
    """A state from ``advance`` can be stepped from twice, restored, and handed to another."""
    model = SeaModel(SeaParams())
    ctrl = make_controller("dsc", SeaParams(), {}, 1e-3)
    reference = oracle_controller("dsc", SeaParams(), {})
    x = model.held_state([0.2, -0.1]) + rng.normal(scale=0.05, size=8)
    ref = np.array([[0.3, 0.0], [0.5, -0.2]])
    state = ctrl.start(x, ref)
    reference.reset(x, ref)
    for k in range(6):
        t, xk = k * 1e-3, x + 0.01 * k
        u, next_state = ctrl.advance(state, t, xk, ref)
        again, _ = ctrl.advance(state, t, xk, ref)  # the same snapshot, stepped again
        np.testing.assert_array_equal(again, u)
        assert_close(u, reference.step(t, xk, ref))
        state = next_state
    assert_close(state.outputs, reference.filter_states)
    assert_close(state.inputs, reference._Fb)
    assert state.t == reference._t
    # and the state carries over to another controller (as a gain change does)
    other = make_controller("dsc", SeaParams(), {}, 1e-3)
    other.state = other.continue_from(state)
    assert_close(other.step(6e-3, x, ref), reference.step(6e-3, x, ref))
    # arrays in, arrays out: FilterState.from_arrays is the inverse of outputs/inputs
    rebuilt = type(state).from_arrays(state.outputs, state.inputs, state.t)
    np.testing.assert_array_equal(
        ctrl.advance(rebuilt, 7e-3, x, ref)[0], ctrl.advance(state, 7e-3, x, ref)[0]
    )


@pytest.mark.parametrize("kind", ["dsc", "bc"])
def test_compiled_closed_loop_equals_the_reference_loop(kind):
    """`simulate` (compiled sample by sample) equals a loop of the reference implementations."""
    plant = SeaModel(SeaParams())
    nominal = SeaParams().scaled(0.2)
    profile = make_profile("nonic", [0.0, 0.0], [1.0, 1.2], duration=0.4)
    x0 = plant.held_state([0.0, 0.0])
    controller = make_controller(kind, nominal, {}, 1e-3)
    result = simulate(plant, controller, profile, 0.5, x0)
    reference = oracle_controller(kind, nominal, {})
    integ = ZohIntegrator(OracleModel(SeaParams()).dynamics, 1e-3)
    x = x0
    reference.reset(x, result.reference[0])
    for k, t in enumerate(result.t):
        u = reference.step(t, x, result.reference[k])
        np.testing.assert_allclose(result.x[k], x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(result.u[k], u, rtol=0, atol=1e-9 * (1 + np.abs(u).max()))
        x = integ.step(x, u)
    if kind == "dsc":  # the controller is left as the reference loop leaves its twin
        np.testing.assert_allclose(controller.filter_states, reference.filter_states, atol=1e-9)
        assert controller.state.t == reference._t


def test_non_finite_states_give_what_the_reference_gives():
    """A diverged run goes on as NaN/inf like the numpy reference, never with an exception."""
    model = SeaModel(SeaParams())
    x = np.array([np.inf, 0.0, np.nan, 0.0, 1e308, 0.0, 0.0, np.inf])
    u = np.array([1.0, -np.inf])
    with np.errstate(all="ignore"):
        fast, reference = model.dynamics(x, u), OracleModel(SeaParams()).dynamics(x, u)
        np.testing.assert_array_equal(np.isfinite(fast), np.isfinite(reference))
        ctrl = make_controller("dsc", SeaParams(), {}, 1e-3)
        result = simulate(
            model, ctrl, make_profile("quintic", [0, 0], [1, 1], duration=1.0), 0.01, x
        )
    assert not np.isfinite(result.u).any()
