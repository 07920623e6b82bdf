"""The offline reproduction: configs, `sea sim` output, JSON and figures."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from sea_bringup_scripts.config import (
    build_experiment,
    config_dir,
    load_config,
    physics_params,
    split_controller_params,
)
from sea_bringup_scripts.metrics import STATE_QUANTITIES, Divergence, divergence, run_metrics
from sea_plant import ParameterError, SeaParams

STATE_QUANTITIES_AND_TORQUE = (*STATE_QUANTITIES, "torque")
METRIC_KEYS = {"max_abs_error", "rms_error", "max_abs_torque", "torque_total_variation"}


def test_param_error_config_is_the_paper_model_scaled_by_1_2():
    nominal = load_config("paper.yaml")
    scaled = load_config("paper_param_error.yaml")
    for node in ("dsc_node", "bc_node"):
        exact, gains, _ = split_controller_params(nominal[node])
        off, gains_off, _ = split_controller_params(scaled[node])
        assert exact == physics_params(nominal["plant_node"]) == SeaParams()
        for field, value in off.to_dict().items():
            np.testing.assert_allclose(value, getattr(SeaParams().scaled(0.2), field))
        assert gains == gains_off
    assert scaled["plant_node"] == nominal["plant_node"]


def test_every_config_builds_both_controllers():
    for path in sorted(config_dir().glob("*.yaml")):
        config = load_config(path)
        for controller in ("dsc", "bc"):
            exp = build_experiment(config, controller)
            assert exp.duration > exp.profile.t_end


def test_unknown_gain_in_config_is_rejected(tmp_path):
    text = (config_dir() / "paper.yaml").read_text().replace("c1: 180.0", "c1x: 180.0", 1)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ParameterError, match="c1x"):
        build_experiment(load_config(bad), "dsc")


def test_metrics_of_known_signals():
    t = np.linspace(0, 1, 101)
    err = np.stack([np.sin(2 * np.pi * t), 0.5 * np.ones_like(t)], axis=1)
    u = np.stack([t, np.where(t < 0.5, 1.0, -1.0)], axis=1)
    m = run_metrics(err, u)
    np.testing.assert_allclose(m["max_abs_error"], [1.0, 0.5], atol=1e-3)
    np.testing.assert_allclose(m["rms_error"], [np.sqrt(0.5), 0.5], atol=1e-2)
    np.testing.assert_allclose(m["max_abs_torque"], [1.0, 1.0])
    np.testing.assert_allclose(m["torque_total_variation"], [1.0, 2.0])


def test_sea_sim_prints_table_and_writes_json_and_figures(tmp_path):
    out = tmp_path / "run.json"
    fig = tmp_path / "fig.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "sea_bringup_scripts.cli",
            "sim",
            "--controller",
            "dsc",
            "--case",
            "param-error",
            "--error",
            "-0.2",
            "--duration",
            "1.0",
            "--json",
            str(out),
            "--plot",
            str(fig),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "DSC-BC" in proc.stdout and "error -20%" in proc.stdout
    data = json.loads(out.read_text())
    assert METRIC_KEYS <= set(data)
    assert data["settings"]["error"] == -0.2
    assert data["settings"]["nominal_model"]["spring_stiffness"] == pytest.approx([32.0, 24.0])
    assert all(len(data[k]) == 2 for k in METRIC_KEYS)
    for j in (1, 2):
        png = tmp_path / f"fig_joint{j}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sea_sim_rejects_a_bad_config(tmp_path):
    text = (
        (config_dir() / "paper.yaml")
        .read_text()
        .replace("spring_stiffness: [40.0, 30.0]", "spring_stiffness: [0.0, 30.0]", 1)
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "sim", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "spring_stiffness[0]" in proc.stderr and "0.0" in proc.stderr


def _sea_sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "sim", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_sea_sim_reports_a_diverged_run_with_exit_1():
    # Issue 12 item 10: a +500 % model error used to print a table of NaN and exit 0.
    proc = _sea_sim("--case", "param-error", "--error", "5", "--duration", "1.0")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(
        r"sea sim: DSC-BC error \+500%: diverged at t = \d+\.\d{3} s "
        r"\(joint [12]: (link|motor) (angle|velocity) not finite\)",
        lines[0],
    ), lines[0]


def test_sea_sim_refuses_an_error_for_the_nominal_case():
    proc = _sea_sim("--case", "nominal", "--error", "0.3")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "'error'" in proc.stderr, proc.stderr


def test_divergence_is_the_first_non_finite_sample(rng):
    n, k_len = 3, 50
    t = np.arange(k_len) * 1e-3
    x, u = rng.normal(size=(k_len, 4 * n)), rng.normal(size=(k_len, n))
    assert divergence(t, x, u) is None
    for _ in range(20):
        bad_x, bad_u = x.copy(), u.copy()
        k, column = int(rng.integers(k_len)), int(rng.integers(5 * n))
        later = int(rng.integers(k, k_len))  # more non-finite values after it change nothing
        target = bad_x if column < 4 * n else bad_u
        target[k, column % (4 * n) if column < 4 * n else column - 4 * n] = rng.choice(
            [np.nan, np.inf, -np.inf]
        )
        bad_x[later:, :] = np.nan
        if later == k:  # the whole state row is non-finite at k: the first column wins
            column = 0
        found = divergence(t, bad_x, bad_u)
        assert found == Divergence(t[k], column % n + 1, STATE_QUANTITIES_AND_TORQUE[column // n])
