"""``identify``: from a record to an all-pole model, with the ladder of orders and the facts.

Steps (paper's equation numbers): find the input's ramp start, tau and x(inf); remove the
offsets (mean before the ramp) and put t = 0 at the ramp start; y(inf) from the tail window;
the moments of the deficits on [0, t_n] by Simpson's rule (17)-(26), with eq. (30) for a ramp
input; the recursion (6), (13) for a_0..a_(max_order+1); one model per order; the order rule
(``ident.order``); the truncation condition (16) for the chosen model.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.ndimage import median_filter

from ident import moments as mom
from ident import refine as ref
from ident.errors import IdentError, ModelError, NotSettledError, OutputError, RecordError
from ident.fit import Fit, fit_metrics
from ident.inputs import InputFacts, InputKind, analyse_input, from_ramp
from ident.model import AllPoleModel
from ident.order import NO_NOISE, NoiseFloor, choose_order, significance
from ident.record import Record
from ident.settings import Settings

EXTRAPOLATE_LIMIT = 0.1
"""The refined method accepts a tail that changes the moment coefficients by up to this."""
DELAY_BIC_MARGIN = 10.0
"""A dead time is kept only when it lowers BIC by this much (strong evidence)."""
DEFAULT_TAIL_FRACTION = 0.1
"""Default tail window: this share of the record after the ramp ends."""

MIN_TAIL_SAMPLES = 5
MIN_NOISE_SAMPLES = 10
MIN_DRIFT_SAMPLES = 20
DRIFT_T = 6.0
OUTLIER_SIGMAS = 8.0
"""Samples before the ramp needed to take their spread as the noise level."""


@dataclass(frozen=True)
class Facts:
    """What preprocessing found; times after the ramp start unless named otherwise."""

    input_kind: InputKind
    ramp_start_s: float
    """On the record's own time axis."""
    ramp_time_s: float | None
    x_final: float
    """x(inf), the input's change."""
    y_final: float
    """y(inf), the response's change, mean of the tail window."""
    u_offset: float
    y_offset: float
    record_end_s: float
    """t_n: where the integrals stop."""
    tail_window_s: float
    tail_remainder: float
    """Eq. (16) as a share: largest relative change of a coefficient from the cut-off tail."""
    noise_rms: float | None
    """Spread of the response before the ramp (the order rule's noise floor), if measured."""
    dt_s: float
    samples: int
    resampled: bool


@dataclass(frozen=True)
class Rung:
    """One order of the ladder: the truncated coefficient set and how it does."""

    order: int
    a: tuple[float, ...]
    significance: float | None
    """r_n = a_(n+1) a_(n-1) / a_n^2 (``ident.order``): near 0 means a_(n+1) is negligible."""
    stable: bool
    fit: Fit | None
    """None when the model is unstable: its response is not a fit to anything."""
    refined_a: tuple[float, ...] | None = None
    """The output-error refinement of this order (method "refined")."""
    refined_fit: Fit | None = None
    aic: float | None = None
    bic: float | None = None
    """Information criteria of the refined fit; the refined method takes the lowest BIC."""


@dataclass(frozen=True)
class Uncertainty:
    """Standard errors from the refined fit's covariance (delta method for K, T_eq, wn,
    zeta); a 95% interval is the estimate +- 1.96 standard errors."""

    a_std: tuple[float, ...]
    K_std: float
    t_eq_std_s: float
    """Of the equivalent lag a_1/a_0 + Td."""
    wn_std_rad_s: float | None
    zeta_std: float | None
    delay_std_s: float | None
    covariance: np.ndarray

    Z95 = 1.96

    def as_dict(self) -> dict[str, Any]:
        return {
            "a_std": list(self.a_std),
            "gain_std": self.K_std,
            "t_eq_std_s": self.t_eq_std_s,
            "wn_std": self.wn_std_rad_s,
            "zeta_std": self.zeta_std,
            "delay_std_s": self.delay_std_s,
            "z95": self.Z95,
            "covariance": self.covariance.tolist(),
        }


