"""Run configurations: ROS 2 parameter YAML files shared by the nodes and ``sea sim``.

A configuration is an ordinary ROS 2 parameter file (``node_name: ros__parameters: ...``)
with one section per node: ``plant_node`` (true physics), ``trajectory_node`` (reference),
``dsc_node``, ``bc_node`` and ``adaptive_dsc_node`` (nominal model under ``nominal`` and
gains). The nodes load it with ``--ros-args --params-file``; ``sea sim`` reads the very same
file, so an offline run and a ROS run of one file are the same experiment.
"""

from __future__ import annotations

import importlib.metadata
import re
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from sea_bringup_scripts.errors import InputError, one_line
from sea_controller import NODE_NAMES, make_controller
from sea_controller.node_params import SETTING_NAMES, SETTINGS_DECLS
from sea_plant import PHYSICS_DECLS, SeaModel, SeaParams
from sea_plant.node_params import sim_decls
from sea_plant.param_table import section_values, without_names
from sea_plant.validation import ParameterError, check_vector
from sea_trajectory import Profile
from sea_trajectory.schedule import ReferenceSchedule, schedule_from_values, trajectory_decls

PACKAGE = "sea_bringup_scripts"
DEFAULT_CONFIG = "paper.yaml"
#: The suite's Fast DDS profile in :func:`config_dir` (the writers' heartbeat period: the file
#: says why).
DDS_PROFILE = "fastdds.xml"
#: The variable through which Fast DDS 2.x (rmw_fastrtps_cpp) loads a default profile file.
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def config_dir() -> Path:
    """The installed ``share/sea_bringup_scripts/config`` folder.

    Looked up in the ament index (``AMENT_PREFIX_PATH``, as on a sourced ROS install), else
    in the files the installed distribution lists (a pip install puts them under its prefix's
    ``share/``, wherever that is, with or without the index set), else in the source tree
    (the package run from a checkout).
    """
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(PACKAGE)) / "config"
        if path.is_dir():
            return path
    except (ImportError, LookupError, OSError, ValueError):
        pass
    try:
        files = importlib.metadata.distribution(PACKAGE).files or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    suffix = ("share", PACKAGE, "config", DEFAULT_CONFIG)
    for file in files:
        if file.parts[-len(suffix) :] == suffix:
            return Path(file.locate()).resolve().parent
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


def _section_pattern(key: str) -> re.Pattern[str]:
    """The node names (fully qualified) a parameter file section ``key`` applies to.

    rcl's rules: ``/**`` stands for any number of namespace tokens (none included), ``*``
    for one; and a key without a leading ``/`` (``dsc_node``) applies in any namespace here,
    as ``/**/dsc_node`` (:func:`namespaced_config` makes it so for the nodes).
    """
    if not key.startswith("/"):
        key = "/**/" + key
    tokens = key.strip("/").split("/")
    regex = "".join(
        "(/[^/]+)*" if tok == "**" else "/[^/]+" if tok == "*" else "/" + re.escape(tok)
        for tok in tokens
    )
    return re.compile(f"^{regex}$")


def _read_sections(path: Path) -> dict[str, dict]:
    """The sections of a parameter file, ``{key: {dotted.parameter: value}}``, in file order.

    Raises
    ------
    InputError
        If the file is not YAML, empty, or not ``key: ros__parameters: {...}`` sections.
    """
    try:
        with open(path, encoding="utf-8") as f:
            tree = yaml.safe_load(f)
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a YAML file: {one_line(exc)}") from None
    if tree is None:
        raise InputError(f"{path}: empty parameter file (no node sections)")
    if not isinstance(tree, dict):
        raise InputError(
            f"{path}: not a ROS 2 parameter file: a {type(tree).__name__} at the top level, "
            "expected node sections (node_name: ros__parameters: ...)"
        )
    out = {}
    for key, section in tree.items():
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise InputError(
                f"{path}: section {key!r} is {reprlib.repr(section)}, expected "
                "'ros__parameters:' with a mapping of parameters"
            )
        out[str(key)] = _flatten("", params, {})
    return out


def load_config(path: str | Path | None = None, namespace: str = "") -> dict[str, dict]:
    """Read a parameter file into ``{node_name: {dotted.parameter: value}}``.

    Raises FileNotFoundError (no such file, nor one of that name in :func:`config_dir`) or
    InputError (not a parameter file). The parameters each node of the suite (and each node
    a section names) gets in
    ``namespace`` (``/a/b`` or ``""``), as rcl gives them: every section whose key matches
    the node's fully qualified name (``plant_node``, ``/plant_node``, ``/**/plant_node``,
    ``/**``, ``/arm1/plant_node``, see :func:`_section_pattern`), later sections of the file
    overriding earlier ones.
    """
    sections = _read_sections(resolve_config(path))
    names = {"plant_node", "trajectory_node", *NODE_NAMES.values()}
    names |= {k.rstrip("/").rsplit("/", 1)[-1] for k in sections} - {"*", "**", ""}
    patterns = [(_section_pattern(k), params) for k, params in sections.items()]
    out = {}
    for name in sorted(names):
        fqn = f"{namespace.rstrip('/')}/{name}"
        merged: dict = {}
        for pattern, params in patterns:
            if pattern.match(fqn):
                merged.update(params)
        out[name] = merged
    return out


