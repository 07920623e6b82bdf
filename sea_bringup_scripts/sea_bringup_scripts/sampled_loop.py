"""The linearised sampled loop: spectral radius of one control period's Jacobian (numpy only).

One control period of the closed loop maps the plant state ``x = [q, q', theta, theta']``
and the controller's loop state ``S`` (the DSC filters ``F1..F3`` and their inputs, none for
BC) to their values one sample later: ``z[k+1] = f(z[k])``, ``z = [x, S]``, with the
reference held at a pose ``q_r`` (velocity and higher derivatives zero) and the torque held
over the sample (zero-order hold), as :func:`~sea_bringup_scripts.simulation.simulate` runs
it. Around the fixed point ``z* = f(z*)`` (the arm held near ``q_r``, shifted by a model
error) the loop is ``dz[k+1] = A dz[k]`` with ``A = df/dz (z*)``; it is locally stable when
the spectral radius ``rho(A) = max |eig(A)|`` is below 1, and ``1 - rho`` is its margin.
This is the check of docs/paper_reproduction.md ("How the gains were chosen"): a gain set
whose ``rho`` reaches 1 at a pose is rejected before any simulation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sea_bringup_scripts.simulation import closed_loop_sample
from sea_plant import SeaModel

#: Relative step of the central differences (of ``max(1, |z_j|)``).
FD_STEP = 1e-6
#: Newton iterations towards the fixed point, and the residual that ends them (rad, rad/s).
NEWTON_ITERATIONS = 8
NEWTON_TOLERANCE = 1e-11


def spectral_radius(
    plant: SeaModel, controller, pose: Sequence[float], dt: float = 1e-3, substeps: int = 1
) -> float:
    """``rho`` of the sampled loop of ``plant`` and ``controller`` held at ``pose`` (rad).

    Parameters as for :func:`linearise`. Returns ``max |eig(df/dz)|`` at the fixed point,
    ``inf`` if the map leaves the finite numbers there.
    """
    _, jac = linearise(plant, controller, pose, dt, substeps)
    if not np.isfinite(jac).all():
        return float("inf")
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def linearise(
    plant: SeaModel, controller, pose: Sequence[float], dt: float = 1e-3, substeps: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Fixed point ``z*`` and Jacobian ``A = df/dz (z*)`` of the loop held at ``pose``.

    Parameters
    ----------
    plant : SeaModel
        The true plant (one arm).
    controller : Controller
        A BC or DSC-BC controller (:func:`sea_controller.make_controller`) on its nominal
        model; it is reset and stepped, and left at the fixed point (its ``state`` is
        ``unpack(z*[4N:])``).
    pose : sequence of float
        Held reference link angles ``q_r`` (rad), shape (N,).
    dt : float
        Control period (s).
    substeps : int
        RK4 substeps of the plant per control period.

    Returns
    -------
    z, A : ndarray, shapes (D,), (D, D)
        ``z = [x, S]`` found by Newton's method from the arm at rest held at ``pose`` by its
        springs, and the central-difference Jacobian there (NaN/inf where the map overflows;
        the last iterate if Newton does not converge).
    """
    n = plant.n
    pose = np.asarray(pose, dtype=float)
    reference = np.zeros((5, n))
    reference[0] = pose
    rows = reference[: controller.reference_rows].ravel().tolist()
    x0 = plant.held_state(pose)
    controller.reset(x0, reference)
    controller.step(0.0, x0, reference)  # the loop state exists from the first step on
    sample = closed_loop_sample(plant, controller, controller.state, dt, substeps)
    if sample is None:
        raise ValueError(f"no compiled closed-loop sample for controller {controller.name!r}")
    z = np.concatenate([x0, controller.pack(controller.state)])

    def f(zv: np.ndarray) -> np.ndarray:
        out = sample(zv[: 4 * n].tolist(), rows, zv[4 * n :].tolist(), dt)
        return np.asarray(out[n:], dtype=float)  # x_next (4N) then the new loop state

    with np.errstate(all="ignore"):
        for _ in range(NEWTON_ITERATIONS):
            jac = _jacobian(f, z)
            residual = f(z) - z
            if not (np.isfinite(jac).all() and np.isfinite(residual).all()):
                break
            if np.max(np.abs(residual)) < NEWTON_TOLERANCE:
                break
            try:
                z = z - np.linalg.solve(jac - np.eye(z.size), residual)
            except np.linalg.LinAlgError:  # an eigenvalue at exactly 1: no isolated fixed point
                break
    controller.state = controller.unpack(z[4 * n :].tolist(), 0.0)
    return z, jac


def _jacobian(f, z: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``z``."""
    steps = FD_STEP * np.maximum(1.0, np.abs(z))
    columns = []
    for j, h in enumerate(steps):
        dz = np.zeros_like(z)
        dz[j] = h
        columns.append((f(z + dz) - f(z - dz)) / (2.0 * h))
    return np.stack(columns, axis=1)
