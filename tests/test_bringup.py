"""End to end: ``sea run`` starts the four nodes as real processes, records, stops, analyses.

Every run gets its own ROS domain (domain_coordinator, through ros_helpers) with discovery on
loopback, and every wait is bounded by a timeout that only stops a hang. The lockstep runs
are checked against the offline loop of the same config (:func:`simulation.simulate`), with
the bag read back twice: by ``sea analyze``'s code and directly with rosbags' AnyReader.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from domain_coordinator import domain_id
from mcap.reader import make_reader
from ros_helpers import rclpy_context, ros_environment, spin_until, wait_until
from rosbags.highlevel import AnyReader

from sea_bringup_scripts import cli, plan, processes, supervisor
from sea_bringup_scripts.analyze import (
    BagAnalysis,
    analyze_bag,
    format_report,
    plant_steps,
    table_rows,
)
from sea_bringup_scripts.config import (
    DDS_PROFILE,
    DDS_PROFILE_VARIABLE,
    build_experiment,
    config_dir,
    load_config,
)
from sea_bringup_scripts.metrics import run_metrics
from sea_bringup_scripts.nodes import (
    CONTROLLER_SPECS,
    DEFAULT_RT_PRIORITY,
    PLANT,
    RECORDER,
    WATCHER,
    NodeSpec,
    run_nodes,
)
from sea_bringup_scripts.plan import logs_dir, plan_run, ros_args
from sea_bringup_scripts.processes import NodeProcess, stop_processes
from sea_bringup_scripts.recording import METADATA_NAME
from sea_bringup_scripts.sim import format_table
from sea_bringup_scripts.simulation import simulate
from sea_plant.ros_common import LOOP_PUBLISHER_QOS

# The fixtures of ros_helpers (ros_env, ros_domain).
pytest_plugins = ["ros_helpers"]

LOCKSTEP_DURATION_S = 1.0
REALTIME_DURATION_S = 2.0
# Bounds on hangs, not timing thresholds (a lockstep second takes a few wall seconds).
RUN_TIMEOUT_S = 300.0
STARTED = re.compile(r"^started (\S+) \(pid (\d+)\)", re.MULTILINE)


@dataclass
class SeaRun:
    """A finished ``sea run``: its bag, exit code, output and the pids of its nodes."""

    bag: Path
    config: Path
    returncode: int
    stdout: str
    stderr: str

    @property
    def pids(self) -> dict[str, int]:
        return {name: int(pid) for name, pid in STARTED.findall(self.stdout)}

    def output(self) -> str:
        return f"--- stdout ---\n{self.stdout}\n--- stderr ---\n{self.stderr}"


def sea_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sea_bringup_scripts.cli", *args]


def run_args(
    bag: Path,
    config: Path,
    controller: str,
    mode: str,
    duration: float,
    domain: int,
    *extra: str,
):
    return sea_command(
        "run",
        "--controller",
        controller,
        "--mode",
        mode,
        "--duration",
        str(duration),
        "--config",
        str(config),
        "--bag",
        str(bag),
        "--domain-id",
        str(domain),
        *extra,
    )


def sea_run(
    tmp: Path, controller: str, mode: str, duration: float, config: Path, *extra: str
) -> SeaRun:
    """``sea run`` to completion in a domain of its own (``extra``: more options)."""
    bag = tmp / f"{controller}_{mode}.mcap"
    with domain_id() as domain:
        result = subprocess.run(
            run_args(bag, config, controller, mode, duration, domain, *extra),
            env=ros_environment(domain),
            cwd=tmp,
            capture_output=True,
            text=True,
            timeout=RUN_TIMEOUT_S,
            check=False,
        )
    return SeaRun(bag, config, result.returncode, result.stdout, result.stderr)


def paper_config(tmp: Path, **replace: str) -> Path:
    """A copy of paper.yaml in ``tmp`` (a unique path, found in the nodes' command lines)."""
    text = (config_dir() / "paper.yaml").read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / "config.yaml"
    path.write_text(text)
    return path


@contextlib.contextmanager
def background_run(
    tmp: Path, bag: Path, controller: str, mode: str, duration: float, *extra: str
) -> Iterator[tuple[subprocess.Popen, Path, Path]]:
    """``sea run`` of paper.yaml started in the background, in a domain of its own.

    Yields the process and the files of its stdout and stderr; kills it on the way out if it
    still runs.
    """
    out, err = tmp / "stdout", tmp / "stderr"
    with (
        domain_id() as domain,
        open(out, "w") as stdout,
        open(err, "w") as stderr,
        subprocess.Popen(
            run_args(bag, paper_config(tmp), controller, mode, duration, domain, *extra),
            env=ros_environment(domain),
            cwd=tmp,
            stdout=stdout,
            stderr=stderr,
        ) as sea,
    ):
        try:
            yield sea, out, err
        finally:
            if sea.poll() is None:
                sea.kill()


def started_plant(stdout: Path) -> bool:
    """Whether a ``sea run`` writing to ``stdout`` has started its last node, the plant."""
    return "started plant_node" in stdout.read_text()


def processes_left(pids: dict[str, int], marker: str) -> list[str]:
    """Processes in a run's process groups, or with ``marker`` in their command line.

    Read from /proc (no psutil): ``stat`` gives the process group, ``cmdline`` the arguments.
    """
    groups = set(pids.values())
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # exited meanwhile
            continue
        # Fields after the command name (which may contain spaces) in parentheses.
        state, _ppid, pgid = stat.rsplit(")", 1)[1].split()[:3]
        if state != "Z" and (int(pgid) in groups or marker in cmdline):
            found.append(f"{entry.name}: {cmdline}")
    return found


def offline(config: Path, controller: str, duration: float):
    exp = build_experiment(load_config(config), controller, None, duration)
    return exp, simulate(exp.plant, exp.controller, exp.reference, exp.duration, exp.x0, exp.dt)


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def recorder_counts(bag: Path) -> dict[str, dict[str, int]]:
    with open(bag, "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return {topic: json.loads(c) for topic, c in records[METADATA_NAME].items()}


# -- pieces of the run and of the analysis, without ROS ------------------------------------------


@pytest.mark.parametrize("t0", [0.0, 1.797e9], ids=["sim_time", "wall_clock"])
def test_plant_steps_finds_every_gap_and_repeat(rng, t0):
    dt = 1e-3
    steps = np.arange(3000)
    missing = rng.choice(np.arange(1, 2999), size=7, replace=False)
    kept = np.delete(steps, missing)
    repeats = rng.choice(kept, size=4, replace=False)
    recorded = np.sort(np.concatenate([kept, repeats]))
    # Stamps as the plant writes them (integer ns), read back as float seconds.
    stamps = (round(t0 * 1e9) + recorded * round(dt * 1e9)) * 1e-9
    found = plant_steps(stamps)
    np.testing.assert_allclose(found.period, dt, rtol=1e-6)
    np.testing.assert_array_equal(found.step, recorded)
    holes = {round(g.start / dt): g.missing for g in found.gaps}
    # Consecutive missing steps form one gap.
    expected: dict[int, int] = {}
    for k in sorted(missing):
        start = next((s for s, n in expected.items() if s + n == k), k)
        expected[start] = expected.get(start, 0) + 1
    assert holes == expected
    assert found.repeated == repeats.size and found.off_grid == 0 and found.head == 0


@pytest.mark.parametrize("sign", [1, -1], ids=["recorder_late", "trajectory_late"])
def test_plant_steps_count_from_the_trajectory_start(rng, sign):
    # Step 0 is the first reference's stamp: states recorded before it (a real-time plant
    # braked until the trajectory starts) get negative steps; states of the trajectory the
    # recorder missed are its head.
    dt, offset = 1e-3, sign * int(rng.integers(1, 500))
    start = 1.797e9
    stamps = start + np.arange(offset, offset + 1000) * dt
    found = plant_steps(stamps, origin=start)
    np.testing.assert_array_equal(found.step, np.arange(offset, offset + 1000))
    np.testing.assert_allclose(found.origin, start, rtol=0, atol=1e-6)
    assert found.head == max(offset, 0) and found.gaps == []


def test_ros_args_keep_strings_strings():
    args = ros_args("cfg.yaml", {"output": "123", "mode": "lockstep", "use_sim_time": True})
    assert args == [
        "--ros-args",
        "--params-file",
        "cfg.yaml",
        "-p",
        'output:="123"',
        "-p",
        'mode:="lockstep"',
        "-p",
        "use_sim_time:=true",
    ]


def test_stop_escalates_to_sigterm_then_sigkill(tmp_path):
    # One process exits on SIGINT, one only on SIGTERM, one ignores both.
    codes = {
        "polite": "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))",
        "stubborn": "signal.signal(signal.SIGINT, signal.SIG_IGN)",
        "deaf": "signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)",
    }
    processes = []
    for name, setup in codes.items():
        code = f"import signal, sys, time\n{setup}\nprint('ready', flush=True)\ntime.sleep(60)"
        spec = NodeSpec(name, "pkg", name, "mod", 0, False)
        processes.append(
            NodeProcess(spec, [sys.executable, "-c", code], tmp_path / f"{name}.log", os.environ)
        )
    for p in processes:
        assert wait_until(lambda p=p: "ready" in p.log_path.read_text(), RUN_TIMEOUT_S)
    endings = stop_processes([processes], timeout_s=1.0)
    assert endings["polite"].clean
    assert endings["stubborn"].code == -signal.SIGTERM and endings["stubborn"].escalated
    assert endings["deaf"].code == -signal.SIGKILL and endings["deaf"].signal == signal.SIGKILL
    assert all(p.poll() is not None for p in processes)


# -- end to end -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, SeaRun]:
    """One lockstep run per controller, shared by the checks below."""
    runs = {}
    for controller in sorted(CONTROLLER_SPECS):
        tmp = tmp_path_factory.mktemp(f"lockstep_{controller}")
        runs[controller] = sea_run(
            tmp, controller, "lockstep", LOCKSTEP_DURATION_S, paper_config(tmp)
        )
    return runs


@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_lockstep_run_reproduces_sea_sim(lockstep_runs, controller):
    run = lockstep_runs[controller]
    assert run.returncode == 0, run.output()
    exp, sim = offline(run.config, controller, LOCKSTEP_DURATION_S)
    expected = run_metrics(sim.error, sim.u)
    analysis = analyze_bag(run.bag, LOCKSTEP_DURATION_S)
    # Every step recorded from t = 0 on (sea run's report says otherwise if not).
    assert analysis.steps.head == 0 and analysis.steps.gaps == [], run.output()
    assert analysis.lost == {}
    # The criterion: per-joint max tracking error equal to the offline one to 1e-6 rad.
    np.testing.assert_allclose(
        analysis.metrics["max_abs_error"], expected["max_abs_error"], rtol=0, atol=1e-6
    )
    # Same samples, same states, same torques: the lockstep loop is the offline loop.
    np.testing.assert_allclose(analysis.trace.t, sim.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(analysis.trace.q, sim.q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(analysis.trace.u, sim.u, rtol=1e-6, atol=1e-6)
    for key in ("rms_error", "max_abs_torque", "torque_total_variation"):
        np.testing.assert_allclose(analysis.metrics[key], expected[key], rtol=1e-6, atol=1e-9)
    assert analysis.controller == controller and analysis.mode == "lockstep"
    # sea run printed the table of this analysis (sea sim's format).
    assert format_table(table_rows([analysis])) in run.stdout
    assert format_report(analysis) in run.stdout
    # Node logs are kept next to the bag.
    assert {p.stem for p in logs_dir(run.bag).glob("*.log")} == {
        s.name for s in run_nodes(controller)
    }


def test_composed_lockstep_run_reproduces_sea_sim(tmp_path):
    """``sea run --composed``: the loop's three nodes in one process, the same experiment."""
    run = sea_run(
        tmp_path, "dsc", "lockstep", LOCKSTEP_DURATION_S, paper_config(tmp_path), "--composed"
    )
    assert run.returncode == 0, run.output()
    _exp, sim = offline(run.config, "dsc", LOCKSTEP_DURATION_S)
    analysis = analyze_bag(run.bag, LOCKSTEP_DURATION_S)
    assert analysis.steps.head == 0 and analysis.steps.gaps == [] and analysis.lost == {}
    np.testing.assert_allclose(analysis.trace.q, sim.q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(analysis.trace.u, sim.u, rtol=1e-6, atol=1e-6)
    # Two processes; the lifecycle driven through the composed nodes' own services.
    assert {p.stem for p in logs_dir(run.bag).glob("*.log")} == {"sea_recorder", "composed_loop"}
    for line in ("dsc_node: activate -> active", "plant_node: shutdown -> finalized"):
        assert line in run.stdout


@pytest.mark.parametrize("controller", sorted(CONTROLLER_SPECS))
def test_lockstep_bag_read_with_rosbags(lockstep_runs, controller):
    """Direct checks with rosbags, independent of run_data.load_run and sea analyze."""
    run = lockstep_runs[controller]
    assert run.returncode == 0, run.output()
    exp, sim = offline(run.config, controller, LOCKSTEP_DURATION_S)
    dt_ns = round(exp.dt * 1e9)
    with AnyReader([run.bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        expected_types = {
            "/joint_states": "sensor_msgs/msg/JointState",
            "/reference": "trajectory_msgs/msg/JointTrajectory",
            "/torque_command": "std_msgs/msg/Float64MultiArray",
            "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
            "/clock": "rosgraph_msgs/msg/Clock",
        }
        if controller == "adaptive":  # its parameter estimates are published and recorded
            expected_types["/estimates"] = "std_msgs/msg/Float64MultiArray"
        managed = ["plant_node", CONTROLLER_SPECS[controller].name]
        for name in managed:  # sea run drives their lifecycle; the bag shows it
            expected_types[f"/{name}/transition_event"] = "lifecycle_msgs/msg/TransitionEvent"
        assert types == expected_types
        states, references, clock = {}, {}, []
        transitions = {name: [] for name in managed}
        for conn, _, data in reader.messages():
            msg = reader.deserialize(data, conn.msgtype)
            if conn.topic.endswith("/transition_event"):
                transitions[conn.topic.split("/")[1]].append(msg.goal_state.label)
            elif conn.topic == "/joint_states":
                assert list(msg.name) == ["joint1", "joint2", "motor1", "motor2"]
                states[stamp_ns(msg.header.stamp)] = msg
            elif conn.topic == "/reference":  # a window: point k for stamp + time_from_start
                for point in msg.points:
                    t = stamp_ns(msg.header.stamp) + stamp_ns(point.time_from_start)
                    references.setdefault(t, point)
            elif conn.topic == "/clock":
                clock.append(stamp_ns(msg.clock))
    # Each managed node went configure, activate, deactivate, cleanup, shutdown, every event
    # recorded (sea run waits for the recorder's match before the first transition).
    lifecycle = [
        "configuring", "inactive", "activating", "active", "deactivating", "inactive",
        "cleaningup", "unconfigured", "shuttingdown", "finalized",
    ]  # fmt: skip
    assert transitions[managed[1]] == lifecycle
    assert transitions["plant_node"] == lifecycle
    # Lockstep: the plant's sim time runs from 0 in steps of dt, none missing; /clock too.
    stamps = np.array(sorted(states))
    np.testing.assert_array_equal(stamps, np.arange(stamps.size) * dt_ns)
    assert sorted(set(clock)) == stamps.tolist()
    assert stamps[-1] >= round(LOCKSTEP_DURATION_S * 1e9) + dt_ns
    # Per-joint max tracking error over sea sim's samples, paired by stamp.
    samples = sim.t.size
    error = np.array(
        [
            np.asarray(references[s].positions) - np.asarray(states[s].position[:2])
            for s in stamps[:samples]
        ]
    )
    np.testing.assert_allclose(
        np.abs(error).max(axis=0), np.abs(sim.error).max(axis=0), rtol=0, atol=1e-6
    )
    # The torque applied over [t_k, t_k+1] is the motor effort of the state at t_k+1.
    applied = np.array([states[s].effort[2:] for s in stamps[1 : samples + 1]])
    np.testing.assert_allclose(applied, sim.u, rtol=1e-6, atol=1e-6)


def assert_accounted_realtime_bag(bag: Path, record_property) -> BagAnalysis:
    """A realtime bag's analysis, after checking that every state is accounted for.

    The recorder wrote what it received, the bag holds what it wrote, the stamps lie on the
    exact 1 kHz grid without repeats, and every plant step between the first and the last
    recorded state is either in the bag or reported missing (``sea analyze``'s GAP line).
    Whether states are missing at all is the machine's doing in real time: the recorder runs
    last, below the loop (docs/safety.md, "Recorder stalls"), so the count is a figure.
    """
    analysis = analyze_bag(bag)
    counts = recorder_counts(bag)
    assert set(counts) >= {"/joint_states", "/reference", "/torque_command", "/diagnostics"}
    for topic, c in counts.items():
        assert c["written"] == c["received"], topic
        if c["written"]:
            assert analysis.message_counts[topic] == c["written"], topic
    steps = analysis.steps
    assert steps.repeated == 0 and steps.off_grid == 0
    np.testing.assert_allclose(steps.period, 1e-3, rtol=1e-6)
    assert steps.step.size + steps.missing == steps.step[-1] - steps.step[0] + 1 > 1
    assert (steps.missing > 0) == ("GAP:" in format_report(analysis))
    assert "/clock" not in analysis.message_counts and analysis.mode == "realtime"
    record_property("missing_plant_steps", steps.missing)
    record_property("joint_states_rate_hz", analysis.joint_states_rate)
    print(
        f"realtime: {analysis.joint_states_rate:.1f} joint_states/s received, "
        f"{steps.missing} of {steps.missing + steps.step.size} plant steps missing"
    )
    return analysis


def assert_ended_cleanly_or_reported_a_stall(code: int, bag: Path, stderr: str) -> None:
    """Exit 0, or, if the machine stalled the plant past command_timeout, exit 1 saying so.

    A real-time run on a shared machine can be stalled (issue 12: the plant then brakes,
    skips the periods, and sea run warns and exits 1); the recording is checked either way.
    """
    if code == 0:
        assert "fell behind its clock" not in stderr
        return
    stats = json.loads(plan.plant_stats_path(bag).read_text())
    assert code == 1 and stats["stalls"] > 0, stderr
    assert "fell behind its clock" in stderr
    print(f"the plant stalled {stats['stalls']} times (longest {stats['stall_ms_max']:.0f} ms)")


def test_realtime_run_records_1khz_and_accounts_for_every_step(tmp_path, record_property):
    run = sea_run(tmp_path, "dsc", "realtime", REALTIME_DURATION_S, paper_config(tmp_path))
    assert_ended_cleanly_or_reported_a_stall(run.returncode, run.bag, run.stderr)
    analysis = assert_accounted_realtime_bag(run.bag, record_property)
    assert 100.0 < analysis.joint_states_rate < 10_000.0


def test_recorder_stopped_twice_mid_run_records_on_and_accounts_for_every_step(
    tmp_path, record_property
):
    """The recorder process frozen (SIGSTOP) for 0.6 s, twice, while the loop runs at 1 kHz:
    a recorder starved of CPU. It must come back, record on to the end of the run and account
    for every plant step. (Normal scheduling, so that it then gets CPU to catch up: with
    the suite's queues and heartbeat it lost nothing in 7 of 7 runs here, docs/safety.md.)
    """
    bag = tmp_path / "stalls.mcap"
    run = background_run(tmp_path, bag, "dsc", "realtime", 4.0, "--rt-priority", "0")
    with run as (sea, out, err):

        def active() -> bool:
            return out.read_text().count("activate -> active") == 2 or sea.poll() is not None

        assert wait_until(active, RUN_TIMEOUT_S)
        recorder = dict(STARTED.findall(out.read_text())).get(RECORDER.name)
        assert recorder and sea.poll() is None, out.read_text() + err.read_text()
        for _ in range(2):
            time.sleep(0.5)
            os.killpg(int(recorder), signal.SIGSTOP)
            time.sleep(0.6)
            os.killpg(int(recorder), signal.SIGCONT)
        code = sea.wait(RUN_TIMEOUT_S)
    assert_ended_cleanly_or_reported_a_stall(code, bag, err.read_text())
    steps = assert_accounted_realtime_bag(bag, record_property).steps
    # Recorded to the end of the run (4 s of plant time), well past the stalls.
    assert steps.step[-1] >= 4000


def test_nodes_load_the_suite_dds_profile_unless_one_is_set(tmp_path):
    env = plan.run_environment(None, base={})
    profile = Path(env[DDS_PROFILE_VARIABLE])
    assert profile == config_dir() / DDS_PROFILE and profile.is_file()
    own = str(tmp_path / "mine.xml")
    assert plan.run_environment(3, base={DDS_PROFILE_VARIABLE: own})[DDS_PROFILE_VARIABLE] == own


def test_dds_profile_resends_lost_samples_well_within_the_loop_history():
    """The writers' heartbeat period (when a reader can ask for what it lost) is a small part
    of the time the loop's publishers keep their samples (depth / 1 kHz)."""
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ElementTree.parse(config_dir() / DDS_PROFILE).getroot()
    (writer,) = root.findall("d:profiles/d:data_writer", ns)
    assert writer.get("is_default_profile") == "true"
    period = writer.find("d:times/d:heartbeatPeriod", ns)
    heartbeat_s = int(period.findtext("d:sec", "0", ns)) + 1e-9 * int(
        period.findtext("d:nanosec", "0", ns)
    )
    history_s = LOOP_PUBLISHER_QOS.depth / 1000.0  # at the loop's 1 kHz
    assert 0.0 < heartbeat_s <= history_s / 10


def test_node_with_bad_parameter_stops_the_run(tmp_path):
    # A node-only parameter (sea run checks the experiment's own before starting anything:
    # the trajectory's hold_time, which this test used, is one of them since sea sim reads
    # every trajectory option).
    config = paper_config(tmp_path, **{"substeps: 1": "substeps: 1\n    command_timeout: -1.0"})
    run = sea_run(tmp_path, "dsc", "lockstep", LOCKSTEP_DURATION_S, config)
    assert run.returncode != 0
    assert "node plant_node died (exit code 2)" in run.stderr, run.output()
    assert "invalid parameter 'command_timeout'" in run.stderr, run.output()
    assert run.pids, run.output()
    assert processes_left(run.pids, str(tmp_path)) == []


def test_bad_parameter_of_the_experiment_stops_sea_run_before_any_node(tmp_path):
    """The experiment's parameters (here the trajectory's hold_time) are checked offline
    first, with the node's own table: one line, exit 2, nothing started."""
    config = paper_config(tmp_path, **{"t_start: 0.0": "t_start: 0.0\n    hold_time: -1.0"})
    run = sea_run(tmp_path, "dsc", "lockstep", LOCKSTEP_DURATION_S, config)
    assert run.returncode == 2, run.output()
    assert run.stderr == "sea run: error: invalid parameter 'hold_time': -1.0 (allowed: [0, inf))\n"
    assert not run.pids, run.output()


def test_refused_transition_stops_the_run_naming_node_and_transition(tmp_path):
    spec = CONTROLLER_SPECS["bc"]
    bag = tmp_path / "refused.mcap"
    run_plan = plan_run("bc", "lockstep", bag)
    command = plan.process_command(run_plan, spec, paper_config(tmp_path), tmp_path)
    with domain_id() as domain:
        watcher = supervisor.LoopWatcher(domain)
        env = ros_environment(domain)
        run = supervisor.Supervisor(run_plan, {spec.name: command}, tmp_path, env, watcher)
        try:
            run.start(spec)
            # autostart:=false: the node waits in unconfigured, where activate is refused.
            with pytest.raises(supervisor.RunError) as raised:
                run.transition(spec, "activate", RUN_TIMEOUT_S)
            endings = run.stop()
        finally:
            run.close()
            run.stop()
            watcher.close()
    message = str(raised.value)
    assert "node /bc_node: activate failed" in message, message
    assert "now unconfigured" in message
    assert raised.value.exit_code == supervisor.EXIT_FAILED
    assert endings["bc_node"].clean


def test_killed_node_stops_the_run_and_no_process_is_left(tmp_path):
    bag = tmp_path / "killed.mcap"
    with background_run(tmp_path, bag, "bc", "lockstep", 60.0) as (sea, out, err):
        assert wait_until(lambda: started_plant(out) or sea.poll() is not None, RUN_TIMEOUT_S)
        assert started_plant(out), out.read_text() + err.read_text()
        pids = {n: int(p) for n, p in STARTED.findall(out.read_text())}
        time.sleep(1.0)  # let the loop run a little; any moment would do
        os.kill(pids["bc_node"], signal.SIGKILL)
        code = sea.wait(RUN_TIMEOUT_S)
    assert code != 0
    assert "node bc_node died (signal SIGKILL)" in err.read_text(), err.read_text()
    assert processes_left(pids, str(tmp_path)) == []


def test_interrupted_sea_run_stops_its_nodes(tmp_path):
    bag = tmp_path / "int.mcap"
    with background_run(tmp_path, bag, "dsc", "realtime", 60.0) as (sea, out, err):
        assert wait_until(lambda: started_plant(out) or sea.poll() is not None, RUN_TIMEOUT_S)
        assert started_plant(out), out.read_text() + err.read_text()
        time.sleep(1.0)  # let the loop run a little; any moment would do
        sea.send_signal(signal.SIGTERM)
        code = sea.wait(RUN_TIMEOUT_S)
    assert code == 128 + signal.SIGTERM, err.read_text()
    assert "interrupted by SIGTERM" in err.read_text()
    pids = {n: int(p) for n, p in STARTED.findall(out.read_text())}
    assert len(pids) == 4
    assert processes_left(pids, str(tmp_path)) == []


def test_analyze_prints_the_table_and_writes_sim_json_keys(lockstep_runs, tmp_path, capsys):
    run = lockstep_runs["dsc"]
    assert run.returncode == 0, run.output()
    sim_json, bag_json = tmp_path / "sim.json", tmp_path / "bag.json"
    assert cli.main(["sim", "--duration", "0.05", "--json", str(sim_json)]) == 0
    capsys.readouterr()
    code = cli.main(
        ["analyze", str(run.bag), "--duration", str(LOCKSTEP_DURATION_S), "--json", str(bag_json)]
    )
    printed = capsys.readouterr().out
    assert code == 0
    analysis = analyze_bag(run.bag, LOCKSTEP_DURATION_S)
    assert format_table(table_rows([analysis])) in printed
    from_sim, from_bag = json.loads(sim_json.read_text()), json.loads(bag_json.read_text())
    assert set(from_bag) == set(from_sim)
    assert set(from_bag["settings"]) >= {"controller", "case", "duration_s", "control_period_s"}
    for key in set(from_sim) - {"settings"}:
        assert from_bag[key] == analysis.metrics[key]
    np.testing.assert_allclose(from_bag["settings"]["duration_s"], LOCKSTEP_DURATION_S)


def test_analyze_compares_two_bags(lockstep_runs, tmp_path, capsys):
    bags = [lockstep_runs[c].bag for c in ("dsc", "bc")]
    for c in ("dsc", "bc"):
        assert lockstep_runs[c].returncode == 0, lockstep_runs[c].output()
    out_json, plot = tmp_path / "both.json", tmp_path / "fig.png"
    code = cli.main(["analyze", *map(str, bags), "--json", str(out_json), "--plot", str(plot)])
    printed = capsys.readouterr().out
    assert code == 0
    analyses = [analyze_bag(b) for b in bags]
    assert format_table(table_rows(analyses)) in printed
    payload = json.loads(out_json.read_text())
    assert [p["settings"]["controller"] for p in payload] == ["dsc", "bc"]
    assert [p["max_abs_error"] for p in payload] == [a.metrics["max_abs_error"] for a in analyses]
    assert sorted(p.name for p in tmp_path.glob("fig_joint*.png")) == [
        "fig_joint1.png",
        "fig_joint2.png",
    ]


def test_replay_republishes_the_recorded_states(lockstep_runs, ros_env, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    run = lockstep_runs["dsc"]
    assert run.returncode == 0, run.output()
    recorded = analyze_bag(run.bag).message_counts["/joint_states"]
    received = []
    with rclpy_context() as context:
        node = rclpy.create_node("replay_listener", context=context)
        qos = QoSProfile(depth=recorded, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(
            JointState, "joint_states", lambda m: received.append(stamp_ns(m.header.stamp)), qos
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        with open(tmp_path / "replay.log", "w") as log:
            replay = subprocess.Popen(
                sea_command(
                    "replay",
                    str(run.bag),
                    "--rate",
                    "1",
                    "--topic",
                    "/joint_states",
                    "--wait-for-subscribers",
                    str(RUN_TIMEOUT_S),
                    "--domain-id",
                    ros_env["ROS_DOMAIN_ID"],
                ),
                env=ros_env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            try:
                spin_until(executor, lambda: len(received) >= recorded, RUN_TIMEOUT_S)
                code = replay.wait(RUN_TIMEOUT_S)
            finally:
                if replay.poll() is None:
                    replay.kill()
        executor.shutdown()
        node.destroy_node()
    output = (tmp_path / "replay.log").read_text()
    assert code == 0, output
    assert f"sea replay: {recorded} messages published" in output
    # The recorded states in the recorded order (a listener that fell behind may miss some of
    # them: the replay's publisher keeps the recorded KEEP_LAST 100).
    with AnyReader([run.bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        expected = [
            stamp_ns(reader.deserialize(data, c.msgtype).header.stamp)
            for c, _, data in reader.messages(connections=conns)
        ]
    assert received, output
    remaining = iter(expected)
    assert all(stamp in remaining for stamp in received)  # an ordered subsequence


def test_realtime_plant_writes_its_stats_next_to_the_bag(tmp_path):
    bag = tmp_path / "run.mcap"
    realtime = plan_run("dsc", "realtime", bag).nodes[PLANT.name].parameters
    assert realtime["stats_output"] == str(plan.plant_stats_path(bag))
    assert plan.plant_stats_path(bag).parent == plan.logs_dir(bag)
    assert "stats_output" not in plan_run("dsc", "lockstep", bag).nodes[PLANT.name].parameters


def test_process_cpu_seconds_reads_this_process():
    busy_until = time.process_time() + 0.05
    while time.process_time() < busy_until:
        pass
    # Clock ticks (1/100 s) against the exact process time: a tick apart at most.
    assert abs(processes.process_cpu_seconds(os.getpid()) - time.process_time()) < 0.5
    assert processes.process_cpu_seconds(2**22 + 12345) == 0.0  # no such process


def test_fifo_priorities_keep_sea_runs_order_and_stay_valid():
    """The plant first, then the controller, trajectory, recorder, watcher; 0: none at all."""
    for controller in CONTROLLER_SPECS:
        specs = [*run_nodes(controller)[::-1], WATCHER]  # plant, trajectory, controller, ...
        ranked = sorted(specs, key=lambda s: s.fifo_priority(DEFAULT_RT_PRIORITY), reverse=True)
        assert [s.name for s in ranked] == [
            PLANT.name,
            CONTROLLER_SPECS[controller].name,
            "trajectory_node",
            RECORDER.name,
            WATCHER.name,
        ]
        assert ranked[0].fifo_priority(DEFAULT_RT_PRIORITY) == DEFAULT_RT_PRIORITY
        for spec in specs:
            assert spec.fifo_priority(0) == 0
            assert spec.fifo_priority(1) == 1  # SCHED_FIFO's lowest, never 0 or below
    for command in ("run", "bench"):
        args = cli.build_parser(command).parse_args([command])
        assert args.rt_priority == DEFAULT_RT_PRIORITY, command


def test_realtime_priority_set_and_undone_on_a_child():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        error = processes.set_realtime_priority(child.pid, 5)
        if error is None:  # permitted here (CAP_SYS_NICE)
            assert os.sched_getscheduler(child.pid) == os.SCHED_FIFO
            assert os.sched_getparam(child.pid).sched_priority == 5
        assert processes.set_realtime_priority(child.pid, 0) in (None, error)
        if error is None:
            assert os.sched_getscheduler(child.pid) == os.SCHED_OTHER
    finally:
        child.kill()
        child.wait()
    assert processes.set_realtime_priority(child.pid, 5) is not None  # gone: the reason
