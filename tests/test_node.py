"""The drive's CAN node: frames in, frames out, with no bus; then the same over ``virtual``."""

from __future__ import annotations

import dataclasses
import itertools
import threading
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from plant_sim import LinearConfig, Plant
from plant_sim.config import Faults, Node, Sensor
from plant_sim.node import EMCY_COMMAND_TIMEOUT, EMCY_NO_ERROR, DriveNode, NmtState
from plant_sim.protocol import Codec, FrameError
from plant_sim.runner import serve

DBC = Path(__file__).parent.parent / "configs" / "drive.dbc"
A = (1.0, 0.2, 0.01)
CYCLE_S = 0.005
BOOT_CYCLES = 40  # Node.boot_time_s = 0.2 s


def make_node(node: Node | None = None, faults: Faults | None = None, seed: int = 3) -> DriveNode:
    cfg = LinearConfig(a=A, seed=seed, node=node or Node(), faults=faults or Faults())
    return DriveNode(Plant.from_config(cfg))


class Rig:
    """The rig's side, written here from the DBC with cantools alone (not plant_sim's codec),
    so the test checks the wire format, not the code against itself."""

    def __init__(self, node_id: int = 1) -> None:
        self.db = cantools.database.load_file(str(DBC))
        self.node_id = node_id
        self.counter = 0
        self.cycle = 0

    def command(self, setpoint: float, enable: bool, *, counter: int | None = None) -> can.Message:
        msg = self.db.get_message_by_name("RigCommand")
        if counter is None:
            self.counter = (self.counter + 1) % 16
            counter = self.counter
        data = bytearray(
            msg.encode(
                {
                    "CRC": 0,
                    "AliveCounter": counter,
                    "Enable": int(enable),
                    "VelocitySetpoint": setpoint,
                    "Cycle": self.cycle,
                }
            )
        )
        data[0] = compute_profile2_crc(bytes(data), 33)
        return can.Message(arbitration_id=0x200 + self.node_id, data=data, is_extended_id=False)

    @staticmethod
    def sync() -> can.Message:
        return can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)

    def decode(self, frame: can.Message) -> tuple[str, dict]:
        msg = self.db.get_message_by_frame_id(frame.arbitration_id - (self.node_id - 1))
        return msg.name, msg.decode(bytes(frame.data), decode_choices=False)

    @staticmethod
    def crc_ok(frame: can.Message) -> bool:
        return compute_profile2_crc(bytes(frame.data), 34) == frame.data[0]

    def step(self, node: DriveNode, setpoint: float, enable: bool = True) -> list[tuple[str, dict]]:
        """Lockstep: command, SYNC, what came back."""
        out = node.on_frame(self.command(setpoint, enable), 0.0)
        out += node.on_frame(self.sync(), 0.0)
        self.cycle += 1
        return [self.decode(f) for f in out]


def boot(node: DriveNode, rig: Rig) -> list[tuple[str, dict]]:
    frames = [rig.decode(f) for f in node.start()]
    for _ in range(BOOT_CYCLES):
        frames += rig.step(node, 0.0, enable=False)
    assert node.nmt is NmtState.OPERATIONAL
    frames += rig.step(node, 0.0, enable=False)  # Enable low seen once operational
    return frames


def feedback(frames: list[tuple[str, dict]]) -> list[dict]:
    return [s for name, s in frames if name == "DriveFeedback"]


def test_boot_up_heartbeat_then_operational() -> None:
    node, rig = make_node(), Rig()
    frames = [rig.decode(f) for f in node.start()]
    assert frames == [("Heartbeat", {"NmtState": 0})]
    ignored = rig.step(node, 0.5, enable=True)
    assert feedback(ignored)[0]["Enabled"] == 0  # commands before the boot time are ignored
    boot(node, rig)
    beats = [s["NmtState"] for name, s in rig.step(node, 0.0, False) if name == "Heartbeat"]
    assert all(b == 5 for b in beats)


