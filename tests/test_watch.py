"""The motion watch on its own: synthetic cycles in, each stop and what it must do out."""

from __future__ import annotations

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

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
    # Out of the 5 mm/s band and on its way up (a flat reading is the underspeed check's).
    moving = [(0.5, 0.006 + 0.002 * k, 0.0) for k in range(watch.response_cycles + 5)]
    assert _run(MotionWatch(PROFILE), moving) == {}


def test_the_rear_travel_disables_once_and_the_travel_ahead_ramps_down() -> None:
    back = [(0.0, -0.05, -0.01 * k) for k in range(20)]
    stops = _run(MotionWatch(PROFILE), back, commanded=False)
    (cycle,) = stops  # said once, at the first cycle past 0.1 m back
    assert cycle == 11 and stops[cycle][0].disable and stops[cycle][0].cut
    # Ahead: 0.95 m gone at 0.5 m/s needs 0.0625 m more to stop, past the 1 m allowed.
    (stop,) = MotionWatch(PROFILE).check(0, True, 0.5, 0.5, True, 0.95, 0.95)
    assert stop.reason.startswith("travel budget: 0.95 m travelled and 0.0625 m needed")
    assert not (stop.cut or stop.disable)
    # A feedback that reads too little does not let the carriage run on: the command's
    # motion decides, and the reason says so.
    (stop,) = MotionWatch(PROFILE).check(0, True, 0.5, 0.01, True, 0.07, 0.95)
    assert stop.reason.startswith("travel budget: 0.95 m commanded (measured: 0.07 m) and "
                                  "0.0625 m needed")  # fmt: skip
    unbounded = Profile(setpoint_m_s=0.5, ramp_time_s=0.35)
    assert math.isinf(unbounded.travel_behind_m)
    assert _run(MotionWatch(unbounded), back, commanded=False) == {}


def _stopping(watch: MotionWatch, samples: list[tuple[float, float]], first: int = 0):
    """(set-point, measured velocity) per cycle while stopping; every stop, by cycle."""
    out = {}
    for cycle, (setpoint, v) in enumerate(samples, start=first):
        stops = watch.check(cycle, False, setpoint, v, True, 0.0, 0.0, stopping=True)
        if stops:
            out[cycle] = stops
    return out


def test_a_speed_that_does_not_fall_when_stopped_is_cut_and_disabled() -> None:
    watch = MotionWatch(PROFILE)
    # A ramp-down of 0.01 m/s a cycle from 0.5 under a feedback frozen at 0.46 m/s: the
    # set-point is first more than 0.01 below it at 0.44, the 6th cycle (cycle 5).
    ramp_down = [(max(0.5 - 0.01 * (k + 1), 0.0), 0.46) for k in range(200)]
    stops = _stopping(watch, ramp_down)
    (cycle,) = stops  # said once
    assert cycle == 5 + watch.response_cycles
    (stop,) = stops[cycle]
    assert stop.cut and stop.disable
    assert stop.reason.startswith("the drive does not follow its stop: at a set-point of "
                                  "+0.000 m/s its measured speed ran flat at 0.460 m/s for "
                                  "0.5 s (campaign.response_timeout_s)")  # fmt: skip


def test_a_drive_saturated_for_most_of_its_stop_window_is_said_to_be() -> None:
    """The same frozen speed; a drive that reports itself saturated in most of the window's
    samples is named so, one saturated in fewer is not."""
    ramp_down = [(max(0.5 - 0.01 * (k + 1), 0.0), 0.46) for k in range(200)]
    for every, named in ((1, True), (2, True), (3, False)):
        watch = MotionWatch(PROFILE)
        found = {}
        for cycle, (setpoint, v) in enumerate(ramp_down):
            saturated = cycle % every == 0
            if stops := watch.check(cycle, False, setpoint, v, True, 0.0, 0.0, True, saturated):
                found[cycle] = stops
        ((stop,),) = found.values()
        assert ("the drive reports itself saturated" in stop.reason) is named, every
        assert ("a valve stuck open or off its null" in stop.reason) is not named


