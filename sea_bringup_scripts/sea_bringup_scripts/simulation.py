"""Offline closed loop at a fixed control rate, without ROS (numpy only).

The loop is the one the ROS nodes run in lockstep mode: at each sample ``k`` the controller
sees the plant state ``x[k]`` and the reference at ``t[k] = k dt``, returns ``u[k]``, and the
plant integrates over ``[t[k], t[k+1]]`` with ``u[k]`` held (zero-order hold).

:func:`simulate` runs one arm; :func:`simulate_batch` runs M perturbed arms at once (numpy
over the batch), with the parameter error on the controller's side (a batch of nominal
models), on the plant's (a batch plant), or both. The plant is integrated by the compiled
RK4 step of :meth:`sea_plant.SeaModel.integrator`. The controller's state is explicit: the
loop starts it (``controller.start``), carries it from step to step (``controller.advance``)
and leaves the last one in ``controller.state``.

With :class:`LoopFaults` both reproduce, deterministically, the ordinary events of a
real-time loop (``docs/robustness.md``, "Real-time faults offline"): a state the controller
never sees, a command that reaches the plant a period late, a reference window that arrives
after the next state. The controller then holds its reference as the node does (windows of
``window_samples`` samples in a :class:`sea_trajectory.window.ReferenceTrack`, sampled at
each state's stamp) and steps over the actual time since the state it last acted on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sea_bringup_scripts.metrics import run_metrics
from sea_plant import SeaModel
from sea_plant.codegen import Tape, compile_tape
from sea_plant.model import traced_rk4_step
from sea_plant.validation import check_scalar
from sea_trajectory.window import (
    DEFAULT_MAX_EXTRAPOLATION_S,
    DEFAULT_WINDOW_SAMPLES,
    DEFAULT_WINDOW_STRIDE,
    EXTRAPOLATED,
    INTERPOLATED,
    ReferenceTrack,
    window_due,
    window_margin_ns,
)

#: Samples between two calls of a ``progress`` callback.
PROGRESS_EVERY = 100


class Controller(Protocol):
    """What the loop needs of a controller (BC, DSC-BC, ...)."""

    name: str
    model: SeaModel
    state: object

    def start(self, x: np.ndarray, reference: np.ndarray) -> object:
        """The state to start from at measured state ``x`` and reference sample ``reference``."""

    def advance(self, state, t: float, x: np.ndarray, reference: np.ndarray) -> tuple:
        """Torque (N m) for state ``x`` and reference at time ``t`` (s), and the next state."""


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
    faults : FaultCounts, optional
        With :class:`LoopFaults`: what happened (None for a clean run).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    reference: np.ndarray
    faults: FaultCounts | None = None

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


@dataclass(frozen=True)
class LoopFaults:
    """The faults of a real-time loop, one independent draw per sample and kind, seeded.

    Attributes
    ----------
    drop_states : float
        Probability that the controller never sees a state (lost, or superseded by the next
        one): no command for it, the plant holds the last applied torque, and the
        controller's next step spans two periods. In [0, 1].
    late_commands : float
        Probability that a command reaches the plant after the plant's next step: the plant
        holds the last applied torque over the period, and the late command is superseded
        (never applied). In [0, 1].
    late_references : float
        Probability that the reference window published on a state (if one is,
        ``window_stride``) arrives after the next state (instead of before it). In [0, 1].
    seed : int
        Seed of the draws: per sample ``k >= 1`` one uniform draw per kind, in the order
        drop, late command, late reference, whatever the probabilities; a fault happens when
        its draw is below its probability. The same seed gives the same events, and the
        events of a probability are among those of any larger one. Sample 0 (the start) has
        no fault.
    window_samples : int
        Samples of a window after the state's own (the trajectory node's ``window_samples``).
    window_stride : int
        States between two windows (the trajectory node's ``window_stride``: the windows
        are due by :func:`~sea_trajectory.window.window_due`), in [1, window_samples].
    max_extrapolation : float
        The controller's ``max_extrapolation``, s.
    """

    drop_states: float = 0.0
    late_commands: float = 0.0
    late_references: float = 0.0
    seed: int = 0
    window_samples: int = DEFAULT_WINDOW_SAMPLES
    window_stride: int = DEFAULT_WINDOW_STRIDE
    max_extrapolation: float = DEFAULT_MAX_EXTRAPOLATION_S

    def __post_init__(self) -> None:
        for name in ("drop_states", "late_commands", "late_references"):
            check_scalar(name, getattr(self, name), 0.0, 1.0)
        window_margin_ns(self.window_samples, self.window_stride, 1)  # checks both
        check_scalar("max_extrapolation", self.max_extrapolation, 0.0)

    def events(self, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boolean arrays (K,): state dropped, command late, reference late, at each sample."""
        draws = np.random.default_rng(self.seed).random((n_steps, 3))
        draws[0] = 1.0  # the start
        probabilities = np.array([self.drop_states, self.late_commands, self.late_references])
        events = draws < probabilities
        return events[:, 0], events[:, 1], events[:, 2]


