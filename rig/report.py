"""Human-readable text for identification results: a short table and the order ladder."""

from __future__ import annotations

from ident import IdentResult


def _num(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def polynomial(a: tuple[float, ...]) -> str:
    """a_n s^n + ... + a_0, highest power first, as the paper writes W(s)."""
    terms = []
    for k in range(len(a) - 1, -1, -1):
        power = "" if k == 0 else (" s" if k == 1 else f" s^{k}")
        terms.append(f"{a[k]:.6g}{power}")
    return " + ".join(terms).replace("+ -", "- ")


def format_result(result: IdentResult, source: str) -> str:
    m, f = result.model, result.facts
    ramp = "step" if f.ramp_time_s == 0 else f"ramp {_num(f.ramp_time_s)} s"
    if f.ramp_time_s is None:
        ramp = "general input"
    lines = [
        f"{source}: {f.samples} samples, dt {_num(f.dt_s)} s, {ramp} from "
        f"t = {_num(f.ramp_start_s)} s, x(inf) {_num(f.x_final)}, y(inf) {_num(f.y_final)}",
        "",
        f"W(s) = 1 / ({polynomial(m.a)})",
        "",
        f"  {'order':<7}{'K':<11}{'wn rad/s':<11}{'zeta':<9}{'T_eq s':<11}{'fit %':<8}",
        f"  {m.order:<7}{_num(m.gain):<11}{_num(m.wn_rad_s):<11}{_num(m.zeta, 3):<9}"
        f"{_num(m.t_eq_s):<11}{result.fit.fit_percent:<8.2f}",
        "",
        "ladder (a higher order is taken while it leaves at most "
        f"{result.order_threshold:g} of the misfit):",
        f"  {'n':<3}{'fit %':<9}{'r_n':<10}{'stable':<8}a_0 .. a_n",
    ]
    for rung in result.ladder:
        mark = "*" if rung.order == m.order else " "
        fit = "-" if rung.fit is None else f"{rung.fit.fit_percent:.2f}"
        coeffs = ", ".join(f"{v:.5g}" for v in rung.a)
        lines.append(
            f"{mark} {rung.order:<3}{fit:<9}{_num(rung.significance, 3):<10}"
            f"{'yes' if rung.stable else 'no':<8}{coeffs}"
        )
    lines.append(
        f"\ntail: y(inf) from the last {_num(f.tail_window_s, 3)} s; the unrecorded tail "
        f"changes the coefficients by {100 * f.tail_remainder:.2g}% (eq. 16)"
    )
    for w in result.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines) + "\n"
