"""``identify``: from a record to an all-pole model, as a short pipeline of named steps.

Steps (paper's equation numbers): ``prepare`` the record (the input's ramp start, tau and
x(inf); offsets; t = 0 at the ramp start; y(inf) from the tail window); the moments of the
deficits on [0, t_n] by Simpson's rule (17)-(26), with eq. (30) for a ramp input; the
recursion (6), (13) for a_0..a_(max_order+1); one model per order and the order rule
(``ladder``); the truncation condition (16) (``truncation``); for the refined method the
output-error refinement of the ladder.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from ident import moments as mom
from ident.errors import IdentError, ModelError, RecordError
from ident.ladder import (
    build_rungs,
    choose,
    noise_floor,
    reached_order,
    refine_ladder,
    rung_response,
)
from ident.model import AllPoleModel
from ident.preprocess import Prepared, deficit_moments, prepare
from ident.record import Record
from ident.results import Facts, IdentResult, Rung, Uncertainty
from ident.settings import Settings
from ident.truncation import (
    EXTRAPOLATE_LIMIT,
    not_settled,
    required_length,
    tail_noise,
    tail_remainder,
)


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
    warnings: list[str] = []
    prep = prepare(record, settings, warnings)
    # Moments m_0..m_max and p_0..p_max give a_0..a_(max+1): one order more than the ladder
    # shows, so the rule can judge the top order too.
    count = settings.max_order + 1
    m, p = deficit_moments(prep.ts, prep.ys, prep.xs, prep.weights, prep.inp, prep.x_final,
                           prep.y_final, count, prep.hold)  # fmt: skip
    a_all = mom.coefficients(m, p, prep.x_final, prep.y_final, count)
    rungs, responses = build_rungs(a_all, prep, settings.max_order)
    noise = noise_floor(prep.noise_rms, prep.n_pre, prep.ys)
    chosen = _choose_moment_order(rungs, settings, noise, warnings)
    model = AllPoleModel(chosen.a)
    if chosen.order not in responses:  # a fixed order whose top pole is out of reach
        responses[chosen.order] = rung_response(chosen.a, prep)
    y_model, end_state = responses[chosen.order]
    remainder = _check_settled(prep, rungs, chosen, model, y_model, end_state, m, p, settings,
                               noise, warnings)  # fmt: skip
    facts = _facts(record, prep, remainder)
    assert chosen.fit is not None
    result = IdentResult(
        model=model,
        fit=chosen.fit,
        ladder=tuple(rungs[: settings.max_order]),
        order_threshold=settings.order_threshold,
        facts=facts,
        warnings=(),
        t_s=prep.ts,
        u=prep.u_model[prep.first :],
        y=prep.ys,
        y_model=y_model,
        method=settings.method,
        intersample=prep.hold,
        baseline=prep.baseline,
    )
    if settings.method == "refined":
        result = _refined(result, prep, rungs[: settings.max_order], chosen, settings, warnings)
    return replace(result, warnings=tuple(warnings))


def _choose_moment_order(
    rungs: list[Rung], settings: Settings, noise: Any, warnings: list[str]
) -> Rung:
    try:
        return choose(rungs, settings.order, settings.order_threshold, warnings, noise)
    except ModelError:
        if settings.method != "refined" or settings.order is None:
            raise
        # The refinement reaches a fixed order from the stable rungs below it.
        return choose(rungs, None, settings.order_threshold, warnings, noise)


def _check_settled(
    prep: Prepared,
    rungs: list[Rung],
    chosen: Rung,
    model: AllPoleModel,
    y_model: np.ndarray,
    end_state: np.ndarray,
    m: np.ndarray,
    p: np.ndarray,
    settings: Settings,
    noise: Any,
    warnings: list[str],
) -> float:
    """The truncation condition (16): the remainder, or ``NotSettledError`` with how long
    to record. Whether the record has settled is the record's property: for the refined
    method it is judged on the rule's moment model, whatever order is asked for; for either,
    on the order a fixed order's model is at the sampling's reach (its round-off top
    coefficients, whose relative change by the tail means nothing, left out)."""
    judge, y_judge = model, y_model
    ruled = chosen
    if settings.method == "refined" and settings.order is not None:
        ruled = choose(rungs, None, settings.order_threshold, [], noise)
    ruled = rungs[reached_order(ruled.a, prep.h) - 1]
    if ruled.order != chosen.order:
        judge = AllPoleModel(ruled.a)
        y_judge, end_state = rung_response(judge.a, prep)
    tail_ts = slice(prep.tail.start - prep.j0, None)
    noise_std = tail_noise(prep.y, prep.t, prep.tail, prep.noise_rms)
    remainder, by_noise, a_uncut = tail_remainder(judge, m, p, prep.x_final, prep.y_final,
                                                  prep.ts, y_judge, end_state, tail_ts,
                                                  noise_std)  # fmt: skip
    tolerance = settings.tail_tolerance
    if remainder <= tolerance or remainder <= by_noise:
        return remainder  # settled, or what is left is what the noise would leave anyway
    if settings.method == "refined" and remainder <= EXTRAPOLATE_LIMIT:
        warnings.append(
            f"the record ends before the response has quite settled (the cut-off tail changes "
            f"the moment coefficients by {100 * remainder:.2g}%); the refined fit extrapolates "
            "the tail through the model"
        )
        return remainder
    # The uncut coefficients describe the slower tail better than the cut ones.
    try:
        ahead = AllPoleModel(tuple(a_uncut))
    except ModelError:
        ahead = model
    ahead = ahead if ahead.is_stable() else model
    required = None
    if settings.estimate_required_length:
        required = required_length(
            ahead,
            prep.inp,
            prep.ts,
            prep.xs,
            prep.h,
            settings.tail_window_s,
            tolerance,
            prep.hold,
        )
    raise not_settled(
        remainder, tolerance, float(prep.ts[-1]), required, settings.estimate_required_length
    )


def _facts(record: Record, prep: Prepared, remainder: float) -> Facts:
    inp = prep.inp
    return Facts(
        input_kind=inp.kind,
        ramp_start_s=float(inp.start_s),
        ramp_time_s=inp.ramp_time_s,
        x_final=prep.x_final,
        y_final=prep.y_final,
        u_offset=inp.initial,
        y_offset=prep.y_offset,
        record_end_s=float(prep.ts[-1]),
        tail_window_s=prep.tail_s,
        tail_remainder=remainder,
        noise_rms=prep.noise_rms,
        dt_s=prep.h,
        samples=len(record),
        resampled=record.resampled,
    )


def _refined(
    moments_result: IdentResult,
    prep: Prepared,
    rungs: list[Rung],
    chosen: Rung,
    settings: Settings,
    warnings: list[str],
) -> IdentResult:
    """The moment result refined by output error; the moment result if that fails."""
    noise_std = tail_noise(prep.y, prep.t, prep.tail, prep.noise_rms)
    refined = refine_ladder(rungs, chosen, prep, settings.order, warnings, noise_std)
    if refined is None:
        return moments_result
    return replace(
        moments_result,
        model=refined.model,
        fit=refined.fit,
        ladder=refined.ladder,
        facts=replace(moments_result.facts, y_offset=refined.offset),
        y=prep.y[prep.j0 :] - refined.offset,
        y_model=refined.y_model,
        delay_s=refined.delay_s,
        uncertainty=refined.uncertainty,
    )


__all__ = ["Facts", "IdentError", "IdentResult", "Rung", "Uncertainty", "identify"]
