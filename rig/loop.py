"""The loops that own the bus and the clock around the sans-IO ``Driver``.

``lockstep``: command and SYNC, then wait for that cycle's feedback (up to a timeout) before
the next cycle; the run's time is the cycle count, whatever the wall clock does.
``realtime``: the same frames on a wall-clock period; feedback that arrives after its
cycle is counted late, none at all lost; the actual cycle periods are kept for the report.

Every frame sent or received goes to the frame log as it flows. On a virtual bus the
simulated drive runs in this thread (``LocalDrive``), so no GIL hand-offs enter the timing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from plant_sim.node import DriveNode
from rig.driver import Driver


class LocalDrive:
    """The simulated drive on its own handle of the same virtual channel, pumped in-thread."""

    def __init__(self, bus: can.BusABC, node: DriveNode, reset_by_rig: bool = True) -> None:
        self.bus = bus
        self.node = node
        self.reset_by_rig = reset_by_rig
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


@dataclass
class Timing:
    """Wall-clock cycle periods of a realtime run, in s."""

    periods_s: list[float] = field(default_factory=list)


class SendError(Exception):
    pass


def _send(bus: can.BusABC, frames: list[can.Message], log: Callable[[can.Message], None]) -> None:
    for frame in frames:
        frame.timestamp = time.time()
        frame.is_rx = False
        try:
            bus.send(frame)
        except can.CanError as exc:
            raise SendError(f"bus send failed: {' '.join(str(exc).split())}") from exc
        log(frame)


def run_lockstep(
    driver: Driver,
    bus: can.BusABC,
    log: Callable[[can.Message], None],
    *,
    local: LocalDrive | None = None,
    feedback_timeout_s: float = 0.05,
    on_cycle: Callable[[Driver], None] | None = None,
) -> None:
    while not driver.done:
        frames = driver.tick()
        _send(bus, frames, log)
        if driver.done:
            break
        driver.mark_sent(frames[-2].timestamp)
        cycle = driver.cycle
        sim_now = cycle * driver.profile.cycle_s
        if local is not None:
            local.pump(sim_now)
        deadline = time.monotonic() + feedback_timeout_s
        while True:
            # Wait only while this cycle's feedback is missing; then take what is queued.
            waiting = local is None and not driver.has_feedback(cycle)
            wait = max(deadline - time.monotonic(), 0.0) if waiting else 0.0
            frame = bus.recv(timeout=wait)
            if frame is None:
                break
            log(frame)
            driver.on_frame(frame, sim_now)
        if on_cycle is not None:
            on_cycle(driver)


def run_realtime(
    driver: Driver,
    bus: can.BusABC,
    log: Callable[[can.Message], None],
    *,
    local: LocalDrive | None = None,
    on_cycle: Callable[[Driver], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> Timing:
    timing = Timing()
    period = driver.profile.cycle_s
    start = clock()
    k = 0
    last_tick: float | None = None
    while not driver.done:
        now = clock()
        if last_tick is not None:
            timing.periods_s.append(now - last_tick)
        last_tick = now
        frames = driver.tick(now - start)
        _send(bus, frames, log)
        if driver.done:
            break
        driver.mark_sent(frames[-2].timestamp)
        k += 1
        next_tick = start + k * period
        while True:
            if local is not None:
                local.pump(clock() - start)
            remaining = next_tick - clock()
            if remaining <= 0:
                break
            frame = bus.recv(timeout=min(remaining, 0.001) if local is not None else remaining)
            if frame is not None:
                log(frame)
                driver.on_frame(frame, clock() - start)
        if on_cycle is not None:
            on_cycle(driver)
    return timing
