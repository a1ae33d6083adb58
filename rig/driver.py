"""One ramp run as a state machine with no I/O: ``tick`` once per cycle, ``on_frame`` per frame.

Phases (``_NEXT``): wait for the drive's operational heartbeat, arm (Enable low, as the
drive requires after boot), hold at zero (offsets), ramp to the setpoint, hold until the
response has settled (the ``ident`` truncation condition, checked while running, bounded by
the maximum record length and by the travel left), ramp down at the configured
deceleration, wait until the measured velocity stays inside the rest band, disable.

Whatever goes wrong after arming (watchdog, drive fault, reboot, another master on the bus,
a failed settling check, the travel budget, an outside ``abort``) takes the same way out:
ramp down, wait for rest, disable. "At rest" is measured, never assumed: a drive that does
not come to rest in time is disabled anyway and the run says so. "In time" is
``rest_timeout_s``, or twice as long as the response took to settle after the ramp-up when
that is longer: a slow drive comes to rest as slowly as it came up to speed.

The record: sample j (j = 1, 2, ...) at t_j = j T after the hold starts holds the velocity
the drive measured at the end of the hold's cycle j - 1 and the input as the drive applied
it. The drive holds each command for one cycle (a staircase); read as linear between
samples, as ``ident`` reads it, the staircase is the line through the midpoints of its steps,
so the input at the boundary of cycles k and k + 1 is (c_k + c_(k+1)) / 2 of the commands c
sent: exact along the ramp, and the first moment of the input exact everywhere. Feedback
is matched to its cycle by the Cycle field the drive echoes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import can
import numpy as np

from rig.errors import RigError, one_line
from rig.protocol import (
    SETPOINT_RESOLUTION_M_S,
    Emergency,
    Feedback,
    Heartbeat,
    Rejected,
    RigCodec,
    quantise,
)

NMT_BOOT_UP, NMT_OPERATIONAL = 0, 5
ARM_CYCLES = 3
DISABLE_CYCLES = 3
FEEDBACK_CYCLE_MODULO = 256
MAX_GAP_SHARE = 0.1
"""Runs with more of their feedback missing than this are not identified."""
MIN_SETPOINT_STEPS = 10
"""A setpoint below this many steps of the frame's resolution is quantisation, not a ramp."""


class ProfileError(RigError):
    """A ramp profile that breaks the command limits: refused before any frame is sent."""


class Phase(Enum):
    WAIT_DRIVE = "wait for drive"
    ARM = "arm"
    HOLD_ZERO = "hold at zero"
    RAMP_UP = "ramp up"
    HOLD = "hold"
    RAMP_DOWN = "ramp down"
    REST = "wait for rest"
    DISABLE = "disable"
    DONE = "done"


_NEXT = {
    Phase.WAIT_DRIVE: Phase.ARM,
    Phase.ARM: Phase.HOLD_ZERO,
    Phase.HOLD_ZERO: Phase.RAMP_UP,
    Phase.RAMP_UP: Phase.HOLD,
    Phase.HOLD: Phase.RAMP_DOWN,
    Phase.RAMP_DOWN: Phase.REST,
    Phase.REST: Phase.DISABLE,
    Phase.DISABLE: Phase.DONE,
}
_STOPPING = {
    # Where a stop request sends each phase: the drive moves only from HOLD_ZERO to REST.
    Phase.WAIT_DRIVE: Phase.DONE,
    Phase.ARM: Phase.DISABLE,
    Phase.HOLD_ZERO: Phase.RAMP_DOWN,
    Phase.RAMP_UP: Phase.RAMP_DOWN,
    Phase.HOLD: Phase.RAMP_DOWN,
}
_ENABLED = {Phase.HOLD_ZERO, Phase.RAMP_UP, Phase.HOLD, Phase.RAMP_DOWN, Phase.REST}
_MOVING = {Phase.RAMP_UP, Phase.HOLD, Phase.RAMP_DOWN, Phase.REST}


