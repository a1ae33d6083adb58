"""The paper's order rule, made precise.

The paper stops at order n "when significantly smaller values of the coefficients of a
higher degree are obtained". Raw sizes cannot be compared across degrees: a_k carries the
unit s^k, so rescaling time changes their ratios at will. What makes a coefficient
significant is what it does to the response. The rule here:

    Starting from the lowest stable order n, move to the next higher stable order m that
    leaves at most ``threshold`` of the order-n model's misfit ||y - y_n|| (default 0.5: the
    added coefficients must halve what is left unexplained); stop when there is none.
    Unstable orders are stepped over: truncating an underdamped system's coefficients often
    gives an unstable intermediate model on the way to the right one.

On a noise-free record of a true order-n system the order-n misfit is numerical residue and
the step to n + 1 gains nothing, so the rule stops at n; on a noisy record it stops where
the misfit reaches the noise. As a second view the ladder carries the dimensionless ratio
r_n = a_(n+1) a_(n-1) / a_n^2 of each rung: it compares a_(n+1) with the geometric
continuation a_n^2 / a_(n-1) of the sequence, is unchanged by scaling time or gain, stays
below 1 for real-rooted polynomials (Newton's inequalities) and is near 0 when a_(n+1) is
only residue.

Noise: on a noisy record every model's misfit carries the noise, so the ratios above tend to
1 and the rule would stop too early. When the record has samples before the ramp, their
spread gives the noise level sigma; the rule then compares the misfits in excess of the
noise, sqrt(e^2 - e_noise^2) with e_noise = sigma sqrt(N) / ||y - mean||, and stops at the
first order whose misfit is what noise alone would leave (e^2 within two standard errors of
e_noise^2, the errors of a chi-square estimate from N record and n_pre noise samples).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


def significance(a: Sequence[float], n: int) -> float:
    """r_n for the coefficient ladder ``a`` (which must hold a_0..a_(n+1))."""
    return float(a[n + 1] * a[n - 1] / a[n] ** 2)


@dataclass(frozen=True)
class NoiseFloor:
    """The misfit noise alone leaves, and how sure that figure is."""

    misfit: float
    """e_noise = sigma sqrt(N) / ||y - mean||."""
    rel_error: float
    """Standard error of e^2 / e_noise^2 for a noise-only misfit: sqrt(2/N + 2/n_pre)."""

    def is_noise(self, misfit: float) -> bool:
        return misfit**2 <= self.misfit**2 * (1 + NOISE_SIGMAS * self.rel_error)

    def excess(self, misfit: float) -> float:
        return math.sqrt(max(misfit**2 - self.misfit**2, 0.0))


NOISE_SIGMAS = 2.0
NO_NOISE = NoiseFloor(0.0, 0.0)


def choose_order(
    misfits: Sequence[float | None], threshold: float, noise: NoiseFloor = NO_NOISE
) -> int | None:
    """The order by the rule above; ``misfits[n-1]`` is order n's ||y - y_n|| / ||y - mean||,
    None where the model is unstable. None when no order is stable.

    Returns the last order when every step gains: pass one order beyond the maximum, and
    a result beyond it says a higher maximum may be needed.
    """
    stable = {n: e for n, e in enumerate(misfits, start=1) if e is not None}
    if not stable:
        return None
    excess = {n: noise.excess(e) for n, e in stable.items()}
    n = min(stable)
    while True:
        if noise.misfit > 0 and noise.is_noise(stable[n]):
            return n
        gains = [m for m, e in excess.items() if m > n and e <= threshold * excess[n]]
        if not gains:
            return n
        n = min(gains)
