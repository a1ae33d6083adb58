"""The simulated drive behind the CAN bus: physics (``Plant``) and its CAN node.

``Plant.from_toml("configs/plant/flying_saw.toml")`` gives the default drive of the paper's
tube-mill flying saw; ``kind = "linear"`` TOML files give exactly W(s) = 1 / sum a_i s^i.
"""

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "ConfigError": "ramprig_configs.tomlconfig",
    "HydraulicConfig": "plant_sim.config",
    "LinearConfig": "plant_sim.config",
    "Plant": "plant_sim.plant",
    "PlantConfig": "plant_sim.config",
    "Saturation": "plant_sim.plant",
    "load_config": "plant_sim.config",
}
"""Imported on first use (PEP 562): ``rig sim --help`` needs the command line, not numpy."""


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'plant_sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


if TYPE_CHECKING:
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
