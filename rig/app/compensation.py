"""What the line's cut controller needs from a campaign: per line speed the trigger advance
and the setpoint correction, with the cut-length error they leave.

A velocity drive on a steady ramp follows K x(t - T_eq) (T_eq = a_1/a_0 + Td, paper eq. 40),
so the carriage reaches the pipe's speed T_eq late and, with K != 1, at the wrong speed. The
cut controller starts its ramp ``advance_s`` earlier than an ideal drive would need (its own
ramp's lag comes on top: tau/2 for a continuous ramp) and commands v_line / (60 K). The
measured T_eq holds the velocity feedback's own transport delay, which the carriage's
position does not: ``advance_s = T_eq - feedback_delay_s``.

What is left: the lag's 95 % interval times the line speed (``residual_mm``), and a drift
from K's interval for every second the carriage stays synchronised before the cut
(``drift_mm_per_s``). Between measured speeds (``Compensation.at``, ``RULE``): T_eq and K
linear in 1/v_line between the two neighbours, the larger of their intervals; outside the
measured speeds, or next to a rate-limited run, nothing: the speed must be measured. A
rate-limited run's model describes the limit, not the drive, and is left out.
"""

from __future__ import annotations

import bisect
import textwrap
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rich.console import Group
from rich.text import Text

from rig.app.console import table, to_text
from rig.errors import RigError
from rig.io.storage import write_json, write_table_csv

DELAY_NOT_GIVEN = "not given (campaign.feedback_delay_s): the advance includes it"
"""The feedback delay's source on a real drive whose config does not give it (0 s)."""

COMPENSATION_JSON, COMPENSATION_CSV = "compensation.json", "compensation.csv"
Z95 = 1.96

RULE = (
    "T_eq and K linear in 1/v_line between the two measured neighbours, with the larger of "
    "their intervals; outside the measured speeds, or next to a rate-limited run, not covered: "
    "measure that speed"
)
"""Why 1/v_line: the drive's losses at a steady speed (leakage against the friction's
pressure, Coulomb and viscous) make its velocity deficit a + b v, so K = 1 - b - a/v is
linear in 1/v; the lag's friction share behaves alike."""


class NotCoveredError(RigError):
    """A line speed the campaign's linear runs do not cover."""


@dataclass(frozen=True)
class CompensationRow:
    line_speed_m_min: float
    usable: bool
    """A linear run that was identified: the line may use this row."""
    note: str
    t_eq_s: float | None = None
    t_eq_ci95_s: float | None = None
    """Half width of the 95 % interval of T_eq."""
    advance_s: float | None = None
    """Start the ramp this much earlier than an ideal drive needs (T_eq less the feedback
    delay)."""
    gain: float | None = None
    gain_ci95: float | None = None
    setpoint_factor: float | None = None
    """Command v_line / 60 times this (1 / K)."""
    residual_mm: float | None = None
    """Cut-length error left by the lag's interval."""
    drift_mm_per_s: float | None = None
    """Offset growth from K's interval per second synchronised before the cut."""
    design_lag_mm: float | None = None
    """v_line (T_eq - feedback delay - T_eq_design): the carriage's lag behind the mark
    with the design's advance."""
    design_drift_mm_per_s: float | None = None
    """v_line (1 - K): how fast the carriage falls behind the mark, per second synchronised,
    without the gain correction."""

    @property
    def setpoint_m_s(self) -> float:
        return self.line_speed_m_min / 60.0


@dataclass(frozen=True)
class Compensation:
    rows: tuple[CompensationRow, ...]
    design_t_eq_s: float
    feedback_delay_s: float
    feedback_delay_source: str = ""
    rule: str = RULE

    def at(self, line_speed_m_min: float) -> CompensationRow:
        """The compensation at any line speed, by the module's rule."""
        rows = sorted(self.rows, key=lambda r: r.line_speed_m_min)
        speeds = [r.line_speed_m_min for r in rows]
        v = line_speed_m_min
        exact = [r for r in rows if r.line_speed_m_min == v]
        if exact:
            if not exact[0].usable:
                raise NotCoveredError(f"{v:g} m/min: {exact[0].note}")
            return exact[0]
        i = bisect.bisect_left(speeds, v)
        if i in (0, len(rows)):
            raise NotCoveredError(
                f"{v:g} m/min is outside the measured speeds ({speeds[0]:g}-{speeds[-1]:g} m/min)"
            )
        low, high = rows[i - 1], rows[i]
        for r in (low, high):
            if not r.usable:
                raise NotCoveredError(
                    f"{v:g} m/min: its neighbour {r.line_speed_m_min:g} m/min is not usable "
                    f"({r.note})"
                )
        share = (1 / v - 1 / low.line_speed_m_min) / (
            1 / high.line_speed_m_min - 1 / low.line_speed_m_min
        )
        assert low.t_eq_s is not None and high.t_eq_s is not None
        assert low.gain is not None and high.gain is not None
        t_eq = low.t_eq_s + share * (high.t_eq_s - low.t_eq_s)
        gain = low.gain + share * (high.gain - low.gain)
        return _row(
            v,
            t_eq,
            max(low.t_eq_ci95_s or 0.0, high.t_eq_ci95_s or 0.0),
            gain,
            max(low.gain_ci95 or 0.0, high.gain_ci95 or 0.0),
            self.feedback_delay_s,
            self.design_t_eq_s,
            "interpolated",
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "rule": self.rule,
            "design_t_eq_s": self.design_t_eq_s,
            "feedback_delay_s": self.feedback_delay_s,
            "feedback_delay_source": self.feedback_delay_source,
            "speeds": [asdict(r) for r in self.rows],
        }


