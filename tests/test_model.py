"""AllPoleModel against the paper's eqs. (33)-(40) and python-control."""

from __future__ import annotations

import control
import numpy as np
import pytest
from conftest import control_response, ramp

from ident import AllPoleModel
from ident.errors import ModelError

PAPER_A = (117.67915, 15.03579, 1.00012)  # eq. (38)


def test_paper_eq_39_and_40() -> None:
    m = AllPoleModel(PAPER_A)
    _, b, a = m.normalized()
    assert a == pytest.approx(0.008499, abs=5e-7)
    # The paper prints b = 0.127735; a_1/a_0 of its own eq. (38) is 0.127769.
    assert b == pytest.approx(0.127735, abs=5e-5)
    assert m.wn_rad_s == pytest.approx(10.847, abs=5e-4)
    assert m.zeta == pytest.approx(0.6928, abs=5e-4)
    assert m.a1_over_a0_s == pytest.approx(b)
    assert m.gain == pytest.approx(1 / PAPER_A[0])


def test_poles_gain_and_control_agree() -> None:
    m = AllPoleModel((2.0, 3.0, 1.0))  # (s + 1)(s + 2)
    np.testing.assert_allclose(sorted(m.poles().real), [-2.0, -1.0])
    tf = m.to_control()
    assert control.dcgain(tf) == pytest.approx(m.dcgain())
    assert m.is_stable()
    assert m.slowest_time_constant_s() == pytest.approx(1.0)
    assert AllPoleModel((1.0, 2.0, 3.0, 4.0)).wn_rad_s is None  # order 3 has no eq. (36)


@pytest.mark.parametrize(
    "a",
    [(1.0, 1.0), (117.67915, 15.03579, 1.00012), (1.0, 4.0, 6.0, 4.0, 1.0), (4.0, 4.4, 1.4, 1.0)],
)
@pytest.mark.parametrize("offset", [0.0, 0.7])
def test_simulate_matches_python_control(a: tuple[float, ...], offset: float) -> None:
    t = np.arange(0.0, 15.0, 0.001)
    u = ramp(t, 0.4, 1.0) + offset
    y = AllPoleModel(a).simulate(t, u)
    np.testing.assert_allclose(y, control_response(a, t, u), rtol=0, atol=1e-9)


@pytest.mark.parametrize("zeta", [0.05, 0.7, 0.95, 0.999, 1 - 1e-7, 1.0])
def test_complex_pairs_take_the_eigenbasis_only_where_it_keeps_the_digits(zeta: float) -> None:
    """A pair of complex poles is simulated with one recursion in the eigenbasis (its second
    mode the first's conjugate), where the vectors are far enough from parallel; nearer a
    repeated pole (damping ratio -> 1) the Schur basis stays. Either way, the response
    and the refinement's sensitivities are python-control's, and the switch between the
    two is not seen in them."""
    from scipy.linalg import lapack

    from ident.model import (
        _companion_f,
        _conjugate_basis,
        _discrete,
        simulate_sensitivities,
        simulate_states,
    )

    wn, h = 12.55, 1e-3
    a = (1.0, 2 * zeta / wn, 1 / wn**2)
    phi = _discrete(_companion_f(a, h, False) * h, 2)[0]
    balanced = lapack.dgebal(phi, scale=1, permute=0)[0]
    eigen = _conjugate_basis(balanced)
    assert (eigen is not None) == (zeta <= 0.95), "the basis taken"
    if eigen is not None:
        diagonal, v, v_inv, mirrored = eigen
        assert mirrored == {1} and diagonal[1, 1] == diagonal[0, 0].conjugate()
        np.testing.assert_allclose(v @ diagonal @ v_inv, balanced, rtol=0, atol=1e-13)
    t = np.arange(10_001) * h
    u = ramp(t, 0.35, 1.0)
    states = simulate_states(a, h, u)
    own, second = simulate_sensitivities(a, h, u, states=2)
    np.testing.assert_allclose(own, states, rtol=0, atol=1e-14)
    for i, got in enumerate(states):
        plant = control.tf([1.0] + [0.0] * i, list(a[::-1]))
        expected = np.asarray(control.forced_response(plant, T=t, U=u).outputs)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * np.max(np.abs(expected)))
    squared = np.convolve(a, a)
    for i, got in enumerate(second):
        plant = control.tf([1.0] + [0.0] * i, list(squared[::-1]))
        expected = np.asarray(control.forced_response(plant, T=t, U=u).outputs)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * np.max(np.abs(expected)))


