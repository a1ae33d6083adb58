"""ident.stats against numpy's own: the same median exactly, polyfit's line to rounding."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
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


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=80),
    st.floats(1e-4, 1.0),
    st.floats(-100.0, 100.0),
)
def test_the_line_is_polyfits(values: list[float], step_s: float, start_s: float) -> None:
    """Slope, intercept and residuals of np.polyfit(t, y, 1) on a sampled time axis, to the
    rounding of the data's own scale."""
    y = np.asarray(values)
    t = start_s + step_s * np.arange(y.size)
    line = fit_line(t, y)
    slope, intercept = np.polyfit(t, y, 1)
    scale = max(float(np.max(np.abs(y))), 1.0)
    t_scale = max(abs(start_s), abs(float(t[-1])))
    assert abs(line.slope - slope) <= 1e-9 * scale / (step_s * y.size)
    assert abs(line.intercept - intercept) <= 1e-9 * scale * (1 + t_scale / (step_s * y.size))
    assert np.allclose(line.residuals, y - (slope * t + intercept), rtol=0, atol=1e-8 * scale)
    assert line.t_spread == np.sqrt(np.sum((t - t.mean()) ** 2))


def test_a_noisy_line_through_a_record_tail() -> None:
    """A known line under noise: the fit finds it within its standard error."""
    rng = np.random.default_rng(3)
    t = 7.0 + 1e-3 * np.arange(2000)
    y = 0.25 * t - 1.5 + 0.01 * rng.standard_normal(t.size)
    line = fit_line(t, y)
    se = np.std(line.residuals, ddof=2) / line.t_spread
    assert abs(line.slope - 0.25) < 4 * se
    assert abs(np.mean(line.residuals)) < 1e-12