def test_a_speed_that_falls_to_rest_is_not_stopped_and_one_that_stalls_is() -> None:
    """A first-order lag of 0.2 s at a zero set-point falls by the band within a window at
    every speed above twice the band (0.2 s x 0.005 / 0.01 = 0.1 s at the slowest); the
    same decay stalling at 0.05 m/s is caught one window after its last fall."""
    decay = [(0.0, 0.5 * math.exp(-k * 0.005 / 0.2)) for k in range(400)]
    assert _stopping(MotionWatch(PROFILE), decay) == {}
    stalled = [(0.0, max(v, 0.05)) for _, v in decay]
    stops = _stopping(MotionWatch(PROFILE), stalled)
    (cycle,) = stops
    first_at_floor = next(k for k, (_, v) in enumerate(stalled) if v == 0.05)
    assert first_at_floor < cycle <= first_at_floor + MotionWatch(PROFILE).response_cycles


def test_the_stop_window_stretches_for_a_drive_slow_on_the_way_up() -> None:
    """A drive that left the band only 0.4 s into its ramp (0.5 m/s in 0.35 s) is, as a
    first-order lag, T = a t_b^2 / (2 band) = 1.43 x 0.16 / 0.01 = 22.9 s; from 0.1 m/s it
    falls by the band in T x 0.005 / 0.1 = 1.14 s, and its window is three times that."""
    watch = MotionWatch(PROFILE)
    slope = PROFILE.setpoint_m_s / PROFILE.ramp_time_s
    answer_cycles = 80
    for cycle in range(answer_cycles + 1):  # the clock starts at cycle 0 (0.5 > 0.01)
        v = 0.0 if cycle < answer_cycles else 0.006
        assert watch.check(cycle, True, 0.5, v, True, 0.0, 0.0) == []
    lag_s = slope * (answer_cycles * PROFILE.cycle_s) ** 2 / (2 * PROFILE.rest_band_m_s)
    window = math.ceil(3 * lag_s * PROFILE.rest_band_m_s / 0.1 / PROFILE.cycle_s)
    assert window > 3 * watch.response_cycles
    stops = _stopping(watch, [(0.0, 0.1)] * (window + 10), first=1000)
    assert list(stops) == [1000 + window]


def test_a_carriage_twice_as_fast_as_its_set_point_is_ramped_down() -> None:
    """Three samples in a row beyond twice the set-point and twice the band: not cut (the
    drive follows its set-point, too far), so the ramp-down brings it down."""
    fast = [(0.2, 0.2), (0.2, 0.45), (0.2, 0.45), (0.2, 0.40), (0.2, 0.45)]
    fast += [(0.2, 0.45)] * AGAINST_CYCLES
    stops = _run(MotionWatch(PROFILE), [(s, v, 0.0) for s, v in fast])
    (cycle,) = stops  # the two before the sample at 0.40 (inside 2 x 0.2 + 0.01) do not count
    assert cycle == 4 + AGAINST_CYCLES - 1
    (stop,) = stops[cycle]
    assert stop.reason.startswith("overspeed: the drive runs at +0.450 m/s at a set-point of")
    assert not (stop.cut or stop.disable)
    # At tiny set-points the band covers the noise: 0.014 m/s at 0.002 is not overspeed.
    assert _run(MotionWatch(PROFILE), [(0.002, 0.014, 0.0)] * 10) == {}


def _ramp_then_stop(lag_s: float, stop_after_s: float, flat_from_s: float | None):
    """A first-order lag of ``lag_s`` (K = 1) on PROFILE's ramp, in closed form, then the
    set-point cut to 0 after ``stop_after_s``: its speed decays by exp(-t / lag), or, from
    ``flat_from_s`` into the stop, stays where it is (a spool that sticks). Every stop the
    watch finds while stopping, by the stop's cycle."""
    watch = MotionWatch(PROFILE)
    a, ramp_s, dt = PROFILE.setpoint_m_s / PROFILE.ramp_time_s, PROFILE.ramp_time_s, 0.005

    def response(
        t: float,
    ) -> float:  # the ramp response: a (r(t) - r(t - ramp)), r = t - T(1 - e^(-t/T))
        def r(x: float) -> float:
            return 0.0 if x <= 0 else x - lag_s * (1 - math.exp(-x / lag_s))

        return a * (r(t) - r(t - ramp_s))

    up = round(stop_after_s / dt)
    for k in range(up):
        t = k * dt
        watch.check(k, True, min(a * t, PROFILE.setpoint_m_s), response(t), True, 0.0, 0.0)
    v0 = response(up * dt)
    found = {}
    for j in range(2000):
        t = j * dt
        held = flat_from_s is not None and t >= flat_from_s
        v = v0 * math.exp(-(flat_from_s if held else t) / lag_s)
        if stops := watch.check(up + j, False, 0.0, v, True, 0.0, 0.0, stopping=True):
            found[j] = stops
    return found, v0, watch