def test_real_poles_keep_the_real_schur_recursion() -> None:
    from ident.model import _conjugate_basis

    assert _conjugate_basis(np.array([[0.9, 0.1], [0.0, 0.8]])) is None


def test_the_eigenbasis_never_raises_and_is_the_matrix_s_own() -> None:
    """On any real matrix, under the errstate identification runs in (overflow raises):
    None, or a basis that gives the matrix back with each pair's second mode mirrored."""
    from ident.model import EIGEN_CONDITION_LIMIT, _conjugate_basis

    rng = np.random.default_rng(11)
    rotation = np.array([[0.99, -0.01], [0.01, 0.99]])  # twice, coupled: a defective pair
    odd = [np.zeros((2, 2)), np.array([[1.0, 1.0], [0.0, 1.0]]), np.full((3, 3), 1e300),
           np.array([[0.0, -1e-300], [1e300, 0.0]]), np.array([[0.0, -1.0], [1.0, 0.0]]),
           np.block([[rotation, np.eye(2)], [np.zeros((2, 2)), rotation]])]  # fmt: skip
    drawn = [rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-8, 8, (n, n))
             for n in rng.integers(2, 5, 2000)]  # fmt: skip
    taken = 0
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        for phi in odd + drawn:
            eigen = _conjugate_basis(phi)
            if eigen is None:
                continue
            taken += 1
            diagonal, v, v_inv, mirrored = eigen
            scale = np.max(np.abs(phi))
            back = v @ diagonal @ v_inv
            assert np.max(np.abs(back - phi)) <= 1e-12 * EIGEN_CONDITION_LIMIT * scale
            for i in mirrored:
                assert diagonal[i, i] == diagonal[i - 1, i - 1].conjugate()
    assert taken > 100  # the draws reach the eigenbasis too


@pytest.mark.parametrize("a", [(1.0,), (0.0, 1.0), (1.0, 0.0), (1.0, np.nan), ("x", 1.0)], ids=str)
def test_invalid_coefficients_are_refused(a: tuple) -> None:
    with pytest.raises(ModelError):
        AllPoleModel(a)


def test_simulate_needs_equal_steps() -> None:
    with pytest.raises(ValueError, match="equally spaced"):
        AllPoleModel((1.0, 1.0)).simulate(np.array([0.0, 0.1, 0.3]), np.ones(3))


@pytest.mark.parametrize("pole", [0.999 + 0.001j, 0.73, -0.5 + 0.5j, 0.2j, 0.9995, -0.3])
def test_first_order_recursion_is_scipy_lfilter(pole: complex) -> None:
    """Complex rows, and real rows for a real pole (a real Schur form's own recursion)."""
    from scipy.signal import lfilter

    from ident.model import _solve_in_place

    rng = np.random.default_rng(7)
    real = isinstance(pole, float)
    drive = rng.standard_normal(5001) + (0 if real else 1j) * rng.standard_normal(5001)
    start = 0.4 if real else 0.4 - 0.2j
    expected = lfilter([0.0, 1.0], [1.0, -pole], drive, zi=[start])[0]
    x = np.concatenate(([start], drive[:-1]))  # x_0, then x_(k+1) takes drive_k
    got = _solve_in_place(pole, x)
    assert got is x and got[0] == start
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))


