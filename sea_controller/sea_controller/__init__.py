"""SEA controllers: BC, DSC-BC and adaptive DSC-BC (numpy only; nodes in controller_node)."""

from collections.abc import Sequence

from sea_controller.adaptive import AdaptiveDscController, AdaptiveDscGains
from sea_controller.backstepping import (
    BacksteppingController,
    BacksteppingGains,
    DscController,
    DscGains,
)
from sea_controller.fast import FastBacksteppingController, FastDscController
from sea_plant import SeaModel, SeaParams
from sea_plant.validation import ParameterError

#: Controller kinds: (class, gains class). BC and DSC-BC are the compiled fast paths of
#: :mod:`sea_controller.fast` (same results); :data:`REFERENCE_CONTROLLERS` holds their clear
#: implementations, the documentation and test oracle.
CONTROLLERS = {
    "bc": (FastBacksteppingController, BacksteppingGains),
    "dsc": (FastDscController, DscGains),
    "adaptive": (AdaptiveDscController, AdaptiveDscGains),
}
REFERENCE_CONTROLLERS = {"bc": BacksteppingController, "dsc": DscController}
#: Node name of each controller kind (``ros2 run sea_controller <name>``): the one table of
#: them, read by the nodes, ``sea run``, the launch file and the analysis.
NODE_NAMES = {"dsc": "dsc_node", "bc": "bc_node", "adaptive": "adaptive_dsc_node"}


def make_controller(
    kind: str,
    nominal: SeaParams | Sequence[SeaParams],
    gains: dict,
    dt: float = 1e-3,
    *,
    fast: bool = True,
):
    """A controller of ``kind`` ("bc", "dsc" or "adaptive") on the nominal model ``nominal``.

    A sequence of M nominal parameter sets makes one controller over a batch of M arms
    (states (M, 4N) in, torques (M, N) out), e.g. for Monte Carlo studies.

    ``gains`` maps gain names to values (unknown names raise ``ParameterError``); ``dt`` is
    the control period (s). ``fast=False`` returns the reference implementation of BC or
    DSC-BC instead of the compiled one (:mod:`sea_controller.fast`, same results).
    """
    if kind not in CONTROLLERS:
        raise ParameterError("controller", kind, f"one of {sorted(CONTROLLERS)}")
    cls, gains_cls = CONTROLLERS[kind]
    if not fast:
        cls = REFERENCE_CONTROLLERS.get(kind, cls)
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
    "FastBacksteppingController",
    "FastDscController",
    "NODE_NAMES",
    "REFERENCE_CONTROLLERS",
    "make_controller",
]
