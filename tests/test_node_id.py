"""A drive that never answers: the rig says what it heard instead.

On a bench the commonest slip is the drive at another node id than the config's (set by
its switches, or left at the maker's 127): the rig hears that node's heartbeat (CiA 301:
0x700 + its id, one byte of NMT state) and names it; on a bus where no node says anything
it says that instead. Either way the campaign stops after the first run: the next would
wait as long. The oracle for the frames is CiA 301's layout, written out here.
"""

from __future__ import annotations

import dataclasses

import can
import pytest
from conftest import bench

from plant_sim.canopen_node import CanopenDriveNode
from plant_sim.node import DriveNode
from plant_sim.protocol import Codec
from ramprig_configs.device import DriveConfig
from rig.app.campaign import run_campaign
from rig.app.offline import identify_path
from rig.core.codec import RigCodec
from rig.core.driver import Driver
from rig.core.profile import Profile
from rig.errors import RigError
from rig.io.settle import InlineCheck

ELSEWHERE = 5
"""The node id the simulated drive really has; the rig's config says 1."""


class _DbcElsewhere(DriveNode):
    def __init__(self, plant, codec=None, node=None) -> None:
        node = dataclasses.replace(plant.config.node, node_id=ELSEWHERE)
        super().__init__(plant, Codec(node_id=ELSEWHERE, contract=codec.contract), node)


class _CanopenElsewhere(CanopenDriveNode):
    def __init__(self, plant, device, node=None) -> None:
        super().__init__(plant, device, dataclasses.replace(plant.config.node, node_id=ELSEWHERE))


@pytest.mark.parametrize(
    ("drive", "node_class", "reason"),
    [
        (
            DriveConfig(),
            _DbcElsewhere,
            "no operational heartbeat from node 1 within 0.5 s; heard node 5 (Operational) "
            "instead: if that is the drive, set [campaign] node_id = 5 (or --node-id 5)",
        ),
        (
            DriveConfig(protocol="canopen"),
            _CanopenElsewhere,
            "CANopen configuration: node 1 sent no boot-up within 0.5 s of the NMT reset; "
            "heard node 5 (boot-up) instead: if that is the drive, set [campaign] node_id = 5 "
            "(or --node-id 5)",
        ),
    ],
    ids=["dbc", "canopen"],
)
def test_a_drive_at_another_node_id_is_named_and_the_campaign_stops(
    drive: DriveConfig, node_class: type, reason: str, tmp_path, monkeypatch
) -> None:
    monkeypatch.setattr(f"rig.app.embedded.{node_class.__mro__[1].__name__}", node_class)
    cfg = bench(drive=drive, line_speeds_m_min=(15.0, 30.0, 60.0), boot_timeout_s=0.5)
    result = run_campaign(cfg, tmp_path / "out", progress=None)
    (run,) = result.runs  # the next runs would wait as long: not tried
    assert run.outcome.status in ("failed", "aborted")
    assert reason in run.outcome.reason
    assert result.halted is not None and reason.removeprefix("CANopen configuration: ") in (
        result.halted
    )
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        heard = {f.arbitration_id for f in reader if f.is_rx}
    assert 0x700 + ELSEWHERE in heard and 0x701 not in heard
    # The bare log read again offline says whose heartbeats it holds (the run folder says
    # the run's own cause, above).
    with pytest.raises(RigError, match=(
        f"no ramp run of node 1 in it .*; the heartbeats in it are of node {ELSEWHERE}, not "
        r"node 1 \(--node-id\)$"
    )):  # fmt: skip
        identify_path(run.folder / "frames.blf", cfg.campaign, drive=cfg.drive)


def test_a_bus_where_nothing_answers_says_so() -> None:
    """No frame from any node within the boot timeout: not a wrong id, no drive at all (or
    a bus at another bitrate, where a controller hears no frame it can read)."""
    profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, cycle_s=0.005)
    driver = Driver(profile, RigCodec(), settle=InlineCheck(lambda record: True),
                    boot_timeout_s=0.1)  # fmt: skip
    while not driver.done:
        driver.tick()
    assert driver.outcome is not None and driver.outcome.reason == (
        "no operational heartbeat from node 1 within 0.1 s; not a frame from any node on the "
        "bus: is the drive powered and connected, at the bus's bitrate?"
    )
    assert driver.never_up == driver.outcome.reason


def test_a_bus_of_error_frames_only_points_at_the_bitrate() -> None:
    """What a controller at another bitrate than the drive's reports: error frames, and
    nothing it can read."""
    profile = Profile(setpoint_m_s=0.5, ramp_time_s=0.35, cycle_s=0.005)
    driver = Driver(profile, RigCodec(), settle=InlineCheck(lambda record: True),
                    boot_timeout_s=0.1)  # fmt: skip
    while not driver.done:
        driver.tick()
        driver.on_frame(can.Message(is_error_frame=True, arbitration_id=0x20000004, dlc=8))
    assert driver.outcome is not None and driver.outcome.reason.endswith(
        "; only error frames on the bus (20): is the bus at the drive's bitrate?"  # 0.1 s of 5 ms
    )


def test_other_nodes_frames_that_are_no_heartbeat_are_not_taken_for_one() -> None:
    """CiA 301's layout only: one byte at 0x701-0x77F, standard id, not our own node."""
    codec = RigCodec()

    def heard(can_id: int, data: bytes, extended: bool = False):
        return codec.heard_node(
            can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)
        )

    assert heard(0x705, b"\x05") == (5, 5)
    assert heard(0x77F, b"\x7f") == (127, 127)
    assert heard(0x70A, b"\x85") == (10, 5)  # bit 7: node guarding's toggle, not the state
    assert heard(0x701, b"\x05") is None  # our own node's: not another's
    assert heard(0x705, b"\x05\x00") is None  # two bytes: no heartbeat
    assert heard(0x705, b"\x05", extended=True) is None
    assert heard(0x700, b"\x05") is None and heard(0x780, b"\x05") is None  # no node 0 or 128


def test_without_a_reset_the_first_sdo_read_finds_the_node_silent(tmp_path, monkeypatch) -> None:
    """A CANopen rig that does not reset the drive learns of a wrong id from its first SDO
    read (the device type, 0x1000), unanswered: the same hint."""
    monkeypatch.setattr("rig.app.embedded.CanopenDriveNode", _CanopenElsewhere)
    cfg = bench(drive=DriveConfig(protocol="canopen", sdo_timeout_s=0.05), reset_drive=False,
                line_speeds_m_min=(15.0, 30.0))  # fmt: skip
    result = run_campaign(cfg, tmp_path / "out", progress=None)
    (run,) = result.runs
    assert run.outcome.reason.startswith(
        "the run could not start: CANopen configuration: node 1: device type (0x1000): no SDO "
        "answer ("
    ), run.outcome.reason
    assert run.outcome.reason.endswith(
        "; heard node 5 (boot-up) instead: if that is the drive, set [campaign] node_id = 5 "
        "(or --node-id 5)"
    )
