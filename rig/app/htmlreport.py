"""``report.html``: a campaign as a person reads it, in one self-contained file.

Plots are inline SVG (matplotlib), the styles inline, no script and no link out: the file
opens offline in any browser and can be mailed as it is. It shows the drive and the bench,
the warnings first, the gain schedule against line speed with its 95 % intervals, the
compensation for the cut controller with the cut-length error before and after, one plot
per run (command, measured, model, residual; saturated samples shaded) and the package
versions. ``rig report <campaign folder>`` makes it again from the folder's files alone.
"""

from __future__ import annotations

import dataclasses
import html
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ramprig_configs.device import SAMPLING_WORDS
from rig.app import plots
from rig.app.compensation import Compensation, compensation
from rig.app.config import BenchConfig
from rig.app.embedded import feedback_delay
from rig.app.history import HistoryNote, history_at, uncompared
from rig.app.report import device_line, interval
from rig.app.resume import finished_runs, load_snapshot
from rig.app.run import RunResult
from rig.app.summary import read_halted, summary_row
from rig.errors import RigError
from rig.io.storage import atomic_write_text, versions

if TYPE_CHECKING:
    from matplotlib.figure import Figure

REPORT_FILE = "report.html"


@dataclass
class CampaignView:
    """What the report shows, from a campaign that just ran or from its folder."""

    folder: Path
    bench: BenchConfig
    runs: list[RunResult]
    rows: list[dict[str, Any]]
    compensation: Compensation
    halted: str | None = None
    problems: list[str] = field(default_factory=list)
    history: HistoryNote | None = None
    """The drive's history as the campaign's end found it (a section once it holds two)."""


def load_view(folder: Path, history_url: str | None = None) -> CampaignView:
    """A campaign folder read back: its snapshot and finished runs (the frames re-identified
    as ``--resume`` does), the rows and the compensation made anew, and the drive's history
    as the campaign's end found it (``history_url`` over the snapshot's)."""
    bench = load_snapshot(folder)
    runs = [run for _, run in sorted(finished_runs(folder, bench).items())]
    rows = [summary_row(run, bench) for run in runs]
    comp = compensation(rows, bench.campaign.design_t_eq_s, *feedback_delay(bench))
    total = len(bench.campaign.line_speeds_m_min)
    missing = total - len(runs)
    halted = read_halted(folder)
    if halted is None and missing:  # killed before its summary: what the runs tell
        halted = (f"{missing} of the campaign's {total} line speeds "
                  f"{'has' if missing == 1 else 'have'} no finished run")  # fmt: skip
    problems: list[str] = []
    try:
        history = history_at(folder, bench, history_url)
    except RigError as exc:
        history = None
        problems.append(f"{exc}; the report has no history section")
    return CampaignView(folder, bench, runs, rows, comp, halted, problems, history)


def write_report(view: CampaignView) -> Path:
    """Write ``report.html`` whole (``StorageError`` if it cannot be written)."""
    path = view.folder / REPORT_FILE
    atomic_write_text(path, render(view))
    return path


def render(view: CampaignView) -> str:
    with plots.quiet():
        body = [
            f"<h1>Campaign {escape(view.folder.name)}</h1>",
            _drive(view),
            _warnings(view),
            "<h2>Gain schedule</h2>",
            svg_block(plots.schedule_figure(view.rows))
            if plots.has_schedule(view.rows)
            else '<p class="note">No run was identified: no schedule to plot.</p>',
            _schedule_table(view.rows, view.bench.campaign.design_t_eq_s),
            "<h2>Compensation for the cut controller</h2>",
            _compensation(view.compensation),
            svg_block(plots.cut_figure(view.compensation))
            if any(r.usable for r in view.compensation.rows)
            else "",
            *_history(view),
            "<h2>Runs</h2>",
            *(_run(run) for run in view.runs),
            _config(view.bench),
            _versions(),
        ]
    return page(f"ramprig campaign {view.folder.name}", body)


def page(title: str, body: Sequence[str]) -> str:
    """A self-contained page: the report's styles around ``body`` (HTML parts)."""
    return _PAGE.format(title=escape(title), body="\n".join(body))


