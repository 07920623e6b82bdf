"""The launch file ``sea_bringup_scripts/launch/sim.launch.py``, without ``launch`` installed.

launch and launch_ros are not on PyPI, so the file is read with ``ast`` and run with minimal
fake ``launch``/``launch_ros`` modules that record what it declares and launches: it must
define ``generate_launch_description``, declare the launch arguments, and start exactly the
nodes of ``sea run``'s plan (:func:`sea_bringup_scripts.plan.plan_run`) with its parameters,
remappings and start conditions, from executables that exist, in the sources (setup.py) and,
once installed, in the ament index. Where ``launch`` is importable (a full ROS 2 install) it
is also run for real.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
import tempfile
import types
from dataclasses import dataclass
from pathlib import Path

import pytest
from domain_coordinator import domain_id

from sea_bringup_scripts.nodes import CONTROLLER_SPECS, PLANT, RECORDER, TRAJECTORY, run_nodes
from sea_bringup_scripts.plan import plan_run

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "sea_bringup_scripts" / "launch" / "sim.launch.py"
ARGUMENTS = {"controller", "config", "mode", "rt_priority", "robot_state_publisher"}
# Where the launches made while collecting the tests put their (empty) bag folders.
_SCRATCH = Path(tempfile.mkdtemp(prefix="sea_launch_"))
# A bound on a hang, not a timing threshold.
LAUNCH_TIMEOUT_S = 120.0


def launch_tree() -> ast.Module:
    return ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))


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


class _Recorded:
    """A stand-in for a launch class: keeps its arguments."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    """``LaunchConfiguration(name).perform(context)``: the argument's value in the context."""

    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context: dict[str, str]) -> str:
        return context[self.name]


def _fake_launch_modules() -> dict[str, types.ModuleType]:
    """Minimal ``launch`` and ``launch_ros`` modules: what the launch file imports."""
    modules = {}
    for name, attrs in {
        "launch": {"LaunchDescription": _Recorded},
        "launch.actions": {"DeclareLaunchArgument": _Recorded, "OpaqueFunction": _Recorded},
        "launch.substitutions": {"LaunchConfiguration": _LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded},
    }.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        modules[name] = module
    return modules


@dataclass
class Launched:
    """What the launch file declares and launches for some argument values."""

    arguments: dict[str, _Recorded]
    nodes: dict[str, dict[str, object]]  # node name -> Node(...) keywords


def launch(**values: str) -> Launched:
    """Run the launch file's code with fake launch modules and the arguments ``values``."""
    saved = {name: sys.modules.get(name) for name in _fake_launch_modules()}
    sys.modules.update(_fake_launch_modules())
    try:
        spec = importlib.util.spec_from_file_location("sim_launch", LAUNCH_FILE)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        description = module.generate_launch_description()
    finally:
        for name, old in saved.items():
            if old is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = old
    (entities,) = description.args
    arguments = {a.args[0]: a for a in entities if "default_value" in a.kwargs}
    (opaque,) = [e for e in entities if "function" in e.kwargs]
    context = {name: a.kwargs["default_value"] for name, a in arguments.items()} | values
    nodes = [n.kwargs for n in opaque.kwargs["function"](context)]
    return Launched(arguments, {n["name"]: n for n in nodes})


def launched_executables() -> set[tuple[str, str]]:
    """(package, executable) of every Node of the launch file, for every controller."""
    return {
        (n["package"], n["executable"])
        for controller in CONTROLLER_SPECS
        for n in launch(controller=controller, bag=str(_SCRATCH / "bag.mcap")).nodes.values()
    }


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
    from sea_bringup_scripts.run_data import load_run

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


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_launch_is_sea_run_s_plan_for_the_same_arguments(controller, mode, tmp_path):
    """Every parameter and remapping of each launched node is the one sea run gives it, but
    for what only a lifecycle manager changes: ``autostart`` true (no lifecycle manager in
    the launch). The plant waits for the same readers (sea run's watcher reads none)."""
    bag = tmp_path / "run.mcap"
    config = str(tmp_path / "config.yaml")
    launched = launch(controller=controller, mode=mode, bag=str(bag), config=config)
    sea_run = plan_run(controller, mode, bag)
    assert set(launched.nodes) == {n.name for s in run_nodes(controller) for n in s.nodes}
    for name, node in launched.nodes.items():
        planned = sea_run.nodes[name]
        *files, params = node["parameters"]
        assert files == ([config] if planned.reads_config else [])
        expected = dict(planned.parameters)
        if "autostart" in expected:
            assert expected["autostart"] is False  # what sea run, the lifecycle manager, passes
            expected["autostart"] = True
        assert params == expected, name
        assert node["remappings"] == list(planned.remappings)
        assert node["namespace"] == sea_run.namespace
        assert (node["package"], node["executable"]) == (
            planned.spec.package,
            planned.spec.executable,
        )


