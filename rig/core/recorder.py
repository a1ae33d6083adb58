"""The record rule, sans-IO: the frames the rig sent and received, in order, make the record.

One object, fed the same way online (the driver, frame by frame) and offline (``rig
identify`` replaying a log), so both build the same record from the same frames and judge it
by the same rules (h11's "same rules for both sides"):

- Gating: after one of our NMT resets only the drive's heartbeats after its boot-up count;
  feedback counts once the drive is operational and a command has been sent since.
- Matching: commands by their Cycle field (unwrapped), feedback by the cycle it echoes;
  stale counters, bad CRCs, wrong lengths and duplicates are counted and dropped.
- The span: from the first enabled command to the last command before the setpoint first
  steps back towards zero (the ramp-down, however it began: the hold settled, its limit
  or the travel ran out, or the run was stopped).
- The verdict: a record with more than ``MAX_GAP_SHARE`` of its feedback missing is not
  identified.
- Incidents: what the drive reported after it was armed that the driver aborts a run on,
  with the cycle it came in; offline, one within the record refuses it (``incident``).

The record: sample j (j = 1, 2, ...) at t_j = j T after the span starts holds the velocity
the drive measured at the end of the span's cycle j - 1, and the command the drive holds
over the next cycle, [t_j, t_(j+1)): the drive holds each command for one cycle, so the
record's input is that staircase exactly, held between samples (``intersample = "zoh"``).
Which answer carries that velocity is the drive's rule (``feedback_sampled``): the answer to
that cycle's own SYNC (``after_cycle``: it ran the cycle, then answered), or to the next
SYNC (``at_sync``: a CiA 301 synchronous TPDO, sampled when the SYNC comes). The book keeps
answers by the SYNC they answer either way; only the record reads them one cycle on. A
free-running drive's feedback (``timestamped``) is kept at its bus timestamps instead, the
input read off the line through the staircase's step midpoints (``"foh"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import can
import numpy as np

from ramprig_configs.device import NMT_STATE_NAMES, FeedbackSampling
from rig.core.codec import Event, Feedback, Heartbeat, Rejected, RigCodec

MAX_GAP_SHARE = 0.1
"""Records with more of their feedback missing than this are not identified."""


@dataclass(frozen=True)
class Saturation:
    """A record in which the drive's limits acted: a model of it describes a rate-limited
    response, not the drive's small-signal dynamics."""

    samples: int
    of: int
    span_s: tuple[float, float]
    """First and last saturated sample, on the record's time axis."""

    def text(self, modelled: bool = True) -> str:
        """``modelled``: the run was identified (a run that was not has no model to warn of)."""
        a, b = self.span_s
        said = f"saturated in {self.samples} of {self.of} samples ({a:.2f}-{b:.2f} s)"
        return f"{said}: the model describes a rate-limited response" if modelled else said


@dataclass(frozen=True)
class RunRecord:
    """A run's record, end to end: what the rig identifies, stores, shows and replays."""

    t_s: np.ndarray
    """Seconds from the start of the span."""
    u: np.ndarray
    """The setpoint as the drive applied it, m/s."""
    y: np.ndarray
    """The velocity the drive measured, m/s (gaps interpolated)."""
    intersample: str = "zoh"
    """What the input did between samples: held (the drive's cycle commands) or, for a
    free-running drive's timestamped record, linear."""
    saturated: np.ndarray | None = None
    """Per sample, the drive's Saturated flag (a limit acted in that cycle); None when not
    known (a record read from a file without the column)."""

    @classmethod
    def empty(cls) -> RunRecord:
        return cls(np.empty(0), np.empty(0), np.empty(0), saturated=np.empty(0, dtype=bool))

    @property
    def saturated_samples(self) -> int:
        return 0 if self.saturated is None else int(np.count_nonzero(self.saturated))

    def saturation(self) -> Saturation | None:
        """Where the drive's limits acted within the record, or None."""
        if not self.saturated_samples:
            return None
        idx = np.flatnonzero(self.saturated)
        return Saturation(idx.size, len(self), (float(self.t_s[idx[0]]), float(self.t_s[idx[-1]])))

    def __len__(self) -> int:
        return int(self.t_s.size)


class Incident(NamedTuple):
    t_s: float
    """On the record's time axis (past its end for one after it)."""
    what: str
    end_s: float
    """Where the record ends."""

    @property
    def within(self) -> bool:
        """Within the record (it shows the incident's effects), or after it."""
        return self.t_s <= self.end_s

    def text(self) -> str:
        where = (
            "in the record" if self.within else f"after the record (it ends at {self.end_s:.3f} s)"
        )
        return f"the drive reported {self.what} at t = {self.t_s:.3f} s, {where}"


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


