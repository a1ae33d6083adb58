"""The moment integrals and the coefficient recursion of the paper, eqs. (6)-(17) and (30).

With the deficits e_y(t) = y(inf) - y(t) and e_x(t) = x(inf) - x(t), and the moments

    m_j = integral_0^t_n e_y(t) t^j / j! dt,    p_j = integral_0^t_n e_x(t) t^j / j! dt,

eq. (13) with the substitution (12) reads, for k >= 1,

    a_k = ( sum_{i=0}^{k-1} (-1)^(k+i+1) a_i m_(k-1-i)  +  (-1)^k p_(k-1) ) / y(inf),

and a_0 = x(inf) / y(inf) (eq. 6). One set of moments m_0..m_(K-1) gives a_0..a_K, so every
order of the ladder comes from the same integrals: the order-n model is a_0..a_n.

Where the code departs from the printed discretised forms (18)-(26), it follows (17) and (30):

- (24)-(26) print t^k/(k-1)!; the integrand of (17) is t^(k-1)/(k-1)!, and, like (19)-(22),
  they need the Simpson factor h/3. Here the weights carry h/3 for both sums alike.
- (26) sums the even interior points to [n/2] (it would count t_n twice); the bound is
  [n/2] - 1, as in (22).
- (18)-(26) need an even number of intervals n. An odd count ends with Simpson's 3/8 rule over
  the last three intervals, which has the same order of accuracy (``simpson_weights``).
- The record's first sample after the ramp start may lie up to one step after t = 0; that
  first piece is integrated exactly for a linear deficit (``_head_moments``) rather than
  dropped.
"""

from __future__ import annotations

from math import factorial

import numpy as np


def simpson_weights(n_samples: int, h: float) -> np.ndarray:
    """Composite Simpson weights on ``n_samples`` equally spaced points, step ``h``.

    An even number of intervals takes the 1/3 rule throughout; an odd number takes the
    1/3 rule up to the last three intervals and the 3/8 rule over those. Both are exact for
    cubics, so the result is of order h^4 either way.
    """
    intervals = n_samples - 1
    if intervals < 1:
        raise ValueError(f"Simpson's rule needs at least 2 samples, got {n_samples}")
    w = np.zeros(n_samples)
    if intervals == 1:
        w[:] = h / 2
        return w
    even_end = intervals if intervals % 2 == 0 else intervals - 3
    if even_end > 0:
        w[0 : even_end + 1 : 2] += 2 * h / 3
        w[1:even_end:2] += 4 * h / 3
        w[0] -= h / 3
        w[even_end] -= h / 3
    if intervals % 2 == 1:
        w[even_end : even_end + 4] += np.array([1, 3, 3, 1]) * (3 * h / 8)
    return w


def moments(
    t_s: np.ndarray, deficit: np.ndarray, count: int, weights: np.ndarray, head: float
) -> np.ndarray:
    """m_j = integral_0^t_n deficit(t) t^j/j! dt for j = 0..count-1.

    ``t_s`` starts at ``t_s[0]`` in [0, h); ``head`` is the deficit at t = 0, so the piece
    [0, t_s[0]] is added for a deficit linear across it.
    """
    powers = np.empty((count, t_s.size))
    powers[0] = 1.0
    for j in range(1, count):
        powers[j] = powers[j - 1] * t_s / j
    # Elementwise, not `@`: threaded BLAS wake-up costs more than this arithmetic.
    body = (powers * (weights * deficit)).sum(axis=1)
    return body + _head_moments(float(t_s[0]), head, float(deficit[0]), count)


def _head_moments(t_a: float, e0: float, e_a: float, count: int) -> np.ndarray:
    j = np.arange(count)
    fact = np.array([factorial(k) for k in range(count)], dtype=float)
    return e0 * t_a ** (j + 1) / (fact * (j + 1)) + (e_a - e0) * t_a ** (j + 1) / (fact * (j + 2))


def ramp_input_moments(ramp_time_s: float, x_final: float, count: int) -> np.ndarray:
    """p_j for the ramp-to-hold input (27), eq. (30): x(inf) tau^(j+1) / (j+2)!.

    ``tau = 0`` (the step) gives zeros: a step has no input deficit after t = 0.
    """
    return np.array([x_final * ramp_time_s ** (j + 1) / factorial(j + 2) for j in range(count)])


def coefficients(
    m: np.ndarray, p: np.ndarray, x_final: float, y_final: float, order: int
) -> np.ndarray:
    """a_0..a_order by eq. (6) and the recursion (13); needs m, p up to index order-1."""
    a = np.empty(order + 1)
    a[0] = x_final / y_final
    for k in range(1, order + 1):
        acc = (-1) ** k * p[k - 1]
        for i in range(k):
            acc += (-1) ** (k + i + 1) * a[i] * m[k - 1 - i]
        a[k] = acc / y_final
    return a


def model_moments(a: np.ndarray, p: np.ndarray, y_final: float, count: int) -> np.ndarray:
    """The infinite-horizon moments m_0..m_(count-1) of the model ``a`` for input moments p.

    The recursion read backwards: the i = 0 term of the k-th equation holds m_(k-1). Used to
    measure what the record's end cuts off (eq. 16).
    """
    a_ext = np.zeros(count + 1)
    a_ext[: min(a.size, count + 1)] = a[: count + 1]
    m = np.empty(count)
    for k in range(1, count + 1):
        rest = y_final * a_ext[k] - (-1) ** k * p[k - 1]
        for i in range(1, k):
            rest -= (-1) ** (k + i + 1) * a_ext[i] * m[k - 1 - i]
        m[k - 1] = rest * (-1) ** (k + 1) / a_ext[0]
    return m


def held_input_moments(t_s: np.ndarray, deficit: np.ndarray, count: int) -> np.ndarray:
    """p_j for an input held between samples (zero-order hold), exactly: the deficit
    e_k is constant over [t_k, t_(k+1)), so each interval adds
    e_k (t_(k+1)^(j+1) - t_k^(j+1)) / (j+1)!. ``t_s`` starts at the input's start (0)."""
    out = np.empty(count)
    powers = t_s.copy()
    for j in range(count):
        out[j] = float(np.sum(deficit[:-1] * np.diff(powers))) / factorial(j + 1)
        powers = powers * t_s
    return out
