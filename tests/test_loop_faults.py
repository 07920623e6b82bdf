"""Real time's ordinary faults, offline and deterministic (issue 10).

A state the controller never sees, a command applied a period late, a reference window that
arrives after the next state: ``simulate(..., faults=LoopFaults(...))`` reproduces them, and
the controller holds its reference as the node does (sampled at each state's own stamp), so
that none of them makes the torque burst. The control law's own sampled parts (DSC filters,
rate limiter) advance over the actual time between the states they acted on.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sea_bringup_scripts.config import build_experiment, load_config, resolve_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import LoopFaults, simulate, simulate_batch
from sea_controller import make_controller
from sea_controller.laws import TREND_HORIZON_S
from sea_plant import SeaParams
from sea_plant.safety import TorqueLimiter
from sea_trajectory.window import DEFAULT_WINDOW_STRIDE

CONFIG = load_config(resolve_config(None))  # paper.yaml
DT = 1e-3


def run(controller: str, faults: LoopFaults | None = None, reference=None):
    exp = build_experiment(CONFIG, controller)
    result = simulate(
        exp.plant,
        exp.controller,
        reference or exp.reference,
        exp.duration,
        exp.x0,
        exp.dt,
        exp.substeps,
        faults=faults,
    )
    return result, {k: np.asarray(v) for k, v in run_metrics(result.error, result.u).items()}


@pytest.mark.parametrize("controller", ["dsc", "bc"])
def test_one_percent_of_each_fault_keeps_torque_and_error_near_the_clean_run(controller):
    _, clean = run(controller)
    # A window on every state (window_stride 1), so that 1 % of the states have a late one.
    faults = LoopFaults(0.01, 0.01, 0.01, seed=3, window_stride=1)
    faulted, metrics = run(controller, faults)
    counts = faulted.faults
    assert min(counts.dropped_states, counts.late_commands, counts.late_references) > 30
    assert counts.no_reference == 0
    node = CONFIG[f"{controller}_node"]
    assert counts.clipped(node["torque_limit"], node["torque_rate_limit"], DT) == 0
    assert np.all(metrics["max_abs_torque"] <= 1.5 * clean["max_abs_torque"])
    assert np.all(metrics["max_abs_error"] <= 5.0 * clean["max_abs_error"])


class StaleOnce:
    """The profile, but at one instant the sample of the period before (the old protocol)."""

    def __init__(self, profile, t_stale: float) -> None:
        self.profile, self.t_stale = profile, t_stale

    def sample_many(self, times: np.ndarray, order: int = 4) -> np.ndarray:
        refs = self.profile.sample_many(times, order)
        k = int(np.argmin(np.abs(times - self.t_stale)))
        refs[k] = refs[k - 1]
        return refs


def test_one_stale_reference_sample_is_what_made_the_torque_burst():
    """Why the reference is sampled at the state's stamp: one stale sample at 0.7 s.

    The bound of the fault test above (1.5 x the clean max |u|) would catch it many times.
    """
    _, clean = run("dsc")
    exp = build_experiment(CONFIG, "dsc")
    _, stale = run("dsc", reference=StaleOnce(exp.reference, 0.7))
    assert np.all(stale["max_abs_torque"] > 3.0 * clean["max_abs_torque"])


def test_late_windows_give_the_exact_samples_and_a_short_window_extrapolates():
    one = {"window_samples": 1, "window_stride": 1}  # a one-sample window on every state
    faults = LoopFaults(late_references=0.3, seed=1, max_extrapolation=0.0, **one)
    short, _ = run("dsc", faults)
    assert short.faults.no_reference > 0  # two late windows in a row: nothing for the state
    extrapolating = LoopFaults(late_references=0.3, seed=1, **one)
    result, _ = run("dsc", extrapolating)
    assert result.faults.extrapolated == short.faults.no_reference
    assert result.faults.no_reference == 0
    # With the default window, on every state or every window_stride-th (the default), every
    # late window leaves the exact samples: as the clean run.
    clean, _ = run("dsc")
    for stride, late in ((1, 1000), (DEFAULT_WINDOW_STRIDE, 100)):
        default, _ = run("dsc", LoopFaults(late_references=0.3, seed=1, window_stride=stride))
        assert default.faults.late_references > late
        np.testing.assert_allclose(default.x, clean.x, rtol=0, atol=1e-12)


def test_fault_events_are_seeded_and_nested():
    low, high = LoopFaults(0.01, 0.02, 0.03, seed=5), LoopFaults(0.1, 0.2, 0.3, seed=5)
    again = LoopFaults(0.01, 0.02, 0.03, seed=5).events(5000)
    for a, b, c in zip(low.events(5000), high.events(5000), again, strict=True):
        assert np.all(b[a]) and np.array_equal(a, c)
        assert not a[0] and not b[0]  # no fault at the start
    assert not np.array_equal(low.events(5000)[0], LoopFaults(0.01, seed=6).events(5000)[0])


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("drop_states", -0.1),
        ("late_commands", 1.5),
        ("window_samples", 0),
        ("window_stride", 0),
        ("window_stride", 21),
    ],
)
def test_bad_fault_settings_are_refused(name, value):
    with pytest.raises(ValueError, match=name):
        LoopFaults(**{name: value})


def test_a_batch_with_faults_equals_each_member_run_alone():
    exp = build_experiment(CONFIG, "dsc", duration=1.0)
    nominals = [SeaParams().scaled(e) for e in (-0.1, 0.0, 0.15)]
    faults = LoopFaults(0.05, 0.05, 0.05, seed=2)
    gains = CONFIG["dsc_node"]
    gains = {
        k: v
        for k, v in gains.items()
        if k in make_controller("dsc", SeaParams(), {}).gains.to_dict()
    }
    batch = simulate_batch(
        exp.plant,
        make_controller("dsc", nominals, gains),
        exp.reference,
        1.0,
        exp.x0,
        faults=faults,
    )
    for i, nominal in enumerate(nominals):
        alone = simulate(
            exp.plant,
            make_controller("dsc", nominal, gains),
            exp.reference,
            1.0,
            exp.x0,
            faults=faults,
        )
        np.testing.assert_allclose(batch.x[:, i], alone.x, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", ["dsc", "adaptive"])
@pytest.mark.parametrize("periods", [1, 2, 5])
def test_dsc_filters_advance_exactly_over_any_number_of_periods(kind, periods, rng):
    """F1 of eq. (11) over h = 1, 2, 5 periods: exactly that many held-input steps of its
    input's trend.

    With the state and reference fixed, F1b = x1d' + c1 (x1d - q) is constant; ``lagged``
    starts F1 off it. One period is the exact solution for the input held, ``F1b + (F1(0) -
    F1b) exp(-h / tau1)``. A longer step stands for states the controller did not see: the
    input is taken to go on at the rate ``r = (F1b - F1(0)) / L`` the filter's lag ``L``
    shows, held over each period (``F1b + r dt j`` over period j), and the filter stepped
    exactly over each: restated here as that recursion, period by period.
    """
    controller = make_controller(kind, SeaParams(), {"filter_start": "lagged"}, DT)
    x = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 4)])
    x[4:6] = x[:2] + rng.uniform(-0.05, 0.05, 2)
    reference = np.zeros((5, 2))
    reference[:3] = rng.uniform(-1, 1, (3, 2))
    controller.step(0.0, x, reference)
    F0 = controller.filter_states[0]
    c1, tau1 = controller.gains.c1, controller.gains.tau1
    F1b = reference[1] + c1 * (reference[0] - x[:2])
    assert np.all(np.abs(F0 - F1b) > 1e-6)  # started off its input
    controller.step(periods * DT, x, reference)
    decay = np.exp(-DT / tau1)
    rate = (F1b - F0) * (1.0 - decay) / DT
    expected = F0
    for j in range(periods):
        expected = F1b + rate * DT * j + (expected - F1b - rate * DT * j) * decay
    np.testing.assert_allclose(controller.filter_states[0], expected, rtol=1e-12, atol=1e-12)
    if periods == 1:
        np.testing.assert_allclose(expected, F1b + (F0 - F1b) * decay, rtol=1e-12, atol=1e-12)


def test_dsc_filters_go_on_at_most_the_trend_horizon(rng):
    """A gap longer than TREND_HORIZON_S advances the filters as one of that length."""
    x = np.concatenate([rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4)])
    reference = np.zeros((5, 2))
    reference[:3] = rng.uniform(-1, 1, (3, 2))
    states = []
    for gap in (TREND_HORIZON_S, 0.5):
        controller = make_controller("dsc", SeaParams(), {"filter_start": "lagged"}, DT)
        controller.step(0.0, x, reference)
        controller.step(gap, x, reference)
        states.append(controller.filter_states)
    np.testing.assert_allclose(states[1], states[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("periods", [1, 2, 5])
def test_the_rate_limit_spans_the_time_between_commands(periods):
    limiter = TorqueLimiter(100.0, 1000.0, DT, n=2)
    limiter.apply(np.zeros(2), None)
    u = limiter.apply(np.array([50.0, -50.0]), periods * DT)
    np.testing.assert_allclose(u, [1000.0 * periods * DT, -1000.0 * periods * DT])


def test_sea_sim_reports_the_faults(tmp_path):
    out = tmp_path / "faults.json"
    argv = [sys.executable, "-m", "sea_bringup_scripts.cli", "sim", "--duration", "2"]
    argv += ["--drop-states", "0.01", "--late-commands", "0.01", "--late-references", "0.01"]
    done = subprocess.run(
        argv + ["--seed", "4", "--json", str(out)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "DSC-BC faults:" in done.stdout and "0 commands beyond the torque limits" in done.stdout
    report = json.loads(out.read_text())
    assert report["settings"]["faults"]["seed"] == 4
    assert report["faults"]["dropped_states"] > 0 and report["faults"]["clipped_commands"] == 0