@dataclass(frozen=True)
class Profile:
    setpoint_m_s: float
    ramp_time_s: float
    cycle_s: float = 0.005
    hold_before_s: float = 0.5
    min_record_s: float = 1.0
    max_record_s: float = 60.0
    deceleration_m_s2: float = 2.0
    settle_check_s: float = 0.25
    rest_band_m_s: float = 0.005
    """The drive is at rest when its measured speed stays inside this band ..."""
    rest_hold_s: float = 0.25
    """... for this long, before it is disabled."""
    rest_timeout_s: float = 5.0
    """After the ramp-down: a drive not at rest by then (or by twice its settling time after
    the ramp-up, if longer) is disabled and the run aborted."""
    travel_m: float = math.inf
    """Travel the carriage may use in this run (ahead of it, the end-stop margin taken off)."""

    def check(self, max_setpoint_m_s: float, max_slope_m_s2: float) -> None:
        if not self.setpoint_m_s > 0:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s: line speeds must be positive (the "
                "carriage runs forward from its start position)"
            )
        least = MIN_SETPOINT_STEPS * SETPOINT_RESOLUTION_M_S
        if self.setpoint_m_s < least:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s is below {least:g} m/s "
                f"({MIN_SETPOINT_STEPS} steps of the frame's {SETPOINT_RESOLUTION_M_S:g} m/s "
                f"resolution, {60 * least:g} m/min)"
            )
        if self.setpoint_m_s > max_setpoint_m_s:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s exceeds the limit "
                f"max_setpoint_m_s = {max_setpoint_m_s:g}"
            )
        ramp = max(self.ramp_time_s, self.cycle_s)
        slope = self.setpoint_m_s / ramp
        if slope > max_slope_m_s2 * (1 + 1e-9):
            raise ProfileError(
                f"ramp of {self.setpoint_m_s:.4g} m/s in {self.ramp_time_s:g} s is "
                f"{slope:.4g} m/s^2, steeper than max_slope_m_s2 = {max_slope_m_s2:g}"
            )
        if self.deceleration_m_s2 > max_slope_m_s2 * (1 + 1e-9):
            raise ProfileError(
                f"deceleration {self.deceleration_m_s2:g} m/s^2 is steeper than "
                f"max_slope_m_s2 = {max_slope_m_s2:g}"
            )
        need = self.least_travel_m
        if need > self.travel_m:
            raise ProfileError(
                f"a run at {self.setpoint_m_s:.4g} m/s needs at least {need:.3g} m of travel "
                f"(ramp {self.ramp_time_s:g} s, min_record_s = {self.min_record_s:g} s held, "
                f"ramp-down at {self.deceleration_m_s2:g} m/s^2); the bench leaves "
                f"{self.travel_m:.3g} m: lower the line speed or the hold, or home the carriage "
                "further back"
            )

    @property
    def least_travel_m(self) -> float:
        """The command's distance for the shortest run: ramp, min_record_s held, ramp-down.
        A stable drive travels its DC gain times the command's integral from rest to rest."""
        v = self.setpoint_m_s
        return v * (0.5 * self.ramp_time_s + self.min_record_s) + stop_distance_m(
            v, self.deceleration_m_s2
        )

    def setpoint_at(self, t_since_ramp_s: float) -> float:
        if self.ramp_time_s <= 0:
            return self.setpoint_m_s
        return self.setpoint_m_s * min(max(t_since_ramp_s / self.ramp_time_s, 0.0), 1.0)


def stop_distance_m(velocity_m_s: float, deceleration_m_s2: float) -> float:
    return velocity_m_s * velocity_m_s / (2 * deceleration_m_s2)


class SettleCheck(Protocol):
    """Whether the record so far has settled: ``submit`` a record, read ``verdict`` later.

    The lockstep loop answers at once (deterministic); a realtime loop answers from another
    thread, so identification never holds up the cycle. ``verdict`` returns None while no
    answer is there and raises what the check raised.
    """

    @property
    def busy(self) -> bool: ...

    def submit(self, t_s: np.ndarray, u: np.ndarray, y: np.ndarray) -> None: ...

    def verdict(self) -> bool | None: ...


@dataclass
class FrameCounters:
    sent: int = 0
    received: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    late: int = 0
    duplicate: int = 0
    foreign_master: int = 0
    """SYNC, NMT or command frames on the bus that this rig did not send."""

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


@dataclass
class Outcome:
    status: str  # ok, failed, aborted
    reason: str = ""


