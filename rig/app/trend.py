"""``rig history --trend``: a drive's figures campaign by campaign, as a page and a Rerun
recording.

``trend-<drive>.html``: the figures against campaign time per line speed (95 % intervals,
the baseline dashed), the drift of every campaign against the baseline, the campaigns.
``trend-<drive>.rrd``: the same figures as scalars on the ``campaign`` timeline (each
campaign's start time): ``trend/<figure>/<v>_m_min``, and the drift's cut-length error
under ``drift/<v>_m_min``; scrub the timeline to walk through the campaigns.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Sequence
from pathlib import Path

from ramprig_configs.device import SAMPLING_WORDS
from rig.app import plots
from rig.app.config import HistoryConfig
from rig.app.drift import DriftReport, usable
from rig.app.figures import PANELS
from rig.app.history import against_baseline, stored_feedback_read
from rig.app.history_view import when
from rig.app.htmlreport import escape, grid, page, svg_block
from rig.io.history_db import StoredCampaign
from rig.io.storage import atomic_write_bytes, atomic_write_text, safe_name


def _time(c: StoredCampaign) -> dt.datetime:
    return dt.datetime.fromisoformat(c.started_utc)


def _points(campaigns: Sequence[StoredCampaign]) -> dict[float, list[tuple[dt.datetime, dict]]]:
    out: dict[float, list[tuple[dt.datetime, dict]]] = {}
    for c in campaigns:
        for s in c.speeds:
            if usable(s) is None:
                out.setdefault(s["line_speed_m_min"], []).append((_time(c), s))
    return out


def write_trend(
    folder: Path,
    campaigns: Sequence[StoredCampaign],
    baseline: StoredCampaign | None,
    drifts: dict[str, DriftReport],
) -> tuple[Path, Path]:
    """The page and the recording for one drive; ``drifts`` by campaign uid."""
    drive = campaigns[0].drive_id
    stem = f"trend-{safe_name(drive)}"
    html_path, rrd_path = folder / f"{stem}.html", folder / f"{stem}.rrd"
    atomic_write_text(html_path, _page(drive, campaigns, baseline, drifts))
    atomic_write_bytes(rrd_path, _recording(drive, campaigns, drifts))
    return html_path, rrd_path


def drifts_against(
    campaigns: Sequence[StoredCampaign],
    baseline: StoredCampaign | None,
    cfg_of: Callable[[StoredCampaign], HistoryConfig],
) -> dict[str, DriftReport]:
    """Every campaign but the baseline against it, by uid, with its own bench's tolerance."""
    reports = {c.uid: against_baseline(c, baseline, cfg_of(c)) for c in campaigns}
    return {uid: r for uid, r in reports.items() if r is not None}


def history_section(
    campaigns: Sequence[StoredCampaign],
    baseline: StoredCampaign | None,
    drifts: dict[str, DriftReport],
) -> list[str]:
    """The figures against campaign time and every campaign's cut-length error against the
    baseline (HTML parts): the trend page's body, and report.html's history section."""
    points = _points(campaigns)
    figure = (
        '<p class="note">No campaign has identified the drive at any line speed yet: no '
        "figures to plot.</p>"
    )
    if points:
        with plots.quiet():
            figure = svg_block(plots.trend_figure(points, _time(baseline) if baseline else None))
    speeds = sorted({s["line_speed_m_min"] for c in campaigns for s in c.speeds})
    rows = []
    for c in campaigns:
        report = drifts.get(c.uid)
        mark = " (baseline)" if baseline is not None and c.uid == baseline.uid else ""
        cells = [when(c.started_utc), c.uid[:12] + mark]
        by_speed = {s.line_speed_m_min: s for s in report.speeds} if report else {}
        for v in speeds:
            s = by_speed.get(v)
            if s is not None and report is not None and report.note:
                cells.append("not compared: another feedback rule")
            elif s is None or not s.compared or s.cut_error_mm is None:
                cells.append("-")
            else:
                flag = " DRIFT" if s.alarm else ""
                cells.append(f"{s.cut_error_mm:+.2f} ± {s.interval_mm:.2f}{flag}")
        rows.append(cells)
    tolerance = next(iter(drifts.values())).tolerance_mm if drifts else None
    return [
        figure,
        "<h3>Cut-length error against the baseline's compensation</h3>",
        '<p class="note">carriage minus mark at the cut in mm, with its 95 % interval; DRIFT: '
        "beyond both the interval and the tolerance"
        + (f" ({tolerance:g} mm)" if tolerance is not None else "")
        + "</p>",
        grid(["started (UTC)", "campaign", *(f"{v:g} m/min" for v in speeds)], rows),
    ]


