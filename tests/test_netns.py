"""Across hosts: the realtime loop between two network namespaces, with loss and a cut link.

Each test makes its two namespaces (``netns_helpers.host_pair``, deleted at teardown also on
failure), runs the plant (and a recorder of the plant's side) in one and the DSC-BC controller
and trajectory node in the other, as real processes, and reads the run back from the bag. Root
and iproute2/nftables are needed: skipped with the reason otherwise (CI runs as root and
installs both, ``make ci-deps``).

The plant runs with its default torque limits (20 N m, 5000 N m/s), those for a real motor:
real-time mode does not track on this 2-core machine even on one host (README, Performance),
so these tests assert the safe outcomes (the loop runs across the link, no torque beyond the
limits reaches the motors, the watchdog trips when the link is cut) and report the tracking
error as measured; the figures are in docs/safety.md (``tools/measure_faults.py``).
"""

from __future__ import annotations

import os
import re
import time

import numpy as np
import pytest
from netns_helpers import (
    closed_loop_across_hosts,
    host_pair,
    missing_requirement,
    sleep_while_running,
)
from ros_helpers import ros_domain

from sea_bringup_scripts.run_data import load_run

__all__ = ["ros_domain"]

pytestmark = pytest.mark.skipif(
    missing_requirement() is not None, reason=str(missing_requirement())
)

#: Wall time the loop runs (s), within the paper's 2-1-2 motion (5 s).
RUN_S = 3.0
#: Wall time the loop runs without loss before the loss is injected (s).
LOSS_AFTER_S = 0.5
#: The plant's defaults (docs/safety.md), in force in these runs.
TORQUE_LIMIT = 20.0  # N m
COMMAND_TIMEOUT_NS = 20_000_000
DT_NS = 1_000_000
#: With the link cut, the time (s) the test waits for the trip to show, then for the safe
#: torque to hold; a bound on a hang, not a timing requirement.
CUT_WAIT_S = 2.0
STAMP_S = r"t = (\d+)\.(\d{9}) s"
# The joint trip out of the way (a margin of 1e6 rad): with the link cut the watchdog's zero
# torque lets the arm fall past its range, which would trip it (ERROR) over the watchdog's WARN
# these tests look at; the trip has tests of its own (tests/test_node_safety.py).
PLANT_ONLY = {
    "torque_limit": TORQUE_LIMIT,
    "torque_rate_limit": 5000.0,
    "joint_position_margin": 1e6,
}


@pytest.fixture
def hosts():
    with host_pair(str(os.getpid() % 10_000)) as pair:
        yield pair


def motor_torques(run) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (ns) and applied motor torques (N m) of every joint_states the recorder got."""
    data = load_run(run.bag)
    n = len(data.joint_names) // 2
    return np.rint(data.joint_states_stamp * 1e9).astype(np.int64), data.effort[:, n:]


def watchdog_events(output: str, kind: str) -> list[tuple[int, int]]:
    """``(time_ns, last_ns)`` of each ``command watchdog <kind>`` line of the plant's log."""
    found = []
    for line in output.splitlines():
        if f"command watchdog {kind} at" in line:
            stamps = [int(a) * 10**9 + int(b) for a, b in re.findall(STAMP_S, line)]
            found.append((stamps[0], stamps[1] if len(stamps) > 1 else -1))
    return found


def assert_safe_while_tripped(run, stamps: np.ndarray, torques: np.ndarray) -> float:
    """Each logged trip: from its ramp's end to the recovery, the safe torque (zeros).

    Returns the fraction of the recorded states that were in a trip.
    """
    output = run.processes["plant_node"].output()
    trips = watchdog_events(output, "tripped")
    recoveries = [t for t, _ in watchdog_events(output, "recovered")]
    ramp_ns = int(np.ceil(TORQUE_LIMIT / (5000.0 * 1e-3))) * DT_NS
    tripped = np.zeros(stamps.size, dtype=bool)
    for trip, last in trips:
        assert trip - last == COMMAND_TIMEOUT_NS + DT_NS
        recovered = min((t for t in recoveries if t > trip), default=stamps[-1] + 1)
        safe = (stamps >= trip + ramp_ns + DT_NS) & (stamps < recovered)
        np.testing.assert_array_equal(torques[safe], 0.0)
        tripped |= (stamps > trip) & (stamps <= recovered)
    return float(np.mean(tripped))