@dataclass
class Motion:
    """What the run has done to the carriage: distances and how the ramp-down ended."""

    commanded_m: float = 0.0
    """Integral of the commanded setpoint since the drive was enabled."""
    measured_m: float = 0.0
    """Integral of the measured velocity since the drive was enabled."""
    rest_confirmed: bool = False
    """The measured speed stayed inside the rest band before the drive was disabled."""
    rest_velocity_m_s: float | None = None
    """The last measured velocity before the disable."""


class Book:
    """Commands sent and feedback accepted: the rules both the driver (online) and
    ``rig.offline`` (from a log) apply, so both build the same record from the same frames.

    By cycle (lockstep, realtime): feedback is matched to the command cycle it echoes.
    ``timestamped`` (free-running drives, which answer on their own period): every valid
    feedback frame is kept with its bus timestamp, commands with the time they were sent.
    """

    def __init__(self, timestamped: bool = False) -> None:
        self.timestamped = timestamped
        self.commands: dict[int, float] = {}
        self.enabled: dict[int, bool] = {}
        self.sent_at: dict[int, float] = {}
        self.feedback: dict[int, Feedback] = {}
        self.stream: list[tuple[float, Feedback]] = []
        self.latest_command = -1
        self.last_valid = -1
        self._last_counter: int | None = None

    def command(
        self, cycle: int, setpoint_m_s: float, enable: bool, sent_at: float | None = None
    ) -> None:
        self.commands[cycle] = setpoint_m_s
        self.enabled[cycle] = enable
        if sent_at is not None:
            self.sent_at[cycle] = sent_at
        self.latest_command = max(self.latest_command, cycle)

    def unwrap(self, echoed: int) -> int | None:
        """The full cycle number for the feedback's 8-bit echo, among the cycles already
        commanded (a window of 256 cycles, 1.28 s at 5 ms: later feedback is useless)."""
        if self.latest_command < 0:
            return None
        candidate = self.latest_command - ((self.latest_command - echoed) % FEEDBACK_CYCLE_MODULO)
        return candidate if candidate >= 0 and candidate in self.commands else None

    def add(self, fb: Feedback, timestamp: float = 0.0) -> str:
        """'ok', 'late' (kept) or why it is not used: 'counter', 'cycle', 'duplicate'."""
        if fb.counter == self._last_counter:
            return "counter"  # stale: the same alive counter again
        self._last_counter = fb.counter
        if self.timestamped:
            self.stream.append((timestamp, fb))
            self.last_valid = self.latest_command
            return "ok"
        cycle = self.unwrap(fb.cycle)
        if cycle is None:
            return "cycle"
        if cycle in self.feedback:
            return "duplicate"
        self.feedback[cycle] = fb
        self.last_valid = max(self.last_valid, cycle)
        return "late" if cycle < self.latest_command else "ok"

    def window(self, start: int, end: int) -> list[tuple[float, Feedback]]:
        """Timestamped feedback from the start of cycle ``start`` to the end of ``end``."""
        t0 = self.sent_at[start]
        t1 = self.sent_at.get(end + 1, np.inf)
        return [(ts, fb) for ts, fb in self.stream if t0 < ts <= t1]


