"""The paper's Figures 3-6: position, error, velocity and torque of each joint, runs overlaid."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np


class Trace(Protocol):
    """What a figure needs of a run (``SimResult`` and the bag reader's runs provide it)."""

    t: np.ndarray  #: sample times (s), (K,)
    u: np.ndarray  #: motor torques (N m), (K, N)
    q: np.ndarray  #: link angles (rad), (K, N)
    qd: np.ndarray  #: link velocities (rad/s), (K, N)
    q_ref: np.ndarray  #: reference angles (rad), (K, N)
    qd_ref: np.ndarray  #: reference velocities (rad/s), (K, N)


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` (PNG, 100 dpi; parents created), close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    pyplot().close(fig)
    return path


def joint_figure_paths(path: str | Path, n_joints: int, tag: str = "") -> list[Path]:
    """``fig.png`` -> ``fig[_tag]_joint1.png``, ``fig[_tag]_joint2.png``, ..."""
    path = Path(path)
    stem = f"{path.stem}_{tag}" if tag else path.stem
    return [path.with_name(f"{stem}_joint{j + 1}{path.suffix or '.png'}") for j in range(n_joints)]


def plot_joints(
    runs: dict[str, Trace], path: str | Path, title: str = "", tag: str = ""
) -> list[Path]:
    """One PNG per joint, four panels (position, error, velocity, torque), one line per run.

    Returns the paths written (see :func:`joint_figure_paths`).
    """
    plt = pyplot()
    n = next(iter(runs.values())).u.shape[1]
    paths = joint_figure_paths(path, n, tag)
    for j, out in enumerate(paths):
        fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
        (ax_q, ax_e), (ax_v, ax_u) = axes
        first = next(iter(runs.values()))
        ax_q.plot(first.t, first.q_ref[:, j], "k--", lw=1, label="reference")
        ax_v.plot(first.t, first.qd_ref[:, j], "k--", lw=1, label="reference")
        for label, run in runs.items():
            ax_q.plot(run.t, run.q[:, j], label=label)
            ax_e.plot(run.t, run.q_ref[:, j] - run.q[:, j], label=label)
            ax_v.plot(run.t, run.qd[:, j], label=label)
            ax_u.plot(run.t, run.u[:, j], label=label)
        for ax, ylabel in (
            (ax_q, "position q (rad)"),
            (ax_e, "error q_d - q (rad)"),
            (ax_v, "velocity q' (rad/s)"),
            (ax_u, "motor torque u (N m)"),
        ):
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        fig.suptitle(f"{title} joint {j + 1}".strip())
        fig.tight_layout()
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
        plt.close(fig)
    return paths
