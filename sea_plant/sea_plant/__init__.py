"""SEA arm model: parameters, dynamics and integrator (numpy only; the node lives in plant_node)."""

from sea_plant.integrator import ZohIntegrator, rk4_step
from sea_plant.model import SeaModel
from sea_plant.params import SEA_PARAM_SPECS, SeaParams
from sea_plant.validation import ParameterError

__all__ = [
    "SEA_PARAM_SPECS",
    "ParameterError",
    "SeaModel",
    "SeaParams",
    "ZohIntegrator",
    "rk4_step",
]
