"""The loops around the driver, with the drive on the far side of a bus (as over vcan0 or a
bench's adapter), not pumped in the rig's thread."""

from __future__ import annotations

import threading

import can

from plant_sim import LinearConfig, Plant
from plant_sim.node import DriveNode
from plant_sim.runner import serve
from rig.core.codec import RigCodec
from rig.core.driver import Driver, Profile
from rig.io.loop import Lockstep
from rig.io.settle import InlineCheck

A = (1.0, 0.2, 0.01)  # K = 1, wn = 10 rad/s, zeta = 1
FEEDBACK_TIMEOUT_S = 0.5


def test_lockstep_does_not_wait_out_the_timeout_while_the_drive_boots() -> None:
    """A booting drive answers SYNC before it takes a command, so its feedback echoes no
    cycle of the rig's: the loop must still take it as the cycle's answer. Waiting for an
    echo instead held every cycle of the 0.2 s boot (40 of them) for the whole feedback
    timeout: 80 s a run over vcan0 with the VM tests' 2 s."""
    channel = "test_lockstep_remote_drive"
    node = DriveNode(Plant.from_config(LinearConfig(a=A, seed=1)))
    assert node.config.boot_time_s / 0.005 >= 40
    stop = threading.Event()
    with (
        can.Bus(interface="virtual", channel=channel) as rig_bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
    ):
        drive = threading.Thread(target=serve, args=(drive_bus, node), kwargs={"stop": stop})
        drive.start()
        try:
            profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, hold_before_s=0.2,
                              min_record_s=0.5)  # fmt: skip
            settled = InlineCheck(lambda record: bool(len(record) and record.t_s[-1] >= 1.0))
            driver = Driver(profile, RigCodec(), settle=settled)
            loop = Lockstep(rig_bus, lambda frame: None, feedback_timeout_s=FEEDBACK_TIMEOUT_S)
            for _ in range(5000):
                if driver.done:
                    break
                loop.cycle(driver)
        finally:
            stop.set()
            drive.join(timeout=10)
    assert driver.outcome is not None and driver.outcome.status == "ok", driver.outcome
    # A loaded machine may stall the drive's thread past the timeout now and then; the
    # boot alone gave 40.
    assert loop.waits_timed_out <= 3, loop.waits_timed_out
