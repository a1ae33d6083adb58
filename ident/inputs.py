"""What the input did: where its ramp starts, how long it lasts, where it settles.

The moment method needs x(inf), and for the closed form (30) the ramp time tau. A measured
input is read as linear between samples (the view the simulation takes too); if it is a
ramp-to-hold within tolerance, eq. (30) applies, else its deficit is integrated numerically.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ident.errors import InputError
from ident.record import Ramp
from ident.stats import fit_line

MOVE_FRACTION = 0.02
"""Share of the input's total change that counts as 'moved' (start) or 'arrived' (end)."""
MAX_BASELINE_REFITS = 5


class InputKind(StrEnum):
    RAMP = "ramp"
    """Ramp-to-hold (27): eq. (30) gives the input moments in closed form."""
    GENERAL = "general"
    """Settles to a finite value some other way: the input moments are integrated."""


@dataclass(frozen=True)
class InputFacts:
    kind: InputKind
    start_s: float
    """Ramp start on the record's time axis; t = 0 of the method."""
    ramp_time_s: float | None
    """tau of eq. (27); None for a general input."""
    initial: float
    final: float
    from_rest: bool = False
    """The input moves from the record's first sample (or never moves): the instant before
    the record is taken as rest, x = 0 (the paper's x(t) = 0 for t < 0)."""

    def as_ramp(self) -> Ramp | None:
        """The analytic input, for a ramp: noise-free, as eq. (30) assumes."""
        if self.kind is not InputKind.RAMP or self.ramp_time_s is None:
            return None
        return Ramp(self.ramp_time_s, self.final, self.start_s, self.initial)

    @property
    def change(self) -> float:
        """x(inf) of the method: the input's final value measured from its initial one."""
        return self.final - self.initial


def from_ramp(ramp: Ramp) -> InputFacts:
    return InputFacts(InputKind.RAMP, ramp.start_s, ramp.ramp_time_s, ramp.initial, ramp.final)


def analyse_input(t_s: np.ndarray, u: np.ndarray, tail: slice, hold: str = "foh") -> InputFacts:
    """Find the start, tau and final value of a measured input; ``tail`` selects its end.

    ``hold="zoh"``: the input is held between samples, so it starts where it first leaves
    its initial value (a step at that sample, or a staircase from it). An input that never
    moves, or moves from the first sample, started from rest before the record."""
    final = float(np.mean(u[tail]))
    first_guess = float(u[0])
    change = final - first_guess
    scale = max(float(np.max(np.abs(u))), np.finfo(float).tiny)
    if abs(change) <= 1e-9 * scale:
        if abs(final) <= 1e-9 * scale or np.max(np.abs(u - final)) > MOVE_FRACTION * abs(final):
            raise InputError(
                "the input does not change between the record's start and end; "
                "identification needs a ramp or step in the input column"
            )
        # At its final value from the first sample: a step from rest at the record's start.
        return InputFacts(InputKind.RAMP, float(t_s[0]), 0.0, 0.0, final, from_rest=True)
    band = MOVE_FRACTION * abs(change)
    moved = np.flatnonzero(np.abs(u - first_guess) > band)
    dep = int(moved[0])
    # Off zero at the first sample and moving at once: it was already on its way, from rest
    # before the record.
    from_rest = dep == 1 and abs(first_guess) > MOVE_FRACTION * abs(final)
    initial = 0.0 if from_rest else float(np.mean(u[:dep]))
    change = final - initial
    band = MOVE_FRACTION * abs(change)
    tail_idx = np.arange(u.size)[tail]
    if np.max(np.abs(u[tail_idx] - final)) > band:
        raise InputError(
            "the input has not settled at the record's end (it varies by more than "
            f"{100 * MOVE_FRACTION:g}% of its change in the tail window); hold it constant "
            "until the record ends"
        )
    away = np.flatnonzero(np.abs(u - final) > band)
    end = int(away[-1]) + 1 if away.size else 0  # first sample of the final hold
    start_idx = max(dep - 1, 0)  # last sample at the initial value
    if hold == "zoh":
        return _held(t_s, u, final, from_rest)
    ramp = _fit_ramp(t_s, u, start_idx, end, initial, final)
    # The 2% band lets the ramp's first samples into the baseline (all of the baseline when
    # the ramp starts at the first sample); refit on the samples before the fitted start
    # until that set stops changing.
    n_before = dep
    for _ in range(MAX_BASELINE_REFITS):
        if ramp is None or ramp.ramp_time_s <= 0 or from_rest:
            break
        before = int(np.count_nonzero(t_s <= ramp.start_s))
        if before in (0, n_before):
            break
        n_before = before
        initial = float(np.mean(u[:before]))
        ramp = _fit_ramp(t_s, u, start_idx, end, initial, final)
    if ramp is not None:
        resid = np.abs(ramp(t_s) - u)
        noise = float(np.std(u[:dep])) if dep > 2 else 0.0
        if np.max(resid) <= max(band, 4 * noise):
            facts = from_ramp(ramp)
            return InputFacts(facts.kind, facts.start_s, facts.ramp_time_s, facts.initial,
                              facts.final, from_rest)  # fmt: skip
    return InputFacts(InputKind.GENERAL, float(t_s[start_idx]), None, initial, final, from_rest)


def _held(t_s: np.ndarray, u: np.ndarray, final: float, from_rest: bool) -> InputFacts:
    """A held input starts at the sample where it first leaves its initial value (the
    samples before it, or rest at 0 when it is off zero from the first sample on): a step
    when it jumps to its final value there at once, else a staircase (its moments are then
    integrated exactly, interval by interval)."""
    tiny = 1e-9 * max(abs(final - u[0]), abs(final))
    first = 0 if from_rest else int(np.flatnonzero(np.abs(u - u[0]) > tiny)[0])
    initial = 0.0 if from_rest else float(np.mean(u[:first]))
    start = float(t_s[first])
    if np.all(np.abs(u[first:] - final) <= tiny):
        return InputFacts(InputKind.RAMP, start, 0.0, initial, final, from_rest)
    return InputFacts(InputKind.GENERAL, start, None, initial, final, from_rest)


def _fit_ramp(
    t_s: np.ndarray, u: np.ndarray, start_idx: int, end: int, initial: float, final: float
) -> Ramp | None:
    """The ramp-to-hold through the moving samples; the caller checks how well it fits."""
    level = (u[start_idx : end + 1] - initial) / (final - initial)
    t = t_s[start_idx : end + 1]
    inner = (level > 0.05) & (level < 0.95)
    if np.count_nonzero(inner) >= 2:
        slope, intercept, _, _ = fit_line(t[inner], level[inner])
        if slope <= 0:
            return None
        return Ramp(1.0 / slope, final, float(-intercept / slope), initial)
    # A jump within a step or two: linear between the last low and the first high sample.
    lo = int(np.flatnonzero(level <= 0.05)[-1]) if np.any(level <= 0.05) else 0
    above = np.flatnonzero((level >= 0.95) & (np.arange(level.size) > lo))
    hi = int(above[0]) if above.size else level.size - 1
    return Ramp(float(t[hi] - t[lo]), final, float(t[lo]), initial)
