"""Namespaces (issue 14 item 6): config sections in every ROS spelling, and several arms.

A parameter file's sections apply as rcl applies them (``/**/dsc_node``, ``/arm1/dsc_node``,
``/**``), and a plain ``dsc_node`` in any namespace (``sea run --namespace`` gives the nodes a
copy keyed ``/**/dsc_node``). Two lockstep arms in different namespaces of one domain each
have their own ``<namespace>/clock`` and each reproduces ``sea sim``.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import yaml
from domain_coordinator import domain_id
from ros_helpers import ros_environment
from test_bringup import RUN_TIMEOUT_S, offline, paper_config, run_args

from sea_bringup_scripts.analyze import analyze_bag
from sea_bringup_scripts.bag_reader import BagReader
from sea_bringup_scripts.config import build_experiment, config_dir, load_config
from sea_bringup_scripts.plan import check_namespace, plan_run
from sea_plant.validation import ParameterError

DURATION_S = 0.5


def rewritten(tmp_path, key):
    """paper.yaml with every section key ``name`` written ``key(name)``."""
    tree = yaml.safe_load((config_dir() / "paper.yaml").read_text())
    path = tmp_path / "keys.yaml"
    path.write_text(yaml.safe_dump({key(k): v for k, v in tree.items()}))
    return path


@pytest.mark.parametrize(
    "key",
    [lambda k: f"/**/{k}", lambda k: f"/{k}", lambda k: k],
    ids=["wildcard", "absolute", "plain"],
)
@pytest.mark.parametrize("controller", ["dsc", "bc", "adaptive"])
def test_every_section_spelling_gives_the_same_experiment(tmp_path, key, controller):
    plain = load_config(config_dir() / "paper.yaml")
    assert load_config(rewritten(tmp_path, key)) == plain
    exp = build_experiment(load_config(rewritten(tmp_path, key)), controller)
    ref = build_experiment(plain, controller)
    assert exp.nominal == ref.nominal and exp.dt == ref.dt and exp.duration == ref.duration
    np.testing.assert_array_equal(exp.x0, ref.x0)


def test_sections_apply_by_namespace_in_file_order(tmp_path):
    path = tmp_path / "ns.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "/**": {"ros__parameters": {"use_sim_time": False}},
                "plant_node": {"ros__parameters": {"gravity": 9.81, "substeps": 1}},
                "/arm1/plant_node": {"ros__parameters": {"gravity": 1.62}},
                "/*/plant_node": {"ros__parameters": {"substeps": 2}},
            },
            sort_keys=False,
        )
    )
    root = load_config(path)
    arm1 = load_config(path, "/arm1")
    arm2 = load_config(path, "/arm2")
    deep = load_config(path, "/a/b")
    assert root["plant_node"] == {"use_sim_time": False, "gravity": 9.81, "substeps": 1}
    assert arm1["plant_node"] == {"use_sim_time": False, "gravity": 1.62, "substeps": 2}
    assert arm2["plant_node"] == {"use_sim_time": False, "gravity": 9.81, "substeps": 2}
    assert deep["plant_node"] == {"use_sim_time": False, "gravity": 9.81, "substeps": 1}
    assert arm1["dsc_node"] == {"use_sim_time": False}  # only /** applies


@pytest.mark.parametrize("bad", ["arm 1", "/1arm", "/arm-1", "a//b/ü"])
def test_bad_namespace_is_refused(bad):
    with pytest.raises(ParameterError, match="namespace"):
        check_namespace(bad)


def test_namespaced_lockstep_plan_has_its_own_clock(tmp_path):
    plan = plan_run("dsc", "lockstep", tmp_path / "b.mcap", namespace="arm1/")
    assert plan.namespace == "/arm1"
    for node in plan.nodes.values():
        assert node.remappings == (("/clock", "/arm1/clock"),)
    topics = plan.nodes["sea_recorder"].parameters["topics"]
    assert "/arm1/plant_node/transition_event" in topics
    # Real time has no /clock; the root namespace keeps the absolute one.
    for plan in (
        plan_run("dsc", "realtime", "b.mcap", namespace="/a"),
        plan_run("dsc", "lockstep", "b.mcap"),
    ):
        assert all(not n.remappings for n in plan.nodes.values())


def test_two_lockstep_arms_in_one_domain_each_reproduce_sea_sim(tmp_path):
    """Two arms side by side in one domain, /arm1 (DSC-BC, plain sections) and /arm2 (BC,
    sections keyed /**/name): neither deadlocks on the other's clock, each equals sea sim."""
    (tmp_path / "arm1").mkdir()
    arms = {
        "/arm1": ("dsc", paper_config(tmp_path / "arm1")),
        "/arm2": ("bc", rewritten(tmp_path, lambda k: f"/**/{k}")),
    }
    runs = {}
    with domain_id() as domain:
        for ns, (controller, config) in arms.items():
            folder = tmp_path / ns.strip("/")
            folder.mkdir(exist_ok=True)
            bag = folder / "run.mcap"
            argv = run_args(bag, config, controller, "lockstep", DURATION_S, domain)
            runs[ns] = (
                bag,
                subprocess.Popen(
                    [*argv, "--namespace", ns],
                    env=ros_environment(domain),
                    cwd=folder,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
            )
        outputs = {}
        try:
            for ns, (_bag, process) in runs.items():
                outputs[ns] = process.communicate(timeout=RUN_TIMEOUT_S)
        finally:
            for _bag, process in runs.values():
                if process.poll() is None:
                    process.kill()
    for ns, (bag, process) in runs.items():
        out, err = outputs[ns]
        assert process.returncode == 0, f"{ns}\n{out}\n{err}"
        controller, config = arms[ns]
        _exp, sim = offline(config, controller, DURATION_S)
        analysis = analyze_bag(bag, DURATION_S)
        assert analysis.steps.head == 0 and analysis.steps.gaps == [], out
        np.testing.assert_allclose(analysis.trace.q, sim.q, rtol=0, atol=1e-6)
        np.testing.assert_allclose(analysis.trace.u, sim.u, rtol=1e-6, atol=1e-6)
        assert "plant_node: activate -> active" in out, out
        with BagReader(bag) as reader:
            assert f"{ns}/clock" in reader.topics and f"{ns}/joint_states" in reader.topics
