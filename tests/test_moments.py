"""Simpson weights and the moment recursion against closed forms and scipy."""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest
from scipy.integrate import simpson

from ident import moments as mom


@pytest.mark.parametrize("n_samples", [3, 4, 5, 6, 7, 10, 11, 101, 102])
def test_weights_integrate_cubics_exactly(n_samples: int) -> None:
    """Simpson 1/3 and 3/8 are exact for cubics, whatever the parity of the interval count."""
    h = 0.37
    x = h * np.arange(n_samples)
    f = 2.0 - 3.0 * x + 0.5 * x**2 - 0.25 * x**3
    L = x[-1]
    exact = 2.0 * L - 1.5 * L**2 + L**3 / 6 - L**4 / 16
    assert mom.simpson_weights(n_samples, h) @ f == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("n_samples", [1001, 1002])
def test_weights_agree_with_scipy_to_order_h4(n_samples: int) -> None:
    x = np.linspace(0.0, 3.0, n_samples)
    f = np.exp(-x) * np.sin(3 * x)
    ours = mom.simpson_weights(n_samples, x[1] - x[0]) @ f
    assert ours == pytest.approx(simpson(f, x=x), abs=1e-10)


def test_two_samples_fall_back_to_the_trapezoid() -> None:
    np.testing.assert_allclose(mom.simpson_weights(2, 0.5), [0.25, 0.25])
    with pytest.raises(ValueError):
        mom.simpson_weights(1, 0.5)


def test_moments_of_an_exponential_deficit() -> None:
    """integral_0^inf e^-t t^j/j! dt = 1 for every j; from a start 0.3 steps after t = 0."""
    h = 0.001
    t = 0.3 * h + h * np.arange(60_000)
    m = mom.moments(t, np.exp(-t), 5, mom.simpson_weights(t.size, h), head=1.0)
    np.testing.assert_allclose(m, 1.0, rtol=1e-8)


def test_ramp_closed_form_equals_the_integral() -> None:
    """Eq. (30) against the numeric integral of the ramp deficit (27)."""
    tau, x_inf = 0.8, 2.5
    t = np.linspace(0.0, tau, 8001)
    deficit = x_inf * (1 - t / tau)
    w = mom.simpson_weights(t.size, t[1] - t[0])
    numeric = [w @ (deficit * t**j / factorial(j)) for j in range(5)]
    np.testing.assert_allclose(mom.ramp_input_moments(tau, x_inf, 5), numeric, rtol=1e-12)
    np.testing.assert_array_equal(mom.ramp_input_moments(0.0, x_inf, 3), 0.0)


def test_recursion_and_its_inverse() -> None:
    """First-order step: e_y = K e^(-t/T) gives m_j = K T^(j+1), so a_1 = T a_0 (eq. 7)."""
    K, T = 2.0, 0.5
    m = np.array([K * T ** (j + 1) for j in range(3)])
    p = np.zeros(3)
    a = mom.coefficients(m, p, x_final=1.0, y_final=K, order=3)
    np.testing.assert_allclose(a, [1 / K, T / K, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(mom.model_moments(a, p, K, 3), m)
