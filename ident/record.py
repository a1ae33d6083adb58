"""A recorded input/response pair on one time axis, validated once when built."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ident.errors import RecordError
from ident.stats import median

MIN_SAMPLES = 8
"""Fewest samples a record may hold: Simpson needs a few intervals, offsets and tail need more."""

JITTER_LIMIT = 0.01
"""Largest step deviation, as a fraction of the median step, still treated as uniform sampling."""
MAX_TIME_S = 1e9
"""About 30 years: the t^k/k! moment weights stay far from overflow up to order 7."""
MIN_STEP_S = 1e-9
"""No recorder samples faster than a nanosecond; below it the weights t^k/k! underflow."""
MAX_MAGNITUDE = 1e100
"""Any physical input or response in SI units is far below this ..."""
INTERSAMPLES = ("auto", "foh", "zoh")
STEP_SHARE = 0.9
"""An input whose largest single-sample change is this share of all its change is a step."""
MIN_MAGNITUDE = 1e-100
"""... and, unless it is zero throughout, reaches above this: squares of smaller values
underflow in the fit's norms."""


@dataclass(frozen=True)
class Ramp:
    """The ramp-to-hold input of eq. (27), shifted by ``start_s`` and offset by ``initial``.

    ``ramp_time_s = 0`` is the step. Known analytically, it lets eq. (30) replace the numeric
    input integrals exactly.
    """

    ramp_time_s: float
    final: float
    start_s: float = 0.0
    initial: float = 0.0

    def __post_init__(self) -> None:
        for name in ("ramp_time_s", "final", "start_s", "initial"):
            if not np.isfinite(getattr(self, name)):
                raise RecordError(f"ramp {name} must be finite, got {getattr(self, name)}")
        if self.ramp_time_s < 0:
            raise RecordError(f"ramp time must be >= 0 s, got {self.ramp_time_s}")

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        """The input at times ``t_s``."""
        t = np.asarray(t_s, dtype=float) - self.start_s
        if self.ramp_time_s == 0:
            frac = (t >= 0).astype(float)
        else:  # np.clip's values, in place: clip costs three times as much on a record
            frac = np.divide(t, self.ramp_time_s, out=t)
            np.minimum(np.maximum(frac, 0.0, out=frac), 1.0, out=frac)
        frac *= self.final - self.initial
        frac += self.initial
        return frac


