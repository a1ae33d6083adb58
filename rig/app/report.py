"""Every text a person reads: an identification result with its ladder, the campaign's
gain schedule, and the live progress line of a campaign."""

from __future__ import annotations

import contextlib
import textwrap
from typing import Any, TextIO

from ident import IdentResult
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


def _pm(value: float | None, std: float | None, digits: int = 4) -> str:
    if value is None:
        return "-"
    return _num(value, digits) + ("" if std is None else f" +-{1.96 * std:.2g}")


def format_result(result: IdentResult, source: str) -> str:
    m, f, unc = result.model, result.facts, result.uncertainty
    ramp = "step" if f.ramp_time_s == 0 else f"ramp {_num(f.ramp_time_s)} s"
    if f.ramp_time_s is None:
        ramp = "general input"
    delay = f" e^(-{result.delay_s:.4g} s)" if result.delay_s else ""
    lines = [
        f"{source}: {f.samples} samples, dt {_num(f.dt_s)} s, {ramp} from "
        f"t = {_num(f.ramp_start_s)} s, x(inf) {_num(f.x_final)}, y(inf) {_num(f.y_final)}",
        "",
        f"W(s) = 1 / ({polynomial(m.a)}){delay}    [{result.method}]",
    ]
    if unc is not None:
        lines.append(
            "  a_0 .. a_n 95%: "
            + ", ".join(f"{v:.5g} +-{1.96 * s:.2g}" for v, s in zip(m.a, unc.a_std, strict=True))
        )
    lines += [
        "",
        f"  {'order':<7}{'K':<18}{'wn rad/s':<18}{'zeta':<16}{'Td s':<16}{'T_eq s':<16}"
        f"{'fit %':<8}",
        f"  {m.order:<7}{_pm(m.gain, unc and unc.gain_std):<18}"
        f"{_pm(m.wn_rad_s, unc and unc.wn_std_rad_s):<18}{_pm(m.zeta, unc and unc.zeta_std, 3):<16}"
        f"{_pm(result.delay_s, unc and unc.delay_std_s, 3):<16}"
        f"{_pm(result.t_eq_s, unc and unc.t_eq_std_s):<16}{result.fit.fit_percent:<8.2f}",
        "",
        "ladder: moments (the paper's rule: a higher order is taken while it leaves at most "
        f"{result.order_threshold:g} of the misfit)"
        + ("; refined (lowest BIC)" if result.method == "refined" else "")
        + ":",
        f"  {'n':<3}{'fit %':<9}{'r_n':<10}{'stable':<8}"
        + (f"{'refined %':<11}{'AIC':<12}{'BIC':<12}" if result.method == "refined" else "")
        + "a_0 .. a_n (moments)",
    ]
    for rung in result.ladder:
        mark = "*" if rung.order == m.order else " "
        fit = "-" if rung.fit is None else f"{rung.fit.fit_percent:.2f}"
        coeffs = ", ".join(f"{v:.5g}" for v in rung.a)
        refined = ""
        if result.method == "refined":
            rfit = "-" if rung.refined_fit is None else f"{rung.refined_fit.fit_percent:.2f}"
            refined = f"{rfit:<11}{_num(rung.aic, 6):<12}{_num(rung.bic, 6):<12}"
        lines.append(
            f"{mark} {rung.order:<3}{fit:<9}{_num(rung.significance, 3):<10}"
            f"{'yes' if rung.stable else 'no':<8}{refined}{coeffs}"
        )
    lines.append(
        f"\ntail: y(inf) from the last {_num(f.tail_window_s, 3)} s; the unrecorded tail "
        f"changes the coefficients by {100 * f.tail_remainder:.2g}% (eq. 16)"
    )
    for w in result.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines) + "\n"


