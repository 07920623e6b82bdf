"""``sea tune``: search a controller's gains with Optuna over a Monte Carlo of model errors.

The search and its objective, without ROS (the command line is in :mod:`cli`). A candidate
gain set is evaluated by :func:`evaluate`, a plain function of picklable arguments that runs
as one Dask task (:mod:`~sea_bringup_scripts.cluster`); :func:`run_tune` asks Optuna
(ask-and-tell, TPE or CMA-ES) for a batch of candidates, evaluates the batch on the cluster,
and tells the results in trial order, so a tune depends on its seed and batch size, not on
the cluster. The study is stored (SQLite by default): a second tune on the same storage adds
trials, and trials left running by an interrupted tune are evaluated again.

The objective is :data:`OBJECTIVE` (also in ``sea tune --help`` and docs/robustness.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from sea_bringup_scripts.cluster import worker_address
from sea_bringup_scripts.config import (
    build_experiment,
    physics_params,
    split_controller_params,
)
from sea_bringup_scripts.plots import pyplot, save_figure
from sea_bringup_scripts.sampled_loop import spectral_radius
from sea_bringup_scripts.study import DEFAULT_MAX_ERROR_RAD, perturbed_params, run_members
from sea_controller import NODE_NAMES, DscGains, make_controller
from sea_plant.validation import ParameterError, check_scalar

#: Default bound of each joint's torque total variation over the run (N m): chattering.
DEFAULT_MAX_VARIATION_NM = 1000.0
#: Default bound of the sampled loop's spectral radius (a candidate at or above is rejected).
DEFAULT_MAX_RADIUS = 1.0
#: Candidates asked and evaluated together (the result depends on it, not on the cluster).
DEFAULT_BATCH = 8
#: Objective offsets: a simulated candidate that fails a constraint, a rejected one.
FAILED, REJECTED = 1.0, 2.0
#: The largest spectral radius a rejected candidate's objective counts.
RADIUS_CAP = 10.0

OBJECTIVE = (
    "J = mean over the M models of the run's max_t,i |q_d,i - q_i| (rad), when every model "
    "is stable (state and torque finite, max |e| < --max-error), its max |u| is within the "
    "torque limit and each joint's torque total variation sum_k |u[k+1] - u[k]| is within "
    "--max-variation; otherwise J = 1 + (models failing one of these) / M. A candidate whose "
    "linearised sampled loop (the Jacobian of one control period, held at the start, middle "
    "and goal pose of the reference) has a spectral radius rho >= --max-radius for the exact "
    "nominal model or the one scaled by 1 +- E is rejected before any simulation: "
    "J = 2 + min(rho, 10). With targets (--target E_T:B, T of them), the run with every "
    "nominal parameter scaled by 1 + E_T must also keep each joint's max |e| below its bound "
    "B (rad); a candidate that misses one has J = 1 + (models failing / M + targets missed / "
    "T) / 2, and a feasible one J = the mean above (the random models'). J is minimised."
)


@dataclass(frozen=True)
class Gain:
    """One searched gain: its range and whether it is sampled on a log scale."""

    low: float
    high: float
    log: bool = True


#: The searched gains per controller kind (one value for every joint); tau ranges start at
#: 1.1 control periods (:func:`search_space`).
CHAIN = {
    "c1": Gain(5.0, 500.0),
    "c2": Gain(5.0, 500.0),
    "c3": Gain(1.0, 300.0),
    "c4": Gain(10.0, 1000.0),
    "delta_q": Gain(0.0, 1.0, log=False),
    "delta_theta": Gain(0.0, 0.5, log=False),
    "boundary_width": Gain(0.05, 5.0),
}
FILTERS = {"tau1": Gain(1.1, 50.0), "tau2": Gain(1.1, 20.0), "tau3": Gain(1.1, 10.0)}
ADAPTATION = {
    "adapt_gain": Gain(0.003, 1.0),
    "ident_gain": Gain(30.0, 1e4),
    "ident_bandwidth": Gain(5.0, 300.0),
}
SPACES = {"bc": CHAIN, "dsc": {**CHAIN, **FILTERS}, "adaptive": {**CHAIN, **FILTERS, **ADAPTATION}}
SAMPLERS = ("tpe", "cmaes")


def search_space(kind: str, dt: float) -> dict[str, Gain]:
    """The searched gains of controller ``kind``; filter time constants in s (``dt`` units)."""
    return {
        name: Gain(g.low * dt, g.high * dt, g.log) if name in FILTERS else g
        for name, g in SPACES[kind].items()
    }


@dataclass(frozen=True)
class TuneSpec:
    """What one evaluation needs: the experiment, the Monte Carlo and the constraints.

    Attributes
    ----------
    config : dict
        A loaded configuration (true plant, reference, the controller's section).
    controller : str
        Controller kind (``dsc``, ``bc``, ``adaptive``).
    error : float
        Bound E of each nominal parameter's relative error, in [0, 1).
    samples : int
        M, the random nominal models (drawn as ``sea study --seed seed`` draws them).
    seed : int
        Seed of the draws and of the optimiser.
    max_error : float
        Stability threshold of the max tracking error (rad).
    torque_limit : float or None
        Bound of the max |torque| (N m); None: none.
    max_variation : float
        Bound of each joint's torque total variation over the run (N m).
    max_radius : float
        Candidates whose sampled-loop spectral radius reaches this are rejected.
    duration : float or None
        Run length (s); None: the configuration's.
    targets : tuple of (float, tuple of float)
        Single runs the candidate must pass as well: ``(E_T, bounds)``, the run with every
        nominal parameter scaled by ``1 + E_T`` (``sea sim --case param-error``) with each
        joint's max |e| below its bound (rad; one bound: every joint). Empty: none.
    """

    config: dict
    controller: str
    error: float
    samples: int
    seed: int
    max_error: float = DEFAULT_MAX_ERROR_RAD
    torque_limit: float | None = None
    max_variation: float = DEFAULT_MAX_VARIATION_NM
    max_radius: float = DEFAULT_MAX_RADIUS
    duration: float | None = None
    targets: tuple[tuple[float, tuple[float, ...]], ...] = ()

    def settings(self) -> dict:
        """The settings a stored study must share to take more trials (JSON-able).

        Every field but the configuration, which enters as ``experiment``: a digest of its
        plant, reference and the controller's nominal model and node settings (not of the
        gains, which are only the search's first trial).
        """
        d = {k: v for k, v in asdict(self).items() if k != "config"}
        if not self.targets:  # the settings of a study stored before targets existed
            del d["targets"]
        section = self.config[NODE_NAMES[self.controller]]
        tuned = set(base_gains(self))
        parts = {
            "plant_node": self.config["plant_node"],
            "trajectory_node": self.config["trajectory_node"],
            "controller": {k: v for k, v in section.items() if k not in tuned},
        }
        text = json.dumps(parts, sort_keys=True, default=str)
        return {**d, "experiment": hashlib.sha256(text.encode()).hexdigest()[:16]}


def config_torque_limit(config: dict, kind: str) -> float | None:
    """The torque limit of the configuration: the controller's, else the plant's (N m)."""
    for section in (NODE_NAMES[kind], "plant_node"):
        value = config.get(section, {}).get("torque_limit")
        if value is not None:
            return float(value)
    return None


def make_spec(config: dict, controller: str, error: float, samples: int, seed: int, **kw):
    """A validated :class:`TuneSpec` (ParameterError for a bad value or configuration).

    ``torque_limit`` defaults to :func:`config_torque_limit`; the other keywords are the
    :class:`TuneSpec` fields.
    """
    if controller not in NODE_NAMES:
        raise ParameterError("controller", controller, f"one of {sorted(NODE_NAMES)}")
    error = check_scalar("error", error, 0.0, 1.0, hi_open=True)
    for name, value in (("samples", samples), ("seed", seed)):
        if isinstance(value, bool) or int(value) != value or (name == "samples" and value < 1):
            raise ParameterError(name, value, "an integer >= 1" if name == "samples" else "int")
    if "torque_limit" not in kw or kw["torque_limit"] is None:
        kw["torque_limit"] = config_torque_limit(config, controller)
    spec = TuneSpec(config, controller, error, int(samples), int(seed), **kw)
    check_scalar("max_error", spec.max_error, 0.0, None, lo_open=True)
    check_scalar("max_variation", spec.max_variation, 0.0, None, lo_open=True)
    check_scalar("max_radius", spec.max_radius, 0.0, None, lo_open=True)
    if spec.torque_limit is not None:
        check_scalar("torque_limit", spec.torque_limit, 0.0, None, lo_open=True)
    exp = build_experiment(config, controller, None, spec.duration)  # the config builds a run
    for error_t, bounds in spec.targets:
        check_scalar("target", error_t, -1.0, 1.0, lo_open=True, hi_open=True)
        if len(bounds) not in (1, exp.plant.n):
            raise ParameterError("target", list(bounds), f"1 or {exp.plant.n} bounds (rad)")
        for bound in bounds:
            check_scalar("target", bound, 0.0, None, lo_open=True)
    return spec


def target_errors(exp, spec: TuneSpec, nominal: list) -> tuple:
    """Per-model max |e| (rad, (M,)) of ``nominal`` and per-joint ones of the targets' runs.

    One batch: the M random models, then one model per target (every parameter scaled by
    ``1 + E_T``); returns the M maxima, the max |torque| and variation of all of them
    (M + T), and the targets' per-joint errors, shape (T, N).
    """
    true = physics_params(spec.config["plant_node"])
    models = nominal + [true.scaled(e) for e, _ in spec.targets]
    err, torque, variation = run_members(exp, spec.controller, models, joints=True)
    return err[: len(nominal)].max(axis=1), torque, variation, err[len(nominal) :]


def parse_target(text: str) -> tuple[float, tuple[float, ...]]:
    """``"E:B"`` or ``"E:B1,B2,..."`` (``--target``) as ``(E, (B, ...))``; ParameterError else."""
    try:
        error, bounds = text.split(":")
        return float(error), tuple(float(b) for b in bounds.split(","))
    except ValueError:
        raise ParameterError("target", text, "E:B or E:B1,B2,... (numbers)") from None


def base_gains(spec: TuneSpec) -> dict:
    """The configuration's gains of the tuned controller (every key of its section's law)."""
    return split_controller_params(spec.config[NODE_NAMES[spec.controller]])[1]


def _check_models(spec: TuneSpec) -> list:
    """Nominal models of the sampled-loop check: exact, and scaled by 1 + E and 1 - E."""
    true = physics_params(spec.config["plant_node"])
    errors = [0.0] + ([spec.error, -spec.error] if spec.error > 0 else [])
    return [true.scaled(e) for e in errors]


def check_poses(exp) -> list[np.ndarray]:
    """Poses of the sampled-loop check: the start, middle and goal of ``exp``'s reference (rad)."""
    start, goal = exp.profile.sample(0.0)[0], exp.profile.sample(exp.profile.t_end)[0]
    return [start, (start + goal) / 2.0, goal]