@dataclass(frozen=True)
class IdentResult:
    model: AllPoleModel
    fit: Fit
    ladder: tuple[Rung, ...]
    order_threshold: float
    facts: Facts
    warnings: tuple[str, ...]
    t_s: np.ndarray
    """Time after the ramp start of the analysed samples."""
    u: np.ndarray
    """Input minus its initial value."""
    y: np.ndarray
    """Response minus its offset."""
    y_model: np.ndarray
    method: str = "moments"
    """"moments" (the paper's) or "refined" (output error from the moment start)."""
    delay_s: float = 0.0
    """Dead time Td of the model W(s) e^(-s Td); 0 unless the refinement found one."""
    uncertainty: Uncertainty | None = None

    @property
    def lag_s(self) -> float:
        """Equivalent lag of W(s) e^(-s Td) behind K x(t) on a steady ramp: a_1/a_0 + Td."""
        return self.model.t_eq_s + self.delay_s

    @property
    def order(self) -> int:
        return self.model.order

    def as_dict(self) -> dict[str, Any]:
        """Plain values for JSON: the model, its fit, the ladder and the facts."""
        m, f = self.model, self.facts
        return {
            "order": m.order,
            "a": list(m.a),
            "gain": m.gain,
            "wn": m.wn_rad_s,
            "zeta": m.zeta,
            "t_eq_s": m.t_eq_s,
            "poles": [[float(p.real), float(p.imag)] for p in m.poles()],
            "fit_percent": self.fit.fit_percent,
            "rmse": self.fit.rmse,
            "max_abs_error": self.fit.max_abs_error,
            "ramp_time_s": f.ramp_time_s,
            "ramp_start_s": f.ramp_start_s,
            "input_kind": f.input_kind.value,
            "x_final": f.x_final,
            "y_final": f.y_final,
            "u_offset": f.u_offset,
            "y_offset": f.y_offset,
            "record_end_s": f.record_end_s,
            "tail_window_s": f.tail_window_s,
            "tail_remainder": f.tail_remainder,
            "noise_rms": f.noise_rms,
            "dt_s": f.dt_s,
            "samples": f.samples,
            "resampled": f.resampled,
            "order_threshold": self.order_threshold,
            "ladder": [
                {
                    "order": r.order,
                    "a": list(r.a),
                    "significance": r.significance,
                    "stable": r.stable,
                    "fit_percent": None if r.fit is None else r.fit.fit_percent,
                    "refined_a": None if r.refined_a is None else list(r.refined_a),
                    "refined_fit_percent": None
                    if r.refined_fit is None
                    else r.refined_fit.fit_percent,
                    "aic": r.aic,
                    "bic": r.bic,
                }
                for r in self.ladder
            ],
            "method": self.method,
            "delay_s": self.delay_s,
            "lag_s": self.lag_s,
            "uncertainty": None if self.uncertainty is None else self.uncertainty.as_dict(),
            "warnings": list(self.warnings),
        }


