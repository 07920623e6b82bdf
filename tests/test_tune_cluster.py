"""`sea tune` and `sea study` on a real Dask cluster: `dask scheduler` and two `dask worker`s.

The cluster runs on loopback (127.0.0.1) on free ports, started as a user starts one
(README, Cluster) by :func:`sea_bringup_scripts.cluster.spawned_cluster`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest

from sea_bringup_scripts import tune
from sea_bringup_scripts.cluster import dask_client, spawned_cluster
from sea_bringup_scripts.config import load_config
from sea_bringup_scripts.study import run_study

DURATION = 0.3
SAMPLES = 3


@pytest.fixture(scope="module")
def config():
    return load_config("paper.yaml")


@pytest.fixture(scope="module")
def cluster():
    with spawned_cluster(2) as c:
        yield c


def _spec(config, duration=DURATION):
    return tune.make_spec(config, "dsc", 0.2, SAMPLES, 5, duration=duration)


def test_two_workers_run_evaluations_and_equal_a_local_run(config, cluster, tmp_path):
    with dask_client(cluster.address) as client:
        workers = set(client.scheduler_info(n_workers=-1)["workers"])
        remote = tune.run_tune(_spec(config), 6, client, f"sqlite:///{tmp_path / 'r.db'}", batch=6)
    with dask_client(workers=1) as client:
        local = tune.run_tune(_spec(config), 6, client, f"sqlite:///{tmp_path / 'l.db'}", batch=6)
    assert set(remote["workers"]) == workers and len(workers) == 2
    assert remote["evaluations"] == 6 and len(remote["workers"]) == 6
    for key in ("best", "trials_stored"):
        a, b = remote[key], local[key]
        if key == "best":
            a, b = {**a, "figures": None}, {**b, "figures": None}
        assert a == b
    drop = ("worker", "seconds")
    assert [{k: v for k, v in t["figures"].items() if k not in drop} for t in remote["trials"]] == [
        {k: v for k, v in t["figures"].items() if k not in drop} for t in local["trials"]
    ]
    assert [t["params"] for t in remote["trials"]] == [t["params"] for t in local["trials"]]


def test_sea_study_scheduler_splits_the_monte_carlo(config, cluster):
    here = run_study(config, ["dsc", "bc"], 0.3, 8, 2, duration=DURATION)
    with dask_client(cluster.address) as client:
        there = run_study(config, ["dsc", "bc"], 0.3, 8, 2, duration=DURATION, client=client)
        assert len(client.scheduler_info(n_workers=-1)["workers"]) == 2
    for kind in ("dsc", "bc"):
        a, b = here["results"][kind]["per_sample"], there["results"][kind]["per_sample"]
        np.testing.assert_allclose(a["max_error_rad"], b["max_error_rad"], rtol=1e-12)
        np.testing.assert_allclose(a["max_torque_Nm"], b["max_torque_Nm"], rtol=1e-12)
        assert a["stable"] == b["stable"]


def _complete(storage: str) -> list:
    try:
        study = optuna.load_study(study_name="sea-tune-dsc", storage=storage)
    except KeyError:  # not created yet
        return []
    return study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))


def test_a_worker_killed_mid_tune_loses_no_trial(tmp_path):
    # Enough trials that the tune cannot end between two polls: a candidate the sampled-loop
    # check rejects takes no time, and 6 trials once all ended within one 0.1 s poll (CI).
    trials = 16
    storage = f"sqlite:///{tmp_path / 'k.db'}"
    with spawned_cluster(2) as cluster:
        env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        command = [
            str(Path(sys.executable).with_name("sea")), "tune", "--scheduler", cluster.address,
            "--storage", storage, "--trials", str(trials), "--batch", "2", "--samples", "2",
            "--duration", "0.5", "--error", "0.2", "--json", str(tmp_path / "k.json"),
            "--no-progress",
        ]  # fmt: skip
        tune_run = subprocess.Popen(command, env=env, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 120
            while len(_complete(storage)) < 1 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert len(_complete(storage)) < trials, "the tune ended before the kill"
            cluster.kill_worker(0)  # both workers are busy: the batch holds two evaluations
            _, err = tune_run.communicate(timeout=180)
        finally:
            if tune_run.poll() is None:
                tune_run.kill()
    assert tune_run.returncode == 0, err
    complete = _complete(storage)
    assert sorted(t.number for t in complete) == list(range(trials))  # each trial once
    study = optuna.load_study(study_name="sea-tune-dsc", storage=storage)
    assert len(study.trials) == trials  # nothing failed, nothing asked twice
    result = json.loads((tmp_path / "k.json").read_text())
    assert result["evaluations"] == trials and len(set(result["workers"])) == 2
