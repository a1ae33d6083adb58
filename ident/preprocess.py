"""From a record to what the moment integrals need: the input found or known, the response's
spikes repaired and drift removed, the offsets and t = 0 at the ramp start, y(inf) from the
tail window, and the model input over the whole record.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ident import moments as mom
from ident.errors import NotSettledError, OutputError, RecordError
from ident.inputs import InputFacts, InputKind, analyse_input, from_ramp
from ident.model import Hold
from ident.record import Record
from ident.settings import Settings
from ident.stats import fit_line, median

DEFAULT_TAIL_FRACTION = 0.1
"""Default tail window: this share of the record after the ramp ends."""
MIN_TAIL_SAMPLES = 5
MIN_NOISE_SAMPLES = 10
"""Samples before the ramp needed to take their spread as the noise level."""
MIN_DRIFT_SAMPLES = 20
DRIFT_T = 6.0
OUTLIER_SIGMAS = 8.0


@dataclass(frozen=True)
class Prepared:
    """The record made ready for the moment integrals, and what was found on the way."""

    t: np.ndarray
    y: np.ndarray
    """The record's response, spikes repaired and drift removed (offset still in)."""
    h: float
    hold: Hold
    """The input between samples (the record's ``intersample``)."""
    baseline: Literal["zero", "fit"]
    """The output offset: zero (at rest at 0, the problem as the paper poses it) or fitted."""
    inp: InputFacts
    tail: slice
    """The tail window (y(inf)), on the record."""
    tail_s: float
    n_pre: int
    """Samples before the ramp start."""
    y_offset: float
    noise_rms: float | None
    j0: int
    """The record's first sample at or after the ramp start."""
    ts: np.ndarray
    """Time after the ramp start from sample j0 on."""
    ys: np.ndarray
    """Response minus its offset, from j0 on."""
    xs: np.ndarray
    """Input minus its initial value, from j0 on."""
    x_final: float
    y_final: float
    t_model: np.ndarray
    u_model: np.ndarray
    """The model input, at rest before the ramp start, on the record's grid extended back
    by ``lead`` samples when the input started before the record did."""
    lead: int
    weights: np.ndarray
    """Simpson weights on ``ts``."""

    @property
    def first(self) -> int:
        """Index of sample j0 on the model grid: simulated outputs are sliced from here."""
        return self.lead + self.j0


def prepare(record: Record, settings: Settings, warnings: list[str]) -> Prepared:
    t, u, y, h = record.t_s, record.u, record.y, record.dt_s
    hold: Hold = "zoh" if record.intersample == "zoh" else "foh"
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
    if record.ramp is not None:
        inp = from_ramp(record.ramp)
    else:
        inp = analyse_input(t, u, default_tail, hold)
    if inp.from_rest:
        warnings.append(
            "the input moves from the record's first sample (or never does): the instant "
            "before the record is taken as rest, x = 0 and y = 0, as the paper's x(t) = 0 "
            "for t < 0"
        )
    t0 = inp.start_s
    ramp_end = t0 + (inp.ramp_time_s or 0.0)
    if t[-1] <= ramp_end:
        raise NotSettledError(
            f"the record ends {t[-1] - t0:.3g} s after the ramp start, before the ramp ends "
            f"({ramp_end - t0:.3g} s); record well past the ramp",
            required_s=None,
        )
    tail = _tail_window(t, ramp_end, settings.tail_window_s)
    tail_s = float(t[-1] - t[tail][0])
    if inp.kind is InputKind.GENERAL:
        # x(inf) over the same window as y(inf), so noise averages alike in both.
        inp = replace(inp, final=float(np.mean(u[tail])))

    pre = t <= t0 + 1e-9 * h if hold == "foh" else t < t0 - 1e-9 * h
    n_pre = int(np.count_nonzero(pre))
    y, drift = _remove_drift(t, y, pre)
    if drift:
        warnings.append(
            f"the response drifts by {drift:.3g} per s before the ramp; that drift was "
            "taken off the whole record"
        )
    noise_rms = float(np.std(y[pre], ddof=1)) if n_pre >= MIN_NOISE_SAMPLES else None
    baseline = _baseline(settings.baseline, n_pre, warnings)
    y_offset = float(np.mean(y[pre])) if baseline == "fit" and n_pre else 0.0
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
    t_model, u_model, lead = _model_input(t, u, h, inp, hold)
    return Prepared(
        t=t, y=y, h=h, hold=hold, baseline=baseline, inp=inp, tail=tail, tail_s=tail_s,
        n_pre=n_pre, y_offset=y_offset, noise_rms=noise_rms, j0=j0, ts=ts, ys=ys,
        xs=u[j0:] - inp.initial, x_final=x_final, y_final=y_final, t_model=t_model,
        u_model=u_model, lead=lead, weights=mom.simpson_weights(ts.size, h),
    )  # fmt: skip