@dataclass
class FaultCounts:
    """What the faults of a :class:`LoopFaults` run did (counts over the run).

    ``commands`` are the torques the controller sent (N m, shape (K, ..., N), NaN where it
    sent none): those are what a node's torque limits would clip.
    """

    dropped_states: int = 0
    late_commands: int = 0
    late_references: int = 0
    #: States answered from an interpolated or an extrapolated reference sample.
    interpolated: int = 0
    extrapolated: int = 0
    #: States the controller saw but could not answer: no reference sample for their stamp.
    no_reference: int = 0
    commands: np.ndarray = field(default_factory=lambda: np.empty(0))

    def clipped(self, torque_limit: float, torque_rate_limit: float, dt: float) -> int:
        """Commands a node's :class:`~sea_plant.safety.TorqueLimiter` would have clipped.

        Beyond ``torque_limit`` (N m) in magnitude, or changing faster than
        ``torque_rate_limit`` (N m/s) since the previous command (over the time between).
        """
        sent = ~np.isnan(self.commands).any(axis=tuple(range(1, self.commands.ndim)))
        u = self.commands[sent]
        k = np.flatnonzero(sent)
        clipped = np.count_nonzero(np.abs(u) > torque_limit)
        if len(k) > 1:
            h = np.diff(k).reshape((-1,) + (1,) * (u.ndim - 1)) * dt
            clipped += np.count_nonzero(np.abs(np.diff(u, axis=0)) > torque_rate_limit * h)
        return int(clipped)

    def to_dict(self) -> dict[str, int]:
        """The counts, for a report."""
        return {
            "dropped_states": self.dropped_states,
            "late_commands": self.late_commands,
            "late_references": self.late_references,
            "interpolated": self.interpolated,
            "extrapolated": self.extrapolated,
            "no_reference": self.no_reference,
        }


def simulate(
    plant: SeaModel,
    controller: Controller,
    reference: Reference,
    duration: float,
    x0: np.ndarray,
    dt: float = 1e-3,
    substeps: int = 1,
    progress: Callable[[int], object] | None = None,
    faults: LoopFaults | None = None,
) -> SimResult:
    """Run the sampled closed loop for ``duration`` seconds from ``x0``.

    Parameters
    ----------
    plant : SeaModel
        The true plant (its own parameters).
    controller : Controller
        Started at ``t = 0`` with ``x0``, then stepped once per sample; its ``state`` is
        the state after the last sample.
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
    faults : LoopFaults, optional
        Real-time faults to reproduce (:func:`_run_faulted`); None: the clean loop.
    """
    n_steps = int(round(check_scalar("duration", duration, 0.0) / dt)) + 1
    integ = plant.integrator(dt, substeps)
    t = np.arange(n_steps) * dt
    x = np.asarray(x0, dtype=float)
    xs = np.empty((n_steps,) + x.shape)
    us = np.empty((n_steps,) + x.shape[:-1] + (plant.n,))
    refs = reference.sample_many(t)
    report = _Progress(progress, n_steps)
    if faults is not None:
        counts = _run_faulted(faults, controller, integ, t, refs, x, xs, us, report)
        return SimResult(t=t, x=xs, u=us, reference=refs, faults=counts)
    # The first sample after the reset differs (the DSC filters start); the others repeat.
    u, state = controller.advance(controller.start(x, refs[0]), t[0], x, refs[0])
    xs[0], us[0] = x, u
    x = integ.step(x, u)
    report(1)
    sample = closed_loop_sample(plant, controller, state, dt, substeps) if x.ndim == 1 else None
    if sample is not None:  # the rest of the run as one compiled function per sample
        state = _run_compiled(sample, controller, state, t, refs, x, xs, us, report)
    else:
        for k in range(1, n_steps):
            u, state = controller.advance(state, t[k], x, refs[k])
            xs[k], us[k] = x, u
            x = integ.step(x, u)
            report(k + 1)
    controller.state = state
    return SimResult(t=t, x=xs, u=us, reference=refs)


