"""The carriage's motion against its command, every enabled cycle: sans-IO, as h11's
protocol logic is, and the driver's phases apart from it.

The driver hands over each cycle's set-point (the one the drive has), whether it is ramping
or holding, the newest measured velocity and the distances so far; ``check`` returns each
reason the run must stop for, first found first, with what the stop must do beyond the
driver's ramp-down: cut the set-point to 0 at once, disable without waiting for a rest, or
not take the feedback's word for the rest.

- Rear travel: more than ``travel_behind_m`` back from where the run began, in any phase.
- Direction: fresh samples against the set-point, ``AGAINST_CYCLES`` in a row.
- Overspeed: fresh samples faster than the profile's ``overspeed_ratio`` times the
  set-point, ``AGAINST_CYCLES`` in a row.
- Response: the measured speed has not left the rest band ``response_timeout_s`` after the
  set-point first passed twice the band.
- Underspeed: once it has, the measured speed below the set-point over the profile's
  ``underspeed_ratio`` has not risen by the band for a window (``response_timeout_s``, or
  longer).
- Travel budget: stopping from now, by the measured or by the commanded motion, would need
  more than the travel left ahead.
- Stop response: once stopping, the measured speed twice the band above its set-point has
  run flat for a window (``response_timeout_s``, or longer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.core.profile import Profile, stop_distance_m

AGAINST_CYCLES = 3
"""Fresh samples in a row that move against the set-point before the run is aborted."""
AGAINST_SHARE = 0.1
"""Against the set-point by more than this share of it (and the rest band, the noise bound
the rest check already needs): a drive that follows its command lags it but never reads
against it; one whose polarity is reversed does within a few cycles of the ramp's start."""


STOP_STEP_SHARE = 0.1
"""Once stopping, how far the speed must move, down or up, for a window not to find it
flat: the rest band, or this share of the speed where that is less (below ten bands,
0.05 m/s by default). A frozen feedback or a carriage running on at speed does not move at
all; a slow drive near rest moves by the band only in seconds, and a carriage that slow
is a creep the rest timeout bounds."""


@dataclass(frozen=True)
class Stop:
    reason: str
    cut: bool = False
    """The set-point to 0 at once, not ramped down: a ramp-down would drive further."""
    disable: bool = False
    """Disabled as soon as the set-point is 0, its rest not waited for."""
    unconfirmed: bool = False
    """The feedback cannot confirm the rest (it did not answer the command either)."""


