"""The campaign's figures, drawn once for the report (SVG) and the Rerun recording (PNG).

matplotlib's object API alone (no pyplot, no global backend): safe in any thread and on a
machine without a display.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.app.compensation import Compensation
from rig.app.figures import PANELS
from rig.app.run import RunResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLORS = {"command": "#787878", "measured": "#1f77b4", "model": "#ff7f0e", "residual": "#d62728"}
SATURATED_COLOR = "#d62728"
_STYLE = {"svg.fonttype": "none", "svg.hashsalt": "ramprig", "font.size": 9}


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """The figures' style, and no warnings on the rig's stderr (empty legends, fonts)."""
    from matplotlib import rc_context

    with warnings.catch_warnings(), rc_context(_STYLE):
        warnings.simplefilter("ignore")
        yield


def svg(fig: Figure) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    return buf.getvalue()


def png(fig: Figure, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    return buf.getvalue()


# -- figures --------------------------------------------------------------------------------


def has_schedule(rows: list[dict[str, Any]]) -> bool:
    """Whether any run has a figure to plot: a campaign whose every run failed has none, and
    four empty axes say nothing."""
    return any(r.get(panel.key) is not None for r in rows for panel in PANELS)


def schedule_figure(rows: list[dict[str, Any]]) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 5.2))
    axes = fig.subplots(2, 2, sharex=True)
    for ax, (key, std, scale, label, _) in zip(axes.flat, PANELS, strict=True):
        for limited, style in ((False, {"fmt": "o", "color": COLORS["measured"]}),
                               (True, {"fmt": "s", "color": SATURATED_COLOR,
                                       "mfc": "none"})):  # fmt: skip
            pts = [
                r for r in rows if r.get(key) is not None and bool(r.get("rate_limited")) == limited
            ]
            if not pts:
                continue
            v = [r["line_speed_m_min"] for r in pts]
            y = [scale * r[key] for r in pts]
            err = [scale * 1.96 * (r.get(std) or 0.0) for r in pts]
            ax.errorbar(v, y, yerr=err, capsize=3, ms=5, lw=0, elinewidth=1,
                        label="rate-limited run" if limited else "linear run",
                        **style)  # fmt: skip
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("line speed m/min")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=8)
    fig.suptitle("Gain schedule against line speed (95 % intervals)", fontsize=10)
    return fig


def cut_figure(comp: Compensation) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.2))
    ax = fig.subplots()
    usable = [r for r in comp.rows if r.usable]
    v = np.array([r.line_speed_m_min for r in usable])
    width = 0.35
    x = np.arange(v.size)
    before = [abs(r.design_lag_mm or 0.0) for r in usable]
    after = [r.residual_mm or 0.0 for r in usable]
    ax.bar(x - width / 2, before, width, label="before: design lag", color="#9467bd")
    ax.bar(x + width / 2, after, width, label="after: the interval's residual", color="#2ca02c")
    ax.set_xticks(x, [f"{s:g}" for s in v])
    ax.set_yscale("log")
    ax.set_xlabel("line speed m/min")
    ax.set_ylabel("|offset at the cut| mm")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Cut-length error from the lag, before and after the compensation", fontsize=10)
    return fig


def run_figure(run: RunResult) -> Figure:
    from matplotlib.figure import Figure

    rec = run.record
    res = run.ident
    if res is not None:  # the residual under the response
        fig = Figure(figsize=(10, 3.6))
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
        panels = [top, bottom]
    else:  # no model (the run failed or was aborted): no residual to show
        fig = Figure(figsize=(10, 2.7))
        top = bottom = fig.subplots()
        panels = [top]
    top.plot(rec.t_s, rec.u, drawstyle="steps-post", color=COLORS["command"], lw=1,
             label="command")  # fmt: skip
    top.plot(rec.t_s, rec.y, color=COLORS["measured"], lw=1, label="measured")
    if res is not None:
        t = res.facts.ramp_start_s + res.t_s
        top.plot(t, res.facts.y_offset + res.y_model, color=COLORS["model"], lw=1.2, ls="--",
                 label="model")  # fmt: skip
        bottom.plot(t, res.y - res.y_model, color=COLORS["residual"], lw=0.8)
        bottom.set_ylabel("residual m/s")
    for a, b in _spans(rec.t_s, rec.saturated):
        for ax in panels:
            ax.axvspan(a, b, color=SATURATED_COLOR, alpha=0.15, lw=0)
    if rec.saturated_samples:
        top.plot([], [], color=SATURATED_COLOR, alpha=0.3, lw=6, label="saturated")
    top.set_ylabel("velocity m/s")
    bottom.set_xlabel("time s")
    for ax in panels:
        ax.grid(True, alpha=0.3)
    top.legend(fontsize=8, loc="lower right")
    return fig


def _spans(t: np.ndarray, flags: np.ndarray | None) -> Iterable[tuple[float, float]]:
    """Contiguous runs of flagged samples as time spans, each half a sample wider."""
    if flags is None or not flags.any() or t.size < 2:
        return []
    dt = float(np.median(np.diff(t)))
    edges = np.diff(np.concatenate(([0], flags.astype(int), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(t[a] - dt / 2, t[b] + dt / 2) for a, b in zip(starts, ends, strict=True)]


def trend_figure(points: dict[float, list[tuple[Any, dict[str, Any]]]], baseline: Any) -> Figure:
    """Each figure against campaign time, one series per line speed (95 % intervals); the
    baseline's time dashed. ``points``: per line speed, (time, row) of its usable runs."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 5.2))
    axes = fig.subplots(2, 2, sharex=True)
    for ax, (key, std, scale, label, _) in zip(axes.flat, PANELS, strict=True):
        for v, series in sorted(points.items()):
            pts = [(t, r) for t, r in series if r.get(key) is not None]
            if not pts:
                continue
            x = [t for t, _ in pts]
            y = [scale * r[key] for _, r in pts]
            err = [scale * 1.96 * (r.get(std) or 0.0) for _, r in pts]
            ax.errorbar(x, y, yerr=err, capsize=3, ms=4, fmt="o-", lw=1, elinewidth=1,
                        label=f"{v:g} m/min")  # fmt: skip
        if baseline is not None:
            ax.axvline(baseline, color="#555", ls="--", lw=1)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("campaign start (UTC)")
        for tick in ax.get_xticklabels():
            tick.set_rotation(20)
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=8)
    fig.suptitle("The drive's figures campaign by campaign (95 % intervals; dashed: the "
                 "baseline)", fontsize=10)  # fmt: skip
    return fig
