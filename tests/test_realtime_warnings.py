"""What `sea run` says of a real-time run that fell short of its lockstep twin (issue 10)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from loop_bags import write_loop_mcap

from sea_bringup_scripts.analyze import analyze_bag, clipped_commands, realtime_warnings
from sea_bringup_scripts.run_data import DiagnosticRecord, RunData
from sea_controller.loop_stats import KEY_CLIPPED_MAGNITUDE, KEY_CLIPPED_RATE

ERROR = np.array([5e-5, 9e-5])
TORQUE = np.array([10.2, 2.56])
LOCKSTEP = {"max_abs_error": ERROR, "max_abs_torque": TORQUE}


def analysis_with(tmp_path, rng, error, clipped, torque=TORQUE):
    analysis = analyze_bag(write_loop_mcap(tmp_path / "run.mcap", 50, rng), controller="dsc")
    metrics = {**analysis.metrics, "max_abs_error": list(error), "max_abs_torque": list(torque)}
    return dataclasses.replace(analysis, metrics=metrics, clipped_commands=clipped)


def test_a_run_that_tracks_as_lockstep_gets_no_warning(tmp_path, rng):
    run = analysis_with(tmp_path, rng, 2.9 * ERROR, 0, 1.19 * TORQUE)
    assert realtime_warnings(run, LOCKSTEP) == []
    assert realtime_warnings(analysis_with(tmp_path, rng, ERROR, None), LOCKSTEP) == []


def test_clipped_torque_three_times_the_error_and_more_torque_are_warned(tmp_path, rng):
    (clip,) = realtime_warnings(analysis_with(tmp_path, rng, ERROR, 7), LOCKSTEP)
    assert "7 torque commands were clipped" in clip
    (error,) = realtime_warnings(analysis_with(tmp_path, rng, [4e-5, 3.1 * 9e-5], 0), LOCKSTEP)
    assert "max tracking error" in error and "exceeds 3 x the lockstep run's" in error
    # A burst of late commands: 12.6 x the torque and no more error (measured, 2026-12-22).
    torque = [84.4, 32.3]
    (peak,) = realtime_warnings(analysis_with(tmp_path, rng, ERROR, 0, torque), LOCKSTEP)
    assert "max torque" in peak and "exceeds 1.2 x the lockstep run's" in peak
    both = realtime_warnings(analysis_with(tmp_path, rng, [np.nan, 0.0], 1), LOCKSTEP)
    assert len(both) == 2  # a diverged (NaN) run warns too


def record(name: str, values: dict) -> DiagnosticRecord:
    return DiagnosticRecord(0.0, 0.0, name, 0, "ok", "", values)


def test_clipped_commands_are_the_controllers_last_counts():
    run = RunData()
    assert clipped_commands(run, "dsc") is None
    run.diagnostics = [
        record("dsc_node", {KEY_CLIPPED_MAGNITUDE: "[1, 0]", KEY_CLIPPED_RATE: "[0, 0]"}),
        record("dsc_node", {KEY_CLIPPED_MAGNITUDE: json.dumps([2, 1]), KEY_CLIPPED_RATE: "[3, 0]"}),
        record("plant_node", {KEY_CLIPPED_MAGNITUDE: "[100, 100]", KEY_CLIPPED_RATE: "[0, 0]"}),
        record("dsc_node", {"other": "1"}),  # a status without the counts
    ]
    assert clipped_commands(run, "dsc") == 6
    assert clipped_commands(run, "bc") is None