@pytest.mark.parametrize("sampled", ["after_cycle", "at_sync", None])
def test_lockstep_one_feedback_per_sync_following_w(sampled: str | None) -> None:
    """Each SYNC runs one cycle and answers once; the velocity follows W(s) = 1/sum a_i s^i
    with the command held over each cycle (python-control's zero-order-hold response),
    measured at the end of that cycle or, sampled at SYNC (CiA 301), at its start. A DBC
    drive's default is after the cycle."""
    import control

    node, rig = make_node(Node(feedback_sampled=sampled)), Rig()
    boot(node, rig)
    setpoints = np.clip(np.arange(200) * CYCLE_S / 0.2, 0, 1) * 0.8
    measured, cycles = [], []
    for u in setpoints:
        out = node.on_frame(rig.command(float(u), True), 0.0) + node.on_frame(rig.sync(), 0.0)
        rig.cycle += 1
        assert all(rig.crc_ok(f) for f in out if f.arbitration_id == 0x181)
        fb = feedback([rig.decode(f) for f in out])
        assert len(fb) == 1
        measured.append(fb[0]["MeasuredVelocity"])
        cycles.append(fb[0]["Cycle"])
        assert fb[0]["Enabled"] == 1 and fb[0]["CommandValid"] == 1
    assert cycles == list(range(BOOT_CYCLES + 1, BOOT_CYCLES + 201))
    dsys = control.c2d(control.tf([1.0], list(A[::-1])), CYCLE_S, method="zoh")
    expected = control.forced_response(dsys, U=setpoints).outputs
    if sampled == "at_sync":  # y at SYNC k, before setpoint k: the ZOH response's sample k
        np.testing.assert_allclose(measured, expected, atol=1e-6)  # 1 um/s resolution
    else:  # y after the cycle with setpoint k: the ZOH response's sample k + 1
        np.testing.assert_allclose(measured[:-1], expected[1:], atol=1e-6)


def test_enable_low_holds_the_valve_at_zero() -> None:
    node, rig = make_node(), Rig()
    boot(node, rig)
    for _ in range(50):
        fb = feedback(rig.step(node, 1.0, enable=False))[0]
    assert fb["MeasuredVelocity"] == 0.0 and fb["SetpointEcho"] == 0.0 and fb["Enabled"] == 0


def test_command_timeout_safe_state_and_reset() -> None:
    node, rig = make_node(node=Node(command_timeout_cycles=10)), Rig()
    boot(node, rig)
    for _ in range(100):
        rig.step(node, 0.5)
    assert node.plant.velocity_m_s > 0.45
    frames = []
    for _ in range(200):  # SYNCs only: the rig stopped commanding
        frames += [rig.decode(f) for f in node.on_frame(rig.sync(), 0.0)]
    emcy = [s for name, s in frames if name == "Emergency"]
    assert [e["ErrorCode"] for e in emcy] == [EMCY_COMMAND_TIMEOUT]
    fb = feedback(frames)
    assert fb[8]["Fault"] == 0 and fb[9]["Fault"] == 1  # the 10th cycle without a command
    assert fb[-1]["Enabled"] == 0 and fb[-1]["SetpointEcho"] == 0.0
    assert abs(node.plant.velocity_m_s) < 1e-3  # brought to rest
    still = feedback(rig.step(node, 0.5, enable=True))[0]
    assert still["Fault"] == 1 and still["Enabled"] == 0  # a fault needs Enable low to clear
    cleared = rig.step(node, 0.0, enable=False)
    assert ("Emergency", {"ErrorCode": EMCY_NO_ERROR, "ErrorRegister": 0, "FaultDetail": 0}) in (
        cleared
    )
    assert feedback(rig.step(node, 0.5, enable=True))[0]["Enabled"] == 1


def test_a_drive_that_boots_with_an_emergency_keeps_it_and_never_enables() -> None:
    """``boot_emergency_code``: the EMCY right after the boot-up heartbeat, the Fault flag
    from the first feedback on, and Enable low does not clear it (a hardware fault, where
    a command timeout's fault clears)."""
    node, rig = make_node(faults=Faults(boot_emergency_code=0x5000)), Rig()
    first = boot(node, rig)
    assert [name for name, _ in first[:2]] == ["Heartbeat", "Emergency"]
    assert first[1][1]["ErrorCode"] == 0x5000 and first[1][1]["ErrorRegister"] != 0
    assert all(name != "Emergency" for name, _ in first[2:])
    frames = first[2:]
    for _ in range(20):
        frames += rig.step(node, 0.0, enable=False)
    for _ in range(20):
        frames += rig.step(node, 0.5, enable=True)
    assert all(fb["Fault"] == 1 and fb["Enabled"] == 0 for fb in feedback(frames))
    assert not [s for name, s in frames if name == "Emergency"]  # no error reset, no other
    assert abs(node.plant.velocity_m_s) < 1e-9
    assert node.injected == {"boot_emergency": 1}


