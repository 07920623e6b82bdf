"""`sea bench`: the registry, tiny runs of each implemented benchmark and their JSON keys.

Only the keys and the shape of the results are checked, never a timing.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys

import pytest
from domain_coordinator import domain_id
from ros_helpers import ros_environment

from sea_bringup_scripts import bench, cli

TINY = {
    "timer": ["--timer-duration", "0.05", "--rt-priority", "0"],
    "step": ["--iterations", "30"],
    "sim": ["--duration", "0.05", "--repeats", "1"],
    "batch": ["--duration", "0.05", "--plants", "2"],
    "tune": ["--duration", "0.05", "--tune-trials", "2", "--tune-samples", "1"],
}


def run_bench(argv: list[str], tmp_path) -> list[dict]:
    out = tmp_path / "bench.json"
    assert cli.main(["bench", *argv, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_issue_benchmarks_are_registered_with_their_keys():
    assert list(bench.BENCHMARKS) == [
        "timer",
        "loop",
        "path",
        "step",
        "sim",
        "batch",
        "tune",
        "record",
    ]
    keys = {name: set(b.keys) for name, b in bench.BENCHMARKS.items()}
    assert keys["step"] == {"dsc_us_p50", "dsc_us_p99", "bc_us_p50", "bc_us_p99"}
    assert {"realtime_factor", "baseline_realtime_factor"} == keys["sim"]
    assert {"plants", "seconds"} == keys["batch"]
    assert {"rate_hz", "latency_ms_p99", "missed_fraction", "cpu_cores"} <= keys["loop"]
    assert {"messages_per_s", "lost", "read_messages_per_s"} == keys["record"]
    assert {"controller_step_us", "window_decode_and_hold_us", "window_encode_us"} <= keys["path"]
    assert {
        "in_process_evaluations_per_s",
        "local_cluster_evaluations_per_s",
        "two_workers_evaluations_per_s",
    } == keys["tune"]


@pytest.mark.parametrize("name", sorted(TINY))
def test_tiny_benchmark_reports_its_keys(name, tmp_path, capsys):
    (result,) = run_bench(["--only", name, *TINY[name]], tmp_path)
    assert result["benchmark"] == name and result["status"] == "ok"
    for key in bench.BENCHMARKS[name].keys:
        assert isinstance(result[key], (int, float)) and math.isfinite(result[key]), key
    assert name in capsys.readouterr().out


def test_sim_baseline_is_the_same_closed_loop(tmp_path):
    """solve_ivp and the compiled RK4 integrate one loop: their states agree closely."""
    (result,) = run_bench(["--only", "sim", *TINY["sim"]], tmp_path)
    assert result["baseline_max_state_difference"] < 1e-5


def test_timer_lateness_counts_every_tick_and_orders_its_percentiles():
    result = bench.timer_lateness(0.2, period_s=2e-3)
    assert result["ticks"] == 100
    assert 0.0 <= result["late_fraction"] <= 1.0
    # A tick cannot start before its deadline: the sleep ends at or after it.
    assert 0.0 <= result["late_ms_p50"] <= result["late_ms_p99"] <= result["late_ms_max"]


def test_benchmarks_not_written_yet_report_their_keys_as_null(monkeypatch):
    unwritten = bench.Benchmark("later", "not written yet", ("a", "b"))
    monkeypatch.setitem(bench.BENCHMARKS, unwritten.name, unwritten)
    (result,) = bench.run_benchmarks([unwritten.name], argparse.Namespace())
    assert result["status"] == "not implemented"
    assert result["a"] is None and result["b"] is None


def test_every_issue_benchmark_is_written():
    assert all(b.run is not None for b in bench.BENCHMARKS.values())


@pytest.mark.parametrize(("controller", "composed"), [("dsc", False), ("bc", True)])
def test_tiny_realtime_loop_and_record_report_their_keys(
    controller, composed, tmp_path, monkeypatch
):
    """Short realtime runs (real processes): the keys are there and sane, no timing bound."""
    with domain_id() as domain:
        for name, value in ros_environment(domain).items():
            monkeypatch.setenv(name, value)  # the in-process sea run reads its environment
        results = run_bench(
            ["--only", "loop,record", "--loop-duration", "0.5", "--record-duration", "0.5"]
            + ["--loop-controller", controller, "--domain-id", str(domain)]
            + (["--composed"] if composed else []),
            tmp_path,
        )
    loop, record = results
    assert loop["benchmark"] == "loop" and record["benchmark"] == "record"
    assert loop["composed"] is composed
    for key in ("rate_hz", "latency_ms_p50", "latency_ms_p99", "latency_ms_max", "cpu_cores"):
        assert math.isfinite(loop[key]) and loop[key] > 0, key
    assert loop["latency_ms_p50"] <= loop["latency_ms_p99"] <= loop["latency_ms_max"]
    assert 0.0 <= loop["missed_fraction"] <= 1.0
    assert loop["steps"] >= loop["commands"] > 0
    assert record["lost"] == 0
    assert record["messages_per_s"] > 0 and record["read_messages_per_s"] > 0


def test_path_times_every_piece_and_a_real_nodes_callback(tmp_path, monkeypatch):
    """The in-process path (a real dsc_node among it, in its own domain): every state answered."""
    with domain_id() as domain:
        for name, value in ros_environment(domain).items():
            monkeypatch.setenv(name, value)
        (result,) = run_bench(
            ["--only", "path", "--iterations", "20", "--domain-id", str(domain)], tmp_path
        )
    for key in bench.BENCHMARKS["path"].keys:
        assert math.isfinite(result[key]) and result[key] > 0, key
    assert result["controller_callback_us_p50"] <= result["controller_callback_us_p99"]
    # Each state of the 3 s run but the last window's gets its command (else it raises).
    assert result["controller_callbacks"] > 2900


def test_several_benchmarks_in_one_json(tmp_path):
    results = run_bench(["--only", "batch,step", *TINY["step"], *TINY["batch"]], tmp_path)
    assert [r["benchmark"] for r in results] == ["step", "batch"]  # registry order


def test_sea_bench_entry_point_rejects_an_unknown_benchmark():
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "bench", "--only", "nope"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "nope" in proc.stderr
