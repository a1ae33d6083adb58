"""The loops around the driver, with the drive on the far side of a bus (as over vcan0 or a
bench's adapter), not pumped in the rig's thread."""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Iterator

import can
import can.interfaces.virtual
import numpy as np
import pytest

from plant_sim import LinearConfig, Plant
from plant_sim.node import DriveNode
from plant_sim.runner import serve
from rig.core.codec import RigCodec
from rig.core.driver import Driver, Phase
from rig.core.profile import Profile
from rig.io.kernel_sync import KernelSync
from rig.io.loop import Lockstep
from rig.io.settle import InlineCheck

A = (1.0, 0.2, 0.01)  # K = 1, wn = 10 rad/s, zeta = 1
FEEDBACK_TIMEOUT_S = 0.5


@contextlib.contextmanager
def served(node: DriveNode, bus: can.BusABC) -> Iterator[None]:
    """The drive on the far side of the bus: ``plant_sim``'s own loop, in a thread."""
    stop = threading.Event()
    drive = threading.Thread(target=serve, args=(bus, node), kwargs={"stop": stop})
    drive.start()
    try:
        yield
    finally:
        stop.set()
        drive.join(timeout=10)


def settled_after(seconds: float) -> InlineCheck:
    """A stand-in for the identification: settled once the record is this long."""
    return InlineCheck(lambda record: bool(len(record) and record.t_s[-1] >= seconds))


def test_lockstep_does_not_wait_out_the_timeout_while_the_drive_boots() -> None:
    """A booting drive answers SYNC before it takes a command, so its feedback echoes no
    cycle of the rig's: the loop must still take it as the cycle's answer. Waiting for an
    echo instead held every cycle of the 0.2 s boot (40 of them) for the whole feedback
    timeout: 80 s a run over vcan0 with the VM tests' 2 s."""
    channel = "test_lockstep_remote_drive"
    node = DriveNode(Plant.from_config(LinearConfig(a=A, seed=1)))
    assert node.config.boot_time_s / 0.005 >= 40
    with (
        can.Bus(interface="virtual", channel=channel) as rig_bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
        served(node, drive_bus),
    ):
        profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, hold_before_s=0.2,
                          min_record_s=0.5)  # fmt: skip
        driver = Driver(profile, RigCodec(), settle=settled_after(1.0))
        loop = Lockstep(rig_bus, lambda frame: None, feedback_timeout_s=FEEDBACK_TIMEOUT_S)
        for _ in range(5000):
            if driver.done:
                break
            loop.cycle(driver)
    assert driver.outcome is not None and driver.outcome.status == "ok", driver.outcome
    # A loaded machine may stall the drive's thread past the timeout now and then; the
    # boot alone gave 40.
    assert loop.waits_timed_out <= 3, loop.waits_timed_out


class TimerTask:
    """A stand-in for the kernel's cyclic task: a frame at least a period after the last.
    python-can's thread task catches up after a stall with a burst of frames a moment
    apart, which a kernel timer (microseconds of jitter) never sends, and the loop rightly
    takes a SYNC half a period after its own for another master's."""

    def __init__(self, bus: can.BusABC, frame: can.Message, period_s: float) -> None:
        self._bus, self._frame, self._period_s = bus, frame, period_s
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = time.perf_counter()
        while not self._stopped.wait(max(due - time.perf_counter(), 0.0)):
            self._bus.send(self._frame)
            due = time.perf_counter() + self._period_s

    def stop(self) -> None:
        self._stopped.set()
        self._thread.join()