@pytest.mark.parametrize("loss_percent", [0, 10, 30])
def test_loop_across_hosts_with_packet_loss_never_exceeds_the_limits(
    hosts, ros_domain, tmp_path, record_property, loss_percent
):
    """The loop runs across the link; with loss injected the watchdog holds the motors safe.

    The loop's topics are RELIABLE: a lost packet holds back every later sample of its topic
    until the retransmission, so under loss the commands come in bursts after long silences,
    and the plant's watchdog applies the safe torque in between.
    """
    plant_host, controller_host = hosts
    with closed_loop_across_hosts(
        plant_host, controller_host, ros_domain, tmp_path, PLANT_ONLY
    ) as run:
        sleep_while_running(run, LOSS_AFTER_S)
        if loss_percent:  # both directions lose: states and commands
            plant_host.drop_udp(loss_percent)
            controller_host.drop_udp(loss_percent)
        sleep_while_running(run, RUN_S)
    plant = [r for r in load_run(run.bag).diagnostics if r.name == "plant_node: inputs"]
    commands = int(plant[-1].values["commands"])
    # The loop ran across the link: the plant's commands came from the other namespace.
    assert commands > 0, run.output()
    if loss_percent:
        assert plant_host.dropped_packets() > 0 and controller_host.dropped_packets() > 0
    else:
        assert commands > RUN_S * 100, run.output()
    # Nothing beyond the limits reached the motors, whatever the link did; while the
    # watchdog was tripped, the safe torque.
    stamps, torques = motor_torques(run)
    assert np.all(np.isfinite(torques)) and np.all(np.abs(torques) <= TORQUE_LIMIT)
    tripped = assert_safe_while_tripped(run, stamps, torques)
    try:  # reported only: the recorder may get no reference at all across a lossy link
        error = run.analysis().metrics["max_abs_error"]
    except ValueError as exc:
        error = str(exc)
    for key, value in (("max_abs_error_rad", error), ("tripped_fraction", tripped)):
        record_property(key, value)
    print(
        f"loss {loss_percent} %: {commands} commands, {tripped:.1%} of states tripped, "
        f"max |e| {error} rad"
    )


def test_cut_link_trips_the_plant_watchdog(hosts, ros_domain, tmp_path):
    plant_host, controller_host = hosts
    with closed_loop_across_hosts(
        plant_host, controller_host, ros_domain, tmp_path, PLANT_ONLY
    ) as run:
        sleep_while_running(run, 1.0)
        cut_ns = time.time_ns()
        plant_host.cut()
        plant = run.processes["plant_node"]
        deadline = time.monotonic() + 30.0  # a bound on a hang

        def final_trip() -> tuple[int, int] | None:
            """The last trip if no recovery followed it (one before the cut counts too)."""
            trips = watchdog_events(plant.output(), "tripped")
            recoveries = watchdog_events(plant.output(), "recovered")
            if trips and (not recoveries or recoveries[-1][0] < trips[-1][0]):
                return trips[-1]
            return None

        while final_trip() is None and time.monotonic() < deadline:
            sleep_while_running(run, 0.1)
        sleep_while_running(run, CUT_WAIT_S)
    trip_event = final_trip()  # still the final event: no command crossed the cut link
    assert trip_event is not None, run.output()
    trip, last = trip_event
    assert trip - last == COMMAND_TIMEOUT_NS + DT_NS
    assert last < cut_ns + 10**9  # the last command came before the cut (plus what was queued)
    # From the trip on the torque ramps (rate limit) to the safe torque, zeros, and stays.
    stamps, torques = motor_torques(run)
    ramp_ns = int(np.ceil(TORQUE_LIMIT / (5000.0 * 1e-3))) * DT_NS
    after = stamps >= trip + ramp_ns + DT_NS
    assert np.count_nonzero(after) > CUT_WAIT_S * 100
    np.testing.assert_array_equal(torques[after], 0.0)
    diagnostics = [r for r in load_run(run.bag).diagnostics if r.name == "plant_node: inputs"]
    assert diagnostics[-1].values["watchdog_tripped"] == "true"
    assert diagnostics[-1].level == 1  # WARN
