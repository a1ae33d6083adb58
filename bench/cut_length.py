"""The flying saw's cut-length error on the simulated drive: before and after the campaign.

Setup: configs/bench.toml's default drive on the virtual bus, 5 ms lockstep cycle. First
the default campaign with ``--auto-ramp`` (6, 15, 30, 60 and 90 m/min) gives the
compensation (``compensation.csv``); the same campaign without it gives the 90 m/min
rate-limited model, to show what a saturated run would have cost. Then one cut cycle per
line speed and setting (``rig.app.cutcycle``): the carriage starts from rest, ramps with the
campaign's ramp for that speed, and the saw cuts 0.9 s after the ramp's end; the offset of
the carriage from the mark at the cut is the cut-length error. Side by side in one run:

- design:     advance T_eq_design = 2 zeta/wn (eq. 41), setpoint v_line/60 (the saw as set today)
- lag only:   the identified advance, no gain correction
- identified: the identified advance and setpoint v_line/60 / K (the campaign's compensation)

plus line speeds between the measured ones (the compensation's interpolation rule; their
ramps no steeper than the steepest linear slope measured). The goal: |identified| <= 0.5 mm
wherever the response is linear. Run: ``.venv/bin/python bench/cut_length.py
[--between 10 45 75] [--sync 0.9]``.
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from rig.app.campaign import run_campaign
from rig.app.compensation import NotCoveredError
from rig.app.config import load_bench
from rig.app.cutcycle import DEFAULT_SYNC_S, CutSetting, cut_cycle, design_setting

GOAL_MM = 0.5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--between", type=float, nargs="*", default=[10.0, 45.0, 75.0])
    parser.add_argument("--sync", type=float, default=DEFAULT_SYNC_S, help="s after the ramp")
    args = parser.parse_args()
    base = load_bench()
    bench = dataclasses.replace(base, campaign=dataclasses.replace(base.campaign, auto_ramp=True))
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        plain = run_campaign(base, out, name="plain", progress=None)
        auto = run_campaign(bench, out, name="auto", progress=None)
        comp = auto.compensation
        assert comp is not None
        ramps = {r["line_speed_m_min"]: r["ramp_time_s"] for r in auto.rows}
        steepest = max(
            (r["line_speed_m_min"] / 60 / r["ramp_time_s"] for r in auto.rows
             if r["status"] == "ok" and not r["rate_limited"]),
            default=None,
        )  # fmt: skip
        print(
            f"setup: {base.plant_path.name} on the virtual bus, cycle "
            f"{1e3 * base.campaign.cycle_s:g} ms, cut {args.sync:g} s after the ramp's end, "
            f"T_eq_design {1e3 * base.campaign.design_t_eq_s:.1f} ms, feedback delay "
            f"{1e3 * comp.feedback_delay_s:.1f} ms ({comp.feedback_delay_source})"
        )
        print(f"campaign with --auto-ramp: {auto.folder.name}; steepest linear slope "
              f"{'-' if steepest is None else f'{steepest:.2f} m/s^2'}")  # fmt: skip
        print()
        print(
            f"{'v_line m/min':>12} {'ramp s':>7} {'rule':<13} {'design mm':>10} "
            f"{'lag only mm':>12} {'identified mm':>14} {'predicted lag mm':>17}  goal"
        )
        worst = 0.0
        speeds = sorted(set(ramps) | set(args.between))
        for i, v in enumerate(speeds, start=1):
            try:
                row = comp.at(v)
            except NotCoveredError as exc:
                print(f"{v:>12g} {'-':>7} not covered: {exc}")
                continue
            ramp = ramps.get(v) or _ramp_between(base.campaign.ramp_time_for(v / 60), v, steepest)
            assert row.advance_s is not None and row.setpoint_factor is not None
            settings = (
                design_setting(base),
                CutSetting("lag only", row.advance_s),
                CutSetting("identified", row.advance_s, row.setpoint_factor),
            )
            cuts = [
                cut_cycle(
                    base,
                    v,
                    s,
                    out / "cuts" / f"{v:g}_{s.name}",
                    ramp_time_s=ramp,
                    sync_s=args.sync,
                    run_index=i,
                )
                for s in settings
            ]
            after = cuts[2].offset_mm
            worst = max(worst, abs(after))
            ok = "ok" if abs(after) <= GOAL_MM else "MISSED"
            if cuts[2].saturated_samples:
                ok += f" (saturated in {cuts[2].saturated_samples} samples)"
            print(
                f"{v:>12g} {ramp:>7.3g} {row.note:<13} {cuts[0].offset_mm:>10.2f} "
                f"{cuts[1].offset_mm:>12.2f} {after:>14.3f} {-(row.design_lag_mm or 0):>17.2f}  "
                f"{ok}"
            )
        saturated = next((r for r in plain.rows if r.get("rate_limited")), None)
        if saturated is not None:
            v = saturated["line_speed_m_min"]
            wrong = CutSetting("saturated model", saturated["t_eq_s"] - comp.feedback_delay_s,
                               1 / saturated["gain"])  # fmt: skip
            print(
                f"\nwith the rate-limited {v:g} m/min model of the campaign without --auto-ramp "
                f"(T_eq {1e3 * saturated['t_eq_s']:.1f} ms, its ramp "
                f"{saturated['ramp_time_s']:g} s) as the compensation:"
            )
            for ramp in sorted({saturated["ramp_time_s"], ramps[v]}):
                cut = cut_cycle(base, v, wrong, out / "cuts" / f"{v:g}_saturated_{ramp:g}",
                                ramp_time_s=ramp, sync_s=args.sync)  # fmt: skip
                print(f"  cut with a {ramp:.3g} s ramp: {cut.offset_mm:.2f} mm "
                      f"(saturated in {cut.saturated_samples} samples)")  # fmt: skip
    print(
        f"\nworst |identified| {worst:.3f} mm (goal {GOAL_MM} mm); negative: the carriage is "
        "behind the mark at the cut. predicted lag: -v_line (T_eq - delay - T_eq_design), "
        "the design's lag share alone"
    )
    print(f"wall time {time.perf_counter() - start:.1f} s")
    return 0 if worst <= GOAL_MM else 1


def _ramp_between(default_s: float, v_m_min: float, steepest_m_s2: float | None) -> float:
    """The line's ramp at a speed between the measured ones: the config's, or longer where
    that would be steeper than the steepest slope that stayed linear."""
    if steepest_m_s2 is None:
        return default_s
    return max(default_s, v_m_min / 60 / steepest_m_s2)


if __name__ == "__main__":
    sys.exit(main())
