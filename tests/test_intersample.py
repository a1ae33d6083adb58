"""Inputs held between samples (steps, staircases), inputs already moving at the first
sample, and the output baseline as posed: against closed forms and python-control."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import control_response, ramp
from scipy.integrate import solve_ivp

import ident
from ident import AllPoleModel
from ident.record import intersample_of

A2 = (0.5, 1.5, 1.0)
A3 = (1.0, 2.5, 2.0, 0.5)


def zoh_response(a: tuple[float, ...], t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The exact response to an input held between samples, from rest: the companion ODE
    integrated by scipy (DOP853 to 1e-13) over each run of a constant input, the oracle
    for the held input outside ``ident``'s own discretisation."""
    n = len(a) - 1
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -np.asarray(a[:-1]) / a[-1]
    B = np.zeros(n)
    B[-1] = 1.0 / a[-1]
    z = np.zeros(n)
    y = np.zeros(t.size)
    edges = [0, *(np.flatnonzero(np.diff(u)) + 1), t.size]
    for lo, hi in itertools.pairwise(edges):
        end = t[hi] if hi < t.size else t[-1]
        if end > t[lo]:
            sol = solve_ivp(lambda _, x, v=u[lo]: A @ x + B * v, (t[lo], end), z,
                            method="DOP853", rtol=1e-13, atol=1e-15, dense_output=True)  # fmt: skip
            y[lo:hi] = sol.sol(t[lo:hi])[0]
            z = sol.y[:, -1]
    return y


def test_a_held_step_with_a_fractional_delay_is_exact() -> None:
    """1/(tau s + 1): y = 1 - exp(-(t - t_j - Td) / tau) after the step at t_j plus Td."""
    tau, h, td = 0.3, 0.01, 0.0237
    t = np.arange(0.0, 3.0, h)
    u = np.where(t >= 0.5 - h / 2, 1.0, 0.0)
    y = AllPoleModel((1.0, tau)).simulate(t, u, hold="zoh", delay_s=td)
    exact = np.where(t > 0.5 + td, 1.0 - np.exp(-(t - 0.5 - td) / tau), 0.0)
    np.testing.assert_allclose(y, exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize("a", [A2, A3, (117.67915, 15.03579, 1.00012)])
def test_a_staircase_matches_python_controls_zoh(a: tuple[float, ...]) -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 8.0, 0.005)
    u = np.repeat(rng.normal(size=t.size // 20), 20)[: t.size]
    y = AllPoleModel(a).simulate(t, u, hold="zoh")
    np.testing.assert_allclose(y, zoh_response(a, t, u), rtol=0, atol=1e-10 * np.max(np.abs(y)))


def test_the_shape_of_the_input_says_how_it_was_held() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    assert intersample_of(np.where(t >= 1.0, 2.0, 0.0)) == "zoh"  # a step
    assert intersample_of(np.repeat(np.arange(50.0), 10)) == "zoh"  # a staircase
    assert intersample_of(ramp(t, 0.5, 1.0, start_s=1.0)) == "foh"  # a sampled ramp
    assert ident.Record(t, ramp(t, 0.5, 1.0), t).intersample == "foh"


@pytest.mark.parametrize("a", [A2, A3, (1.0, 0.2, 1.0)], ids=["A2", "A3", "zeta 0.1"])
def test_a_sampled_step_is_identified_exactly(a: tuple[float, ...]) -> None:
    """Read as held (the default for a step), the noise-free record gives the system to
    1e-9: no dead time of h/2 absorbing a one-sample ramp."""
    slow = 1 / min(-np.roots(a[::-1]).real)
    t = np.arange(0.0, 1.0 + 30 * slow, 0.01)
    u = np.where(t >= 1.0 - 0.005, 1.0, 0.0)
    result = ident.identify(ident.Record(t, u, zoh_response(a, t, u)),
                            ident.Settings(order=len(a) - 1))  # fmt: skip
    assert result.intersample == "zoh" and result.delay_s == 0.0
    np.testing.assert_allclose(result.model.a, a, rtol=1e-9)


def test_a_step_already_on_at_the_first_sample_starts_from_rest() -> None:
    """A trace triggered on the command: the input is at its final value in the first row,
    y starts at 0. The instant before the record was rest."""
    t = np.arange(0.0, 40.0, 0.01)
    u = np.full(t.size, 1.5)
    y = zoh_response(A2, t, u)
    result = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert any("taken as rest" in w for w in result.warnings)
    assert result.facts.x_final == 1.5 and result.facts.ramp_start_s == 0.0
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-9)


def test_a_ramp_already_running_at_the_first_sample_starts_from_rest() -> None:
    """The ramp began 0.1 s before the record (at rest then): the first row is already on
    the ramp; the model's input is extended back to where it began."""
    h, start = 0.01, -0.1
    full_t = np.arange(start, 40.0, h)
    full_u = ramp(full_t - start, 0.5, 1.0)
    full_y = control_response(A2, full_t - start, full_u)
    keep = full_t >= -1e-9
    t, u, y = full_t[keep], full_u[keep], full_y[keep]
    assert u[0] > 0.1
    result = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert any("taken as rest" in w for w in result.warnings)
    assert result.facts.ramp_start_s == pytest.approx(start, abs=1e-9)
    np.testing.assert_allclose(result.model.a, A2, rtol=1e-6)


def test_the_baseline_is_fitted_only_where_samples_before_the_ramp_pin_it() -> None:
    t = np.arange(0.0, 40.0, 0.01)
    u = ramp(t, 0.5, 1.0)
    y = control_response(A2, t, u)
    at_rest = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert at_rest.baseline == "zero" and at_rest.facts.y_offset == 0.0
    u_late = ramp(t, 0.5, 1.0, start_s=1.0)
    with_pre = ident.identify(ident.Record(t, u_late, control_response(A2, t, u_late) + 0.2),
                              ident.Settings(order=2))  # fmt: skip
    assert with_pre.baseline == "fit"
    assert with_pre.facts.y_offset == pytest.approx(0.2, abs=1e-9)
    forced = ident.identify(ident.Record(t, u, y), ident.Settings(order=2, baseline="fit"))
    assert forced.baseline == "fit"


def test_a_known_baseline_tightens_the_bound() -> None:
    """The Cramer-Rao bound of the problem as posed: a known (zero) offset is one
    parameter less, and a_0 is the one that gains most."""
    t = np.arange(0.0, 40.0, 0.01)
    u = ramp(t, 0.5, 1.0)
    model = AllPoleModel(A2)
    free = np.sqrt(np.diag(ident.crlb(model, t, u, 0.01, offset=True)))
    known = np.sqrt(np.diag(ident.crlb(model, t, u, 0.01, offset=False)))
    assert free.size == 4 and known.size == 3
    assert np.all(known <= free[:3]) and free[0] > 1.3 * known[0]
