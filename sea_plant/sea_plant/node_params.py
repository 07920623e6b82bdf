"""The plant's and the driver's parameter tables, free of rclpy (the nodes: plant_node, driver).

:func:`plant_decls` is the plant node's table: its physics
(:data:`~sea_plant.params.PHYSICS_DECLS`), the simulation (:func:`sim_decls`), the mode, the
loop and torque path it shares with every driver (:func:`actuator_decls`) and the fault
injection (:func:`fault_decls`). The nodes declare and validate it, ``--help`` and the README
print it, and ``sea sim`` reads a plant section of a parameter file through the same entries
(:func:`sea_bringup_scripts.config.build_experiment`).
"""

from __future__ import annotations

from dataclasses import replace

from sea_plant.faults import (
    DEFAULT_COMMAND_DELAY_S,
    DEFAULT_DROP_PROBABILITY,
    DEFAULT_FAULT_SEED,
)
from sea_plant.param_table import (
    AUTOSTART_DECL,
    ParamDecl,
    frame_id_decl,
    joint_range_decls,
    name_decls,
)
from sea_plant.params import PHYSICS_DECLS
from sea_plant.safety import (
    DEFAULT_COMMAND_TIMEOUT_S,
    DEFAULT_JOINT_POSITION_MARGIN,
    DEFAULT_TORQUE_LIMIT,
    DEFAULT_TORQUE_RATE_LIMIT,
)

#: The plant's modes: steps on the wall clock, or one step per command (``docs/model.md``).
MODES = ("realtime", "lockstep")
#: The loop's period, s (1 kHz): the default of the plant's ``sample_period``, and so of the
#: trajectory's ``sample_period`` and the controllers' ``control_period``.
DEFAULT_SAMPLE_PERIOD_S = 1e-3


def joint_limit_decls() -> list[ParamDecl]:
    """The joint trip range (:class:`~sea_plant.safety.JointLimits`), narrowed at run time only.

    ``joint_position_min`` / ``joint_position_max`` have the names and defaults of the
    controller's and the trajectory node's (:func:`~sea_plant.ros_params.joint_range_decls`),
    so that one file sets the range for all.
    """
    trip = (
        "; a link beyond it by more than joint_position_margin trips the node (brake, ERROR) "
        "until re-activated; settable at run time within the range set at start"
    )
    return [
        *(
            replace(d, description=d.description.split("; a reference")[0] + trip, read_only=False)
            for d in joint_range_decls()
        ),
        ParamDecl(
            "joint_position_margin",
            DEFAULT_JOINT_POSITION_MARGIN,
            "how far a link may go beyond joint_position_min/max before the node trips, rad "
            "(settable at run time within the value set at start)",
            lo=0.0,
            read_only=False,
        ),
    ]


def actuator_decls(n_joints: int = 2) -> list[ParamDecl]:
    """The parameters of the loop and of the torque path, shared by plant_node and driver_node.

    With the names of the joints and motors (:func:`~sea_plant.param_table.name_decls`) and the
    ``frame_id`` of ``joint_states``.
    """
    return [
        *name_decls(n_joints),
        frame_id_decl("joint_states"),
        ParamDecl(
            "sample_period",
            DEFAULT_SAMPLE_PERIOD_S,
            "dt, time between two states, over which each applied torque is held, s (a whole "
            "number of ns)",
            lo=0.0,
            lo_open=True,
        ),
        ParamDecl(
            "min_subscribers",
            0,
            "hold the first state (lockstep) or the start of the clock (realtime) until "
            "joint_states has this many matched subscriptions (a recorder, a controller, ...); "
            "0: start at once (realtime) or after a short settling wait (lockstep)",
            lo=0,
            hi=1000,
        ),
        ParamDecl(
            "stats_output",
            "",
            "realtime: JSON file written at the stop with the loop statistics measured at the "
            "node (state-to-command latency, missed cycles, stalls); empty: none",
        ),
        ParamDecl(
            "torque_limit",
            DEFAULT_TORQUE_LIMIT,
            "largest torque magnitude applied to each motor, N m (a driver does not trust its "
            "commander: a command beyond it is clipped and counted)",
            lo=0.0,
            lo_open=True,
        ),
        ParamDecl(
            "torque_rate_limit",
            DEFAULT_TORQUE_RATE_LIMIT,
            "largest change of each motor's applied torque, N m/s (per sample: this times "
            "sample_period)",
            lo=0.0,
            lo_open=True,
        ),
        ParamDecl(
            "command_timeout",
            DEFAULT_COMMAND_TIMEOUT_S,
            "realtime: without a valid torque_command for longer than this (s, time of the "
            "joint_states stamps) the node applies safe_torque until commands return",
            lo=0.0,
            lo_open=True,
        ),
        ParamDecl(
            "safe_torque",
            [0.0] * n_joints,
            "torque applied to each motor while the command watchdog is tripped, N m, one per "
            "motor (default zeros), each within torque_limit",
        ),
        ParamDecl(
            "allow_multiple_commanders",
            False,
            "false: while more than one publisher is matched on torque_command the node "
            "applies safe_torque, refuses every command and reports ERROR, until one remains; "
            "true (settable at run time, for a deliberate hand-over between two controllers): "
            "commands from all are applied, reported as WARN",
            read_only=False,
        ),
        *joint_limit_decls(),
        AUTOSTART_DECL,
    ]


def sim_decls(n_joints: int = 2) -> list[ParamDecl]:
    """Parameters of the simulated arm beyond its physics: initial state and RK4 substeps."""
    return [
        ParamDecl(
            "initial_position",
            [0.0] * n_joints,
            "q0, link angles at start, rad, one per joint (default zeros); the arm is held "
            "there (theta0 = q0 + K^-1 G(q0), at rest) until the first command",
        ),
        ParamDecl("substeps", 1, "RK4 steps per sample period", lo=1, hi=10_000),
    ]


#: The plant's mode parameter.
MODE_DECL = ParamDecl(
    "mode",
    "realtime",
    "realtime: steps on the wall clock with the latest command; lockstep: one step per "
    "command, publishes /clock",
    choices=MODES,
)


def plant_decls(n_joints: int = 2) -> list[ParamDecl]:
    """The plant node's parameters: physics (:data:`~sea_plant.params.PHYSICS_DECLS`) and more."""
    return [
        *PHYSICS_DECLS.values(),
        *sim_decls(n_joints),
        MODE_DECL,
        *actuator_decls(n_joints),
        *fault_decls(),
    ]


def fault_decls() -> list[ParamDecl]:
    """Fault injection (:class:`~sea_plant.faults.CommandFaults`): settable at run time."""
    return [
        ParamDecl(
            "command_delay",
            DEFAULT_COMMAND_DELAY_S,
            "fault injection: each valid torque_command becomes the applied one this long "
            "after it came, s of plant time (default 0: at once)",
            lo=0.0,
            read_only=False,
        ),
        ParamDecl(
            "command_drop_probability",
            DEFAULT_DROP_PROBABILITY,
            "fault injection: probability that a valid torque_command is dropped as if never "
            "received (default 0)",
            lo=0.0,
            hi=1.0,
            read_only=False,
        ),
        ParamDecl(
            "fault_seed",
            DEFAULT_FAULT_SEED,
            "seed of the drops: the same seed drops the same commands",
            lo=0,
        ),
    ]