def test_bad_crc_stale_counter_wrong_dlc_and_foreign_frames_are_rejected() -> None:
    node, rig = make_node(node=Node(command_timeout_cycles=5)), Rig()
    boot(node, rig)
    rig.step(node, 0.3)
    good = rig.command(0.3, True)
    node.on_frame(good, 0.0)
    bad_crc = can.Message(
        arbitration_id=0x201, data=bytes([good.data[0] ^ 1]) + good.data[1:], is_extended_id=False
    )
    stale = rig.command(0.3, True, counter=rig.counter)
    short = can.Message(arbitration_id=0x201, data=good.data[:4], is_extended_id=False)
    foreign = [
        can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False),
        can.Message(arbitration_id=0x201, data=good.data, is_extended_id=True),
    ]
    accepted = node.status.accepted
    for frame in [bad_crc, stale, short, *foreign]:
        node.on_frame(frame, 0.0)
    assert node.status.accepted == accepted
    assert node.status.rejected == {"crc": 1, "counter": 1, "dlc": 1, "foreign": 2}
    # Rejected frames do not keep the drive alive.
    frames = []
    for _ in range(8):
        node.on_frame(bad_crc, 0.0)
        frames += [rig.decode(f) for f in node.on_frame(rig.sync(), 0.0)]
    assert any(name == "Emergency" for name, _ in frames)


def test_node_id_moves_the_node_scoped_ids() -> None:
    node, rig = make_node(node=Node(node_id=5)), Rig(node_id=5)
    ids = {f.arbitration_id for f in node.start()}
    assert ids == {0x705}
    for _ in range(BOOT_CYCLES + 1):
        out = node.on_frame(rig.command(0.0, False), 0.0) + node.on_frame(rig.sync(), 0.0)
        ids |= {f.arbitration_id for f in out}
    assert ids == {0x705, 0x185}
    assert node.status.accepted == 1  # only once the 0.2 s boot is over


def test_codec_rejects_what_the_dbc_does_not_allow() -> None:
    codec = Codec()
    with pytest.raises(Exception, match="VelocitySetpoint"):
        codec.encode("command", {"Enable": 1, "VelocitySetpoint": 4.0, "Cycle": 0})
    with pytest.raises(FrameError) as info:
        codec.decode(can.Message(arbitration_id=0x7FF, data=b""))
    assert info.value.reason == "foreign"
    with pytest.raises(ValueError, match="node id"):
        Codec(node_id=0)


@pytest.mark.parametrize("probability", [0.01, 0.05, 0.2])
def test_dropped_feedback_is_seeded(probability: float) -> None:
    def lost(seed: int) -> int:
        node, rig = make_node(faults=Faults(drop_probability=probability), seed=seed), Rig()
        boot(node, rig)
        return sum(1 for _ in range(1000) if not feedback(rig.step(node, 0.1)))

    n = lost(1)
    assert n == lost(1)
    assert abs(n - 1000 * probability) < 5 * np.sqrt(1000 * probability * (1 - probability)) + 1


def test_duplicates_delays_corrupt_crc_and_stale_counters() -> None:
    faults = Faults(
        duplicate_probability=0.1,
        delay_probability=0.1,
        delay_s=0.02,
        corrupt_crc_probability=0.1,
        stale_counter_probability=0.1,
    )
    node, rig = make_node(faults=faults), Rig()
    codec = Codec()  # a receiver with the profile's checks
    from plant_sim.protocol import CounterCheck

    check = CounterCheck()
    boot(node, rig)
    reasons: dict[str, int] = {}
    cycles_seen: list[int] = []
    for _ in range(1000):
        out = node.on_frame(rig.command(0.1, True), 0.0) + node.on_frame(rig.sync(), 0.0)
        rig.cycle += 1
        for frame in out:
            if frame.arbitration_id != 0x181:
                continue
            try:
                codec.decode(frame)
                cycles_seen.append(frame.data[7])  # the 8-bit cycle echo
                check.accept(frame.data[1] & 0x0F)
            except FrameError as exc:
                reasons[exc.reason] = reasons.get(exc.reason, 0) + 1
    injected = node.injected
    assert set(injected) == {"duplicate", "delay", "corrupt_crc", "stale_counter"}
    # A duplicate of a corrupted frame fails its CRC twice.
    assert (
        injected["corrupt_crc"] <= reasons["crc"] <= injected["corrupt_crc"] + injected["duplicate"]
    )
    assert reasons["counter"] >= injected["duplicate"]  # a duplicate repeats its counter
    assert any(0 < (a - b) % 256 < 128 for a, b in itertools.pairwise(cycles_seen))  # reordered


