"""Packaging of the ament_python package sea_bringup_scripts for colcon, pip and `ros2 run`."""

import os
from pathlib import Path
from xml.etree import ElementTree

from setuptools import setup
from setuptools.command.install import install

HERE = Path(__file__).resolve().parent
# package.xml is the single source of the name, version and description (ROS tools read it).
MANIFEST = ElementTree.parse(HERE / "package.xml").getroot()
PACKAGE = MANIFEST.findtext("name")
MAINTAINER = MANIFEST.find("maintainer")

# Executable name -> "module:function"; `ros2 run sea_bringup_scripts <name>` runs it.
EXECUTABLES = {
    "composed_loop": "sea_bringup_scripts.composed:main",
    "recorder_node": "sea_bringup_scripts.recorder_node:main",
    "sea": "sea_bringup_scripts.cli:main",
}

LAUNCHER = """#!/usr/bin/env python3
# `ros2 run {package} {name}` launcher, written by setup.py for wheel installs.

import sys

from {module} import {function}

if __name__ == "__main__":
    sys.exit({function}())
"""


class InstallWithLaunchers(install):
    """`install` that also writes `lib/<pkg>/<exe>` launchers when scripts go elsewhere.

    `ros2 run` looks for executables in `lib/<pkg>/` of the package prefix. setup.cfg sends the
    console scripts there for `setup.py install` (colcon); a wheel (`pip install`) puts them in
    `bin/` only, so the wheel gets a launcher per executable as a data file in `lib/<pkg>/`.
    Under colcon nothing is added: one file per path, no second writer.
    """

    def run(self) -> None:
        """Add the launchers to the data files unless the scripts already land in lib/<pkg>."""
        ros2_run_dir = os.path.join(self.install_data, "lib", PACKAGE)
        if os.path.normpath(self.install_scripts) != os.path.normpath(ros2_run_dir):
            self.distribution.data_files.append((f"lib/{PACKAGE}", self._write_launchers()))
        super().run()

    def _write_launchers(self) -> list[str]:
        """Write one executable launcher per entry of EXECUTABLES into the build directory."""
        launcher_dir = Path(self.get_finalized_command("build").build_base) / "launchers"
        launcher_dir.mkdir(parents=True, exist_ok=True)
        paths = []
        for name, target in EXECUTABLES.items():
            module, function = target.split(":")
            path = launcher_dir / name
            path.write_text(
                LAUNCHER.format(package=PACKAGE, name=name, module=module, function=function)
            )
            path.chmod(0o755)
            paths.append(str(path))
        return paths


setup(
    name=PACKAGE,
    version=MANIFEST.findtext("version"),
    description=MANIFEST.findtext("description"),
    maintainer=MAINTAINER.text,
    maintainer_email=MAINTAINER.get("email"),
    license=MANIFEST.findtext("license"),
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (
            f"share/{PACKAGE}/config",
            sorted(str(p) for p in Path("config").glob("*") if p.suffix in {".yaml", ".xml"}),
        ),
        (f"share/{PACKAGE}/launch", sorted(str(p) for p in Path("launch").glob("*.launch.py"))),
        (f"share/{PACKAGE}/urdf", sorted(str(p) for p in Path("urdf").glob("*.urdf"))),
    ],
    zip_safe=False,
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [f"{name} = {target}" for name, target in EXECUTABLES.items()]
    },
    cmdclass={"install": InstallWithLaunchers},
)
