"""Unknown parameter keys (a YAML file or ``-p``) stop a node at start: one line, exit 2.

rclpy ignores an override that no ``declare_parameter`` reads, so a misspelt key would leave
the default in force silently; ``ros_params.check_known_parameters`` (called by ``run_node``,
and by the recorder before it makes its file) turns it into the suite's one-line parameter
error, before the node starts. A missing or unparsable ``--params-file`` stops every entry
point with one line and exit 2 too, never a traceback (``ros_params.strip_ros_args``).
"""

from __future__ import annotations

import sys

import pytest
import yaml
from ros_helpers import REPO, assert_exits_naming_parameter, node_processes, ros_domain, ros_env

from sea_bringup_scripts.recorder_node import RECORDER_DECLS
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
    ("sea_bringup_scripts.recorder_node", [], "sea_recorder"),
]
#: Every entry point, for the --params-file tests: the nodes and the composed loop.
ENTRY_POINTS = [*NODES, ("sea_bringup_scripts.composed", [], "composed_loop")]
DECLS = {
    "sea_recorder": list(RECORDER_DECLS),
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


def one_line_exit_2(process, timeout: float = RUN_TIMEOUT_S) -> str:
    """Assert the process exited 2 with one line of output and no traceback; the line."""
    assert process.popen.wait(timeout=timeout) == 2, process.output()
    lines = [
        line
        for path in (process.stdout_path, process.stderr_path)
        for line in path.read_text(errors="replace").splitlines()
    ]
    assert len(lines) == 1, process.output()
    assert "Traceback" not in process.output()
    return lines[0]


@pytest.mark.parametrize(("module", "args", "node"), ENTRY_POINTS)
def test_missing_params_file_exits_2_with_one_line_naming_it(
    node_processes, tmp_path, module, args, node
):
    missing = tmp_path / "no_such_params.yaml"
    process = start(node_processes, module, args, ["--params-file", str(missing)])
    line = one_line_exit_2(process)
    assert f"--params-file {missing}: no such file" in line


@pytest.mark.parametrize(("module", "args", "node"), ENTRY_POINTS)
@pytest.mark.parametrize("text", ["plant_node:\n  ros__parameters: [\n", "\x00\xff\xfe not yaml"])
def test_unparsable_params_file_exits_2_with_one_line_naming_it(
    node_processes, tmp_path, module, args, node, text
):
    params = tmp_path / "broken.yaml"
    params.write_bytes(text.encode("latin-1"))
    process = start(node_processes, module, args, ["--params-file", str(params)])
    line = one_line_exit_2(process)
    assert "invalid ROS arguments" in line and str(params) in line


@pytest.mark.parametrize(("module", "args", "node"), NODES)
def test_unknown_key_stops_the_node_before_it_starts(node_processes, tmp_path, module, args, node):
    """Exit 2 with the one error line and nothing else: no transition, no file."""
    output = tmp_path / "never.mcap"
    ros_args = ["-p", "sample_periode:=0.002"]
    if node == "sea_recorder":
        ros_args += ["-p", f"output:={output}"]
    process = start(node_processes, module, args, ros_args)
    line = one_line_exit_2(process)
    assert "invalid parameter 'sample_periode'" in line
    assert not output.exists()