def test_stop_answering_and_reboot() -> None:
    node, rig = make_node(faults=Faults(stop_after_s=0.5)), Rig()
    boot(node, rig)
    answered = [bool(rig.step(node, 0.1)) for _ in range(100)]
    # 41 boot cycles + 59 more reach 0.5 s: silent from there on, heartbeat included.
    assert answered[:58] == [True] * 58 and not any(answered[58:])

    node, rig = make_node(faults=Faults(reboot_at_s=0.5)), Rig()
    boot(node, rig)
    frames = []
    for _ in range(100):
        frames += rig.step(node, 0.1)
    beats = [s["NmtState"] for name, s in frames if name == "Heartbeat"]
    assert 0 in beats  # boot-up heartbeat again
    assert feedback(frames)[-1]["Enabled"] == 0  # needs Enable low, then high, after a reboot
    assert node.status.reboots == 1


def test_an_axis_a_reboot_catches_moving_comes_to_rest_on_the_drives_own_clock() -> None:
    """A reboot mid-ramp, and then no SYNC (the rig stopped): the drive's physics ran only on
    SYNC, or on its own clock once it had lost one, and a reboot forgot the last. The
    carriage hung at 0.1 m/s for ever. Now it runs on unpowered (this plant: K = 1, wn = 10
    rad/s, zeta = 1, so at rest within a second), without the command timeout's EMCY of a
    drive that was commanded since its boot; and one at rest before any SYNC still waits
    as it is, its clock where it was."""
    node, rig = make_node(faults=Faults(reboot_at_s=0.5)), Rig()
    boot(node, rig)
    while not node.status.reboots:
        rig.step(node, 0.1)
    assert abs(node.plant.velocity_m_s) > 0.05
    out = []
    for k in range(1, 601):  # 3 s of the drive's own clock, no frame from the rig
        out += node.poll(k * CYCLE_S)
    assert abs(node.plant.velocity_m_s) < 1e-3
    assert not node.fault and not [f for f in out if f.arbitration_id == 0x81]
    idle = make_node()
    idle.start()
    for k in range(1, 601):
        idle.poll(k * CYCLE_S)
    assert idle.plant.time_s == 0.0


def test_over_the_virtual_bus() -> None:
    """The same exchange through python-can: the node served by ``serve`` in a thread."""
    channel = "test_node_virtual"
    cfg = LinearConfig(a=A, sensor=Sensor(), node=Node(boot_time_s=0.0))
    node = DriveNode(Plant.from_config(cfg))
    stop = threading.Event()
    with (
        can.Bus(interface="virtual", channel=channel) as drive_bus,
        can.Bus(interface="virtual", channel=channel) as rig_bus,
    ):
        server = threading.Thread(target=serve, args=(drive_bus, node), kwargs={"stop": stop})
        server.start()
        try:
            rig = Rig()
            first = rig_bus.recv(timeout=2.0)
            assert first is not None and rig.decode(first) == ("Heartbeat", {"NmtState": 0})
            velocities = []
            for k in range(300):
                rig_bus.send(rig.command(0.5, enable=k > 0))
                rig_bus.send(rig.sync())
                rig.cycle += 1
                while True:
                    frame = rig_bus.recv(timeout=2.0)
                    assert frame is not None, "no feedback within 2 s"
                    name, signals = rig.decode(frame)
                    if name == "DriveFeedback":
                        velocities.append(signals["MeasuredVelocity"])
                        break
        finally:
            stop.set()
            server.join(timeout=5)
    assert not server.is_alive()
    assert len(velocities) == 300
    assert velocities[-1] == pytest.approx(0.5, abs=2e-4)  # settled at K = 1


