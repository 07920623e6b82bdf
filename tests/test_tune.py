"""`sea tune`: the sampled-loop check, the objective, the stored study and the command line."""

from __future__ import annotations

import json

import numpy as np
import optuna
import pytest
import yaml

from sea_bringup_scripts import cli, tune
from sea_bringup_scripts.cluster import dask_client, free_port
from sea_bringup_scripts.config import (
    build_experiment,
    load_config,
    physics_params,
    split_controller_params,
)
from sea_bringup_scripts.sampled_loop import linearise, spectral_radius
from sea_bringup_scripts.sim import run_case
from sea_bringup_scripts.simulation import closed_loop_sample
from sea_bringup_scripts.study import run_study
from sea_controller import NODE_NAMES, make_controller
from sea_controller.controller_node import parameter_decls
from sea_plant import SeaModel
from sea_plant.param_table import section_values
from sea_plant.validation import ParameterError

#: Short runs and few models keep each evaluation well under a second.
DURATION = 0.3
SAMPLES = 3
PNG = b"\x89PNG\r\n\x1a\n"
#: The hand-tuned gains the docs' example starts from (docs/paper_reproduction.md).
HAND = {"c1": 180.0, "c2": 170.0, "c3": 36.0, "c4": 215.0, "tau1": 0.015, "tau2": 0.003,
        "tau3": 0.0017, "delta_q": 0.2, "delta_theta": 0.1, "boundary_width": 0.5}  # fmt: skip
#: The docs' example of gains that fail the check (docs/paper_reproduction.md): equal gains.
EQUAL = {
    "c1": 60.0,
    "c2": 60.0,
    "c3": 60.0,
    "c4": 60.0,
    "tau1": 0.005,
    "tau2": 0.005,
    "tau3": 0.005,
}


@pytest.fixture(scope="module")
def config():
    return load_config("paper.yaml")


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=1) as c:  # one in-process worker: no process start-up
        yield c


def _gains(config, kind="dsc", **changes):
    return {**split_controller_params(config[NODE_NAMES[kind]])[1], **changes}


def _radius(config, error, **changes):
    plant = SeaModel(physics_params(config["plant_node"]))
    nominal = physics_params(config["plant_node"]).scaled(error)
    controller = make_controller("dsc", nominal, _gains(config, **changes))
    return spectral_radius(plant, controller, [1.2, 1.3])


def _kick_growth(config, error, changes, steps=100):
    """Growth of a 1e-6 kick off the held loop's fixed point after ``steps`` samples."""
    plant = SeaModel(physics_params(config["plant_node"]))
    nominal = physics_params(config["plant_node"]).scaled(error)
    controller = make_controller("dsc", nominal, _gains(config, **changes))
    z_star, jac = linearise(plant, controller, [1.2, 1.3])
    sample = closed_loop_sample(plant, controller, controller.state, 1e-3, 1)
    kick = 1e-6 * np.ones_like(z_star)
    z = z_star + kick
    for _ in range(steps):
        out = sample(z[:8].tolist(), [1.2, 1.3, 0.0, 0.0], z[8:].tolist(), 1e-3)
        z = np.array(out[2:])
    predicted = np.linalg.matrix_power(jac, steps) @ kick
    return float(np.linalg.norm(z - z_star) / np.linalg.norm(kick)), float(
        np.linalg.norm(predicted) / np.linalg.norm(kick)
    )


def test_sampled_loop_check_matches_the_docs_example(config):
    # docs/paper_reproduction.md: the hand-tuned gains pass at +-20 %, equal gains fail at +20 %
    assert _radius(config, 0.0, **HAND) < 0.99 and _radius(config, 0.2, **HAND) < 0.99
    assert _radius(config, 0.2, **EQUAL) > 1.0
    # and the hand-tuned gains fail at +50 %, where they diverge (docs/robustness.md)
    assert _radius(config, 0.5, **HAND) > 1.0


def test_spectral_radius_predicts_growth_and_decay(config):
    # the Jacobian's powers predict what the nonlinear loop does with a small kick
    for error, changes in ((0.0, {}), (0.5, EQUAL)):
        measured, predicted = _kick_growth(config, error, changes)
        np.testing.assert_allclose(measured, predicted, rtol=0.05)
    # (non-normal: a kick grows some 40-fold before it decays; 400 samples are past that)
    assert _radius(config, 0.0) < 1.0 and _kick_growth(config, 0.0, {}, 400)[0] < 1e-2
    assert _radius(config, 0.5, **EQUAL) > 1.0 and _kick_growth(config, 0.5, EQUAL, 400)[0] > 1e2