@settings(max_examples=150, deadline=None)
@given(lag_s=st.floats(0.01, 1.0), stop_after_s=st.floats(0.1, 3.0))
def test_a_first_order_drive_that_comes_to_rest_is_never_stopped_for_it(lag_s, stop_after_s):
    """Whatever its lag (10 ms to 1 s) and wherever the stop finds it on its way up, a drive
    that decays to rest at a zero set-point is left to the rest check."""
    found, _, _ = _ramp_then_stop(lag_s, stop_after_s, None)
    assert found == {}


@settings(max_examples=150, deadline=None)
@given(lag_s=st.floats(0.01, 1.0), stop_after_s=st.floats(0.5, 3.0), flat_s=st.floats(0, 0.5))
def test_one_that_sticks_above_twice_the_band_is_stopped_within_its_window(
    lag_s, stop_after_s, flat_s
):
    """The same drive whose speed sticks ``flat_s`` into the stop, above twice the band: found
    once, cut and disabled, no later than its window after it stuck (the window: at least
    0.5 s, three first-order falls by the band at most)."""
    found, v0, watch = _ramp_then_stop(lag_s, stop_after_s, flat_s)
    stuck_m_s = v0 * math.exp(-flat_s / lag_s)
    if stuck_m_s <= 2 * PROFILE.rest_band_m_s + 1e-9:
        return  # at rest as far as the band can tell: the rest check's, not this one's
    (cycle,) = found
    (stop,) = found[cycle]
    assert stop.cut and stop.disable
    window = watch._window_cycles(stuck_m_s)
    assert cycle * 0.005 <= flat_s + (window + 2) * 0.005


def test_a_feedback_frozen_just_out_of_the_band_on_the_way_up_is_ramped_down() -> None:
    """It answered the command (0.0072 m/s, out of the band), froze at 0.008 and then read
    the same while the set-point ramped to 0.5 m/s and held: found once, a window (0.5 s)
    after its last rise by the band (its answer: the freeze was less), ramped down (not cut:
    the carriage follows its command), its rest unconfirmed."""
    watch = MotionWatch(PROFILE)
    up = [(min(0.5, 0.007 * k), min(0.0002 * k * k, 0.008), 0.0) for k in range(300)]
    answered = next(k for k, (_, v, _) in enumerate(up) if v > 0.005)
    stops = _run(watch, up)
    (cycle,) = stops
    assert cycle == answered + watch.response_cycles
    (stop,) = stops[cycle]
    assert stop.unconfirmed and not (stop.cut or stop.disable)
    assert stop.reason.startswith(
        "underspeed: the drive's measured speed has not risen for 0.5 s at less than 1/2 of "
        "its set-point, after it had answered the command: it reads +0.008 m/s at +0.500 m/s"
    )
    # Once found, the feedback is not trusted to show the stop either.
    assert watch.check(400, False, 0.3, 0.008, True, 0.0, 0.0, stopping=True) == []
    off = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, underspeed_ratio=0.0)
    assert _run(MotionWatch(off), up) == {}


