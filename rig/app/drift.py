"""Has the drive changed since its baseline, by what the line would notice?

The cut controller runs with the baseline's compensation: it starts its ramp T_eq,b early
and commands v / K_b. A drive that now has T_eq and K puts the carriage, at the cut,

    e = v [(K / K_b - 1) t_move - (T_eq - T_eq,b)]

from the mark (``rig.app.cutcycle``'s offset, to first order): t_move is how long the
carriage has, in effect, moved at the line's speed when the saw cuts: the synchronised time
before the cut (``cut_after_sync_s``) and half the ramp, less the lag T_eq,b. Its standard
error comes from the four figures' (independent campaigns; K and T_eq of one fit taken as
uncorrelated, which overstates it a little: both grow with the leakage). A line speed
drifts when |e| exceeds both its combined 95 % interval (1.96 sigma) and the tolerance: the
change is real and it costs cut length.

Only line speeds usable in both campaigns are compared (identified, not rate-limited); the
others are listed with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

Z95 = 1.96
DEFAULT_TOLERANCE_MM = 0.5
DEFAULT_CUT_AFTER_SYNC_S = 0.9
"""``rig.app.cutcycle.DEFAULT_SYNC_S``: the saw cuts this long after its ramp's end."""


@dataclass(frozen=True)
class SpeedDrift:
    line_speed_m_min: float
    compared: bool
    note: str = ""
    cut_error_mm: float | None = None
    """Carriage minus mark at the cut with the baseline's compensation (negative: behind)."""
    interval_mm: float | None = None
    """Half width of the combined 95 % interval of ``cut_error_mm``."""
    d_t_eq_s: float | None = None
    d_gain: float | None = None
    alarm: bool = False


@dataclass(frozen=True)
class DriftReport:
    drive_id: str
    baseline_uid: str
    latest_uid: str
    tolerance_mm: float
    speeds: tuple[SpeedDrift, ...]
    note: str = ""
    """Why nothing was compared, when the two campaigns cannot be (``incomparable``)."""

    @property
    def alarm(self) -> bool:
        return any(s.alarm for s in self.speeds)

    @property
    def worst(self) -> SpeedDrift | None:
        compared = [s for s in self.speeds if s.compared and s.cut_error_mm is not None]
        return max(compared, key=lambda s: abs(s.cut_error_mm or 0.0), default=None)


def usable(row: Mapping[str, Any]) -> str | None:
    """Why a line speed's row cannot be compared, or None."""
    if row.get("status") != "ok":
        return f"not identified ({row.get('reason') or row.get('status')})"
    if row.get("rate_limited"):
        return "rate-limited: its model describes the limit"
    if row.get("t_eq_s") is None or row.get("gain") is None:
        return "no T_eq or K"
    return None


def speed_drift(
    base: Mapping[str, Any],
    now: Mapping[str, Any],
    *,
    tolerance_mm: float = DEFAULT_TOLERANCE_MM,
    cut_after_sync_s: float = DEFAULT_CUT_AFTER_SYNC_S,
) -> SpeedDrift:
    v_min = float(now["line_speed_m_min"])
    for who, row in (("baseline", base), ("latest", now)):
        why = usable(row)
        if why is not None:
            return SpeedDrift(v_min, False, f"{who}: {why}")
    v = v_min / 60.0
    k_b, k = float(base["gain"]), float(now["gain"])
    t_b, t = float(base["t_eq_s"]), float(now["t_eq_s"])
    t_move = max(cut_after_sync_s + 0.5 * float(now.get("ramp_time_s") or 0.0) - t_b, 0.0)
    error_m = v * ((k / k_b - 1.0) * t_move - (t - t_b))
    var_k = _var(now, "gain_std") + (k / k_b) ** 2 * _var(base, "gain_std")
    var_t = _var(now, "t_eq_std_s") + _var(base, "t_eq_std_s")
    sigma_m = v * math.sqrt((t_move / k_b) ** 2 * var_k + var_t)
    error_mm, interval_mm = 1e3 * error_m, 1e3 * Z95 * sigma_m
    alarm = abs(error_mm) > max(interval_mm, tolerance_mm)
    note = "" if any(base.get(k) is not None for k in ("gain_std", "t_eq_std_s")) else "no interval"
    return SpeedDrift(v_min, True, note, error_mm, interval_mm, t - t_b, k - k_b, alarm)


def _var(row: Mapping[str, Any], key: str) -> float:
    std = row.get(key)
    return float(std) ** 2 if std is not None else 0.0


def drift(
    drive_id: str,
    baseline_uid: str,
    baseline: Sequence[Mapping[str, Any]],
    latest_uid: str,
    latest: Sequence[Mapping[str, Any]],
    *,
    tolerance_mm: float = DEFAULT_TOLERANCE_MM,
    cut_after_sync_s: float = DEFAULT_CUT_AFTER_SYNC_S,
) -> DriftReport:
    """The latest campaign against the baseline, line speed by line speed (those in both)."""
    base = {float(r["line_speed_m_min"]): r for r in baseline}
    out = []
    for row in sorted(latest, key=lambda r: float(r["line_speed_m_min"])):
        v = float(row["line_speed_m_min"])
        if v not in base:
            out.append(SpeedDrift(v, False, "not in the baseline"))
            continue
        out.append(speed_drift(base[v], row, tolerance_mm=tolerance_mm,
                               cut_after_sync_s=cut_after_sync_s))  # fmt: skip
    return DriftReport(drive_id, baseline_uid, latest_uid, tolerance_mm, tuple(out))


def incomparable(
    drive_id: str,
    baseline_uid: str,
    latest_uid: str,
    latest: Sequence[Mapping[str, Any]],
    note: str,
    *,
    tolerance_mm: float = DEFAULT_TOLERANCE_MM,
) -> DriftReport:
    """A report that compares nothing, and says why: no alarm can come of it."""
    speeds = sorted({float(r["line_speed_m_min"]) for r in latest})
    rows = tuple(SpeedDrift(v, False, "read by another rule than the baseline") for v in speeds)
    return DriftReport(drive_id, baseline_uid, latest_uid, tolerance_mm, rows, note)
