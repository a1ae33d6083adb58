"""Every text a person reads: an identification result with its ladder, the campaign's
gain schedule, and the live progress line of a campaign."""

from __future__ import annotations

import contextlib
import textwrap
from collections.abc import Callable
from typing import Any, TextIO

from rich.console import Group
from rich.progress import BarColumn, TaskID, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress
from rich.text import Text

from ident import IdentResult
from ident.results import Rung
from rig.app.console import console_for, table, to_text
from rig.app.figures import interval
from rig.app.run import RunResult
from rig.core.driver import Driver


def _num(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def polynomial(a: tuple[float, ...]) -> str:
    """a_n s^n + ... + a_0, highest power first, as the paper writes W(s)."""
    terms = []
    for k in range(len(a) - 1, -1, -1):
        power = "" if k == 0 else (" s" if k == 1 else f" s^{k}")
        terms.append(f"{a[k]:.6g}{power}")
    return " + ".join(terms).replace("+ -", "- ")


def _pm(value: float | None, std: float | None, digits: int = 4, scale: float = 1.0) -> str:
    """value +-95% interval, each to ``digits`` significant figures (times ``scale``)."""
    if value is None:
        return "-"
    text = f"{scale * value:#.{digits}g}".rstrip(".")
    return text if std is None else f"{text} +-{_num(1.96 * scale * std, 2)}"


def result_view(result: IdentResult, source: str) -> Group:
    """What ``rig identify`` prints: the model, its figures with intervals, the ladder."""
    m, f, unc = result.model, result.facts, result.uncertainty
    ramp = "step" if f.ramp_time_s == 0 else f"ramp {_num(f.ramp_time_s)} s"
    if f.ramp_time_s is None:
        ramp = "general input"
    delay = f" e^(-{result.delay_s:.4g} s)" if result.delay_s else ""
    head = [
        f"{source}: {f.samples} samples, dt {_num(f.dt_s)} s, {ramp} from "
        f"t = {_num(f.ramp_start_s)} s, x(inf) {_num(f.x_final)}, y(inf) {_num(f.y_final)}",
        "",
        f"W(s) = 1 / ({polynomial(m.a)}){delay}    [{result.method}]",
    ]
    if unc is not None:
        head.append(
            "  a_0 .. a_n 95%: "
            + ", ".join(f"{v:.5g} +-{1.96 * s:.2g}" for v, s in zip(m.a, unc.a_std, strict=True))
        )
    figures = table("order", "K", "wn rad/s", "zeta", "Td ms", "T_eq ms", "fit %")
    figures.add_row(
        str(m.order),
        _pm(m.gain, unc and unc.gain_std),
        _pm(m.wn_rad_s, unc and unc.wn_std_rad_s),
        _pm(m.zeta, unc and unc.zeta_std, 3),
        _pm(result.delay_s, unc and unc.delay_std_s, 3, scale=1e3) if result.delay_s else "-",
        _pm(result.t_eq_s, unc and unc.t_eq_std_s, 4, scale=1e3),
        f"{result.fit.fit_percent:.2f}",
    )
    refined = result.method == "refined"
    title = (
        "ladder: moments (the paper's rule: a higher order is taken while it leaves at most "
        f"{result.order_threshold:g} of the misfit)" + ("; refined (lowest BIC)" if refined else "")
    )
    ladder = table(" ", "n", "fit %", "r_n", ("stable", "left"),
                   *(["refined %", "AIC", "BIC"] if refined else []),
                   ("a_0 .. a_n (moments)", "left"))  # fmt: skip
    for rung in result.ladder:
        fit = "-" if rung.fit is None else f"{rung.fit.fit_percent:.2f}"
        cells = ["*" if rung.order == m.order else "", str(rung.order), fit,
                 _num(rung.significance, 3), _stable(rung)]  # fmt: skip
        if refined:
            rfit = "-" if rung.refined_fit is None else f"{rung.refined_fit.fit_percent:.2f}"
            cells += [rfit, _num(rung.aic, 6), _num(rung.bic, 6)]
        cells.append(", ".join(f"{v:.5g}" for v in rung.a))
        ladder.add_row(*cells)
    tail = (
        f"tail: y(inf) from the last {_num(f.tail_window_s, 3)} s; the unrecorded tail "
        f"changes the coefficients by {100 * f.tail_remainder:.2g}% (eq. 16)"
    )
    warnings = [Text(f"warning: {w}", style="yellow") for w in result.warnings]
    title = textwrap.fill(title + ":", width=100, subsequent_indent="  ")
    return Group(Text("\n".join(head)), Text(""), figures, Text(""), Text(title), ladder,
                 Text(""), Text(tail), *warnings)  # fmt: skip


def _stable(rung: Rung) -> str:
    if not rung.stable:
        return "no"
    return "yes" if rung.same_as is None else f"= order {rung.same_as}"


def format_result(result: IdentResult, source: str) -> str:
    return to_text(result_view(result, source))


def summary_view(rows: list[dict[str, Any]], design_t_eq_s: float) -> Group:
    """The gain schedule ``rig campaign`` prints: a row per line speed, 95% intervals."""
    t = table("v_line m/min", ("status", "left"), "ramp s", "n", "K", "wn rad/s", "zeta",
              "Td ms", "T_eq ms", "fit %", "dL mm")  # fmt: skip
    notes: list[str] = []
    for r in rows:
        ramp = "-" if r.get("ramp_time_s") is None else f"{r['ramp_time_s']:.3g}"
        mark = "*" if r.get("rate_limited") else ""
        style = "yellow" if mark else _STATUS_STYLE.get(r["status"], "")  # ok, but rate-limited
        status = Text(r["status"] + mark, style=style)
        if r["order"] is None:
            t.add_row(f"{r['line_speed_m_min']:g}", status, ramp, *["-"] * 8)
            notes.append(f"{r['line_speed_m_min']:g} m/min: {r['reason']}")
            continue
        td = (
            "-" if not r.get("delay_s")
            else interval(_ms(r["delay_s"]), _ms(r.get("delay_std_s")), 1, sep=" +-")
        )  # fmt: skip
        t.add_row(
            f"{r['line_speed_m_min']:g}",
            status,
            ramp,
            str(r["order"]),
            interval(r["gain"], r.get("gain_std"), 4, sep=" +-"),
            interval(r["wn_rad_s"], r.get("wn_std_rad_s"), 3, sep=" +-"),
            interval(r["zeta"], r.get("zeta_std"), 3, sep=" +-"),
            td,
            interval(_ms(r["t_eq_s"]), _ms(r.get("t_eq_std_s")), 1, sep=" +-"),
            f"{r['fit_percent']:.2f}",
            f"{r['dL_mm']:.2f}",
        )
        notes += _row_notes(r)
    foot = (
        "+-: 95% intervals. T_eq = a_1/a_0 + Td. dL: cut-length error v_line (T_eq - "
        f"T_eq_design), T_eq_design {1e3 * design_t_eq_s:.1f} ms"
    )
    wrapped = [textwrap.fill(n, width=100, subsequent_indent="    ") for n in notes]
    return Group(t, Text(foot), *(Text(n) for n in wrapped))


def format_summary(rows: list[dict[str, Any]], design_t_eq_s: float) -> str:
    return to_text(summary_view(rows, design_t_eq_s))


_STATUS_STYLE = {"ok": "green", "failed": "yellow", "aborted": "bold red"}


def _ms(value: float | None) -> float | None:
    return None if value is None else 1e3 * value


def _row_notes(r: dict[str, Any]) -> list[str]:
    at = f"{r['line_speed_m_min']:g} m/min"
    notes = []
    if r.get("rate_limited"):
        hint = "" if r.get("ramp_runs", 1) > 1 else "; rig campaign --auto-ramp lengthens the ramp"
        notes.append(
            f"* {at}: the drive saturated in {r['saturated_samples']} samples; its model "
            f"describes a rate-limited response, not the drive{hint}"
        )
    if r.get("rate_limit_saturated_m_s2") is not None:
        linear = r.get("rate_limit_linear_m_s2")
        below = f"linear at {linear:.2f}, " if linear is not None else ""
        notes.append(
            f"  {at}: measured rate limit: {below}saturated at "
            f"{r['rate_limit_saturated_m_s2']:.2f} m/s^2 ({r['ramp_runs']} runs)"
        )
    return notes


class Progress:
    """The campaign as it goes. On a terminal: a bar for the campaign and one for the run
    (cycles, phase, drive time, setpoint, velocity, elapsed), redrawn by the loop every 40
    cycles (no refresh thread beside the cycle loop); run results printed above them.
    Piped: one line as each run ends. A terminal that goes away (SIGHUP, a closed pipe)
    silences it; it never stops a run."""

    _device_shown = False

    def __init__(self, stream: TextIO | None, total: int) -> None:
        self.stream = stream
        self.total = total
        self.live = stream is not None and _isatty(stream)
        self._count = 0
        self._label = ""
        self._bars: RichProgress | None = None
        self._run_task: TaskID | None = None
        if self.live:
            assert stream is not None
            self._guard(self._open, stream)

    def _open(self, stream: TextIO) -> None:
        self._bars = RichProgress(
            TextColumn("{task.description}"),
            BarColumn(bar_width=12),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=console_for(stream),
            auto_refresh=False,
            redirect_stdout=False,
            redirect_stderr=False,
        )
        self._campaign_task = self._bars.add_task("campaign", total=self.total, info="")
        self._bars.start()

    def start(self, index: int, v: float) -> None:
        self._label = f"run {index}/{self.total} at {v:g} m/min"
        self._count = 0
        if self._bars is not None:
            self._guard(self._new_run_bar)

    def _new_run_bar(self) -> None:
        assert self._bars is not None
        if self._run_task is not None:
            self._bars.remove_task(self._run_task)
        self._run_task = self._bars.add_task(self._label.replace(" at", ","), total=None,
                                             info="starting")  # fmt: skip
        self._bars.refresh()

    def cycle(self, driver: Driver) -> None:
        self._count += 1
        if self._bars is None or self._run_task is None or self._count % 40:
            return
        t = driver.cycle * driver.profile.cycle_s
        fb = driver.last_velocity_m_s
        v = "-" if fb is None else f"{fb:+.4f}"
        info = f"{driver.phase.value:<13} {t:6.2f} s  v {v} m/s"
        self._guard(self._update, info)

    def _update(self, info: str) -> None:
        assert self._bars is not None and self._run_task is not None
        self._bars.update(self._run_task, info=info)
        self._bars.refresh()

    def kept(self, run: RunResult) -> None:
        self._print(f"{self._label}: {run.outcome.status}, kept from before")
        self._advance()

    def device(self, run: RunResult) -> None:
        """A CANopen drive's identity, once: what the rig is talking to; and after any run,
        what the rig set on it that the drive kept."""
        if run.device is None:
            return
        if not self._device_shown:
            self._device_shown = True
            self._print(f"{self._label}: {device_line(run.device)}")
        for key in ("inherited", "journal_problem"):
            if run.device.get(key):
                self._print(f"{self._label}: {run.device[key]}", "yellow")
        problem = run.device.get("give_back_problem")
        if problem is not None:
            self._print(f"{self._label}: not given back: {problem}", "yellow")

    def done(self, run: RunResult) -> None:
        model = run.ident.model if run.ident else None
        what = (
            f"order {model.order}, wn {model.wn_rad_s:.3f} rad/s, zeta {model.zeta:.3f}"
            if model and model.wn_rad_s is not None
            else (f"order {model.order}" if model else run.outcome.reason)
        )
        if run.saturation is not None:
            what += f"; {run.saturation.text(run.ident is not None)}"
        style = _STATUS_STYLE.get(run.outcome.status, "")
        self._print(f"{self._label}: {run.outcome.status} ({what}) -> {run.folder}", style)
        self._advance()

    def retry(self, run: RunResult, aside: str | None, ramp_time_s: float) -> None:
        slope = run.setpoint_m_s / ramp_time_s
        self._print(
            f"{self._label}: that run is kept as {aside}; again with a {ramp_time_s:.3g} s "
            f"ramp ({slope:.2f} m/s^2)"
        )

    def note(self, text: str) -> None:
        self._print(f"{self._label}: {text}")

    def say(self, text: str) -> None:
        """A line about the whole campaign, before its runs."""
        self._print(text)

    def close(self) -> None:
        """Leave the bars where they are, finished."""
        if self._bars is not None:
            bars, self._bars = self._bars, None
            with contextlib.suppress(Exception):
                bars.stop()

    def _advance(self) -> None:
        if self._bars is not None:
            self._guard(self._bars.advance, self._campaign_task)

    def _print(self, text: str, style: str = "") -> None:
        if self._bars is not None:
            self._guard(self._bars.console.print, Text(text, style=style))
            return
        if self.stream is None:
            return
        try:
            print(text, file=self.stream, flush=True)
        except (OSError, ValueError):
            self.stream = None
            self.live = False

    def _guard(self, call: Callable[..., object], *args: object) -> None:
        """A display that fails (a terminal gone) falls silent; the run goes on."""
        try:
            call(*args)
        except Exception:
            self._bars = None
            self.stream = None
            self.live = False


def _isatty(stream: TextIO) -> bool:
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return stream.isatty()
    return False


def device_line(device: dict) -> str:
    """``node: name (vendor, product, revision, serial), device type``, from its SDO reads."""
    objects = device.get("objects", {})

    def value(key: str) -> object:
        return objects.get(key, {}).get("value", "?")

    def hex32(key: str) -> str:
        v = value(key)
        return f"0x{v:08X}" if isinstance(v, int) else str(v)

    kind = value("0x1000")
    profile = f"CiA {kind & 0xFFFF}" if isinstance(kind, int) else f"device type {kind}"
    return (
        f"CANopen {value('0x1008')} ({profile}; vendor {hex32('0x1018.1')}, product "
        f"{hex32('0x1018.2')}, revision {hex32('0x1018.3')}, serial {value('0x1018.4')}), "
        f"heartbeat {device.get('heartbeat_ms', '?')} ms, "
        + (
            f"command deadline {device['command_deadline_ms']} ms"
            if device.get("command_deadline_ms")
            else "no command deadline (its own timeouts)"
        )
        + _given_back(device)
    )


def _given_back(device: dict) -> str:
    """What the rig set on the drive for the run, and whether the drive has its own again."""
    borrowed = device.get("borrowed") or []
    if not borrowed:
        return ""
    everything = [b["object"] for b in borrowed]
    kept = [] if device.get("given_back", True) else device.get("kept", everything)

    def values(objects: list[str]) -> str:
        return ", ".join(
            f"{b['object']} = {b['found']}" for b in borrowed if b["object"] in objects
        )

    given = [o for o in everything if o not in kept]
    if not kept:
        return f"; its own values given back after the run ({values(given)})"
    if not given:
        return f"; its own values NOT given back after the run ({values(kept)})"
    return f"; its own values given back after the run ({values(given)}), NOT {values(kept)}"
