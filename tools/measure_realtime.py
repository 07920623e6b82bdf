"""Real-time runs against their lockstep twin, each next to the machine's timer floor (issue 10).

For each of ``RUNS`` repetitions and each layout (four processes, ``--composed``): ``sea
bench --only timer`` (the bare 1 kHz loop's lateness, measured right before), then ``sea bench
--only loop`` (a ``sea run --mode realtime`` of ``DURATION_S`` with the recorder), one
Markdown table row each: the floor, the loop's latency, missed cycles and CPU, and its max |u|,
clipped commands and max |e| beside the lockstep run's (``sea sim`` of the same experiment).

Run from the repository root in the venv, on a quiet machine: ``python
tools/measure_realtime.py [RUNS] [DURATION_S] [--rt-priority N] [--config FILE]`` (default 3
runs of 20 s, ``sea bench``'s priority, ``paper.yaml``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def bench(options: list[str]) -> dict:
    """One ``sea bench`` call; its single result."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.json"
        argv = [sys.executable, "-m", "sea_bringup_scripts.cli", "bench", *options]
        done = subprocess.run(argv + ["--json", str(out)], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(done.stderr[-2000:])
        (result,) = json.loads(out.read_text())
        return result


def pair(values: list[float], digits: str = ".3g") -> str:
    """Per-joint figures, ``a / b``."""
    return " / ".join(format(v, digits) for v in values)


def main() -> None:
    """Print the table (the options: ``--help``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=int, nargs="?", default=3, help="repetitions (default 3)")
    parser.add_argument("duration", nargs="?", default="20", help="s per run (default 20)")
    parser.add_argument("--rt-priority", help="sea bench --rt-priority (default: its own)")
    parser.add_argument("--config", help="sea bench --config (default: paper.yaml)")
    args = parser.parse_args()
    options = []  # passed on to every sea bench call, where given
    if args.rt_priority is not None:
        options += ["--rt-priority", args.rt_priority]
    if args.config is not None:
        options += ["--config", args.config]
    runs, duration = args.runs, args.duration
    print(
        "| run | timer: late ticks, lateness p99 / max ms | loop latency p50 / p99 / max ms |"
        " missed | cores | max abs u N m (x lockstep) | clipped | max abs e rad (x lockstep) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for k in range(runs):
        for composed in (False, True):
            timer = bench(["--only", "timer", *options])
            loop_options = ["--only", "loop", "--loop-duration", duration, *options]
            loop = bench(loop_options + (["--composed"] if composed else []))
            label = f"{k + 1}, {'composed' if composed else 'four processes'}"
            ratio_u = max(loop["max_torque_nm_ratio"])
            ratio_e = max(loop["max_error_rad_ratio"])
            print(
                f"| {label} | {timer['late_fraction']:.2%}, {timer['late_ms_p99']:.3g} / "
                f"{timer['late_ms_max']:.3g} | {loop['latency_ms_p50']:.3g} / "
                f"{loop['latency_ms_p99']:.3g} / {loop['latency_ms_max']:.3g} | "
                f"{loop['missed_fraction']:.2%} | {loop['cpu_cores']:.2f} | "
                f"{pair(loop['max_torque_nm'])} ({ratio_u:.2f}) | {loop['clipped_commands']} | "
                f"{pair(loop['max_error_rad'])} ({ratio_e:.2f}) |",
                flush=True,
            )


if __name__ == "__main__":
    main()
