"""What a campaign will command, from its config alone, before anything is sent.

A bench engineer looks at this before the first run on a real carriage: each run's
set-point, ramp and deceleration, how long it may hold, the travel it takes at least and
at most against the travel the bench leaves, and the bus's share of a cycle. The same
checks refuse what the campaign would refuse. Nothing here opens the bus or writes a file.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

from rich.console import Group
from rich.text import Text

from rig.app.buscheck import check_bus
from rig.app.config import BenchConfig
from rig.app.console import table
from rig.app.drivelink import Codec, DriveLink
from rig.app.embedded import rear_budget_m, travel_budget_m
from rig.app.run import profile_for
from rig.core.profile import Profile, stop_distance_m


@dataclass(frozen=True)
class PlannedRun:
    line_speed_m_min: float
    profile: Profile

    @property
    def acceleration_m_s2(self) -> float:
        p = self.profile
        return p.setpoint_m_s / p.ramp_time_s if p.ramp_time_s > 0 else math.inf

    @property
    def stop_m(self) -> float:
        """The ramp-down's distance, also an aborted run's from full speed."""
        return stop_distance_m(self.profile.setpoint_m_s, self.profile.deceleration_m_s2)

    @property
    def longest_hold_s(self) -> float:
        """Held until settled, at most ``max_record_s``, and no longer than the travel
        allows: the travel budget ramps it down before the end stop."""
        p = self.profile
        v = p.setpoint_m_s
        allowed = (p.travel_m - v * p.ramp_time_s / 2 - self.stop_m) / v
        return min(p.max_record_s, allowed)

    @property
    def most_travel_m(self) -> float:
        p = self.profile
        return p.setpoint_m_s * (p.ramp_time_s / 2 + self.longest_hold_s) + self.stop_m

    @property
    def longest_s(self) -> float:
        """From the first set-point but 0 to the disable, at the longest hold: the ramp, the
        hold, the ramp-down and the rest hold (the boot and the hold at zero before it)."""
        p = self.profile
        down = p.setpoint_m_s / p.deceleration_m_s2
        return p.hold_before_s + p.ramp_time_s + self.longest_hold_s + down + p.rest_hold_s


@dataclass(frozen=True)
class Plan:
    runs: list[PlannedRun]
    travel_m: float
    """Ahead of the carriage at each run's start, the end-stop margin taken off."""
    behind_m: float
    bus_lines: list[str]
    auto_ramp_longest_s: float | None
    """The longest ramp an auto-ramp try may take (the default's times the factor, for each
    try after the first), if the campaign lengthens saturating ramps."""


def planned_runs(bench: BenchConfig, codec: Codec) -> tuple[list[PlannedRun], float, float]:
    """Each line speed's profile as the campaign checks it before any folder or frame (a
    profile the limits refuse, or a carriage started inside the rear margin, raises), with
    the travel budgets ahead and behind."""
    cfg = bench.campaign
    travel, behind = travel_budget_m(bench), rear_budget_m(bench)
    runs = [
        PlannedRun(v, profile_for(cfg, v, codec, travel, travel_behind_m=behind))
        for v in cfg.line_speeds_m_min
    ]
    return runs, travel, behind


def make_plan(bench: BenchConfig) -> Plan:
    """The campaign's runs as it would check them before its first frame, and its bus."""
    cfg = bench.campaign
    codec = DriveLink.load(bench).codec()
    runs, travel, behind = planned_runs(bench, codec)
    longest = None
    if cfg.auto_ramp:
        longest = max(r.profile.ramp_time_s for r in runs) * cfg.auto_ramp_factor ** (
            cfg.auto_ramp_tries - 1
        )
    return Plan(runs, travel, behind, check_bus(bench, codec).lines(), longest)


def plan_view(plan: Plan, where: str) -> Group:
    """The table ``rig campaign --plan`` prints, and what it rests on."""
    t = table("v_line m/min", "set-point m/s", "ramp s", "accel m/s^2", "hold s",
              "travel m", "stop m", "longest s")  # fmt: skip
    for r in plan.runs:
        p = r.profile
        t.add_row(
            f"{r.line_speed_m_min:g}",
            f"{p.setpoint_m_s:.4g}",
            f"{p.ramp_time_s:.3g}",
            f"{r.acceleration_m_s2:.3g}",
            f"{p.min_record_s:.3g} .. {r.longest_hold_s:.3g}",
            f"{p.least_travel_m:.3g} .. {r.most_travel_m:.3g}",
            f"{r.stop_m:.3g}",
            f"{r.longest_s:.3g}",
        )
    ahead = "unbounded" if math.isinf(plan.travel_m) else f"{plan.travel_m:.3g} m"
    behind = "not given" if math.isinf(plan.behind_m) else f"{plan.behind_m:.3g} m"
    notes = [
        "hold: until the response has settled, at least min_record_s, at most max_record_s "
        "or as long as the travel allows. travel: the least run (the shortest hold) .. the "
        "longest. stop: the ramp-down from full speed, also an aborted run's. longest: from "
        "the hold at zero to the disable.",
        f"travel budget: {ahead} ahead of each run's start, {behind} behind it (the end-stop "
        "margin taken off)",
        *plan.bus_lines,
    ]
    if plan.auto_ramp_longest_s is not None:
        notes.append(
            "auto-ramp: a run that saturates the drive is run again with longer ramps, up to "
            f"{plan.auto_ramp_longest_s:.3g} s (each try checked against the limits first)"
        )
    wrapped = [textwrap.fill(n, width=100, subsequent_indent="  ") for n in notes]
    return Group(f"plan: {len(plan.runs)} run(s) on {where}; nothing sent", "", t, "",
                 *(Text(n) for n in wrapped))  # fmt: skip
