"""SEA controllers: backstepping (BC) and DSC-BC (numpy only; the nodes live in controller_node)."""

from collections.abc import Sequence

from sea_controller.backstepping import (
    BacksteppingController,
    BacksteppingGains,
    DscController,
    DscGains,
)
from sea_plant import SeaModel, SeaParams
from sea_plant.validation import ParameterError

CONTROLLERS = {"bc": (BacksteppingController, BacksteppingGains), "dsc": (DscController, DscGains)}


def make_controller(
    kind: str, nominal: SeaParams | Sequence[SeaParams], gains: dict, dt: float = 1e-3
):
    """A controller of ``kind`` ("bc" or "dsc") on the nominal model ``nominal``.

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
    return cls(model, g, dt) if kind == "dsc" else cls(model, g)


__all__ = [
    "CONTROLLERS",
    "BacksteppingController",
    "BacksteppingGains",
    "DscController",
    "DscGains",
    "make_controller",
]
