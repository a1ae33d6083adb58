"""Realtime on SocketCAN with SYNC sent by the kernel: the wire period is the kernel's.

The broadcast manager (python-can ``send_periodic``, a BCM task) sends SYNC on a kernel
timer, so no Python scheduling delay reaches the drive's clock: it samples and applies its
set-point at each SYNC. The loop follows the wire instead of leading it: each cycle it sends
its command (the set-point for the next SYNC) at once, then waits for that SYNC, which the
bus hands back to this socket with its kernel timestamp (a BCM frame is looped back to the
other sockets of the host), then for the drive's answer or half a period.

Only SYNC is left to the kernel, not the command: a kernel task repeats its frame for as
long as the process lives, and a hung rig must never go on commanding motion. Without fresh
commands the drive's command timeout takes it to its safe state (a CANopen drive's: the
deadline the rig wrote to its RPDO's event timer); without the process the socket closes,
the kernel drops the task, and the drive's SYNC timeout (or that deadline) does the same. A
command sent after the SYNC it was meant for is counted (``late_commands``): the drive
applied the previous one once more, and its cycle echo says so.

When the kernel's SYNC cannot be followed (the loop falls too far behind it, or it stops
coming back), the task is stopped and the run aborted with SYNC from the loop: the ramp-down
and the disable are the rig's, and the drive's rest is confirmed.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable

import can

from rig.core.driver import Driver
from rig.errors import one_line
from rig.io.loop import MAX_FRAMES_PER_CYCLE, Log, SendError, send_frames, tick

SYNC_LOST_PERIODS = 3
"""No SYNC back from the kernel for this many periods: the task is gone (the kernel's
timer does not stall, so a few periods tell a dead task from a late one). The rig gives it
the watchdog's budget instead: a loaded or emulated machine stalls the process itself."""


def kernel_sync_available(bus: can.BusABC) -> bool:
    """A bus whose own ``send_periodic`` is the kernel's (python-can's generic one is a
    Python thread, which would time SYNC no better than the loop)."""
    from can.interfaces.socketcan import SocketcanBus

    return isinstance(bus, SocketcanBus)


