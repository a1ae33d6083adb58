"""The ladder of orders: one model per order from one set of moments, the paper's order
rule over them, and the output-error refinement of every order with BIC and a dead time."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ident import refine as ref
from ident.errors import ModelError
from ident.fit import Fit, fit_metrics
from ident.model import AllPoleModel, simulate_with_end_state
from ident.order import NO_NOISE, NoiseFloor, choose_order, significance
from ident.preprocess import Prepared
from ident.results import Rung, Uncertainty

DELAY_BIC_MARGIN = 10.0
"""A dead time is kept only when it lowers BIC by this much (strong evidence)."""
DELAY_SCREEN = 0.25
"""The dead time is fitted only when the score test at Td = 0 predicts at least this share
of the likelihood ratio the margin needs (margin + ln N: 4.8 at N = 10,000). The score and
likelihood-ratio statistics agree asymptotically; without a dead time the score exceeds 4.8
with 1.4 % probability (one-sided chi-square), where the sign test before it ran a delay fit
(a sixth of the refinement's time) on half of all records (tests/test_refine.py: 0 and 21
of 40)."""


@dataclass(frozen=True)
class Refinement:
    ladder: tuple[Rung, ...]
    model: AllPoleModel
    delay_s: float
    fit: Fit
    y_model: np.ndarray
    uncertainty: Uncertainty
    offset: float


def refine_ladder(
    rungs: list[Rung],
    moment_choice: Rung,
    prep: Prepared,
    order: int | None,
    warnings: list[str],
    noise_std: float | None = None,
) -> Refinement | None:
    """Refine every order from its moment rung (an unstable rung starts from the order
    below with a fast pole added) over the whole record, with the output offset as a
    parameter when the baseline is fitted; take the lowest BIC (or the fixed order), then
    try a dead time. None, with a warning, if the refinement fails: the moment result
    stands."""
    h, u_model, y, hold = prep.h, prep.u_model, prep.y, prep.hold
    offset_start = prep.y_offset if prep.baseline == "fit" else None

    def fit(start: tuple[float, ...], **kw: Any) -> ref.Refined:
        return ref.refine(start, h, u_model, y, prep.lead, offset_start=offset_start,
                          hold=hold, **kw)  # fmt: skip

    try:
        results: dict[int, ref.Refined] = {}
        fixed: ref.Refined | None = None
        usable = order is not None and rungs[order - 1].stable
        if usable and order > 1 and _unseen_pole(rungs[order - 1].a, h):
            usable = False  # its fit would be suspicious: the ladder from below at once
        if usable:
            # A fixed order with a usable moment start needs no other order refined, unless
            # its fit is far from the noise: then the moment start may have led to a local
            # minimum, and the ladder from below gives the nested starts.
            try:
                fixed = fit(rungs[order - 1].a)
            except (FloatingPointError, np.linalg.LinAlgError):
                fixed = None
            if fixed is not None and not _suspicious(fixed, noise_std, h):
                results[order] = fixed
        previous: tuple[float, ...] | None = None
        for rung in rungs if not results else []:
            start = _start(rung, previous, h)
            if start is None:
                continue
            if fixed is not None and rung.order == order:
                results[order] = fixed  # its fit from this same start, done above
            else:
                try:
                    results[rung.order] = fit(start)
                except (FloatingPointError, np.linalg.LinAlgError):
                    continue  # over-parameterised for these data: this order is out
            _nested_restart(results, rung.order, fit, h)
            previous = results[rung.order].a
            if order is None and results[rung.order].rss <= results[rung.order].rss_floor:
                break  # at the round-off floor: a higher order can only tie, and BIC then
                # takes the lower one (a noise-free record)
            if order is not None and rung.order >= order:
                break  # the orders above a fixed one are not needed
            below = results.get(rung.order - 1)
            turned_up = below is not None and (
                results[rung.order].criteria()[1] > below.criteria()[1]
            )
            if order is None and turned_up:
                break  # BIC has turned up: higher orders only fit noise
        if not results:
            raise ValueError("no stable starting point")
        if order is not None:
            n = order
            if n not in results:
                raise ValueError(f"order {n} could not be refined")
        else:
            n = min(results, key=lambda k: results[k].criteria()[1])
        best = results[n]
        needed = DELAY_SCREEN * (DELAY_BIC_MARGIN + np.log(best.samples))
        if ref.delay_likelihood_ratio(best, y, prep.lead) >= needed:
            best = _with_delay(best, fit, h, warnings)
    except (FloatingPointError, np.linalg.LinAlgError, ValueError, ModelError) as exc:
        warnings.append(
            f"the output-error refinement failed ({exc}); the moment estimate is reported"
        )
        return None
    if not best.converged:
        warnings.append("the output-error refinement stopped before converging")
    offset = float(best.offset if best.offset is not None else prep.y_offset)
    ys = y[prep.j0 :] - offset
    model = AllPoleModel(best.a)
    y_model = _response(best, prep)
    ladder = []
    for rung in rungs:
        r = results.get(rung.order)
        if r is None:
            ladder.append(rung)
            continue
        y_r = _response(r, prep)
        aic, bic = r.criteria()
        r_fit = fit_metrics(y[prep.j0 :] - (r.offset or 0.0), y_r)
        ladder.append(replace(rung, refined_a=r.a, refined_fit=r_fit, aic=aic, bic=bic))
    if moment_choice.order != n and order is None:
        warnings.append(
            f"the paper's rule on the moment ladder picks order {moment_choice.order}; "
            f"the refined fits' BIC picks order {n}"
        )
    return Refinement(tuple(ladder), model, best.delay_s, fit_metrics(ys, y_model), y_model,
                      _uncertainty(best), offset)  # fmt: skip


def _with_delay(best: ref.Refined, fit: Any, h: float, warnings: list[str]) -> ref.Refined:
    """The fit with a dead time, when it lowers BIC by the margin; else ``best``. A delay
    fit that fails numerically leaves the refined fit without a dead time (it used to
    discard the whole refinement for the moment estimate)."""
    try:
        with_delay = fit(best.a, delay=True, delay_start_s=h)
    except (FloatingPointError, np.linalg.LinAlgError) as exc:
        warnings.append(f"the dead-time fit failed ({exc}); the fit without one is reported")
        return best
    if with_delay.delay_s > 0 and with_delay.criteria()[1] < best.criteria()[1] - DELAY_BIC_MARGIN:
        return with_delay
    return best


def _response(r: ref.Refined, prep: Prepared) -> np.ndarray:
    """The fit's response from sample j0 on, offset removed: its own last simulation."""
    return r.response[prep.first :] - (r.offset or 0.0)