class Book:
    """Commands sent and feedback accepted.

    By cycle (lockstep, realtime): feedback is matched to the command cycle it echoes.
    ``timestamped`` (free-running drives, which answer on their own period): every valid
    feedback frame is kept with its bus timestamp, commands with the time they were sent.
    """

    def __init__(self, feedback_modulo: int, command_modulo: int, timestamped: bool) -> None:
        self.timestamped = timestamped
        self._feedback_modulo = feedback_modulo
        self._command_modulo = command_modulo
        self.commands: dict[int, float] = {}
        self.enabled: dict[int, bool] = {}
        self.sent_at: dict[int, float] = {}
        self.feedback: dict[int, Feedback] = {}
        self.stream: list[tuple[float, Feedback]] = []
        self.order: list[int] = []
        """Command cycles in the order they were sent."""
        self.latest_command = -1
        self.last_valid = -1
        self._last_counter: int | None = None

    def unwrap_command(self, echoed: int) -> int:
        """The full cycle number of a command whose frame carries it modulo its field."""
        if self._command_modulo == 1:  # no cycle in the frame: commands count in order
            return self.latest_command + 1
        if self.latest_command < 0:
            return echoed
        m = self._command_modulo
        step = (echoed - self.latest_command) % m
        return self.latest_command + step if step < m // 2 else self.latest_command - (m - step)

    def command(self, cycle: int, setpoint_m_s: float, enable: bool, sent_at: float) -> None:
        if cycle not in self.commands:
            self.order.append(cycle)
        self.commands[cycle] = setpoint_m_s
        self.enabled[cycle] = enable
        self.sent_at[cycle] = sent_at
        self.latest_command = max(self.latest_command, cycle)

    def unwrap(self, echoed: int) -> int | None:
        """The full cycle number for the feedback's echo, among the cycles already
        commanded (a window of the echo's modulo: later feedback is useless)."""
        if self.latest_command < 0:
            return None
        candidate = self.latest_command - ((self.latest_command - echoed) % self._feedback_modulo)
        return candidate if candidate >= 0 and candidate in self.commands else None

    def add(self, fb: Feedback, timestamp: float) -> str:
        """'ok', 'late' (kept) or why it is not used: 'counter', 'cycle', 'duplicate'."""
        if fb.counter is not None and fb.counter == self._last_counter:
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


