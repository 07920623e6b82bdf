"""The controller nodes' parameter table, free of rclpy (the nodes are in controller_node).

One table per controller kind (:func:`parameter_decls`): the nominal model (the physics
table :data:`~sea_plant.params.PHYSICS_DECLS` under ``nominal.``), the gains of the kind's
gains class (:data:`~sea_controller.backstepping.GAIN_DECLS`,
:data:`~sea_controller.adaptive.ADAPTIVE_GAIN_DECLS`) and the node settings
(:data:`SETTINGS_DECLS`). The node declares and validates it, ``--help`` and the README print
it, and ``sea sim`` reads a controller section of a parameter file through it
(:func:`sea_bringup_scripts.config.split_controller_params`), so that a key means the same
offline and online.
"""

from __future__ import annotations

from dataclasses import fields

from sea_controller import CONTROLLERS
from sea_plant.node_params import DEFAULT_SAMPLE_PERIOD_S
from sea_plant.param_table import (
    AUTOSTART_DECL,
    RCLPY_PARAMETERS,
    ParamDecl,
    joint_range_decls,
    name_decls,
    prefixed,
)
from sea_plant.params import PHYSICS_DECLS
from sea_plant.safety import DEFAULT_TORQUE_LIMIT, DEFAULT_TORQUE_RATE_LIMIT
from sea_plant.validation import ParameterError
from sea_trajectory.window import DEFAULT_MAX_EXTRAPOLATION_S

#: The settings of a controller node that are neither its nominal model nor gains: the loop's
#: timing, the limits, the watchdog, the lifecycle, the names (issue 5, ``docs/safety.md``).
SETTINGS_DECLS: tuple[ParamDecl, ...] = (
    ParamDecl(
        "control_period",
        DEFAULT_SAMPLE_PERIOD_S,
        "control period, s: step of the DSC filters, each tau_i must exceed it",
        lo=0.0,
        lo_open=True,
    ),
    ParamDecl(
        "wait_for_reference",
        False,
        "true (lockstep): a state waits for the reference sample with its stamp (the run "
        "equals sea sim); false (realtime): a state is answered from the held samples at "
        "its stamp, interpolated between them, or past the last one extrapolated up to "
        "max_extrapolation",
    ),
    ParamDecl(
        "max_extrapolation",
        DEFAULT_MAX_EXTRAPOLATION_S,
        "realtime: how far past the last held reference sample a state may be answered "
        "from the constant-acceleration continuation of that sample (the last resort "
        "when the trajectory node is more than a window late; beyond it, no command)",
        unit="s",
        lo=0.0,
        lo_open=True,
    ),
    ParamDecl(
        "diagnostics_period",
        1.0,
        "period of the diagnostics messages",
        unit="s of wall-clock time",
        lo=0.0,
        lo_open=True,
    ),
    ParamDecl(
        "torque_limit",
        DEFAULT_TORQUE_LIMIT,
        "largest torque magnitude sent to each motor, N m: commands are clipped to it",
        lo=0.0,
        lo_open=True,
    ),
    ParamDecl(
        "torque_rate_limit",
        DEFAULT_TORQUE_RATE_LIMIT,
        "largest change of each motor's torque command, N m/s (over the time between "
        "the states' stamps): commands are clipped to it",
        lo=0.0,
        lo_open=True,
    ),
    ParamDecl(
        "state_timeout",
        0.02,
        "state watchdog, s of the node clock (sim time in lockstep): a state older on "
        "arrival is ignored; none for this long reports ERROR",
        lo=0.0,
        lo_open=True,
    ),
    *joint_range_decls(),
    AUTOSTART_DECL,
    *name_decls(),
)

#: Every key of a controller section that is not a gain nor under ``nominal.``: the settings
#: and the parameters rclpy declares itself.
SETTING_NAMES = frozenset({d.name for d in SETTINGS_DECLS} | set(RCLPY_PARAMETERS))


def gain_names(kind: str) -> list[str]:
    """Names of the gains of a controller kind (the fields of its gains class)."""
    return [f.name for f in fields(CONTROLLERS[kind][1])]


def parameter_decls(kind: str) -> list[ParamDecl]:
    """The table of the ``kind`` ("dsc", "bc", "adaptive") controller node, with defaults.

    The nominal model ``nominal.<field>`` (:data:`~sea_plant.params.PHYSICS_DECLS`,
    read-only), the gains of the kind's gains class (its ``decls``, changeable while
    running; a per-joint gain is one value for every joint), then :data:`SETTINGS_DECLS`.
    """
    if kind not in CONTROLLERS:
        raise ParameterError("controller", kind, f"one of {sorted(CONTROLLERS)}")
    gains = CONTROLLERS[kind][1].decls
    return [
        *prefixed(PHYSICS_DECLS.values(), "nominal.", "nominal model: "),
        *prefixed((gains[name] for name in gain_names(kind)), "", "gain: "),
        *SETTINGS_DECLS,
    ]
