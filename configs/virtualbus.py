"""python-can's virtual bus without its per-receiver ``deepcopy``.

python-can's ``VirtualBus.send`` deep-copies each frame once per receiver (``copy.deepcopy``
walks the message's slots and its data): a good part of the lockstep loop, where the rig and
its simulated drive share one thread. This bus gives every receiver its own ``Message``
built directly (the payload copied, as the deep copy does). It joins python-can's own
channels, so a stock ``can.Bus(interface="virtual")`` on the same channel (a test's spy, a
second master) sees the same frames, and they see its.

The receive queues stay python-can's ``queue.Queue``. A ``queue.SimpleQueue`` takes a frame
without a lock, but on CPython 3.11 its ``get(timeout=...)``, interrupted by signals while
it waits, can block for ever (a receive under a stream of signals never returned): a
realtime loop waiting for feedback when SIGTERM came hung with the carriage enabled
mid-ramp.
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces import virtual


class VirtualBus(virtual.VirtualBus):
    """Delivery as python-can's (every other handle on the channel, in order, own frames
    only with ``receive_own_messages``), without the per-frame deep copy."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``; without filters (every frame matches) straight from the
        queue, without the generic loop's clock reads and per-frame log call: the lockstep
        takes five frames a cycle this way, and polls for more."""
        if self._filters is not None:
            return super().recv(timeout)
        self._check_if_open()
        try:
            if timeout is not None and timeout <= 0:
                return self.queue.get_nowait()
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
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
