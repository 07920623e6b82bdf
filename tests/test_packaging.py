"""Packaging of the four ament_python packages, as installed and as colcon builds them.

The installed-layout tests check the venv that runs them (``sys.prefix``, the one the Makefile
made with ``pip install``): the ament index finds each package there, and every executable sits
in ``<prefix>/lib/<pkg>/`` where ``ros2 run`` looks. The colcon tests build the packages from
this checkout into a temporary directory. Every check runs in its own bounded subprocess with
the suite's environment (venv as ament prefix, discovery on loopback, no PYTHONPATH, so that
the installed copy is what is imported).
"""

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import pytest
from domain_coordinator import domain_id

REPO = Path(__file__).resolve().parents[1]
PREFIX = Path(sys.prefix)

# The executables `ros2 run <pkg> <exe>` must find; the contract of each package's setup.py.
EXECUTABLES = {
    "sea_plant": ("plant_node", "driver_node"),
    "sea_trajectory": ("trajectory_node",),
    "sea_controller": ("dsc_node", "bc_node", "adaptive_dsc_node"),
    "sea_bringup_scripts": ("composed_loop", "recorder_node", "sea"),
}
PACKAGES = tuple(EXECUTABLES)
PACKAGE_EXECUTABLES = [(pkg, exe) for pkg, exes in EXECUTABLES.items() for exe in exes]

# Bounds on hangs, not timing thresholds: an import of rclpy and numpy takes a few seconds.
SUBPROCESS_TIMEOUT_S = 60.0
COLCON_TIMEOUT_S = 240.0


def suite_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of the Makefile's targets, on top of the current one."""
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    env["AMENT_PREFIX_PATH"] = str(PREFIX)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PATH"] = os.pathsep.join([str(PREFIX / "bin"), env.get("PATH", "")])
    env.update(extra or {})
    return env