class Recorder:
    def __init__(
        self,
        codec: RigCodec,
        cycle_s: float,
        timestamped: bool = False,
        feedback_sampled: FeedbackSampling = "after_cycle",
    ) -> None:
        self.codec = codec
        self.cycle_s = cycle_s
        self.book = Book(codec.feedback_cycle_modulo, codec.command_cycle_modulo, timestamped)
        self._lag = int(feedback_sampled == "at_sync" and not timestamped)
        """SYNCs from the end of the cycle a sample measured to the one its answer answers."""
        self.counters = FrameCounters()
        self.operational = False
        """The drive's last heartbeat said operational (after its boot-up, if we reset it)."""
        self.arm_cycle: int | None = None
        """The first command cycle after the drive was operational: feedback counts from it."""
        self._booted = True
        self.incidents: list[tuple[int, str]] = []
        """What the drive reported after it was armed that ends a run (an emergency, its
        fault flag, a reboot, leaving Operational), each at the latest command cycle when it
        came. Online the driver aborts on each; offline (a bare log) they tell a run that
        the campaign ended aborted (``incident``)."""
        self._faulted = False
        self._released = False
        self.heard: dict[int, int] = {}
        """Other nodes' heartbeats on the bus: node id -> its last NMT state."""
        self.error_frames = 0
        """Error frames the interface reported (a controller at another bitrate sees them)."""

    # -- fed ---------------------------------------------------------------------------

    def sent(self, frame: can.Message) -> None:
        """A frame this rig sent (online: just after it left; offline: read from the log)."""
        self.counters.sent += 1
        codec = self.codec
        if codec.is_reset(frame):
            self._booted = False
            self.operational = False
            return
        if codec.is_release(frame):  # the run is over: what the drive says now is no incident
            self._released = True
            return
        cmd = codec.decode_command(frame)
        if cmd is None:
            return
        echoed, setpoint, enable = cmd
        cycle = self.book.unwrap_command(echoed)
        self.book.command(cycle, setpoint, enable, frame.timestamp)
        if self.operational and self.arm_cycle is None:
            self.arm_cycle = cycle

    def received(self, frame: can.Message) -> tuple[Event | Rejected | None, str | None]:
        """A frame from the bus: its event (or why it was rejected) and, for feedback, the
        book's verdict ('ok', 'late', or why it was not used; None before arming)."""
        event = self.codec.decode(frame)
        if event is None:
            return None, None
        self.counters.received += 1
        if isinstance(event, Rejected):
            self.counters.reject(event.value)
            if event is Rejected.FOREIGN:
                if frame.is_error_frame:
                    self.error_frames += 1
                elif heard := self.codec.heard_node(frame):
                    self.heard[heard[0]] = heard[1]
            return event, None
        if isinstance(event, Heartbeat):
            if event.nmt_state == self.codec.nmt_boot_up:
                self._booted = True
                self.operational = False
                self._incident("a reboot (boot-up heartbeat)")
            elif event.nmt_state == self.codec.nmt_operational:
                if self._booted:
                    self.operational = True
            else:
                self._incident(f"NMT state {event.nmt_state} (not Operational)")
            return event, None
        if not isinstance(event, Feedback):  # an emergency
            if event.error_code:
                self._incident(event.text())
            return event, None
        if self.arm_cycle is None:
            return event, None  # a booting drive answers SYNC but has taken no command yet
        verdict = self.book.add(event, frame.timestamp)
        if verdict in ("ok", "late") and event.fault != self._faulted:
            self._faulted = event.fault
            if event.fault:
                self._incident("a fault (its feedback's Fault flag)")
        if verdict == "duplicate":
            self.counters.duplicate += 1
        elif verdict == "late":
            self.counters.late += 1
        elif verdict != "ok":
            self.counters.reject(verdict)
        return event, verdict

    def silence_hint(self) -> str:
        """What the bus said instead, for a drive that never answered: another node's
        heartbeat (the drive at another node id: a bench's commonest slip), or not a frame
        from anyone (no drive, or another bitrate). Empty when neither helps."""
        if self.heard:
            said = ", ".join(
                f"node {n} ({NMT_STATE_NAMES.get(state, f'NMT state {state}')})"
                for n, state in sorted(self.heard.items())
            )
            if len(self.heard) == 1:
                (node,) = self.heard
                return (
                    f"; heard {said} instead: if that is the drive, set [campaign] node_id = "
                    f"{node} (or --node-id {node})"
                )
            return f"; heard {said} instead: set [campaign] node_id (or --node-id) to the drive's"
        if self.counters.received == 0:
            return (
                "; not a frame from any node on the bus: is the drive powered and connected, "
                "at the bus's bitrate?"
            )
        if self.counters.received == self.error_frames:
            return (
                f"; only error frames on the bus ({self.error_frames}): is the bus at the "
                "drive's bitrate?"
            )
        return ""

    def _incident(self, what: str) -> None:
        if self._released or self.arm_cycle is None:
            return
        if not self.incidents or self.incidents[-1][1] != what:
            self.incidents.append((self.book.latest_command, what))

    # -- read --------------------------------------------------------------------------

    def incident(self) -> Incident | None:
        """The first thing the drive reported from the span's start on that the driver
        aborts a run on: a run the campaign ended aborted, told from its frames alone."""
        span = self.span()
        if span is None:
            return None
        start, end = span[0], span[1] + self._lag  # the last answer the record reads
        for cycle, what in self.incidents:
            if cycle >= start:
                return Incident((cycle - start) * self.cycle_s, what, (end - start) * self.cycle_s)
        return None

    def span(self) -> tuple[int, int] | None:
        """First enabled command to the last before the setpoint first steps back; None
        when no ramp was commanded."""
        book = self.book
        enabled = [c for c in book.order if book.enabled[c]]
        if not enabled:
            return None
        peak, end = 0.0, None
        for c in enabled:
            level = abs(book.commands[c])
            if level < peak:
                break
            peak, end = level, c
        if peak == 0 or end is None:
            return None
        return enabled[0], end

    def record(self, until: int | None = None) -> RunRecord:
        """The record of the span (or, while the run goes, from its start up to ``until``)."""
        span = self.span() if until is None else self._open_span(until)
        if span is None:
            return RunRecord.empty()
        start, end = span
        if self.book.timestamped:
            return _timed_record(self.book, start, end)
        return _cycle_record(self.book, start, end, self.cycle_s, self._lag)

    @property
    def record_cycles(self) -> int:
        span = self.span()
        return 0 if span is None else span[1] - span[0] + 1

    def gaps(self, until: int | None = None) -> int:
        """Missing feedback samples in the span (or its start to what answers up to
        ``until`` can hold)."""
        span = self.span() if until is None else self._open_span(until)
        if span is None:
            return 0
        return self._missing(span[0] + self._lag, span[1] + self._lag)

    def lost(self, until: int) -> int:
        """Cycles since arming whose feedback never came (late arrivals are not lost)."""
        if self.arm_cycle is None or until < self.arm_cycle:
            return 0
        return self._missing(self.arm_cycle, until)

    def verdict(self) -> str | None:
        """Why the record must not be identified, or None."""
        n, missing = self.record_cycles, self.gaps()
        if n and missing > MAX_GAP_SHARE * n:
            return (
                f"{missing} of {n} feedback samples missing (more than "
                f"{100 * MAX_GAP_SHARE:g}%): not identified"
            )
        return None

    def _open_span(self, until: int) -> tuple[int, int] | None:
        """The running span, to the last cycle whose sample the answers up to SYNC
        ``until`` can hold."""
        first = next((c for c in self.book.order if self.book.enabled[c]), None)
        end = until - self._lag
        return None if first is None or end < first else (first, end)

    def _missing(self, start: int, end: int) -> int:
        """SYNCs ``start`` to ``end`` without a booked answer (a free-running drive's:
        its silent stretches, in cycles)."""
        book = self.book
        if book.timestamped:
            return _timed_gaps(book, start, end, self.cycle_s)
        return sum(1 for c in range(start, end + 1) if c not in book.feedback)


