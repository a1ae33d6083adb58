"""The electrohydraulic drive: amplifier, servo valve, servo pump, cylinder, carriage.

States (SI): spool position x_v and its rate (share of full opening), swash-plate angle
(share of full stroke), piston position x [m] from mid-stroke, carriage velocity v [m/s],
chamber pressures p1, p2 [Pa]. Equations:

    valve     x_v'' = wv^2 (i - x_v) - 2 zv wv x_v',  i = setpoint / full-scale setpoint
    pump      s' = clip((x_v - s) / T_s, +-slew),     |s| <= stroke limit
    flow      Q = s D n
    chambers  p1' = beta / V1 (Q - A v - C (p1 - p2) - Ce (p1 - p0) - Qr1)
              p2' = beta / V2 (-Q + A v + C (p1 - p2) - Ce (p2 - p0) - Qr2)
              V1,2 = V_hose + A (L/2 +- x)
    load      m v' = A (p1 - p2) - b v - F_f(v) + F_stop(x, v),  x' = v

with Qr the relief (above the relief pressure) and make-up (below the make-up pressure)
valve flows, F_f the smoothed Coulomb/Stribeck friction, F_stop the end stops. Viscosity
scales C and b, temperature lowers beta (``config.Oil``). Near rest and mid-stroke the load
mode is m Vt/(4 beta) s^2 + (m C + b Vt/(4 beta)) s + A^2 + b C, Vt = V1 + V2.

Integration: Heun's method (2nd order) on equal substeps no longer than
``integration.step_s``; at the default 2.5 ms (two per 5 ms cycle) the valve's 314 rad/s
mode sits at |lambda h| = 0.79, inside the stability region (2), and
``bench/plant_speed.py`` shows halving the step changes the velocity by about 0.02% of the
setpoint.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from plant_sim.config import HydraulicConfig, Integration
from plant_sim.plant import Plant
from ramprig_configs.tomlconfig import ConfigError

if TYPE_CHECKING:
    import control  # python-control (and matplotlib under it): for linearize only

_STATES = ("spool", "spool_rate", "swash", "position_m", "velocity_m_s", "p1_pa", "p2_pa")
_JACOBIAN_STATES = (0, 1, 2, 4, 5, 6)
_JACOBIAN_SCALES = (1.0, 100.0, 1.0, 1.0, 1e6, 1e6)
MIN_STEP_S = next(f.metadata["min"] for f in dataclasses.fields(Integration) if f.name == "step_s")


class PlantDivergedError(RuntimeError):
    """The integration produced a non-finite state: a simulator failure, not a drive's."""