def format_summary(rows: list[dict[str, Any]], design_t_eq_s: float) -> str:
    head = (
        f"{'v_line m/min':>12} {'status':<8} {'ramp s':>6} {'n':>2} {'K':>7} {'wn rad/s':>15} "
        f"{'zeta':>13} {'Td ms':>6} {'T_eq s':>7} {'fit %':>6} {'dL mm':>7}"
    )
    lines = [head]
    notes = []
    for r in rows:
        ramp = "-" if r.get("ramp_time_s") is None else f"{r['ramp_time_s']:.3g}"
        mark = "*" if r.get("rate_limited") else " "
        if r["order"] is None:
            lines.append(f"{r['line_speed_m_min']:>12g} {r['status']:<8} {ramp:>6} {r['reason']}")
            continue
        wn = interval(r["wn_rad_s"], r.get("wn_std_rad_s"), 3)
        zeta = interval(r["zeta"], r.get("zeta_std"), 3)
        td = "-" if not r.get("delay_s") else f"{1e3 * r['delay_s']:.1f}"
        lines.append(
            f"{r['line_speed_m_min']:>12g} {r['status'] + mark:<8} {ramp:>6} {r['order']:>2} "
            f"{r['gain']:>7.4f} {wn:>15} {zeta:>13} {td:>6} {r['t_eq_s']:>7.4f} "
            f"{r['fit_percent']:>6.2f} {r['dL_mm']:>7.2f}"
        )
        notes += _row_notes(r)
    lines.append(
        f"+-: 95% intervals. T_eq = a_1/a_0 + Td. dL: cut-length error v_line (T_eq - "
        f"T_eq_design), T_eq_design {design_t_eq_s:.4f} s"
    )
    wrapped = [textwrap.fill(n, width=100, subsequent_indent="    ") for n in notes]
    return "\n".join(lines + wrapped)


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


def interval(value: float | None, std: float | None, digits: int, sep: str = "+-") -> str:
    """value +- 1.96 std (the 95% interval), or the value alone; the one way every table
    writes one."""
    if value is None:
        return "-"
    if std is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f}{sep}{1.96 * std:.{digits}f}"


class Progress:
    """One line per run that updates while the run goes: phase, time, setpoint, velocity.

    A terminal that goes away (SIGHUP, a closed pipe) silences it; it never stops a run."""

    _device_shown = False

    def __init__(self, stream: TextIO | None, total: int) -> None:
        self.stream = stream
        self.total = total
        self.live = stream is not None and _isatty(stream)
        self._count = 0
        self._label = ""

    def start(self, index: int, v: float) -> None:
        self._label = f"run {index}/{self.total} at {v:g} m/min"
        self._count = 0

    def cycle(self, driver: Driver) -> None:
        self._count += 1
        if not self.live or self._count % 40:
            return
        t = driver.cycle * driver.profile.cycle_s
        fb = driver.last_velocity_m_s
        v = "-" if fb is None else f"{fb:+.4f}"
        self._print(
            f"\r{self._label}: {driver.phase.value:<13} t {t:7.2f} s  "
            f"setpoint {driver.setpoint_m_s:+.4f}  v {v} m/s ",
            end="",
        )

    def kept(self, run: RunResult) -> None:
        self._print(f"{self._label}: {run.outcome.status}, kept from before")

    def device(self, run: RunResult) -> None:
        """A CANopen drive's identity, once: what the rig is talking to."""
        if run.device is None or self._device_shown:
            return
        self._device_shown = True
        self._print(f"{self._label}: {device_line(run.device)}")

    def done(self, run: RunResult) -> None:
        if self.live:
            self._print("\r\033[K", end="")
        model = run.ident.model if run.ident else None
        what = (
            f"order {model.order}, wn {model.wn_rad_s:.3f} rad/s, zeta {model.zeta:.3f}"
            if model and model.wn_rad_s is not None
            else (f"order {model.order}" if model else run.outcome.reason)
        )
        if run.saturation is not None:
            what += f"; {run.saturation.text()}"
        self._print(f"{self._label}: {run.outcome.status} ({what}) -> {run.folder}")

    def retry(self, run: RunResult, aside: str | None, ramp_time_s: float) -> None:
        slope = run.setpoint_m_s / ramp_time_s
        self._print(
            f"{self._label}: that run is kept as {aside}; again with a {ramp_time_s:.3g} s "
            f"ramp ({slope:.2f} m/s^2)"
        )

    def note(self, text: str) -> None:
        self._print(f"{self._label}: {text}")

    def _print(self, text: str, end: str = "\n") -> None:
        if self.stream is None:
            return
        try:
            print(text, end=end, file=self.stream, flush=True)
        except (OSError, ValueError):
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
        f"heartbeat {device.get('heartbeat_ms', '?')} ms"
    )