# -- sections -------------------------------------------------------------------------------


def _drive(view: CampaignView) -> str:
    bench, cfg = view.bench, view.bench.campaign
    bus = bench.bus.bus_kwargs()
    where = ", ".join(f"{k} {v}" for k, v in bus.items()) or "python-can's configuration"
    drive = (
        f"the simulated drive {bench.plant_path.name} on the rig's virtual bus"
        if bench.embedded
        else "the drive on the bus"
    )
    device = next((run.device for run in view.runs if run.device is not None), None)
    if bench.drive.protocol == "canopen":
        eds = Path(bench.drive.eds).name if bench.drive.eds else "drive.eds"
        protocol = f"CANopen, EDS {eds}"
    else:
        protocol = f"DBC {Path(bench.drive.dbc).name if bench.drive.dbc else 'drive.dbc'}"
    rule = bench.feedback_read
    named = "" if rule == "bus" else f" (feedback_sampled = {rule})"
    protocol += f"; feedback {SAMPLING_WORDS[rule]}{named}"
    made = time.strftime("%Y-%m-%d %H:%M", time.localtime())
    return _table(
        [
            ("drive", drive),
            ("protocol", protocol),
            *([("device (SDO)", device_line(device))] if device is not None else []),
            ("node", f"{cfg.node_id} on {where}"),
            ("line speeds", ", ".join(f"{v:g}" for v in cfg.line_speeds_m_min) + " m/min"),
            (
                "design",
                f"wn {cfg.design_wn_rad_s:g} rad/s, zeta {cfg.design_zeta:g}: "
                f"T_eq_design {1e3 * cfg.design_t_eq_s:.1f} ms",
            ),
            ("identification", f"{cfg.ident.method}, order {cfg.ident.order or 'by the ladder'}"),
            ("folder", str(view.folder.resolve())),
            ("report made", made),
        ]
    )


def _history(view: CampaignView) -> list[str]:
    note = view.history
    if note is None or len(note.campaigns) < 2:
        return []
    from rig.app.trend import drifts_against, history_section  # it builds on this module

    drifts = drifts_against(note.campaigns, note.baseline, lambda _: view.bench.history)
    why = uncompared(note.baseline, "this campaign")
    verdict = f"<p>{escape(why[0].upper() + why[1:])}.</p>"
    if note.drift is not None:
        verdict = (
            '<ul class="warn"><li>Drift alarm: this campaign is off its baseline by more than '
            "its interval and the tolerance; re-commission the drive.</li></ul>"
            if note.drift.alarm
            else '<p class="ok">No drift beyond the tolerance against the baseline.</p>'
        )
    return [
        f"<h2>History of this drive ({len(note.campaigns)} campaigns)</h2>",
        verdict,
        *history_section(note.campaigns, note.baseline, drifts),
    ]


def _warnings(view: CampaignView) -> str:
    items = []
    if view.halted:
        items.append(f"The campaign stopped early: {view.halted}")
    items += view.problems
    if view.history is not None and view.history.drift is not None and view.history.drift.alarm:
        items.append("Drift alarm: the drive is off its baseline by more than the tolerance "
                     "(History of this drive, below): re-commission it")  # fmt: skip
    for run in view.runs:
        at = f"{run.line_speed_m_min:g} m/min"
        if run.outcome.status != "ok":
            items.append(f"{at}: {run.outcome.status}: {run.outcome.reason}")
        if run.auto_ramp is not None and len(run.auto_ramp.tries) > 1:
            items.append(f"{at}: auto-ramp: {run.auto_ramp.text()}")
        for w in run.ident.warnings if run.ident else ():
            items.append(f"{at}: {w}")
        if run.saturation is not None and run.auto_ramp is None and run.outcome.status == "ok":
            # What auto-ramp runs again (a run stopped or failed is not a ramp too steep).
            items.append(f"{at}: rig campaign --auto-ramp runs it again with longer ramps")
        for error in run.errors:
            items.append(f"{at}: caught in the run loop: {error}")
        device = run.device or {}
        for key in ("inherited", "journal_problem"):
            if device.get(key):
                items.append(f"{at}: {device[key]}")
        if device.get("give_back_problem") is not None:
            items.append(f"{at}: not given back after the run: {device['give_back_problem']}")
    if not items:
        return '<p class="ok">No warnings: every run ended ok and linear.</p>'
    return '<ul class="warn">' + "".join(f"<li>{escape(i)}</li>" for i in items) + "</ul>"


