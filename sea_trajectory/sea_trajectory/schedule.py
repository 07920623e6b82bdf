"""The trajectory node's reference, free of rclpy: its parameter table and its schedule.

:func:`trajectory_decls` is the trajectory node's parameter table; :func:`schedule_from_values`
builds the reference of a set of its values (:class:`ReferenceSchedule`: the profile, repeated
back and forth with ``repeat``). The node (:mod:`sea_trajectory.trajectory_node`) and the
offline loop of ``sea sim``/``sea study`` (:func:`sea_bringup_scripts.config.build_experiment`)
both build it here, so that every option means the same offline and online.
"""

from __future__ import annotations

import inspect
import math

import numpy as np

from sea_plant.node_params import DEFAULT_SAMPLE_PERIOD_S
from sea_plant.param_table import ParamDecl, frame_id_decl, joint_range_decls, name_decls
from sea_plant.safety import JointRange
from sea_plant.validation import ParameterError
from sea_trajectory.profiles import (
    MAX_ORDER,
    PAPER_Q0_RAD,
    PAPER_QF_RAD,
    PROFILE_KINDS,
    Profile,
    TrapezoidalProfile,
    make_profile,
)
from sea_trajectory.window import (
    DEFAULT_WINDOW_SAMPLES,
    DEFAULT_WINDOW_STRIDE,
    MAX_WINDOW_SAMPLES,
)

START_ON = ("first_state", "first_command", "trigger")
#: Profile kinds timed by t_accel, t_cruise, t_decel; the others (polynomials) by duration.
LSPB_KINDS = ("lspb", "2-1-2")
#: Default duration of the polynomial profiles, s: the length of the default LSPB (2 + 1 + 2).
DEFAULT_DURATION_S = 5.0

# Error names of make_profile -> the node's parameter names.
_RENAMED = {"kind": "profile", "q0": "start_position", "qf": "goal_position"}


def trajectory_decls() -> list[ParamDecl]:
    """The trajectory node's parameters (LSPB timing defaults: :class:`TrapezoidalProfile`'s)."""
    lspb = inspect.signature(TrapezoidalProfile).parameters
    return [
        ParamDecl(
            "profile",
            "lspb",
            "reference profile: lspb (= 2-1-2, the paper's), quintic, septic or nonic",
            choices=PROFILE_KINDS,
        ),
        ParamDecl("start_position", list(PAPER_Q0_RAD), "q0, start joint angles, rad"),
        ParamDecl("goal_position", list(PAPER_QF_RAD), "qf, goal joint angles, rad"),
        # The timing ranges are the profile classes' own (make_profile checks them).
        ParamDecl("t_accel", lspb["t_accel"].default, "lspb: constant-acceleration blend, s, > 0"),
        ParamDecl("t_cruise", lspb["t_cruise"].default, "lspb: constant-velocity part, s, >= 0"),
        ParamDecl("t_decel", lspb["t_decel"].default, "lspb: constant-deceleration blend, s, > 0"),
        ParamDecl("duration", DEFAULT_DURATION_S, "quintic, septic, nonic: motion time, s, > 0"),
        ParamDecl(
            "t_start", 0.0, "start of the motion after the trajectory origin", unit="s", lo=0.0
        ),
        ParamDecl(
            "start_on",
            "first_state",
            "trajectory origin: the stamp of the first joint_states; or the first sample after "
            "the first torque_command (the controller is running: no reference runs away from "
            "a braked arm in real time); or after a call of the std_srvs/Trigger service 'start'",
            choices=START_ON,
        ),
        ParamDecl(
            "repeat", False, "go back and forth between start and goal, hold_time at each end"
        ),
        ParamDecl(
            "hold_time", 1.0, "repeat: time at rest at each end of a motion", unit="s", lo=0.0
        ),
        ParamDecl(
            "sample_period",
            DEFAULT_SAMPLE_PERIOD_S,
            "spacing of the samples of a window, s (the plant's sample period): on a state "
            "stamped t the samples for t, t + this, ..., t + window_samples times this",
            lo=0.0,
            lo_open=True,
        ),
        ParamDecl(
            "window_samples",
            DEFAULT_WINDOW_SAMPLES,
            "samples of each reference message after the state's own: the controller has the "
            "sample of every state up to this many periods after the newest message it got "
            "(a late message costs nothing)",
            unit="1",
            lo=1,
            hi=MAX_WINDOW_SAMPLES,
        ),
        ParamDecl(
            "window_stride",
            DEFAULT_WINDOW_STRIDE,
            "states between two windows: a window is published on a state when the samples "
            "published so far reach at most window_samples - window_stride periods past it "
            "(and on the first state, and on a re-sent one); at most window_samples",
            unit="1",
            lo=1,
            hi=MAX_WINDOW_SAMPLES,
        ),
        *joint_range_decls(),
        *name_decls(motors=False),
        frame_id_decl("reference"),
    ]


