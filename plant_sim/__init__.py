"""The simulated drive behind the CAN bus: physics (``Plant``) and its CAN node.

``Plant.from_toml("configs/plant/flying_saw.toml")`` gives the default drive of the paper's
tube-mill flying saw; ``kind = "linear"`` TOML files give exactly W(s) = 1 / sum a_i s^i.
"""

from plant_sim.config import HydraulicConfig, LinearConfig, PlantConfig, load_config
from plant_sim.plant import Plant, Saturation
from ramprig_configs.tomlconfig import ConfigError

__all__ = [
    "ConfigError",
    "HydraulicConfig",
    "LinearConfig",
    "Plant",
    "PlantConfig",
    "Saturation",
    "load_config",
]
