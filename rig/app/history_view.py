"""The history as a person reads it: the drives, a drive's campaigns, a figure's trend per
line speed, the drift verdict (rich tables, plain text when piped)."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from rich.console import Group
from rich.table import Table
from rich.text import Text

from rig.app.console import table
from rig.app.drift import DriftReport
from rig.app.figures import DAMPING, DEAD_TIME, GAIN, LAG, NATURAL_FREQUENCY, interval
from rig.io.history_db import StoredCampaign

TREND_FIGURES = (GAIN, LAG, NATURAL_FREQUENCY, DAMPING, DEAD_TIME)
"""What ``--trend`` prints per campaign: the two the cut length depends on first."""


def when(utc: str) -> str:
    """``2026-12-15 01:27`` from the stored ISO time (UTC)."""
    return utc[:16].replace("T", " ")


def drives_view(drives: Sequence[tuple[str, str, int, str]], where: str) -> Table:
    t = table(("drive", "left"), ("name", "left"), "campaigns", ("latest (UTC)", "left"),
              title=f"drives in {where}")  # fmt: skip
    for drive_id, name, count, latest in drives:
        t.add_row(drive_id, "" if name == drive_id else name, str(count), when(latest))
    return t


def campaigns_view(campaigns: Sequence[StoredCampaign], baseline_uid: str | None) -> Table:
    drive = campaigns[0].drive_id if campaigns else ""
    t = table(("started (UTC)", "left"), ("campaign", "left"), ("status", "left"),
              ("line speeds m/min", "left"), ("folder", "left"),
              title=f"campaigns of {drive}")  # fmt: skip
    for c in campaigns:
        speeds = ", ".join(
            f"{s['line_speed_m_min']:g}" + ("" if s["status"] == "ok" else "!") for s in c.speeds
        )
        mark = " (baseline)" if c.uid == baseline_uid else ""
        t.add_row(when(c.started_utc), c.uid[:12] + mark, c.status, speeds, c.folder)
    return t


def trend_view(campaigns: Sequence[StoredCampaign]) -> Group:
    """Per line speed, one row per campaign: the figures with their 95 % intervals."""
    speeds = sorted({s["line_speed_m_min"] for c in campaigns for s in c.speeds})
    parts: list[object] = []
    for v in speeds:
        t = table(("started (UTC)", "left"), *(f.label for f in TREND_FIGURES),
                  ("note", "left"), title=f"{v:g} m/min")  # fmt: skip
        reasons: list[str] = []  # under the table, as the campaign's: they are sentences
        for c in campaigns:
            row = next((s for s in c.speeds if s["line_speed_m_min"] == v), None)
            if row is None:
                continue
            cells = []
            for key, std_key, scale, _, digits in TREND_FIGURES:
                value, std = row.get(key), row.get(std_key)
                if key == DEAD_TIME.key and not value:
                    value = None  # no dead time in the model: '-', as the campaign's table
                shown = None if value is None else scale * value
                cells.append(interval(shown, None if std is None else scale * std, digits, " +-"))
            note = "" if row["status"] == "ok" else row["status"]
            if row.get("rate_limited"):
                note = "rate-limited"
            elif note and row.get("reason"):
                reasons.append(textwrap.fill(f"{when(c.started_utc)}: {note}: {row['reason']}",
                                             width=100, subsequent_indent="    "))  # fmt: skip
            t.add_row(when(c.started_utc), *cells, note)
        parts += [t, *(Text(r) for r in reasons), Text("")]
    parts.append(Text("+-: 95% intervals"))
    return Group(*parts)


def drift_view(report: DriftReport, baseline: StoredCampaign, latest: StoredCampaign) -> Group:
    # The heading on a line of its own: as the table's title it would wrap to the table's width.
    heading = Text(f"drift of {report.drive_id}: campaign of {when(latest.started_utc)} against "
                   f"the baseline of {when(baseline.started_utc)} (UTC)", style="bold")  # fmt: skip
    t = table("v_line m/min", "dT_eq ms", "dK", "cut error mm", "95% mm", ("verdict", "left"))
    for s in report.speeds:
        if not s.compared:
            t.add_row(f"{s.line_speed_m_min:g}", "-", "-", "-", "-", f"not compared: {s.note}")
            continue
        assert s.cut_error_mm is not None and s.interval_mm is not None
        assert s.d_t_eq_s is not None and s.d_gain is not None
        verdict = Text("DRIFT", style="bold red") if s.alarm else Text("ok", style="green")
        if s.note:
            verdict.append(f" ({s.note})")
        t.add_row(f"{s.line_speed_m_min:g}", f"{1e3 * s.d_t_eq_s:+.2f}", f"{s.d_gain:+.4f}",
                  f"{s.cut_error_mm:+.2f}", f"{s.interval_mm:.2f}", verdict)  # fmt: skip
    if report.note:
        line = Text(f"not compared with the baseline: {report.note}", style="bold")
    elif report.alarm:
        line = Text(
            f"drift alarm: the cut-length error exceeds both its 95% interval and the "
            f"tolerance of {report.tolerance_mm:g} mm; re-commission the drive "
            "(rig campaign, then rig history --baseline)",
            style="bold red",
        )
    else:
        line = Text(f"no drift beyond the tolerance of {report.tolerance_mm:g} mm")
    return Group(heading, t, line)
