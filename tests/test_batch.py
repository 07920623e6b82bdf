"""The batch simulator (M arms at once equal M single runs) and `sea study` on top of it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sea_bringup_scripts import cli
from sea_bringup_scripts.config import load_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.simulation import batch_metrics, simulate, simulate_batch
from sea_bringup_scripts.study import (
    DEFAULT_MAX_ERROR_RAD,
    PERTURBED,
    perturbed_params,
    run_study,
)
from sea_controller import make_controller
from sea_plant import SeaModel, SeaParams
from sea_trajectory import make_profile

PROFILE = make_profile("nonic", [0.0, 0.0], [1.0, 1.2], duration=0.25)
DURATION = 0.3


def perturbed(rng: np.random.Generator, count: int) -> list[SeaParams]:
    return [SeaParams().scaled(e) for e in rng.uniform(-0.3, 0.3, count)]


@pytest.mark.parametrize("kind", ["dsc", "bc", "adaptive"])
@pytest.mark.parametrize("side", ["controller", "plant", "both"])
def test_a_batch_equals_single_runs(kind, side, rng):
    """Member i of the batch is `simulate` of plant i with controller i, to 1e-9."""
    m = 3
    nominal = perturbed(rng, m) if side in ("controller", "both") else [SeaParams()] * m
    plants = perturbed(rng, m) if side in ("plant", "both") else [SeaParams()] * m
    batch_plant = SeaModel(plants) if side != "controller" else SeaModel(SeaParams())
    batch_nominal = nominal if side != "plant" else SeaParams()
    x0 = batch_plant.held_state(np.zeros(batch_plant.batch_shape + (2,)))
    batch = simulate_batch(
        batch_plant, make_controller(kind, batch_nominal, {}, 1e-3), PROFILE, DURATION, x0
    )
    metrics = batch_metrics(batch)
    assert batch.x.shape == (batch.t.size, m, 8) and batch.u.shape == (batch.t.size, m, 2)
    for i in range(m):
        plant = SeaModel(plants[i])
        single = simulate(
            plant,
            make_controller(kind, nominal[i], {}, 1e-3),
            PROFILE,
            DURATION,
            plant.held_state([0.0, 0.0]),
        )
        np.testing.assert_allclose(batch.x[:, i], single.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.u[:, i], single.u, rtol=0, atol=1e-9)
        for key, value in run_metrics(single.error, single.u).items():
            np.testing.assert_allclose(metrics[key][i], value, rtol=1e-9, atol=1e-12)


def test_members_differ_when_their_models_do(rng):
    """Not M copies of one run: different nominal models give different torques."""
    plant = SeaModel(SeaParams())
    ctrl = make_controller("dsc", perturbed(rng, 2), {}, 1e-3)
    result = simulate_batch(plant, ctrl, PROFILE, DURATION, plant.held_state([0.0, 0.0]))
    assert np.abs(result.u[:, 0] - result.u[:, 1]).max() > 1e-3


def test_a_batch_needs_one_batch_dimension():
    plant = SeaModel(SeaParams())
    ctrl = make_controller("dsc", SeaParams(), {}, 1e-3)
    with pytest.raises(ValueError, match="batch"):
        simulate_batch(plant, ctrl, PROFILE, DURATION, plant.held_state([0.0, 0.0]))


def test_progress_counts_every_sample():
    plant = SeaModel(SeaParams())
    ctrl = make_controller("dsc", [SeaParams(), SeaParams().scaled(0.1)], {}, 1e-3)
    counts: list[int] = []
    result = simulate_batch(
        plant, ctrl, PROFILE, DURATION, plant.held_state([0.0, 0.0]), progress=counts.append
    )
    assert sum(counts) == result.t.size


# -- sea study -------------------------------------------------------------------------------
def test_perturbed_parameters_stay_within_the_error_bound(rng):
    base = SeaParams(link_inertia=[0.01, 0.02])
    for vary in (False, True):
        for _ in range(50):
            p, rel = perturbed_params(base, 0.3, rng, vary_motor_inertia=vary)
            for name in PERTURBED:
                ratio = np.array(getattr(p, name)) / np.array(getattr(base, name))
                if name != "link_com":  # the centre of mass may be clipped to its link
                    np.testing.assert_allclose(ratio, 1.0 + np.array(rel[name]), rtol=1e-12)
                assert np.all(np.abs(ratio - 1.0) <= 0.3 + 1e-12)
            assert np.all(np.array(p.link_com) <= np.array(p.link_length))
            assert (p.motor_inertia != base.motor_inertia) == vary
            assert p.gravity == base.gravity


def small_study(**kwargs):
    options = {"samples": 4, "seed": 3, "duration": 0.3, **kwargs}
    return run_study(load_config(None), ["dsc", "bc"], 0.2, **options)


def test_study_reports_each_controller_on_the_same_samples():
    study = small_study()
    assert len(study["parameter_errors"]) == 4
    for kind in ("dsc", "bc"):
        r = study["results"][kind]
        per = r["per_sample"]
        assert all(len(v) == 4 for v in per.values())
        err, torque = np.array(per["max_error_rad"]), np.array(per["max_torque_Nm"])
        stable = (err < DEFAULT_MAX_ERROR_RAD) & np.isfinite(torque)
        assert per["stable"] == stable.tolist()
        assert r["stable_fraction"] == pytest.approx(stable.mean())
        for key in ("max_error_rad", "max_torque_Nm"):
            q = r[key]
            assert q["median"] <= q["p95"] <= q["max"] == max(per[key])
    assert small_study()["results"] == study["results"]  # the seed fixes the draws
    assert small_study(seed=4)["parameter_errors"] != study["parameter_errors"]


def test_study_thresholds_define_stability():
    strict = small_study(max_error=1e-9)
    loose = small_study(max_error=1e3, torque_limit=1e6)
    for kind in ("dsc", "bc"):
        assert strict["results"][kind]["stable"] == 0
        assert loose["results"][kind]["stable"] == 4


def test_sea_study_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "study.json"
    argv = ["study", "--samples", "3", "--duration", "0.2", "--no-progress", "--json", str(out)]
    assert cli.main([*argv, "--controllers", "dsc"]) == 0
    assert "dsc" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert set(data["results"]) == {"dsc"}
    assert data["settings"]["samples"] == 3 and data["settings"]["vary_motor_inertia"] is False


@pytest.mark.parametrize(
    ("option", "value", "name"),
    [("--error", "1.5", "error"), ("--samples", "0", "samples"), ("--controllers", "xx", "xx")],
)
def test_sea_study_rejects_bad_options(option, value, name, capsys):
    assert cli.main(["study", "--no-progress", "--duration", "0.1", option, value]) == 2
    assert name in capsys.readouterr().err