def _baseline(asked: str, n_pre: int, warnings: list[str]) -> Literal["zero", "fit"]:
    """``auto``: fit the output offset only when samples before the ramp pin it."""
    if asked == "fit" or (asked == "auto" and n_pre >= MIN_NOISE_SAMPLES):
        if n_pre == 0:
            warnings.append("no samples before the ramp start; the output offset is fitted")
        return "fit"
    if asked == "auto" and n_pre == 0:
        warnings.append("no samples before the ramp start; the response's offset is taken as 0")
    elif asked == "auto":
        warnings.append(
            f"{n_pre} sample(s) before the ramp start, too few to pin an offset; the "
            "response's offset is taken as 0 (baseline='fit' fits it)"
        )
    return "zero"


def _model_input(
    t: np.ndarray, u: np.ndarray, h: float, inp: InputFacts, hold: Hold
) -> tuple[np.ndarray, np.ndarray, int]:
    """The model input over the record, at rest before the ramp start: for a continuous
    ramp the analytic one that eq. (30) used, else the measured samples (held ones as they
    are: a staircase is its own exact description). An input already moving at the first
    sample started before the record: the grid is extended back to its start."""
    ramp = inp.as_ramp()
    if ramp is not None and hold == "foh":
        lead = max(int(np.ceil((t[0] - inp.start_s) / h - 1e-9)), 0)
        t_model = t[0] + h * np.arange(-lead, t.size)
        return t_model, ramp(t_model) - inp.initial, lead
    return t, np.where(t < inp.start_s - 1e-9 * h, 0.0, u - inp.initial), 0


def _repair_outliers(y: np.ndarray) -> tuple[np.ndarray, int]:
    """Spikes: samples further than OUTLIER_SIGMAS robust standard deviations (and 2% of the
    span) from the median of five around them take that median. A smooth response, a ramp
    corner or quantisation steps stay well inside."""
    if y.size < 7:
        return y, 0
    med = running_median5(y)
    r = y - med
    sigma = 1.4826 * median(np.abs(r - median(r)))
    span = float(np.max(y) - np.min(y))
    bad = np.abs(r) > max(OUTLIER_SIGMAS * sigma, 0.02 * span)
    if not np.any(bad):
        return y, 0
    out = y.copy()
    out[bad] = med[bad]
    return out, int(np.count_nonzero(bad))


def running_median5(y: np.ndarray) -> np.ndarray:
    """The median of each sample and its two neighbours either side, the ends repeated:
    ``scipy.ndimage.median_filter(y, size=5, mode="nearest")``, value for value, by a
    selection network of nine elementwise min/max (a sixth of its time; no arithmetic, so
    no rounding). Of a, b, c, d the smallest and the largest cannot be the median of the
    five; the median is the median of the two middle ones and e."""
    p = np.concatenate((y[:1], y[:1], y, y[-1:], y[-1:]))
    a, b, c, d, e = p[:-4], p[1:-3], p[2:-2], p[3:-1], p[4:]
    lo = np.maximum(np.minimum(a, b), np.minimum(c, d))
    hi = np.minimum(np.maximum(a, b), np.maximum(c, d))
    return np.maximum(np.minimum(lo, hi), np.minimum(np.maximum(lo, hi), e))


def _remove_drift(t: np.ndarray, y: np.ndarray, pre: np.ndarray) -> tuple[np.ndarray, float]:
    """A slow linear drift measured on the samples before the ramp, taken off the record
    when it is clearly there (t-statistic above DRIFT_T) and matters over the record (more
    than three noise standard deviations)."""
    n = int(np.count_nonzero(pre))
    if n < MIN_DRIFT_SAMPLES:
        return y, 0.0
    tp = t[pre]
    slope, _, resid, spread = fit_line(tp, y[pre])
    sigma = float(np.std(resid, ddof=2))
    if sigma == 0:
        return y, 0.0
    t_stat = abs(slope) * spread / sigma
    if t_stat < DRIFT_T or abs(slope) * (t[-1] - t[0]) < 3 * sigma:
        return y, 0.0
    return y - slope * (t - tp.mean()), float(slope)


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


def deficit_moments(
    ts: np.ndarray,
    ys: np.ndarray,
    xs: np.ndarray,
    weights: np.ndarray,
    inp: InputFacts,
    x_final: float,
    y_final: float,
    count: int,
    hold: Hold = "foh",
) -> tuple[np.ndarray, np.ndarray]:
    """m_j of the response deficit and p_j of the input deficit, j < count (eq. 17, 30)."""
    m = mom.moments(ts, y_final - ys, count, weights, head=y_final)
    if hold == "zoh":
        p = mom.held_input_moments(ts, x_final - xs, count)
    elif inp.kind is InputKind.RAMP:
        p = mom.ramp_input_moments(inp.ramp_time_s or 0.0, x_final, count)
    else:
        p = mom.moments(ts, x_final - xs, count, weights, head=x_final)
    return m, p
