"""Fixed-step integration of the SEA dynamics with zero-order-hold torque (numpy only)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sea_plant.validation import check_scalar

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def rk4_step(f: Dynamics, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One classical 4th-order Runge-Kutta step of ``x' = f(x, u)`` with ``u`` held constant."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class ZohIntegrator:
    """Advance ``x' = f(x, u)`` by a sample period with the torque held (zero-order hold).

    Parameters
    ----------
    f : callable
        Dynamics ``f(x, u) -> x'``, e.g. :meth:`sea_plant.SeaModel.dynamics`.
    dt : float
        Sample period (s): the period at which a new torque is applied (1e-3 at 1 kHz).
    substeps : int
        RK4 steps per sample period (>= 1); the RK4 step is ``dt / substeps``.
    """

    def __init__(self, f: Dynamics, dt: float, substeps: int = 1) -> None:
        self.f = f
        self.dt = check_scalar("dt", dt, 0.0, None, lo_open=True)
        self.substeps = int(check_scalar("substeps", substeps, 1, 10_000))
        self._h = self.dt / self.substeps

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State one sample period later, with ``u`` (N m) applied over the whole period."""
        for _ in range(self.substeps):
            x = rk4_step(self.f, x, u, self._h)
        return x