def run(
    command: Sequence[str],
    *,
    cwd: Path,
    env: Mapping[str, str] | None = None,
    timeout_s: float = SUBPROCESS_TIMEOUT_S,
) -> subprocess.CompletedProcess[str]:
    """Run a command to completion (killed after ``timeout_s``), capturing its output."""
    return subprocess.run(
        list(command),
        cwd=cwd,
        env=suite_env() if env is None else dict(env),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def run_python(code: str, *args: str, cwd: Path) -> object:
    """Run ``code`` in an isolated interpreter of the venv and decode the JSON it prints."""
    result = run([sys.executable, "-I", "-c", code, *args], cwd=cwd)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def assert_runs_help(
    executable: Path, *, cwd: Path, env: Mapping[str, str], via: Sequence[str] = ()
) -> None:
    """Assert that ``executable`` is an executable file and ``--help`` exits 0 with a usage text.

    ``via`` is a command prefix that starts it (e.g. one that sources a workspace first). A
    separate ROS domain keeps the process apart from other tests should it start a node.
    """
    assert executable.is_file(), f"{executable} is missing"
    assert os.access(executable, os.X_OK), f"{executable} is not executable"
    with domain_id() as domain:
        result = run(
            [*via, str(executable), "--help"],
            cwd=cwd,
            env={**env, "ROS_DOMAIN_ID": str(domain)},
        )
    assert result.returncode == 0, f"{executable} --help failed:\n{result.stderr}"
    assert "usage" in result.stdout.lower(), result.stdout


def bringup_share_sources() -> dict[str, list[str]]:
    """Source files that sea_bringup_scripts installs under share/, by subfolder."""
    source = REPO / "sea_bringup_scripts"
    return {
        "config": sorted(
            path.name for path in (source / "config").iterdir() if path.suffix in {".yaml", ".xml"}
        ),
        "launch": sorted(path.name for path in (source / "launch").glob("*.launch.py")),
        "urdf": sorted(path.name for path in (source / "urdf").glob("*.urdf")),
    }


def assert_bringup_share(share: Path) -> None:
    """Assert that ``share`` holds exactly the config, launch and URDF files of the sources."""
    for folder, names in bringup_share_sources().items():
        assert names, f"sea_bringup_scripts/{folder} has no files to install"
        # Python leaves bytecode caches beside a launch file it has run: not installed files.
        installed = sorted(p.name for p in (share / folder).iterdir() if p.name != "__pycache__")
        assert installed == names, folder


@pytest.mark.parametrize("package", PACKAGES)
def test_manifest_is_valid_format_3_ament_python(package: str, tmp_path: Path) -> None:
    manifest = run_python(
        "import json, sys\n"
        "from catkin_pkg.package import parse_package\n"
        "warnings = []\n"
        "package = parse_package(sys.argv[1], warnings=warnings)\n"
        "print(json.dumps({'name': package.name, 'format': package.package_format,\n"
        "                  'build_type': package.get_build_type(), 'warnings': warnings}))\n",
        str(REPO / package / "package.xml"),
        cwd=tmp_path,
    )
    assert manifest == {
        "name": package,
        "format": 3,
        "build_type": "ament_python",
        "warnings": [],
    }


@pytest.mark.parametrize("package", PACKAGES)
def test_ament_index_finds_installed_package(package: str, tmp_path: Path) -> None:
    prefix, share = run_python(
        "import json, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "from ament_index_python.packages import get_package_share_directory\n"
        "print(json.dumps([get_package_prefix(sys.argv[1]),\n"
        "                  get_package_share_directory(sys.argv[1])]))\n",
        package,
        cwd=tmp_path,
    )
    assert Path(prefix) == PREFIX
    assert Path(share) == PREFIX / "share" / package
    # The same manifest as the sources: the venv is not a stale install.
    installed_manifest = (Path(share) / "package.xml").read_bytes()
    assert installed_manifest == (REPO / package / "package.xml").read_bytes()


@pytest.mark.parametrize(("package", "executable"), PACKAGE_EXECUTABLES)
def test_installed_executable_is_in_ros2_run_folder(
    package: str, executable: str, tmp_path: Path
) -> None:
    assert_runs_help(PREFIX / "lib" / package / executable, cwd=tmp_path, env=suite_env())


def test_sea_command_is_on_the_venv_path(tmp_path: Path) -> None:
    assert_runs_help(PREFIX / "bin" / "sea", cwd=tmp_path, env=suite_env())


def test_sea_finds_its_share_files_without_ament_prefix_path(tmp_path: Path) -> None:
    """``.venv/bin/sea`` run without the README's ``export AMENT_PREFIX_PATH``: the default
    config is found in the venv's share folder (and the nodes it starts inherit the prefix)."""
    env = {k: v for k, v in suite_env().items() if k != "AMENT_PREFIX_PATH"}
    result = run([str(PREFIX / "bin" / "sea"), "sim", "--duration", "0.01"], cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr
    assert "DSC-BC" in result.stdout


def test_installed_bringup_share_files(tmp_path: Path) -> None:
    assert_bringup_share(PREFIX / "share" / "sea_bringup_scripts")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the four packages of this checkout with the venv's colcon; yield the install base."""
    base = tmp_path_factory.mktemp("colcon")
    result = run(
        [
            str(PREFIX / "bin" / "colcon"),
            "--log-base",
            str(base / "log"),
            "build",
            "--base-paths",
            str(REPO),
            "--build-base",
            str(base / "build"),
            "--install-base",
            str(base / "install"),
        ],
        cwd=base,
        # colcon reads user defaults from COLCON_HOME: keep them out.
        env=suite_env({"COLCON_HOME": str(base / "colcon_home")}),
        timeout_s=COLCON_TIMEOUT_S,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return base / "install"


def test_colcon_builds_exactly_the_four_packages(colcon_install: Path) -> None:
    built = sorted(path.name for path in colcon_install.iterdir() if path.is_dir())
    assert built == sorted(PACKAGES)


@pytest.mark.parametrize(("package", "executable"), PACKAGE_EXECUTABLES)
def test_colcon_executable_is_in_ros2_run_folder(
    package: str, executable: str, colcon_install: Path, tmp_path: Path
) -> None:
    # As a user runs it: source the workspace, then start lib/<pkg>/<exe> (what `ros2 run` does).
    assert_runs_help(
        colcon_install / package / "lib" / package / executable,
        cwd=tmp_path,
        env=suite_env(),
        via=("sh", "-c", '. "$0/setup.sh" && exec "$@"', str(colcon_install)),
    )


def test_colcon_bringup_share_files(colcon_install: Path) -> None:
    assert_bringup_share(colcon_install / "sea_bringup_scripts" / "share" / "sea_bringup_scripts")


# -- the README's colcon workspace: ~/ws/src, colcon build --symlink-install, setup.bash ---------


@pytest.fixture(scope="module")
def user_workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A workspace as the README's ROS 2 section makes it: the sources in ``ws/src``, then
    ``colcon build --symlink-install`` in ``ws`` with the venv's colcon; yields ``ws``."""
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "sea"
    for package in PACKAGES:  # the checkout's packages, as a clone has them (no build output)
        shutil.copytree(
            REPO / package,
            src / package,
            ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"),
        )
    result = run(
        [str(PREFIX / "bin" / "colcon"), "build", "--symlink-install"],
        cwd=ws,
        env=suite_env({"COLCON_HOME": str(ws / "colcon_home")}),
        timeout_s=COLCON_TIMEOUT_S,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return ws


def sourced(ws: Path) -> tuple[str, ...]:
    """The command prefix of a user's shell: bash, ``source install/setup.bash``, the command."""
    return ("bash", "-c", 'source "$0/install/setup.bash" && exec "$@"', str(ws))


def user_env() -> dict[str, str]:
    """The suite's environment without AMENT_PREFIX_PATH: setup.bash sets it."""
    return {k: v for k, v in suite_env().items() if k != "AMENT_PREFIX_PATH"}


def test_workspace_has_setup_bash_and_runs_dsc_node(user_workspace: Path, tmp_path: Path) -> None:
    install = user_workspace / "install"
    assert (install / "setup.bash").is_file()  # colcon-bash; colcon-core alone writes setup.sh
    assert_runs_help(
        install / "sea_controller" / "lib" / "sea_controller" / "dsc_node",
        cwd=tmp_path,
        env=user_env(),
        via=sourced(user_workspace),
    )
    assert_bringup_share(install / "sea_bringup_scripts" / "share" / "sea_bringup_scripts")


def test_workspace_runs_its_own_sources_linked(user_workspace: Path, tmp_path: Path) -> None:
    """After sourcing, the packages (and the ament index) are the workspace's, its sources
    linked (--symlink-install: an edit in src needs no rebuild), not the venv's copies."""
    code = (
        "import json, os, sea_controller\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "print(json.dumps([os.path.realpath(sea_controller.__file__),\n"
        "                  get_package_prefix('sea_controller')]))\n"
    )
    result = run(
        [*sourced(user_workspace), sys.executable, "-c", code], cwd=tmp_path, env=user_env()
    )
    assert result.returncode == 0, result.stderr
    module, prefix = json.loads(result.stdout)
    assert (
        Path(module)
        == user_workspace / "src" / "sea" / "sea_controller" / "sea_controller" / "__init__.py"
    )
    assert Path(prefix) == user_workspace / "install" / "sea_controller"