class LoopbackPeriodicBus(can.interfaces.virtual.VirtualBus):
    """A virtual bus whose ``send_periodic`` behaves as SocketCAN's broadcast manager does
    for the loop: the task's frames come from another socket of the host, so this handle
    receives them (with their send time) like every other node on the channel."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self._peer = can.interfaces.virtual.VirtualBus(channel=channel)
        self.tasks: list[TimerTask] = []

    def send_periodic(self, msgs, period, duration=None, store_task=True, autostart=True,
                      modifier_callback=None):  # fmt: skip
        task = TimerTask(self._peer, msgs, period)
        self.tasks.append(task)
        return task

    def shutdown(self) -> None:
        for task in self.tasks:
            task.stop()
        super().shutdown()
        self._peer.shutdown()


CYCLE_S = 0.02  # threads stand in for the kernel and the drive: a slow cycle keeps them apart


def _drive_node() -> DriveNode:
    cfg = LinearConfig(a=A, seed=1)
    node_cfg = dataclasses.replace(cfg.node, cycle_s=CYCLE_S, command_timeout_cycles=5)
    return DriveNode(Plant.from_config(dataclasses.replace(cfg, node=node_cfg)))


def _kernel_sync_run(channel: str, until=None, in_hold=None, sync_lost_periods: float = 50):
    """One run with SYNC from a cyclic task and the drive in a thread: the driver, the
    loop, the drive node and every frame the drive saw, when ``until(driver)`` or the end.
    ``in_hold(rig_bus)`` runs after each cycle of the hold."""
    node = _drive_node()
    seen: list[can.Message] = []
    with (
        LoopbackPeriodicBus(channel) as rig_bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
        can.Bus(interface="virtual", channel=channel) as listener,
        served(node, drive_bus),
    ):
        profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.4, hold_before_s=0.2,
                          min_record_s=0.5, cycle_s=CYCLE_S)  # fmt: skip
        # Threads on a loaded machine stall now and then, the one standing in for the
        # kernel's timer too: a patient watchdog and a patient wait for SYNC.
        driver = Driver(profile, RigCodec(), settle=settled_after(1.0), watchdog_cycles=100)
        logged: list[can.Message] = []
        loop = KernelSync(rig_bus, logged.append, behind_limit_cycles=5,
                          sync_lost_periods=sync_lost_periods)  # fmt: skip
        for _ in range(2000):
            if driver.done or (until is not None and until(driver)):
                break
            loop.cycle(driver)
            if driver.phase is Phase.HOLD and in_hold is not None:
                in_hold(rig_bus)
        state = (driver, loop, node, logged)
        if until is not None:  # the rig hangs here: SYNC goes on, commands do not
            time.sleep(20 * CYCLE_S)
            state = (driver, loop, node, node.enabled, node.fault)
        loop.close()
        time.sleep(3 * CYCLE_S)
        while listener.recv(timeout=0.0) is not None:
            pass
        time.sleep(5 * CYCLE_S)
        while (frame := listener.recv(timeout=0.0)) is not None:
            seen.append(frame)
    return state, seen


def test_kernel_sync_loop_follows_the_sync_it_did_not_send() -> None:
    (driver, loop, node, logged), after_close = _kernel_sync_run("test_kernel_sync_run")
    assert driver.outcome is not None and driver.outcome.status == "ok", driver.outcome
    assert driver.counters.foreign_master == 0  # the task's SYNC is the rig's own
    # Each cycle ended on one of the task's SYNCs, logged as sent; the drive ran a cycle
    # per SYNC it received (the last may have come as the loop closed).
    syncs = [f for f in logged if f.arbitration_id == 0x080]
    assert syncs and not any(f.is_rx for f in syncs)
    assert len(syncs) == len(loop.periods_s) + 1
    assert 0 <= node.status.cycles - len(syncs) <= 1
    assert np.median(loop.periods_s) == pytest.approx(CYCLE_S, rel=0.2)
    assert not any(f.arbitration_id == 0x080 for f in after_close)  # closed: no more SYNC


def test_a_hung_rig_behind_a_kernel_sync_leaves_the_drive_in_its_safe_state() -> None:
    """The kernel goes on sending SYNC for a process that no longer cycles; the command is
    never left to it, so the drive's command timeout disables it."""
    moving = lambda d: d.phase is Phase.HOLD  # noqa: E731
    (driver, _, _, enabled, fault), _ = _kernel_sync_run("test_kernel_sync_hang", moving)
    # The rig stopped cycling with the carriage moving.
    assert driver.phase is Phase.HOLD, (driver.phase, driver.abort_reason)
    assert not enabled and fault


