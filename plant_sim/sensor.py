"""Tacho and ADC: what the drive measures of the velocity, delayed, noisy and quantised."""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np

from plant_sim.config import Sensor


class Tacho:
    """Keeps the velocity history the transport delay needs; reads like the drive's ADC."""

    def __init__(self, config: Sensor, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._history: deque[tuple[float, float]] = deque()
        self._lsb_v = 2 * config.adc_range_v / 2**config.adc_bits if config.adc_bits > 0 else 0.0

    def reset(self, t_s: float, velocity_m_s: float, rng: np.random.Generator) -> None:
        self._history.clear()
        self._history.append((t_s, velocity_m_s))
        self._rng = rng

    def record(self, t_s: float, velocity_m_s: float) -> None:
        """One point of the true velocity; call at every integration step."""
        self._history.append((t_s, velocity_m_s))
        horizon = t_s - self.config.delay_s
        while len(self._history) > 2 and self._history[1][0] <= horizon:
            self._history.popleft()

    def delayed_velocity_m_s(self, t_s: float) -> float:
        """The true velocity at t - delay, linear between recorded points."""
        target = t_s - self.config.delay_s
        points = self._history
        if target <= points[0][0]:
            return points[0][1]
        for (t0, v0), (t1, v1) in itertools.pairwise(points):
            if target <= t1:
                return v0 + (v1 - v0) * (target - t0) / (t1 - t0)
        return points[-1][1]

    def read_m_s(self, t_s: float) -> float:
        """The measured velocity at ``t_s``: tacho voltage with ripple and noise, clipped and
        quantised by the ADC, scaled back to m/s."""
        cfg = self.config
        v = self.delayed_velocity_m_s(t_s)
        volts = cfg.volts_per_m_s * v
        if cfg.ripple_v_per_m_s > 0:
            volts += cfg.ripple_v_per_m_s * abs(v) * math.sin(2 * math.pi * cfg.ripple_hz * t_s)
        if cfg.noise_v > 0:
            volts += cfg.noise_v * float(self._rng.standard_normal())
        volts = min(max(volts, -cfg.adc_range_v), cfg.adc_range_v)
        if self._lsb_v > 0:
            volts = round(volts / self._lsb_v) * self._lsb_v
        return volts / cfg.volts_per_m_s
