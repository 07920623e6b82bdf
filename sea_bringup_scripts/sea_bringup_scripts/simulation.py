"""Offline closed loop at a fixed control rate, without ROS (numpy only).

The loop is the one the ROS nodes run in lockstep mode: at each sample ``k`` the controller
sees the plant state ``x[k]`` and the reference at ``t[k] = k dt``, returns ``u[k]``, and the
plant integrates over ``[t[k], t[k+1]]`` with ``u[k]`` held (zero-order hold).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sea_plant import SeaModel, ZohIntegrator


class Controller(Protocol):
    """What the loop needs of a controller (BC, DSC-BC, ...)."""

    name: str

    def reset(self, x: np.ndarray, reference: np.ndarray) -> None:
        """Start from measured state ``x`` and reference sample ``reference``."""

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Torque (N m) for state ``x`` and reference at time ``t`` (s)."""


class Reference(Protocol):
    """What the loop needs of a reference profile (see ``sea_trajectory``)."""

    def sample(self, t: float, order: int = 4) -> np.ndarray:
        """Position and derivatives up to ``order`` at ``t`` (s), shape (order + 1, N)."""


@dataclass
class SimResult:
    """A closed-loop run sampled at the control rate.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Sample times (s).
    x : ndarray, shape (K, 4N)
        Plant state ``[q, q', theta, theta']`` at each sample (rad, rad/s).
    u : ndarray, shape (K, N)
        Torque applied from each sample to the next (N m).
    reference : ndarray, shape (K, 5, N)
        Reference position, velocity, acceleration, jerk and snap at each sample.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    reference: np.ndarray

    @property
    def q(self) -> np.ndarray:
        """Link angles (rad), shape (K, N)."""
        return self.x[:, : self.u.shape[1]]

    @property
    def qd(self) -> np.ndarray:
        """Link velocities (rad/s), shape (K, N)."""
        n = self.u.shape[1]
        return self.x[:, n : 2 * n]

    @property
    def q_ref(self) -> np.ndarray:
        """Reference link angles (rad), shape (K, N)."""
        return self.reference[:, 0, :]

    @property
    def qd_ref(self) -> np.ndarray:
        """Reference link velocities (rad/s), shape (K, N)."""
        return self.reference[:, 1, :]

    @property
    def error(self) -> np.ndarray:
        """Link tracking error ``q_d - q`` (rad), shape (K, N)."""
        return self.q_ref - self.q


def simulate(
    plant: SeaModel,
    controller: Controller,
    reference: Reference,
    duration: float,
    x0: np.ndarray,
    dt: float = 1e-3,
    substeps: int = 1,
) -> SimResult:
    """Run the sampled closed loop for ``duration`` seconds from ``x0``.

    Parameters
    ----------
    plant : SeaModel
        The true plant (its own parameters).
    controller : Controller
        Reset at ``t = 0`` with ``x0``, then stepped once per sample.
    reference : Reference
        Sampled at each control instant, up to the 4th derivative.
    duration : float
        Length of the run (s); ``K = round(duration / dt) + 1`` samples.
    x0 : ndarray, shape (4N,)
        Initial state.
    dt : float
        Control period (s).
    substeps : int
        RK4 substeps of the plant per control period.
    """
    n_steps = int(round(duration / dt)) + 1
    integ = ZohIntegrator(plant.dynamics, dt, substeps)
    t = np.arange(n_steps) * dt
    xs = np.empty((n_steps, x0.size))
    us = np.empty((n_steps, plant.n))
    refs = np.empty((n_steps, 5, plant.n))
    x = np.asarray(x0, dtype=float)
    controller.reset(x, reference.sample(0.0))
    for k in range(n_steps):
        ref = reference.sample(t[k])
        u = controller.step(t[k], x, ref)
        xs[k], us[k], refs[k] = x, u, ref
        x = integ.step(x, u)
    return SimResult(t=t, x=xs, u=us, reference=refs)