def _run_faulted(
    faults: LoopFaults, controller, integ, t, refs, x, xs, us, report: _Progress
) -> FaultCounts:
    """The loop of :func:`simulate` with the events of ``faults``, into ``xs``, ``us``.

    The trajectory node sees every state and publishes a window on those
    :func:`~sea_trajectory.window.window_due` names. At sample ``k`` the controller holds
    the windows of the states before ``k`` that have arrived (the window of state ``k - 1``
    arrives after state ``k`` when its reference is late; at ``k = 0`` the start's own
    window, as a lockstep start) and samples them at ``t[k]`` as the node does. ``xs``/``us``
    get the state and the torque the plant applies.
    """
    n_steps, n = t.size, refs.shape[-1]
    dropped, late_command, late_reference = faults.events(n_steps)
    stamps = np.rint(t * 1e9).astype(np.int64)
    width = faults.window_samples + 1
    # The window of state m (if published[m]): the samples for m .. m + window_samples (the profile
    # holds its end, so the samples past the run are the last one).
    rows = refs[:, :3]
    padded = np.concatenate([rows, np.repeat(rows[-1:], width, axis=0)])
    period_ns = int(stamps[1] - stamps[0]) if n_steps > 1 else 1

    def window(m: int) -> tuple[np.ndarray, np.ndarray]:
        return stamps[m] + period_ns * np.arange(width), padded[m : m + width]

    published = np.zeros(n_steps, dtype=bool)
    end = None
    margin_ns = window_margin_ns(faults.window_samples, faults.window_stride, period_ns)
    for m in range(n_steps):
        if window_due(int(stamps[m]), int(stamps[m - 1]) if m else None, end, margin_ns):
            published[m], end = True, int(stamps[m]) + faults.window_samples * period_ns

    track = ReferenceTrack(n, 4 * width, faults.max_extrapolation)
    counts = FaultCounts(commands=np.full(us.shape, np.nan))
    applied = state = None
    for k in range(n_steps):
        if k == 0:
            track.add(*window(0))
        else:
            if k >= 2 and late_reference[k - 1] and published[k - 2]:
                # The window of state k - 2 came after state k - 1, before state k.
                track.add(*window(k - 2))
            if published[k - 1] and not late_reference[k]:
                track.add(*window(k - 1))
        u = None
        if dropped[k]:
            counts.dropped_states += 1
        else:
            sample = track.sample(int(stamps[k]))
            if sample is None:
                counts.no_reference += 1
            else:
                counts.interpolated += sample.how == INTERPOLATED
                counts.extrapolated += sample.how == EXTRAPOLATED
                if k == 0:  # as the clean loop: the controller starts on the first sample
                    state = controller.start(x, sample.rows)
                u, state = controller.advance(state, t[k], x, sample.rows)
                counts.commands[k] = u
                track.drop_before(int(stamps[k]))
        if u is not None and late_command[k] and applied is not None:
            counts.late_commands += 1
            u = None
        counts.late_references += bool(k and late_reference[k] and published[k - 1])
        if u is not None:
            applied = u
        xs[k], us[k] = x, applied
        x = integ.step(x, applied)
        report(k + 1)
    controller.state = state
    return counts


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


def closed_loop_sample(plant: SeaModel, controller, first, dt: float, substeps: int):
    """One sample of the closed loop after the first as one compiled function, or None.

    For one arm and a controller with a ``traced_step`` (BC, DSC-BC): that step followed by
    the plant's RK4 steps (:func:`sea_plant.model.traced_rk4_step`), so a sample costs its
    float arithmetic and one call: ``f(x, reference rows, controller state, h) -> u + x_next +
    state`` (the state flattened by ``controller.pack``). Same numbers as the step-by-step
    loop. ``first`` is the controller's state after the first sample.
    """
    if (
        plant.batch_shape
        or controller.model.batch_shape
        or getattr(controller, "traced_step", None) is None
        or substeps > COMPILED_MAX_SUBSTEPS
    ):
        return None
    n = plant.n
    tape = Tape()
    x = tape.inputs("x", 4 * n)
    r = tape.inputs("r", controller.reference_rows * n)
    state = tape.inputs("S", len(controller.pack(first)))
    u, new_state = controller.traced_step(x, r, state, tape.scalar_input("h"))
    x_next = x
    for _ in range(substeps):
        x_next = traced_rk4_step(plant.constants, x_next, u, dt / substeps)
    groups = {"x": 4 * n, "r": len(r), "S": len(state), "h": None}
    return compile_tape("closed_loop_sample", tape, groups, [*u, *x_next, *new_state])


def _run_compiled(sample, controller, state, t, refs, x, xs, us, report: _Progress):
    """Samples 1..K-1 of :func:`simulate` with the compiled ``sample``, into ``xs``, ``us``.

    Returns the controller's state after the last sample.
    """
    n_steps, n = t.size, us.shape[-1]
    rows = refs[:, : controller.reference_rows].reshape(n_steps, -1).tolist()
    steps = np.diff(t).tolist()  # h = t[k] - t[k-1], as the controller's own step measures it
    state = controller.pack(state)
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
    return controller.unpack(state, t[-1])


def simulate_batch(
    plant: SeaModel,
    controller: Controller,
    reference: Reference,
    duration: float,
    x0: np.ndarray,
    dt: float = 1e-3,
    substeps: int = 1,
    progress: Callable[[int], object] | None = None,
    faults: LoopFaults | None = None,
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
    dt, substeps, progress, faults
        As for :func:`simulate` (the same fault events for every member).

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
    return simulate(plant, controller, reference, duration, x0, dt, substeps, progress, faults)


def batch_metrics(result: SimResult) -> dict[str, np.ndarray]:
    """:func:`~sea_bringup_scripts.metrics.run_metrics` of each member of a batch run.

    Returns the same keys as ``run_metrics``, each an array of shape (M, N), computed in one
    vectorised pass over the (K, M, N) error and torque.
    """
    return {k: np.asarray(v) for k, v in run_metrics(result.error, result.u).items()}
