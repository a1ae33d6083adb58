"""Measured inputs, offsets, the time shift, y(inf) and the errors around them."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import control_response, ramp
from hypothesis import given, settings
from hypothesis import strategies as st

import ident
from ident.errors import InputError, NotSettledError, OutputError, RecordError

A2 = (0.5, 1.5, 1.0)  # (s + 0.5)(s + 1)
DT = 0.01


def test_offsets_before_a_late_ramp_are_removed() -> None:
    """Input held at 0.3 and a sensor offset of 0.05 before a ramp starting between samples."""
    t = np.arange(0.0, 70.0, DT)
    start = 2.3456
    u_dev = ramp(t, 0.8, 1.2, start_s=start)
    y = control_response(A2, t, u_dev) + 0.3 / A2[0] + 0.05
    result = ident.identify(ident.Record(t, u_dev + 0.3, y))
    f = result.facts
    assert f.u_offset == pytest.approx(0.3, abs=1e-12)
    assert f.y_offset == pytest.approx(0.3 / A2[0] + 0.05, abs=1e-9)
    assert f.ramp_start_s == pytest.approx(start, abs=1e-9)
    assert f.ramp_time_s == pytest.approx(0.8, rel=1e-9)
    assert f.x_final == pytest.approx(1.2)
    # Sampling cuts the ramp's corners between samples; the coefficients stay within 0.1%.
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-3)


def test_ramp_from_the_first_sample_has_no_baseline_to_lose() -> None:
    """No samples before the ramp: its first samples (several inside the 2% band at fast
    sampling) must not be taken as the offset."""
    t = np.arange(0.0, 40.0, 1e-3)
    u = ramp(t, 0.35, 1.0)
    result = ident.identify(ident.Record(t, u, control_response(A2, t, u)))
    assert result.facts.u_offset == pytest.approx(0.0, abs=1e-12)
    assert result.facts.ramp_start_s == pytest.approx(0.0, abs=1e-9)
    assert result.facts.ramp_time_s == pytest.approx(0.35, rel=1e-9)
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-5)


def test_a_step_read_as_linear_between_samples_is_a_one_step_ramp() -> None:
    t = np.arange(0.0, 60.0, DT)
    u = np.where(t >= 1.0 - DT / 2, 1.0, 0.0)
    # Linear between its two samples (first-order hold): python-control sees the same input.
    y = control_response(A2, t, u)
    result = ident.identify(ident.Record(t, u, y, intersample="foh"))
    assert result.facts.ramp_time_s == pytest.approx(DT) and result.intersample == "foh"
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-3)


def test_general_input_uses_numeric_input_moments() -> None:
    """A first-order filtered step is no ramp: eq. (17)'s input term is integrated."""
    t = np.arange(0.0, 60.0, DT)
    u = np.where(t >= 1.0, 1.0 - np.exp(-(t - 1.0) / 0.3), 0.0)
    y = control_response(A2, t, u)
    result = ident.identify(ident.Record(t, u, y))
    assert result.facts.input_kind is ident.InputKind.GENERAL
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-3)


def test_ramp_input_with_noise_is_still_a_ramp() -> None:
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 60.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    y = control_response(A2, t, u)
    u_noisy = u + rng.normal(0, 0.002, t.size)
    facts = ident.analyse_input(t, u_noisy, slice(-500, None))
    assert facts.kind is ident.InputKind.RAMP
    assert facts.start_s == pytest.approx(1.0, abs=2 * DT)
    assert facts.ramp_time_s == pytest.approx(0.5, rel=0.05)
    result = ident.identify(ident.Record(t, u_noisy, y))
    np.testing.assert_allclose(result.model.a, A2, rtol=0.02)


def test_tail_window_is_configurable_and_reported() -> None:
    t = np.arange(0.0, 60.0, DT)
    y = control_response(A2, t, ramp(t, 0.5, 1.0))
    rec = ident.Record.with_ramp_input(t, y, 0.5, 1.0)
    result = ident.identify(rec, ident.Settings(tail_window_s=2.0))
    assert result.facts.tail_window_s == pytest.approx(2.0, abs=DT)
    with pytest.raises(RecordError, match="tail window"):
        ident.identify(rec, ident.Settings(tail_window_s=100.0))


