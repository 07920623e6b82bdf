"""Run configurations: ROS 2 parameter YAML files shared by the nodes and ``sea sim``.

A configuration is an ordinary ROS 2 parameter file (``node_name: ros__parameters: ...``)
with one section per node: ``plant_node`` (true physics), ``trajectory_node`` (reference),
``dsc_node``, ``bc_node`` and ``adaptive_dsc_node`` (nominal model under ``nominal`` and
gains). The nodes load it with ``--ros-args --params-file``; ``sea sim`` reads the very same
file, so an offline run and a ROS run of one file are the same experiment.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from sea_controller import make_controller
from sea_plant import SEA_PARAM_SPECS, SeaModel, SeaParams
from sea_plant.validation import ParameterError
from sea_trajectory import Profile, make_profile

PACKAGE = "sea_bringup_scripts"
DEFAULT_CONFIG = "paper.yaml"
#: The suite's Fast DDS profile in :func:`config_dir` (the writers' heartbeat period: the file
#: says why).
DDS_PROFILE = "fastdds.xml"
#: The variable through which Fast DDS 2.x (rmw_fastrtps_cpp) loads a default profile file.
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
CONTROLLER_NODES = {"dsc": "dsc_node", "bc": "bc_node", "adaptive": "adaptive_dsc_node"}


def config_dir() -> Path:
    """The installed ``share/sea_bringup_scripts/config`` folder (source tree as a fallback)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(PACKAGE)) / "config"
        if path.is_dir():
            return path
    except (ImportError, LookupError, OSError, ValueError):
        pass
    return Path(__file__).resolve().parents[1] / "config"


def dds_environment(env: Mapping[str, str]) -> dict[str, str]:
    """The variables that make the nodes of an environment ``env`` load :data:`DDS_PROFILE`.

    Empty when ``env`` already names a profile file: the user's own profile wins (it should
    then set the writers' heartbeat period too, as ``fastdds.xml`` explains).
    """
    if env.get(DDS_PROFILE_VARIABLE):
        return {}
    return {DDS_PROFILE_VARIABLE: str(config_dir() / DDS_PROFILE)}


def resolve_config(name: str | Path | None) -> Path:
    """A config path: an existing file, or a file name inside :func:`config_dir`."""
    if name is None:
        name = DEFAULT_CONFIG
    path = Path(name)
    if path.is_file():
        return path
    candidate = config_dir() / path.name
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(f"config file not found: {name} (nor in {config_dir()})")


def _flatten(prefix: str, tree: dict, out: dict) -> dict:
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            _flatten(f"{name}.", value, out)
        else:
            out[name] = value
    return out


def load_config(path: str | Path | None = None) -> dict[str, dict]:
    """Read a parameter file into ``{node_name: {dotted.parameter: value}}``."""
    path = resolve_config(path)
    with open(path, encoding="utf-8") as f:
        tree = yaml.safe_load(f) or {}
    out = {}
    for node, section in tree.items():
        params = (section or {}).get("ros__parameters")
        if not isinstance(params, dict):
            raise ParameterError(f"{node}.ros__parameters", section, "a mapping of parameters")
        out[node.lstrip("/")] = _flatten("", params, {})
    return out


def physics_params(params: dict, prefix: str = "") -> SeaParams:
    """The :class:`SeaParams` fields found (optionally under ``prefix``) in a parameter dict."""
    return SeaParams(**{k: params[prefix + k] for k in SEA_PARAM_SPECS if prefix + k in params})


#: Parameters of a controller node that are neither its nominal model nor gains of the
#: control law (node settings: ROS timing, limits, watchdog, lifecycle); ``sea sim`` leaves
#: them out.
#: ``tests/test_controller_node.py`` checks this list against the node's declarations.
CONTROLLER_NODE_SETTINGS = (
    "control_period",
    "wait_for_reference",
    "diagnostics_period",
    "torque_limit",
    "torque_rate_limit",
    "state_timeout",
    "joint_position_min",
    "joint_position_max",
    "autostart",
    "joint_names",
    "motor_names",
    "use_sim_time",
)


def split_controller_params(params: dict) -> tuple[SeaParams, dict, float]:
    """Nominal model, gains and control period (s) from a controller node's parameters.

    Every other key is a gain: an unknown one (a typo) is rejected when the gains are built.
    """
    nominal = physics_params(params, "nominal.")
    gains = {
        k: v
        for k, v in params.items()
        if not k.startswith("nominal.") and k not in CONTROLLER_NODE_SETTINGS
    }
    return nominal, gains, float(params.get("control_period", 1e-3))


@dataclass
class Experiment:
    """Everything a closed-loop run needs, built from one configuration."""

    plant: SeaModel
    nominal: SeaParams
    controller: object
    profile: Profile
    x0: np.ndarray
    dt: float
    substeps: int
    duration: float


def profile_from_params(params: dict) -> Profile:
    """The reference profile of a ``trajectory_node`` parameter section."""
    kind = params.get("profile", "lspb")
    timing_keys = (
        ("t_accel", "t_cruise", "t_decel", "t_start")
        if kind in ("lspb", "2-1-2")
        else (
            "duration",
            "t_start",
        )
    )
    timing = {k: float(params[k]) for k in timing_keys if k in params}
    return make_profile(kind, params["start_position"], params["goal_position"], **timing)


def build_experiment(
    config: dict[str, dict],
    controller: str,
    error: float | None = None,
    duration: float | None = None,
) -> Experiment:
    """Plant, controller (nominal model + gains), reference and initial state of a run.

    ``error`` (relative, either sign) replaces the controller's nominal model by the plant's
    parameters scaled by ``1 + error`` (:meth:`SeaParams.scaled`); ``None`` keeps the file's.
    """
    if controller not in CONTROLLER_NODES:
        raise ParameterError("controller", controller, f"one of {sorted(CONTROLLER_NODES)}")
    plant_cfg = config["plant_node"]
    true = physics_params(plant_cfg)
    nominal, gains, dt = split_controller_params(config[CONTROLLER_NODES[controller]])
    if error is not None:
        nominal = true.scaled(error)
    profile = profile_from_params(config["trajectory_node"])
    plant = SeaModel(true)
    q0 = np.asarray(plant_cfg.get("initial_position", profile.q0), dtype=float)
    if duration is None:
        duration = float(config["trajectory_node"].get("run_duration", profile.t_end + 1.0))
    return Experiment(
        plant=plant,
        nominal=nominal,
        controller=make_controller(controller, nominal, gains, dt),
        profile=profile,
        x0=plant.held_state(q0),
        dt=dt,
        substeps=int(plant_cfg.get("substeps", 1)),
        duration=duration,
    )
