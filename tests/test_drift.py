"""Regression tests of issue 11 item 7: copies that drifted apart, each now one source.

- ``sea sim``/``sea study`` and the trajectory node build the reference through one function
  (:func:`sea_trajectory.schedule.schedule_from_values`): every trajectory option means the
  same offline and in the node; a lockstep ``sea run`` of every shipped config, and of one
  with every trajectory option, is the offline run to 1e-6 rad (issue 11 item 3).
- Every node of a run has its real-time priority, from the one table of nodes.
- The docstrings of the loop's QoS name the depth the code uses.
- The share folder is found without ``AMENT_PREFIX_PATH``.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.context import Context

from sea_bringup_scripts.config import build_experiment, config_dir, load_config
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.nodes import (
    CONTROLLER_SPECS,
    PLANT,
    RECORDER,
    TRAJECTORY,
    WATCHER,
    run_nodes,
)
from sea_controller import NODE_NAMES

pytest_plugins = ["ros_helpers"]

#: Every trajectory option that changes the reference, away from its default.
TRAJECTORY_OPTIONS = {
    "profile": "quintic",
    "duration": 1.5,
    "t_start": 0.3,
    "repeat": True,
    "hold_time": 0.5,
    "start_position": [0.1, -0.2],
    "goal_position": [1.2, 0.9],
}


def config_with(tmp_path: Path, trajectory: dict[str, object]) -> Path:
    """paper.yaml with its trajectory_node section replaced by ``trajectory``."""
    tree = yaml.safe_load((config_dir() / "paper.yaml").read_text())
    tree["trajectory_node"]["ros__parameters"] = {"sample_period": 0.001, **trajectory}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(tree))
    return path


#: TRAJECTORY_OPTIONS timed for a short run: one cycle (t_start + duration + hold_time) is
#: 0.6 s, so that LOCKSTEP_OPTIONS_S covers the motion there, the hold and most of the way back.
SHORT_TRAJECTORY_OPTIONS = {**TRAJECTORY_OPTIONS, "t_start": 0.1, "duration": 0.4, "hold_time": 0.1}
LOCKSTEP_OPTIONS_S = 1.0
#: Length of the lockstep run of each shipped config, s (its first motion).
LOCKSTEP_CONFIG_S = 0.5
#: The shipped configs, and the one with every trajectory option.
EVERY_OPTION = "every_trajectory_option"
LOCKSTEP_CASES = [*sorted(p.name for p in config_dir().glob("*.yaml")), EVERY_OPTION]


def node_schedule(config: Path, domain: int):
    """The reference the trajectory node builds from ``config`` (its own code path)."""
    from sea_trajectory.trajectory_node import TrajectoryNode

    context = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(config)], context=context, domain_id=domain)
    try:
        node = TrajectoryNode(context=context)
        try:
            return node.schedule
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_every_trajectory_option_means_the_same_offline_and_in_the_node(tmp_path, ros_domain):
    config = config_with(tmp_path, TRAJECTORY_OPTIONS)
    offline = build_experiment(load_config(config), "dsc").reference
    online = node_schedule(config, ros_domain)
    # Four cycles there and back, the holds and the cycle boundaries included.
    options = TRAJECTORY_OPTIONS
    period = options["t_start"] + options["duration"] + options["hold_time"]
    taus = np.concatenate(
        [np.arange(0.0, 4 * period, 1e-3), np.arange(5) * period, [0.3, 1.8, 2.6, 4.1]]
    )
    expected = np.array([online.sample(tau, 2) for tau in taus])
    np.testing.assert_allclose(offline.sample_many(taus, 2), expected, rtol=0, atol=1e-12)
    for tau in taus[::97]:
        np.testing.assert_array_equal(offline.sample(tau, 2), online.sample(tau, 2))
    # The motion does go back: the reference at the end of cycle 2 is the start again.
    np.testing.assert_allclose(offline.sample(2 * period - 1e-3, 0)[0], [0.1, -0.2])


def test_sea_sim_starts_the_arm_where_the_plant_node_does(tmp_path):
    """Without ``initial_position`` the plant node starts at its table's default (zeros), not
    at the reference's start (``sea sim`` took ``start_position``); ``substeps`` is checked
    as the node checks it."""
    from sea_plant import ParameterError
    from sea_plant.node_params import plant_decls

    config = config_with(tmp_path, {"start_position": [0.1, -0.2]})
    tree = yaml.safe_load(config.read_text())
    del tree["plant_node"]["ros__parameters"]["initial_position"]
    config.write_text(yaml.safe_dump(tree))
    exp = build_experiment(load_config(config), "dsc")
    default = next(d.default for d in plant_decls() if d.name == "initial_position")
    assert not np.array_equal(default, exp.profile.q0)
    np.testing.assert_array_equal(exp.x0, exp.plant.held_state(np.asarray(default)))
    tree["plant_node"]["ros__parameters"]["substeps"] = 0
    config.write_text(yaml.safe_dump(tree))
    with pytest.raises(ParameterError, match="invalid parameter 'substeps': 0"):
        build_experiment(load_config(config), "dsc")


def test_sea_sim_runs_the_repeated_reference(tmp_path):
    """The offline loop samples the repeated reference (not the first motion only)."""
    config = config_with(tmp_path, TRAJECTORY_OPTIONS)
    exp = build_experiment(load_config(config), "dsc", duration=4.0)
    from sea_bringup_scripts.simulation import simulate

    sim = simulate(exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt)
    np.testing.assert_allclose(sim.reference, exp.reference.sample_many(sim.t, 4))
    # At t = 3.5 s the arm is on its way back (cycle 2 starts at 2.3 s, the motion at 2.6 s).
    assert np.all(sim.q_ref[3500] < np.asarray(TRAJECTORY_OPTIONS["goal_position"]) - 0.1)


def lockstep_analysis(config: Path, duration: float, tmp_path: Path):
    """``sea run --mode lockstep`` of ``config`` with DSC-BC in a domain of its own; its bag's
    analysis."""
    from ros_helpers import sea_run_lockstep

    from sea_bringup_scripts.analyze import analyze_bag

    bag = tmp_path / "run.mcap"
    sea_run_lockstep(config, duration, bag)
    return analyze_bag(bag, duration, "dsc")


@pytest.mark.parametrize("case", LOCKSTEP_CASES)
def test_lockstep_run_of_every_config_is_the_offline_run(tmp_path, case):
    """The nodes and ``sea sim`` read the same file through the same tables and builders."""
    if case == EVERY_OPTION:
        config = config_with(tmp_path, SHORT_TRAJECTORY_OPTIONS)
        # The arm starts where the reference does (no start step for the limiter to clip).
        tree = yaml.safe_load(config.read_text())
        start = SHORT_TRAJECTORY_OPTIONS["start_position"]
        tree["plant_node"]["ros__parameters"]["initial_position"] = list(start)
        config.write_text(yaml.safe_dump(tree))
        duration = LOCKSTEP_OPTIONS_S
    else:
        config = tmp_path / case
        config.write_text((config_dir() / case).read_text())
        duration = LOCKSTEP_CONFIG_S
    analysis = lockstep_analysis(config, duration, tmp_path)
    exp = build_experiment(load_config(config), "dsc", None, duration)
    from sea_bringup_scripts.simulation import simulate

    sim = simulate(exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt)
    assert analysis.steps.head == 0 and analysis.steps.gaps == [] and analysis.lost == {}
    np.testing.assert_allclose(analysis.trace.t, sim.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(analysis.trace.q, sim.q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        analysis.metrics["max_abs_error"],
        run_metrics(sim.error, sim.u)["max_abs_error"],
        rtol=0,
        atol=1e-6,
    )
    if case == EVERY_OPTION:  # the run went there and is on its way back (cycle 2 at 0.7 s)
        goal = np.asarray(SHORT_TRAJECTORY_OPTIONS["goal_position"])
        assert np.all(sim.q_ref[round(0.95 / exp.dt)] < goal - 0.1)
        assert np.all(analysis.trace.q[-1] < goal - 0.1)


@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
@pytest.mark.parametrize("controller", sorted(NODE_NAMES))
def test_every_node_of_a_run_has_its_realtime_priority(controller, composed):
    """The loop's order: plant (or the composed loop), controller, trajectory, recorder, watcher."""
    order = [PLANT, CONTROLLER_SPECS[controller], TRAJECTORY, RECORDER, WATCHER]
    offsets = [s.rt_priority_offset for s in order]
    assert offsets == sorted(offsets, reverse=True) and len(set(offsets)) == len(offsets)
    for spec in run_nodes(controller, composed):
        expected = PLANT if spec.parts else next(s for s in order if s.name == spec.name)
        assert spec.rt_priority_offset == expected.rt_priority_offset, spec.name