def _schedule_table(rows: list[dict[str, Any]], design_t_eq_s: float) -> str:
    head = ["v_line m/min", "status", "ramp s", "n", "K", "wn rad/s", "zeta", "Td ms", "T_eq ms",
            "fit %", "dL mm"]  # fmt: skip
    body = []
    for r in rows:
        status = r["status"] + (" (rate-limited)" if r.get("rate_limited") else "")
        if r["order"] is None:  # the reason across the model's columns
            body.append(
                [f"{r['line_speed_m_min']:g}", status, _f(r.get("ramp_time_s"), 3), r["reason"]]
            )
            continue
        body.append(
            [
                f"{r['line_speed_m_min']:g}",
                status,
                _f(r.get("ramp_time_s"), 3),
                str(r["order"]),
                _pm(r["gain"], r.get("gain_std"), 4),
                _pm(r["wn_rad_s"], r.get("wn_std_rad_s"), 3),
                _pm(r["zeta"], r.get("zeta_std"), 3),
                _f(1e3 * r["delay_s"] if r.get("delay_s") else None, 1),
                _pm(1e3 * r["t_eq_s"], 1e3 * r["t_eq_std_s"] if r.get("t_eq_std_s") else None, 1),
                _f(r["fit_percent"], 2),
                _f(r["dL_mm"], 2),
            ]
        )
    note = (
        "+- are 95 % intervals. T_eq = a_1/a_0 + Td. dL = v_line (T_eq - T_eq_design), "
        f"T_eq_design {1e3 * design_t_eq_s:.1f} ms (paper eq. 40)."
    )
    return grid(head, body) + f'<p class="note">{escape(note)}</p>'


def _compensation(comp: Compensation) -> str:
    head = ["v_line m/min", "advance ms", "1/K", "after mm", "after mm/s", "before mm",
            "before mm/s", "note"]  # fmt: skip
    body = []
    for r in comp.rows:
        advance = None if r.advance_s is None else _pm(1e3 * r.advance_s, (r.t_eq_ci95_s or 0)
                                                        * 1e3 / 1.96, 1)  # fmt: skip
        body.append(
            [
                f"{r.line_speed_m_min:g}",
                advance or "-",
                _f(r.setpoint_factor, 4),
                _f(r.residual_mm, 2),
                _f(r.drift_mm_per_s, 2),
                _f(r.design_lag_mm, 2),
                _f(r.design_drift_mm_per_s, 2),
                r.note,
            ]
        )
    source = f" ({comp.feedback_delay_source})" if comp.feedback_delay_source else ""
    notes = [
        f"advance: start the ramp this much earlier than an ideal drive needs: T_eq less the "
        f"feedback delay, {1e3 * comp.feedback_delay_s:.1f} ms{source}; command v_line/60 x 1/K.",
        "after / before: the carriage's offset from the mark at the cut with this compensation "
        "(from the 95 % intervals) and with the design's T_eq_design and no gain correction; "
        "mm, plus mm per second synchronised before the cut.",
        f"Between speeds: {comp.rule}.",
    ]
    return grid(head, body) + "".join(f'<p class="note">{escape(n)}</p>' for n in notes)


