"""ramprig's virtual bus against python-can's own: the same frames to the same handles."""

from __future__ import annotations

import itertools
import random
import subprocess
import sys
import threading
import time

import can
import can.interfaces.virtual
import pytest

from ramprig_configs.virtualbus import VirtualBus

_channels = itertools.count()


def _frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x201, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
        can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=4, is_extended_id=False),
    ]


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (frame := bus.recv(timeout=0.0)) is not None:
        out.append(frame)
    return out


def _fields(frame: can.Message) -> tuple:
    return (frame.arbitration_id, frame.is_extended_id, frame.is_remote_frame, frame.dlc,
            bytes(frame.data), frame.is_rx, frame.channel)  # fmt: skip


def test_every_other_handle_gets_what_python_cans_would_give_it() -> None:
    """Ours and a stock handle on one channel receive the same frames, in order, marked
    received, with the sender's time, each as its own copy; the sender gets none of its own."""
    channel = f"test_virtualbus_{next(_channels)}"
    with (
        VirtualBus(channel=channel) as sender,
        VirtualBus(channel=channel) as ours,
        can.Bus(interface="virtual", channel=channel) as stock,
    ):
        sent = _frames()
        for frame in sent:
            sender.send(frame)
        sent[1].data[0] = 0xFF  # the receivers hold copies
        got_ours, got_stock = _drain(ours), _drain(stock)
        assert [_fields(f) for f in got_ours] == [_fields(f) for f in got_stock]
        assert [bytes(f.data) for f in got_ours] == [b"", bytes(range(8)), b"\x01\x02", b""]
        assert all(f.is_rx for f in got_ours)
        assert [f.timestamp for f in got_ours] == [f.timestamp for f in got_stock]
        assert got_ours[0] is not got_stock[0]
        assert _drain(sender) == []


def test_a_stock_sender_reaches_ours_and_own_frames_come_back_when_asked() -> None:
    channel = f"test_virtualbus_{next(_channels)}"
    with (
        VirtualBus(channel=channel, receive_own_messages=True) as ours,
        can.Bus(interface="virtual", channel=channel) as stock,
    ):
        stock.send(_frames()[1])
        ours.send(_frames()[0])
        got = _drain(ours)
        assert [(f.arbitration_id, f.is_rx) for f in got] == [(0x201, True), (0x080, False)]
        assert [f.arbitration_id for f in _drain(stock)] == [0x080]


def test_filters_waits_and_a_closed_bus_behave_as_python_cans() -> None:
    channel = f"test_virtualbus_{next(_channels)}"
    filters = [{"can_id": 0x200, "can_mask": 0x700, "extended": False}]
    with (
        VirtualBus(channel=channel) as sender,
        VirtualBus(channel=channel, can_filters=filters) as ours,
        can.Bus(interface="virtual", channel=channel, can_filters=filters) as stock,
    ):
        for frame in _frames():
            sender.send(frame)
        # One poll per frame sent: python-can's poll gives up at a frame the filter drops.
        polls = len(_frames())
        got = [[bus.recv(timeout=0.0) for _ in range(polls)] for bus in (ours, stock)]
        kept = [[_fields(f) for f in frames if f is not None] for frames in got]
        assert kept[0] == kept[1] and [f[0] for f in kept[0]] == [0x201]
        ours.set_filters(None)
        assert ours.recv(timeout=0.0) is None and ours.recv(timeout=0.02) is None
        sender.send(_frames()[0])
        assert ours.recv(timeout=5.0).arbitration_id == 0x080
    with pytest.raises(can.CanOperationError):
        ours.recv(timeout=0.0)


@pytest.mark.parametrize("stock_sender", [False, True], ids=["ours", "stock"])
def test_a_frame_from_another_thread_wakes_the_waiting_receiver(stock_sender: bool) -> None:
    """The inbox signals a receiver only when one waits: a frame sent just before, while or
    after it starts to wait must wake it. Frame by frame, each sent only once the last was
    received, from a thread that pauses at random: a lost wake-up leaves the receiver waiting
    with the frame in its inbox, and the exchange stalls (the ack's 20 s is that stall's
    bound, not a speed; a frame takes microseconds)."""
    channel = f"test_virtualbus_{next(_channels)}"
    count = 2000
    sender = can.Bus(interface="virtual", channel=channel) if stock_sender else VirtualBus(channel)
    with sender, VirtualBus(channel=channel) as ours:
        got: list[can.Message | None] = []
        ack = threading.Semaphore(0)

        def receive_all() -> None:
            for _ in range(count):
                got.append(ours.recv(timeout=120.0))
                ack.release()

        receiver = threading.Thread(target=receive_all, daemon=True)
        receiver.start()
        rng = random.Random(7)
        for i in range(count):
            if rng.random() < 0.5:
                time.sleep(rng.choice((0.0, 0.00005, 0.0005)))
            sender.send(can.Message(arbitration_id=0x181, data=i.to_bytes(2, "little"),
                                    is_extended_id=False))  # fmt: skip
            assert ack.acquire(timeout=20.0), f"frame {i} sent, the waiting receiver not woken"
        receiver.join()
        assert [int.from_bytes(f.data, "little") for f in got if f] == list(range(count))


SIGNALLED_WAITS = """
import signal, threading, time, os
from ramprig_configs.virtualbus import VirtualBus
signal.signal(signal.SIGUSR1, lambda signum, frame: None)
bus = VirtualBus(channel="signalled")
stop = time.monotonic() + 1.0
def signals():
    while time.monotonic() < stop:
        os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0.001)
sender = threading.Thread(target=signals)
sender.start()
waits = 0
while time.monotonic() < stop + 0.2:
    assert bus.recv(timeout=0.005) is None
    waits += 1
sender.join()
bus.shutdown()
print(waits)
"""


def test_a_wait_for_a_frame_ends_on_time_under_signals() -> None:
    """A realtime loop waits in ``recv`` with a timeout, and SIGTERM or Ctrl-C may come at
    any moment of that wait: the wait must still end. (With a ``queue.SimpleQueue`` behind
    it, CPython 3.11's ``get(timeout=...)`` under this stream of signals never returned, and
    a signalled realtime campaign hung with the carriage enabled.) In a child process, so a
    hang fails the test instead of hanging the suite."""
    done = subprocess.run([sys.executable, "-c", SIGNALLED_WAITS], capture_output=True,
                          text=True, timeout=30)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout) > 50  # 1.2 s of 5 ms waits, every one of them returned