FAR_FROM_NOISE = 1.5
"""A fit whose residual variance exceeds this many times the noise's is checked against the
nested starts from the order below (at the optimum the two agree to a few per cent)."""
NESTED_SLACK = 1e-10
"""Excess cost over the order below, as a share of the response's energy, that is still
round-off (a noise-free record's fits differ by some 1e-16); a trapped fit exceeds it by far
(1 % noise: some 1e-4)."""
UNSEEN_POLE = 20.0
"""A pole this many times faster than the sampling rate is one the data cannot hold."""


def _suspicious(r: ref.Refined, noise_std: float | None, h: float) -> bool:
    """A fit that may sit in a local minimum: far from the noise, or with a pole the
    samples cannot see (the highest coefficient collapsed towards 0)."""
    if noise_std and r.rss / max(r.samples, 1) > FAR_FROM_NOISE * noise_std**2:
        return True
    return _unseen_pole(r.a, h)


def _unseen_pole(a: tuple[float, ...], h: float) -> bool:
    poles = np.roots(np.asarray(a[::-1], dtype=float))
    return bool(poles.size) and float(np.max(np.abs(poles))) * h > UNSEEN_POLE


def _start(rung: Rung, previous: tuple[float, ...] | None, h: float) -> tuple[float, ...] | None:
    """Where order ``rung.order`` is refined from: its moment rung, unless that is unstable
    or has a pole the samples cannot see (a noise-free record's moments put a_n at
    round-off, a pole at 1e10 rad/s, from which Gauss-Newton halved its way for 30
    simulations to nothing better); then the order below with a fast pole added."""
    if rung.stable and (previous is None or not _unseen_pole(rung.a, h)):
        return rung.a
    return _pad(previous, h)


def _nested_restart(results: dict[int, ref.Refined], n: int, fit: Any, h: float) -> None:
    """Order n nests order n - 1 (a_n -> 0), so its best fit cannot be worse: one that is
    sits in a local minimum its moment start led it to (noisy high moments on a long record
    put a_n far off). Start again from the order below with a fast pole added; keep the
    better."""
    below = results.get(n - 1)
    energy = results[n].rss_floor / ref.ROUND_OFF**2  # the response's sum of squares
    if below is None or results[n].rss - below.rss <= NESTED_SLACK * energy:
        return  # no worse than the order below, but for the simulation's round-off
    start = _pad(below.a, h)
    assert start is not None
    try:
        again = fit(start)
    except (FloatingPointError, np.linalg.LinAlgError):
        return
    if again.rss < results[n].rss:
        results[n] = again


def _uncertainty(best: ref.Refined) -> Uncertainty:
    std = np.sqrt(np.maximum(np.diag(best.covariance), 0.0))
    n_a = len(best.a)
    cov_a_td = best.covariance[: n_a + best.has_delay, : n_a + best.has_delay]
    derived = ref.derived_std(best.a, cov_a_td)
    return Uncertainty(
        a_std=tuple(float(v) for v in std[:n_a]),
        gain_std=float(derived["K"] or 0.0),
        t_eq_std_s=float(derived["T_eq_s"] or 0.0),
        wn_std_rad_s=derived["wn_rad_s"],
        zeta_std=derived["zeta"],
        delay_std_s=float(std[n_a]) if best.has_delay else None,
        covariance=cov_a_td,
    )


