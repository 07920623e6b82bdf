"""Unknown parameter keys (a YAML file or ``-p``) stop a node at start: one line, exit 2.

rclpy ignores an override that no ``declare_parameter`` reads, so a misspelt key would leave
the default in force silently; ``ros_params.check_known_parameters`` (called by ``run_node``)
turns it into the suite's one-line parameter error.
"""

from __future__ import annotations

import sys

import pytest
import yaml
from ros_helpers import REPO, assert_exits_naming_parameter, node_processes, ros_domain, ros_env

from sea_controller.controller_node import NODE_NAMES, parameter_decls
from sea_plant.driver import LoopbackTransport, driver_decls
from sea_plant.plant_node import plant_decls
from sea_trajectory.schedule import trajectory_decls

__all__ = ["node_processes", "ros_domain", "ros_env"]

RUN_TIMEOUT_S = 60.0
CONFIGS = REPO / "sea_bringup_scripts" / "config"
#: (module, its arguments before --ros-args, node name) of each node that run_node starts.
NODES = [
    ("sea_plant.plant_node", [], "plant_node"),
    ("sea_plant.driver", [], "driver_node"),
    ("sea_trajectory.trajectory_node", [], "trajectory_node"),
    ("sea_controller.controller_node", ["--controller", "dsc"], "dsc_node"),
    ("sea_controller.controller_node", ["--controller", "adaptive"], "adaptive_dsc_node"),
]
DECLS = {
    "plant_node": plant_decls(),
    "driver_node": driver_decls(LoopbackTransport),
    "trajectory_node": trajectory_decls(),
    **{node: parameter_decls(kind) for kind, node in NODE_NAMES.items()},
}


def start(node_processes, module: str, args: list[str], ros_args: list[str]):
    argv = [sys.executable, "-m", module, *args, "--ros-args", *ros_args]
    return node_processes.start_argv(argv, name=module.rsplit(".", 1)[-1])


@pytest.mark.parametrize(("module", "args", "node"), NODES)
def test_unknown_key_in_a_parameter_file_exits_2_naming_it(
    node_processes, tmp_path, module, args, node
):
    params = tmp_path / "params.yaml"
    # A known key next to the misspelt one: the file is read, only the unknown key is refused.
    known = DECLS[node][-1]
    section = {known.name: known.default, "sample_periode": 0.002}
    params.write_text(yaml.safe_dump({node: {"ros__parameters": section}}))
    process = start(node_processes, module, args, ["--params-file", str(params)])
    assert_exits_naming_parameter(process, "sample_periode", RUN_TIMEOUT_S)
    assert f"unknown parameter (value 0.002; {node} has no such parameter" in process.output()


@pytest.mark.parametrize(("module", "args", "node"), NODES)
def test_unknown_key_given_with_p_exits_2_with_the_nearest_names(
    node_processes, module, args, node
):
    near = DECLS[node][0].name  # a real name, misspelt by one letter
    typo = near[:-1]
    process = start(node_processes, module, args, ["-p", f"{typo}:=1"])
    assert_exits_naming_parameter(process, typo, RUN_TIMEOUT_S)
    assert f"did you mean '{near}'" in process.output()


@pytest.mark.parametrize("config", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_shipped_configs_have_only_known_keys(config):
    """Every key of every node section of the shipped configs is a parameter of that node."""

    def keys(section: dict, prefix: str = ""):
        for key, value in section.items():
            if isinstance(value, dict):
                yield from keys(value, f"{prefix}{key}.")
            else:
                yield prefix + key

    for node, section in yaml.safe_load((CONFIGS / config).read_text()).items():
        declared = {d.name for d in DECLS[node]}
        assert set(keys(section["ros__parameters"])) <= declared, (config, node)
