"""How well a model's response matches the measured one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Fit:
    fit_percent: float
    """100 (1 - ||y - y_model|| / ||y - mean(y)||), the measure of MATLAB's ``compare``."""
    rmse: float
    max_abs_error: float


def _norm(x: np.ndarray) -> float:
    # Not np.linalg.norm: its BLAS call wakes a thread pool, which on a loaded 2-core
    # machine costs milliseconds for microseconds of arithmetic.
    return float(np.sqrt(np.sum(x * x)))


def fit_metrics(y: np.ndarray, y_model: np.ndarray) -> Fit:
    err = y - y_model
    spread = _norm(y - np.mean(y))
    squares = float(np.sum(err * err))  # the error's norm and its RMS from one sum
    norm_err = float(np.sqrt(squares))
    percent = 100.0 * (1.0 - norm_err / spread) if spread > 0 else -np.inf
    return Fit(percent, float(np.sqrt(squares / err.size)), float(np.max(np.abs(err))))
