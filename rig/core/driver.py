"""One ramp run as a state machine with no I/O: ``tick`` once per cycle, ``on_frame`` per
frame received, ``sent`` per frame that left.

Phases (``_NEXT``): wait for the drive's operational heartbeat, arm (Enable low, as the
drive requires after boot), hold at zero (offsets), ramp to the setpoint, hold until the
response has settled (the ``ident`` truncation condition, checked while running, bounded by
the maximum record length and by the travel left), ramp down at the configured
deceleration, wait until the measured velocity stays inside the rest band, disable.

Whatever goes wrong after arming (watchdog, drive fault, reboot, another master on the bus,
a failed settling check, what the motion watch finds (``rig.core.watch``: the travel ahead
and behind, a carriage against its command or not answering it), an outside ``abort``)
takes the same way out (``_STOPPING``): ramp down, wait for rest, disable. "At rest" is
measured, never assumed: a drive that does not come to rest in time is disabled anyway and
the run says so. "In time" is ``rest_timeout_s``, or twice as long as the response took to
settle after the ramp-up when that is longer: a slow drive comes to rest as slowly as it
came up to speed.

The record and the frame bookkeeping are the ``Recorder``'s, the same rule offline.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import can

from ramprig_configs.device import FeedbackSampling
from rig.core.codec import Emergency, Feedback, Heartbeat, RigCodec
from rig.core.profile import Profile
from rig.core.recorder import FrameCounters, Recorder, RunRecord
from rig.core.watch import MotionWatch
from rig.errors import one_line

ARM_CYCLES = 3
DISABLE_CYCLES = 3
ECHO_SAMPLES = 3
"""Fresh samples in a row whose set-point echo is not the command of their cycle."""
ECHO_SHARE = 0.02
"""The echo may differ from the command by this share of it (or ten steps of the frame, or a
cycle of the ramp) before it counts."""
NOT_ENABLED_SAMPLES = 2
"""Fresh samples in a row that say the drive is not enabled while commanded so."""
HEARTBEAT_TIMEOUT_PERIODS = 3
"""The heartbeat consumer gives up on a drive silent for this many producer periods."""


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


class SettleCheck(Protocol):
    """Whether the record so far has settled: ``submit`` a record, read ``verdict`` later.

    The lockstep loop answers at once (deterministic); a realtime loop answers from another
    thread, so identification never holds up the cycle. ``verdict`` returns None while no
    answer is there and raises what the check raised.
    """

    @property
    def busy(self) -> bool: ...

    def submit(self, record: RunRecord) -> None: ...

    def verdict(self) -> bool | None: ...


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
        feedback_sampled: FeedbackSampling = "after_cycle",
        reset_drive: bool = True,
    ) -> None:
        self.profile = profile
        self.codec = codec
        self.recorder = Recorder(codec, profile.cycle_s, timestamped, feedback_sampled)
        self._settle = settle
        self.watchdog_cycles = watchdog_cycles
        self._boot_timeout_cycles = math.ceil(boot_timeout_s / profile.cycle_s)
        self._settle_every = max(1, round(profile.settle_check_s / profile.cycle_s))
        self._rest_cycles = max(1, math.ceil(profile.rest_hold_s / profile.cycle_s - 1e-9))
        self._rest_timeout_cycles = math.ceil(profile.rest_timeout_s / profile.cycle_s)
        self._held_cycles = 0
        self.phase = Phase.WAIT_DRIVE
        self.cycle = -1
        self.motion = Motion()
        self.outcome: Outcome | None = None
        self.abort_reason: str | None = None
        """Why the run is being stopped (the first reason wins)."""
        self.abort_cycle: int | None = None
        """The cycle in which the run was told, or found it had, to stop."""
        self._failure: str | None = None
        self.rest_problem: str | None = None
        """Set when the drive was disabled without its rest confirmed."""
        self.never_up: str | None = None
        """Why the drive never came up (no operational heartbeat in time): the next run
        would wait as long for it."""
        self._phase_cycle = 0
        self._setpoint = 0.0
        self._ramp_cycle: int | None = None
        self._measured: float | None = None
        """The newest measured velocity: any valid feedback frame, matched to a cycle or
        not (a drive that has just rebooted echoes no cycle but still measures)."""
        self._measured_cycle = -1
        """The rig cycle in which it arrived."""
        self._saturated = False
        """The newest sample's Saturated flag: the drive at its own limit."""
        self._checked_cycle = -1
        """Last cycle whose measurement went into the travel and rest bookkeeping."""
        self._held_at_zero: deque[float] = deque(maxlen=self._rest_cycles)
        """The hold at zero's last ``rest_hold_s`` of fresh samples: what the carriage at
        rest reads, judged as the rest check judges it."""
        self._in_band = 0
        """Fresh measurements inside the rest band since ``_band_since``."""
        self._band_since = 0
        """The cycle after the last measurement outside the rest band (or entering
        HOLD_ZERO or REST)."""
        self._motion_watch = MotionWatch(profile)
        self._unresponsive = False
        """The feedback did not follow the command: it cannot confirm the rest either."""
        self._echo_off = 0
        """Fresh samples in a row whose set-point echo was not the command."""
        self._said_enabled = False
        """The drive has said it is enabled (its status) since the rig enabled it."""
        self._not_enabled = 0
        """Fresh samples in a row in which the drive said it was not enabled."""
        self._disable_at_once: str | None = None
        """Why the carriage must be disabled without waiting for a rest (the rear travel, a
        carriage that does not slow down when stopped)."""
        self._cut = False
        """Stop with the set-point at 0 at once, not ramped down: a drive that moves against
        it is driven further the wrong way by every cycle of a ramp-down."""
        self.reset_drive = reset_drive
        self._heartbeat_cycle = -1
        """The cycle of the drive's newest heartbeat."""
        self._feedback_cycle = -1
        """The newest rig cycle in which a feedback frame arrived, valid or not."""
        self._boot_emergency: Emergency | None = None
        """An emergency the drive sent before the run was armed and has not reset since."""

    def use_codec(self, codec: RigCodec) -> None:
        """The codec a CANopen configuration produced (the PDO maps the drive reported),
        before the first command."""
        if self.cycle >= 0:
            raise RuntimeError("the codec cannot change once the run has started")
        self.codec = codec
        self.recorder.codec = codec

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

    @property
    def counters(self) -> FrameCounters:
        return self.recorder.counters

    @property
    def drive_silent(self) -> bool:
        """Armed, and no valid feedback for longer than the watchdog allows: a loop need
        not wait for an answer that is not coming (only the cycle's own period)."""
        return self._armed and self._cycles_without_feedback() > self.watchdog_cycles

    def _cycles_without_feedback(self) -> int:
        """Cycles since the last valid feedback, counted from arming (0 before it)."""
        return self._cycles_since(self.recorder.book.last_valid)

    def _cycles_since(self, last: int) -> int:
        """Cycles since ``last``, counted from arming at the earliest (0 before it)."""
        armed_at = self.recorder.arm_cycle if self.recorder.arm_cycle is not None else self.cycle
        return self.cycle - max(last, armed_at)

    def answered(self, cycle: int) -> bool:
        """Whether the drive has answered ``cycle``'s SYNC: its feedback booked, or, before
        the drive has taken a command (a booting drive echoes none, so nothing is booked),
        any feedback frame received in that cycle. A lockstep loop waits for this."""
        if cycle in self.recorder.book.feedback:
            return True
        return self.recorder.arm_cycle is None and self._feedback_cycle == cycle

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

    def tick(self) -> list[can.Message]:
        """Frames for the next cycle: the command, then SYNC (an NMT reset first, once)."""
        if self.phase is Phase.DONE:
            return []
        self.cycle += 1
        self._advance()
        if self.phase is Phase.DONE:
            return []
        enable = self.enabled
        self._setpoint = self.codec.quantise(self._setpoint if enable else 0.0)
        if enable:
            self.motion.commanded_m += self._setpoint * self.profile.cycle_s
        frames = [self.codec.command(self._setpoint, enable, self.cycle), self.codec.sync()]
        if self.cycle == 0 and self.reset_drive:
            frames.insert(0, self.codec.reset_node())
        return frames

    def sent(self, frame: can.Message) -> None:
        """A frame of ``tick``'s has left, stamped with the time it did."""
        self.recorder.sent(frame)

    def on_frame(self, frame: can.Message) -> None:
        if frame.is_rx and self.codec.is_master_frame(frame):
            # Never our own (a bus does not hand a sender its frames back as received):
            # another master commands this bus. Both would command the drive.
            self.counters.foreign_master += 1
            self.abort(
                f"another master on the bus: frame 0x{frame.arbitration_id:03X} that this "
                "rig did not send"
            )
            return
        event, verdict = self.recorder.received(frame)
        if isinstance(event, Heartbeat):
            self._heartbeat_cycle = self.cycle
            if event.nmt_state == self.codec.nmt_boot_up and self._armed:
                self.abort("drive rebooted during the run (boot-up heartbeat)")
            elif event.nmt_state != self.codec.nmt_operational and self._armed:
                self.abort(f"the drive left Operational (NMT state {event.nmt_state})")
        elif isinstance(event, Emergency):
            if event.error_code == 0:
                self._boot_emergency = None  # the drive's error reset
            elif not self._armed:
                # Nothing is commanded yet: kept, so that the run does not enable a drive
                # that reported an error it has not reset, and says why.
                self._boot_emergency = event
            else:
                self.abort(f"drive {event.text()}")
        elif isinstance(event, Feedback):
            self._feedback_cycle = self.cycle
        if isinstance(event, Feedback) and verdict is not None:
            if verdict != "counter":  # fresh, whatever cycle it echoes
                self._measured, self._measured_cycle = event.velocity_m_s, self.cycle
                self._saturated = event.saturated
            if (
                verdict in ("ok", "late")
                and event.fault
                and self.phase
                not in (
                    Phase.WAIT_DRIVE,
                    Phase.ARM,
                    Phase.DONE,
                )
            ):
                self.abort("the drive reports a fault")
            elif verdict in ("ok", "late"):
                self._watch_enabled(event.enabled)
                self._watch_echo(event)

    def _watch_enabled(self, enabled: bool) -> None:
        """The drive's own word that it is enabled, while the rig commands it so. One that
        drops out with no fault and no emergency had its enable chain opened (an E-stop, a
        safety relay) or its own logic took it out: a rig that ramped or held on kept a
        live set-point against it, which a drive that comes back by itself would run at.
        The drive has the whole hold at zero to say it is enabled first (a pump or a brake
        may take that long); it is not ramped before it has."""
        commanding = self.phase in (Phase.HOLD_ZERO, Phase.RAMP_UP, Phase.HOLD)
        if not commanding:
            return
        if enabled:
            self._said_enabled, self._not_enabled = True, 0
            return
        self._not_enabled += 1
        if not self._said_enabled or self._not_enabled < NOT_ENABLED_SAMPLES:
            return
        # A drive that took none of the commands echoes none of their cycles: its feedback
        # is not valid, and the watchdog, not this, stops the run.
        self._cut = True
        self.abort(
            "the drive reports itself not enabled while commanded enabled "
            f"({self._not_enabled} samples in a row, no fault, no emergency): its enable chain "
            "opened (an E-stop, a safety relay) or its own logic took it out; set-point cut "
            "to 0, so that it finds none if it comes back"
        )

    def _watch_echo(self, fb: Feedback) -> None:
        """The set-point the drive says it applied (the DBC's SetpointEcho) against the one
        the rig sent in that cycle. A drive that clamps it (its own speed limit) or scales
        it otherwise follows a command the record does not hold: its model, and the
        compensation, would be of that, silently (a gain of 0.8 where the drive limits
        0.5 m/s to 0.4, and 1/K that no command can make good)."""
        book, p = self.recorder.book, self.profile
        echo = fb.setpoint_echo_m_s
        if self.phase not in (Phase.RAMP_UP, Phase.HOLD) or book.timestamped or math.isnan(echo):
            return  # NaN: a protocol without an echo (a CANopen PDO)
        cycle = book.unwrap(fb.cycle)
        commanded = None if cycle is None else book.commands.get(cycle)
        if commanded is None:
            return
        step = p.setpoint_m_s / max(p.ramp_time_s, p.cycle_s) * p.cycle_s  # a cycle of ramp
        allowed = max(10 * self.codec.setpoint_resolution_m_s, ECHO_SHARE * abs(commanded), step)
        if abs(echo - commanded) <= allowed:
            self._echo_off = 0
            return
        self._echo_off += 1
        if self._echo_off == ECHO_SAMPLES:
            self.abort(
                f"the drive applies {echo:+.4f} m/s of the {commanded:+.4f} m/s commanded (its "
                f"set-point echo, {ECHO_SAMPLES} samples in a row): its own speed limit or "
                "another scaling of the set-point; the run would identify that, not the drive"
            )

    # -- the phases -----------------------------------------------------------------------

    @property
    def _armed(self) -> bool:
        return self.phase not in (Phase.WAIT_DRIVE, Phase.DONE)

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_cycle = self.cycle
        if phase in (Phase.HOLD_ZERO, Phase.REST):
            self._in_band, self._band_since = 0, self.cycle

    def _next(self) -> None:
        self._enter(_NEXT[self.phase])

    def _advance(self) -> None:
        self._watch()
        if self.abort_reason is not None and self.phase in _STOPPING:
            target = _STOPPING[self.phase]
            if target is Phase.DONE:
                self._finish("aborted", self.abort_reason)
                return
            self._enter(target)
        since = self.cycle - self._phase_cycle
        phase = self.phase
        if phase is Phase.WAIT_DRIVE:
            if self.recorder.operational:
                self._next()
            elif since >= self._boot_timeout_cycles:
                self.never_up = (
                    f"no operational heartbeat from node {self.codec.node_id} within "
                    f"{self._boot_timeout_cycles * self.profile.cycle_s:g} s"
                    + ("; it " + self._unreset_emergency() if self._boot_emergency else "")
                    + self.recorder.silence_hint()
                )
                self._finish("failed", self.never_up)
        elif phase is Phase.ARM:
            if since >= ARM_CYCLES:
                if self._boot_emergency is not None:
                    # ARM's disabled commands are this protocol's fault reset; an error still
                    # standing after them is the drive's own: it is not enabled.
                    self.abort(f"the drive {self._unreset_emergency()}; not enabled")
                else:
                    self._next()
        elif phase is Phase.HOLD_ZERO:
            self._setpoint = 0.0
            if since * self.profile.cycle_s >= self.profile.hold_before_s - 1e-9:
                if not self._said_enabled or self._not_enabled:
                    self.abort(
                        "the drive did not say it is enabled (its status) by the end of the "
                        f"hold at zero (hold_before_s = {self.profile.hold_before_s:g} s): its "
                        "enable chain is open (an E-stop, a safety relay, a missing hardware "
                        "enable), or it takes longer to enable (raise campaign.hold_before_s); "
                        "not ramped"
                    )
                elif self._still(min(since, self._rest_cycles)):
                    self._next()
                    self._ramp_cycle = self.cycle
                    self._ramp()
                else:
                    self.abort(self._not_at_rest())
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

    def _not_at_rest(self) -> str:
        """Why the hold at zero found no rest: motion (a mean that takes more than half the
        band: a valve's or a sensor's offset), or a feedback scattered wider than the band
        about a rest (its noise, or a carriage hunting): the band is the rig's noise bound,
        and the second needs a wider one, not a valve adjusted. A mean just inside the band
        with a small scatter is an offset too: a band of three times that scatter would be
        narrower than the one it left."""
        band, samples = self.profile.rest_band_m_s, self._held_at_zero
        if not samples:
            return (
                "the carriage was not at rest before the ramp (no feedback at a set-point of "
                f"0, rest band {band:g} m/s); not ramped"
            )
        mean, scatter = statistics.fmean(samples), statistics.pstdev(samples)
        seen = (
            f"mean {mean:+.4f} m/s, scatter {scatter:.4f} m/s over {len(samples)} samples at a "
            f"set-point of 0, rest band {band:g} m/s"
        )
        if abs(mean) > band / 2:
            return (
                f"the carriage was not at rest before the ramp ({seen}): a valve null offset "
                "or a sensor offset; not ramped"
            )
        return (
            f"the measured speed was not still before the ramp ({seen}): its scatter, not "
            "its mean, leaves the band (feedback noise, or a carriage hunting about its "
            "rest); widen campaign.rest_band_m_s to some 3 times the scatter, or filter the "
            "feedback; not ramped"
        )

    def _unreset_emergency(self) -> str:
        """What the drive reported before the run and has not reset (one is standing)."""
        e = self._boot_emergency
        assert e is not None
        return f"reported {e.text()} before the run and has not reset it (EMCY 0x0000)"

    def _watch(self) -> None:
        """Every cycle: the watchdog, and the carriage's travel and rest from the feedback
        that came in since the last cycle."""
        p = self.profile
        watching = self._armed and self.phase is not Phase.DISABLE
        if watching and self._cycles_without_feedback() > self.watchdog_cycles:
            self.abort(
                f"watchdog: no valid feedback for {self.watchdog_cycles} cycles "
                f"({self.watchdog_cycles * p.cycle_s:g} s)"
            )
        period = self.codec.heartbeat_period_s
        if watching and period:
            silent = math.ceil(HEARTBEAT_TIMEOUT_PERIODS * period / p.cycle_s)
            if self._cycles_since(self._heartbeat_cycle) > silent:
                self.abort(
                    f"heartbeat lost: none from node {self.codec.node_id} for "
                    f"{silent * p.cycle_s:g} s ({HEARTBEAT_TIMEOUT_PERIODS} periods)"
                )
        if self.phase not in _ENABLED:
            return
        v = self._measured
        fresh = self._measured_cycle > self._checked_cycle
        self._checked_cycle = self._measured_cycle
        if v is None:
            return
        self.motion.measured_m += v * p.cycle_s
        if self.phase is Phase.HOLD_ZERO and fresh:
            self._held_at_zero.append(v)
        if self.phase in (Phase.HOLD_ZERO, Phase.REST) and fresh:
            # A missing sample is no evidence either way; one outside the band starts over.
            if abs(v) <= p.rest_band_m_s:
                self._in_band += 1
            else:
                self._in_band, self._band_since = 0, self.cycle
        commanded = self.phase in (Phase.RAMP_UP, Phase.HOLD)
        stopping = self.phase in (Phase.RAMP_DOWN, Phase.REST)
        m = self.motion
        for stop in self._motion_watch.check(self.cycle, commanded, self._setpoint, v, fresh,
                                             m.measured_m, m.commanded_m, stopping,
                                             self._saturated):  # fmt: skip
            self._cut = self._cut or stop.cut
            self._unresponsive = self._unresponsive or stop.unconfirmed
            if stop.disable and self._disable_at_once is None:
                self._disable_at_once = stop.reason
            self.abort(stop.reason)

    def _ramp(self) -> None:
        p = self.profile
        assert self._ramp_cycle is not None
        t = (self.cycle - self._ramp_cycle) * p.cycle_s
        self._setpoint = p.setpoint_at(t)
        if t >= p.ramp_time_s - 1e-9:
            self._next()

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
            if self._settle.verdict():
                self._stop_holding()
                return
            due = (self.cycle - self._phase_cycle) % self._settle_every == 0
            if due and not self._settle.busy:
                self._settle.submit(self.recorder.record(until=self.cycle - 1))
                if self._settle.verdict():
                    self._stop_holding()
        except Exception as exc:  # the check is identification code: any error stops the run
            self.abort(f"the settling check failed: {type(exc).__name__}: {one_line(exc)}")
            self._stop_holding()

    def _stop_holding(self) -> None:
        self._held_cycles = self.cycle - self._phase_cycle  # how long settling took
        self._next()
        self._ramp_down()

    def _ramp_down(self) -> None:
        step = math.inf if self._cut else self.profile.deceleration_m_s2 * self.profile.cycle_s
        s = self._setpoint
        self._setpoint = math.copysign(max(abs(s) - step, 0.0), s)
        if self._setpoint == 0.0:
            self._next()

    def _still(self, cycles: int) -> bool:
        """Inside the rest band for the last ``cycles``, with feedback in half of them."""
        return self.cycle - self._band_since >= cycles and 2 * self._in_band >= cycles

    def _rest(self, since: int) -> None:
        """Setpoint zero, still enabled, until the measured speed has stayed in the band."""
        p = self.profile
        self._setpoint = 0.0
        v = self._measured
        self.motion.rest_velocity_m_s = v
        if self._disable_at_once:
            said = (
                "" if self.abort_reason == self._disable_at_once else f"{self._disable_at_once}: "
            )
            self.rest_problem = (
                f"{said}the drive was disabled at once, its set-point cut to 0; its rest was "
                "not confirmed"
            )
            self._next()
            return
        if self._unresponsive:
            # A velocity drive follows a zero set-point as it follows any other, within the
            # time it was given to answer; its feedback cannot say it did.
            if since >= self._motion_watch.response_cycles + self._rest_cycles:
                waited_s = (self._motion_watch.response_cycles + self._rest_cycles) * p.cycle_s
                self.rest_problem = (
                    "the drive's rest was not confirmed (its feedback does not follow its "
                    f"command): disabled after {waited_s:g} s at a set-point of 0"
                )
                self._next()
            return
        if self._still(self._rest_cycles):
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

    def record(self) -> RunRecord:
        """The record so far (the span, once the ramp-down has begun)."""
        return self.recorder.record()

    @property
    def lost(self) -> int:
        """Cycles since arming whose feedback never came (late arrivals are not lost)."""
        return self.recorder.lost(until=self.cycle - 1)