def _cycle_record(book: Book, start: int, end: int, cycle_s: float, lag: int) -> RunRecord:
    cycles = np.arange(start, end + 1)
    if cycles.size == 0:
        return RunRecord.empty()
    sent = np.array([book.commands.get(int(c), np.nan) for c in cycles])
    held = np.isfinite(sent)
    if held.sum() >= 2 and not held.all():  # a command missing from a damaged log
        sent = np.interp(cycles, cycles[held], sent[held])
    # The command held over the cycle after each sample; the record ends with its last
    # cycle, so the last sample keeps that cycle's command (the ramp-down is not in it).
    u = np.concatenate((sent[1:], sent[-1:]))
    fbs = [book.feedback.get(int(c) + lag) for c in cycles]
    y = np.array([fb.velocity_m_s if fb else np.nan for fb in fbs])
    saturated = np.array([bool(fb and fb.saturated) for fb in fbs])
    t = (cycles - start + 1) * cycle_s
    known = np.isfinite(y)
    if known.sum() >= 2 and not known.all():
        y = np.interp(t, t[known], y[known])
    return RunRecord(t, u, y, saturated=saturated)


def _timed_record(book: Book, start: int, end: int) -> RunRecord:
    """A free-running drive's record: its feedback at the bus timestamps, t from the start
    of cycle ``start``; the input at those times read off the line through the command
    staircase's step midpoints (by send time), as in the cycle-timed record."""
    samples = book.window(start, end) if start in book.sent_at else []
    if not samples:
        return RunRecord.empty()
    t0 = book.sent_at[start]
    cycles = [c for c in range(start, end + 2) if c in book.sent_at]
    edges = np.array([book.sent_at[c] for c in cycles])
    values = np.array([book.commands[c] for c in cycles])
    mids = 0.5 * (edges[:-1] + edges[1:]) if edges.size > 1 else edges
    ts = np.array([ts for ts, _ in samples])
    u = np.interp(ts, mids, values[: mids.size])
    y = np.array([fb.velocity_m_s for _, fb in samples])
    saturated = np.array([fb.saturated for _, fb in samples])
    return RunRecord(ts - t0, u, y, intersample="foh", saturated=saturated)


def _timed_gaps(book: Book, start: int, end: int, cycle_s: float) -> int:
    """Missing feedback of a free-running drive: silent stretches, in cycles."""
    if start not in book.sent_at:
        return 0
    ts = np.array([t for t, _ in book.window(start, end)])
    if ts.size < 2:
        return end - start + 1
    steps = np.diff(ts)
    period = float(np.median(steps))
    return int(np.sum(np.maximum(np.round(steps / max(period, 1e-9)) - 1, 0)))
