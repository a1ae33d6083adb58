"""Output-error refinement of the moment estimate, its covariance, and the Cramer-Rao bound.

The moment method weights the noisy tail by t^k / k!, so under noise its a_2..a_n are far
from the best an unbiased estimator can do. Minimising the output error ||y - y(theta)||^2
instead is the maximum-likelihood estimate for white Gaussian noise, which reaches the
Cramer-Rao bound asymptotically. Gauss-Newton, started from the moment estimate:

    y(theta)        response of 1/A(s) to the input delayed by Td (exact for the
                    record's inter-sample behaviour, ``ident.model.simulate_states``)
    dy/da_i         = -s^i / A(s)^2 u  : 1/A(s) run twice, in the same simulation
    dy/dTd          = -y'              : a state of the model's own simulation

so one iteration costs one linear simulation of 2n states, whatever the order. A step that
would leave A(s) non-Hurwitz (or make a coefficient non-positive) is halved until it does not;
a step that does not lower the cost is halved too. The covariance is sigma^2 (J^T J)^-1 with
sigma^2 from the residual; ``crlb`` is the same Fisher information for a given model and noise
level.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ident.model import AllPoleModel, Hold, delayed_samples, simulate_sensitivities

MAX_ITERATIONS = 40
MAX_HALVINGS = 30
MIN_STEP = 1e-13
"""A step below this share of every parameter changes nothing in double precision."""
REL_TOL = 1e-13
COST_TOL = 1e-7
"""Stop when a step lowers the cost by less than this share: with N samples the parameters
are then within about sqrt(COST_TOL N) of their standard errors' 3% of the minimum."""
ROUND_OFF = 1e-12
"""Relative output error that counts as exact (simulation and sampling round-off)."""


@dataclass(frozen=True)
class Refined:
    a: tuple[float, ...]
    delay_s: float
    rss: float
    """Sum of squared output errors at the estimate."""
    covariance: np.ndarray
    """Of (a_0, ..., a_n[, Td]), from the residual's variance."""
    iterations: int
    converged: bool
    samples: int
    response: np.ndarray = field(repr=False, compare=False)
    """y(theta) at the estimate over the whole model grid, offset included: the fit's own
    last simulation, so the ladder need not simulate it again."""
    rate: np.ndarray = field(repr=False, compare=False)
    """y' at the estimate, the same way (what a dead time's sensitivity would be)."""
    jacobian: np.ndarray = field(repr=False, compare=False)
    """dy/dtheta at the estimate on the fitted samples, one column per parameter."""

    @property
    def parameters(self) -> int:
        return self.covariance.shape[0]

    @property
    def has_delay(self) -> bool:
        return self.parameters > len(self.a) + (self.offset is not None)

    rss_floor: float = 0.0
    """Below this the RSS is round-off (a noise-free record): orders that reach it tie."""
    offset: float | None = None
    """The fitted output offset, when it was a parameter (last in the covariance)."""

    def criteria(self) -> tuple[float, float]:
        """(AIC, BIC) for Gaussian errors: N ln(RSS/N) + 2p and + p ln N."""
        n, p = self.samples, self.parameters
        base = n * np.log(max(self.rss, self.rss_floor, np.finfo(float).tiny) / n)
        return float(base + 2 * p), float(base + p * np.log(n))


