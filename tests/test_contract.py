"""The contract file is the only place a frame's layout lives: change the DBC and both
codecs follow, with no number of theirs to change."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import cantools
import pytest
from conftest import bench
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim.protocol import Codec
from ramprig_configs import path
from ramprig_configs.contract import Contract, ContractError, DbcNames
from ramprig_configs.device import DriveConfig
from rig.app.campaign import run_campaign
from rig.app.config import CampaignConfig
from rig.app.offline import identify_path
from rig.core.codec import Feedback, RigCodec


def contract_with(tmp_path: Path, old: str, new: str) -> Contract:
    text = path("drive.dbc").read_text()
    assert old in text
    dbc = tmp_path / "drive.dbc"
    dbc.write_text(text.replace(old, new))
    return Contract.load(dbc)


def test_the_bundled_contract_is_the_repository_file() -> None:
    assert path("drive.dbc") == Path(__file__).parents[1] / "configs" / "drive.dbc"


def test_a_coarser_setpoint_in_the_dbc_is_what_the_rig_sends(tmp_path: Path) -> None:
    coarse = contract_with(
        tmp_path,
        "SG_ VelocitySetpoint : 16|16@1- (0.0001,0) [-3.2768|3.2767]",
        "SG_ VelocitySetpoint : 16|16@1- (0.0005,0) [-16.384|16.3835]",
    )
    rig = RigCodec(node_id=3, contract=coarse)
    assert rig.setpoint_resolution_m_s == 0.0005
    assert rig.quantise(0.12345) == pytest.approx(0.1235)
    drive = Codec(node_id=3, contract=coarse)
    role, signals = drive.decode(rig.command(0.12345, True, cycle=7))
    assert role == "command" and signals["VelocitySetpoint"] == pytest.approx(0.1235)
    assert signals["Cycle"] == 7


def test_a_wider_cycle_echo_in_the_dbc_widens_the_rigs_window(tmp_path: Path) -> None:
    # The feedback's Cycle echo as a 16-bit field at the same place (the CRC sits first).
    wide = contract_with(
        tmp_path,
        ' SG_ SetpointEcho : 40|16@1- (0.0001,0) [-3.2768|3.2767] "m/s" Rig\n'
        ' SG_ Cycle : 56|8@1+ (1,0) [0|255] "" Rig',
        ' SG_ Cycle : 40|16@1+ (1,0) [0|65535] "" Rig\n'
        ' SG_ SetpointEcho : 56|8@1- (0.1,0) [-12.8|12.7] "m/s" Rig',
    )
    rig = RigCodec(contract=wide)
    assert rig.feedback_cycle_modulo == 65536
    drive = Codec(contract=wide)
    frame = drive.encode(
        "feedback",
        {"Enabled": 1, "Saturated": 0, "Fault": 0, "CommandValid": 1,
         "MeasuredVelocity": 0.25, "SetpointEcho": 0.3, "Cycle": 1000},
    )  # fmt: skip
    event = rig.decode(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                   is_extended_id=False))  # fmt: skip
    assert isinstance(event, Feedback) and event.cycle == 1000


def test_a_dbc_without_the_drives_messages_is_named(tmp_path: Path) -> None:
    dbc = tmp_path / "other.dbc"
    dbc.write_text(
        'VERSION ""\n\nBU_: A\n\nBO_ 16 Other: 1 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" A\n'
    )
    with pytest.raises(ContractError, match="not the drive's DBC: no message 'NMT'"):
        Contract.load(dbc)


OTHER_DBC = Path(__file__).parent / "data" / "other_drive.dbc"
OTHER_NAMES = DbcNames(
    command="SpeedCmd", feedback="SpeedFb", heartbeat="Alive", emergency="Emcy",
    nmt="NmtCtl", sync="Sync", setpoint="SpeedRef", enable="DriveOn",
    actual_velocity="SpeedAct", status="Ready", fault="Trip",
)  # fmt: skip


def test_a_users_dbc_names_its_signals_in_the_bench_config(tmp_path: Path) -> None:
    """Other names, ids, byte order and scaling; no counter, CRC, cycle echo or saturation
    flag: a campaign runs on it, and the frames on the bus are that DBC's (read back with
    cantools from the file alone)."""
    drive = DriveConfig(dbc=str(OTHER_DBC), dbc_names=OTHER_NAMES)
    own = run_campaign(bench(drive=drive, line_speeds_m_min=(30.0,)), tmp_path / "own",
                       progress=None)  # fmt: skip
    ours = run_campaign(bench(line_speeds_m_min=(30.0,)), tmp_path / "ours", progress=None)
    (a,), (b,) = own.runs, ours.runs
    assert a.outcome.status == "ok"
    interval = 1.96 * (a.ident.uncertainty.wn_std_rad_s + b.ident.uncertainty.wn_std_rad_s)
    assert abs(a.ident.model.wn_rad_s - b.ident.model.wn_rad_s) < interval
    assert a.ident.t_eq_s == pytest.approx(b.ident.t_eq_s, rel=0.01)
    db = cantools.database.load_file(str(OTHER_DBC))
    cmd = db.get_message_by_name("SpeedCmd")
    with can.LogReader(str(a.folder / "frames.blf")) as reader:
        frames = [f for f in reader if f.arbitration_id == cmd.frame_id]
    peak = max(cmd.decode(bytes(f.data))["SpeedRef"] for f in frames)
    assert peak == pytest.approx(0.5)  # 30 m/min
    assert frames[0].data.hex()[:2] in ("00", "03")  # DriveOn low, Mode at its initial value
    result, _, _ = identify_path(a.folder, CampaignConfig())  # the run's own [drive]
    assert result.model.a == a.ident.model.a


def test_a_signal_the_users_dbc_lacks_is_named(tmp_path: Path) -> None:
    names = dataclasses.replace(OTHER_NAMES, fault="Tripped")
    with pytest.raises(ContractError, match=r"SpeedFb \(feedback\) has no signal 'Tripped'"):
        Contract.for_drive(OTHER_DBC, names)


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=2, max_size=64), data_id=st.integers(0, 255))
def test_the_table_crc_is_cantools_profile2_crc(payload: bytes, data_id: int) -> None:
    """The frames' CRC byte as cantools (through crccheck) computes and checks it."""
    from cantools.autosar import end_to_end as cantools_e2e

    from ramprig_configs import e2e

    assert e2e.profile2_crc(payload, data_id) == cantools_e2e.compute_profile2_crc(payload, data_id)
    protected = e2e.apply_profile2_crc(payload, data_id)
    assert protected == bytes(cantools_e2e.apply_profile2_crc(payload, data_id))
    assert e2e.check_profile2_crc(protected, data_id)
    assert cantools_e2e.check_profile2_crc(protected, data_id)
    flipped = bytes((protected[0] ^ 0x01,)) + protected[1:]
    assert not e2e.check_profile2_crc(flipped, data_id)


def test_crc8_autosar_check_value() -> None:
    """The catalogue's check value of CRC-8/AUTOSAR: "123456789" -> 0xDF."""
    from ramprig_configs import e2e

    assert e2e.crc8_autosar(b"123456789") == 0xDF