def _spec(config, **kw):
    return tune.make_spec(config, "dsc", 0.2, SAMPLES, 3, duration=DURATION, **kw)


def test_rejected_candidate_is_not_simulated(config):
    out = tune.evaluate(
        _spec(config),
        {
            "c1": 60.0,
            "c2": 60.0,
            "c3": 60.0,
            "c4": 60.0,
            "tau1": 0.005,
            "tau2": 0.005,
            "tau3": 0.005,
        },
    )
    assert out["rejected"] and not out["feasible"]
    assert out["objective"] == tune.REJECTED + out["spectral_radius"]
    assert out["mean_error_rad"] is None and out["stable"] is None


def test_objective_is_the_mean_error_over_the_study_models(config):
    spec = _spec(config)
    out = tune.evaluate(spec, {})
    study = run_study(config, ["dsc"], spec.error, SAMPLES, spec.seed, duration=DURATION)
    err = study["results"]["dsc"]["per_sample"]["max_error_rad"]
    assert out["feasible"] and out["stable"] == SAMPLES
    np.testing.assert_allclose(out["objective"], np.mean(err), rtol=1e-12)
    np.testing.assert_allclose(out["worst_error_rad"], max(err), rtol=1e-12)
    assert out["max_torque_Nm"] == pytest.approx(study["results"]["dsc"]["max_torque_Nm"]["max"])


def test_a_failed_constraint_counts_the_failing_models(config):
    out = tune.evaluate(_spec(config, max_variation=1e-3), {})  # no run varies this little
    assert not out["feasible"] and out["objective"] == tune.FAILED + 1.0
    out = tune.evaluate(_spec(config, torque_limit=1e-3), {})
    assert out["objective"] == tune.FAILED + 1.0


def test_targets_are_the_single_runs_of_sea_sim_and_a_missed_one_counts(config):
    """A target's errors are those of the param-error run (sea sim); a feasible candidate's
    J stays the random models' mean; one missed of two adds half of 1/2 (OBJECTIVE)."""
    plain = tune.evaluate(_spec(config), {})
    wide = ((0.2, (1.0,)), (-0.3, (1.0, 1.0)))
    out = tune.evaluate(_spec(config, targets=wide), {})
    for (error, _), errors in zip(wide, out["target_errors_rad"], strict=True):
        metrics = run_case(config, "dsc", "param-error", error, DURATION)[2]
        np.testing.assert_allclose(errors, metrics["max_abs_error"], rtol=1e-12)
    assert out["feasible"] and out["targets_met"] == 2
    assert out["objective"] == plain["objective"] and out["stable"] == plain["stable"]
    tight = ((0.2, (1.0,)), (-0.3, (1.0, 1e-9)))  # joint 2's bound no run meets
    out = tune.evaluate(_spec(config, targets=tight), {})
    assert not out["feasible"] and out["targets_met"] == 1
    assert out["objective"] == tune.FAILED + (0.0 + 1 / 2) / 2


@pytest.mark.parametrize(
    "target", [(0.2, (1.0, 1.0, 1.0)), (1.0, (1.0,)), (0.2, (0.0,)), (-1.0, (1.0,))]
)
def test_bad_target_is_refused(config, target):
    with pytest.raises(ParameterError, match="target"):
        _spec(config, targets=(target,))


def test_pareto_front():
    points = [(1.0, 5.0), (2.0, 2.0), (3.0, 3.0), (4.0, 1.0), (2.0, 2.5)]
    assert tune.pareto_front(points) == [0, 1, 3]


def _trials(storage):
    study = optuna.load_study(study_name="sea-tune-dsc", storage=storage)
    return study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))


def test_second_tune_adds_trials_and_an_interrupted_one_resumes(config, client, tmp_path):
    spec, storage = _spec(config), f"sqlite:///{tmp_path / 's.db'}"
    first = tune.run_tune(spec, 3, client, storage, batch=2)
    assert first["evaluations"] == 3 and first["trials_stored"] == 3
    # the first trial of a new study is the configuration's own gains
    assert first["trials"][0]["params"]["c2"] == _gains(config)["c2"]
    # an interrupted tune: a trial asked and never told
    study = optuna.load_study(study_name="sea-tune-dsc", storage=storage)
    lost = study.ask(tune.distributions(tune.search_space("dsc", 1e-3)))
    second = tune.run_tune(spec, 2, client, storage, batch=2)
    assert second["evaluations"] == 2 and second["trials_stored"] == 5
    complete = _trials(storage)
    assert len(complete) == 5 and len({t.number for t in complete}) == 5
    assert lost.params in [t.params for t in complete]  # evaluated again, with its parameters
    assert len(second["workers"]) == 2


