"""Offline closed loop at a fixed control rate, without ROS (numpy only).

The loop is the one the ROS nodes run in lockstep mode: at each sample ``k`` the controller
sees the plant state ``x[k]`` and the reference at ``t[k] = k dt``, returns ``u[k]``, and the
plant integrates over ``[t[k], t[k+1]]`` with ``u[k]`` held (zero-order hold).

:func:`simulate` runs one arm; :func:`simulate_batch` runs M perturbed arms at once (numpy
over the batch), with the parameter error on the controller's side (a batch of nominal
models), on the plant's (a batch plant), or both. The plant is integrated by the compiled
RK4 step of :class:`sea_plant.fast_model.FastSeaModel` (the same numbers as
``ZohIntegrator(plant.dynamics)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sea_bringup_scripts.metrics import run_metrics
from sea_plant import SeaModel, rk4_step
from sea_plant.codegen import Tape, Vector, compile_tape
from sea_plant.fast_model import FastSeaModel, ModelConstants, dynamics
from sea_plant.validation import check_scalar

#: Samples between two calls of a ``progress`` callback.
PROGRESS_EVERY = 100


class Controller(Protocol):
    """What the loop needs of a controller (BC, DSC-BC, ...)."""

    name: str
    model: SeaModel

    def reset(self, x: np.ndarray, reference: np.ndarray) -> None:
        """Start from measured state ``x`` and reference sample ``reference``."""

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Torque (N m) for state ``x`` and reference at time ``t`` (s)."""


class Reference(Protocol):
    """What the loop needs of a reference profile (see ``sea_trajectory``)."""

    def sample(self, t: float, order: int = 4) -> np.ndarray:
        """Position and derivatives up to ``order`` at ``t`` (s), shape (order + 1, N)."""

    def sample_many(self, times: np.ndarray, order: int = 4) -> np.ndarray:
        """:meth:`sample` at many times, shape (K, order + 1, N)."""


@dataclass
class SimResult:
    """A closed-loop run sampled at the control rate.

    A batch run (:func:`simulate_batch`) has a batch axis M after the time axis in ``x``,
    ``u`` and the properties: shapes (K, M, 4N), (K, M, N).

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
        return self.x[..., : self.u.shape[-1]]

    @property
    def qd(self) -> np.ndarray:
        """Link velocities (rad/s), shape (K, N)."""
        n = self.u.shape[-1]
        return self.x[..., n : 2 * n]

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
        q = self.q
        return self.q_ref.reshape(q.shape[:1] + (1,) * (q.ndim - 2) + q.shape[-1:]) - q


def simulate(
    plant: SeaModel,
    controller: Controller,
    reference: Reference,
    duration: float,
    x0: np.ndarray,
    dt: float = 1e-3,
    substeps: int = 1,
    progress: Callable[[int], object] | None = None,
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
        Initial state; shape (M, 4N) runs a batch (prefer :func:`simulate_batch`).
    dt : float
        Control period (s).
    substeps : int
        RK4 substeps of the plant per control period.
    progress : callable, optional
        Called with the number of samples done since its previous call, every
        :data:`PROGRESS_EVERY` samples and at the end (e.g. ``tqdm(...).update``).
    """
    n_steps = int(round(check_scalar("duration", duration, 0.0) / dt)) + 1
    integ = FastSeaModel(plant).integrator(dt, substeps)
    t = np.arange(n_steps) * dt
    x = np.asarray(x0, dtype=float)
    xs = np.empty((n_steps,) + x.shape)
    us = np.empty((n_steps,) + x.shape[:-1] + (plant.n,))
    refs = reference.sample_many(t)
    report = _Progress(progress, n_steps)
    # The first sample after the reset differs (the DSC filters start); the others repeat.
    controller.reset(x, refs[0])
    u = controller.step(t[0], x, refs[0])
    xs[0], us[0] = x, u
    x = integ.step(x, u)
    report(1)
    sample = closed_loop_sample(plant, controller, dt, substeps)
    if sample is not None:  # the rest of the run as one compiled function per sample
        _run_compiled(sample, controller, t, refs, x, xs, us, report)
    else:
        for k in range(1, n_steps):
            u = controller.step(t[k], x, refs[k])
            xs[k], us[k] = x, u
            x = integ.step(x, u)
            report(k + 1)
    return SimResult(t=t, x=xs, u=us, reference=refs)


class _Progress:
    """Calls ``progress`` with the samples done since its last call, now and then."""

    def __init__(self, progress: Callable[[int], object] | None, total: int) -> None:
        self.progress, self.total, self.reported = progress, total, 0

    def __call__(self, done: int) -> None:
        if self.progress is not None and (
            done - self.reported >= PROGRESS_EVERY or done == self.total
        ):
            self.progress(done - self.reported)
            self.reported = done