class Driver:
    def __init__(
        self,
        profile: Profile,
        codec: RigCodec,
        *,
        settle: SettleCheck,
        watchdog_cycles: int = 20,
        boot_timeout_s: float = 5.0,
        timestamped: bool = False,
        reset_drive: bool = True,
    ) -> None:
        self.profile = profile
        self.codec = codec
        self._settle = settle
        self.watchdog_cycles = watchdog_cycles
        self._boot_timeout_cycles = math.ceil(boot_timeout_s / profile.cycle_s)
        self._settle_every = max(1, round(profile.settle_check_s / profile.cycle_s))
        self._rest_cycles = max(1, math.ceil(profile.rest_hold_s / profile.cycle_s - 1e-9))
        self._rest_timeout_cycles = math.ceil(profile.rest_timeout_s / profile.cycle_s)
        self._held_cycles = 0
        self.phase = Phase.WAIT_DRIVE
        self.cycle = -1
        self.counters = FrameCounters()
        self.motion = Motion()
        self.outcome: Outcome | None = None
        self.abort_reason: str | None = None
        """Why the run is being stopped (the first reason wins)."""
        self.abort_cycle: int | None = None
        """The cycle in which the run was told, or found it had, to stop."""
        self._failure: str | None = None
        self.rest_problem: str | None = None
        """Set when the drive was disabled without its rest confirmed."""
        self._arm_cycle: int | None = None
        self._phase_cycle = 0
        self._setpoint = 0.0
        self.book = Book(timestamped)
        self._record_start: int | None = None
        self._record_end: int | None = None
        self._ramp_cycle: int | None = None
        self._measured: float | None = None
        """The newest measured velocity: any valid feedback frame, matched to a cycle or
        not (a drive that has just rebooted echoes no cycle but still measures)."""
        self._measured_cycle = -1
        """The rig cycle in which it arrived."""
        self._checked_cycle = -1
        """Last cycle whose measurement went into the travel and rest bookkeeping."""
        self._in_band = 0
        """Fresh measurements inside the rest band since ``_band_since``."""
        self._band_since = 0
        """The cycle after the last measurement outside the rest band (or entering REST)."""
        self.drive_operational = False
        self.reset_drive = reset_drive
        self._rebooted = not reset_drive
        """After our NMT reset only heartbeats after the drive's boot-up count."""

    # -- what the loop calls ------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    @property
    def enabled(self) -> bool:
        """Whether this cycle's command enables the drive."""
        return self.phase in _ENABLED

    @property
    def setpoint_m_s(self) -> float:
        return self._setpoint

    @property
    def last_velocity_m_s(self) -> float | None:
        return self._measured

    def has_feedback(self, cycle: int) -> bool:
        return cycle in self.book.feedback

    def abort(self, reason: str) -> None:
        """Stop the run: ramp down, wait for rest, disable; the run ends aborted with the
        first reason given. Ctrl-C, signals, errors in the loop and every fault come here."""
        if self.abort_reason is None and self.phase is not Phase.DONE:
            self.abort_reason = reason
            self.abort_cycle = self.cycle

    def halt(self, reason: str) -> None:
        """End the run now, aborted: nothing more can be commanded (the bus refused a
        frame, or the driver itself failed and the loop stopped the drive without it)."""
        if self.abort_reason is None:
            self.abort_reason = reason
            self.abort_cycle = self.cycle
        self._finish("aborted", reason)

    def tick(self, now_s: float = 0.0) -> list[can.Message]:
        """Frames for the next cycle: the command, then SYNC."""
        if self.phase is Phase.DONE:
            return []
        self.cycle += 1
        self._advance()
        if self.phase is Phase.DONE:
            return []
        enable = self.enabled
        self._setpoint = quantise(self._setpoint if enable else 0.0)
        if self.phase in _ENABLED:
            self.motion.commanded_m += self._setpoint * self.profile.cycle_s
        self.book.command(self.cycle, self._setpoint, enable)
        frames = [self.codec.command(self._setpoint, enable, self.cycle), self.codec.sync()]
        if self.cycle == 0 and self.reset_drive:
            frames.insert(0, self.codec.reset_node())
        self.counters.sent += len(frames)
        return frames

    def mark_sent(self, timestamp: float) -> None:
        """When this cycle's command left: free-running drives' records are timed by it."""
        self.book.sent_at[self.cycle] = timestamp

    def on_frame(self, frame: can.Message, now_s: float = 0.0) -> None:
        if frame.is_rx and self.codec.is_master_frame(frame):
            # Never our own (a bus does not hand a sender its frames back as received):
            # another master commands this bus. Both would command the drive.
            self.counters.foreign_master += 1
            self.abort(
                f"another master on the bus: frame 0x{frame.arbitration_id:03X} that this "
                "rig did not send"
            )
            return
        event = self.codec.decode(frame)
        if event is None:
            return
        self.counters.received += 1
        if isinstance(event, Rejected):
            self.counters.reject(event.value)
        elif isinstance(event, Heartbeat):
            self._on_heartbeat(event)
        elif isinstance(event, Emergency):
            if event.error_code != 0 and self._armed:
                self.abort(f"drive emergency 0x{event.error_code:04X} (detail {event.detail})")
        else:
            self._on_feedback(event, frame.timestamp)

    # -- events -------------------------------------------------------------------------

    @property
    def _armed(self) -> bool:
        return self.phase not in (Phase.WAIT_DRIVE, Phase.DONE)

    def _on_heartbeat(self, hb: Heartbeat) -> None:
        if hb.nmt_state == NMT_OPERATIONAL and self._rebooted:
            self.drive_operational = True
        elif hb.nmt_state == NMT_BOOT_UP:
            self.drive_operational = False
            if self._armed:
                self.abort("drive rebooted during the run (boot-up heartbeat)")
            self._rebooted = True

    def _on_feedback(self, fb: Feedback, timestamp: float) -> None:
        if self.phase is Phase.WAIT_DRIVE:
            return  # a booting drive answers SYNC but has taken no command yet
        verdict = self.book.add(fb, timestamp)
        if verdict != "counter":  # fresh, whatever cycle it echoes
            self._measured, self._measured_cycle = fb.velocity_m_s, self.cycle
        if verdict == "duplicate":
            self.counters.duplicate += 1
            return
        if verdict not in ("ok", "late"):
            self.counters.reject(verdict)
            return
        if verdict == "late":
            self.counters.late += 1
        if fb.fault and self._armed and self.phase is not Phase.ARM:
            self.abort("the drive reports a fault")

    # -- the phases -----------------------------------------------------------------------

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_cycle = self.cycle
        if phase is Phase.REST:
            self._in_band, self._band_since = 0, self.cycle

    def _next(self) -> None:
        self._enter(_NEXT[self.phase])

    def _advance(self) -> None:
        p = self.profile
        self._watch()
        if self.abort_reason is not None and self.phase in _STOPPING:
            if self.phase in (Phase.HOLD_ZERO, Phase.RAMP_UP, Phase.HOLD):
                self._end_record()
            target = _STOPPING[self.phase]
            if target is Phase.DONE:
                self._finish("aborted", self.abort_reason)
                return
            self._enter(target)
        since = self.cycle - self._phase_cycle
        phase = self.phase
        if phase is Phase.WAIT_DRIVE:
            if self.drive_operational:
                self._next()
            elif since >= self._boot_timeout_cycles:
                self._finish(
                    "failed",
                    f"no operational heartbeat from node {self.codec.node_id} within "
                    f"{self._boot_timeout_cycles * p.cycle_s:g} s",
                )
        elif phase is Phase.ARM:
            if self._arm_cycle is None:
                self._arm_cycle = self.cycle
            if since >= ARM_CYCLES:
                self._next()
                self._record_start = self.cycle
        elif phase is Phase.HOLD_ZERO:
            self._setpoint = 0.0
            if since * p.cycle_s >= p.hold_before_s - 1e-9:
                self._next()
                self._ramp_cycle = self.cycle
                self._ramp()
        elif phase is Phase.RAMP_UP:
            self._ramp()
        elif phase is Phase.HOLD:
            self._hold()
        elif phase is Phase.RAMP_DOWN:
            self._ramp_down()
        elif phase is Phase.REST:
            self._rest(since)
        elif phase is Phase.DISABLE:
            self._setpoint = 0.0
            if since >= DISABLE_CYCLES:
                self._finish_run()

    def _watch(self) -> None:
        """Every cycle: the watchdog, and the carriage's travel and rest from the feedback
        that came in since the last cycle."""
        p = self.profile
        watching = self._armed and self.phase is not Phase.DISABLE
        if watching and self.cycle - self.book.last_valid > self.watchdog_cycles:
            self.abort(
                f"watchdog: no valid feedback for {self.watchdog_cycles} cycles "
                f"({self.watchdog_cycles * p.cycle_s:g} s)"
            )
        if self.phase not in _ENABLED:
            return
        v = self._measured
        fresh = self._measured_cycle > self._checked_cycle
        self._checked_cycle = self._measured_cycle
        if v is None:
            return
        self.motion.measured_m += v * p.cycle_s
        if self.phase is Phase.REST and fresh:
            # A missing sample is no evidence either way; one outside the band starts over.
            if abs(v) <= p.rest_band_m_s:
                self._in_band += 1
            else:
                self._in_band, self._band_since = 0, self.cycle
        if self.phase in (Phase.RAMP_UP, Phase.HOLD) and self._travel_left_m(v) <= 0:
            self.abort(
                f"travel budget: {self.motion.measured_m:.3g} m travelled and "
                f"{stop_distance_m(max(abs(v), self._setpoint), p.deceleration_m_s2):.3g} m "
                f"needed to stop, of the {p.travel_m:.3g} m allowed; ramped down before the "
                "end of the stroke"
            )

    def _travel_left_m(self, v_measured: float) -> float:
        """Travel left after stopping from now: by the measured and by the commanded motion,
        whichever is further along."""
        p, m = self.profile, self.motion
        by_measured = m.measured_m + stop_distance_m(v_measured, p.deceleration_m_s2)
        by_command = m.commanded_m + stop_distance_m(self._setpoint, p.deceleration_m_s2)
        return p.travel_m - max(by_measured, by_command)

    def _ramp(self) -> None:
        p = self.profile
        assert self._ramp_cycle is not None
        t = (self.cycle - self._ramp_cycle) * p.cycle_s
        self._setpoint = p.setpoint_at(t)
        if t >= p.ramp_time_s - 1e-9:
            self._enter(Phase.HOLD)

    def _hold(self) -> None:
        p = self.profile
        assert self._ramp_cycle is not None
        self._setpoint = p.setpoint_m_s
        held_s = (self.cycle - self._ramp_cycle) * p.cycle_s - p.ramp_time_s
        if held_s >= p.max_record_s:
            self._failure = (
                f"the response did not settle within max_record_s = {p.max_record_s:g} s"
            )
            self._stop_holding()
            return
        if held_s < p.min_record_s:
            return
        try:
            verdict = self._settle.verdict()
            if verdict:
                self._stop_holding()
                return
            due = (self.cycle - self._phase_cycle) % self._settle_every == 0
            if due and not self._settle.busy:
                self._settle.submit(*self.record())
                if self._settle.verdict():
                    self._stop_holding()
        except Exception as exc:  # the check is identification code: any error stops the run
            self.abort(f"the settling check failed: {type(exc).__name__}: {one_line(exc)}")
            self._end_record()
            self._enter(Phase.RAMP_DOWN)
            self._ramp_down()

    def _stop_holding(self) -> None:
        if self.phase is Phase.HOLD:
            self._held_cycles = self.cycle - self._phase_cycle
        self._end_record()
        self._enter(Phase.RAMP_DOWN)
        self._ramp_down()

    def _ramp_down(self) -> None:
        step = self.profile.deceleration_m_s2 * self.profile.cycle_s
        s = self._setpoint
        self._setpoint = math.copysign(max(abs(s) - step, 0.0), s)
        if self._setpoint == 0.0:
            self._enter(Phase.REST)

    def _rest(self, since: int) -> None:
        """Setpoint zero, still enabled, until the measured speed has stayed in the band."""
        p = self.profile
        self._setpoint = 0.0
        v = self.last_velocity_m_s
        self.motion.rest_velocity_m_s = v
        held = self.cycle - self._band_since
        if held >= self._rest_cycles and 2 * self._in_band >= self._rest_cycles:
            self.motion.rest_confirmed = True
            self._next()
            return
        silent = self.cycle - self._measured_cycle > self.watchdog_cycles
        over_travel = math.isfinite(p.travel_m) and self.motion.measured_m >= p.travel_m
        timeout = max(self._rest_timeout_cycles, 2 * self._held_cycles)
        if since >= timeout or silent or over_travel:
            if silent:
                problem = "the drive's rest was not confirmed (no feedback)"
            elif over_travel:
                problem = (
                    "the drive did not come to rest and reached the travel limit "
                    f"({self.motion.measured_m:.3g} m)"
                )
            else:
                last = "-" if v is None else f"{abs(v):.3g} m/s"
                problem = (
                    f"the drive did not come to rest within {timeout * p.cycle_s:g} s (last "
                    f"measured speed {last}, rest band {p.rest_band_m_s:g} m/s)"
                )
            self.rest_problem = f"{problem}; disabled anyway"
            self._next()

    def _end_record(self) -> None:
        if self._record_start is not None and self._record_end is None:
            self._record_end = self.cycle - 1

    def _finish_run(self) -> None:
        reasons = [r for r in (self.abort_reason, self._failure, self.rest_problem) if r]
        if self.abort_reason is not None or self.rest_problem is not None:
            self._finish("aborted", "; ".join(reasons))
        elif self._failure is not None:
            self._finish("failed", self._failure)
        else:
            self._finish("ok")

    def _finish(self, status: str, reason: str = "") -> None:
        self.outcome = Outcome(status, reason)
        self.phase = Phase.DONE

    # -- the record ------------------------------------------------------------------------

    def record(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, u, y) from the hold's start to the hold's end (or now), gaps interpolated."""
        if self._record_start is None:
            return np.empty(0), np.empty(0), np.empty(0)
        end = self._record_end if self._record_end is not None else self.cycle - 1
        if self.book.timestamped:
            return build_timed_record(self.book, self._record_start, end)
        return build_record(self.book, self._record_start, end, self.profile.cycle_s)

    @property
    def lost(self) -> int:
        """Cycles since arming whose feedback never came (late arrivals are not lost)."""
        if self._arm_cycle is None:
            return 0
        if self.book.timestamped:
            return timed_gaps(self.book, self._arm_cycle, self.cycle - 1, self.profile.cycle_s)
        return sum(1 for c in range(self._arm_cycle, self.cycle) if c not in self.book.feedback)

    @property
    def gaps(self) -> int:
        if self._record_start is None:
            return 0
        end = self._record_end if self._record_end is not None else self.cycle - 1
        if self.book.timestamped:
            return timed_gaps(self.book, self._record_start, end, self.profile.cycle_s)
        return sum(1 for c in range(self._record_start, end + 1) if c not in self.book.feedback)

    @property
    def record_cycles(self) -> int:
        if self._record_start is None:
            return 0
        end = self._record_end if self._record_end is not None else self.cycle - 1
        return max(end - self._record_start + 1, 0)


def build_record(
    book: Book, start: int, end: int, cycle_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The record of cycles ``start..end`` (module docstring), gaps interpolated."""
    cycles = np.arange(start, end + 1)
    if cycles.size == 0:
        return np.empty(0), np.empty(0), np.empty(0)
    sent = np.array([book.commands.get(int(c), np.nan) for c in cycles])
    # At the end of each cycle; the record ends with its last cycle, so the last sample
    # takes that cycle's command (what follows, e.g. the ramp-down, is not in the record).
    u = 0.5 * (sent + np.concatenate((sent[1:], sent[-1:])))
    y = np.array([fb.velocity_m_s if (fb := book.feedback.get(int(c))) else np.nan for c in cycles])
    t = (cycles - start + 1) * cycle_s
    known = np.isfinite(y)
    if known.sum() >= 2 and not known.all():
        y = np.interp(t, t[known], y[known])
    return t, u, y