def test_the_feedback_is_the_last_frame_the_drive_sends_at_a_sync() -> None:
    """A lockstep master takes the feedback as the SYNC's answer and then what has arrived:
    a heartbeat due at the same SYNC, sent after the feedback, could come a moment late on
    a real bus and fall into the next cycle (over vcan the rig then armed a cycle later than
    on the virtual bus, and the record was shifted by a sample). So it goes out first."""
    node = make_node(Node(boot_time_s=0.0))
    rig = Rig()
    node.start()
    together = 0
    for k in range(200):
        node.on_frame(rig.command(0.0, enable=False), k * CYCLE_S)
        names = [rig.decode(f)[0] for f in node.on_frame(rig.sync(), k * CYCLE_S)]
        rig.cycle += 1
        if "DriveFeedback" in names:
            assert names[-1] == "DriveFeedback", names
            together += len(names) > 1
    assert together >= 5  # a heartbeat every 20 cycles: some fell on a SYNC


class StallingBus:
    """A bus whose drive process the host stops for a second while it waits: the wait ends
    empty, but a SYNC arrived in the meantime."""

    def __init__(self, clock: list[float], script: list[can.Message | None]) -> None:
        self.clock, self.script = clock, script

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if timeout and self.script and self.script[0] is None:
            self.script.pop(0)
            self.clock[0] += 1.0  # the stall, inside the wait
            return None
        self.clock[0] += 0.001
        return self.script.pop(0) if self.script else None

    def send(self, frame: can.Message) -> None:
        pass


def test_a_drive_process_that_was_not_running_is_not_a_lost_sync() -> None:
    """SYNC, then a wait that ends empty after a one-second stall of the drive's own process,
    with the next SYNC already there: the drive takes it, and does not run on its own
    clock as if the bus had fallen silent (sync_timeout_s 0.5 s): the plant has stepped once a
    SYNC, no more."""
    node = make_node(Node(boot_time_s=0.0))
    rig = Rig()
    clock = [0.0]
    bus = StallingBus(clock, [rig.sync(), None, rig.sync(), rig.sync()])
    serve(bus, node, clock=lambda: clock[0], duration_s=1.1)  # type: ignore[arg-type]
    assert node.status.cycles == 3
    assert node.plant.time_s == pytest.approx(3 * CYCLE_S)
    assert node.status.timeouts == 0


def test_a_plant_config_with_faults_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "p.toml"
    path.write_text(
        'kind = "linear"\na = [1.0, 0.1]\n[node]\nnode_id = 9\nmode = "free"\n'
        "[faults]\ndrop_probability = 0.5\nreboot_at_s = 3.0\n"
    )
    plant = Plant.from_toml(path)
    assert plant.config.node == Node(node_id=9, mode="free")
    assert dataclasses.asdict(plant.config.faults)["reboot_at_s"] == 3.0


def test_free_mode_runs_on_its_own_clock() -> None:
    node = make_node(node=Node(mode="free", boot_time_s=0.0))
    rig = Rig()
    frames = [rig.decode(f) for f in node.start(100.0)]
    for k in range(1, 103):
        frames += [rig.decode(f) for f in node.poll(100.0 + k * 0.001)]
    assert len(feedback(frames)) == 21  # cycles at 0, 5, ..., 100 ms


def test_the_drive_process_starts_without_scipy() -> None:
    """What ``python -m plant_sim`` imports to serve the default drive: scipy only for a
    small-signal model (linearize), not for running; each import is seconds of a drive
    process's start in an emulated VM."""
    import subprocess
    import sys

    probe = (
        "import sys, can; from plant_sim import Plant; from plant_sim.cli import main; "
        "from plant_sim.node import DriveNode; from ramprig_configs import path; "
        "node = DriveNode(Plant.from_toml(path('plant/flying_saw.toml'))); node.start(); "
        "[node.poll(k * 0.005) for k in range(100)]; "
        "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          cwd=Path(__file__).parents[1], timeout=120, check=True)  # fmt: skip
    assert done.stdout.strip() == "[]"
