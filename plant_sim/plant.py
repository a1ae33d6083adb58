"""One contract for every simulated drive: advance by an interval, read the sensor.

The CAN node calls ``advance`` once per cycle and ``measure`` for the feedback frame;
``simulate`` runs the same steps over a whole setpoint sequence, for tests and benchmarks.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from plant_sim.config import HydraulicConfig, LinearConfig, PlantConfig, Sensor, load_config
from plant_sim.sensor import Tacho
from ramprig_configs.tomlconfig import ConfigError

if TYPE_CHECKING:
    import control  # python-control (and matplotlib under it): for linearize only


@dataclass
class Saturation:
    """Which limits acted during the last ``advance``: what the drive's status flag reports."""

    spool: bool = False
    slew: bool = False
    stroke: bool = False
    relief: bool = False
    end_stop: bool = False

    @property
    def any(self) -> bool:
        return self.spool or self.slew or self.stroke or self.relief or self.end_stop


class Plant(ABC):
    """A simulated drive from setpoint [m/s] to velocity [m/s]."""

    config: PlantConfig

    def __init__(self, config: PlantConfig) -> None:
        self.config = config
        self.time_s = 0.0
        self.run = 0
        self.saturation = Saturation()
        self._tacho = Tacho(config.sensor, np.random.default_rng(config.seed))

    @staticmethod
    def from_toml(path: str | Path) -> Plant:
        try:
            return Plant.from_config(load_config(path))
        except ConfigError as exc:
            text = str(exc)
            raise ConfigError(text if text.startswith(str(path)) else f"{path}: {text}") from None

    @staticmethod
    def from_config(config: PlantConfig) -> Plant:
        from plant_sim.hydraulic import HydraulicPlant
        from plant_sim.linear import LinearPlant

        if isinstance(config, HydraulicConfig):
            return HydraulicPlant(config)
        if isinstance(config, LinearConfig):
            return LinearPlant(config)
        raise TypeError(f"not a plant config: {type(config).__name__}")

    def reset(self, run: int = 0, start_s: float = 0.0) -> None:
        """At rest at ``start_s``; ``run`` sets the oil temperature drift and the noise
        stream, so run k of a campaign is reproducible on its own."""
        self.run = run
        self.time_s = start_s
        self.saturation = Saturation()
        self._reset_state()
        rng = np.random.default_rng([self.config.seed, run])
        self._tacho.reset(start_s, self.velocity_m_s, rng)

    @property
    @abstractmethod
    def velocity_m_s(self) -> float:
        """The true carriage velocity now."""

    @abstractmethod
    def _reset_state(self) -> None: ...

    @abstractmethod
    def advance(self, setpoint_start_m_s: float, setpoint_end_m_s: float, duration_s: float):
        """Integrate over ``duration_s`` with the setpoint linear from start to end value
        (equal values: a held setpoint, as the node applies a command)."""

    @abstractmethod
    def linearize(self, velocity_m_s: float = 0.0) -> control.TransferFunction:
        """Small-signal transfer function from setpoint [m/s] to the true velocity [m/s]
        about a steady velocity. The sensor's transport delay is not in it: ``delay_s``."""

    @property
    def delay_s(self) -> float:
        return self.config.sensor.delay_s

    @property
    def sensor(self) -> Sensor:
        return self.config.sensor

    def measure(self) -> float:
        """The drive's measured velocity now [m/s]."""
        return self._tacho.read_m_s(self.time_s)

    def simulate(
        self,
        t_s: np.ndarray,
        setpoint_m_s: np.ndarray,
        *,
        hold: Literal["linear", "zero"] = "linear",
        run: int = 0,
    ) -> np.ndarray:
        """Measured velocity at ``t_s`` for the setpoint samples, from rest.

        ``hold="linear"`` takes the setpoint as linear between samples (a continuous command
        signal); ``"zero"`` holds each sample until the next, as the CAN node does.
        """
        t = np.asarray(t_s, dtype=float)
        u = np.asarray(setpoint_m_s, dtype=float)
        if t.ndim != 1 or t.shape != u.shape or t.size < 2:
            raise ValueError("t_s and setpoint_m_s must be 1-D arrays of equal length >= 2")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u))):
            raise ValueError("t_s and setpoint_m_s must be finite")
        steps = np.diff(t)
        if np.any(steps <= 0):
            raise ValueError("t_s must be strictly increasing")
        self.reset(run, float(t[0]))
        y = np.empty_like(u)
        y[0] = self.measure()
        for k in range(1, t.size):
            end = u[k] if hold == "linear" else u[k - 1]
            self.advance(float(u[k - 1]), float(end), float(steps[k - 1]))
            y[k] = self.measure()
        return y
