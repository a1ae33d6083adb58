"""A cycle whose frames do not fit the bus's bitrate is refused before any frame.

The oracle: the worst-case lengths of classic CAN frames in Davis, Burns, Bril and Lukkien
(Real-Time Systems 35, 2007): 135 bits for 8 data bytes with an 11-bit identifier, 160 with
a 29-bit one, 55 and 80 for none (bit stuffing and the interframe space included).
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import pytest
from conftest import bench

from ramprig_configs.canbus import CanLink, can_link, socketcan_link
from ramprig_configs.device import DriveConfig
from ramprig_configs.tomlconfig import ConfigError
from rig.app.buscheck import BusCheck, check_bus
from rig.app.campaign import run_campaign
from rig.app.config import BenchConfig
from rig.app.drivelink import DriveLink
from rig.cli import main
from rig.core.busload import cycle_load, frame_bits
from rig.errors import RunRefusedError


def test_worst_case_frame_lengths_are_the_published_ones() -> None:
    assert [frame_bits(n) for n in (0, 1, 8)] == [55, 65, 135]
    assert [frame_bits(n, extended=True) for n in (0, 8)] == [80, 160]
    with pytest.raises(ValueError, match="0 to 8 data bytes, not 9"):
        frame_bits(9)


def _on_a_bus(bitrate: int, cycle_s: float, drive: DriveConfig | None = None):
    cfg = bench(drive=drive, clock="realtime", cycle_s=cycle_s, line_speeds_m_min=(30.0,))
    return dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, bitrate=bitrate))


@pytest.mark.parametrize(
    ("drive", "bits"),
    [
        # SYNC (0 bytes), command and feedback (8 each), a 1-byte heartbeat every 100 ms
        (DriveConfig(), 55 + 135 + 135 + 65 * 0.05),
        # SYNC, the RPDO (control word, set-point: 4 bytes), the TPDO (status, velocity: 6)
        (DriveConfig(protocol="canopen"), 55 + 95 + 115 + 65 * 0.05),
    ],
    ids=["dbc", "canopen"],
)
def test_a_cycles_share_of_the_bus(drive: DriveConfig, bits: float) -> None:
    cfg = _on_a_bus(125_000, 0.005, drive)
    load = check_bus(cfg, DriveLink.load(cfg).codec()).load
    assert load is not None
    assert load.bits_per_cycle == pytest.approx(bits)
    assert load.share == pytest.approx(bits / 625)  # 625 bits a 5 ms cycle at 125 kbit/s
    lockstep = dataclasses.replace(cfg, campaign=dataclasses.replace(cfg.campaign,
                                                                     clock="lockstep"))  # fmt: skip
    assert check_bus(lockstep, DriveLink.load(lockstep).codec()).load is None  # it waits


def test_a_cycle_the_bus_cannot_carry_is_refused_before_any_frame(tmp_path: Path) -> None:
    cfg = _on_a_bus(125_000, 0.002)
    with pytest.raises(ConfigError) as refused:
        run_campaign(cfg, tmp_path / "out", progress=None)
    assert str(refused.value) == (
        "campaign.cycle_s: at 125 kbit/s a 2 ms cycle's frames take 131 % of the bus (worst "
        "case, bit stuffing included): they need 2.6 ms of each cycle; lengthen the cycle or "
        "raise the bus's bitrate"
    )
    assert not (tmp_path / "out").exists()
    assert cycle_load((0, 8, 8), 0.002, 250_000).share < 1.0  # twice the bitrate: it fits


def test_the_cli_says_it_in_one_line(tmp_path: Path, capsys) -> None:
    config = Path(__file__).parent.parent / "configs" / "bench.toml"
    text = config.read_text().replace("# bitrate = 500000", "bitrate = 125000")
    text = text.replace('clock = "lockstep"', 'clock = "realtime"')
    text = text.replace("cycle_s = 0.005", "cycle_s = 0.001")
    text = text.replace('path = "plant/flying_saw.toml"', f'path = "{config.parent}/plant/'
                        'flying_saw.toml"')  # fmt: skip
    (tmp_path / "bench.toml").write_text(text)
    assert main(["campaign", str(tmp_path / "bench.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a 1 ms cycle's frames take 261 % of the bus" in err[0], err


def test_a_campaign_on_a_bus_says_its_share_first(tmp_path: Path) -> None:
    shown = io.StringIO()
    run_campaign(_on_a_bus(500_000, 0.005), tmp_path / "out", progress=shown)
    assert shown.getvalue().splitlines()[0] == (
        "bus: at 500 kbit/s a 5 ms cycle's frames take 13 % of the bus (worst case, bit "
        "stuffing included)"
    )


def test_a_socketcan_interfaces_bitrate_and_state_are_the_kernels() -> None:
    """python-can's SocketCAN bus takes no bitrate: the interface has it (``ip link set can0
    type can bitrate 500000``), and its controller's error state, and iproute2 says both; a
    link that is no CAN controller (lo here, a vcan) has none, nor has a missing one."""
    bittiming = {"bitrate": 500000, "sample_point": "0.875", "tq": 125, "sjw": 1}
    data = {"ctrlmode": ["ONE-SHOT"], "state": "ERROR-ACTIVE", "restart_ms": 100,
            "bittiming": bittiming}  # fmt: skip
    can0 = [{"ifname": "can0", "linkinfo": {"info_kind": "can", "info_data": data}}]
    assert can_link(can0) == CanLink(500_000, "ERROR-ACTIVE")
    vcan = [{"ifname": "vcan0", "link_type": "can", "linkinfo": {"info_kind": "vcan"}}]
    assert can_link(vcan) is None and can_link([]) is None
    assert socketcan_link({"interface": "socketcan", "channel": "lo"}) is None  # the real ip
    assert socketcan_link({"interface": "socketcan", "channel": "nosuchcan7"}) is None
    assert socketcan_link({"interface": "virtual", "channel": "x"}) is None


def _socketcan(state: str, monkeypatch) -> BenchConfig:
    """A realtime bench on can0, whose ``ip`` says ``state`` at 500 kbit/s."""
    link = CanLink(500_000, state)
    monkeypatch.setattr("rig.app.buscheck.socketcan_link", lambda kwargs: link)
    cfg = bench(clock="realtime", line_speeds_m_min=(30.0,))
    return dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, interface="socketcan",
                                                            channel="can0"))  # fmt: skip


def test_a_controller_gone_bus_off_is_refused_before_any_frame(monkeypatch) -> None:
    cfg = _socketcan("BUS-OFF", monkeypatch)
    with pytest.raises(RunRefusedError, match=r"^can0 is bus-off: .* \(ip link set can0 type "
                       r"can restart\)$"):  # fmt: skip
        check_bus(cfg, DriveLink.load(cfg).codec())


def test_a_controller_that_has_seen_errors_is_said_and_its_load_taken_from_the_kernel(
    monkeypatch,
) -> None:
    cfg = _socketcan("ERROR-PASSIVE", monkeypatch)
    check = check_bus(cfg, DriveLink.load(cfg).codec())
    assert check.lines() == [
        "bus: at 500 kbit/s a 5 ms cycle's frames take 13 % of the bus (worst case, bit "
        "stuffing included)",
        "bus: can0 is ERROR-PASSIVE before the rig's first frame: the bus has seen errors "
        "already (wiring, termination, a node at another bitrate)",
    ]
    fine = _socketcan("ERROR-ACTIVE", monkeypatch)
    assert len(check_bus(fine, DriveLink.load(fine).codec()).lines()) == 1
    assert BusCheck(None, None, None).lines() == []
