"""Plants behind the virtual board, registered by name (see base.register_plant)."""

from sim_target.plants.base import Plant, PlantOutputs, plant_class, plant_names, register_plant

__all__ = ["Plant", "PlantOutputs", "plant_class", "plant_names", "register_plant"]
from sim_target.plants import hydraulic as _hydraulic  # noqa: F401
from sim_target.plants import table1 as _table1  # noqa: F401