def response_and_jacobian(
    a: np.ndarray,
    h: float,
    u: np.ndarray,
    delay_s: float | None,
    offset: float | None = None,
    hold: Hold = "foh",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """y(theta), dy/dtheta and y': one column per a_i, then Td if ``delay_s`` is not None,
    then the output offset if ``offset`` is not None; y' (free from the model's own
    simulation) is what a dead time's column would be, kept for ``delay_likelihood_ratio``."""
    td = delay_s or 0.0
    n = a.size - 1
    own, sens = simulate_sensitivities(a, h, u, states=min(2, n), hold=hold, delay_s=td)
    y = own[0]
    cols = [-sens[i] for i in range(n + 1)]
    dy = own[1] if n >= 2 else (delayed_samples(u, h, td, hold) - a[0] * y) / a[1]
    if delay_s is not None:
        cols.append(-dy)
    if offset is not None:
        y = y + offset
        cols.append(np.ones_like(y))
    return y, np.column_stack(cols), dy


def _gram(J: np.ndarray, e: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """J^T J and J^T e by elementwise sums: BLAS's thread pool costs more than it saves here."""
    p = J.shape[1]
    cols = np.ascontiguousarray(J.T)  # the columns as rows: the products read them in order
    G = np.empty((p, p))
    for i in range(p):
        for j in range(i, p):
            G[i, j] = G[j, i] = float(np.sum(cols[i] * cols[j]))
    g = None if e is None else np.array([float(np.sum(cols[i] * e)) for i in range(p)])
    return G, g


def _admissible(a: np.ndarray, delay_s: float | None) -> bool:
    if not np.all(np.isfinite(a)) or np.any(a <= 0) or (delay_s is not None and delay_s < 0):
        return False
    return bool(np.all(np.roots(a[::-1]).real < 0))


def refine(
    a_start: tuple[float, ...],
    h: float,
    u: np.ndarray,
    y: np.ndarray,
    j0: int,
    *,
    delay: bool = False,
    delay_start_s: float = 0.0,
    offset_start: float | None = None,
    hold: Hold = "foh",
) -> Refined:
    """Gauss-Newton on ||y - y(theta)[j0:]||^2 from ``a_start`` (and ``delay_start_s``).

    ``u`` is the model input over the whole record (at rest before the ramp), ``y`` the
    response from sample ``j0`` on. With ``offset_start`` the output offset is a parameter
    too (``y`` then raw, the offset not removed): one noisy sample before a ramp is a poor
    offset, and a biased offset biases a_0. Raises ``FloatingPointError`` or
    ``np.linalg.LinAlgError`` when the problem is degenerate: the caller falls back.
    """
    a = np.asarray(a_start, dtype=float)
    td: float | None = delay_start_s if delay else None
    c = offset_start
    span = max(float(np.max(np.abs(y))), np.finfo(float).tiny)
    scale = np.abs(
        np.concatenate(
            [a, [max(delay_start_s, h)] if delay else [], [span] if c is not None else []]
        )
    )
    n_a = a.size
    yhat, J, rate = response_and_jacobian(a, h, u, td, c, hold)
    e = y - yhat[j0:]
    cost = float(np.sum(e * e))
    floor = float(np.sum(y * y)) * ROUND_OFF**2
    converged = False
    it = 0
    for it in range(1, MAX_ITERATIONS + 1):  # noqa: B007 - reported after the loop
        Js = J[j0:] * scale
        G, g = _gram(Js, e)
        assert g is not None
        step = _gauss_newton_step(G, g) * scale
        # The Gauss-Newton model predicts a cost reduction of g.delta / 2: below the
        # tolerance there is nothing left to gain but round-off.
        if 0.5 * float(g @ (step / scale)) <= COST_TOL * cost or cost <= floor:
            converged = True  # nothing left but round-off (or the noise: at the minimum)
            break
        lam = 1.0
        relative = float(np.max(np.abs(step) / scale))
        for _ in range(MAX_HALVINGS):
            if lam * relative < MIN_STEP:
                break  # steps this small no longer change the fit: at the minimum
            a_new = a + lam * step[:n_a]
            # A dead time is projected onto Td >= 0 rather than halved towards it.
            td_new = None if td is None else max(td + lam * step[n_a], 0.0)
            c_new = None if c is None else c + lam * step[-1]
            if _admissible(a_new, td_new):
                try:
                    y_new, J_new, rate_new = response_and_jacobian(a_new, h, u, td_new, c_new, hold)
                except (FloatingPointError, np.linalg.LinAlgError):
                    lam *= 0.5  # a step into numerically wild territory: shorter
                    continue
                e_new = y - y_new[j0:]
                cost_new = float(np.sum(e_new * e_new))
                if cost_new <= cost:
                    break
            lam *= 0.5
        else:
            lam = 0.0
        if lam * relative < MIN_STEP:
            converged = True
            break  # no step lowers the cost: at the minimum to working precision
        change = float(np.max(np.abs(lam * step) / scale))
        a, td, c, J, e, improvement = a_new, td_new, c_new, J_new, e_new, cost - cost_new
        yhat, rate = y_new, rate_new
        cost = cost_new
        if change < REL_TOL or improvement <= COST_TOL * cost:
            converged = True
            break
    n_samples = y.size
    p = J.shape[1]
    sigma2 = cost / max(n_samples - p, 1)
    G, _ = _gram(J[j0:])
    cov = sigma2 * np.linalg.inv(G)
    floor = float(np.sum((y - (c or 0.0)) ** 2)) * ROUND_OFF**2
    return Refined(tuple(float(v) for v in a), float(td or 0.0), cost, cov, it,
                   converged or it < MAX_ITERATIONS, n_samples, yhat, rate, J[j0:], floor,
                   None if c is None else float(c))  # fmt: skip


def delay_likelihood_ratio(fit: Refined, y: np.ndarray, j0: int) -> float:
    """What a dead time would gain at the no-delay ``fit``, before fitting it: the
    likelihood-ratio statistic N ln(RSS / RSS_delay) that one Gauss-Newton step with the
    dead time's column (-y') added predicts (the score test). 0 when the cost does not fall
    as Td grows from 0 (Td = 0 is then the constrained optimum, locally), or when the fit is
    at the round-off floor (a noise-free record: nothing is left for a dead time to explain,
    and the derivative's sign there is round-off). ``y`` and ``j0`` as ``refine`` took them."""
    if fit.has_delay:
        raise ValueError("the score test is taken at a fit without a dead time")
    if fit.rss <= fit.rss_floor:
        return 0.0
    e = y - fit.response[j0:]
    column = -fit.rate[j0:]
    if float(np.sum(e * column)) <= 0.0:
        return 0.0
    # The Gram matrix with the column added holds the fit's own as its leading block.
    G, g = _gram(np.column_stack((fit.jacobian, column)), e)
    assert g is not None
    p = fit.jacobian.shape[1]
    with_delay = float(g @ _gauss_newton_step(G, g))
    without = float(g[:p] @ _gauss_newton_step(G[:p, :p], g[:p]))
    rss = float(np.sum(e * e))
    gain = min(max(with_delay - without, 0.0) / rss, 1.0 - 1e-16)
    return float(-e.size * np.log1p(-gain))


def _gauss_newton_step(G: np.ndarray, g: np.ndarray) -> np.ndarray:
    """G^-1 g, solved with the columns scaled to unit length (G's diagonal to 1) and a
    touch of damping, so parameters of very different sizes solve alike."""
    d = np.sqrt(np.diag(G))
    d[d == 0] = 1.0
    return np.linalg.solve(G / np.outer(d, d) + 1e-12 * np.eye(d.size), g / d) / d


def crlb(
    model: AllPoleModel,
    t_s: np.ndarray,
    u: np.ndarray,
    noise_std: float,
    delay_s: float | None = None,
    offset: bool = True,
    hold: Hold = "foh",
) -> np.ndarray:
    """Cramer-Rao bound (covariance) for (a_0, ..., a_n[, Td][, offset]) from white Gaussian
    noise of ``noise_std`` on the response to ``u`` at the equally spaced ``t_s``, from rest,
    the input ``hold`` between samples. ``offset=True`` counts the output offset as unknown."""
    t = np.asarray(t_s, dtype=float)
    h = float(t[1] - t[0])
    a = np.asarray(model.a)
    u = np.asarray(u, dtype=float)
    _, J, _ = response_and_jacobian(a, h, u, delay_s, 0.0 if offset else None, hold)
    G, _ = _gram(J)
    return noise_std**2 * np.linalg.inv(G)


def derived_std(a: tuple[float, ...], cov: np.ndarray) -> dict[str, float | None]:
    """Standard errors of K, T_eq, wn and zeta by the delta method."""
    a0, a1 = a[0], a[1]
    n = len(a)
    C = cov[:n, :n]

    def std(grad: np.ndarray) -> float:
        return float(np.sqrt(max(grad @ C @ grad, 0.0)))

    out: dict[str, float | None] = {}
    g = np.zeros(n)
    g[0] = -1 / a0**2
    out["K"] = std(g)
    # The equivalent lag a_1/a_0 + Td: a dead time adds to the lag one for one.
    g = np.zeros(cov.shape[0])
    g[0], g[1] = -a1 / a0**2, 1 / a0
    if g.size > n:
        g[n] = 1.0
    out["T_eq_s"] = float(np.sqrt(max(g @ cov @ g, 0.0)))
    if n == 3:
        a2 = a[2]
        wn = np.sqrt(a0 / a2)
        g = np.array([wn / (2 * a0), 0.0, -wn / (2 * a2)])
        out["wn_rad_s"] = std(g)
        zeta = a1 / (2 * np.sqrt(a0 * a2))
        g = np.array([-zeta / (2 * a0), zeta / a1, -zeta / (2 * a2)])
        out["zeta"] = std(g)
    else:
        out["wn_rad_s"] = out["zeta"] = None
    return out