def _row(
    v: float,
    t_eq_s: float,
    t_eq_ci95_s: float,
    gain: float,
    gain_ci95: float,
    delay_s: float,
    design_s: float,
    note: str,
) -> CompensationRow:
    v_m_s = v / 60.0
    return CompensationRow(
        line_speed_m_min=v,
        usable=True,
        note=note,
        t_eq_s=t_eq_s,
        t_eq_ci95_s=t_eq_ci95_s,
        advance_s=t_eq_s - delay_s,
        gain=gain,
        gain_ci95=gain_ci95,
        setpoint_factor=1.0 / gain,
        residual_mm=1e3 * v_m_s * t_eq_ci95_s,
        drift_mm_per_s=1e3 * v_m_s * gain_ci95 / gain,
        design_lag_mm=1e3 * v_m_s * (t_eq_s - delay_s - design_s),
        design_drift_mm_per_s=1e3 * v_m_s * (1.0 - gain),
    )


def compensation(
    rows: list[dict[str, Any]],
    design_t_eq_s: float,
    feedback_delay_s: float,
    feedback_delay_source: str = "",
) -> Compensation:
    """From the campaign's summary rows (``rig.app.summary``)."""
    out = []
    for r in rows:
        v = float(r["line_speed_m_min"])
        if r.get("status") != "ok" or r.get("t_eq_s") is None or r.get("gain") is None:
            out.append(
                CompensationRow(v, False, f"not identified ({r.get('reason') or r.get('status')})")
            )
            continue
        t_std, k_std = r.get("t_eq_std_s"), r.get("gain_std")
        row = _row(
            v,
            float(r["t_eq_s"]),
            Z95 * float(t_std) if t_std is not None else 0.0,
            float(r["gain"]),
            Z95 * float(k_std) if k_std is not None else 0.0,
            feedback_delay_s,
            design_t_eq_s,
            "measured" if t_std is not None else "measured, no interval",
        )
        if r.get("rate_limited"):
            row = CompensationRow(
                v, False, "rate-limited: the model describes the limit, not the drive",
                t_eq_s=row.t_eq_s, gain=row.gain,
            )  # fmt: skip
        out.append(row)
    return Compensation(tuple(out), design_t_eq_s, feedback_delay_s, feedback_delay_source)


def write_compensation(folder: Path, comp: Compensation) -> None:
    write_json(folder / COMPENSATION_JSON, comp.as_dict())
    write_table_csv(folder / COMPENSATION_CSV, [asdict(r) for r in comp.rows])


def compensation_view(comp: Compensation) -> Group:
    """The table ``rig campaign`` prints under the schedule."""
    source = comp.feedback_delay_source
    if source == DELAY_NOT_GIVEN:  # 0 s: the advance keeps the drive's own delay
        delay = f"feedback delay {source}"
    else:
        given = f", {source}" if source else ""
        delay = (f"feedback delay {1e3 * comp.feedback_delay_s:.1f} ms{given}, left out of "
                 "the advance")  # fmt: skip
    t = table("v_line m/min", "advance ms", "1/K", "after mm", "after mm/s", "before mm",
              "before mm/s", ("note", "left"),
              title=f"compensation for the cut controller ({delay})")  # fmt: skip
    # A long note (a run's whole reason) wraps in its column; the figures keep their width.
    t.columns[-1].no_wrap = False
    for r in comp.rows:
        before = (_mm(r.design_lag_mm), _mm(r.design_drift_mm_per_s))
        if not r.usable:
            t.add_row(f"{r.line_speed_m_min:g}", "-", "-", "-", "-", *before, r.note)
            continue
        assert r.advance_s is not None and r.t_eq_ci95_s is not None
        t.add_row(
            f"{r.line_speed_m_min:g}",
            f"{1e3 * r.advance_s:.1f} +-{1e3 * r.t_eq_ci95_s:.1f}",
            f"{r.setpoint_factor:.4f}",
            _mm(r.residual_mm),
            _mm(r.drift_mm_per_s),
            *before,
            r.note,
        )
    notes = [
        "advance: start the ramp this much earlier than an ideal drive needs (T_eq - feedback "
        "delay, 95% interval); command v_line/60 x 1/K.",
        "after / before: the carriage's offset from the mark at the cut with this compensation "
        "(from the intervals) and with the design's T_eq_design and no gain correction: mm, "
        "plus mm per second synchronised before the cut.",
        f"between speeds: {comp.rule}.",
    ]
    wrapped = [textwrap.fill(n, width=100, subsequent_indent="  ") for n in notes]
    return Group(t, *(Text(n) for n in wrapped))


def format_compensation(comp: Compensation) -> str:
    return to_text(compensation_view(comp))


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"