class KernelSync:
    def __init__(
        self,
        bus: can.BusABC,
        log: Log,
        *,
        behind_limit_cycles: int = 20,
        sync_lost_periods: float = SYNC_LOST_PERIODS,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus, self.log, self.clock = bus, log, clock
        self.behind_limit_cycles = behind_limit_cycles
        """SYNCs on the wire that the loop has not caught up with: beyond this it cannot
        keep up, and the rest of the run takes its SYNC from the loop."""
        self.sync_lost_periods = sync_lost_periods
        self.local = None
        self.periods_s: list[float] = []
        """Periods between SYNCs on the wire, from their kernel timestamps, in s."""
        self.late_commands = 0
        self.fallback: str | None = None
        """Why SYNC came from the loop from some cycle on, if it did."""
        self._task: can.broadcastmanager.CyclicSendTaskABC | None = None
        self._sync: can.Message | None = None
        self._last_sync_ts: float | None = None
        self._backlog: deque[can.Message] = deque()
        """Our SYNCs that came before the loop was ready for them."""
        self._command_sent_ts = 0.0

    def cycle(self, driver: Driver) -> None:
        frames = tick(driver)
        if driver.done:
            self.close()
            return
        if self.fallback is not None:
            self._loop_timed(driver, frames)
            return
        sync_id = driver.codec.sync_id
        send_frames(self.bus, [f for f in frames if f.arbitration_id != sync_id], self.log,
                    driver.sent)  # fmt: skip
        self._command_sent_ts = time.time()
        if self._task is None:
            self._start(next(f for f in frames if f.arbitration_id == sync_id),
                        driver.profile.cycle_s)  # fmt: skip
        self._wait(driver)
        if self.fallback is None and len(self._backlog) > self.behind_limit_cycles:
            self._fall_back(driver, f"the loop fell {len(self._backlog)} SYNCs behind the kernel's")

    def _fall_back(self, driver: Driver, why: str) -> None:
        """The kernel's SYNC cannot be followed: stop it, and abort the run with SYNC from
        the loop, so the ramp-down and the disable reach the drive and its rest is seen
        (raising instead would leave the carriage to the drive's own timeouts)."""
        self.close()
        self.fallback = f"{why}; SYNC from the loop from then on"
        driver.abort(f"realtime: {self.fallback}")

    def _start(self, sync: can.Message, period_s: float) -> None:
        self._sync = sync
        try:
            self._task = self.bus.send_periodic(sync, period_s)
        except (can.CanError, OSError) as exc:
            raise SendError(f"the kernel's cyclic SYNC could not start: {one_line(exc)}") from exc

    def _is_our_sync(self, frame: can.Message, period_s: float) -> bool:
        sync = self._sync
        if sync is None or frame.arbitration_id != sync.arbitration_id:
            return False
        if bytes(frame.data) != bytes(sync.data) or frame.is_extended_id:
            return False
        # Another master's SYNC looks the same: ours come a period apart.
        last = self._backlog[-1].timestamp if self._backlog else self._last_sync_ts
        return last is None or frame.timestamp - last > 0.5 * period_s

    def _wait(self, driver: Driver) -> None:
        """This cycle's SYNC (waited for, or already come), then the drive's answer or half
        a period, taking every frame that arrives meanwhile."""
        period = driver.profile.cycle_s
        cycle = driver.cycle
        synced = bool(self._backlog)
        if synced:  # behind: it was on the wire before this cycle's command
            self._on_sync(self._backlog.popleft(), driver)
        deadline = self.clock() + (0.5 if synced else self.sync_lost_periods) * period
        for _ in range(MAX_FRAMES_PER_CYCLE):
            answered = synced and (driver.answered(cycle) or bool(self._backlog))
            wait = 0.0 if answered else max(deadline - self.clock(), 0.0)
            frame = self.bus.recv(timeout=wait)
            if frame is None:
                if not synced:
                    self._fall_back(
                        driver,
                        f"no SYNC back from the kernel's cyclic task for "
                        f"{self.sync_lost_periods:g} periods",
                    )
                return
            if self._is_our_sync(frame, period):
                if synced:
                    self._backlog.append(frame)  # the next cycle's, come early
                else:
                    synced = True
                    self._on_sync(frame, driver)
                    deadline = self.clock() + 0.5 * period
                continue
            self.log(frame)
            driver.on_frame(frame)

    def _on_sync(self, frame: can.Message, driver: Driver) -> None:
        if self._last_sync_ts is not None:
            self.periods_s.append(frame.timestamp - self._last_sync_ts)
        self._last_sync_ts = frame.timestamp
        if frame.timestamp < self._command_sent_ts:
            self.late_commands += 1
        frame.is_rx = False  # ours: logged and recorded as sent, at its time on the wire
        self.log(frame)
        driver.sent(frame)

    def _loop_timed(self, driver: Driver, frames: list[can.Message]) -> None:
        """After a fallback: command and SYNC from here, a period apart, as ``Realtime``."""
        next_tick = self.clock() + driver.profile.cycle_s
        send_frames(self.bus, frames, self.log, driver.sent)
        while (remaining := next_tick - self.clock()) > 0:
            frame = self.bus.recv(timeout=remaining)
            if frame is not None:
                self.log(frame)
                driver.on_frame(frame)

    def after_error(self, driver: Driver) -> None:
        """The kernel keeps the period whatever the failed cycle did."""

    def close(self) -> None:
        """Stop the kernel's SYNC (idempotent): before the loop's end, and before anything
        sends SYNC itself."""
        task, self._task = self._task, None
        if task is not None:
            # A failure here means the socket is going anyway; closing it drops the task.
            with contextlib.suppress(can.CanError, OSError):
                task.stop()