def build_profile(values: dict[str, object], q0: object, qf: object) -> Profile:
    """The profile of the node's parameter values from ``q0`` to ``qf`` (rad).

    Raises
    ------
    ParameterError
        From :func:`make_profile`, renamed to the node's parameter names.
    """
    kind = values["profile"]
    keys = ("t_accel", "t_cruise", "t_decel") if kind in LSPB_KINDS else ("duration",)
    timing = {k: values[k] for k in (*keys, "t_start")}
    try:
        return make_profile(kind, q0, qf, **timing)
    except ParameterError as exc:
        base, bracket, index = exc.name.partition("[")
        name = _RENAMED.get(base, base) + bracket + index
        raise ParameterError(name, exc.value, exc.allowed) from None


class ReferenceSchedule:
    """The reference at trajectory time ``tau`` (s since the origin), with optional repeat.

    Without ``backward`` it is ``forward`` itself. With it, cycle ``i`` (``tau`` in
    ``[i P, (i + 1) P)``, ``P = forward.t_end + hold_time``) is ``forward`` for even ``i``
    and ``backward`` for odd ``i``, sampled at ``tau - i P``: the motion restarts after its
    end plus ``hold_time``, going back and forth. The profiles hold their end points, so the
    reference is continuous across cycles when ``backward`` goes from ``forward.qf`` to
    ``forward.q0`` with the same timing.

    Parameters
    ----------
    forward : Profile
        The profile of the first cycle.
    backward : Profile, optional
        The profile of the odd cycles; no repeat if None.
    hold_time : float
        Rest at the end of each cycle, s, >= 0.
    """

    def __init__(
        self, forward: Profile, backward: Profile | None = None, hold_time: float = 0.0
    ) -> None:
        self.forward = forward
        self.backward = backward
        #: Length of a cycle, s (inf without repeat).
        self.period = math.inf if backward is None else forward.t_end + hold_time

    def sample(self, tau: float, order: int = 2) -> np.ndarray:
        """Rows position (rad), velocity (rad/s), ... up to ``order``, shape (order + 1, N)."""
        if tau < self.period:  # also before the origin: the first profile holds q0
            return self.forward.sample(tau, order)
        cycle = math.floor(tau / self.period)
        profile = self.forward if cycle % 2 == 0 else self.backward
        return profile.sample(tau - cycle * self.period, order)

    def sample_many(self, taus: np.ndarray, order: int = MAX_ORDER) -> np.ndarray:
        """:meth:`sample` at many times ``taus`` (s), vectorised; shape (M, order + 1, N).

        All derivatives by default, as :meth:`Profile.sample_many` (what the offline loop
        samples); :meth:`sample` defaults to the three rows the node publishes.
        """
        taus = np.asarray(taus, dtype=float)
        if self.backward is None:
            return self.forward.sample_many(taus, order)
        cycle = np.where(taus < self.period, 0.0, np.floor(taus / self.period))
        local = taus - cycle * self.period
        odd = cycle % 2 == 1
        out = self.forward.sample_many(local, order)
        if odd.any():
            out[odd] = self.backward.sample_many(local[odd], order)
        return out


def schedule_from_values(values: dict[str, object]) -> ReferenceSchedule:
    """The reference of the trajectory node's validated parameter ``values``.

    The profile from ``start_position`` to ``goal_position`` (:func:`build_profile`), checked
    against the joint range, and with ``repeat`` the way back (``hold_time`` at each end).

    Raises
    ------
    ParameterError
        A timing out of its range, or a start or goal position out of the joint range (named
        ``start_position[i]`` / ``goal_position[i]``).
    """
    forward = build_profile(values, values["start_position"], values["goal_position"])
    # The profiles move monotonically from start to goal: the ends bound every sample.
    joints = JointRange(
        values["joint_position_min"], values["joint_position_max"], forward.n_joints
    )
    joints.check("start_position", forward.q0)
    joints.check("goal_position", forward.qf)
    backward = (
        build_profile(values, values["goal_position"], values["start_position"])
        if values["repeat"]
        else None
    )
    return ReferenceSchedule(forward, backward, values["hold_time"])
