"""Run metrics shared by ``sea sim`` and ``sea analyze``; the divergence check (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def run_metrics(error: np.ndarray, torque: np.ndarray) -> dict[str, list[float]]:
    """Per-joint metrics of a run.

    Parameters
    ----------
    error : ndarray, shape (K, N)
        Link tracking error ``q_d - q`` (rad) at each control sample.
    torque : ndarray, shape (K, N)
        Motor torque command ``u`` (N m) applied over each sample.

    Returns
    -------
    dict
        ``max_abs_error`` (rad), ``rms_error`` (rad), ``max_abs_torque`` (N m) and
        ``torque_total_variation`` (N m, ``sum_k |u[k+1] - u[k]|``, the chattering measure),
        each a list with one value per joint.
    """
    error = np.asarray(error, dtype=float)
    torque = np.asarray(torque, dtype=float)
    return {
        "max_abs_error": np.max(np.abs(error), axis=0).tolist(),
        "rms_error": np.sqrt(np.mean(error**2, axis=0)).tolist(),
        "max_abs_torque": np.max(np.abs(torque), axis=0).tolist(),
        "torque_total_variation": np.sum(np.abs(np.diff(torque, axis=0)), axis=0).tolist(),
    }


#: Names of the state's four blocks ``[q, q', theta, theta']``, as :func:`divergence` reports.
STATE_QUANTITIES = ("link angle", "link velocity", "motor angle", "motor velocity")


@dataclass(frozen=True)
class Divergence:
    """Where a closed-loop run left the finite numbers.

    Attributes
    ----------
    time : float
        Time of the first sample with a non-finite value, s.
    joint : int
        Joint of that value, from 1.
    quantity : str
        ``link angle``, ``link velocity``, ``motor angle``, ``motor velocity`` or ``torque``.
    """

    time: float
    joint: int
    quantity: str

    def text(self) -> str:
        """One line: ``diverged at t = 0.034 s (joint 2: link velocity not finite)``."""
        return f"diverged at t = {self.time:.3f} s (joint {self.joint}: {self.quantity} not finite)"


def divergence(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Divergence | None:
    """The first non-finite state or torque of a run, or None if the run stayed finite.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times, s.
    x : ndarray, shape (K, 4N)
        State ``[q, q', theta, theta']`` at each sample (rad, rad/s).
    u : ndarray, shape (K, N)
        Torque applied from each sample (N m).

    Returns
    -------
    Divergence or None
        At the earliest such sample, the first non-finite entry: the state's before the
        torque's (the torque follows from the state).
    """
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    n = u.shape[1]
    values = np.concatenate([x, u], axis=1)
    bad = ~np.isfinite(values)
    rows = np.flatnonzero(bad.any(axis=1))
    if rows.size == 0:
        return None
    k = int(rows[0])
    column = int(np.flatnonzero(bad[k])[0])
    block, joint = divmod(column, n)
    quantity = STATE_QUANTITIES[block] if block < len(STATE_QUANTITIES) else "torque"
    return Divergence(time=float(t[k]), joint=joint + 1, quantity=quantity)