def _page(
    drive: str,
    campaigns: Sequence[StoredCampaign],
    baseline: StoredCampaign | None,
    drifts: dict[str, DriftReport],
) -> str:
    body = [
        f"<h1>Trend of {escape(drive)}</h1>",
        f"<p>{len(campaigns)} campaigns, {escape(when(campaigns[0].started_utc))} to "
        f"{escape(when(campaigns[-1].started_utc))} UTC; baseline: "
        f"{escape(when(baseline.started_utc) if baseline else 'none')}</p>",
        *history_section(campaigns, baseline, drifts),
        "<h2>Campaigns</h2>",
        grid(
            ["started (UTC)", "campaign", "status", "feedback", "host", "folder"],
            [
                [
                    when(c.started_utc),
                    c.uid,
                    c.status,
                    SAMPLING_WORDS[stored_feedback_read(c)],
                    c.host,
                    c.folder,
                ]
                for c in campaigns
            ],
        ),
    ]
    return page(f"ramprig trend {drive}", body)


def _recording(
    drive: str, campaigns: Sequence[StoredCampaign], drifts: dict[str, DriftReport]
) -> bytes:
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("ramprig_trend", recording_id=f"trend-{drive}")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    stream = rec.binary_stream()
    rec.set_sinks(stream)
    views = [rrb.TimeSeriesView(origin=f"trend/{_entity(label)}", name=label)
             for *_, label, _ in PANELS]  # fmt: skip
    views.append(rrb.TimeSeriesView(origin="drift", name="cut error against the baseline mm"))
    layout = rrb.Blueprint(rrb.Grid(*views), rrb.TimePanel(state="expanded"))
    speeds = sorted({s["line_speed_m_min"] for c in campaigns for s in c.speeds})
    try:
        rec.send_blueprint(layout, make_active=True, make_default=True)
        for i, v in enumerate(speeds):  # one colour per line speed in every panel
            style = rr.SeriesLines(colors=[_PALETTE[i % len(_PALETTE)]], names=[f"{v:g} m/min"])
            for *_, label, _ in PANELS:
                rec.log(f"trend/{_entity(label)}/{v:g}_m_min", style, static=True)
            rec.log(f"drift/{v:g}_m_min", style, static=True)
        for c in campaigns:
            rec.set_time("campaign", timestamp=_time(c))
            for s in c.speeds:
                if usable(s) is not None:
                    continue
                name = f"{s['line_speed_m_min']:g}_m_min"
                for key, _, scale, label, _ in PANELS:
                    if s.get(key) is not None:
                        rec.log(f"trend/{_entity(label)}/{name}", rr.Scalars(scale * s[key]))
            report = drifts.get(c.uid)
            for d in report.speeds if report else ():
                if d.compared and d.cut_error_mm is not None:
                    rec.log(f"drift/{d.line_speed_m_min:g}_m_min", rr.Scalars(d.cut_error_mm))
        return stream.read(flush=True, flush_timeout_sec=10.0) or b""
    finally:
        rec.disconnect()


_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75)]  # fmt: skip
"""matplotlib's first colours: the page's series and the recording's alike."""


def _entity(label: str) -> str:
    return label.replace(" ", "_").replace("/", "_per_")
