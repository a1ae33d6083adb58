"""A flying-saw cut cycle on the simulated drive: where the saw cuts with a compensation.

The pipe moves at v_line. The cut controller starts its ramp to v_line/60 x
``setpoint_factor`` a time ``advance_s`` plus its own command's lag ahead of the mark
reaching the saw's home position, and cuts ``sync_s`` after the ramp's end, with the
carriage synchronised. Its model of the carriage is K A(t - advance_s), A the integral of
its own command staircase: with the design's setting (T_eq_design, factor 1) or with the
campaign's (``rig.app.compensation``). The offset of the carriage from the mark at the cut
is the cut-length error; the truth is the simulated carriage's position.

The cycle runs through the rig's own stack (the driver, the lockstep loop, the drive's CAN
node on the virtual bus), so the commands reach the drive with the timing the
identification saw. Time is the drive's: the command of cycle c acts from the drive's
sample c-1 to its sample c, which is when the loop's hook reads the position.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.app.config import BenchConfig
from rig.app.embedded import open_buses, travel_budget_m
from rig.app.run import run_one
from rig.core.driver import Driver
from rig.errors import RigError

DEFAULT_SYNC_S = 0.9
"""Cut this long after the ramp's end: the transient of a 12.5 rad/s, zeta 0.7 drive is
down to e^-8 of its size, and the run holds at least ``min_record_s`` (1 s)."""


class CutCycleError(RigError):
    """A cut cycle that cannot be simulated as asked."""


@dataclass(frozen=True)
class CutSetting:
    name: str
    advance_s: float
    """The lag the controller expects of the drive (its ramp's own comes on top)."""
    setpoint_factor: float = 1.0
    """Commands v_line/60 times this (1/K)."""


@dataclass(frozen=True)
class Cut:
    line_speed_m_min: float
    setting: CutSetting
    offset_mm: float
    """Carriage minus mark at the cut: negative, the carriage is behind the mark."""
    cut_after_ramp_start_s: float
    ramp_time_s: float
    saturated_samples: int
    """Samples of the cycle's run in which a limit of the drive acted."""


def cut_cycle(
    bench: BenchConfig,
    line_speed_m_min: float,
    setting: CutSetting,
    folder: Path,
    *,
    ramp_time_s: float | None = None,
    sync_s: float = DEFAULT_SYNC_S,
    run_index: int = 1,
) -> Cut:
    """One cut at ``line_speed_m_min``; the run's files go to ``folder``."""
    if not bench.embedded:
        raise CutCycleError("the cut cycle runs on the simulated drive only (a virtual bus)")
    if sync_s >= bench.campaign.min_record_s:
        raise CutCycleError(
            f"sync_s {sync_s:g} s: the cut must come within min_record_s = "
            f"{bench.campaign.min_record_s:g} s after the ramp"
        )
    samples: list[tuple[float, float, float]] = []  # drive time, position, command

    with open_buses(bench) as (bus, local):
        assert local is not None
        plant = getattr(local.node, "plant", None)
        if plant is None or not hasattr(plant, "position_m"):
            raise CutCycleError(
                f"{bench.plant_path}: the cut cycle needs a drive with a carriage position "
                '(kind = "hydraulic")'
            )

        def hook(driver: Driver) -> None:
            samples.append((plant.time_s, plant.position_m, driver.setpoint_m_s))

        command_m_min = line_speed_m_min * setting.setpoint_factor
        run = run_one(bench, command_m_min, run_index, folder, bus, local=local,
                      on_cycle=hook, travel_m=travel_budget_m(bench),
                      ramp_time_s=ramp_time_s)  # fmt: skip
    if run.outcome.status == "aborted":
        raise CutCycleError(f"the cut cycle's run was aborted: {run.outcome.reason}")
    assert run.ramp_time_s is not None
    t, x, u = (np.array(col) for col in zip(*samples, strict=True))
    cut_s = run.ramp_time_s + sync_s
    offset_m = offset_at_cut(t, x, u, line_speed_m_min / 60.0, setting.advance_s, cut_s)
    return Cut(line_speed_m_min, setting, 1e3 * offset_m, cut_s, run.ramp_time_s,
               run.record.saturated_samples)  # fmt: skip


def offset_at_cut(
    t_s: np.ndarray,
    position_m: np.ndarray,
    command_m_s: np.ndarray,
    line_m_s: float,
    advance_s: float,
    cut_after_s: float,
) -> float:
    """Carriage minus mark at the sample ``cut_after_s`` after the ramp's start [m].

    ``command_m_s[k]`` acted from ``t_s[k-1]`` to ``t_s[k]``. The controller puts the mark at
    the ramp start + its command's lag + ``advance_s``: where K A(t - advance) meets the mark
    once the ramp is done, A the command's integral."""
    moving = np.flatnonzero(command_m_s != 0)
    if moving.size == 0 or moving[0] == 0:
        raise CutCycleError("no ramp from rest in the cut cycle's commands")
    first = int(moving[0])
    start_s, start_m = float(t_s[first - 1]), float(position_m[first - 1])
    steps = np.diff(t_s[first - 1 :])
    area = np.concatenate(([0.0], np.cumsum(command_m_s[first:] * steps)))  # at t_s[first-1:]
    times = t_s[first - 1 :] - start_s
    k = int(np.searchsorted(times, cut_after_s - 1e-9))
    if k >= times.size:
        raise CutCycleError(f"the run ended before the cut ({cut_after_s:g} s after the ramp)")
    final = float(command_m_s[first - 1 + k])
    command_lag_s = times[k] - area[k] / final
    mark_s = start_s + command_lag_s + advance_s
    cut_s = float(t_s[first - 1 + k])
    return float(position_m[first - 1 + k] - start_m - line_m_s * (cut_s - mark_s))


def design_setting(bench: BenchConfig) -> CutSetting:
    """How the saw is set without a campaign: the design lag, no gain correction."""
    return CutSetting("design", bench.campaign.design_t_eq_s)