def _run(run: RunResult) -> str:
    title = f"Run {run.index}: {run.line_speed_m_min:g} m/min, {run.outcome.status}"
    parts = [f"<h3>{escape(title)}</h3>"]
    facts = [("folder", run.folder.name)]
    if run.ramp_time_s is not None:
        slope = run.setpoint_m_s / max(run.ramp_time_s, 1e-9)
        facts.append(("ramp", f"{run.ramp_time_s:.3g} s ({slope:.2f} m/s^2)"))
    if run.ident is not None:
        m, fit = run.ident.model, run.ident.fit.fit_percent
        facts.append(("model", f"order {m.order}, K {m.gain:.4f}, fit {fit:.2f} %, T_eq "
                               f"{1e3 * run.ident.t_eq_s:.1f} ms"))  # fmt: skip
    if run.saturation is not None:
        facts.append(("saturated", run.saturation.text(run.ident is not None)))
    if run.auto_ramp is not None and len(run.auto_ramp.tries) > 1:
        tries = ", ".join(
            f"{t.ramp_time_s:.3g} s: {t.saturated_samples} saturated"
            + (f" ({t.folder})" if t.folder else "")
            for t in run.auto_ramp.tries
        )
        facts.append(("auto-ramp tries", tries))
    if run.outcome.reason:
        facts.append(("reason", run.outcome.reason))
    parts.append(_table(facts))
    if len(run.record):
        parts.append(svg_block(plots.run_figure(run)))
    return "\n".join(parts)


def _config(bench: BenchConfig) -> str:
    rows = [(k, repr(v)) for k, v in dataclasses.asdict(bench.campaign).items() if k != "ident"]
    rows += [(f"ident.{k}", repr(v)) for k, v in dataclasses.asdict(bench.campaign.ident).items()]
    rows += [(f"bus.{k}", repr(v)) for k, v in dataclasses.asdict(bench.bus).items()]
    if bench.embedded:
        rows.append(("plant", str(bench.plant_path)))
    return (
        f"<details><summary>Bench config ({escape(str(bench.source))})</summary>"
        f"{_table(rows)}</details>"
    )


def _versions() -> str:
    return f"<h2>Versions</h2>{_table(sorted(versions().items()))}"


# -- html -----------------------------------------------------------------------------------


def svg_block(fig: Figure) -> str:
    text = plots.svg(fig)
    return '<div class="fig">' + text[text.index("<svg") :] + "</div>"


def escape(text: str) -> str:
    return html.escape(str(text))


def _f(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _pm(value: float | None, std: float | None, digits: int) -> str:
    return interval(value, std, digits, " ± ")


def _table(rows: Iterable[tuple[str, str]]) -> str:
    cells = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in rows)
    return f'<table class="kv">{cells}</table>'


def grid(head: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """A table; a row shorter than the head has its last cell across the columns left (a
    run's reason where its figures would be), read left to right."""
    top = "".join(f"<th>{escape(h)}</th>" for h in head)
    return f'<table class="grid"><tr>{top}</tr>{"".join(_row(r, len(head)) for r in body)}</table>'


def _row(cells: Sequence[str], columns: int) -> str:
    *first, last = cells
    span = columns - len(first)
    wide = f'<td colspan="{span}">' if span > 1 else "<td>"
    return f"<tr>{''.join(f'<td>{escape(c)}</td>' for c in first)}{wide}{escape(last)}</td></tr>"


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em auto; max-width: 72em; color: #222; }}
h1 {{ font-size: 1.5em; }}
h2 {{ font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }}
h3 {{ font-size: 1em; margin-bottom: 0.3em; }}
table {{ border-collapse: collapse; margin: 0.4em 0; font-size: 0.9em; }}
th, td {{ padding: 0.2em 0.7em; text-align: left; vertical-align: top; }}
table.grid td, table.grid th {{ border: 1px solid #ddd; text-align: right; }}
table.grid td:nth-child(2), table.grid td:last-child {{ text-align: left; }}
table.kv th {{ color: #555; font-weight: normal; }}
ul.warn {{ background: #fff4e5; border-left: 4px solid #e8a33c; padding: 0.6em 2em; }}
p.ok {{ background: #eef8ee; border-left: 4px solid #2ca02c; padding: 0.6em 1em; }}
p.note {{ color: #555; font-size: 0.85em; margin: 0.2em 0; }}
div.fig svg {{ width: 100%; height: auto; }}
</style></head>
<body>
{body}
</body></html>
"""
