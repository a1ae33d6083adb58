"""The loops that own the bus and the clock around the sans-IO ``Driver``, one cycle a call.

``Lockstep``: command and SYNC, then wait for that cycle's feedback (up to a timeout) before
the next cycle; the run's time is the cycle count, whatever the wall clock does. With the
drive in this process nothing waits on the wall clock at all.
``Realtime``: the same frames on a wall-clock period; every frame that has arrived is taken
before each tick, however late the loop is, so a slow cycle never looks like a silent drive;
feedback after its cycle is counted late, none at all lost; the actual periods are kept.

Every frame sent or received goes to the frame log as it flows. On a virtual bus the
simulated drive runs in this thread (``LocalDrive``), so no GIL hand-offs enter the timing.
The loop that calls ``cycle`` (``rig.app.run``) owns what happens when one raises.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import can

from rig.core.driver import Driver
from rig.errors import one_line

MAX_FRAMES_PER_CYCLE = 2000
"""A flood of frames cannot hold the cycle back beyond this many per cycle."""


class EmbeddedDrive(Protocol):
    """The simulated drive's node, sans-IO: what ``LocalDrive`` pumps."""

    def start(self, now_s: float = 0.0, run: int = 0) -> list[can.Message]: ...

    def on_frame(self, frame: can.Message, now_s: float) -> list[can.Message]: ...

    def poll(self, now_s: float) -> list[can.Message]: ...


class LocalDrive:
    """The simulated drive on its own handle of the same virtual channel, pumped in-thread."""

    def __init__(
        self,
        bus: can.BusABC,
        node: EmbeddedDrive,
        reset_by_rig: bool = True,
        travel_m: float = float("inf"),
    ) -> None:
        self.bus = bus
        self.node = node
        self.reset_by_rig = reset_by_rig
        self.travel_m = travel_m
        """Travel ahead of the simulated carriage at each run's start."""
        self._started = False

    def start(self, run: int) -> None:
        """Power the drive on for the first run; later runs start with the rig's NMT reset
        (``Driver``), as a drive in another process or on a bench does."""
        if self._started:
            return
        self._started = True
        for frame in self.node.start(run=run - 1 if self.reset_by_rig else run):
            self.bus.send(frame)

    def pump(self, now_s: float) -> None:
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            for out in self.node.on_frame(frame, now_s):
                self.bus.send(out)
        for out in self.node.poll(now_s):
            self.bus.send(out)


class Loop(Protocol):
    """What owns the bus and the clock for one run: ``cycle`` until the driver is done,
    ``after_error`` when a cycle raised, ``close`` at the end, whatever happened."""

    local: LocalDrive | None
    periods_s: list[float]

    def cycle(self, driver: Driver) -> None: ...

    def after_error(self, driver: Driver) -> None: ...

    def close(self) -> None: ...


class SendError(Exception):
    """The bus refused a frame: nothing more can be commanded."""


class DriverError(Exception):
    """The driver's own state machine raised: its commands cannot be trusted any more."""


Log = Callable[[can.Message], None]


def send_frames(
    bus: can.BusABC, frames: list[can.Message], *sent: Log, timestamp: float | None = None
) -> None:
    """Each frame stamped with the time it leaves (or ``timestamp``), then handed to every
    ``sent`` callback (the frame log, the driver's recorder); a refused frame ends in
    ``SendError``."""
    for frame in frames:
        frame.timestamp = time.time() if timestamp is None else timestamp
        frame.is_rx = False
        try:
            bus.send(frame)
        except can.CanError as exc:
            raise SendError(f"bus send failed: {one_line(exc)}") from exc
        for callback in sent:
            callback(frame)


def tick(driver: Driver) -> list[can.Message]:
    try:
        return driver.tick()
    except Exception as exc:
        raise DriverError(f"{type(exc).__name__}: {one_line(exc)}") from exc


class Lockstep:
    """Frames are stamped with the bus time, not the loop's: cycle k's command and SYNC at
    the run's start (its wall-clock epoch) + k T, what the drive answers half a cycle later.
    So a log of a lockstep run replays (``can.player``, CANalyzer) at the speed of the bus
    it simulates, however fast the loop ran."""

    def __init__(
        self,
        bus: can.BusABC,
        log: Log,
        *,
        local: LocalDrive | None = None,
        feedback_timeout_s: float = 0.05,
    ) -> None:
        self.bus, self.log, self.local = bus, log, local
        self.feedback_timeout_s = feedback_timeout_s
        self.waits_timed_out = 0
        """Cycles whose feedback did not come within ``feedback_timeout_s``."""
        self._epoch: float | None = None

    @property
    def periods_s(self) -> list[float]:
        return []

    def cycle(self, driver: Driver) -> None:
        frames = tick(driver)
        period = driver.profile.cycle_s
        if self._epoch is None:
            self._epoch = time.time() - driver.cycle * period
        cycle = driver.cycle
        bus_time = self._epoch + cycle * period
        send_frames(self.bus, frames, self.log, driver.sent, timestamp=bus_time)
        if driver.done:
            return
        sim_now = cycle * period
        if self.local is not None:
            self.local.pump(sim_now)
        # A silent drive (the watchdog has fired) gets the cycle's period, not the timeout:
        # the ramp-down and the disable go out at the rate they were planned for.
        timeout = period if driver.drive_silent else self.feedback_timeout_s
        deadline = time.monotonic() + timeout
        for _ in range(MAX_FRAMES_PER_CYCLE):
            # Wait only while this cycle's answer is missing; then take what is queued.
            waiting = self.local is None and not driver.answered(cycle)
            wait = max(deadline - time.monotonic(), 0.0) if waiting else 0.0
            frame = self.bus.recv(timeout=wait)
            if frame is None:
                self.waits_timed_out += waiting
                break
            frame.timestamp = bus_time + 0.5 * period
            self.log(frame)
            driver.on_frame(frame)

    def after_error(self, driver: Driver) -> None:
        """A cycle that raised: a drive on the bus keeps its own time, so do not race it."""
        if self.local is None:
            time.sleep(driver.profile.cycle_s)

    def close(self) -> None:
        """Nothing is sent on the loop's behalf between cycles."""


@dataclass
class Realtime:
    bus: can.BusABC
    log: Log
    local: LocalDrive | None = None
    clock: Callable[[], float] = time.monotonic
    periods_s: list[float] = field(default_factory=list)
    """Wall-clock periods between the run's ticks, in s."""
    _start: float | None = None
    _k: int = 0
    _last_tick: float | None = None

    def cycle(self, driver: Driver) -> None:
        clock = self.clock
        now = clock()
        if self._start is None:
            self._start = now
        if self._last_tick is not None:
            self.periods_s.append(now - self._last_tick)
        self._last_tick = now
        frames = tick(driver)
        send_frames(self.bus, frames, self.log, driver.sent)
        if driver.done:
            return
        self._k += 1
        next_tick = self._start + self._k * driver.profile.cycle_s
        for _ in range(MAX_FRAMES_PER_CYCLE):
            if self.local is not None:
                self.local.pump(clock() - self._start)
            remaining = next_tick - clock()
            step = min(remaining, 0.001) if self.local is not None else remaining
            frame = self.bus.recv(timeout=max(step, 0.0))
            if frame is not None:
                self.log(frame)
                driver.on_frame(frame)
            elif remaining <= 0:
                break  # due, and nothing more has arrived

    def after_error(self, driver: Driver) -> None:
        """The next tick keeps the period whatever the failed cycle did."""

    def close(self) -> None:
        """Nothing is sent on the loop's behalf between cycles."""