def test_controller_node_names_are_the_one_table():
    assert {k: s.name for k, s in CONTROLLER_SPECS.items()} == NODE_NAMES
    assert {s.executable for s in CONTROLLER_SPECS.values()} == set(NODE_NAMES.values())


# ``:data:`NAME` ... KEEP_LAST n`` in a docstring, and ``#: ... KEEP_LAST n`` above ``NAME =``.
_DOC_QOS = re.compile(r":data:`~?(?:[\w.]+\.)?(\w+)`[^)]*?RELIABLE,\s+KEEP_LAST (\d+)")
_COMMENT_QOS = re.compile(r"#:[^\n]*RELIABLE, KEEP_LAST (\d+)[^\n]*\n(?:#:[^\n]*\n)*(\w+) = ")


@pytest.mark.parametrize(
    "module",
    [
        "sea_controller.controller_node",
        "sea_trajectory.trajectory_node",
        "sea_plant.plant_node",
        "sea_plant.actuator_node",
        "sea_plant.ros_common",
        "sea_bringup_scripts.recorder_node",
        "sea_bringup_scripts.replay",
    ],
)
def test_documented_qos_depths_are_the_code_s(module):
    mod = importlib.import_module(module)
    source = Path(mod.__file__).read_text()
    found = [(n, int(d)) for n, d in _DOC_QOS.findall(source)]
    found += [(n, int(d)) for d, n in _COMMENT_QOS.findall(source)]
    for name, depth in found:
        qos = getattr(mod, name, None)
        if hasattr(qos, "depth"):
            assert qos.depth == depth, f"{module}: {name} documented KEEP_LAST {depth}"


def test_config_dir_found_without_ament_prefix_path(tmp_path):
    """An installed package's share folder, from any working directory, no ament index set."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    code = (
        "from sea_bringup_scripts.config import config_dir, resolve_config\n"
        "print(config_dir()); print(resolve_config(None))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    folder, paper = (Path(line) for line in result.stdout.split())
    assert folder.is_dir() and (folder / "fastdds.xml").is_file()
    assert paper == folder / "paper.yaml" and paper.is_file()
    assert folder.parts[-3:] == ("share", "sea_bringup_scripts", "config")