def loop_radius(spec: TuneSpec, exp, gains: dict) -> float:
    """Largest spectral radius of the sampled loop over :func:`check_poses` and models.

    ``exp`` is the configuration's experiment. Stops at the first radius that reaches
    ``spec.max_radius``. The adaptive controller is checked through its DSC-BC chain: its
    estimates start at the nominal model, where its loop is DSC-BC's.
    """
    kind = "bc" if spec.controller == "bc" else "dsc"
    chain = {k: v for k, v in gains.items() if k in DscGains.__dataclass_fields__}
    worst = 0.0
    for nominal in _check_models(spec):
        controller = make_controller(kind, nominal, gains if kind == "bc" else chain, exp.dt)
        for pose in check_poses(exp):
            worst = max(worst, spectral_radius(exp.plant, controller, pose, exp.dt, exp.substeps))
            if not worst < spec.max_radius:
                return worst
    return worst


def evaluate(spec: TuneSpec, params: dict) -> dict:
    """The figures and objective of one candidate: one Dask task.

    Parameters
    ----------
    spec : TuneSpec
        The experiment, Monte Carlo and constraints.
    params : dict
        The candidate's searched gains (the configuration's others stay).

    Returns
    -------
    dict
        ``objective`` (:data:`OBJECTIVE`), ``spectral_radius``, ``rejected``, ``feasible``,
        ``stable`` and ``passing`` (counts of the M models: stable, meeting every
        constraint), ``samples``, ``median_error_rad``, ``mean_error_rad``,
        ``worst_error_rad``, ``max_torque_Nm``, ``max_variation_Nm`` (over the models, inf
        if one diverged; None when rejected), ``targets_met`` (how many of ``spec.targets``)
        and ``target_errors_rad`` (their runs' max |e| per joint, (T, N); None when
        rejected), ``worker`` (address of the worker that ran it) and ``seconds`` (its wall
        time).
    """
    start = time.perf_counter()
    gains = {**base_gains(spec), **params}
    out = {"worker": worker_address(), "samples": spec.samples}
    exp = build_experiment(spec.config, spec.controller, None, spec.duration)
    rho = loop_radius(spec, exp, gains)
    out["spectral_radius"] = rho
    if not rho < spec.max_radius:
        out.update(
            rejected=True,
            feasible=False,
            objective=REJECTED + min(rho, RADIUS_CAP),
            stable=None,
            passing=0,
            targets_met=0,
            target_errors_rad=None,
            median_error_rad=None,
            mean_error_rad=None,
            worst_error_rad=None,
            max_torque_Nm=None,
            max_variation_Nm=None,
        )
    else:
        exp.controller = make_controller(spec.controller, exp.nominal, gains, exp.dt)
        rng = np.random.default_rng(spec.seed)
        true = physics_params(spec.config["plant_node"])
        nominal = [perturbed_params(true, spec.error, rng)[0] for _ in range(spec.samples)]
        err, torque, variation, at_targets = target_errors(exp, spec, nominal)
        torque, variation = torque[: spec.samples], variation[: spec.samples]
        stable = np.isfinite(torque) & (err < spec.max_error)
        ok = stable & (variation <= spec.max_variation)
        if spec.torque_limit is not None:
            ok &= torque <= spec.torque_limit
        met = [
            bool((e < np.asarray(b)).all())
            for e, (_, b) in zip(at_targets, spec.targets, strict=True)
        ]
        feasible = bool(ok.all()) and all(met)
        failing = float((~ok).mean())
        if spec.targets:
            failing = (failing + met.count(False) / len(met)) / 2.0
        out.update(
            rejected=False,
            feasible=feasible,
            objective=float(err.mean()) if feasible else FAILED + failing,
            targets_met=sum(met),
            target_errors_rad=at_targets.tolist(),
            stable=int(stable.sum()),
            passing=int(ok.sum()),
            median_error_rad=float(np.median(err)),
            mean_error_rad=float(err.mean()),
            worst_error_rad=float(err.max()),
            max_torque_Nm=float(torque.max()),
            max_variation_Nm=float(variation.max()),
        )
    out["seconds"] = time.perf_counter() - start
    return out


