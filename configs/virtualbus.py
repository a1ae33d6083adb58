"""python-can's virtual bus without its per-receiver ``deepcopy``.

python-can's ``VirtualBus.send`` deep-copies each frame once per receiver (``copy.deepcopy``
walks the message's slots and its data): a good part of the lockstep loop, where the rig and
its simulated drive share one thread. This bus gives every receiver its own ``Message``
built directly (the payload copied, as the deep copy does). It joins python-can's own
channels, so a stock ``can.Bus(interface="virtual")`` on the same channel (a test's spy, a
second master) sees the same frames, and they see its.

Each handle receives into an ``Inbox``: frames taken without a lock while they wait, a
``threading.Condition`` only for a receiver that must wait. python-can's ``queue.Queue``
takes its lock and signals its condition for every frame in and out: a fifth of the
lockstep loop's calls, which takes five frames a cycle and polls for more. Not a
``queue.SimpleQueue``: on CPython 3.11 its ``get(timeout=...)``, interrupted by signals
while it waits, can block for ever (a receive under a stream of signals never returned),
and a realtime loop waiting for feedback when SIGTERM came hung with the carriage enabled
mid-ramp. A condition's wait is a lock's timed acquire, which returns on time under
signals, as ``queue.Queue``'s does.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Any

import can
from can.interfaces import virtual


class Inbox:
    """A handle's receive queue, with the part of ``queue.Queue``'s interface that
    python-can's own virtual buses use on it (``put``, and ``get`` for a filtered receive),
    so a stock handle on the channel delivers here as to its own kind. Unbounded, as
    python-can's is by default."""

    def __init__(self) -> None:
        self._frames: deque[can.Message] = deque()
        self._arrived = threading.Condition(threading.Lock())
        self._waiting = 0
        """Receivers inside ``_wait``: a frame wakes one only when there is one. Each
        counts itself before it looks at the frames, and a sender appends before it looks
        at the count, so a frame is either seen or signalled."""

    def put(self, frame: can.Message, block: bool = True, timeout: float | None = None) -> None:
        self._frames.append(frame)
        if self._waiting:
            with self._arrived:
                self._arrived.notify()

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        """``queue.Queue.get``'s: ``queue.Empty`` when no frame came in time."""
        frame = self.take(timeout if block else 0.0)
        if frame is None:
            raise queue.Empty
        return frame

    def take(self, timeout: float | None = None) -> can.Message | None:
        """The oldest frame, or None when none came within ``timeout`` (at once for
        ``timeout <= 0``, ever for None)."""
        if self._frames:
            try:
                return self._frames.popleft()
            except IndexError:  # another receiver on this handle took it
                pass
        if timeout is not None and timeout <= 0:
            return None
        return self._wait(timeout)

    def _wait(self, timeout: float | None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._arrived:
            self._waiting += 1
            try:
                while True:
                    try:
                        return self._frames.popleft()
                    except IndexError:
                        pass
                    if deadline is None:
                        self._arrived.wait()
                        continue
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    self._arrived.wait(left)
            finally:
                self._waiting -= 1


class VirtualBus(virtual.VirtualBus):
    """Delivery as python-can's (every other handle on the channel, in order, own frames
    only with ``receive_own_messages``), without the per-frame deep copy, into an
    ``Inbox`` (a bounded ``rx_queue_size`` keeps python-can's ``queue.Queue``)."""

    def __init__(self, channel: Any = "channel-0", *args: Any, **kwargs: Any) -> None:
        super().__init__(channel, *args, **kwargs)
        if self.queue.maxsize > 0:
            return
        inbox = Inbox()
        with virtual.channels_lock:
            # python-can registered its queue: this handle's place on the channel goes to
            # the inbox, with whatever a sender put there meanwhile.
            place = next(i for i, q in enumerate(self.channel) if q is self.queue)
            self.channel[place] = inbox
            while True:
                try:
                    inbox.put(self.queue.get_nowait())
                except queue.Empty:
                    break
            self.queue = inbox  # type: ignore[assignment]

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``; without filters (every frame matches) straight from the
        inbox, without the generic loop's clock reads and per-frame log call: the
        lockstep takes five frames a cycle this way, and polls for more."""
        if self._filters is not None:
            return super().recv(timeout)
        if not self._open:
            self._check_if_open()  # python-can's error for a closed bus
        inbox = self.queue
        if isinstance(inbox, Inbox):
            return inbox.take(timeout)
        try:
            return inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        own = self.queue
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            copy = can.Message(
                timestamp=timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytearray(msg.data),
                is_fd=msg.is_fd,
                is_rx=bus_queue is not own,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