def _pad(a: tuple[float, ...] | None, h: float) -> tuple[float, ...] | None:
    """One order more: a pole well above the sampling rate's reach, so the response hardly
    changes and Gauss-Newton can move it where the data want."""
    if a is None:
        return None
    return (*a, a[-1] * h)


UNREACHED_POLE = 1e-6
"""A rung whose added pole's time constant a_n / a_(n-1) is under this share of a sample
is the order below's model: its response lags that one's by less than a millionth of a
sample, far below the round-off of simulating so stiff a pole (1e-8 of the response on a
clean second-order record, where the exact difference is 1e-11)."""


def build_rungs(
    a_all: np.ndarray, prep: Prepared, max_order: int
) -> tuple[list[Rung], dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Orders 1..max_order + 1 (one beyond, for the rule to judge the top order), and each
    simulated rung's response from sample j0 on and its state at the record's end (the
    chosen one's are the moment fit's, and what its truncation check extrapolates from;
    ``rung_response`` gives a rung left out). A rung whose added pole is beyond the
    sampling's reach (``UNREACHED_POLE``) takes the fit of the order below, unsimulated."""
    rungs: list[Rung] = []
    responses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for n in range(1, max_order + 2):
        rung = _rung(a_all, n, prep, rungs[-1] if rungs else None)
        if rung.stable and rung.fit is None:
            responses[n] = rung_response(rung.a, prep)
            rung = replace(rung, fit=fit_metrics(prep.ys, responses[n][0]))
        rungs.append(rung)
    return rungs, responses


def rung_response(a: tuple[float, ...], prep: Prepared) -> tuple[np.ndarray, np.ndarray]:
    """A stable rung's response from sample j0 on, and its companion state at the end."""
    y, end_state = simulate_with_end_state(a, prep.h, prep.u_model, prep.hold)
    return y[prep.first :], end_state


def _rung(a_all: np.ndarray, n: int, prep: Prepared, below: Rung | None) -> Rung:
    """The rung's coefficients, significance and stability; its fit only where it is the
    order below's (``reached_order``), else for ``build_rungs`` to simulate."""
    a = tuple(float(v) for v in a_all[: n + 1])
    r = significance(a_all, n) if n + 1 < a_all.size and a[n] != 0 else None
    try:
        model = AllPoleModel(a)
    except ModelError:
        return Rung(n, a, r, False, None)
    stable = all(v > 0 for v in a) and model.is_stable()
    reached = reached_order(a, prep.h) if stable else n
    if reached < n and below is not None and below.fit is not None:
        return Rung(n, a, r, stable, below.fit, same_as=reached)
    return Rung(n, a, r, stable, None)


def reached_order(a: tuple[float, ...], h: float) -> int:
    """The order of the model ``a`` is at the sampling's reach: its top poles dropped while
    each one's time constant a_n / a_(n-1) is under ``UNREACHED_POLE`` of the step h (all
    coefficients positive: a stable model)."""
    n = len(a) - 1
    while n > 1 and a[n] < UNREACHED_POLE * h * a[n - 1]:
        n -= 1
    return n


def noise_floor(noise_rms: float | None, n_pre: int, ys: np.ndarray) -> NoiseFloor:
    spread = float(np.sqrt(np.sum((ys - np.mean(ys)) ** 2)))
    if not noise_rms or spread == 0:
        return NO_NOISE
    return NoiseFloor(
        noise_rms * np.sqrt(ys.size) / spread, float(np.sqrt(2 / ys.size + 2 / n_pre))
    )


def choose(
    rungs: list[Rung],
    order: int | None,
    threshold: float,
    warnings: list[str],
    noise: NoiseFloor = NO_NOISE,
) -> Rung:
    """The requested order, or the rule's; ``rungs`` holds one order beyond the maximum."""
    if order is not None:
        rung = rungs[order - 1]
        if not rung.stable:
            raise ModelError(
                f"the order-{order} coefficients {_fmt(rung.a)} form an unstable model; "
                "choose another order or let the rule choose"
            )
        return rung
    misfits = [
        None if r.fit is None or r.same_as is not None else 1.0 - r.fit.fit_percent / 100.0
        for r in rungs
    ]
    n = choose_order(misfits, threshold, noise)
    if n is None:
        raise ModelError(
            "no order up to the maximum gives a stable model; the record may be too noisy, "
            "too short, or not from an all-pole system"
        )
    top = len(rungs) - 1
    if n > top:
        warnings.append(
            f"order {top + 1} would still cut the misfit below {threshold:g} of order "
            f"{top}'s; order {top} is the maximum asked for, consider a larger max_order"
        )
        n = top
    return rungs[n - 1]


def _fmt(a: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in a) + "]"