def build_timed_record(
    book: Book, start: int, end: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A free-running drive's record: its feedback at the bus timestamps, t from the start
    of cycle ``start``; the input at those times read off the line through the command
    staircase's step midpoints (by send time), as in the cycle-timed record."""
    samples = book.window(start, end) if start in book.sent_at else []
    if not samples:
        return np.empty(0), np.empty(0), np.empty(0)
    t0 = book.sent_at[start]
    cycles = [c for c in range(start, end + 2) if c in book.sent_at]
    edges = np.array([book.sent_at[c] for c in cycles])
    values = np.array([book.commands[c] for c in cycles])
    mids = 0.5 * (edges[:-1] + edges[1:]) if edges.size > 1 else edges
    ts = np.array([ts for ts, _ in samples])
    u = np.interp(ts, mids, values[: mids.size])
    y = np.array([fb.velocity_m_s for _, fb in samples])
    return ts - t0, u, y


def timed_gaps(book: Book, start: int, end: int, cycle_s: float) -> int:
    """Missing feedback of a free-running drive: silent stretches, in cycles."""
    if start not in book.sent_at:
        return 0
    ts = np.array([t for t, _ in book.window(start, end)])
    if ts.size < 2:
        return end - start + 1
    steps = np.diff(ts)
    period = float(np.median(steps))
    return int(np.sum(np.maximum(np.round(steps / max(period, 1e-9)) - 1, 0)))
