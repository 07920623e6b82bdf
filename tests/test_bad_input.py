"""Bad input to `sea`: one line on stderr naming the file, exit 2, never a traceback
(issue 12 items 7-10)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from loop_bags import JOINT_NAMES, write_loop_mcap, write_loop_rosbag2
from mcap.reader import make_reader

from sea_bringup_scripts import cli
from sea_bringup_scripts.bag_reader import MCAP_MAGIC, BagReader
from sea_bringup_scripts.bag_writer import LIBRARY
from sea_bringup_scripts.errors import InputError
from sea_bringup_scripts.replay import replay
from sea_bringup_scripts.run_data import load_run

# The fixture ros_env.
pytest_plugins = ("ros_helpers",)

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
    from sea_bringup_scripts.bag_writer import McapRecordWriter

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


# --- item 8: only a valid MCAP start with a missing end is a truncated bag ---------------------


def _replay_node(published: list[str]) -> SimpleNamespace:
    """A stand-in node whose publishers record the topic of what they publish."""

    class Publisher:
        def __init__(self, topic: str) -> None:
            self.topic = topic

        def publish(self, data: bytes) -> None:
            published.append(self.topic)

        def get_subscription_count(self) -> int:
            return 1

        def wait_for_all_acked(self, timeout: object) -> bool:
            return True

    return SimpleNamespace(
        context=SimpleNamespace(ok=lambda: True),
        create_publisher=lambda cls, topic, qos: Publisher(topic),
        destroy_publisher=lambda pub: None,
    )


@pytest.mark.parametrize(
    "kind", ["empty", "random bytes", "random bytes ending in the MCAP magic", "a YAML file"]
)
def test_replay_of_a_file_that_is_no_bag_raises(
    kind: str, tmp_path: Path, rng: np.random.Generator
) -> None:
    path = _not_bags(tmp_path, rng)[kind]
    published: list[str] = []
    with pytest.raises(InputError, match="not an MCAP file"):
        replay(path, rate=1000.0, node=_replay_node(published))
    assert published == []


def test_sea_replay_of_random_bytes_is_one_line(
    tmp_path: Path, rng: np.random.Generator, ros_env: dict[str, str]
) -> None:
    path = _not_bags(tmp_path, rng)["random bytes"]
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "replay", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=ros_env,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.count("\n") == 1 and "not an MCAP file" in proc.stderr, proc.stderr
    assert "published" not in proc.stdout


def _truncated_copy(path: Path, tmp_path: Path) -> tuple[Path, int]:
    """The bag cut in its last chunk, as a SIGKILL leaves it; and the messages before it."""
    with open(path, "rb") as f:
        chunks = [c for c in make_reader(f).get_summary().chunk_indexes]
    cut = chunks[-1].chunk_start_offset + chunks[-1].chunk_length // 2
    copy = tmp_path / "truncated.mcap"
    copy.write_bytes(path.read_bytes()[:cut])
    with BagReader(path) as bag:
        complete = sum(
            1 for m in bag.raw_messages() if m.log_time_ns < chunks[-1].message_start_time
        )
    return copy, complete


def test_a_truncated_bag_is_read_to_its_last_chunk_and_said_so(
    tmp_path: Path,
    rng: np.random.Generator,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:
    bag = write_loop_mcap(tmp_path / "run.mcap", 400, rng)
    copy, before_last_chunk = _truncated_copy(bag, tmp_path)
    published: list[str] = []
    with caplog.at_level(logging.WARNING):
        assert replay(copy, rate=1000.0, node=_replay_node(published)) == before_last_chunk
    assert "truncated" in caplog.text and str(copy) in caplog.text
    assert cli.main(["analyze", "--controller", "dsc", str(copy)]) == 0
    out = capsys.readouterr().out
    assert f"TRUNCATED: {copy}: truncated MCAP" in out
    assert out.count("killed?") == 1


def test_a_complete_bag_gets_no_truncation_or_killed_line(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_loop_mcap(tmp_path / "run.mcap", 400, rng)
    assert cli.main(["analyze", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "TRUNCATED" not in out and "killed" not in out
    assert "written offline" in out


# --- item 9: another arm's bag is refused, with the names found --------------------------------

OTHER_ARM = ["shoulder", "elbow", "shoulder_motor", "elbow_motor"]


@pytest.mark.parametrize(
    ("states", "reference"),
    [
        (OTHER_ARM, OTHER_ARM[:2]),  # another robot
        (OTHER_ARM, JOINT_NAMES[:2]),  # another driver of this arm
        (["joint2", "joint1", "motor2", "motor1"], JOINT_NAMES[:2]),  # this arm, other order
        (JOINT_NAMES, ["shoulder", "elbow"]),  # another trajectory
    ],
)
def test_analyze_refuses_a_bag_of_other_joint_names(
    states: list[str],
    reference: list[str],
    tmp_path: Path,
    rng: np.random.Generator,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = write_loop_mcap(tmp_path / "other.mcap", 300, rng, lambda _i: states, reference)
    code, err = run_sea(["analyze", str(path)], capsys)
    found = states if states != JOINT_NAMES else reference
    assert_one_line_error(code, err, "analyze", str(path), str(found), "--joint-names")


def test_analyze_takes_the_arms_own_names(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_loop_mcap(tmp_path / "other.mcap", 300, rng, lambda _i: OTHER_ARM, OTHER_ARM[:2])
    names = ["--joint-names", "shoulder,elbow", "--motor-names", "shoulder_motor,elbow_motor"]
    assert cli.main(["analyze", str(path), *names]) == 0
    default = write_loop_mcap(tmp_path / "default.mcap", 300, np.random.default_rng(1))
    assert cli.main(["analyze", str(default), "--joint-names", "joint1,joint2"]) == 0
    # A wrong count of motor names is an error of the options, not of the bag.
    code, err = run_sea(["analyze", str(path), *names[:2], "--motor-names", "m"], capsys)
    assert_one_line_error(code, err, "analyze", "motor-names")


# --- item 11: sea bag repair ---------------------------------------------------------------


def test_bag_repair_of_a_file_that_is_no_bag_is_one_line(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    for kind, path in _not_bags(tmp_path, rng).items():
        out = tmp_path / "out.mcap"
        code, err = run_sea(["bag", "repair", str(path), str(out)], capsys)
        assert_one_line_error(code, err, "bag repair", str(path), "not an MCAP file")
        assert not out.exists(), kind


def test_bag_repair_refuses_to_overwrite_its_input(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_loop_mcap(tmp_path / "run.mcap", 50, rng)
    size = bag.stat().st_size
    code, err = run_sea(["bag", "repair", str(bag), str(tmp_path / "." / "run.mcap")], capsys)
    assert_one_line_error(code, err, "bag repair", "overwrite")
    assert bag.stat().st_size == size


def test_a_repaired_bag_is_analysed_as_complete_and_says_where_it_came_from(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_loop_mcap(tmp_path / "run.mcap", 400, rng)
    copy, before_last_chunk = _truncated_copy(bag, tmp_path)
    repaired = tmp_path / "repaired.mcap"
    assert cli.main(["bag", "repair", str(copy), str(repaired)]) == 0
    assert f"{before_last_chunk} messages" in capsys.readouterr().out
    with BagReader(repaired) as reader:
        assert reader.complete and reader.library == LIBRARY
        assert sum(t.message_count for t in reader.topics.values()) == before_last_chunk
    assert cli.main(["analyze", "--controller", "dsc", str(repaired)]) == 0
    out = capsys.readouterr().out
    assert "TRUNCATED" not in out and f"repaired from {copy}" in out


# --- issue 14 item 8: rosbag2 folders ----------------------------------------------------------


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_rosbag2_folder_is_analysed_and_replayed_like_a_file(
    storage: str, tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = write_loop_rosbag2(tmp_path / "rosbag2_run", 400, np.random.default_rng(7), storage)
    single = write_loop_mcap(tmp_path / "run.mcap", 400, np.random.default_rng(7))
    assert cli.main(["analyze", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "killed" not in out and "TRUNCATED" not in out
    assert f"written by rosbag2 {storage}" in out
    expected, got = load_run(single), load_run(folder)
    for attr in ("position", "velocity", "effort", "reference_position", "torque_command"):
        np.testing.assert_array_equal(getattr(got, attr), getattr(expected, attr))
    assert got.joint_names == expected.joint_names
    assert [d.name for d in got.diagnostics] == [d.name for d in expected.diagnostics]
    published: list[str] = []
    assert replay(folder, rate=1000.0, node=_replay_node(published)) == len(published)
    with BagReader(single) as bag:
        assert published == [m.topic for m in bag.raw_messages()]


def test_a_folder_that_is_no_rosbag2_bag_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    code, err = run_sea(["analyze", str(folder)], capsys)
    assert_one_line_error(code, err, "analyze", str(folder), "metadata.yaml")
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    code, err = run_sea(["analyze", str(folder)], capsys)
    assert_one_line_error(code, err, "analyze", str(folder), "not a readable bag")


@pytest.mark.parametrize("where", ["a chunk", "the summary"])
def test_analyze_of_a_corrupt_complete_bag_is_one_line(
    where: str, tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    # Found trying: rosbags raised RuntimeError (lz4) and MemoryError (a length field) here.
    path = write_loop_mcap(tmp_path / "run.mcap", 300, rng)
    data = bytearray(path.read_bytes())
    start = len(data) // 3 if where == "a chunk" else len(data) - 200
    for i in range(start, start + 40):
        data[i] ^= 0x5A
    path.write_bytes(data)
    code, err = run_sea(["analyze", str(path)], capsys)
    assert_one_line_error(code, err, "analyze", str(path))


def test_a_truncated_bag_with_a_corrupt_chunk_is_read_up_to_it(
    tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_loop_mcap(tmp_path / "run.mcap", 400, rng)
    copy, _ = _truncated_copy(bag, tmp_path)
    with open(bag, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]
    data = bytearray(copy.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle : middle + 40] = bytes(40)
    copy.write_bytes(data)
    with BagReader(bag) as complete:
        before = sum(1 for m in complete.raw_messages() if m.log_time_ns < chunk.message_start_time)
    with BagReader(copy) as truncated:
        assert sum(t.message_count for t in truncated.topics.values()) == before
    assert cli.main(["analyze", "--controller", "dsc", str(copy)]) == 0
    assert f"{before} messages" in capsys.readouterr().out


def test_throttled_logger_logs_once_per_period_and_site() -> None:
    """Bad input at 1 kHz: one line a second per site, the others dropped without rclpy."""
    from sea_plant.ros_common import ThrottledLogger

    lines: list[tuple[str, str]] = []

    class Logger:
        def info(self, m: str) -> None:
            lines.append(("info", m))

        def warning(self, m: str) -> None:
            lines.append(("warning", m))

        def error(self, m: str) -> None:
            lines.append(("error", m))

    now = [0.0]
    log = ThrottledLogger(Logger(), 1.0, clock=lambda: now[0])
    for k in range(3000):  # 3 s of bad states and bad references at 1 kHz
        now[0] = k * 1e-3
        log.warning("state", f"state {k}")
        log.error("reference", f"reference {k}")
    assert lines == [
        ("warning", "state 0"),
        ("error", "reference 0"),
        ("warning", "state 1000"),
        ("error", "reference 1000"),
        ("warning", "state 2000"),
        ("error", "reference 2000"),
    ]
