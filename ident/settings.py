"""How ``identify`` works a record: every choice a caller can make, each default once.

The campaign's config embeds these settings (``[campaign.ident]`` in a bench TOML), ``rig
identify`` builds them from its flags, and ``identify`` takes them: the defaults below are
the only ones. Checked when built, with errors that name the setting.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

METHODS = ("refined", "moments")
BASELINES = ("auto", "zero", "fit")
MAX_ORDER_LIMIT = 6
"""Beyond this the t^k/k! weights turn the moments into noise for any real record."""


@dataclass(frozen=True)
class Settings:
    method: Literal["refined", "moments"] = "refined"
    """refined: the moment estimate refined by output error, with covariance, BIC order and
    dead time; moments: the paper's method alone."""
    order: int | None = None
    """Fix the order; None lets the rule (moments) or BIC (refined) choose."""
    max_order: int = 4
    """Highest order in the ladder."""
    order_threshold: float = 0.5
    """The paper's rule: a higher order is taken while it leaves at most this share of the
    lower order's misfit (``ident.order``)."""
    tail_window_s: float | None = None
    """The stretch at the end averaged for y(inf); None: the last 10% after the ramp."""
    tail_tolerance: float = 1e-3
    """Truncation condition (16): the largest relative change of any coefficient that the
    part of the response beyond the record may cause."""
    estimate_required_length: bool = True
    """On an unsettled record, estimate how long it must be (a settling check run while
    recording only needs the yes or no)."""
    baseline: Literal["auto", "zero", "fit"] = "auto"
    """The response's offset: ``zero`` (at rest at 0 before the ramp, the problem as the
    paper poses it), ``fit`` (a parameter of the refined fit), ``auto`` (fit only when at
    least 10 samples before the ramp pin it)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.baseline not in BASELINES:
            raise ValueError(
                f"baseline must be one of {', '.join(BASELINES)}, got {self.baseline!r}"
            )
        _check_int("max_order", self.max_order, 1, MAX_ORDER_LIMIT)
        if self.order is not None:
            _check_int("order", self.order, 1, self.max_order)
        _check_positive("order_threshold", self.order_threshold)
        _check_positive("tail_tolerance", self.tail_tolerance)
        if self.tail_window_s is not None:
            _check_positive("tail_window_s", self.tail_window_s, " s")


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {value}")


def _check_positive(name: str, value: object, unit: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be > 0{unit}, got {value}")
