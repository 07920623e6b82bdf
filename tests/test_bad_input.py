"""Bad input to `sea`: one line on stderr naming the file, exit 2, never a traceback
(issue 12 items 7-10)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loop_bags import JOINT_NAMES, write_loop_mcap

from sea_bringup_scripts import cli
from sea_bringup_scripts.mcap_io import MCAP_MAGIC

CONFIGS = {
    "malformed": "plant_node:\n  ros__parameters: {dt: [1\n",
    "a list": "- plant_node\n- dsc_node\n",
    "empty": "",
    "a scalar section": "plant_node: 3\n",
    "not text": b"\xff\xfe\x00\x81 random",
}


def run_sea(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(argv)
    return code, capsys.readouterr().err


def assert_one_line_error(code: int, err: str, command: str, *words: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"sea {command}: error: "), err
    for word in words:
        assert word in lines[0], err


@pytest.mark.parametrize("kind", CONFIGS)
@pytest.mark.parametrize("command", ["sim", "study"])
def test_a_config_that_is_no_parameter_file_is_one_line(
    kind: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.yaml"
    content = CONFIGS[kind]
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    code, err = run_sea([command, "--config", str(path)], capsys)
    assert_one_line_error(code, err, command, str(path))


def _not_bags(tmp_path: Path, rng: np.random.Generator) -> dict[str, Path]:
    files = {
        "empty": b"",
        "random bytes": rng.bytes(4096),
        "random bytes ending in the MCAP magic": rng.bytes(4096) + MCAP_MAGIC,
        "the MCAP magic alone": MCAP_MAGIC,
        "a YAML file": b"plant_node:\n  ros__parameters: {}\n",
    }
    paths = {}
    for i, (kind, data) in enumerate(files.items()):
        paths[kind] = tmp_path / f"bag{i}.mcap"
        paths[kind].write_bytes(data)
    return paths


@pytest.mark.parametrize(
    "kind",
    [
        "empty",
        "random bytes",
        "random bytes ending in the MCAP magic",
        "the MCAP magic alone",
        "a YAML file",
    ],
)
def test_analyze_of_a_file_that_is_no_bag_is_one_line(
    kind: str, tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _not_bags(tmp_path, rng)[kind]
    code, err = run_sea(["analyze", str(path)], capsys)
    assert_one_line_error(code, err, "analyze", str(path), "not an MCAP file")


def test_analyze_of_a_bag_without_a_loop_is_one_line(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    from sea_bringup_scripts.mcap_io import McapRecordWriter

    path = tmp_path / "nothing.mcap"
    McapRecordWriter(path).close()
    code, err = run_sea(["analyze", str(path)], capsys)
    assert_one_line_error(code, err, "analyze", str(path), "no closed loop", "no messages")


def test_analyze_of_joint_names_changing_mid_bag_is_one_line(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    renamed = ["joint1", "joint2", "motor2", "motor1"]
    path = write_loop_mcap(
        tmp_path / "renamed.mcap", 300, rng, lambda i: JOINT_NAMES if i < 200 else renamed
    )
    code, err = run_sea(["analyze", str(path)], capsys)
    assert_one_line_error(code, err, "analyze", str(path), "names changed", "0.200000 s", "motor2")


def test_the_entry_point_prints_no_traceback(tmp_path: Path) -> None:
    # The console script, as a user runs it: the error is one line, the exit status 2.
    path = tmp_path / "list.yaml"
    path.write_text(CONFIGS["a list"])
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "sim", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