def _overflow_is_a_record_error(fn: Callable[..., IdentResult]) -> Callable[..., IdentResult]:
    """Floating-point overflow on an extreme record ends in a ``RecordError``, not a NaN."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> IdentResult:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            try:
                return fn(*args, **kwargs)
            except FloatingPointError as exc:
                raise RecordError(
                    f"the moment integrals overflow ({exc}); the record's values or time span "
                    "are too large or too far apart in scale to identify; rescale it"
                ) from None

    return wrapper


@_overflow_is_a_record_error
def identify(record: Record, settings: Settings | None = None) -> IdentResult:
    """Identify W(s) e^(-s Td) = e^(-s Td) / (a_n s^n + ... + a_0) from ``record``.

    ``Settings`` says how (its fields and defaults are the only ones): ``method="moments"``
    is the paper's moment method alone; ``"refined"`` (default) refines the moment estimate
    by output error for every order of the ladder, takes the order with the lowest BIC,
    keeps a dead time when BIC supports it, and gives the covariance; if the refinement
    fails, the moment estimate stands, with a warning. Raises ``ident.errors.IdentError``
    subclasses with what to change.
    """
    if not isinstance(record, Record):
        raise TypeError(f"record must be an ident.Record, got {type(record).__name__}")
    if settings is None:
        settings = Settings()
    elif not isinstance(settings, Settings):
        raise TypeError(f"settings must be an ident.Settings, got {type(settings).__name__}")
    method, order, max_order = settings.method, settings.order, settings.max_order
    order_threshold, tail_window_s = settings.order_threshold, settings.tail_window_s
    tail_tolerance = settings.tail_tolerance
    estimate_required_length = settings.estimate_required_length

    t, u, y, h = record.t_s, record.u, record.y, record.dt_s
    warnings: list[str] = []
    if record.resampled:
        warnings.append("time steps were uneven (jitter > 1%); resampled to a uniform grid")
    y, outliers = _repair_outliers(y)
    if outliers:
        warnings.append(
            f"{outliers} outlier sample(s) in the response (spikes far off the running "
            "median) replaced by the median of their neighbours"
        )

    # Input: analytic when known, else found in the measured samples.
    default_tail = slice(-max(MIN_TAIL_SAMPLES, round(DEFAULT_TAIL_FRACTION * t.size)), None)
    inp = from_ramp(record.ramp) if record.ramp is not None else analyse_input(t, u, default_tail)
    t0 = inp.start_s
    ramp_end = t0 + (inp.ramp_time_s or 0.0)
    if t[-1] <= ramp_end:
        raise NotSettledError(
            f"the record ends {t[-1] - t0:.3g} s after the ramp start, before the ramp ends "
            f"({ramp_end - t0:.3g} s); record well past the ramp",
            required_s=None,
        )
    tail = _tail_window(t, ramp_end, tail_window_s)
    tail_s = float(t[-1] - t[tail][0])
    if inp.kind is InputKind.GENERAL:
        # x(inf) over the same window as y(inf), so noise averages alike in both.
        inp = replace(inp, final=float(np.mean(u[tail])))

    pre = t <= t0 + 1e-9 * h
    y, drift = _remove_drift(t, y, pre)
    if drift:
        warnings.append(
            f"the response drifts by {drift:.3g} per s before the ramp; that drift was "
            "taken off the whole record"
        )
    noise_rms = None
    if np.any(pre):
        y_offset = float(np.mean(y[pre]))
        if np.count_nonzero(pre) >= MIN_NOISE_SAMPLES:
            noise_rms = float(np.std(y[pre], ddof=1))
    else:
        y_offset = 0.0
        warnings.append("no samples before the ramp start; the response's offset is taken as 0")
    j0 = int(np.searchsorted(t, t0 - 1e-9 * h))
    ts = t[j0:] - t0
    ts[0] = max(ts[0], 0.0)
    ys = y[j0:] - y_offset
    if ts.size < 4:
        raise RecordError("fewer than 4 samples after the ramp start; record longer")

    x_final = inp.change
    y_final = float(np.mean(y[tail])) - y_offset
    y_span = float(np.max(np.abs(ys)))
    if y_span == 0 or abs(y_final) < 0.01 * y_span:
        raise OutputError(
            f"the response's final value y(inf) = {y_final:.4g} is near zero; the output did "
            "not follow the input (wrong output column, or the drive did not move)"
        )
    if y_final * x_final < 0:
        raise OutputError(
            f"the response settles at {y_final:+.4g} while the input changes by "
            f"{x_final:+.4g}; check the sign of the output or input column"
        )

    # Moments m_0..m_max and p_0..p_max give a_0..a_(max+1): one order more than the ladder
    # shows, so the rule can judge the top order too.
    count = max_order + 1
    weights = mom.simpson_weights(ts.size, h)
    xs = u[j0:] - inp.initial
    m, p = _moments(ts, ys, xs, weights, inp, x_final, y_final, count)
    a_all = mom.coefficients(m, p, x_final, y_final, count)

    # The model input over the whole record, at rest before the ramp start: for a ramp the
    # analytic one that eq. (30) used, else the measured samples.
    ramp = inp.as_ramp()
    u_model = ramp(t) - inp.initial if ramp is not None else np.where(t < t0, 0.0, u - inp.initial)

    rungs = [_rung(a_all, n, t, u_model, ys, j0) for n in range(1, max_order + 2)]
    ladder = tuple(rungs[:max_order])
    noise = _noise_floor(noise_rms, int(np.count_nonzero(pre)), ys)
    try:
        chosen = _choose(rungs, order, order_threshold, warnings, noise)
    except ModelError:
        if method != "refined" or order is None:
            raise
        # The refinement reaches a fixed order from the stable rungs below it.
        chosen = _choose(rungs, None, order_threshold, warnings, noise)
    model = AllPoleModel(chosen.a)
    assert chosen.fit is not None
    y_model = model.simulate(t, u_model)[j0:]

    tail_ts = slice(tail.start - j0, None)
    # Whether the record has settled is the record's property: for the refined method it is
    # judged on the rule's moment model, whatever order is asked for in the end.
    judge, y_judge = model, y_model
    if method == "refined" and order is not None:
        ruled = _choose(rungs, None, order_threshold, [], noise)
        if ruled.order != chosen.order:
            judge = AllPoleModel(ruled.a)
            y_judge = judge.simulate(t, u_model)[j0:]
    remainder, a_uncut = _tail_remainder(
        judge, m, p, x_final, y_final, ts, weights, y_judge, tail_ts
    )
    extrapolate = method == "refined" and remainder <= EXTRAPOLATE_LIMIT
    if remainder > tail_tolerance and extrapolate:
        warnings.append(
            f"the record ends before the response has quite settled (the cut-off tail changes "
            f"the moment coefficients by {100 * remainder:.2g}%); the refined fit extrapolates "
            "the tail through the model"
        )
    elif remainder > tail_tolerance:
        # The uncut coefficients describe the slower tail better than the cut ones.
        try:
            ahead = AllPoleModel(tuple(a_uncut))
        except ModelError:
            ahead = model
        ahead = ahead if ahead.is_stable() else model
        required = (
            _required_length(ahead, inp, ts, xs, h, tail_window_s, tail_tolerance)
            if estimate_required_length
            else None
        )
        raise _not_settled(
            remainder, tail_tolerance, float(ts[-1]), required, estimate_required_length
        )

    facts = Facts(
        input_kind=inp.kind,
        ramp_start_s=float(t0),
        ramp_time_s=inp.ramp_time_s,
        x_final=x_final,
        y_final=y_final,
        u_offset=inp.initial,
        y_offset=y_offset,
        record_end_s=float(ts[-1]),
        tail_window_s=tail_s,
        tail_remainder=remainder,
        noise_rms=noise_rms,
        dt_s=h,
        samples=len(record),
        resampled=record.resampled,
    )
    fit = chosen.fit
    delay_s, uncertainty = 0.0, None
    if method == "refined":
        refined = _refine_ladder(
            rungs[:max_order], chosen, order, h, u_model, y, y_offset, j0, warnings
        )
        if refined is not None:
            ladder, model, delay_s, fit, y_model, uncertainty, y_offset = refined
            facts = replace(facts, y_offset=y_offset)
            ys = y[j0:] - y_offset
    return IdentResult(
        model=model,
        fit=fit,
        ladder=ladder,
        order_threshold=order_threshold,
        facts=facts,
        warnings=tuple(warnings),
        t_s=ts,
        u=u_model[j0:],
        y=ys,
        y_model=y_model,
        method=method,
        delay_s=delay_s,
        uncertainty=uncertainty,
    )


def _refine_ladder(
    rungs: list[Rung],
    moment_choice: Rung,
    order: int | None,
    h: float,
    u_model: np.ndarray,
    y: np.ndarray,
    y_offset: float,
    j0: int,
    warnings: list[str],
) -> tuple[tuple[Rung, ...], AllPoleModel, float, Fit, np.ndarray, Uncertainty, float] | None:
    """Refine every order from its moment rung (an unstable rung starts from the order
    below with a fast pole added), with the output offset as a parameter over the whole
    record; take the lowest BIC (or the fixed order), then try a dead time. None, with a
    warning, if the refinement fails: the moment result stands."""

    def fit(start: tuple[float, ...], **kw: Any) -> ref.Refined:
        return ref.refine(start, h, u_model, y, 0, offset_start=y_offset, **kw)

    try:
        results: dict[int, ref.Refined] = {}
        previous: tuple[float, ...] | None = None
        for rung in rungs:
            start = rung.a if rung.stable else _pad(previous, h)
            if start is None:
                continue
            try:
                results[rung.order] = fit(start)
            except (FloatingPointError, np.linalg.LinAlgError):
                continue  # over-parameterised for these data: this order is out
            previous = results[rung.order].a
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
        if ref.delay_would_help(best, h, u_model, y, 0):
            with_delay = fit(best.a, delay=True, delay_start_s=h)
            if with_delay.delay_s > 0 and (
                with_delay.criteria()[1] < best.criteria()[1] - DELAY_BIC_MARGIN
            ):
                best = with_delay
    except (FloatingPointError, np.linalg.LinAlgError, ValueError, ModelError) as exc:
        warnings.append(
            f"the output-error refinement failed ({exc}); the moment estimate is reported"
        )
        return None
    if not best.converged:
        warnings.append("the output-error refinement stopped before converging")
    offset = float(best.offset if best.offset is not None else y_offset)
    ys = y[j0:] - offset
    t_all = np.arange(u_model.size) * h
    model = AllPoleModel(best.a)
    y_model = model.simulate(t_all, ref.delayed(u_model, h, best.delay_s))[j0:]
    ladder = []
    for rung in rungs:
        r = results.get(rung.order)
        if r is None:
            ladder.append(rung)
            continue
        y_r = AllPoleModel(r.a).simulate(t_all, u_model)[j0:]
        aic, bic = r.criteria()
        r_fit = fit_metrics(y[j0:] - (r.offset or 0.0), y_r)
        ladder.append(replace(rung, refined_a=r.a, refined_fit=r_fit, aic=aic, bic=bic))
    std = np.sqrt(np.maximum(np.diag(best.covariance), 0.0))
    n_a = len(best.a)
    cov_a_td = best.covariance[: n_a + best.has_delay, : n_a + best.has_delay]
    derived = ref.derived_std(best.a, cov_a_td)
    uncertainty = Uncertainty(
        a_std=tuple(float(v) for v in std[:n_a]),
        K_std=float(derived["K"] or 0.0),
        t_eq_std_s=float(derived["T_eq_s"] or 0.0),
        wn_std_rad_s=derived["wn_rad_s"],
        zeta_std=derived["zeta"],
        delay_std_s=float(std[n_a]) if best.has_delay else None,
        covariance=cov_a_td,
    )
    if moment_choice.order != n and order is None:
        warnings.append(
            f"the paper's rule on the moment ladder picks order {moment_choice.order}; "
            f"the refined fits' BIC picks order {n}"
        )
    return (
        tuple(ladder),
        model,
        best.delay_s,
        fit_metrics(ys, y_model),
        y_model,
        uncertainty,
        offset,
    )


def _repair_outliers(y: np.ndarray) -> tuple[np.ndarray, int]:
    """Spikes: samples further than OUTLIER_SIGMAS robust standard deviations (and 2% of the
    span) from the median of five around them take that median. A smooth response, a ramp
    corner or quantisation steps stay well inside."""
    if y.size < 7:
        return y, 0
    med = median_filter(y, size=5, mode="nearest")
    r = y - med
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    span = float(np.max(y) - np.min(y))
    bad = np.abs(r) > max(OUTLIER_SIGMAS * sigma, 0.02 * span)
    if not np.any(bad):
        return y, 0
    out = y.copy()
    out[bad] = med[bad]
    return out, int(np.count_nonzero(bad))


def _remove_drift(t: np.ndarray, y: np.ndarray, pre: np.ndarray) -> tuple[np.ndarray, float]:
    """A slow linear drift measured on the samples before the ramp, taken off the record
    when it is clearly there (t-statistic above DRIFT_T) and matters over the record (more
    than three noise standard deviations)."""
    n = int(np.count_nonzero(pre))
    if n < MIN_DRIFT_SAMPLES:
        return y, 0.0
    tp, yp = t[pre], y[pre]
    slope, intercept = np.polyfit(tp, yp, 1)
    resid = yp - (slope * tp + intercept)
    sigma = float(np.std(resid, ddof=2))
    spread = float(np.sqrt(np.sum((tp - tp.mean()) ** 2)))
    if sigma == 0 or spread == 0:
        return y, 0.0
    t_stat = abs(slope) * spread / sigma
    if t_stat < DRIFT_T or abs(slope) * (t[-1] - t[0]) < 3 * sigma:
        return y, 0.0
    return y - slope * (t - tp.mean()), float(slope)


def _pad(a: tuple[float, ...] | None, h: float) -> tuple[float, ...] | None:
    """One order more: a pole well above the sampling rate's reach, so the response hardly
    changes and Gauss-Newton can move it where the data want."""
    if a is None:
        return None
    return (*a, a[-1] * h)


def _tail_window(t: np.ndarray, ramp_end: float, tail_window_s: float | None) -> slice:
    after = t[-1] - ramp_end
    width = DEFAULT_TAIL_FRACTION * after if tail_window_s is None else tail_window_s
    if width >= after:
        raise RecordError(
            f"the tail window ({width:.3g} s) reaches back into the ramp, which ends "
            f"{after:.3g} s before the record does; shorten the window or record longer"
        )
    first = int(np.searchsorted(t, t[-1] - width - 1e-9 * (t[1] - t[0])))
    first = min(first, t.size - MIN_TAIL_SAMPLES)
    if t[first] <= ramp_end:
        raise RecordError(
            f"the record holds fewer than {MIN_TAIL_SAMPLES} samples after the ramp ends; "
            "record longer"
        )
    return slice(first, None)


def _rung(
    a_all: np.ndarray, n: int, t: np.ndarray, u_model: np.ndarray, ys: np.ndarray, j0: int
) -> Rung:
    a = tuple(float(v) for v in a_all[: n + 1])
    r = significance(a_all, n) if n + 1 < a_all.size and a[n] != 0 else None
    try:
        model = AllPoleModel(a)
    except ModelError:
        return Rung(n, a, r, False, None)
    stable = all(v > 0 for v in a) and model.is_stable()
    fit = fit_metrics(ys, model.simulate(t, u_model)[j0:]) if stable else None
    return Rung(n, a, r, stable, fit)


def _noise_floor(noise_rms: float | None, n_pre: int, ys: np.ndarray) -> NoiseFloor:
    spread = float(np.sqrt(np.sum((ys - np.mean(ys)) ** 2)))
    if not noise_rms or spread == 0:
        return NO_NOISE
    return NoiseFloor(
        noise_rms * np.sqrt(ys.size) / spread, float(np.sqrt(2 / ys.size + 2 / n_pre))
    )


def _choose(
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
    misfits = [None if r.fit is None else 1.0 - r.fit.fit_percent / 100.0 for r in rungs]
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


def _tail_remainder(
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


def _moments(
    ts: np.ndarray,
    ys: np.ndarray,
    xs: np.ndarray,
    weights: np.ndarray,
    inp: InputFacts,
    x_final: float,
    y_final: float,
    count: int,
) -> tuple[np.ndarray, np.ndarray]:
    """m_j of the response deficit and p_j of the input deficit, j < count (eq. 17, 30)."""
    m = mom.moments(ts, y_final - ys, count, weights, head=y_final)
    if inp.kind is InputKind.RAMP:
        p = mom.ramp_input_moments(inp.ramp_time_s or 0.0, x_final, count)
    else:
        p = mom.moments(ts, x_final - xs, count, weights, head=x_final)
    return m, p


def _required_length(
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
        m, p = _moments(t, y, x, w, inp, x_final, y_final, n)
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


def _not_settled(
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


def _fmt(a: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in a) + "]"


__all__ = ["Facts", "IdentError", "IdentResult", "Rung", "identify"]
