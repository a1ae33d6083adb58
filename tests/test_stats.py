"""ident.stats against exact references: numpy's median exactly, the least-squares line
in rational arithmetic to rounding."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ident.stats import fit_line, median

SAMPLES = st.lists(st.floats(-1e3, 1e3) | st.sampled_from([0.0, 1.0, -2.5]), min_size=1,
                   max_size=80)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(SAMPLES)
def test_the_median_is_numpys(values: list[float]) -> None:
    """An order statistic (or the mean of two): exactly np.median's, ties included."""
    x = np.asarray(values)
    assert median(x) == np.median(x)


def _exact_line(t: np.ndarray, y: np.ndarray) -> tuple[Fraction, Fraction, list[Fraction]]:
    """The least-squares line through the samples as given (each float exactly), in
    rational arithmetic: no rounding at all, whatever the time axis's offset."""
    ts, ys = [Fraction(float(v)) for v in t], [Fraction(float(v)) for v in y]
    t_mean, y_mean = sum(ts) / len(ts), sum(ys) / len(ys)
    sxx = sum((a - t_mean) ** 2 for a in ts)
    slope = sum((a - t_mean) * (b - y_mean) for a, b in zip(ts, ys, strict=True)) / sxx
    intercept = y_mean - slope * t_mean
    return slope, intercept, [b - (slope * a + intercept) for a, b in zip(ts, ys, strict=True)]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=80),
    st.floats(1e-4, 1.0),
    st.floats(-100.0, 100.0),
)
# Found by hypothesis in CI: a time axis far from zero for its spread (76.7 s, 0.2 ms), where
# np.polyfit, the reference before, was off by more than the bound (3.6e-6 at a slope of
# 1e4) and the closed form was right.
@example(values=[1.0, 0.0, -1.0], step_s=0.0001, start_s=76.74929653846507)
def test_the_line_is_the_exact_least_squares_line(
    values: list[float], step_s: float, start_s: float
) -> None:
    """Slope, intercept and residuals of the least-squares line on a sampled time axis, to
    the rounding of the data's own scale, against the exact line; and np.polyfit's where
    its own rounding (the time axis's offset over its spread) leaves room."""
    y = np.asarray(values)
    t = start_s + step_s * np.arange(y.size)
    line = fit_line(t, y)
    slope, intercept, residuals = _exact_line(t, y)
    scale = max(float(np.max(np.abs(y))), 1.0)
    t_scale = max(abs(start_s), abs(float(t[-1])))
    assert abs(line.slope - float(slope)) <= 1e-9 * scale / (step_s * y.size)
    assert abs(line.intercept - float(intercept)) <= 1e-9 * scale * (
        1 + t_scale / (step_s * y.size)
    )
    assert np.allclose(line.residuals, [float(r) for r in residuals], rtol=0, atol=1e-8 * scale)
    assert line.t_spread == np.sqrt(np.sum((t - t.mean()) ** 2))
    if t_scale <= 100 * step_s * y.size:  # polyfit well conditioned: it agrees
        assert abs(line.slope - np.polyfit(t, y, 1)[0]) <= 1e-9 * scale / (step_s * y.size)


def test_a_noisy_line_through_a_record_tail() -> None:
    """A known line under noise: the fit finds it within its standard error."""
    rng = np.random.default_rng(3)
    t = 7.0 + 1e-3 * np.arange(2000)
    y = 0.25 * t - 1.5 + 0.01 * rng.standard_normal(t.size)
    line = fit_line(t, y)
    se = np.std(line.residuals, ddof=2) / line.t_spread
    assert abs(line.slope - 0.25) < 4 * se
    assert abs(np.mean(line.residuals)) < 1e-12
