"""Tracking error of the DSC-BC loop under injected faults: the figures of docs/safety.md.

Two parts, each printing one Markdown table row per case:

- ``lockstep``: ``sea run --mode lockstep`` (one host, exact and load-independent) with the
  plant's fault injection: ``command_delay`` 1, 2, 5 ms and ``command_drop_probability`` 0.1,
  0.3 (``fault_seed`` 0), 6 s of the paper's run;
- ``restart``: the paper's lockstep loop offline (the core, as ``sea sim``) with the DSC-BC
  controller replaced at time t by a fresh one (what a restarted node does: its filters start
  at the measured state), the torque step at the restart against the largest normal step;
- ``netns`` (root, iproute2, nftables): the realtime loop across two network namespaces
  (``tests/netns_helpers.py``) with 0, 10, 30 % UDP loss (nftables, both namespaces) and with
  the plant's delay and drops, ``RUN_S`` of wall time each;
- ``realtime``: real time's ordinary faults offline (``sea sim --drop-states ...``, issue 10):
  each kind alone and all three at 0.1, 1 and 5 %, BC and DSC-BC, the paper's run (the
  figures of docs/robustness.md, "Real-time faults offline");
- ``bursts``: N consecutive dropped states or late commands (N = 2-40) at three times of
  the paper's run, offline, DSC-BC (docs/robustness.md, "Bursts").

Run from the repository root, in the venv, e.g.
``python tools/measure_faults.py lockstep netns``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from domain_coordinator import domain_id  # noqa: E402
from ros_helpers import ros_environment  # noqa: E402

from sea_bringup_scripts.analyze import analyze_bag  # noqa: E402
from sea_controller.backstepping import FILTER_STARTS  # noqa: E402

#: Plant fault cases: label, plant parameters.
PLANT_FAULTS = [
    ("none", {}),
    ("command_delay 1 ms", {"command_delay": 0.001}),
    ("command_delay 2 ms", {"command_delay": 0.002}),
    ("command_delay 5 ms", {"command_delay": 0.005}),
    ("command_drop_probability 0.1", {"command_drop_probability": 0.1}),
    ("command_drop_probability 0.3", {"command_drop_probability": 0.3}),
]
LOCKSTEP_S = 6.0


def _errors(metrics: dict) -> str:
    return ", ".join(f"{e:.3g}" for e in metrics["max_abs_error"])


def lockstep() -> None:
    """The plant's faults in lockstep, one host."""
    print("| fault (lockstep, 6 s) | max abs e rad (joint 1, 2) | max abs u N m | missed |")
    print("|---|---|---|---|")
    paper = (REPO / "sea_bringup_scripts" / "config" / "paper.yaml").read_text()
    for label, params in PLANT_FAULTS:
        with tempfile.TemporaryDirectory() as tmp, domain_id() as domain:
            extra = "".join(f"    {k}: {v}\n" for k, v in params.items())
            config = Path(tmp) / "faults.yaml"
            config.write_text(paper.replace("    substeps: 1\n", "    substeps: 1\n" + extra, 1))
            bag = Path(tmp) / "run.mcap"
            argv = [sys.executable, "-m", "sea_bringup_scripts.cli", "run", "--controller"]
            argv += ["dsc", "--mode", "lockstep", "--duration", str(LOCKSTEP_S)]
            argv += ["--config", str(config), "--bag", str(bag), "--domain-id", str(domain)]
            done = subprocess.run(
                argv, env=ros_environment(domain), capture_output=True, text=True, timeout=900
            )
            if done.returncode != 0:
                print(f"| {label} | run failed: {done.stderr[-300:]!r} | | |")
                continue
            analysis = analyze_bag(bag, LOCKSTEP_S)
            torque = ", ".join(f"{u:.3g}" for u in analysis.metrics["max_abs_torque"])
            errors = _errors(analysis.metrics)
            print(f"| {label} | {errors} | {torque} | {analysis.steps.missing} |")