class HydraulicPlant(Plant):
    config: HydraulicConfig

    def __init__(self, config: HydraulicConfig) -> None:
        super().__init__(config)
        self.reset()
        self._check_integration()

    # -- parameters at the run's oil temperature ------------------------------------------

    def _reset_state(self) -> None:
        cfg = self.config
        oil, cyl, load, pump, valve = cfg.oil, cfg.cylinder, cfg.load, cfg.pump, cfg.valve
        self.temperature_c = oil.temperature_c + self.run * oil.drift_c_per_run
        dT = self.temperature_c - oil.reference_c
        viscosity_ratio = math.exp(-oil.viscosity_per_k * dT)
        self.bulk_modulus_pa = oil.bulk_modulus_pa * max(1.0 - oil.bulk_modulus_per_k * dT, 0.05)
        self.bleed_m3_s_pa = cyl.bleed_m3_s_pa / viscosity_ratio
        self.viscous_n_s_m = load.viscous_n_s_m * viscosity_ratio
        wv = 2 * math.pi * valve.natural_frequency_hz
        fx = cfg.effects
        self._k = (
            wv * wv,
            2 * valve.damping * wv,
            1.0 / pump.swash_time_constant_s,
            pump.slew_rate_limit_per_s if fx.slew_rate_limit else math.inf,
            pump.stroke_limit if fx.stroke_limit else math.inf,
            pump.displacement_m3_rev * pump.speed_rpm / 60.0,
            cyl.piston_area_m2,
            cyl.hose_volume_m3,
            cyl.stroke_m / 2,
            self.bulk_modulus_pa,
            self.bleed_m3_s_pa,
            cyl.external_leakage_m3_s_pa,
            cyl.preload_pressure_pa,
            cyl.makeup_pressure_pa if fx.relief else -math.inf,
            cyl.relief_pressure_pa if fx.relief else math.inf,
            cyl.valve_conductance_m3_s_pa,
            1.0 / load.mass_kg,
            self.viscous_n_s_m,
            load.coulomb_n if fx.friction else 0.0,
            (load.static_n - load.coulomb_n) if fx.friction else 0.0,
            1.0 / load.stribeck_velocity_m_s,
            1.0 / load.friction_smoothing_m_s,
            load.end_stop_stiffness_n_m if fx.end_stops else 0.0,
            load.end_stop_damping_n_s_m if fx.end_stops else 0.0,
            fx.volume_variation,
            cyl.initial_position_m,
        )
        self._derivatives = derivatives(self._k)
        self._input_scale = 1.0 / valve.full_scale_setpoint_m_s
        self._spool_limit = 1.0 if fx.spool_limit else math.inf
        p0 = cyl.preload_pressure_pa
        self.state = [0.0, 0.0, 0.0, cyl.initial_position_m, 0.0, p0, p0]

    @property
    def velocity_m_s(self) -> float:
        return self.state[4]

    @property
    def position_m(self) -> float:
        return self.state[3]

    def state_dict(self) -> dict[str, float]:
        return dict(zip(_STATES, self.state, strict=True))

    # -- the equations ------------------------------------------------------------------

    def _rhs(self, s: list[float] | tuple[float, ...], i: float) -> tuple[float, ...]:
        return self._derivatives(*s, i)

    def advance(
        self, setpoint_start_m_s: float, setpoint_end_m_s: float, duration_s: float
    ) -> None:
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        n = max(1, math.ceil(duration_s / self.config.integration.step_s - 1e-9))
        h = duration_s / n
        scale = self._input_scale
        # Python floats: a numpy scalar set-point would make every operation below (and the
        # state it leaves) numpy's, at half the speed.
        start, end = float(setpoint_start_m_s), float(setpoint_end_m_s)
        i_start = start * scale
        di = (end - start) * scale / n
        limit = self._spool_limit
        slew, stroke, half, prelief = self._k[3], self._k[4], self._k[8], self._k[14]
        inv_ts = self._k[2]
        sat = self.saturation
        sat.spool = sat.slew = sat.stroke = sat.relief = sat.end_stop = False
        s = self.state
        rhs = self._derivatives
        tacho = self._tacho
        t = self.time_s
        hh = 0.5 * h
        for k in range(n):
            i0 = i_start + k * di
            a0, a1, a2, a3, a4, a5, a6 = s
            d0, d1, d2, d3, d4, d5, d6 = rhs(a0, a1, a2, a3, a4, a5, a6, i0)
            e0, e1, e2, e3, e4, e5, e6 = rhs(
                a0 + h * d0, a1 + h * d1, a2 + h * d2, a3 + h * d3,
                a4 + h * d4, a5 + h * d5, a6 + h * d6, i0 + di,
            )  # fmt: skip
            s = [
                a0 + hh * (d0 + e0), a1 + hh * (d1 + e1), a2 + hh * (d2 + e2),
                a3 + hh * (d3 + e3), a4 + hh * (d4 + e4), a5 + hh * (d5 + e5),
                a6 + hh * (d6 + e6),
            ]  # fmt: skip
            if s[0] > limit or s[0] < -limit:
                s[0] = math.copysign(limit, s[0])
                s[1] = 0.0
                sat.spool = True
            if s[2] > stroke or s[2] < -stroke:
                s[2] = math.copysign(stroke, s[2])
                sat.stroke = True
            if abs(s[0] - s[2]) * inv_ts > slew:
                sat.slew = True
            if s[5] > prelief or s[6] > prelief:
                sat.relief = True
            if s[3] > half or s[3] < -half:
                sat.end_stop = True
            t += h
            tacho.record(t, s[4])
        if not all(map(math.isfinite, s)):
            raise PlantDivergedError(
                f"the simulation diverged at t = {t:.4g} s (a state is not finite); "
                f"integration.step_s = {self.config.integration.step_s:g} s is too long here"
            )
        self.state = s
        self.time_s = t

    # -- small-signal model -------------------------------------------------------------

    def _steady_state(self, velocity_m_s: float) -> tuple[list[float], float]:
        """States and setpoint that hold ``velocity_m_s`` with the piston where it starts."""
        s0 = list(self.state)
        if velocity_m_s == 0:
            return s0, 0.0

        def residual(z: np.ndarray) -> np.ndarray:
            u, sw, p1, p2 = z
            s = [u * self._input_scale, 0.0, sw, s0[3], velocity_m_s, p1, p2]
            d = self._rhs(s, u * self._input_scale)
            return np.array([d[2], d[4] * 1e3, d[5] * 1e-6, d[6] * 1e-6])

        qmax, area = self._k[5], self._k[6]
        guess = [velocity_m_s, velocity_m_s * area / qmax, s0[5], s0[6]]
        from scipy import optimize  # for linearize only: a third of the drive's start-up

        sol = optimize.root(residual, guess, method="hybr")
        if not sol.success:
            raise ValueError(f"no steady state at {velocity_m_s} m/s: {sol.message}")
        u, sw, p1, p2 = sol.x
        return [u * self._input_scale, 0.0, sw, s0[3], velocity_m_s, p1, p2], float(u)

    def _jacobian(self, s_eq: list[float], i_eq: float) -> np.ndarray:
        """d(rhs)/d(state) by central differences, the piston's position left out (it only
        moves the chamber volumes, slowly): states spool, rate, swash, v, p1, p2."""
        A = np.zeros((len(_JACOBIAN_STATES), len(_JACOBIAN_STATES)))
        for col, (j, sc) in enumerate(zip(_JACOBIAN_STATES, _JACOBIAN_SCALES, strict=True)):
            d = 1e-6 * sc
            hi, lo = list(s_eq), list(s_eq)
            hi[j] += d
            lo[j] -= d
            fh, fl = self._rhs(hi, i_eq), self._rhs(lo, i_eq)
            A[:, col] = [(fh[r] - fl[r]) / (2 * d) for r in _JACOBIAN_STATES]
        return A

    def linearize(self, velocity_m_s: float = 0.0) -> control.TransferFunction:
        """Jacobian of the equations about the steady state, the piston's position frozen
        (it only moves the chamber volumes, slowly). Coulomb friction enters only by its
        Stribeck slope away from rest; at rest its smoothed sign is no small-signal effect."""
        import control

        s_eq, u_eq = self._steady_state(velocity_m_s)
        saved = self._k
        k = list(saved)
        k[18] = k[19] = 0.0  # friction's sign and level out; its slope is added below
        k[24] = False  # volumes at the frozen position
        k[25] = s_eq[3]
        self._k = tuple(k)
        try:
            A = self._jacobian(s_eq, u_eq * self._input_scale)
        finally:
            self._k = saved
        n = A.shape[0]
        # Central differences leave round-off where a term is exactly zero; drop it so the
        # transfer function carries no phantom numerator terms.
        A[np.abs(A) < 1e-9 * np.max(np.abs(A), axis=1, keepdims=True)] = 0.0
        B = np.zeros(n)
        B[1] = self._k[0] * self._input_scale  # only the spool's acceleration sees i
        A[3, 3] -= self._friction_slope(velocity_m_s) * self._k[16]
        C = np.zeros((1, n))
        C[0, 3] = 1.0
        # The mean-pressure mode (preload held by the external leakage) is not seen from the
        # setpoint: minreal cancels it.
        tf = control.ss2tf(control.ss(A, B.reshape(-1, 1), C, 0.0))
        return _drop_roundoff(control.minreal(tf, verbose=False))

    def _check_integration(self) -> None:
        """Refuse a drive that Heun's method would blow up at ``integration.step_s``.

        Heun multiplies a mode e^(lambda t) by R(z) = 1 + z + z^2 / 2 per step, z = lambda h:
        the fastest modes (at rest with the smoothed friction's steep slope, and pressed
        into an end stop) must have |R| <= 1. A very light carriage or a very stiff end stop
        fails this and the simulation would turn to NaN mid-run."""
        step = self.config.integration.step_s
        at_rest = np.linalg.eigvals(self._jacobian(list(self.state), 0.0))
        m, kstop, cstop = 1.0 / self._k[16], self._k[22], self._k[23]
        contact = np.roots([m, cstop, kstop]) if kstop or cstop else np.empty(0)
        for modes, what in (
            (at_rest, "load.mass_kg with the friction, oil and valve parameters"),
            (contact, "load.end_stop_stiffness_n_m and end_stop_damping_n_s_m over load.mass_kg"),
        ):
            if modes.size and _heun_gain(modes, step) > 1.0 + 1e-9:
                fastest = float(np.max(np.abs(modes)))
                stable = _stable_step(modes)
                fix = (
                    f"set integration.step_s <= {stable:.2g} s, or make that mode slower"
                    if stable >= MIN_STEP_S
                    else f"no integration.step_s >= {MIN_STEP_S:g} s is stable: make that "
                    "mode slower"
                )
                raise ConfigError(
                    f"integration.step_s = {step:g} s: the simulation would diverge, this "
                    f"drive's fastest mode ({what}) has |lambda| = {fastest:.3g} 1/s; {fix}"
                )

    def _friction_slope(self, v: float) -> float:
        """d F_f / dv of the unsmoothed Coulomb/Stribeck curve, zero at rest."""
        fs_extra, inv_vs = self._k[19], self._k[20]
        if v == 0 or not fs_extra:
            return 0.0
        r = v * inv_vs
        return math.copysign(1.0, v) * fs_extra * math.exp(-r * r) * (-2 * r * inv_vs)

    def load_mode(self) -> tuple[float, float]:
        """wn [rad/s] and zeta of the cylinder and carriage alone, from the physical
        parameters at the frozen position: the paper's design pair for the default drive."""
        area, vhose, half = self._k[6], self._k[7], self._k[8]
        x = self.state[3]
        v1, v2 = vhose + area * (half + x), vhose + area * (half - x)
        beta, c, b, m = (
            self.bulk_modulus_pa,
            self.bleed_m3_s_pa,
            self.viscous_n_s_m,
            1 / self._k[16],
        )
        # Both chambers as springs in parallel: the stiffness beta A^2 (1/V1 + 1/V2).
        cap = 1.0 / (beta * (1 / v1 + 1 / v2))  # V_eff / (4 beta) with V_eff = 4 V1 V2 / Vt
        a2, a1, a0 = m * cap, m * c + b * cap, area**2 + b * c
        wn = math.sqrt(a0 / a2)
        return wn, a1 / (2 * math.sqrt(a0 * a2))