def test_a_loop_that_cannot_keep_up_with_the_kernel_sync_stops_the_run_on_its_own_sync() -> None:
    """Three periods a cycle in the hold: the SYNCs pile up; past the limit the run is
    aborted and ramped down with SYNC from the loop, the drive disabled at rest."""
    slow = lambda bus: time.sleep(3 * CYCLE_S)  # noqa: E731
    (driver, loop, node, _), _ = _kernel_sync_run("test_kernel_sync_slow", None, slow)
    assert loop.fallback is not None and "behind" in loop.fallback
    assert driver.outcome is not None and driver.outcome.status == "aborted"
    assert "behind" in (driver.abort_reason or "")
    assert driver.phase is Phase.DONE and not driver.rest_problem
    assert not node.enabled and abs(node.plant.velocity_m_s) < 0.005


def test_a_kernel_sync_that_stops_coming_back_ends_the_run_on_the_loops_own_sync() -> None:
    """The kernel's task vanishes mid-hold: after the configured periods without it the
    run is aborted and ramped down with SYNC from the loop, so the drive is disabled at rest
    under the rig's control rather than by its own SYNC timeout."""
    lose = lambda bus: [task.stop() for task in bus.tasks]  # noqa: E731
    (driver, loop, node, logged), _ = _kernel_sync_run("test_kernel_sync_lost", None, lose, 3)
    assert loop.fallback is not None and "no SYNC back" in loop.fallback, loop.fallback
    assert driver.outcome is not None and driver.outcome.status == "aborted"
    assert "no SYNC back" in (driver.abort_reason or "")
    assert driver.phase is Phase.DONE and not driver.rest_problem
    assert not node.enabled and abs(node.plant.velocity_m_s) < 0.005
    assert node.status.timeouts == 0  # brought to rest by the rig, not by its timeout
    assert sum(f.arbitration_id == 0x080 for f in logged) > len(loop.periods_s) + 1


def test_lockstep_paces_a_silent_drive_by_the_period_not_the_timeout() -> None:
    """The drive dies mid-hold: the watchdog waits out its cycles at the feedback timeout,
    then the ramp-down and the disable go out a period apart (at the timeout's pace, a
    lockstep ramp-down of a silent drive took 10 to 40 times longer than planned)."""
    channel = "test_lockstep_silent_drive"
    node = DriveNode(Plant.from_config(LinearConfig(a=A, seed=1)))
    waits: list[float] = []
    with (
        can.Bus(interface="virtual", channel=channel) as rig_bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
    ):
        profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, hold_before_s=0.2,
                          min_record_s=5.0)  # fmt: skip
        driver = Driver(profile, RigCodec(), settle=InlineCheck(lambda r: False),
                        watchdog_cycles=10)  # fmt: skip
        loop = Lockstep(rig_bus, lambda frame: None, feedback_timeout_s=0.1)
        with served(node, drive_bus):  # the drive's thread ends here: it dies mid-hold
            for _ in range(5000):
                if driver.phase is Phase.HOLD or driver.done:
                    break
                loop.cycle(driver)
        assert driver.phase is Phase.HOLD, driver.abort_reason
        recv = rig_bus.recv

        def timed_recv(timeout=None):
            waits.append(timeout)
            return recv(timeout=timeout)

        rig_bus.recv = timed_recv
        silent_from = None
        for _ in range(2000):
            if driver.done:
                break
            if silent_from is None and driver.drive_silent:
                silent_from = len(waits)
            loop.cycle(driver)
    assert driver.outcome is not None and "watchdog" in driver.outcome.reason
    assert silent_from is not None and len(waits) > silent_from + 10  # a ramp-down followed
    assert max(waits[:silent_from]) > 0.05  # the watchdog's cycles: the timeout
    assert max(waits[silent_from:]) <= profile.cycle_s + 1e-9  # then: the period
