"""``sea check-driver``: the plant passes, each broken driver fails with the right reason.

End to end: ``python -m sea_bringup_scripts.cli check-driver --json ... -- COMMAND`` in the
test's own ROS domain against ``plant_node`` and the drivers of ``tests/broken_drivers.py``
(one fault each); then the rules of :mod:`sea_bringup_scripts.check_driver` on synthetic
samples, without ROS. A check run takes about 5 s (a 0.5 s rate window); the timeouts bound
hangs only.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import REPO, ros_domain, ros_env

from sea_bringup_scripts import check_driver_rules as rules

# Fixtures of ros_helpers, imported to be found by name.
__all__ = ["ros_domain", "ros_env"]

DRIVERS = REPO / "tests" / "broken_drivers.py"
# Bound on one whole check run (s): a hang, not a timing requirement.
RUN_TIMEOUT_S = 180.0


def sea_check_driver(args: list[str], env: dict) -> subprocess.CompletedProcess:
    """``sea check-driver ARGS`` as a process; its exit code and output."""
    return subprocess.run(
        [sys.executable, "-m", "sea_bringup_scripts.cli", "check-driver", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        check=False,
    )


def check_driver(command: list[str], env: dict, domain: int, tmp_path: Path):
    """Run ``sea check-driver`` on ``command``; (exit code, {check: (passed, reason)}, stdout)."""
    report = tmp_path / "verdicts.json"
    args = [
        "--timeout",
        "30",
        "--rate-window",
        "0.5",
        "--domain-id",
        str(domain),
        "--json",
        str(report),
        "--log",
        str(tmp_path / "driver.log"),
        "--",
        *command,
    ]
    done = sea_check_driver(args, env)
    output = done.stdout + done.stderr + (tmp_path / "driver.log").read_text(errors="replace")
    assert report.exists(), output
    checks = json.loads(report.read_text())["checks"]
    assert [c["name"] for c in checks] == list(rules.CHECKS), output
    return done.returncode, {c["name"]: (c["passed"], c["reason"]) for c in checks}, output


@pytest.mark.parametrize(
    "command",
    [
        ["-m", "sea_plant.plant_node", "--ros-args", "-p", "mode:=realtime"],
        # The driver skeleton with its loopback device, under plant_node's name.
        ["-m", "sea_plant.driver", "--ros-args", "-r", "__node:=plant_node"],
    ],
    ids=["plant_node", "driver_node"],
)
def test_plant_and_driver_skeleton_pass(ros_env, ros_domain, tmp_path, command):
    code, verdicts, output = check_driver([sys.executable, *command], ros_env, ros_domain, tmp_path)
    failed = {name: v for name, v in verdicts.items() if not v[0]}
    assert not failed, output
    assert code == 0, output


def test_conforming_test_driver_passes(ros_env, ros_domain, tmp_path):
    code, verdicts, output = check_driver(
        [sys.executable, str(DRIVERS), "--fault", "none"], ros_env, ros_domain, tmp_path
    )
    assert all(passed for passed, _ in verdicts.values()), output
    assert code == 0, output


@pytest.mark.parametrize(
    ("fault", "failing", "reason"),
    [
        ("wrong_names", "joint_names", "['j1', 'j2', 'm1', 'm2']: no joint1..jointN"),
        ("no_watchdog", "watchdog", "expected the safe torque [0.0, 0.0]"),
        ("wrong_rate", "rate", "stamps 100.0 Hz"),
        ("nan_accepted", "rejects_bad_commands", "motor effort [nan, nan]"),
        ("torque_inactive", "deactivate_zero_torque", "expected zero torque [0.0, 0.0]"),
    ],
)
def test_broken_driver_fails_the_right_check(ros_env, ros_domain, tmp_path, fault, failing, reason):
    code, verdicts, output = check_driver(
        [sys.executable, str(DRIVERS), "--fault", fault], ros_env, ros_domain, tmp_path
    )
    assert code == 1, output
    passed, text = verdicts[failing]
    assert not passed, output
    assert reason in text, output
    # The checks before the fault's still pass: the verdict names the fault, not a symptom.
    order = list(rules.CHECKS)
    for name in order[: order.index("joint_names")]:
        assert verdicts[name][0], (name, output)


def test_a_command_that_is_no_node_fails_the_first_check(ros_env, ros_domain, tmp_path):
    code, verdicts, output = check_driver(
        [sys.executable, "-c", "pass"], ros_env, ros_domain, tmp_path
    )
    assert code == 1
    passed, reason = verdicts["node_appears"]
    assert not passed and "process exited with code 0" in reason, output
    assert all(reason.startswith("not run") for _, reason in list(verdicts.values())[1:])


def test_a_command_that_cannot_start_exits_2_naming_it(ros_env, tmp_path):
    missing = str(tmp_path / "no_such_driver")
    done = sea_check_driver(["--", missing], ros_env)
    assert done.returncode == 2, done.stdout + done.stderr
    assert missing in done.stderr


# -- the rules, on synthetic samples -------------------------------------------------------------
def samples(
    n: int, count: int, period_ns: int, effort: np.ndarray | None = None, lag_ns: int = 10**5
) -> list[rules.Sample]:
    """``count`` conforming states of ``n`` joints, ``period_ns`` apart, ``lag_ns`` late."""
    motor = np.zeros(n) if effort is None else effort
    t0 = 1_700_000_000 * 10**9
    return [
        rules.Sample(
            t0 + k * period_ns + lag_ns,
            t0 + k * period_ns,
            tuple(rules.expected_names(n)),
            (0.0,) * (2 * n),
            (0.0,) * (2 * n),
            (0.0,) * n + tuple(motor),
        )
        for k in range(count)
    ]


@pytest.mark.parametrize("n", [1, 2, 3])
def test_names_any_order_pass_and_a_missing_or_repeated_name_fails(rng, n):
    names = rules.expected_names(n)
    assert rules.names_error(list(rng.permutation(names))) is None
    drop = names[int(rng.integers(len(names)))]
    assert drop in rules.names_error([x for x in names if x != drop])
    assert "duplicates" in rules.names_error([*names, names[0]])
    assert rules.check_names(samples(n, 3, 10**6)).passed


def test_rate_passes_within_the_tolerance_and_fails_beyond(rng):
    period = 1e9 / rules.RATE_HZ
    for factor in rng.uniform(1 - 0.9 * rules.RATE_TOLERANCE, 1 + 0.9 * rules.RATE_TOLERANCE, 5):
        assert rules.check_rate(samples(2, 200, round(period * factor))).passed
    for factor in (1 + 1.5 * rules.RATE_TOLERANCE, 1 - 1.5 * rules.RATE_TOLERANCE, 10.0):
        verdict = rules.check_rate(samples(2, 200, round(period * factor)))
        assert not verdict.passed and "expected 1000 Hz" in verdict.reason


def test_stamps_must_increase_and_be_on_the_system_clock():
    good = samples(2, 50, 10**6)
    assert rules.check_stamps(good).passed
    repeated = [*good[:10], good[9], *good[10:]]
    assert "not increasing" in rules.check_stamps(repeated).reason
    assert "ROS clock" in rules.check_stamps(samples(2, 50, 10**6, lag_ns=2 * 10**9)).reason


def test_torque_rules_on_recorded_efforts(rng):
    u = rng.uniform(-1.0, 1.0, 2)
    states = samples(2, 100, 10**6, u)
    safe = np.zeros(2)
    assert rules.check_follows(states, u, safe).passed
    assert not rules.check_follows(states, u + 1e-3, safe).passed
    # Safe torque at times (the watchdog tripped) is fine; something else once is not.
    tripped = samples(2, 100, 10**6, safe)
    share = round(100 * rules.FOLLOW_FRACTION)
    assert rules.check_follows(states[:share] + tripped[share:], u, safe).passed
    assert not rules.check_follows(states[: share - 1] + tripped[share - 1 :], u, safe).passed
    assert not rules.check_follows(states[:99] + samples(2, 1, 10**6, 2 * u), u, safe).passed
    assert rules.check_safe("watchdog", samples(2, 10, 10**6, safe), safe, "safe", "after").passed
    assert not rules.check_safe("watchdog", states, safe, "safe", "after").passed
    assert "no joint_states" in rules.check_safe("watchdog", [], safe, "safe", "after").reason
    # Between the last command and the safe torque (a ramp) is fine; beyond or NaN is not.
    assert rules.check_bad_commands(samples(2, 10, 10**6, 0.5 * u), u, safe, True).passed
    assert not rules.check_bad_commands(samples(2, 10, 10**6, 1.5 * u), u, safe, True).passed
    assert not rules.check_bad_commands(
        samples(2, 10, 10**6, np.full(2, np.nan)), u, safe, True
    ).passed
    assert "exited" in rules.check_bad_commands(states, u, safe, False).reason


def test_table_lists_every_check_and_the_count():
    verdicts = rules.all_verdicts([], "the node did not appear")
    text = rules.table(verdicts)
    assert all(name in text for name in rules.CHECKS)
    assert f"0 of {len(rules.CHECKS)} checks passed" in text