def _heun_gain(modes: np.ndarray, h: float) -> float:
    z = modes * h
    return float(np.max(np.abs(1 + z + 0.5 * z * z)))


def _stable_step(modes: np.ndarray) -> float:
    """The longest step with |R| <= 1 for every mode (bisection; the region is bounded)."""
    lo, hi = 0.0, 2.0 / float(np.max(np.abs(modes)))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _heun_gain(modes, mid) <= 1.0 + 1e-9 else (lo, mid)
    return lo


def _drop_roundoff(tf: control.TransferFunction) -> control.TransferFunction:
    """Zero the numerator terms that are round-off of ss2tf: negligible against the largest
    term at the fastest pole's frequency."""
    import control

    num = np.array(tf.num[0][0], dtype=float)
    den = np.array(tf.den[0][0], dtype=float)
    w = max(float(np.max(np.abs(np.roots(den)))), 1.0)
    size = np.abs(num) * w ** np.arange(num.size - 1, -1, -1)
    num[size < 1e-9 * np.max(size)] = 0.0
    return control.tf(np.trim_zeros(num, "f"), den)


Derivatives = Callable[[float, float, float, float, float, float, float, float], tuple[float, ...]]


def derivatives(k: tuple[float, ...]) -> Derivatives:
    """The state's derivatives as a function of the seven states and the valve current,
    with the run's constants ``k`` bound once (closure cells, not a tuple unpacked at each
    of the four calls a cycle)."""
    (
        wv2, dv, inv_ts, slew, stroke, qmax, area, vhose, half, beta, bleed, ext, p0,
        pmake, prelief, kvalve, inv_m, b, fc, fs_extra, inv_vs, inv_eps, kstop, cstop,
        vary, x_frozen,
    ) = k  # fmt: skip
    friction = bool(fc or fs_extra)
    tanh, exp = math.tanh, math.exp

    def f(
        xv: float, dxv: float, sw: float, x: float, v: float, p1: float, p2: float, i: float
    ) -> tuple[float, ...]:
        ddxv = wv2 * (i - xv) - dv * dxv
        rate = (xv - sw) * inv_ts
        if rate > slew:
            rate = slew
        elif rate < -slew:
            rate = -slew
        if (sw >= stroke and rate > 0) or (sw <= -stroke and rate < 0):
            rate = 0.0
        q = sw * qmax
        xs = x if vary else x_frozen
        v1 = vhose + area * (half + xs)
        v2 = vhose + area * (half - xs)
        if v1 < vhose:
            v1 = vhose
        if v2 < vhose:
            v2 = vhose
        qb = bleed * (p1 - p2)
        q1 = ext * (p1 - p0)
        q2 = ext * (p2 - p0)
        if p1 > prelief:
            q1 += kvalve * (p1 - prelief)
        elif p1 < pmake:
            q1 -= kvalve * (pmake - p1)
        if p2 > prelief:
            q2 += kvalve * (p2 - prelief)
        elif p2 < pmake:
            q2 -= kvalve * (pmake - p2)
        av = area * v
        dp1 = beta / v1 * (q - av - qb - q1)
        dp2 = beta / v2 * (-q + av + qb - q2)
        force = area * (p1 - p2) - b * v
        if friction:
            r = v * inv_vs
            force -= tanh(v * inv_eps) * (fc + fs_extra * exp(-r * r))
        if kstop:
            if x > half:
                force -= kstop * (x - half) + cstop * v
            elif x < -half:
                force -= kstop * (x + half) + cstop * v
        return (dxv, ddxv, rate, v, force * inv_m, dp1, dp2)

    return f