@dataclass(frozen=True)
class Record:
    """Input ``u`` and response ``y`` sampled at times ``t_s`` (SI units).

    Validated on construction: equal lengths, at least ``MIN_SAMPLES`` samples, finite values,
    strictly increasing time. Time with jitter beyond ``JITTER_LIMIT`` of the median step is
    resampled to a uniform grid by linear interpolation, and ``resampled`` says so; the moment
    integrals (Simpson's rule) need equal steps. ``ramp`` holds the analytic input when it is
    known rather than measured.

    ``intersample`` says what the input did between samples, as MATLAB's iddata does:
    ``"foh"``, it changed continuously (linear between samples: a command signal, a ramp);
    ``"zoh"``, it was held (steps, staircase set-points, a drive's cycle commands). The
    default ``"auto"`` reads it off the input's shape (``intersample_of``); the record then
    holds the resolved one, and so does every result made from it.
    """

    t_s: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ramp: Ramp | None = None
    intersample: Literal["auto", "foh", "zoh"] = "auto"
    resampled: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        arrays = {name: _as_1d(name, getattr(self, name)) for name in ("t_s", "u", "y")}
        lengths = {name: a.size for name, a in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise RecordError(
                "t, u and y must have equal lengths, got "
                + ", ".join(f"{n}={k}" for n, k in lengths.items())
            )
        n = lengths["t_s"]
        if n < MIN_SAMPLES:
            raise RecordError(f"record has {n} samples; at least {MIN_SAMPLES} are needed")
        for name, a in arrays.items():
            worst = float(np.max(np.abs(a)))  # NaN or inf if any sample is
            if not np.isfinite(worst):
                bad = np.flatnonzero(~np.isfinite(a))
                raise RecordError(
                    f"{name} has {bad.size} non-finite value(s) (NaN or inf), "
                    f"first at sample {bad[0]}; remove or repair them"
                )
            limit = MAX_TIME_S if name == "t_s" else MAX_MAGNITUDE
            if worst > limit:
                # In Python floats: a span past the largest double is inf, not a warning.
                span = float(np.max(a)) - float(np.min(a)) if name == "t_s" else np.inf
                if span <= limit:
                    raise RecordError(
                        f"t_s starts at {a[0]:.10g} s, beyond +-{limit:.0e}, though it spans "
                        f"{span:.3g} s: a clock's time (seconds since an epoch), not the "
                        "record's; subtract its first value"
                    )
                raise RecordError(
                    f"{name} reaches {worst:.3g}, beyond +-{limit:.0e}: not a measurement in "
                    "SI units; check the column and its scaling"
                )
            if name != "t_s" and 0 < worst < MIN_MAGNITUDE:
                raise RecordError(
                    f"{name} never exceeds {worst:.3g} in size, below {MIN_MAGNITUDE:.0e}: not "
                    "a measurement in SI units; check the column and its scaling"
                )
        t = arrays["t_s"]
        steps = np.diff(t)
        shortest, longest = float(np.min(steps)), float(np.max(steps))
        if shortest <= 0:
            i = int(np.flatnonzero(steps <= 0)[0])
            raise RecordError(
                f"time must increase strictly; t[{i + 1}] = {t[i + 1]:g} s "
                f"follows t[{i}] = {t[i]:g} s"
            )
        if longest - shortest <= JITTER_LIMIT * shortest and shortest >= MIN_STEP_S:
            # Steps this even are within the limit of any h between them: the median (a
            # sort, a third of a clean record's checks) would only say so again.
            h, jitter = shortest, (longest - shortest) / shortest
        else:
            h = median(steps)
            if h < MIN_STEP_S:
                raise RecordError(
                    f"the sample interval is {h:.3g} s, below {MIN_STEP_S:.0e} s: not a time "
                    "axis in seconds; check the time column and its unit"
                )
            jitter = float(np.max(np.abs(steps - h))) / h
        u, y = arrays["u"], arrays["y"]
        if self.intersample not in INTERSAMPLES:
            raise RecordError(
                f"intersample must be one of {', '.join(INTERSAMPLES)}, got {self.intersample!r}"
            )
        hold = self.intersample
        if hold == "auto":
            hold = _ramp_hold(self.ramp) if self.ramp is not None else intersample_of(u)
        resampled = jitter > JITTER_LIMIT
        if resampled:
            n_uniform = int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1
            grid = t[0] + h * np.arange(n_uniform)
            if self.ramp is not None:
                u = self.ramp(grid)
            elif hold == "zoh":  # a held input stays held: the last value at or before
                u = u[np.clip(np.searchsorted(t, grid + 1e-9 * h, side="right") - 1, 0, None)]
            else:
                u = np.interp(grid, t, u)
            y = np.interp(grid, t, y)
            t = grid
        elif jitter > 0:
            # Within the limit: snap to the least-squares grid so Simpson's equal steps hold.
            t = t[0] + (t[-1] - t[0]) / (n - 1) * np.arange(n)
        for name, a in (("t_s", t), ("u", u), ("y", y)):
            a = np.array(a, dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "resampled", resampled)
        object.__setattr__(self, "intersample", hold)

    @property
    def dt_s(self) -> float:
        """The (uniform) sample interval."""
        return float(self.t_s[1] - self.t_s[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def __len__(self) -> int:
        return int(self.t_s.size)

    @classmethod
    def from_samples(
        cls, u: np.ndarray, y: np.ndarray, dt_s: float, start_s: float = 0.0
    ) -> Record:
        """A record of equally spaced samples, for files without a time column."""
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise RecordError(f"sample interval must be > 0 s, got {dt_s}")
        n = np.asarray(y).size
        return cls(start_s + dt_s * np.arange(n), u, y)

    @classmethod
    def with_ramp_input(
        cls,
        t_s: np.ndarray,
        y: np.ndarray,
        ramp_time_s: float,
        input_final: float,
        start_s: float = 0.0,
        input_initial: float = 0.0,
    ) -> Record:
        """A record whose input is the analytic ramp (27), when only the response was logged.

        This is the situation of the paper's Table 1.
        """
        ramp = Ramp(ramp_time_s, input_final, start_s, input_initial)
        t = _as_1d("t_s", t_s)
        return cls(t, ramp(t), y, ramp=ramp)


def intersample_of(u: np.ndarray) -> Literal["foh", "zoh"]:
    """``"zoh"`` when the input moves in jumps: all of its change within one sample step (a
    sampled step), or a staircase (most moving samples repeat the one before); else
    ``"foh"`` (a sampled continuous signal, a ramp)."""
    du = np.diff(u)
    total = float(np.sum(np.abs(du)))
    if total == 0:
        return "zoh"  # it never moves: a step from rest at the first sample, if anything
    if float(np.max(np.abs(du))) >= STEP_SHARE * total:
        return "zoh"
    moving = np.flatnonzero(np.abs(du) > 1e-9 * total)
    span = du[moving[0] : moving[-1] + 1]
    repeats = np.count_nonzero(np.abs(span) <= 1e-9 * total)
    return "zoh" if repeats > 0.5 * span.size else "foh"


def _ramp_hold(ramp: Ramp) -> Literal["foh", "zoh"]:
    """An analytic step is held from its instant on; an analytic ramp is continuous."""
    return "zoh" if ramp.ramp_time_s == 0 else "foh"


def _as_1d(name: str, values: object) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"{name} must be an array of numbers: {exc}") from None
    if a.ndim != 1:
        raise RecordError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a
