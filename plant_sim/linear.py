"""``kind = "linear"``: exactly the paper's W(s) = 1 / (a_n s^n + ... + a_0).

Each interval is stepped exactly for a setpoint linear over it (first-order hold), from
``expm`` of the augmented companion matrix, cached per interval length: an end-to-end test
against the paper's Table 2 then measures the rig and ``ident``, not an integrator.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from plant_sim.config import LinearConfig
from plant_sim.plant import Plant

if TYPE_CHECKING:
    import control  # python-control (and matplotlib under it): for linearize only


class LinearPlant(Plant):
    config: LinearConfig

    def __init__(self, config: LinearConfig) -> None:
        super().__init__(config)
        a = np.asarray(config.a, dtype=float)
        n = a.size - 1
        self._n = n
        self._A = np.zeros((n, n))
        self._A[:-1, 1:] = np.eye(n - 1)
        self._A[-1, :] = -a[:-1] / a[-1]
        self._B = np.zeros(n)
        self._B[-1] = 1.0 / a[-1]
        self._steps: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    def _reset_state(self) -> None:
        self.state = np.zeros(self._n)

    @property
    def velocity_m_s(self) -> float:
        return float(self.state[0])

    def _discrete(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        step = self._steps.get(h)
        if step is None:
            n = self._n
            F = np.zeros((n + 2, n + 2))
            F[:n, :n] = self._A * h
            F[:n, n] = self._B * h
            F[n, n + 1] = 1.0
            from scipy.linalg import expm  # only this plant's: not the drive process's start

            M = expm(F)
            step = (M[:n, :n], M[:n, n], M[:n, n + 1])
            if len(self._steps) < 64:
                self._steps[h] = step
        return step

    def advance(
        self, setpoint_start_m_s: float, setpoint_end_m_s: float, duration_s: float
    ) -> None:
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        phi, g_hold, g_ramp = self._discrete(duration_s)
        self.state = (
            phi @ self.state
            + g_hold * setpoint_start_m_s
            + g_ramp * (setpoint_end_m_s - setpoint_start_m_s)
        )
        self.time_s += duration_s
        self._tacho.record(self.time_s, self.velocity_m_s)

    def linearize(self, velocity_m_s: float = 0.0) -> control.TransferFunction:
        import control

        return control.tf([1.0], list(self.config.a[::-1]))
