"""The truncation condition (16): has the record settled, and if not, how long must it be."""

from __future__ import annotations

from math import factorial

import numpy as np

from ident import moments as mom
from ident.errors import NotSettledError
from ident.inputs import InputFacts, InputKind
from ident.model import AllPoleModel, Hold
from ident.preprocess import deficit_moments
from ident.stats import fit_line

EXTRAPOLATE_LIMIT = 0.1
"""The refined method accepts a tail that changes the moment coefficients by up to this."""


def tail_remainder(
    model: AllPoleModel,
    m: np.ndarray,
    p: np.ndarray,
    x_final: float,
    y_final: float,
    ts: np.ndarray,
    y_model: np.ndarray,
    end_state: np.ndarray,
    tail: slice,
    noise_std: float,
) -> tuple[float, float, np.ndarray]:
    """Eq. (16) for the chosen model: what its own response beyond t_n would change, and
    how much of that the noise alone could make.

    Two things are cut off: the deficit beyond t_n, and the part of the deficit still in the
    tail window, which biases y(inf). The first is integrated exactly from the model's state
    at t_n (``_beyond``: no quadrature error enters, so a settled noise-free record passes
    at any tolerance); the second is the model's final value minus its mean over the tail
    window. Corrected by both, the record's moments give the coefficients of an uncut
    record: (the largest relative change, the same for a y(inf) off by two standard errors
    of the tail window's mean, the uncut coefficients).
    """
    n = model.order
    a = np.asarray(model.a)
    t_n = float(ts[-1])
    y_bias = y_final - float(np.mean(y_model[tail]))
    ones = np.array([t_n ** (j + 1) / factorial(j + 1) for j in range(n)])  # exact
    m_uncut = m[:n] + _beyond(a, end_state, y_final, t_n, n) + y_bias * ones
    a_uncut = mom.coefficients(m_uncut, p, x_final, y_final + y_bias, n)
    remainder = float(np.max(np.abs(a_uncut[1:] - a[1:]) / np.abs(a[1:])))
    window = ts[tail]
    delta = 2.0 * noise_std / np.sqrt(max(window.size, 1))
    a_noise = mom.coefficients(m[:n] + delta * ones, p, x_final, y_final + delta, n)
    noise = float(np.max(np.abs(a_noise[1:] - a[1:]) / np.abs(a[1:])))
    return remainder, noise, a_uncut


def _beyond(a: np.ndarray, state: np.ndarray, y_final: float, t_n: float, count: int) -> np.ndarray:
    """int_(t_n)^inf (y(inf) - y(t)) t^j / j! dt for j < count, exactly: the deficit's state
    e = (y(inf) - y, -y', ...) at t_n obeys e' = A e, and int_0^inf tau^k / k! e^(A tau) dtau
    = (-A)^-(k+1), with (tau + t_n)^j / j! expanded binomially."""
    n = a.size - 1
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -a[:-1] / a[-1]
    eps = -np.asarray(state, dtype=float)
    eps[0] += y_final
    firsts = []
    v = eps
    for _ in range(count):
        v = np.linalg.solve(-A, v)
        firsts.append(float(v[0]))
    return np.array([
        sum(t_n ** (j - k) / factorial(j - k) * firsts[k] for k in range(j + 1))
        for j in range(count)
    ])  # fmt: skip


def tail_noise(y: np.ndarray, t: np.ndarray, tail: slice, noise_rms: float | None) -> float:
    """The response's noise: measured before the ramp if it can be, else the spread of the
    tail window about its straight-line trend."""
    if noise_rms is not None:
        return noise_rms
    tt, yt = t[tail], y[tail]
    if yt.size < 3:
        return 0.0
    return float(np.std(fit_line(tt, yt).residuals, ddof=2))


def required_length(
    model: AllPoleModel,
    inp: InputFacts,
    ts: np.ndarray,
    xs: np.ndarray,
    h: float,
    tail_window_s: float | None,
    tolerance: float,
    hold: Hold = "foh",
) -> float | None:
    """The shortest record (after the ramp start) of the model's own response that passes (16).

    Records of growing length are simulated from the model, with the input held at its
    final value, and identified the same way; None if even a very long one would not pass.
    """
    n = model.order
    x_final = inp.change
    ramp_end = inp.ramp_time_s or 0.0
    weights_cache: dict[int, np.ndarray] = {}

    def identified(length: float) -> np.ndarray:
        samples = int(length / h) + 1
        t = h * np.arange(samples)
        if inp.kind is InputKind.RAMP:
            x = x_final * (np.clip(t / ramp_end, 0.0, 1.0) if ramp_end > 0 else np.ones(t.size))
        elif hold == "zoh":  # the recorded staircase, then held at its final value
            x = np.concatenate((xs[:samples], np.full(max(samples - xs.size, 0), x_final)))
        else:
            x = np.interp(t, ts, xs, right=x_final)
        y = model.simulate(t, x, hold)
        width = 0.1 * (t[-1] - ramp_end) if tail_window_s is None else tail_window_s
        y_final = float(np.mean(y[t >= t[-1] - width]))
        w = weights_cache.setdefault(samples, mom.simpson_weights(samples, h))
        m, p = deficit_moments(t, y, x, w, inp, x_final, y_final, n, hold)
        return mom.coefficients(m, p, x_final, y_final, n)

    # The reference: a record long enough for the tail to fade to e^-40, so the sampling's
    # own discretisation error is not mistaken for truncation.
    longest = max(ramp_end + 40 * model.slowest_time_constant_s(), float(ts[-1]))
    if longest / h > 2_000_000:
        return None
    reference = identified(longest)
    # Not monotonic in the length (the cut tail and the biased y(inf) can cancel): take the
    # length after which the error stays below the limit.
    required = longest
    length = longest
    while length > ts[-1]:
        err = np.max(np.abs(identified(length)[1:] / reference[1:] - 1))
        if err > tolerance:
            break
        required = length
        length /= 1.05
    return required


def not_settled(
    remainder: float,
    tolerance: float,
    end_s: float,
    required_s: float | None,
    estimated: bool = True,
) -> NotSettledError:
    if required_s is not None:
        ask = (
            f"record at least {required_s:.3g} s after the ramp start "
            f"({required_s - end_s:.3g} s longer)"
        )
    elif estimated:
        ask = "the model identified so far does not settle within a usable record length"
    else:
        ask = "record longer"
    return NotSettledError(
        f"the response has not settled: the record ends {end_s:.3g} s after the ramp start "
        f"and the cut-off tail still changes the coefficients by {100 * remainder:.2g}% "
        f"(limit {100 * tolerance:.2g}%); {ask}",
        required_s=required_s,
    )
