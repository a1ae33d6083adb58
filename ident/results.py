"""What ``identify`` returns: the model, its fit and uncertainty, the ladder, the facts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ident.fit import Fit
from ident.inputs import InputKind
from ident.model import AllPoleModel


@dataclass(frozen=True)
class Facts:
    """What preprocessing found; times after the ramp start unless named otherwise."""

    input_kind: InputKind
    ramp_start_s: float
    """On the record's own time axis."""
    ramp_time_s: float | None
    x_final: float
    """x(inf), the input's change."""
    y_final: float
    """y(inf), the response's change, mean of the tail window."""
    u_offset: float
    y_offset: float
    record_end_s: float
    """t_n: where the integrals stop."""
    tail_window_s: float
    tail_remainder: float
    """Eq. (16) as a share: largest relative change of a coefficient from the cut-off tail."""
    noise_rms: float | None
    """Spread of the response before the ramp (the order rule's noise floor), if measured."""
    dt_s: float
    samples: int
    resampled: bool


@dataclass(frozen=True)
class Rung:
    """One order of the ladder: the truncated coefficient set and how it does."""

    order: int
    a: tuple[float, ...]
    significance: float | None
    """r_n = a_(n+1) a_(n-1) / a_n^2 (``ident.order``): near 0 means a_(n+1) is negligible."""
    stable: bool
    fit: Fit | None
    """None when the model is unstable: its response is not a fit to anything."""
    refined_a: tuple[float, ...] | None = None
    """The output-error refinement of this order (method "refined")."""
    refined_fit: Fit | None = None
    aic: float | None = None
    bic: float | None = None
    """Information criteria of the refined fit; the refined method takes the lowest BIC."""
    same_as: int | None = None
    """The lower order this one's model is at the sampling's reach, its added poles beyond
    it (``ident.ladder.reached_order``): its fit is that order's, and the order rule does
    not climb to it."""


@dataclass(frozen=True)
class Uncertainty:
    """Standard errors from the refined fit's covariance (delta method for K, T_eq, wn,
    zeta); a 95% interval is the estimate +- 1.96 standard errors."""

    a_std: tuple[float, ...]
    gain_std: float
    t_eq_std_s: float
    """Of the equivalent lag a_1/a_0 + Td."""
    wn_std_rad_s: float | None
    zeta_std: float | None
    delay_std_s: float | None
    covariance: np.ndarray

    Z95 = 1.96

    def as_dict(self) -> dict[str, Any]:
        return {
            "a_std": list(self.a_std),
            "gain_std": self.gain_std,
            "t_eq_std_s": self.t_eq_std_s,
            "wn_std_rad_s": self.wn_std_rad_s,
            "zeta_std": self.zeta_std,
            "delay_std_s": self.delay_std_s,
            "z95": self.Z95,
            "covariance": self.covariance.tolist(),
        }


@dataclass(frozen=True)
class IdentResult:
    model: AllPoleModel
    fit: Fit
    ladder: tuple[Rung, ...]
    order_threshold: float
    facts: Facts
    warnings: tuple[str, ...]
    t_s: np.ndarray
    """Time after the ramp start of the analysed samples."""
    u: np.ndarray
    """Input minus its initial value."""
    y: np.ndarray
    """Response minus its offset."""
    y_model: np.ndarray
    method: str = "moments"
    """"moments" (the paper's) or "refined" (output error from the moment start)."""
    delay_s: float = 0.0
    """Dead time Td of the model W(s) e^(-s Td); 0 unless the refinement found one."""
    uncertainty: Uncertainty | None = None
    intersample: str = "foh"
    """What the input did between samples, as the identification read it: foh or zoh."""
    baseline: str = "zero"
    """The output offset: zero (at rest at 0) or fit (a parameter)."""

    @property
    def t_eq_s(self) -> float:
        """T_eq, the lag of W(s) e^(-s Td) behind K x(t) on a steady ramp: a_1/a_0 + Td."""
        return self.model.a1_over_a0_s + self.delay_s

    @property
    def order(self) -> int:
        return self.model.order

    def as_dict(self) -> dict[str, Any]:
        """Plain values for JSON: the model, its fit, the ladder and the facts."""
        m, f = self.model, self.facts
        return {
            "order": m.order,
            "a": list(m.a),
            "gain": m.gain,
            "wn_rad_s": m.wn_rad_s,
            "zeta": m.zeta,
            "a1_over_a0_s": m.a1_over_a0_s,
            "t_eq_s": self.t_eq_s,
            "poles": [[float(p.real), float(p.imag)] for p in m.poles()],
            "fit_percent": self.fit.fit_percent,
            "rmse": self.fit.rmse,
            "max_abs_error": self.fit.max_abs_error,
            "ramp_time_s": f.ramp_time_s,
            "ramp_start_s": f.ramp_start_s,
            "input_kind": f.input_kind.value,
            "x_final": f.x_final,
            "y_final": f.y_final,
            "u_offset": f.u_offset,
            "y_offset": f.y_offset,
            "record_end_s": f.record_end_s,
            "tail_window_s": f.tail_window_s,
            "tail_remainder": f.tail_remainder,
            "noise_rms": f.noise_rms,
            "dt_s": f.dt_s,
            "samples": f.samples,
            "resampled": f.resampled,
            "order_threshold": self.order_threshold,
            "ladder": [
                {
                    "order": r.order,
                    "a": list(r.a),
                    "significance": r.significance,
                    "stable": r.stable,
                    "fit_percent": None if r.fit is None else r.fit.fit_percent,
                    "refined_a": None if r.refined_a is None else list(r.refined_a),
                    "refined_fit_percent": None
                    if r.refined_fit is None
                    else r.refined_fit.fit_percent,
                    "aic": r.aic,
                    "bic": r.bic,
                    "same_as": r.same_as,
                }
                for r in self.ladder
            ],
            "method": self.method,
            "intersample": self.intersample,
            "baseline": self.baseline,
            "delay_s": self.delay_s,
            "uncertainty": None if self.uncertainty is None else self.uncertainty.as_dict(),
            "warnings": list(self.warnings),
        }