#: Most RK4 substeps a compiled sample inlines (its code grows with them).
COMPILED_MAX_SUBSTEPS = 4


def closed_loop_sample(plant: SeaModel, controller, dt: float, substeps: int):
    """One sample of the closed loop after the first as one compiled function, or None.

    For one arm and a fast controller (:mod:`sea_controller.fast`): the controller's
    :meth:`traced_step` followed by the plant's RK4 steps (:func:`sea_plant.rk4_step` traced on
    :func:`sea_plant.fast_model.dynamics`), so a sample costs its float arithmetic and one
    call: ``f(x, reference rows, controller state, h) -> u + x_next + state``. Same numbers as
    the step-by-step loop.
    """
    if (
        plant.batch_shape
        or controller.model.batch_shape
        or not hasattr(controller, "traced_step")
        or substeps > COMPILED_MAX_SUBSTEPS
    ):
        return None
    n = plant.n
    tape = Tape()
    x = tape.inputs("x", 4 * n)
    r = tape.inputs("r", controller.reference_rows * n)
    state = tape.inputs("S", len(controller.loop_state()))
    u, new_state = controller.traced_step(x, r, state, tape.scalar_input("h"))
    constants = ModelConstants.of(plant)

    def f(xv: Vector, uv: Vector) -> Vector:
        return Vector(dynamics(constants, xv.items, uv.items))

    x_next = Vector(x)
    for _ in range(substeps):
        x_next = rk4_step(f, x_next, Vector(u), dt / substeps)
    groups = {"x": 4 * n, "r": len(r), "S": len(state), "h": None}
    return compile_tape("closed_loop_sample", tape, groups, [*u, *x_next.items, *new_state])


def _run_compiled(sample, controller, t, refs, x, xs, us, report: _Progress) -> None:
    """Samples 1..K-1 of :func:`simulate` with the compiled ``sample``, into ``xs``, ``us``."""
    n_steps, n = t.size, us.shape[-1]
    rows = refs[:, : controller.reference_rows].reshape(n_steps, -1).tolist()
    steps = np.diff(t).tolist()  # h = t[k] - t[k-1], as the controller's own step measures it
    state = controller.loop_state()
    x = x.tolist()
    x_out, u_out = [], []
    for k in range(1, n_steps):
        out = sample(x, rows[k], state, steps[k - 1])
        x_out.append(x)
        u_out.append(out[:n])
        x, state = out[n : 5 * n], out[5 * n :]
        report(k + 1)
    if x_out:
        xs[1:], us[1:] = x_out, u_out
    controller.set_loop_state(state, t[-1])


def simulate_batch(
    plant: SeaModel,
    controller: Controller,
    reference: Reference,
    duration: float,
    x0: np.ndarray,
    dt: float = 1e-3,
    substeps: int = 1,
    progress: Callable[[int], object] | None = None,
) -> SimResult:
    """Run M closed loops at once: M perturbed controllers, M perturbed plants, or both.

    Parameters
    ----------
    plant : SeaModel
        One plant for every member, or a batch of M plants (``SeaModel(list_of_params)``).
    controller : Controller
        A controller on one nominal model, or on a batch of M nominal models
        (``make_controller(kind, list_of_params, ...)``).
    reference : Reference
        One reference for every member.
    duration : float
        Length of the run (s).
    x0 : ndarray, shape (4N,) or (M, 4N)
        Initial state of every member, or of each (e.g. ``plant.held_state(q0)`` of a batch
        plant).
    dt, substeps, progress
        As for :func:`simulate`.

    Returns
    -------
    SimResult
        With the batch axis: ``x`` (K, M, 4N), ``u`` (K, M, N); member ``i`` equals
        ``simulate`` of plant ``i`` with controller ``i`` (to rounding).
    """
    x0 = np.asarray(x0, dtype=float)
    shape = np.broadcast_shapes(x0.shape[:-1], plant.batch_shape, controller.model.batch_shape)
    if len(shape) != 1:
        raise ValueError(
            "a batch needs M members from the plant, the controller's nominal model or x0 "
            f"(shapes {plant.batch_shape}, {controller.model.batch_shape}, {x0.shape[:-1]})"
        )
    x0 = np.broadcast_to(x0, shape + x0.shape[-1:]).copy()
    return simulate(plant, controller, reference, duration, x0, dt, substeps, progress)


def batch_metrics(result: SimResult) -> dict[str, np.ndarray]:
    """:func:`~sea_bringup_scripts.metrics.run_metrics` of each member of a batch run.

    Returns the same keys as ``run_metrics``, each an array of shape (M, N), computed in one
    vectorised pass over the (K, M, N) error and torque.
    """
    return {k: np.asarray(v) for k, v in run_metrics(result.error, result.u).items()}
