"""The three-link configuration through ``sea sim``: every controller, bounded error."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sea_bringup_scripts.config import build_experiment, load_config, physics_params

CONFIG = "three_link.yaml"


def sea_sim(tmp_path, *args: str) -> dict:
    """Run ``sea sim --config three_link.yaml ARGS --json FILE``; the JSON it wrote."""
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "sim", "--config", CONFIG, *args]
        + ["--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


def test_three_link_config_is_one_experiment_for_every_controller():
    config = load_config(CONFIG)
    true = physics_params(config["plant_node"])
    assert true.n_joints == 3
    for kind in ("dsc", "bc", "adaptive"):
        exp = build_experiment(config, kind)
        assert exp.nominal == true  # the controllers' nominal model is the plant's
        assert exp.profile.n_joints == 3
        assert np.all(exp.profile.qf != exp.profile.q0)  # a motion for each joint
        assert exp.duration > exp.profile.t_end


@pytest.mark.parametrize("controller", ["dsc", "bc", "adaptive"])
def test_sea_sim_three_link_tracks_within_one_sample_of_motion(controller, tmp_path):
    """Exact model: each joint's error stays below the distance the fastest joint moves in
    one control period (``v_max dt``), the bound of the two-link exact-model test."""
    data = sea_sim(tmp_path, "--controller", controller)
    exp = build_experiment(load_config(CONFIG), controller)
    v_max = np.abs(exp.profile.peak_velocity).max()
    assert data["settings"]["controller"] == controller
    assert len(data["max_abs_error"]) == 3
    assert max(data["max_abs_error"]) < v_max * exp.dt


@pytest.mark.parametrize("controller", ["dsc", "adaptive"])
def test_sea_sim_three_link_with_twenty_percent_error_stays_bounded(controller, tmp_path):
    """+20 % model error: bounded (below the 0.05 rad of a failed run), torque below 3x the
    holding torque of the horizontal arm's shoulder."""
    data = sea_sim(tmp_path, "--controller", controller, "--case", "param-error")
    exp = build_experiment(load_config(CONFIG), controller)
    hold = exp.plant.gravity(exp.profile.q0)[0]
    assert max(data["max_abs_error"]) < 0.05
    assert max(data["max_abs_torque"]) < 3 * hold


def sea_run_three_link(tmp_path, mode: str, duration: float, *extra: str):
    """``sea run`` of the three-link config in a domain of its own; the analysis of its bag."""
    from domain_coordinator import domain_id
    from ros_helpers import ros_environment

    from sea_bringup_scripts.analyze import analyze_bag

    bag = tmp_path / f"three_{mode}.mcap"
    with domain_id() as domain:
        proc = subprocess.run(
            [sys.executable, "-m", "sea_bringup_scripts.cli", "run", "--config", CONFIG]
            + ["--mode", mode, "--duration", str(duration), "--bag", str(bag)]
            + ["--domain-id", str(domain), *extra],
            env=ros_environment(domain),
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return analyze_bag(bag, duration, "dsc")


def test_sea_run_three_link_lockstep_reproduces_sea_sim(tmp_path):
    """The three-link arm over ROS (four processes, lockstep) equals the offline loop."""
    from sea_bringup_scripts.config import resolve_config
    from sea_bringup_scripts.metrics import run_metrics
    from sea_bringup_scripts.simulation import simulate

    duration = 0.5
    analysis = sea_run_three_link(tmp_path, "lockstep", duration)
    exp = build_experiment(load_config(resolve_config(CONFIG)), "dsc", None, duration)
    sim = simulate(exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt)
    assert analysis.steps.gaps == []
    np.testing.assert_allclose(
        analysis.metrics["max_abs_error"],
        run_metrics(sim.error, sim.u)["max_abs_error"],
        rtol=0,
        atol=1e-6,
    )


@pytest.mark.parametrize("composed", [False, True])
def test_sea_run_three_link_realtime_runs_every_joint(tmp_path, composed):
    """Real time (wall clock, SCHED_FIFO if allowed): three joints end to end, nothing lost.

    No tracking bound: on this shared 2-core machine a bare 1 kHz timer already starts a
    tenth of its ticks late (``sea bench --only timer``, README Performance).
    """
    analysis = sea_run_three_link(tmp_path, "realtime", 0.5, *(["--composed"] * composed))
    assert analysis.lost == {}
    assert analysis.trace.q.shape[1] == analysis.trace.u.shape[1] == 3
    assert np.all(np.isfinite(analysis.trace.q)) and np.any(analysis.trace.u != 0)


def test_sea_study_three_link(tmp_path):
    out = tmp_path / "study.json"
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "study", "--config", CONFIG]
        + ["--controllers", "dsc,adaptive", "--samples", "6", "--duration", "0.5"]
        + ["--error", "0.2", "--seed", "3", "--no-progress", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    text = out.read_text()
    assert "dsc" in text and "adaptive" in text