def restart() -> None:
    """The torque step of a controller restarted mid-run, offline (exact, as lockstep).

    For each ``filter_start`` of the new controller.
    """
    import copy

    import numpy as np

    from sea_bringup_scripts.config import build_experiment, load_config
    from sea_plant import ZohIntegrator

    config = load_config(REPO / "sea_bringup_scripts" / "config" / "paper.yaml")
    print("| restart at t s | filter_start | step at the restart N m (motor 1, 2) |", end="")
    print(" largest in the 50 ms after |")
    print("|---|---|---|---|")
    runs = [(None, "input")] + [(t, s) for t in (0.5, 1.0, 2.5, 4.5) for s in FILTER_STARTS]
    for restart_s, start in runs:  # None: no restart, the normal run
        exp = build_experiment(config, "dsc")
        restarted = copy.deepcopy(config)
        restarted["dsc_node"]["filter_start"] = start
        fresh, controller = build_experiment(restarted, "dsc").controller, exp.controller
        integrator = ZohIntegrator(exp.plant.dynamics, exp.dt, exp.substeps)
        k_restart = -1 if restart_s is None else round(restart_s / exp.dt)
        x, us = exp.x0.copy(), []
        for k in range(round(exp.duration / exp.dt)):
            if k == k_restart:
                controller = fresh
            u = controller.step(k * exp.dt, x, exp.reference.sample(k * exp.dt, 4))
            us.append(u)
            x = integrator.step(x, u)
        steps = np.abs(np.diff(np.array(us), axis=0))
        if restart_s is None:
            top = steps.max(axis=0)
            print(f"| none (largest step of the run) | | {top[0]:.3g}, {top[1]:.3g} | |")
            continue
        entry = steps[k_restart - 1]
        after = steps[k_restart : k_restart + 50].max(axis=0)
        print(
            f"| {restart_s:g} | {start} | {entry[0]:.3g}, {entry[1]:.3g} | "
            f"{after[0]:.3g}, {after[1]:.3g} |"
        )


def netns() -> None:
    """UDP loss and the plant's faults in realtime, across two namespaces."""
    import numpy as np
    from netns_helpers import closed_loop_across_hosts, host_pair, sleep_while_running
    from test_netns import LOSS_AFTER_S, PLANT_ONLY, RUN_S, motor_torques, watchdog_events

    from sea_bringup_scripts.run_data import load_run

    cases = [(f"UDP loss {p} %", p, {}) for p in (0, 10, 30)]
    cases += [(label, 0, params) for label, params in PLANT_FAULTS[1:]]
    print(
        f"| fault (realtime across namespaces, loss from {LOSS_AFTER_S:g} s on, {RUN_S:g} s more) "
        "| max abs e rad (joint 1, 2) | "
        "commands at the plant | watchdog trips | states at the safe torque |"
    )
    print("|---|---|---|---|---|")
    for label, loss, params in cases:
        with (
            tempfile.TemporaryDirectory() as tmp,
            domain_id() as domain,
            host_pair(str(os.getpid() % 10_000)) as (plant_host, controller_host),
        ):
            with closed_loop_across_hosts(
                plant_host, controller_host, domain, Path(tmp), {**PLANT_ONLY, **params}
            ) as run:
                sleep_while_running(run, LOSS_AFTER_S)
                if loss:
                    plant_host.drop_udp(loss)
                    controller_host.drop_udp(loss)
                sleep_while_running(run, RUN_S)
            analysis = run.analysis()
            diag = [r for r in load_run(run.bag).diagnostics if r.name == "plant_node"][-1]
            _, torques = motor_torques(run)
            at_safe = np.mean(np.all(torques == 0.0, axis=1))
            trips = len(watchdog_events(run.processes["plant_node"].output(), "tripped"))
            print(
                f"| {label} | {_errors(analysis.metrics)} | {diag.values['commands']} | "
                f"{trips} | {at_safe:.0%} |"
            )