def distributions(space: dict[str, Gain]) -> dict:
    """Optuna's float distributions of a :func:`search_space` (log-uniform where marked)."""
    import optuna

    return {
        n: optuna.distributions.FloatDistribution(g.low, g.high, log=g.log)
        for n, g in space.items()
    }


def _sampler(kind: str, seed: int):
    import optuna

    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, constant_liar=True)
    if kind == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    raise ParameterError("sampler", kind, f"one of {list(SAMPLERS)}")


def _clipped(gains: dict, space: dict[str, Gain]) -> dict:
    """The scalar gains of ``gains`` that ``space`` searches, clipped into their ranges."""
    out = {}
    for name, g in space.items():
        value = gains.get(name)
        if value is not None and np.isscalar(value):
            out[name] = float(min(max(float(value), g.low), g.high))
    return out


def check_run_options(trials: int, batch: int, sampler: str) -> None:
    """Raise ParameterError unless ``trials``, ``batch`` >= 1 and ``sampler`` is known."""
    for name, value in (("trials", trials), ("batch", batch)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ParameterError(name, value, "an integer >= 1")
    _sampler(sampler, 0)


def study_name(spec: TuneSpec) -> str:
    """Name of the stored Optuna study of a tune (one per controller kind)."""
    return f"sea-tune-{spec.controller}"


def open_study(spec: TuneSpec, storage: str):
    """The stored study of ``spec`` (created, or loaded when its settings are the same).

    A new study's first trial is the configuration's own gains; trials left running by an
    interrupted tune are failed and asked again (enqueued with their parameters).
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(
            storage=storage, study_name=study_name(spec), direction="minimize", load_if_exists=True
        )
    except (ValueError, ImportError) as exc:
        raise ParameterError("storage", storage, f"an Optuna storage URL ({exc})") from None
    except Exception as exc:  # sqlalchemy errors: a path that cannot be opened
        raise ParameterError(
            "storage", storage, f"a storage that opens ({type(exc).__name__})"
        ) from None
    settings = json.loads(json.dumps(spec.settings()))
    stored = study.user_attrs.get("settings")
    if stored is None:
        study.set_user_attr("settings", settings)
    elif stored != settings:
        diff = sorted(k for k in settings if stored.get(k) != settings[k])
        raise ParameterError(
            "storage", storage, f"a study of the same settings (it differs in {', '.join(diff)})"
        )
    if not study.trials:
        study.enqueue_trial(_clipped(base_gains(spec), search_space(spec.controller, _dt(spec))))
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(trial.params)
    return study


def _dt(spec: TuneSpec) -> float:
    return split_controller_params(spec.config[NODE_NAMES[spec.controller]])[2]


def run_tune(
    spec: TuneSpec,
    trials: int,
    client,
    storage: str,
    *,
    sampler: str = "tpe",
    batch: int = DEFAULT_BATCH,
    progress: Callable[[int], object] | None = None,
) -> dict:
    """Add ``trials`` evaluated trials to the stored study of ``spec``; returns the summary.

    Parameters
    ----------
    spec : TuneSpec
        From :func:`make_spec`.
    trials : int
        Trials this run adds (>= 1).
    client : distributed.Client
        Where the evaluations run (:func:`~sea_bringup_scripts.cluster.dask_client`).
    storage : str
        Optuna storage URL (e.g. ``sqlite:///tune.db``).
    sampler : str
        ``tpe`` or ``cmaes``; reseeded per batch with ``seed + trials stored``.
    batch : int
        Candidates asked before the results are told (>= 1).
    progress : callable, optional
        Called with 1 per finished evaluation (e.g. ``tqdm(...).update``).

    Returns
    -------
    dict
        ``settings``, ``objective`` (:data:`OBJECTIVE`), ``best`` (trial number, gains,
        figures), ``evaluations`` (this run), ``trials_stored``, ``workers`` (the address that
        ran each evaluation of this run, in trial order) and ``trials`` (every stored trial:
        number, params, figures).
    """
    from distributed import as_completed

    check_run_options(trials, batch, sampler)
    study = open_study(spec, storage)
    space = distributions(search_space(spec.controller, _dt(spec)))
    workers, done = [], 0
    while done < trials:
        study.sampler = _sampler(sampler, spec.seed + len(study.trials))
        asked = [study.ask(space) for _ in range(min(batch, trials - done))]
        futures = [client.submit(evaluate, spec, t.params, pure=False) for t in asked]
        for _ in as_completed(futures):
            if progress is not None:
                progress(1)
        for trial, future in zip(asked, futures, strict=True):
            figures = future.result()
            trial.set_user_attr("figures", _json_safe(figures))
            study.tell(trial, figures["objective"])
            workers.append(figures["worker"])
        done += len(asked)
    return summary(study, spec, evaluations=done, workers=workers)


def _json_safe(v):
    """inf/NaN as None (JSON has neither), recursively."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


def summary(study, spec: TuneSpec, evaluations: int, workers: list[str]) -> dict:
    """Settings, the best trial and every stored trial of ``study`` (JSON-able)."""
    import optuna

    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    best = min(complete, key=lambda t: (t.value, t.number))
    return {
        "settings": _json_safe(spec.settings()),
        "objective": OBJECTIVE,
        "best": {
            "trial": best.number,
            "objective": best.value,
            "gains": {**base_gains(spec), **best.params},
            "figures": best.user_attrs.get("figures"),
        },
        "evaluations": evaluations,
        "trials_stored": len(complete),
        "workers": workers,
        "trials": [
            {"number": t.number, "params": t.params, "figures": t.user_attrs.get("figures")}
            for t in complete
        ],
    }


def figures_text(result: dict) -> str:
    """The best trial's figures in one line."""
    f, s = result["best"]["figures"], result["settings"]
    if f["rejected"]:
        rho = f["spectral_radius"]
        return f"trial {result['best']['trial']}: rejected (spectral radius {rho:.5f})"

    def num(v, fmt):
        return "inf" if v is None else format(v, fmt)

    return (
        f"trial {result['best']['trial']}: J = {result['best']['objective']:.6g}, "
        f"stable {f['stable']}/{f['samples']} at +-{s['error']:.0%}, "
        f"mean max|e| {num(f['mean_error_rad'], '.3g')} rad, "
        f"worst {num(f['worst_error_rad'], '.3g')} rad, "
        f"max|u| {num(f['max_torque_Nm'], '.4g')} N m, "
        f"max TV(u) {num(f['max_variation_Nm'], '.4g')} N m, "
        f"spectral radius {f['spectral_radius']:.5f}"
    )


def write_config(config_path: Path, result: dict, out: Path) -> Path:
    """The configuration file with the best gains in the controller's section, and a comment.

    Parameters
    ----------
    config_path : Path
        The tuned configuration (a ROS 2 parameter file).
    result : dict
        From :func:`run_tune`.
    out : Path
        Where to write; parents are created.
    """
    tree = yaml.safe_load(Path(config_path).read_text(encoding="utf-8"))
    s = result["settings"]
    section = tree[NODE_NAMES[s["controller"]]]["ros__parameters"]
    for name, value in result["best"]["gains"].items():
        section[name] = (
            float(value)
            if isinstance(value, float | int) and not isinstance(value, bool)
            else value
        )
    comment = [
        f"Tuned by `sea tune` from {config_path}: controller {s['controller']}, "
        f"{s['samples']} models with each parameter off by U(+-{s['error']:.0%}), "
        f"seed {s['seed']}.",
        f"Objective: {OBJECTIVE}",
        f"Reached ({result['trials_stored']} trials): {figures_text(result)}.",
    ]
    lines = [f"# {line}" for text in comment for line in _wrap(text)]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    body = yaml.safe_dump(tree, sort_keys=False, default_flow_style=None, width=100)
    out.write_text("\n".join(lines) + "\n" + body, encoding="utf-8")
    return out


def _wrap(text: str, width: int = 96) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (both minimised)."""
    front = []
    for i, (a, b) in enumerate(points):
        dominated = any(
            (c <= a and d <= b) and (c < a or d < b) for j, (c, d) in enumerate(points) if j != i
        )
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: points[i])


def plot_trials(result: dict, path: str | Path) -> Path:
    """The trials: error against robustness, the Pareto front marked (PNG).

    Each simulated trial is a point: the median over the M models of the max tracking error
    (x, log) against the fraction of the models that meet every constraint (y: stable,
    torque, variation). Feasible trials (all of them) in colour, the others grey; trials
    rejected by the sampled-loop check (no simulation) are counted in the legend. The
    Pareto front: no other trial has both a lower error and a larger fraction.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5))
    rows = [t["figures"] for t in result["trials"] if t["figures"]]
    simulated = [f for f in rows if not f["rejected"] and f.get("median_error_rad") is not None]
    points = [(f["median_error_rad"], f["passing"] / f["samples"]) for f in simulated]
    for feasible, colour, label in (
        (False, "0.6", "a constraint failed"),
        (True, "tab:blue", "feasible"),
    ):
        group = [p for p, f in zip(points, simulated, strict=True) if f["feasible"] == feasible]
        if group:
            ax.scatter(*zip(*group, strict=True), s=14, c=colour, label=f"{label} ({len(group)})")
    if points:
        front = [points[i] for i in pareto_front([(x, -y) for x, y in points])]
        ax.plot(*zip(*front, strict=True), "o-", c="tab:red", mfc="none", label="Pareto front")
        ax.set_xscale("log")
        best = result["best"]["figures"]
        if best.get("median_error_rad") is not None:
            ax.plot(
                best["median_error_rad"],
                best["passing"] / best["samples"],
                "*",
                ms=16,
                c="gold",
                mec="k",
                label=f"best J (trial {result['best']['trial']})",
            )
    ax.plot([], [], " ", label=f"rejected by the sampled-loop check ({len(rows) - len(simulated)})")
    ax.set_xlabel("median over the models of max |e| (rad)")
    ax.set_ylabel("fraction of the models meeting every constraint")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    s = result["settings"]
    ax.set_title(
        f"sea tune {s['controller']}: {len(rows)} trials, {s['samples']} models at "
        f"+-{s['error']:.0%}, seed {s['seed']}"
    )
    return save_figure(fig, path)