def test_a_drive_that_stalls_after_answering_is_ramped_down_whatever_its_noise() -> None:
    """Up to 0.2 m/s, then it slows to 0 (no flow) and its reading scatters about zero with
    the band's third (seeded): found once, a window after it last rose, however its
    samples scatter; a fall never opens the window again."""
    rng = random.Random(7)
    up = [(min(0.5, 0.007 * k), min(0.004 * k, 0.2), 0.0) for k in range(60)]
    down = [(0.5, max(0.2 - 0.02 * j, 0.0) + rng.gauss(0, 0.005 / 3), 0.0) for j in range(300)]
    samples = up + down
    stops = _run(MotionWatch(PROFILE), samples)
    (cycle,) = stops
    assert stops[cycle][0].reason.startswith("underspeed: the drive's measured speed has not")
    # The window opens at the first sample below the bound and again at each rise by the
    # band above its mark; the last such opening is a window before the stop.
    mark, opened = None, None
    for k, (sp, v, _) in enumerate(samples[:cycle]):
        if v < sp / 2 - 2 * PROFILE.rest_band_m_s and (mark is None or v > mark + 0.005):
            mark, opened = v, k
    assert opened is not None and opened >= len(up)
    assert cycle == opened + MotionWatch(PROFILE).response_cycles


def _ramp_and_hold(gain: float, lag_s: float, frozen_from_s: float | None = None):
    """A first-order lag K / (T s + 1) on PROFILE's ramp, held for 3 s, in closed form;
    from ``frozen_from_s`` its reading stays where it was. Every stop found, by cycle, and
    the (set-point, reading) of every cycle."""
    watch = MotionWatch(PROFILE)
    a, ramp_s, dt = PROFILE.setpoint_m_s / PROFILE.ramp_time_s, PROFILE.ramp_time_s, 0.005

    def r(x: float) -> float:
        return 0.0 if x <= 0 else x - lag_s * (1 - math.exp(-x / lag_s))

    found, frozen, cycles = {}, None, []
    for k in range(round((ramp_s + 3.0) / dt)):
        t = k * dt
        v = gain * a * (r(t) - r(t - ramp_s))
        if frozen_from_s is not None and t >= frozen_from_s:
            frozen = v if frozen is None else frozen
            v = frozen
        setpoint = min(a * t, PROFILE.setpoint_m_s)
        cycles.append((setpoint, v))
        if stops := watch.check(k, True, setpoint, v, True, 0.0, 0.0):
            found[k] = stops
    return found, watch, cycles


@settings(max_examples=150, deadline=None)
@given(gain=st.floats(0.5, 2.0), lag_s=st.floats(0.01, 1.0))
def test_a_first_order_drive_of_a_velocity_drives_gain_is_never_stopped_for_underspeed(gain, lag_s):
    """Whatever its gain (1/2 to 2) and lag (10 ms to 1 s), a drive that follows its ramp
    and hold is never taken for one that falls behind."""
    found, _, _ = _ramp_and_hold(gain, lag_s)
    assert found == {}


@settings(max_examples=150, deadline=None)
@given(lag_s=st.floats(0.01, 1.0), frozen_s=st.floats(0.05, 1.0))
def test_the_same_drive_read_by_a_frozen_feedback_is_stopped_within_its_window(lag_s, frozen_s):
    """The same drive (K = 1) whose feedback freezes ``frozen_s`` into the ramp after it has
    answered: found once, ramped down, one window after its reading first fell below half
    the set-point (and twice the band), or never if it never does."""
    found, watch, cycles = _ramp_and_hold(1.0, lag_s, frozen_s)
    band = PROFILE.rest_band_m_s
    stuck = cycles[-1][1]
    frozen = next(k for k in range(len(cycles)) if k * 0.005 >= frozen_s)  # as it froze
    below = [k for k in range(frozen, len(cycles)) if stuck < cycles[k][0] / 2 - 2 * band]
    if stuck <= band or not below:
        # Never answered (the response check's), or fast enough for a velocity drive.
        assert all(not s.reason.startswith("underspeed") for v in found.values() for s in v)
        return
    (cycle,) = found
    (stop,) = found[cycle]
    assert stop.reason.startswith("underspeed") and stop.unconfirmed
    # Its window opens, at the earliest, at the first reading below the bound already within
    # the band of the frozen one (a drive rising slowly); at the latest, at the first frozen
    # reading below the bound.
    earliest = next(
        k for k, (sp, v) in enumerate(cycles) if band < v < sp / 2 - 2 * band and stuck - v <= band
    )  # fmt: skip
    latest = below[0] + watch._window_cycles(cycles[below[0]][0] - stuck)
    assert earliest + watch.response_cycles <= cycle <= latest
