"""The launch file ``sea_bringup_scripts/launch/sim.launch.py``, without ``launch`` installed.

launch and launch_ros are not on PyPI, so the file is read with ``ast``: it must define
``generate_launch_description``, declare the launch arguments, and start exactly the nodes of
``sea run`` (:func:`sea_bringup_scripts.bringup.run_nodes`) from executables that exist, in
the sources (setup.py) and, once installed, in the ament index. Where ``launch`` is importable
(a full ROS 2 install) it is also run for real.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
from domain_coordinator import domain_id

from sea_bringup_scripts.bringup import CONTROLLER_SPECS, run_nodes

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "sea_bringup_scripts" / "launch" / "sim.launch.py"
ARGUMENTS = {"controller", "config", "mode", "robot_state_publisher"}
# A bound on a hang, not a timing threshold.
LAUNCH_TIMEOUT_S = 120.0


def launch_tree() -> ast.Module:
    return ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))


#: The function of the optional robot_state_publisher (robot_state_publisher:=true).
RSP_FUNCTION = "robot_state_publisher_nodes"


def loop_tree() -> ast.Module:
    """The launch file without the optional robot_state_publisher piece: the loop of sea run."""
    tree = launch_tree()
    tree.body = [n for n in tree.body if getattr(n, "name", None) != RSP_FUNCTION]
    return tree


def calls_to(tree: ast.AST, name: str) -> list[ast.Call]:
    """Every call of a function (or class) named ``name``, by bare name or attribute."""
    return [
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and (getattr(node.func, "id", None) == name or getattr(node.func, "attr", None) == name)
    ]


def keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def literal_or_none(node: ast.expr | None) -> object:
    """The value of a literal expression, None for anything computed at launch time."""
    try:
        return ast.literal_eval(node) if node is not None else None
    except ValueError:
        return None


def launched_executables() -> set[tuple[str, str]]:
    """(package, executable) of every Node of the launch file; a computed executable (the
    controller's, chosen by the ``controller`` argument) stands for each controller node.
    """
    out = set()
    for call in calls_to(loop_tree(), "Node"):
        package = literal_or_none(keyword(call, "package"))
        executable = literal_or_none(keyword(call, "executable"))
        assert isinstance(package, str), ast.unparse(call)
        if executable is None:
            assert package == "sea_controller", ast.unparse(call)
            out |= {(package, spec.executable) for spec in CONTROLLER_SPECS.values()}
        else:
            out.add((package, executable))
    return out


def setup_executables(package: str) -> set[str]:
    """The ``EXECUTABLES`` keys of a package's setup.py (what it installs in lib/<pkg>/)."""
    tree = ast.parse((REPO / package / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "EXECUTABLES":
            return set(ast.literal_eval(node.value))
    raise AssertionError(f"{package}/setup.py has no EXECUTABLES")


def test_defines_generate_launch_description() -> None:
    functions = [n.name for n in launch_tree().body if isinstance(n, ast.FunctionDef)]
    assert "generate_launch_description" in functions


def test_declares_the_launch_arguments() -> None:
    declared = {
        literal_or_none(call.args[0] if call.args else keyword(call, "name"))
        for call in calls_to(launch_tree(), "DeclareLaunchArgument")
    }
    assert ARGUMENTS <= declared
    # Every argument declared is read, and every one read is declared.
    read = {
        literal_or_none(call.args[0]) for call in calls_to(launch_tree(), "LaunchConfiguration")
    }
    assert read == declared


def test_launches_the_nodes_of_sea_run() -> None:
    expected = {(s.package, s.executable) for c in CONTROLLER_SPECS for s in run_nodes(c)}
    assert launched_executables() == expected


@pytest.mark.parametrize(("package", "executable"), sorted(launched_executables()))
def test_launched_executable_is_installed_by_its_package(package: str, executable: str) -> None:
    assert executable in setup_executables(package)


@pytest.mark.parametrize(("package", "executable"), sorted(launched_executables()))
def test_launched_executable_is_in_the_ament_index(package: str, executable: str) -> None:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except (PackageNotFoundError, OSError) as exc:
        pytest.skip(f"{package} is not installed in the ament index ({exc}); run `make setup`")
    path = prefix / "lib" / package / executable
    assert path.is_file(), f"{path} is missing"
    assert os.access(path, os.X_OK), f"{path} is not executable"


# Run by a real `launch` in its own interpreter: the four nodes come up, the recorder writes a
# bag with joint_states, the launch service is shut down after a few seconds.
_RUN_LAUNCH = """
import sys
from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription, Shutdown, TimerAction
from launch.launch_description_sources import PythonLaunchDescriptionSource

path, bag, controller = sys.argv[1:4]
service = LaunchService()
service.include_launch_description(LaunchDescription([
    IncludeLaunchDescription(
        PythonLaunchDescriptionSource(path),
        launch_arguments={"controller": controller, "mode": "lockstep", "bag": bag}.items(),
    ),
    TimerAction(period=15.0, actions=[Shutdown(reason="test over")]),
]))
sys.exit(service.run())
"""


@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_launch_file_runs_the_loop(controller: str, tmp_path: Path) -> None:
    # launch.launch_service, not launch: sea_bringup_scripts/launch is a namespace package
    # named launch when the sources are on sys.path.
    pytest.importorskip("launch.launch_service", reason="launch is not installed (not on PyPI)")
    pytest.importorskip("launch_ros", reason="launch_ros is not installed (not on PyPI)")
    from sea_bringup_scripts.mcap_io import load_run

    bag = tmp_path / "launch.mcap"
    with domain_id() as domain:
        env = {
            **os.environ,
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        }
        result = subprocess.run(
            [sys.executable, "-c", _RUN_LAUNCH, str(LAUNCH_FILE), str(bag), controller],
            env=env,
            capture_output=True,
            text=True,
            timeout=LAUNCH_TIMEOUT_S,
            check=False,
        )
    assert result.returncode == 0, result.stdout + result.stderr
    run = load_run(bag)
    assert run.joint_states_stamp.size > 1
    assert run.torque_command.shape[0] > 1


def test_launched_lifecycle_nodes_activate_themselves() -> None:
    """No lifecycle manager in the launch: plant and controller get ``autostart`` true."""
    from sea_bringup_scripts.bringup import PLANT, node_parameters

    tree = launch_tree()
    (definition,) = [
        n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "self_managed"
    ]
    namespace: dict[str, object] = {}
    exec(compile(ast.Module([definition], []), str(LAUNCH_FILE), "exec"), namespace)  # noqa: S102
    for spec in (PLANT, CONTROLLER_SPECS["dsc"]):
        params = node_parameters(spec, "realtime", "bag.mcap")
        assert params["autostart"] is False  # what sea run, the lifecycle manager, passes
        assert namespace["self_managed"](params) == {**params, "autostart": True}
    # Every node with parameters of node_parameters gets them through self_managed.
    for call in calls_to(loop_tree(), "Node"):
        name = ast.unparse(keyword(call, "name"))
        if name != "RECORDER.name":
            assert "self_managed(node_parameters(" in ast.unparse(keyword(call, "parameters"))


def test_launched_nodes_get_the_suite_dds_profile() -> None:
    """Like ``sea run``'s: every Node gets ``dds_environment``'s variables (none when the
    user's environment names a profile already)."""
    tree = launch_tree()
    assert "env = dds_environment(os.environ)" in ast.unparse(tree)
    for call in calls_to(tree, "Node"):
        assert ast.unparse(keyword(call, "additional_env")) == "env", ast.unparse(call)


class _Stub:
    """Stands for a launch class: keeps its arguments (launch is not installed here)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args, self.kwargs = args, kwargs


def robot_state_publisher_nodes(arguments: dict[str, str]) -> list[_Stub]:
    """The launch file's robot_state_publisher_nodes, run on launch-argument values."""
    (definition,) = [
        n for n in launch_tree().body if isinstance(n, ast.FunctionDef) and n.name == RSP_FUNCTION
    ]

    class Configuration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, _context: object) -> str:
            return arguments[self.name]

    from sea_bringup_scripts.config import dds_environment, load_config
    from sea_bringup_scripts.describe import description_from_config

    namespace: dict[str, object] = {
        "Node": _Stub,
        "LaunchConfiguration": Configuration,
        "os": os,
        "dds_environment": dds_environment,
        "load_config": load_config,
        "description_from_config": description_from_config,
    }
    exec(compile(ast.Module([definition], []), str(LAUNCH_FILE), "exec"), namespace)  # noqa: S102
    return namespace[RSP_FUNCTION](None)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_robot_state_publisher_option_starts_it_with_the_arms_urdf(mode: str) -> None:
    paper = str(REPO / "sea_bringup_scripts" / "config" / "paper.yaml")
    shipped = (REPO / "sea_bringup_scripts" / "urdf" / "paper.urdf").read_text()
    arguments = {"config": paper, "mode": mode, "robot_state_publisher": "false"}
    assert robot_state_publisher_nodes(arguments) == []
    (node,) = robot_state_publisher_nodes({**arguments, "robot_state_publisher": "true"})
    assert node.kwargs["package"] == node.kwargs["executable"] == "robot_state_publisher"
    # The plant's description (sea urdf of the config), on the loop's clock.
    assert node.kwargs["parameters"] == [
        {"robot_description": shipped, "use_sim_time": mode == "lockstep"}
    ]
    declared = {
        literal_or_none(call.args[0]): call
        for call in calls_to(launch_tree(), "DeclareLaunchArgument")
    }
    option = declared["robot_state_publisher"]
    assert literal_or_none(keyword(option, "default_value")) == "false"
