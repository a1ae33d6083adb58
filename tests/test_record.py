"""Record validation, constructors and resampling."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import ident
from ident.errors import RecordError


def test_valid_record_is_read_only() -> None:
    t = np.arange(10) * 0.1
    rec = ident.Record(t, np.ones(10), np.zeros(10))
    assert rec.dt_s == pytest.approx(0.1)
    assert len(rec) == 10 and not rec.resampled
    with pytest.raises(ValueError):
        rec.y[0] = 1.0


@pytest.mark.parametrize(
    ("t", "u", "y", "match"),
    [
        (np.arange(10.0), np.ones(9), np.ones(10), "equal lengths"),
        (np.arange(5.0), np.ones(5), np.ones(5), "at least"),
        (np.arange(10.0), np.r_[np.ones(9), np.nan], np.ones(10), "non-finite"),
        (np.arange(10.0), np.ones(10), np.r_[np.inf, np.ones(9)], "non-finite"),
        (np.r_[0.0, 2.0, 1.0, np.arange(3.0, 10.0)], np.ones(10), np.ones(10), "increase"),
        (np.r_[0.0, 0.0, np.arange(2.0, 10.0)], np.ones(10), np.ones(10), "increase"),
        (np.ones((10, 2)), np.ones(10), np.ones(10), "one-dimensional"),
        (["a"] * 10, np.ones(10), np.ones(10), "numbers"),
        (1.7e9 + np.arange(10.0), np.ones(10), np.ones(10), "a clock's time .* subtract"),
        (1e18 * np.arange(10.0), np.ones(10), np.ones(10), "not a measurement in SI units"),
        (
            np.r_[np.zeros(8), np.finfo(float).max, -3e292],
            np.ones(10),
            np.ones(10),
            "not a measurement",
        ),
        (np.arange(10.0), 1e120 * np.ones(10), np.ones(10), "not a measurement in SI units"),
    ],
)
def test_bad_records_are_refused(t, u, y, match: str) -> None:
    """Refused in words, and without a numpy warning on the way (an overflow in the checks
    would be one, and an error where warnings are)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RecordError, match=match):
            ident.Record(t, u, y)


def test_small_jitter_is_snapped_large_jitter_is_resampled() -> None:
    rng = np.random.default_rng(1)
    t_ideal = np.arange(200) * 0.01
    # Steps within 1% of their median, spread over 1.6% (the median decides), and steps
    # all within 1% of each other (no median needed): both snapped to one grid.
    for spread in (0.004, 0.002):
        small = t_ideal + rng.uniform(-spread, spread, 200) * 0.01
        rec = ident.Record(small, np.sin(small), np.cos(small))
        assert not rec.resampled
        np.testing.assert_allclose(np.diff(rec.t_s), np.diff(rec.t_s)[0], rtol=1e-9)
        np.testing.assert_allclose(rec.t_s[[0, -1]], small[[0, -1]], rtol=0, atol=1e-15)

    large = t_ideal + rng.uniform(-0.2, 0.2, 200) * 0.01
    rec = ident.Record(large, np.sin(large), 2 * large)
    assert rec.resampled
    np.testing.assert_allclose(np.diff(rec.t_s), np.median(np.diff(large)), rtol=1e-9)
    # Linear interpolation keeps a linear signal exact.
    np.testing.assert_allclose(rec.y, 2 * rec.t_s, atol=1e-12)


def test_from_samples_and_ramp_input() -> None:
    rec = ident.Record.from_samples(np.zeros(20), np.arange(20.0), dt_s=0.5, start_s=1.0)
    assert rec.t_s[0] == 1.0 and rec.t_s[-1] == pytest.approx(10.5)
    with pytest.raises(RecordError, match="sample interval"):
        ident.Record.from_samples(np.zeros(20), np.zeros(20), dt_s=0.0)

    t = np.arange(0.0, 2.0, 0.1)
    rec = ident.Record.with_ramp_input(t, np.zeros(t.size), 0.5, 3.0, start_s=0.2)
    assert rec.ramp is not None
    np.testing.assert_allclose(rec.u, 3.0 * np.clip((t - 0.2) / 0.5, 0, 1))
    with pytest.raises(RecordError, match="ramp time"):
        ident.Record.with_ramp_input(t, np.zeros(t.size), -1.0, 3.0)
