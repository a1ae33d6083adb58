"""Steps (tau = 0) and ramps for all-pole systems of orders 1, 3 and 4; the order is found."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import control_response, ramp

import ident


# The paper's method and order rule are what these tests are about.
def identify_moments(record: ident.Record, **settings) -> ident.IdentResult:
    return ident.identify(record, ident.Settings(method="moments", **settings))


SYSTEMS = {
    "order1": (2.0, 0.5),  # 1/(0.5 s + 2)
    "order3-real": (6.0, 11.0, 6.0, 1.0),  # (s+1)(s+2)(s+3)
    "order3-underdamped": (4.0, 4.4, 1.4, 1.0),  # (s+1)(s^2+0.4 s+4), zeta 0.1
    "order4-repeated": (1.0, 4.0, 6.0, 4.0, 1.0),  # (s+1)^4
    "order4-underdamped": (4.0, 4.4, 6.6, 1.7, 1.0),  # (s^2+0.3 s+1)(s^2+1.4 s+4)
}


def settle_s(a: tuple[float, ...]) -> float:
    """Record length: 30 slowest time constants, from numpy's roots (not ident's)."""
    rate = np.min(np.abs(np.roots(a[::-1]).real))
    return 30.0 / rate


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("tau", [0.0, 0.7])
def test_order_and_coefficients_found(name: str, tau: float) -> None:
    a_true = SYSTEMS[name]
    dt = 0.005
    t = np.arange(0.0, settle_s(a_true) + dt / 2, dt)
    y = control_response(a_true, t, ramp(t, tau, 1.5))
    result = identify_moments(ident.Record.with_ramp_input(t, y, tau, 1.5))
    assert result.order == len(a_true) - 1
    np.testing.assert_allclose(result.model.a, a_true, rtol=1e-3)
    assert result.fit.fit_percent > 99.9


@pytest.mark.parametrize("n_extra", [0, 1])
def test_odd_and_even_sample_counts(n_extra: int) -> None:
    """An even count of intervals takes Simpson 1/3 only; an odd one ends with 3/8."""
    a_true = (0.5, 1.5, 1.0)
    t = np.arange(0.0, 60.0 + 0.01 * n_extra + 0.005, 0.01)
    assert (t.size - 1) % 2 == (0 if n_extra == 0 else 1)
    y = control_response(a_true, t, ramp(t, 0.5, 1.0))
    result = identify_moments(ident.Record.with_ramp_input(t, y, 0.5, 1.0))
    np.testing.assert_allclose(result.model.a, a_true, rtol=1e-4)


def test_ladder_shows_why_the_order_was_chosen() -> None:
    a_true = (6.0, 11.0, 6.0, 1.0)
    t = np.arange(0.0, 40.0, 0.01)
    y = control_response(a_true, t, ramp(t, 0.5, 1.0))
    result = identify_moments(ident.Record.with_ramp_input(t, y, 0.5, 1.0), max_order=4)
    assert [r.order for r in result.ladder] == [1, 2, 3, 4]
    fits = [r.fit.fit_percent for r in result.ladder if r.fit is not None]
    misfit = [1 - f / 100 for f in fits]
    assert misfit[1] < 0.5 * misfit[0] and misfit[2] < 0.5 * misfit[1]  # orders 2, 3 gain
    # The ladder's coefficients are shared: order n is a_0..a_n of the same recursion.
    assert result.ladder[3].a[:4] == result.ladder[2].a
    # a_4 is residue: r_3 = a_4 a_2 / a_3^2 is near 0, r_2 (a real third pole) is not.
    assert abs(result.ladder[2].significance) < 1e-3
    assert result.ladder[1].significance == pytest.approx(11 * 1 / 6**2 * 6 / 6, rel=1e-3)


def test_fixed_order_and_threshold() -> None:
    a_true = (6.0, 11.0, 6.0, 1.0)
    t = np.arange(0.0, 40.0, 0.01)
    y = control_response(a_true, t, ramp(t, 0.5, 1.0))
    record = ident.Record.with_ramp_input(t, y, 0.5, 1.0)
    two = identify_moments(record, order=2)
    assert two.order == 2 and two.model.a == two.ladder[1].a
    # A threshold so strict that no step gains enough stops at the first order.
    assert identify_moments(record, order_threshold=1e-12).order == 1


def test_max_order_too_low_warns() -> None:
    a_true = (1.0, 4.0, 6.0, 4.0, 1.0)
    t = np.arange(0.0, 60.0, 0.01)
    y = control_response(a_true, t, ramp(t, 0.5, 1.0))
    result = identify_moments(ident.Record.with_ramp_input(t, y, 0.5, 1.0), max_order=3)
    assert result.order == 3
    assert any("larger max_order" in w for w in result.warnings)


def test_a_rung_whose_added_pole_is_out_of_reach_is_the_order_below() -> None:
    """On a clean second-order record the moments give a_3 at round-off (1e-13): a pole at
    4e10 rad/s, sampled at 1 kHz. That rung is the order-2 model, its fit order 2's; asked
    for by a fixed order, its response is still python-control's of the true system."""
    a_true = (1.0, 2 * 0.7 / 12.55, 1 / 12.55**2)
    t = np.arange(10_001) * 1e-3
    u = ramp(t, 0.35, 1.0)
    y = control_response(a_true, t, u)
    result = identify_moments(ident.Record(t, u, y))
    two, three = result.ladder[1], result.ladder[2]
    assert result.order == 2
    assert three.stable and three.a[3] < 1e-6 * 1e-3 * three.a[2]
    assert three.fit == two.fit and two.fit.rmse < 1e-10
    assert three.same_as == 2 and two.same_as is None
    # Even a rule that takes a tie climbs no further: that rung explains nothing more.
    assert identify_moments(ident.Record(t, u, y), order_threshold=1.0).order == 2
    assert ident.identify(ident.Record(t, u, y)).ladder[2].same_as == 2  # refined: the same
    fixed = identify_moments(ident.Record(t, u, y), order=3)
    assert fixed.model.a == three.a
    np.testing.assert_allclose(fixed.y_model, y, rtol=0, atol=1e-7)


def test_a_rung_whose_added_pole_is_in_reach_is_simulated() -> None:
    """A third pole at 50 rad/s, well inside a 1 kHz sampling's reach: order 3 gets its
    own fit, far better than order 2's."""
    wn, zeta, p = 12.55, 0.7, 50.0
    a_true = tuple(np.polymul([1 / p, 1.0], [1 / wn**2, 2 * zeta / wn, 1.0])[::-1])
    t = np.arange(10_001) * 1e-3
    u = ramp(t, 0.35, 1.0)
    y = control_response(a_true, t, u)
    result = identify_moments(ident.Record(t, u, y))
    assert result.order == 3
    assert result.ladder[2].fit.rmse < 1e-3 * result.ladder[1].fit.rmse
