"""`sea study`: Monte Carlo and error sweeps of all three controllers on the batch simulator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sea_bringup_scripts import cli
from sea_bringup_scripts.config import build_experiment, load_config, physics_params
from sea_bringup_scripts.simulation import simulate
from sea_bringup_scripts.study import (
    DEFAULT_MAX_ERROR_RAD,
    STABLE_DEFINITION,
    perturbed_params,
    run_members,
    run_study,
    run_sweep,
    sweep_levels,
)
from sea_controller import make_controller

KINDS = ["dsc", "bc", "adaptive"]
SAMPLES = 8
DURATION = 0.5
#: At +-60 % error 2 of the 8 DSC-BC draws of seed 3 diverge within 0.5 s with paper.yaml's
#: gains (with the hand-tuned ones several of seed 0 did, the issue's example).
DIVERGING = {"error": 0.6, "seed": 3}
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def config():
    return load_config(None)


def study(config, kinds=KINDS, error=0.3, seed=1, **kwargs):
    return run_study(config, kinds, error, SAMPLES, seed, duration=DURATION, **kwargs)


@pytest.mark.parametrize("kind", KINDS)
def test_study_members_equal_single_runs(config, kind):
    """Sample i of the study is `simulate` of the true plant with the i-th drawn model."""
    result = study(config, [kind])["results"][kind]["per_sample"]
    rng = np.random.default_rng(1)
    exp = build_experiment(config, kind, None, DURATION)
    true = physics_params(config["plant_node"])
    for i in range(2):  # the draws are sequential: sample i follows samples 0..i-1
        nominal, _ = perturbed_params(true, 0.3, rng)
        ctrl = make_controller(kind, nominal, exp.controller.gains.to_dict(), exp.dt)
        run = simulate(exp.plant, ctrl, exp.reference, DURATION, exp.x0, exp.dt, exp.substeps)
        assert result["max_error_rad"][i] == pytest.approx(np.abs(run.error).max(), rel=1e-9)
        assert result["max_torque_Nm"][i] == pytest.approx(np.abs(run.u).max(), rel=1e-9)


def test_summaries_follow_the_stable_definition(config):
    out = study(config)
    for kind in KINDS:
        r = out["results"][kind]
        err = np.array(r["per_sample"]["max_error_rad"])
        torque = np.array(r["per_sample"]["max_torque_Nm"])
        stable = np.isfinite(torque) & (err < DEFAULT_MAX_ERROR_RAD)
        assert r["per_sample"]["stable"] == stable.tolist()
        assert r["stable"] == stable.sum() and r["stable_fraction"] == pytest.approx(stable.mean())
        for key, values in (("max_error_rad", err), ("max_torque_Nm", torque)):
            q = r[key]
            assert q["median"] <= q["p95"] <= q["max"] == values.max()
            assert q["median"] in values.tolist()  # an order statistic, not an interpolation
    limited = study(config, torque_limit=1e-3)
    assert all(limited["results"][k]["stable"] == 0 for k in KINDS)


def test_seeds_reproduce_the_draws(config):
    first = study(config, ["dsc"], seed=5)
    again = study(config, ["dsc"], seed=5)
    other = study(config, ["dsc"], seed=6)
    assert again["results"] == first["results"]
    assert again["parameter_errors"] == first["parameter_errors"]
    assert other["parameter_errors"] != first["parameter_errors"]


def test_a_diverging_member_is_counted_not_fatal(config):
    out = study(config, ["dsc"], **DIVERGING)["results"]["dsc"]
    err = np.array(out["per_sample"]["max_error_rad"])
    diverged = ~np.isfinite(err)
    assert diverged.any() and not diverged.all()
    assert not np.array(out["per_sample"]["stable"])[diverged].any()
    assert math.isinf(out["max_error_rad"]["max"])


def test_a_diverging_member_leaves_the_others_alone(config):
    exp = build_experiment(config, "dsc", None, DURATION)
    true = physics_params(config["plant_node"])
    bad, good = true.scaled(2.0), true.scaled(0.1)  # +200 %: DSC-BC's loop gain x 9
    err, torque, tv = run_members(exp, "dsc", [bad, good], None)
    alone_err, alone_torque, alone_tv = run_members(exp, "dsc", [good], None)
    assert math.isinf(err[0]) and math.isinf(torque[0]) and math.isinf(tv[0])
    np.testing.assert_allclose(
        [err[1], torque[1], tv[1]], [alone_err[0], alone_torque[0], alone_tv[0]], rtol=1e-12
    )


def test_sweep_rows_are_studies_at_each_level(config):
    sweep = run_sweep(config, KINDS, [0.0, 0.4], SAMPLES, 2, duration=DURATION)
    assert sweep["settings"]["levels"] == [0.0, 0.4]
    for kind in KINDS:
        exact, wrong = sweep["results"][kind]
        assert (exact["error"], wrong["error"]) == (0.0, 0.4)
        # no error: every draw is the true model, so every run is the same run
        assert exact["max_error_rad"]["median"] == exact["max_error_rad"]["max"]
        single = study(config, [kind], error=0.4, seed=2)["results"][kind]
        single.pop("per_sample")
        assert {k: v for k, v in wrong.items() if k != "error"} == single


def test_sweep_levels_parse_inclusive_ranges():
    levels = sweep_levels("0:0.6:0.05")
    assert len(levels) == 13 and levels[0] == 0.0 and levels[-1] == pytest.approx(0.6)
    np.testing.assert_allclose(np.diff(levels), 0.05)
    assert sweep_levels("0.2:0.2:0.1") == [0.2]
    for bad in ("0:0.6", "a:b:c", "0:0.6:0", "0.5:0.1:0.1", "0:1.2:0.1"):
        with pytest.raises(ValueError, match="sweep"):
            sweep_levels(bad)


def run_cli(tmp_path, *options):
    out, png = tmp_path / "study.json", tmp_path / "study.png"
    argv = ["study", "--samples", str(SAMPLES), "--duration", str(DURATION), "--no-progress"]
    assert cli.main([*argv, "--json", str(out), "--plot", str(png), *options]) == 0
    assert png.read_bytes()[: len(PNG)] == PNG
    return json.loads(out.read_text())


def test_cli_study_writes_json_and_png(tmp_path, capsys):
    options = ["--controllers", "dsc,adaptive", "--error", str(DIVERGING["error"])]
    options += ["--seed", str(DIVERGING["seed"])]
    data = run_cli(tmp_path, *options)
    printed = capsys.readouterr().out
    assert "dsc" in printed and "adaptive" in printed
    assert set(data) == {"settings", "results", "parameter_errors"}
    s = data["settings"]
    assert s["stable_definition"] == STABLE_DEFINITION and s["torque_limit_Nm"] is None
    assert (s["error"], s["samples"], s["seed"], s["max_error_rad"]) == (
        DIVERGING["error"],
        SAMPLES,
        DIVERGING["seed"],
        DEFAULT_MAX_ERROR_RAD,
    )
    for r in data["results"].values():
        assert set(r) == {
            "samples",
            "stable",
            "stable_fraction",
            "max_error_rad",
            "max_torque_Nm",
            "per_sample",
        }
        assert set(r["max_error_rad"]) == set(r["max_torque_Nm"]) == {"median", "p95", "max"}
    assert None in data["results"]["dsc"]["per_sample"]["max_error_rad"]  # diverged: null


def test_cli_sweep_writes_json_and_png(tmp_path, capsys):
    data = run_cli(tmp_path, "--controllers", "bc,adaptive", "--sweep", "0.1:0.2:0.1")
    assert "adaptive +-20%" in capsys.readouterr().out
    assert data["settings"]["levels"] == [0.1, 0.2]
    assert set(data["results"]) == {"bc", "adaptive"}
    assert [r["error"] for r in data["results"]["bc"]] == [0.1, 0.2]


@pytest.mark.parametrize(
    ("option", "value"), [("--sweep", "0:0.6"), ("--torque-limit", "-1"), ("--max-error", "0")]
)
def test_cli_rejects_bad_options(option, value, capsys):
    argv = ["study", "--no-progress", "--duration", "0.1", "--samples", "2", option, value]
    assert cli.main(argv) == 2
    assert option.lstrip("-").split("-")[0] in capsys.readouterr().err
