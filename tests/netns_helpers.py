"""Two "hosts" for distribution tests: Linux network namespaces joined by a veth pair.

:func:`host_pair` makes two namespaces, each with ``lo`` and one end of a veth pair (its only
interfaces: no DDS traffic can leave them), and deletes them on exit, also after a failure.
:func:`closed_loop_across_hosts` runs the realtime loop across them: the plant (and a recorder
of its side) in one, the trajectory node and a controller in the other, each a real process
started with ``ip netns exec``. Packet loss is injected with nftables inside a namespace
(:meth:`Host.drop_udp`); ``tc netem`` is not available on these machines.

DDS discovery between the namespaces: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the suite's
rule) with ``ROS_STATIC_PEERS`` set to the other host's address: Fast DDS then sends its
discovery to that unicast peer only, over the veth, and no multicast at all.

Needs root, ``ip`` (iproute2) and ``nft`` (nftables); :func:`missing_requirement` says which
is missing, for a skip. ``tools/measure_faults.py`` uses the same functions for the docs'
figures.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from ros_helpers import REPO, NodeProcess, NodeProcesses, ros_environment, wait_until

from sea_bringup_scripts.analyze import BagAnalysis, analyze_bag
from sea_bringup_scripts.config import dds_environment
from sea_bringup_scripts.nodes import CONTROLLER_SPECS, PLANT, RECORDER, TRAJECTORY
from sea_bringup_scripts.plan import node_command, plan_run

#: Subnet of the veth pair (a private range unused on these machines).
SUBNET = "10.251.{}.{}/24"
#: Bound on one ip/nft command (s); a bound on a hang.
COMMAND_TIMEOUT_S = 10.0
#: Bound on the loop's start across the namespaces: discovery over the veth, then the
#: plant's wait for its subscribers and the first command (s); a bound on a hang.
START_TIMEOUT_S = 60.0


def missing_requirement() -> str | None:
    """Why the namespace tests cannot run here (not root, a tool missing), or None."""
    if os.geteuid() != 0:
        return "needs root to make network namespaces (ip netns add)"
    for tool, package in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            return f"needs '{tool}' (Debian package {package}; make ci-deps installs it)"
    return None


def run(*argv: str) -> None:
    """Run one command, raising with its output if it fails."""
    subprocess.run(argv, check=True, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)


@dataclass(frozen=True)
class Host:
    """One namespace: its name, its veth end and that end's address."""

    namespace: str
    interface: str
    address: str

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the namespace."""
        return ["ip", "netns", "exec", self.namespace, *argv]

    def drop_udp(self, percent: int) -> None:
        """Drop this percentage of the UDP packets arriving over the veth, at random (nftables).

        Input hook, matched on the veth end: the link loses packets, the namespace's own
        loopback traffic does not. The rule counts what it dropped (:meth:`dropped_packets`).
        """
        nft = ["ip", "netns", "exec", self.namespace, "nft"]
        run(*nft, "add", "table", "inet", "faults")
        run(*nft, "add", "chain", "inet", "faults", "in", "{ type filter hook input priority 0; }")
        run(*nft, "add", "rule", "inet", "faults", "in", "iifname", self.interface, "meta",
            "l4proto", "udp", "numgen", "random", "mod", "100", "<", str(percent), "counter",
            "drop")  # fmt: skip

    def dropped_packets(self) -> int:
        """Packets the :meth:`drop_udp` rule dropped so far."""
        listing = subprocess.run(
            ["ip", "netns", "exec", self.namespace, "nft", "list", "chain", "inet", "faults", "in"],
            check=True, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S,
        ).stdout  # fmt: skip
        return int(re.search(r"counter packets (\d+)", listing).group(1))

    def cut(self) -> None:
        """Take the veth end down: nothing passes any more."""
        run("ip", "-n", self.namespace, "link", "set", self.interface, "down")


@contextmanager
def host_pair(tag: str) -> Iterator[tuple[Host, Host]]:
    """Two namespaces ``sea<tag>a``/``sea<tag>b`` joined by a veth pair; deleted on exit.

    ``tag`` makes the names unique (e.g. the pid); interface names stay within 15 characters.
    """
    hosts = tuple(
        Host(f"sea{tag}{side}", f"sea{tag}{side}0", SUBNET.format(os.getpid() % 250, i + 1))
        for i, side in enumerate("ab")
    )
    try:
        for host in hosts:
            run("ip", "netns", "add", host.namespace)
        a, b = hosts
        run("ip", "link", "add", a.interface, "type", "veth", "peer", "name", b.interface)
        for host in hosts:
            run("ip", "link", "set", host.interface, "netns", host.namespace)
            run("ip", "-n", host.namespace, "addr", "add", host.address, "dev", host.interface)
            run("ip", "-n", host.namespace, "link", "set", host.interface, "up")
            run("ip", "-n", host.namespace, "link", "set", "lo", "up")
        yield a, b
    finally:
        for host in hosts:  # deleting a namespace deletes its veth end, and so the pair
            subprocess.run(
                ["ip", "netns", "del", host.namespace],
                capture_output=True,
                timeout=COMMAND_TIMEOUT_S,
            )


def peer_environment(domain: int, peer: Host) -> dict[str, str]:
    """The ROS environment of a process whose DDS discovers ``peer`` (see the module notes).

    With the suite's Fast DDS profile, as ``sea run`` deploys its nodes (its 50 ms heartbeat
    resends what the lossy link dropped sooner).
    """
    return ros_environment(
        domain,
        {
            "ROS_STATIC_PEERS": peer.address.split("/")[0],
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
            **dds_environment(os.environ),
        },
    )


@dataclass
class AcrossHostsRun:
    """The processes of a loop across two hosts, and its recorded bag (plant side)."""

    bag: Path
    processes: dict[str, NodeProcess] = field(default_factory=dict)

    def output(self) -> str:
        return "".join(p.output() for p in self.processes.values())

    def analysis(self) -> BagAnalysis:
        return analyze_bag(self.bag, controller="dsc")


@contextmanager
def closed_loop_across_hosts(
    plant_host: Host,
    controller_host: Host,
    domain: int,
    log_dir: Path,
    plant_params: Mapping[str, object] | None = None,
) -> Iterator[AcrossHostsRun]:
    """Start the realtime loop across the hosts; yield once the trajectory has started.

    The plant and a recorder (of joint_states, reference, torque_command, diagnostics: the
    plant's view, to ``log_dir/run.mcap``) run on ``plant_host``, the DSC-BC controller and the
    trajectory node on ``controller_host``, with ``paper.yaml`` and the parameters ``sea run``
    gives in realtime (plus ``plant_params``). On exit every process is stopped (SIGINT, then
    SIGKILL after a bound), so the recorder closes its bag.
    """
    config = REPO / "sea_bringup_scripts" / "config" / "paper.yaml"
    bag = log_dir / "run.mcap"
    result = AcrossHostsRun(bag)
    procs = NodeProcesses({}, log_dir)
    specs = [
        (RECORDER, plant_host, controller_host),
        (CONTROLLER_SPECS["dsc"], controller_host, plant_host),
        (TRAJECTORY, controller_host, plant_host),
        (PLANT, plant_host, controller_host),
    ]
    # No sea run here to drive the lifecycle nor its watcher: the launch file's plan.
    plan = plan_run("dsc", "realtime", bag, launch_file=True)
    try:
        for spec, host, peer in specs:
            params = dict(plan.nodes[spec.name].parameters)
            if spec == PLANT:
                params.pop("stats_output")
                params.update(plant_params or {})
            file = config if plan.nodes[spec.name].reads_config else None
            argv = host.command(node_command(spec, file, params))
            result.processes[spec.name] = procs.start_argv(
                argv, name=spec.name, env=peer_environment(domain, peer)
            )
        trajectory = result.processes[TRAJECTORY.name]

        def started() -> bool:
            dead = [p.name for p in result.processes.values() if not p.running]
            assert not dead, f"exited: {dead}\n{result.output()}"
            return "started: origin" in trajectory.output()

        assert wait_until(started, START_TIMEOUT_S, poll=0.1), result.output()
        yield result
    finally:
        procs.stop_all()


def sleep_while_running(run: AcrossHostsRun, seconds: float) -> None:
    """Let the loop run ``seconds`` of wall time, failing at once if a process exits."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        dead = [p.name for p in run.processes.values() if not p.running]
        assert not dead, f"exited: {dead}\n{run.output()}"
        time.sleep(0.05)
