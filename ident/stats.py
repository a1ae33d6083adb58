"""Small statistics of samples, in closed form: the least-squares line (a drift, a ramp's
slope, a tail's trend) and the median (sample steps, a robust scale)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Line(NamedTuple):
    slope: float
    intercept: float
    residuals: np.ndarray
    """y - (slope t + intercept), sample by sample."""
    t_spread: float
    """sqrt(sum((t - mean t)^2)): how well the times pin the slope (its standard error is
    the residuals' standard deviation over this)."""


def fit_line(t: np.ndarray, y: np.ndarray) -> Line:
    """The least-squares line (``np.polyfit(t, y, 1)``'s) to rounding, in closed form on
    centred samples: polyfit's Vandermonde matrix and SVD cost ten times the arithmetic on a
    record's few thousand samples, several times an identification, and lose digits on a
    time axis far from zero for its spread, where this does not. ``t`` holds at least two
    distinct times."""
    t_mean = float(np.mean(t))
    y_mean = float(np.mean(y))
    tc = t - t_mean
    yc = y - y_mean
    sxx = float(np.sum(tc * tc))  # not np.dot: BLAS may wake its thread pool (ident/fit.py)
    slope = float(np.sum(tc * yc)) / sxx
    yc -= slope * tc
    return Line(slope, y_mean - slope * t_mean, yc, float(np.sqrt(sxx)))


def median(x: np.ndarray) -> float:
    """``np.median`` of finite samples (the records are checked finite), from one sort:
    numpy's SIMD sort takes some 35 us on a record of 10,000 whatever its values, where
    np.median's partition takes 30 to 200 us and is slowest on the near-constant arrays
    a clean record gives (its spikes' residuals, its sample steps)."""
    s = np.sort(x)
    k = s.size // 2
    return float(s[k]) if s.size % 2 else float((s[k - 1] + s[k]) / 2)