@pytest.mark.parametrize("namespace", ["", "/arm1"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_no_start_condition_waits_for_a_node_not_launched(controller, mode, namespace, tmp_path):
    launched = launch(
        controller=controller, mode=mode, namespace=namespace, bag=str(tmp_path / "b.mcap")
    )
    nodes = launched.nodes
    params = {name: n["parameters"][-1] for name, n in nodes.items()}
    # Every launched node but the plant subscribes to joint_states (recorder, controller,
    # trajectory): the plant's clock starts once all of them and no more are matched.
    assert params[PLANT.name]["min_subscribers"] == len(nodes) - 1
    # Nothing drives a lifecycle here: the managed nodes activate themselves.
    for spec in (PLANT, CONTROLLER_SPECS[controller]):
        assert params[spec.name]["autostart"] is True
    # The trajectory starts on the first state or on the first command of a launched
    # controller; never on a trigger nobody sends.
    start_on = params[TRAJECTORY.name]["start_on"]
    assert start_on in ("first_state", "first_command")
    assert CONTROLLER_SPECS[controller].name in nodes
    # A controller waiting for reference samples has a trajectory node launched.
    if params[CONTROLLER_SPECS[controller].name]["wait_for_reference"]:
        assert TRAJECTORY.name in nodes


def test_realtime_launch_creates_the_folder_of_the_plant_stats(tmp_path):
    bag = tmp_path / "new" / "run.mcap"
    launched = launch(mode="realtime", bag=str(bag))
    stats = Path(launched.nodes[PLANT.name]["parameters"][-1]["stats_output"])
    assert stats.parent.is_dir(), stats  # the plant writes it at Ctrl-C


def test_argument_help_names_every_controller():
    arguments = launch(bag=str(_SCRATCH / "bag.mcap")).arguments
    controller = arguments["controller"].kwargs
    assert sorted(controller["choices"]) == sorted(CONTROLLER_SPECS)
    for kind, spec in CONTROLLER_SPECS.items():
        assert kind in controller["description"]
        assert spec.name in arguments["config"].kwargs["description"]


def test_namespaced_lockstep_launch_remaps_the_clock(tmp_path):
    launched = launch(mode="lockstep", namespace="/arm1", bag=str(tmp_path / "b.mcap"))
    for node in launched.nodes.values():
        assert node["namespace"] == "/arm1"
        assert node["remappings"] == [("/clock", "/arm1/clock")]


def test_launched_nodes_get_the_suite_dds_profile() -> None:
    """Like ``sea run``'s: every Node gets ``dds_environment``'s variables (none when the
    user's environment names a profile already)."""
    tree = launch_tree()
    assert "env = dds_environment(os.environ)" in ast.unparse(tree)
    for call in calls_to(tree, "Node"):
        assert ast.unparse(keyword(call, "additional_env")) == "env", ast.unparse(call)


@pytest.mark.parametrize("namespace", ["", "/arm1"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_robot_state_publisher_option_starts_it_with_the_arms_urdf(mode, namespace, tmp_path):
    paper = str(REPO / "sea_bringup_scripts" / "config" / "paper.yaml")
    shipped = (REPO / "sea_bringup_scripts" / "urdf" / "paper.urdf").read_text()
    values = {"config": paper, "mode": mode, "namespace": namespace, "bag": str(tmp_path / "b")}
    assert launch(**values).arguments["robot_state_publisher"].kwargs["default_value"] == "false"
    assert "robot_state_publisher" not in launch(**values).nodes
    launched = launch(**values, robot_state_publisher="true")
    node = launched.nodes["robot_state_publisher"]
    assert node["package"] == node["executable"] == "robot_state_publisher"
    # The plant's description (sea urdf of the config), on the loop's clock, in its namespace.
    assert node["parameters"] == [
        {"robot_description": shipped, "use_sim_time": mode == "lockstep"}
    ]
    assert node["namespace"] == launched.nodes[PLANT.name]["namespace"]
    assert node["remappings"] == launched.nodes[PLANT.name]["remappings"]
    # The loop's nodes are those without the option.
    assert set(launched.nodes) - {"robot_state_publisher"} == set(launch(**values).nodes)


@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_rt_priority_puts_each_node_at_sea_runs_fifo_priority(controller, tmp_path):
    """rt_priority:=N (realtime): chrt at the priority sea run --rt-priority N gives it."""
    bag = str(tmp_path / "b.mcap")
    started = {spec.name: spec for spec in run_nodes(controller)}
    for values in ({"mode": "realtime"}, {"mode": "lockstep", "rt_priority": "50"}):
        for node in launch(controller=controller, bag=bag, **values).nodes.values():
            assert "prefix" not in node, (values, node["name"])
    launched = launch(controller=controller, bag=bag, mode="realtime", rt_priority="50")
    assert set(launched.nodes) == set(started)
    priorities = {name: int(node["prefix"].split()[-1]) for name, node in launched.nodes.items()}
    assert priorities == {name: spec.fifo_priority(50) for name, spec in started.items()}
    for node in launched.nodes.values():
        assert node["prefix"].split()[:2] == ["chrt", "--fifo"]
    # The order of sea run: plant, controller, trajectory, recorder.
    ranked = sorted(priorities, key=priorities.get, reverse=True)
    assert ranked == [
        PLANT.name,
        CONTROLLER_SPECS[controller].name,
        TRAJECTORY.name,
        RECORDER.name,
    ]
