"""The truncation condition (16): has the record settled, and if not, how long must it be."""

from __future__ import annotations

import numpy as np

from ident import moments as mom
from ident.errors import NotSettledError
from ident.inputs import InputFacts, InputKind
from ident.model import AllPoleModel
from ident.preprocess import deficit_moments

EXTRAPOLATE_LIMIT = 0.1
"""The refined method accepts a tail that changes the moment coefficients by up to this."""


def tail_remainder(
    model: AllPoleModel,
    m: np.ndarray,
    p: np.ndarray,
    x_final: float,
    y_final: float,
    ts: np.ndarray,
    weights: np.ndarray,
    y_model: np.ndarray,
    tail: slice,
) -> tuple[float, np.ndarray]:
    """Eq. (16) for the chosen model: what its own response beyond t_n would change.

    Two things are cut off: the deficit beyond t_n, and the part of the deficit still in the
    tail window, which biases y(inf). The model's moments to infinity (the recursion read
    backwards) minus its moments to t_n (its simulated response) give the first; its final
    value minus its mean over the tail window the second. Corrected by both, the record's
    moments give the coefficients of an uncut record, returned with the largest relative
    change.
    """
    n = model.order
    a = np.asarray(model.a)
    full = mom.model_moments(a, p, y_final, n)
    cut = mom.moments(ts, y_final - y_model, n, weights, head=y_final)
    y_bias = y_final - float(np.mean(y_model[tail]))
    ones = mom.moments(ts, np.ones_like(ts), n, weights, head=1.0)
    m_uncut = m[:n] + (full - cut) + y_bias * ones
    a_uncut = mom.coefficients(m_uncut, p, x_final, y_final + y_bias, n)
    return float(np.max(np.abs(a_uncut[1:] - a[1:]) / np.abs(a[1:]))), a_uncut


def required_length(
    model: AllPoleModel,
    inp: InputFacts,
    ts: np.ndarray,
    xs: np.ndarray,
    h: float,
    tail_window_s: float | None,
    tolerance: float,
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
        else:
            x = np.interp(t, ts, xs, right=x_final)
        y = model.simulate(t, x)
        width = 0.1 * (t[-1] - ramp_end) if tail_window_s is None else tail_window_s
        y_final = float(np.mean(y[t >= t[-1] - width]))
        w = weights_cache.setdefault(samples, mom.simpson_weights(samples, h))
        m, p = deficit_moments(t, y, x, w, inp, x_final, y_final, n)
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