def test_stored_study_of_other_settings_is_refused(config, client, tmp_path):
    storage = f"sqlite:///{tmp_path / 's.db'}"
    tune.run_tune(_spec(config), 1, client, storage)
    other = tune.make_spec(config, "dsc", 0.3, SAMPLES, 3, duration=DURATION)
    with pytest.raises(tune.ParameterError, match="differs in error"):
        tune.run_tune(other, 1, client, storage)


def test_same_seed_same_trials(config, client, tmp_path):
    runs = [
        tune.run_tune(_spec(config), 4, client, f"sqlite:///{tmp_path / f'{i}.db'}", batch=2)
        for i in range(2)
    ]
    assert [t["params"] for t in runs[0]["trials"]] == [t["params"] for t in runs[1]["trials"]]
    objectives = [[t["figures"]["objective"] for t in r["trials"]] for r in runs]
    assert objectives[0] == objectives[1]


def test_sea_tune_writes_a_config_the_other_commands_take(tmp_path, capsys):
    out, js, png = tmp_path / "t.yaml", tmp_path / "t.json", tmp_path / "t.png"
    args = ["tune", "--trials", "3", "--samples", "2", "--duration", str(DURATION),
            "--batch", "3", "--output", str(out), "--json", str(js), "--plot", str(png),
            "--no-progress", "--error", "0.2"]  # fmt: skip
    assert cli.main(args) == 0
    assert (tmp_path / "t.optuna.db").is_file()  # the default storage, next to the output
    result = json.loads(js.read_text())
    assert result["evaluations"] == 3 and len(result["workers"]) == 3
    assert all(w.startswith("tcp://") or w.startswith("inproc://") for w in result["workers"])
    assert set(result["best"]["figures"]) >= {"objective", "stable", "mean_error_rad"}
    assert png.read_bytes().startswith(PNG)
    text = out.read_text()
    assert text.startswith("# Tuned by `sea tune`") and "Objective: J = mean" in text
    tuned = load_config(out)
    section = tuned["dsc_node"]
    for name, value in result["best"]["gains"].items():
        assert section[name] == value
    exp = build_experiment(tuned, "dsc")
    assert exp.controller.gains.to_dict()["c1"] == result["best"]["gains"]["c1"]
    # the same file for a node's --params-file: plain ROS 2 parameter YAML, floats as floats
    tree = yaml.safe_load(text)
    assert all(isinstance(tree["dsc_node"]["ros__parameters"][k], float) for k in ("c1", "tau1"))
    decls = parameter_decls("dsc")  # every key is one the node declares, every value in range
    assert set(section) <= {d.name for d in decls}
    values = section_values(decls, section)
    assert all(values[k] == v for k, v in result["best"]["gains"].items())
    capsys.readouterr()
    assert cli.main(["sim", "--config", str(out), "--duration", "0.1"]) == 0
    assert cli.main(["study", "--config", str(out), "--controllers", "dsc", "--samples", "2",
                     "--duration", "0.1", "--no-progress"]) == 0  # fmt: skip


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--controller", "pid"], "'controller': 'pid'"),
        (["--error", "1.0"], "'error': 1.0"),
        (["--error", "-0.1"], "'error': -0.1"),
        (["--trials", "0"], "'trials': 0"),
        (["--samples", "0"], "'samples': 0"),
        (["--sampler", "grid"], "'sampler': 'grid'"),
        (["--config", "BROKEN"], "broken.yaml: not a YAML file"),
        (["--scheduler", "UNREACHABLE"], "'scheduler'"),
        (["--target", "0.2"], "'target': '0.2'"),
        (["--target", "0.2:x"], "'target': '0.2:x'"),
        (["--target=-0.5:0.05,0.05,0.05"], "'target': [0.05, 0.05, 0.05]"),
    ],
)
def test_bad_input_is_one_line(option, message, tmp_path, capsys):
    broken = tmp_path / "broken.yaml"
    broken.write_text("plant_node: {ros__parameters: {link_mass: [1, 2]\n")
    option = [
        str(broken) if o == "BROKEN" else f"tcp://127.0.0.1:{free_port()}" if o == "UNREACHABLE"
        else o
        for o in option
    ]  # fmt: skip
    code = cli.main(["tune", "--no-progress", "--duration", "0.1", "--samples", "1",
                     "--trials", "1", "--json", str(tmp_path / "t.json"), *option])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith("sea tune: error:") and message in err[0]