def test_unsettled_record_says_how_much_longer() -> None:
    """The asked length comes from the model identified so far, which a short record makes
    too fast; recording what it asks, round after round, ends in a record that passes."""
    length = 8.0
    for _ in range(4):
        t = np.arange(0.0, length + DT / 2, DT)
        y = control_response(A2, t, ramp(t, 0.5, 1.0))
        try:
            result = ident.identify(
                ident.Record.with_ramp_input(t, y, 0.5, 1.0), ident.Settings(method="moments")
            )
        except NotSettledError as exc:
            assert "record at least" in str(exc)
            assert exc.required_s is not None and exc.required_s > length
            length = exc.required_s
            continue
        break
    else:
        pytest.fail(f"still not settled after 4 rounds at {length:.3g} s")
    assert result.facts.tail_remainder <= 1e-3
    assert length > 20.0  # the slow pole at -0.5 needs about 15 time constants for 0.1%
    np.testing.assert_allclose(result.model.a, A2, rtol=2e-3)


def test_tail_remainder_estimate_matches_the_actual_error() -> None:
    """Eq. (16) estimated from the model agrees with the coefficient error it predicts."""
    t = np.arange(0.0, 35.0, DT)
    y = control_response(A2, t, ramp(t, 0.5, 1.0))
    result = ident.identify(
        ident.Record.with_ramp_input(t, y, 0.5, 1.0),
        ident.Settings(tail_tolerance=0.05, method="moments"),
    )
    actual = np.max(np.abs(np.array(result.model.a[1:]) / A2[1:] - 1))
    assert actual > 1e-6
    assert result.facts.tail_remainder == pytest.approx(actual, rel=0.5)


def test_record_ending_in_the_ramp() -> None:
    t = np.arange(0.0, 0.4, DT)
    with pytest.raises(NotSettledError, match="before the ramp ends"):
        ident.identify(ident.Record.with_ramp_input(t, t, 1.0, 1.0))


def test_response_of_wrong_sign_or_near_zero() -> None:
    t = np.arange(0.0, 60.0, DT)
    y = control_response(A2, t, ramp(t, 0.5, 1.0))
    with pytest.raises(OutputError, match="sign"):
        ident.identify(ident.Record.with_ramp_input(t, -y, 0.5, 1.0))
    bump = np.exp(-(((t - 3) / 0.5) ** 2))  # moves, then comes back to zero
    with pytest.raises(OutputError, match="near zero"):
        ident.identify(ident.Record.with_ramp_input(t, bump, 0.5, 1.0))


def test_inputs_that_do_not_move_or_do_not_settle() -> None:
    t = np.arange(0.0, 10.0, DT)
    with pytest.raises(InputError, match="does not change"):
        ident.identify(ident.Record(t, np.zeros(t.size), t + 1.0))
    with pytest.raises(InputError, match="not settled"):
        ident.identify(ident.Record(t, t, t))


def test_bad_arguments() -> None:
    t = np.arange(0.0, 60.0, DT)
    rec = ident.Record.with_ramp_input(t, control_response(A2, t, ramp(t, 0.5, 1)), 0.5, 1.0)
    with pytest.raises(TypeError):
        ident.identify((t, t, t))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_order"):
        ident.identify(rec, ident.Settings(max_order=9))
    with pytest.raises(ValueError, match="order"):
        ident.identify(rec, ident.Settings(order=5, max_order=4))
    with pytest.raises(TypeError):
        ident.identify(rec, ident.Settings(order=2.0))  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3) | st.sampled_from([0.0, 1.0, -2.5]), min_size=1, max_size=60))
def test_the_running_median_is_scipys_median_filter(values: list[float]) -> None:
    """Value for value, ties and the repeated ends included."""
    from scipy.ndimage import median_filter

    from ident.preprocess import running_median5

    y = np.asarray(values)
    assert np.array_equal(running_median5(y), median_filter(y, size=5, mode="nearest"))
