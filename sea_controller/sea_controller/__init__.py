"""SEA controllers: BC, DSC-BC and adaptive DSC-BC (numpy only; nodes in controller_node)."""

from collections.abc import Sequence

from sea_controller.adaptive import AdaptiveDscController, AdaptiveDscGains
from sea_controller.backstepping import (
    BacksteppingController,
    BacksteppingGains,
    DscController,
    DscGains,
)
from sea_plant import SeaModel, SeaParams
from sea_plant.node_params import DEFAULT_SAMPLE_PERIOD_S
from sea_plant.validation import ParameterError

#: Controller kinds: (class, gains class).
CONTROLLERS = {
    "bc": (BacksteppingController, BacksteppingGains),
    "dsc": (DscController, DscGains),
    "adaptive": (AdaptiveDscController, AdaptiveDscGains),
}
#: Node name of each controller kind (``ros2 run sea_controller <name>``): the one table of
#: them, read by the nodes, ``sea run``, the launch file and the analysis.
NODE_NAMES = {"dsc": "dsc_node", "bc": "bc_node", "adaptive": "adaptive_dsc_node"}


def make_controller(
    kind: str,
    nominal: SeaParams | Sequence[SeaParams],
    gains: dict,
    dt: float = DEFAULT_SAMPLE_PERIOD_S,
):
    """A controller of ``kind`` ("bc", "dsc" or "adaptive") on the nominal model ``nominal``.

    A sequence of M nominal parameter sets makes one controller over a batch of M arms
    (states (M, 4N) in, torques (M, N) out), e.g. for Monte Carlo studies.

    ``gains`` maps gain names to values (unknown names raise ``ParameterError``); ``dt`` is
    the control period (s).
    """
    if kind not in CONTROLLERS:
        raise ParameterError("controller", kind, f"one of {sorted(CONTROLLERS)}")
    cls, gains_cls = CONTROLLERS[kind]
    model = SeaModel(nominal)
    g = gains_cls.from_dict(gains)
    return cls(model, g) if kind == "bc" else cls(model, g, dt)


__all__ = [
    "CONTROLLERS",
    "AdaptiveDscController",
    "AdaptiveDscGains",
    "BacksteppingController",
    "BacksteppingGains",
    "DscController",
    "DscGains",
    "NODE_NAMES",
    "make_controller",
]
