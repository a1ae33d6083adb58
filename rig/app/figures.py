"""The model's figures a person follows across line speeds and campaigns: one table for the
schedule's plot, the trend's plot and recording, and the trend's text tables."""

from __future__ import annotations

from typing import NamedTuple


class FigureSpec(NamedTuple):
    key: str
    """The summary row's (and the history's) key."""
    std_key: str
    """Its standard error's key."""
    scale: float
    """Row value to shown value (s to ms)."""
    label: str
    digits: int


GAIN = FigureSpec("gain", "gain_std", 1.0, "K", 4)
NATURAL_FREQUENCY = FigureSpec("wn_rad_s", "wn_std_rad_s", 1.0, "wn rad/s", 2)
DAMPING = FigureSpec("zeta", "zeta_std", 1.0, "zeta", 3)
LAG = FigureSpec("t_eq_s", "t_eq_std_s", 1e3, "T_eq ms", 1)
DEAD_TIME = FigureSpec("delay_s", "delay_std_s", 1e3, "Td ms", 1)
PANELS = (GAIN, NATURAL_FREQUENCY, DAMPING, LAG)
"""The four a schedule and a trend plot, one panel each."""


def interval(value: float | None, std: float | None, digits: int, sep: str = "+-") -> str:
    """value +- 1.96 std (the 95% interval), or the value alone; the one way every table
    writes one."""
    if value is None:
        return "-"
    if std is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f}{sep}{1.96 * std:.{digits}f}"
