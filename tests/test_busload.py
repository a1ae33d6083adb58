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

from ramprig_configs.canbus import bitrate_of, link_bitrate
from ramprig_configs.device import DriveConfig
from ramprig_configs.tomlconfig import ConfigError
from rig.app.campaign import bus_load, run_campaign
from rig.app.drivelink import DriveLink
from rig.cli import main
from rig.core.busload import cycle_load, frame_bits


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
    load = bus_load(cfg, DriveLink.load(cfg).codec())
    assert load is not None
    assert load.bits_per_cycle == pytest.approx(bits)
    assert load.share == pytest.approx(bits / 625)  # 625 bits a 5 ms cycle at 125 kbit/s
    lockstep = dataclasses.replace(cfg, campaign=dataclasses.replace(cfg.campaign,
                                                                     clock="lockstep"))  # fmt: skip
    assert bus_load(lockstep, DriveLink.load(lockstep).codec()) is None  # it waits for each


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


def test_a_socketcan_interfaces_bitrate_is_the_kernels() -> None:
    """python-can's SocketCAN bus takes no bitrate: the interface has it (``ip link set can0
    type can bitrate 500000``) and iproute2 says it; a link that is no CAN controller (lo
    here, a vcan) has none, and an interface that does not exist gives none either."""
    bittiming = {"bitrate": 500000, "sample_point": "0.875", "tq": 125, "sjw": 1}
    data = {"ctrlmode": ["ONE-SHOT"], "state": "ERROR-ACTIVE", "bittiming": bittiming}
    can0 = [{"ifname": "can0", "linkinfo": {"info_kind": "can", "info_data": data}}]
    assert link_bitrate(can0) == 500_000
    vcan = [{"ifname": "vcan0", "link_type": "can", "linkinfo": {"info_kind": "vcan"}}]
    assert link_bitrate(vcan) is None and link_bitrate([]) is None
    assert bitrate_of({"interface": "socketcan", "channel": "lo"}) is None  # the real ip
    assert bitrate_of({"interface": "socketcan", "channel": "nosuchcan7"}) is None
    assert bitrate_of({"interface": "pcan", "bitrate": 250_000}) == 250_000
    assert bitrate_of({"interface": "virtual"}) is None