@pytest.mark.parametrize("path", ["cascade", "squared"])
def test_sensitivities_of_an_order_3_model_match_python_control(path: str) -> None:
    """The refinement's sensitivities s^i / A(s)^2 u, i = 0..3, for an order-3 drive (a
    valve lag at 60 rad/s on the paper's design pair): as the refinement takes them (1/A(s)
    run twice in one simulation) and as A(s)^2's own companion states. A(s)^2 has every
    pole twice and its states span ten decades, where an unbalanced Schur form lost 4
    digits (2.5e-9 of the response); python-control's direct recursion is good to 1e-13."""
    from ident.model import simulate_sensitivities, simulate_states

    wn, zeta = 12.55, 0.7
    a = np.convolve([1.0, 1 / 60.0], [1.0, 2 * zeta / wn, 1 / wn**2])
    squared = tuple(np.convolve(a, a))
    t = np.arange(10_001) * 1e-3
    u = ramp(t, 0.35, 1.0)
    if path == "cascade":
        own, states = simulate_sensitivities(tuple(a), 1e-3, u, states=3)
        np.testing.assert_allclose(own, simulate_states(tuple(a), 1e-3, u), rtol=0, atol=1e-14)
    else:
        states = simulate_states(squared, 1e-3, u, states=4)
    assert states.shape == (4, t.size)
    for i, got in enumerate(states):
        plant = control.tf([1.0] + [0.0] * i, list(squared[::-1]))  # s^i / A(s)^2
        expected = np.asarray(control.forced_response(plant, T=t, U=u).outputs)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * np.max(np.abs(expected)))


def test_a_model_beyond_double_precision_is_refused_without_lapack_on_stderr(capfd) -> None:
    """A pole at 1e300 rad/s overflows the discretisation: a ValueError for the caller to
    handle, and nothing printed (LAPACK's own check writes its complaint to the process's
    stdout, past Python, which the balancing step once let through)."""
    from ident.model import simulate_states

    with pytest.raises(ValueError, match="infs or NaNs"):
        simulate_states((1.0, 1e-300), 1e-3, np.linspace(0.0, 1.0, 100))
    assert capfd.readouterr() == ("", "")


def test_stability_up_to_order_4_is_hurwitz_and_agrees_with_the_roots() -> None:
    """numpy's roots judge every draw whose poles are clear of the imaginary axis; the
    marginal ones, where computed roots sit at +-1e-17, by construction."""
    rng = np.random.default_rng(3)
    judged = 0
    for _ in range(6000):
        k = int(rng.integers(2, 6))  # orders 1 to 4
        signs = rng.choice([-1.0, 1.0], size=k) if rng.random() < 0.5 else np.ones(k)
        a = tuple(signs * 10 ** rng.uniform(-3, 3, size=k))
        roots = np.roots(a[::-1])
        if np.max(roots.real) > -1e-9 * np.max(np.abs(roots)) and np.all(roots.real < 0):
            continue  # too close to the axis for the roots to be the judge
        judged += 1
        assert AllPoleModel(a).is_stable() is bool(np.all(roots.real < 0)), a
    assert judged > 5000
    assert not AllPoleModel((1.0, 0.0, 1.0)).is_stable()  # poles at +-j: marginal, not stable
    assert AllPoleModel((-2.0, -3.0, -1.0)).is_stable()  # -(s + 1)(s + 2)
    assert not AllPoleModel((1.0, 1.0, 1.0, 1.0)).is_stable()  # (s + 1)(s^2 + 1)
    assert not AllPoleModel((4.0, 1.0, 5.0, 1.0, 1.0)).is_stable()  # (s^2 + s + 4)(s^2 + 1)
    assert AllPoleModel((4.0, 1.000001, 5.0, 1.0, 1.0)).is_stable() is bool(
        np.all(np.roots([1.0, 1.0, 5.0, 1.000001, 4.0]).real < 0)
    )