def namespaced_config(path: str | Path, out: Path) -> Path:
    """A copy of parameter file ``path`` at ``out`` whose plain keys apply in any namespace.

    A section keyed ``dsc_node`` applies only to ``/dsc_node`` in rcl; written
    ``/**/dsc_node`` it applies to the node in every namespace, as :func:`load_config` reads
    it for ``sea sim``. Keys with a leading ``/`` are kept.
    """
    with open(path, encoding="utf-8") as f:
        tree = yaml.safe_load(f) or {}
    tree = {(k if str(k).startswith("/") else f"/**/{k}"): v for k, v in tree.items()}
    out.write_text(yaml.safe_dump(tree, sort_keys=False))
    return out


def physics_params(params: dict, prefix: str = "") -> SeaParams:
    """The :class:`SeaParams` fields found (optionally under ``prefix``) in a parameter dict."""
    return SeaParams(**{k: params[prefix + k] for k in PHYSICS_DECLS if prefix + k in params})


def split_controller_params(params: dict) -> tuple[SeaParams, dict, float]:
    """Nominal model, gains and control period (s) from a controller node's parameters.

    Read through the controller nodes' table (:mod:`sea_controller.node_params`): the keys
    under ``nominal.`` are the nominal model, those of
    :data:`~sea_controller.node_params.SETTING_NAMES` the node settings
    (validated as the node validates them, the node's defaults for those left out), every
    other key a gain: an unknown one (a typo) is rejected when the gains are built.
    """
    settings = section_values(without_names(SETTINGS_DECLS), params)
    nominal = physics_params(params, "nominal.")
    gains = {
        k: v for k, v in params.items() if not k.startswith("nominal.") and k not in SETTING_NAMES
    }
    return nominal, gains, settings["control_period"]


@dataclass
class Experiment:
    """Everything a closed-loop run needs, built from one configuration."""

    plant: SeaModel
    nominal: SeaParams
    controller: object
    profile: Profile
    reference: ReferenceSchedule
    x0: np.ndarray
    dt: float
    substeps: int
    duration: float


def reference_from_params(params: dict) -> ReferenceSchedule:
    """The reference of a ``trajectory_node`` parameter section, as the node builds it.

    The node's own table and builder (:mod:`sea_trajectory.schedule`): every option the node
    honours (profile, timing, ``t_start``, ``repeat``, ``hold_time``, joint range) means the
    same here, with the node's defaults for what the section leaves out.
    """
    return schedule_from_values(section_values(trajectory_decls(), params))


def build_experiment(
    config: dict[str, dict],
    controller: str,
    error: float | None = None,
    duration: float | None = None,
) -> Experiment:
    """Plant, controller (nominal model + gains), reference and initial state of a run.

    Each section is read through its node's table, as the node reads it: the plant's
    ``initial_position`` and ``substeps`` (:func:`sea_plant.node_params.sim_decls`), the
    controller's (:func:`split_controller_params`), the trajectory's
    (:func:`reference_from_params`).

    ``error`` (relative, either sign) replaces the controller's nominal model by the plant's
    parameters scaled by ``1 + error`` (:meth:`SeaParams.scaled`); ``None`` keeps the file's.
    """
    if controller not in NODE_NAMES:
        raise ParameterError("controller", controller, f"one of {sorted(NODE_NAMES)}")
    plant_cfg = config.get("plant_node", {})
    true = physics_params(plant_cfg)
    nominal, gains, dt = split_controller_params(config.get(NODE_NAMES[controller], {}))
    if error is not None:
        nominal = true.scaled(error)
    reference = reference_from_params(config.get("trajectory_node", {}))
    profile = reference.forward
    plant = SeaModel(true)
    # The plant node's table: its defaults (zeros) and checks, not the reference's start.
    sim = section_values(sim_decls(plant.n), plant_cfg)
    q0 = check_vector("initial_position", sim["initial_position"], plant.n)
    if duration is None:
        duration = float(config["trajectory_node"].get("run_duration", profile.t_end + 1.0))
    return Experiment(
        plant=plant,
        nominal=nominal,
        controller=make_controller(controller, nominal, gains, dt),
        profile=profile,
        reference=reference,
        x0=plant.held_state(q0),
        dt=dt,
        substeps=sim["substeps"],
        duration=duration,
    )
