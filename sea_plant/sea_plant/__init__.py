"""SEA arm model: parameters, dynamics and integrator (numpy only; the node lives in plant_node)."""

from sea_plant.integrator import ZohIntegrator, rk4_step
from sea_plant.model import SeaModel
from sea_plant.params import PHYSICS_DECLS, SeaParams
from sea_plant.validation import ParameterError

__all__ = [
    "PHYSICS_DECLS",
    "ParameterError",
    "SeaModel",
    "SeaParams",
    "ZohIntegrator",
    "rk4_step",
]
