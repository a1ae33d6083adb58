"""The motion watch on its own: synthetic cycles in, each stop and what it must do out."""

from __future__ import annotations

import math

from rig.core.profile import Profile
from rig.core.watch import AGAINST_CYCLES, MotionWatch

PROFILE = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, travel_m=1.0, travel_behind_m=0.1)


def _run(watch: MotionWatch, samples: list[tuple[float, float, float]], commanded: bool = True):
    """(set-point, measured velocity, distance) per cycle; every stop found, by cycle."""
    out = {}
    for cycle, (setpoint, v, distance) in enumerate(samples):
        stops = watch.check(cycle, commanded, setpoint, v, True, distance, max(distance, 0.0))
        if stops:
            out[cycle] = stops
    return out


def test_a_carriage_against_its_command_is_cut_after_three_samples_in_a_row() -> None:
    against = [(0.2, -0.05, 0.0)] * 2 + [(0.2, 0.0, 0.0)] + [(0.2, -0.05, 0.0)] * AGAINST_CYCLES
    stops = _run(MotionWatch(PROFILE), against)
    (cycle,) = stops  # the two in a row before the break do not count
    assert cycle == 2 + 1 + AGAINST_CYCLES - 1
    (stop,) = stops[cycle]
    assert stop.cut and not stop.disable and stop.reason.startswith("the drive moves against")


def test_a_drive_not_seen_to_move_is_stopped_with_its_rest_unconfirmed() -> None:
    watch = MotionWatch(PROFILE)
    silent = [(0.005, 0.0, 0.0)] * 10 + [(0.5, 0.004, 0.0)] * (watch.response_cycles + 1)
    stops = _run(watch, silent)
    # The clock starts at the first set-point beyond 0.01 m/s (cycle 10), not before.
    assert min(stops) == 10 + watch.response_cycles
    assert all(s.unconfirmed and not s.cut for s in stops[min(stops)])
    moving = [(0.5, 0.006, 0.0)] * (watch.response_cycles + 5)  # out of the 5 mm/s band
    assert _run(MotionWatch(PROFILE), moving) == {}


def test_the_rear_travel_disables_once_and_the_travel_ahead_ramps_down() -> None:
    back = [(0.0, -0.05, -0.01 * k) for k in range(20)]
    stops = _run(MotionWatch(PROFILE), back, commanded=False)
    (cycle,) = stops  # said once, at the first cycle past 0.1 m back
    assert cycle == 11 and stops[cycle][0].disable and stops[cycle][0].cut
    # Ahead: 0.95 m gone at 0.5 m/s needs 0.0625 m more to stop, past the 1 m allowed.
    (stop,) = MotionWatch(PROFILE).check(0, True, 0.5, 0.5, True, 0.95, 0.95)
    assert stop.reason.startswith("travel budget") and not (stop.cut or stop.disable)
    unbounded = Profile(setpoint_m_s=0.5, ramp_time_s=0.35)
    assert math.isinf(unbounded.travel_behind_m)
    assert _run(MotionWatch(unbounded), back, commanded=False) == {}
