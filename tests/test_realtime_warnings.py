"""What `sea run` says of a real-time run that fell short of its lockstep twin (issue 10)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from loop_bags import write_loop_mcap

from sea_bringup_scripts.analyze import analyze_bag, clipped_commands, realtime_warnings
from sea_bringup_scripts.run_data import DiagnosticRecord, RunData
from sea_controller.loop_stats import KEY_CLIPPED_MAGNITUDE, KEY_CLIPPED_RATE

LOCKSTEP = np.array([5e-5, 9e-5])


def analysis_with(tmp_path, rng, error, clipped):
    analysis = analyze_bag(write_loop_mcap(tmp_path / "run.mcap", 50, rng), controller="dsc")
    metrics = {**analysis.metrics, "max_abs_error": list(error)}
    return dataclasses.replace(analysis, metrics=metrics, clipped_commands=clipped)


def test_a_run_that_tracks_as_lockstep_gets_no_warning(tmp_path, rng):
    assert realtime_warnings(analysis_with(tmp_path, rng, 2.9 * LOCKSTEP, 0), LOCKSTEP) == []
    assert realtime_warnings(analysis_with(tmp_path, rng, LOCKSTEP, None), LOCKSTEP) == []


def test_clipped_torque_and_three_times_the_error_are_warned(tmp_path, rng):
    (clip,) = realtime_warnings(analysis_with(tmp_path, rng, LOCKSTEP, 7), LOCKSTEP)
    assert "7 torque commands were clipped" in clip
    (error,) = realtime_warnings(analysis_with(tmp_path, rng, [4e-5, 3.1 * 9e-5], 0), LOCKSTEP)
    assert "exceeds 3 x the lockstep run's" in error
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