class MotionWatch:
    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        self.response_cycles = math.ceil(profile.response_timeout_s / profile.cycle_s - 1e-9)
        """The cycles a drive is given to be seen to move; after a stop for not moving, as
        many at zero before the disable."""
        self._against = 0
        """Fresh samples in a row that moved against the set-point."""
        self._over = 0
        """Fresh samples in a row faster than ``overspeed_ratio`` times the set-point."""
        self._peak_m_s = 0.0
        """The fastest fresh sample while ramping or holding, in the command's direction."""
        self._commanded_cycle: int | None = None
        """The first cycle whose set-point (the drive's) was beyond twice the rest band:
        a slow ramp's first cycles ask for less motion than the band can show."""
        self._behind = False
        self._unseen = False
        """The measured speed did not answer the command: it cannot answer the stop either."""
        self._answer_s: float | None = None
        """How long after the clock started the measured speed left the rest band."""
        self._stop_from_m_s = 0.0
        """The speed the current stop window was opened at."""
        self._stop_opened: int | None = None
        """The cycle the current stop window opened: the set-point twice the band below the
        speed, which must then not run flat for the window."""
        self._stop_cycles = 0
        """The current window's length."""
        self._rise_began = 0
        self._rise_from_m_s = 0.0
        """The cycle and the speed the window first opened at, before any rise opened it
        again."""
        self._stop_found = False
        self._stop_saturated = 0
        """Samples of the current stop window whose drive said it was saturated."""
        self._under_opened: int | None = None
        """The cycle the current underspeed window opened (at a rise by the band)."""
        self._under_from_m_s = 0.0
        """The speed it opened at: the mark the next rise must pass."""
        self._under_cycles = 0
        self._under_found = False

    def check(
        self,
        cycle: int,
        commanded: bool,
        setpoint_m_s: float,
        v_measured: float,
        fresh: bool,
        measured_m: float,
        commanded_m: float,
        stopping: bool = False,
        saturated: bool = False,
    ) -> list[Stop]:
        """``commanded``: ramping up or holding; ``stopping``: ramping down or waiting for
        the rest; ``fresh``: ``v_measured`` came in since the last cycle; the distances
        since the drive was enabled; ``saturated``: the drive's own word, with the sample,
        that it is at a limit (its pump's stroke or rate)."""
        p = self.profile
        stops: list[Stop] = []
        if stopping and fresh:
            stops += self._stop_response(cycle, setpoint_m_s, v_measured, saturated)
        answerable = abs(setpoint_m_s) > 2 * p.rest_band_m_s  # the drive must be seen to move
        if commanded and answerable and self._commanded_cycle is None:
            self._commanded_cycle = cycle
        if commanded and fresh:
            stops += self._direction(setpoint_m_s, v_measured)
            stops += self._overspeed(setpoint_m_s, v_measured)
            stops += self._response(cycle, setpoint_m_s, v_measured)
            stops += self._underspeed(cycle, setpoint_m_s, v_measured)
        if measured_m < -p.travel_behind_m and not self._behind:
            # Only Enable low stops a carriage that creeps back at a zero set-point (a valve
            # null offset), and one going back at speed is better stopped by its valve
            # than by the end stop.
            self._behind = True
            stops.append(Stop(
                f"rear travel: the carriage went {-measured_m:.3g} m back from where the run "
                f"began, of the {p.travel_behind_m:.3g} m behind it (campaign.travel_margin_m "
                "taken off)",
                cut=True,
                disable=True,
            ))  # fmt: skip
        if commanded:
            stops += self._travel_budget(setpoint_m_s, v_measured, measured_m, commanded_m)
        return stops

    def _direction(self, setpoint_m_s: float, v_measured: float) -> list[Stop]:
        """A carriage that moves against its command has its command's or its feedback's
        polarity reversed. Either way the travel budget, kept in the command's direction,
        does not hold: the carriage may be heading for the end stop behind it."""
        band = self.profile.rest_band_m_s
        against = -v_measured if setpoint_m_s > 0 else v_measured
        if abs(setpoint_m_s) <= band or against <= max(band, AGAINST_SHARE * abs(setpoint_m_s)):
            self._against = 0
            return []
        self._against += 1
        if self._against < AGAINST_CYCLES:
            return []
        return [Stop(
            f"the drive moves against its command: measured {v_measured:+.3f} m/s at a "
            f"set-point of {setpoint_m_s:+.3f} m/s, {AGAINST_CYCLES} cycles in a row; its "
            "command's or its feedback's polarity is reversed (the travel budget holds only "
            "in the command's direction); set-point cut to 0",
            cut=True,
        )]  # fmt: skip

    def _overspeed(self, setpoint_m_s: float, v_measured: float) -> list[Stop]:
        """A velocity drive's static gain is about 1 (m/s per m/s), and a stable one
        overshoots a ramp by less than the whole of it: one that runs at twice its
        set-point has a scaling wrong (a parameter, the set-point's unit) or runs away, and
        at the campaign's higher speeds would run at twice what the bench allows. It is
        ramped down before it reaches twice the run's target; the stop check then watches
        that it slows down."""
        ratio = self.profile.overspeed_ratio
        limit = ratio * abs(setpoint_m_s) + 2 * self.profile.rest_band_m_s
        if not ratio or abs(v_measured) <= limit or v_measured * setpoint_m_s <= 0:
            self._over = 0
            return []
        self._over += 1
        if self._over != AGAINST_CYCLES:
            return []
        return [Stop(
            f"overspeed: the drive runs at {v_measured:+.3f} m/s at a set-point of "
            f"{setpoint_m_s:+.3f} m/s, more than {ratio:g} times it, {AGAINST_CYCLES} samples in "
            "a row: its velocity scaling is wrong (a drive parameter, the set-point's unit) "
            "or it runs away (campaign.overspeed_ratio)"
        )]  # fmt: skip

    def _response(self, cycle: int, setpoint_m_s: float, v_measured: float) -> list[Stop]:
        """A drive whose measured speed does not answer its command either does not move
        (no pressure, not enabled) or moves unseen (a dead tacho, a broken wire): ramped on,
        the second would run blind to the end of the travel budget, the command's alone.
        Only the rest band is asked of it, the noise bound the rest check needs anyway: a
        drive of any gain and any lag shows that much motion soon, one that is not seen to
        move shows none."""
        p = self.profile
        self._peak_m_s = max(self._peak_m_s, math.copysign(1.0, p.setpoint_m_s) * v_measured)
        since = self._commanded_cycle
        if self._peak_m_s > p.rest_band_m_s:
            if self._answer_s is None:
                self._answer_s = 0.0 if since is None else (cycle - since) * p.cycle_s
            return []
        if since is None or cycle - since < self.response_cycles:
            return []
        self._unseen = True
        return [Stop(
            f"the drive does not follow its command: its measured speed did not leave the rest "
            f"band ({p.rest_band_m_s:g} m/s) in the {p.response_timeout_s:g} s since its "
            f"set-point passed twice the band (campaign.response_timeout_s), at a set-point of "
            f"{setpoint_m_s:+.3f} m/s; no pressure or not enabled, or its velocity feedback is "
            "dead (tacho, encoder, wiring)",
            unconfirmed=True,
        )]  # fmt: skip

    def _underspeed(self, cycle: int, setpoint_m_s: float, v_measured: float) -> list[Stop]:
        """A speed that answered the command and then does not gather speed, far below it:
        the feedback froze (then the carriage runs on unseen, to the end of the travel
        budget, the command's alone) or the drive stalls (no flow, a mechanical block).

        The stop check's mirror: while the measured speed is below the set-point over
        ``underspeed_ratio`` (and twice the band), it must rise by the band within a window.
        A velocity drive's static gain is about 1, so a healthy one below half its set-point
        is still on its way up, and each rise by the band opens the window again; a fall
        does not (a stall slows down). The band is the noise bound: a stalled carriage's
        noisy zero does not rise by it for long, since each sample that does raises the
        mark. The window is the stop check's: ``response_timeout_s``, longer for a drive
        slow on the way up."""
        ratio = self.profile.underspeed_ratio
        if not ratio or self._answer_s is None or self._unseen or self._under_found:
            return []
        band = self.profile.rest_band_m_s
        along = math.copysign(1.0, setpoint_m_s) * v_measured
        if along >= abs(setpoint_m_s) / ratio - 2 * band:
            self._under_opened = None
            return []
        opened = self._under_opened
        if opened is None or along > self._under_from_m_s + band:
            self._under_opened, self._under_from_m_s = cycle, along
            self._under_cycles = self._window_cycles(abs(setpoint_m_s) - along)
            return []
        if cycle - opened < self._under_cycles:
            return []
        self._under_found = self._unseen = True
        return [Stop(
            f"underspeed: the drive's measured speed has not risen for "
            f"{self._under_cycles * self.profile.cycle_s:g} s at less than 1/{ratio:g} of its "
            f"set-point, after it had answered the command: it reads {v_measured:+.3f} m/s at "
            f"{setpoint_m_s:+.3f} m/s; its velocity feedback froze, or it stalls (no flow, a "
            "mechanical block; campaign.underspeed_ratio)",
            unconfirmed=True,
        )]  # fmt: skip

    def _stop_response(
        self, cycle: int, setpoint_m_s: float, v_measured: float, saturated: bool = False
    ) -> list[Stop]:
        """A carriage that does not slow down once its set-point is below its speed is
        running away (a valve stuck open, a spool off its null) or read by a frozen
        feedback: held enabled for the rest timeout, the first goes on at speed, and only
        Enable low stops it. So, mirroring the response check, whenever the set-point is
        twice the rest band below the measured speed, that speed must not run flat (within
        a step: the band, or ``STOP_STEP_SHARE`` of itself) for a window; each fall opens
        the next window, until the speed is within twice the band of its set-point.

        A drive stopped while it gathers speed goes on gathering it for a while (its
        momentum, a second order's overshoot): each rise by a step opens the window again
        from there, and the window is then at least twice as long as the rise has lasted, as
        long as the drive takes to turn. It is also at least ``response_timeout_s``, and for
        a drive that answered slowly on the way up three times the fall of a first-order lag
        of its time: one that leaves the band t_b into a ramp of slope a has
        T = a t_b^2 / (2 band), and at a zero set-point falls by the band from a speed v in
        T band / v."""
        if self._unseen or self._stop_found:
            return []
        p = self.profile
        band, speed = p.rest_band_m_s, abs(v_measured)
        opened = self._stop_opened
        if opened is not None:
            self._stop_saturated += saturated
            step = min(band, STOP_STEP_SHARE * self._stop_from_m_s)
            if speed > self._stop_from_m_s + step:  # still gathering speed: again from here
                rise = cycle - self._rise_began
                self._stop_opened, self._stop_from_m_s = cycle, speed
                self._stop_cycles = max(self._window_cycles(speed), 2 * rise)
                self._stop_saturated = 0
                return []
            if speed < self._stop_from_m_s - step:
                opened = self._stop_opened = None  # it slows down: the next window
            elif cycle - opened >= self._stop_cycles:
                self._stop_found = True
                mostly = 2 * self._stop_saturated >= cycle - opened
                return [self._not_stopping(speed, setpoint_m_s, opened - self._rise_began,
                                           mostly)]  # fmt: skip
        if opened is None and abs(setpoint_m_s) < speed - 2 * band:
            self._stop_opened, self._stop_from_m_s = cycle, speed
            self._rise_began, self._rise_from_m_s = cycle, speed
            self._stop_cycles = self._window_cycles(speed)
            self._stop_saturated = 0
        return []

    def _window_cycles(self, speed_m_s: float) -> int:
        """``response_cycles``, or three times the cycles a first-order lag of the time
        constant the ramp-up showed takes to move by the rest band when ``speed_m_s`` away
        from its set-point (at a zero set-point: to fall by it from ``speed_m_s``), whichever
        is longer."""
        p = self.profile
        if not self._answer_s or p.ramp_time_s <= 0:
            return self.response_cycles
        slope = abs(p.setpoint_m_s) / p.ramp_time_s
        lag_s = slope * self._answer_s**2 / (2 * p.rest_band_m_s)
        fall_cycles = math.ceil(3 * lag_s * p.rest_band_m_s / speed_m_s / p.cycle_s)
        return max(self.response_cycles, fall_cycles)

    def _not_stopping(
        self, speed_m_s: float, setpoint_m_s: float, rise_cycles: int, saturated: bool
    ) -> Stop:
        """Why, as far as the frames tell: a drive that said it was saturated for most of
        the window is still asked, by its own reckoning, for more than it can do (its
        velocity scaling wrong, or its set-point's unit); otherwise its valve or its
        feedback is stuck."""
        p = self.profile
        flat = f"ran flat at {speed_m_s:.3f} m/s for {self._stop_cycles * p.cycle_s:g} s"
        if rise_cycles:
            flat = (
                f"rose from {self._rise_from_m_s:.3f} m/s in {rise_cycles * p.cycle_s:g} s and "
                f"then {flat}"
            )
        cause = (
            "the drive reports itself saturated: by its own scaling it is still asked for more "
            "than its limit (a velocity scaling wrong, the set-point's unit), or a valve stuck "
            "open"
            if saturated
            else "a valve stuck open or off its null, or its velocity feedback frozen"
        )
        return Stop(
            f"the drive does not follow its stop: at a set-point of {setpoint_m_s:+.3f} m/s its "
            f"measured speed {flat} (campaign.response_timeout_s): {cause}",
            cut=True,
            disable=True,
        )

    def _travel_budget(self, setpoint_m_s: float, v_measured: float, measured_m: float,
                       commanded_m: float) -> list[Stop]:  # fmt: skip
        """Stopping from now must leave the carriage inside the travel: by the measured and
        by the commanded motion, whichever is further along (a feedback that reads too
        little must not let the carriage run on)."""
        p = self.profile
        by_measured = measured_m + stop_distance_m(v_measured, p.deceleration_m_s2)
        by_command = commanded_m + stop_distance_m(setpoint_m_s, p.deceleration_m_s2)
        if max(by_measured, by_command) < p.travel_m:
            return []
        if by_measured >= by_command:
            gone, need = measured_m, by_measured - measured_m
            how = "travelled"
        else:
            gone, need = commanded_m, by_command - commanded_m
            how = f"commanded (measured: {measured_m:.3g} m)"
        return [Stop(
            f"travel budget: {gone:.3g} m {how} and {need:.3g} m needed to stop, of the "
            f"{p.travel_m:.3g} m allowed; ramped down before the end of the stroke"
        )]  # fmt: skip
