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
        f"  {m.order:<7}{_pm(m.gain, unc and unc.K_std):<18}"
        f"{_pm(m.wn_rad_s, unc and unc.wn_std_rad_s):<18}{_pm(m.zeta, unc and unc.zeta_std, 3):<16}"
        f"{_pm(result.delay_s, unc and unc.delay_std_s, 3):<16}"
        f"{_pm(result.lag_s, unc and unc.t_eq_std_s):<16}{result.fit.fit_percent:<8.2f}",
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