def realtime() -> None:
    """Dropped states, late commands and late reference windows, offline (seed 0)."""
    import numpy as np

    from sea_bringup_scripts.config import load_config
    from sea_bringup_scripts.sim import CONTROLLER_LABELS, run_case
    from sea_bringup_scripts.simulation import LoopFaults

    config = load_config(REPO / "sea_bringup_scripts" / "config" / "paper.yaml")
    print("| controller | fault | P | max abs e rad (joint 1, 2) | x clean |", end="")
    print(" max abs u N m | x clean | clipped |")
    print("|---|---|---|---|---|---|---|---|")
    kinds = {"drop states": (1, 0, 0), "late commands": (0, 1, 0), "late references": (0, 0, 1)}
    kinds["all three"] = (1, 1, 1)
    for controller in ("dsc", "bc"):
        label = CONTROLLER_LABELS[controller]
        _, _, clean = run_case(config, controller, "nominal", 0.0, None)
        e0, u0 = np.asarray(clean["max_abs_error"]), np.asarray(clean["max_abs_torque"])
        print(f"| {label} | none | 0 | {_errors(clean)} | 1 | ", end="")
        print(f"{', '.join(f'{u:.3g}' for u in u0)} | 1 | 0 |")
        node = config[f"{controller}_node"]
        for kind, mask in kinds.items():
            for p in (0.001, 0.01, 0.05):
                faults = LoopFaults(*(p * m for m in mask), seed=0)
                _, result, m = run_case(config, controller, "nominal", 0.0, None, faults)
                e, u = np.asarray(m["max_abs_error"]), np.asarray(m["max_abs_torque"])
                clipped = result.faults.clipped(
                    node["torque_limit"], node["torque_rate_limit"], 1e-3
                )
                print(
                    f"| {label} | {kind} | {p:g} | {_errors(m)} | {(e / e0).max():.2f} | "
                    f"{', '.join(f'{v:.3g}' for v in u)} | {(u / u0).max():.2f} | {clipped} |"
                )


def bursts() -> None:
    """N consecutive states dropped, or commands late, from sample ``start`` on, offline (DSC-BC).

    What a stalled process does to the loop: the plant holds its torque (late commands: the
    controller still sees every state), or the controller sees no state for N periods and
    then steps over them at once (dropped states).
    """
    import dataclasses

    import numpy as np

    from sea_bringup_scripts.config import load_config
    from sea_bringup_scripts.sim import run_case
    from sea_bringup_scripts.simulation import LoopFaults

    @dataclasses.dataclass(frozen=True)
    class Burst(LoopFaults):
        kind: int = 0  # 0: dropped states, 1: late commands
        start: int = 0
        length: int = 0

        def events(self, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            events = [np.zeros(n_steps, dtype=bool) for _ in range(3)]
            events[self.kind][self.start : self.start + self.length] = True
            return events[0], events[1], events[2]

    config = load_config(REPO / "sea_bringup_scripts" / "config" / "paper.yaml")
    _, _, clean = run_case(config, "dsc", "nominal", 0.0, None)
    e0, u0 = np.asarray(clean["max_abs_error"]), np.asarray(clean["max_abs_torque"])
    lengths = (2, 5, 10, 20, 40)
    header = " | ".join(f"N = {n}: u, e (x clean)" for n in lengths)
    print(f"| fault | from sample | {header} |")
    print("|---|---|" + "---|" * len(lengths))
    for kind, label in ((0, "dropped states"), (1, "late commands")):
        for start in (700, 2480, 4000):
            cells = []
            for length in lengths:
                faults = Burst(kind=kind, start=start, length=length)
                _, _, m = run_case(config, "dsc", "nominal", 0.0, None, faults)
                u = (np.asarray(m["max_abs_torque"]) / u0).max()
                e = (np.asarray(m["max_abs_error"]) / e0).max()
                cells.append(f"{u:.2f}, {e:.1f}")
            print(f"| {label} | {start} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    parts = {
        "lockstep": lockstep,
        "restart": restart,
        "netns": netns,
        "realtime": realtime,
        "bursts": bursts,
    }
    for part in sys.argv[1:] or list(parts):
        parts[part]()
