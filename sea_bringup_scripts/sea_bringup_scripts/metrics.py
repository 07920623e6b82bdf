"""Run metrics shared by ``sea sim`` and ``sea analyze`` (numpy only)."""

from __future__ import annotations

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
