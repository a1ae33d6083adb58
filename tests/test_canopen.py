"""The drive as a CANopen device and the rig as its master, against outside parties.

The oracles: CiA 301's frames written out byte by byte (an SDO upload answer, the boot-up),
a master that uses only the ``canopen`` package and the EDS, and the DBC campaign of the
same simulated drive: the physics are the protocol's business no more than the models are.
"""

from __future__ import annotations

import contextlib
import dataclasses
import html
import importlib.util
import io
import json
import struct
import threading
from pathlib import Path
from typing import ClassVar

import can
import canopen
import pytest
from conftest import DATA, bench

from plant_sim import Plant
from plant_sim.canopen_node import CanopenDriveNode
from plant_sim.runner import serve
from ramprig_configs.device import Device, DeviceError, DeviceObjects, DriveConfig
from rig.app.campaign import run_campaign
from rig.app.offline import identify_path
from rig.app.report import device_line
from rig.cli import main

ROOT = Path(__file__).parent.parent
_spec = importlib.util.spec_from_file_location("canopen_master", DATA / "canopen_master.py")
canopen_master = importlib.util.module_from_spec(_spec)  # a script of the tests' own, no ramprig
_spec.loader.exec_module(canopen_master)

EDS = ROOT / "configs" / "drive.eds"
ALT_EDS = ROOT / "configs" / "drive_alt.eds"
PLANT = ROOT / "configs" / "plant" / "flying_saw.toml"
CANOPEN = DriveConfig(protocol="canopen")
ALT = DriveConfig(
    protocol="canopen",
    eds=str(ALT_EDS),
    objects=DeviceObjects(setpoint_m_s=1e-6, actual_velocity_m_s=1e-5),
)


def frame(can_id: int, data: list[int] | bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)


def drive_node(eds: DriveConfig = CANOPEN, mode: str = "sync") -> CanopenDriveNode:
    from ramprig_configs.device import device_for

    plant = Plant.from_toml(PLANT)
    node = dataclasses.replace(plant.config.node, mode=mode)
    return CanopenDriveNode(Plant.from_config(dataclasses.replace(plant.config, node=node)),
                            device_for(eds, ROOT / "configs"))  # fmt: skip


@pytest.mark.parametrize("path", [EDS, ALT_EDS], ids=["drive.eds", "drive_alt.eds"])
def test_the_eds_files_are_cia408_devices_for_the_canopen_package(path: Path) -> None:
    od = canopen.import_od(str(path), 5)
    assert od[0x1000].default & 0xFFFF == 408  # CiA 408: fluid power technology
    assert od[0x1014].default == 0x80 + 5  # $NODEID resolved
    assert od[0x1017].default == 100
    assert od[0x1018][1].default == 0x0A17
    assert od[0x6040].pdo_mappable and od[0x6301].pdo_mappable


def test_sdo_upload_of_the_vendor_id_gets_the_cia301_answer() -> None:
    node = drive_node()
    node.start()
    # Initiate upload of 0x1018 sub 1; answer: expedited, size indicated, 4 bytes (0x43),
    # the index and sub-index echoed, the vendor id 0x00000A17 little-endian.
    out = node.on_frame(frame(0x601, [0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]), 0.0)
    assert [(f.arbitration_id, bytes(f.data)) for f in out] == [
        (0x581, bytes([0x43, 0x18, 0x10, 0x01, 0x17, 0x0A, 0x00, 0x00]))
    ]


def test_a_segmented_upload_and_a_refused_write() -> None:
    node = drive_node()
    node.start()
    first = node.on_frame(frame(0x601, [0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0]), 0.0)
    assert bytes(first[0].data) == bytes([0x41, 0x08, 0x10, 0x00, 24, 0, 0, 0])  # 24 bytes follow
    text, toggle = b"", 0
    while True:
        (seg,) = node.on_frame(frame(0x601, [0x60 | toggle << 4, 0, 0, 0, 0, 0, 0, 0]), 0.0)
        data = bytes(seg.data)
        assert data[0] >> 4 & 1 == toggle
        unused = (data[0] >> 1) & 0x7
        text += data[1 : 8 - unused]
        toggle ^= 1
        if data[0] & 1:
            break
    assert text == b"ramprig flying-saw drive"
    # A read-only object: abort 0x06010002, "attempt to write a read only object".
    (abort,) = node.on_frame(frame(0x601, [0x23, 0x00, 0x10, 0x00, 1, 0, 0, 0]), 0.0)
    assert bytes(abort.data) == bytes([0x80, 0x00, 0x10, 0x00, 0x02, 0x00, 0x01, 0x06])


def test_nmt_reset_gives_a_boot_up_and_start_the_pdos() -> None:
    node = drive_node()
    assert [(f.arbitration_id, bytes(f.data)) for f in node.start()] == [(0x701, b"\x00")]
    assert node.on_frame(frame(0x080, []), 0.0) == []  # pre-operational: no PDO
    out = node.on_frame(frame(0x000, [0x81, 0x01]), 0.0)  # reset node, addressed to node 1
    assert [(f.arbitration_id, bytes(f.data)) for f in out] == [(0x701, b"\x00")]
    assert node.on_frame(frame(0x000, [0x81, 0x02]), 0.0) == []  # node 2's business
    node.on_frame(frame(0x000, [0x01, 0x00]), 0.0)  # start all nodes
    (tpdo,) = node.on_frame(frame(0x080, []), 0.0)
    status, velocity = struct.unpack("<Hi", bytes(tpdo.data))
    assert tpdo.arbitration_id == 0x181 and status == 0x0009  # disabled, ready
    assert abs(velocity) < 2000  # um/s: at rest, sensor noise


def test_a_master_with_only_the_canopen_package_drives_the_simulated_drive() -> None:
    """The EDS and canopen, nothing of this project on the master's side."""
    channel = "canopen_master_only"
    stop = threading.Event()
    with can.Bus(interface="virtual", channel=channel) as drive_bus:
        thread = threading.Thread(
            target=serve, args=(drive_bus, drive_node()), kwargs={"stop": stop}
        )
        thread.start()
        try:
            out = canopen_master.drive(str(EDS), "virtual", channel)
        finally:
            stop.set()
            thread.join(5)
    assert out["name"] == "ramprig flying-saw drive" and out["vendor"] == 0x0A17
    assert out["product"] == 0x408
    assert out["status"] & 0x000F == 0x000F  # active and ready
    velocities = out["velocities"]
    assert 0.08 < velocities[-1] < 0.105  # 0.55 s into a step to 0.1 m/s
    assert max(abs(v) for v in velocities[:3]) < 0.003


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("canopen")
    speeds = {"line_speeds_m_min": (15.0, 60.0)}
    return {
        name: run_campaign(bench(drive=drive, **speeds), out / name, progress=None)
        for name, drive in (("dbc", None), ("canopen", CANOPEN), ("alt", ALT))
    }


def test_campaigns_on_both_protocols_give_the_same_models(campaigns) -> None:
    for a, b in zip(campaigns["dbc"].runs, campaigns["canopen"].runs, strict=True):
        assert a.outcome.status == b.outcome.status == "ok"
        ma, mb = a.ident.model, b.ident.model
        # The same drive; only the noise realisation differs (the boot takes other cycles).
        both = 1.96 * (a.ident.uncertainty.wn_std_rad_s + b.ident.uncertainty.wn_std_rad_s)
        assert abs(ma.wn_rad_s - mb.wn_rad_s) < both
        assert ma.zeta == pytest.approx(mb.zeta, abs=0.01)
        assert a.ident.t_eq_s == pytest.approx(b.ident.t_eq_s, rel=0.01)
    # And the drive the CANopen campaign measured is the physical one: at 60 m/min the
    # design pair of the paper's eq. (41), wn 12.55 rad/s and zeta 0.70, from the plant TOML.
    fast = campaigns["canopen"].runs[1].ident
    assert abs(fast.model.wn_rad_s - 12.55) < max(3 * 1.96 * fast.uncertainty.wn_std_rad_s,
                                                   0.03 * 12.55)  # fmt: skip
    assert fast.model.zeta == pytest.approx(0.70, abs=0.03)


def test_a_differently_mapped_drive_is_no_code_just_its_eds_and_mapping(campaigns) -> None:
    for a, b in zip(campaigns["canopen"].runs, campaigns["alt"].runs, strict=True):
        assert b.outcome.status == "ok"
        # The same cycles, the same noise: only the frames' scaling differs.
        assert b.ident.model.wn_rad_s == pytest.approx(a.ident.model.wn_rad_s, rel=2e-3)
        assert b.ident.t_eq_s == pytest.approx(a.ident.t_eq_s, rel=1e-3)
    doc = json.loads((campaigns["alt"].runs[0].folder / "result.json").read_text())
    pdo = doc["device"]["pdo"]
    assert pdo["rpdo"]["cob_id"] == 0x301 and pdo["tpdo"]["cob_id"] == 0x281
    assert [m["index"] for m in pdo["tpdo"]["map"]] == ["0x6301", "0x6041"]
    assert doc["device"]["objects"]["0x1008"]["value"] == "ramprig AX-4 pump axis"


def test_each_run_keeps_what_the_master_read_by_sdo(campaigns) -> None:
    run = campaigns["canopen"].runs[0]
    doc = json.loads((run.folder / "result.json").read_text())
    objects = doc["device"]["objects"]
    assert objects["0x1000"]["value"] == 0x198
    assert objects["0x1018.1"]["value"] == 0x0A17 and objects["0x1018.2"]["value"] == 0x408
    assert objects["0x1017"]["value"] == 100  # written by the rig, read back
    assert objects["0x2003"]["value"] == 2000  # the simulated sensor's delay, us
    assert doc["config"]["drive"]["protocol"] == "canopen"
    assert doc["device"]["pdo"]["tpdo"]["cob_id"] == 0x181


def test_a_canopen_run_reidentifies_offline_as_it_did_online(campaigns, capsys) -> None:
    for run in campaigns["alt"].runs:
        result, _, _ = identify_path(run.folder, bench().campaign)
        assert result.model.a == run.ident.model.a
    run = campaigns["canopen"].runs[1]
    log = run.folder / "frames.blf"
    assert main(["identify", str(log), "--json"]) == 2  # read as DBC: says what to give
    err = capsys.readouterr().err
    assert "no ramp run" in err and err.endswith(
        "frames on the command's id 0x201 do not decode with the DBC: a CANopen drive's log? "
        "give --eds (and --config with its PDO mapping)\n"
    )
    assert main(["identify", str(log), "--eds", str(EDS), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["a"] == list(run.ident.model.a)
    dbc_log = campaigns["dbc"].runs[1].folder / "frames.blf"
    assert main(["identify", str(dbc_log), "--eds", str(EDS)]) == 2  # the reverse
    assert capsys.readouterr().err.endswith(
        "do not decode with the EDS's PDO mapping: another mapping (--config), or a drive on "
        "ramprig's DBC (without --eds)?\n"
    )


def test_a_logger_that_wrote_two_senders_frames_out_of_order_reads_in_bus_order(
    campaigns, tmp_path: Path
) -> None:
    """A candump log where the rig's next RPDO was written before the TPDO answering the
    last (another socket's view on a multi-CPU machine), with their kernel timestamps in
    bus order: the same record and model as the run's own log. PDOs carry no cycle: file
    order alone would count a TPDO for the wrong command."""
    run = campaigns["canopen"].runs[0]
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        frames = list(reader)
    rpdo, tpdo = 0x201, 0x181
    swapped = 0
    for i in range(len(frames) - 1):
        a, b = frames[i], frames[i + 1]
        if a.arbitration_id == tpdo and b.arbitration_id == rpdo and i % 7 == 0:
            frames[i], frames[i + 1] = b, a  # file order swapped; timestamps as they were
            swapped += 1
    assert swapped > 20
    log = tmp_path / "candump.log"
    with can.CanutilsLogWriter(str(log), channel="vcan0") as writer:
        for frame in frames:
            writer.on_message_received(frame)
    result, rec, _ = identify_path(log, bench().campaign, drive=CANOPEN)
    assert list(rec.record.y) == list(run.record.y)
    assert result.model.a == run.ident.model.a


def test_lockstep_canopen_is_deterministic(campaigns, tmp_path: Path) -> None:
    again = run_campaign(bench(drive=CANOPEN, line_speeds_m_min=(15.0,)), tmp_path, progress=None)
    assert again.runs[0].ident.model.a == campaigns["canopen"].runs[0].ident.model.a


def test_a_mapping_the_eds_cannot_serve_is_one_line(tmp_path: Path, capsys) -> None:
    config = tmp_path / "bench.toml"
    config.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "bad_mapping"\n'
        f'[plant]\npath = "{PLANT}"\n'
        f'[drive]\nprotocol = "canopen"\neds = "{EDS}"\n'
        "[drive.objects]\nsetpoint = 0x6042\n"  # device mode: not PDO-mappable
    )
    assert main(["campaign", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot be mapped to a PDO" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(DeviceError, match="no such file"):
        from ramprig_configs.device import device_for

        device_for(DriveConfig(protocol="canopen", eds="missing.eds"), tmp_path)


def test_a_canopen_campaign_resumes_as_it_ran(campaigns, tmp_path: Path) -> None:
    """The snapshot keeps [drive]: a resume from another folder finds the EDS and runs the
    unfinished speed on CANopen again, to the same model (lockstep is deterministic)."""
    import shutil

    from rig.app.campaign import resume_campaign

    folder = tmp_path / "copy"
    shutil.copytree(campaigns["alt"].folder, folder)
    second = campaigns["alt"].runs[1]
    (folder / second.folder.name / "result.json").unlink()
    again = resume_campaign(folder, progress=None)
    assert [r.outcome.status for r in again.runs] == ["ok", "ok"]
    assert again.runs[1].ident.model.a == second.ident.model.a
    doc = json.loads((folder / second.folder.name / "result.json").read_text())
    assert doc["device"]["pdo"]["tpdo"]["cob_id"] == 0x281


def _eds_with_tpdo_type(tmp_path: Path, kind: int) -> Path:
    text = EDS.read_text()
    entry = "[1800sub2]\nParameterName=Transmission type\nObjectType=0x7\nDataType=0x0005\n"
    entry += "AccessType=rw\nDefaultValue=1\n"
    assert entry in text
    eds = tmp_path / f"tpdo_type_{kind}.eds"
    eds.write_text(text.replace(entry, entry.replace("DefaultValue=1", f"DefaultValue={kind}")))
    return eds


@pytest.mark.parametrize(
    ("kind", "what"),
    [
        (255, "event-driven"),
        (2, "sent once every 2 SYNCs"),
        (0, "acyclic synchronous"),
        (253, "sent on a remote request only"),
    ],
)
def test_a_tpdo_not_sent_at_every_sync_is_refused_before_any_set_point(
    kind: int, what: str, tmp_path: Path
) -> None:
    """The drive's own transmission type, read by SDO from 0x1800.2 (the simulated drive
    serves the EDS it was given): a TPDO that is not one answer per SYNC would be booked to
    the wrong cycles, so the run ends in pre-operational, with nothing commanded."""
    drive = DriveConfig(protocol="canopen", eds=str(_eds_with_tpdo_type(tmp_path, kind)))
    run = run_campaign(bench(drive=drive, line_speeds_m_min=(30.0,)), tmp_path / "out",
                       progress=None).runs[0]  # fmt: skip
    assert run.outcome.status == "aborted"
    assert f"transmission type {kind} ({what}" in run.outcome.reason
    assert 'clock = "free"' in run.outcome.reason
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        ids = {f.arbitration_id for f in reader}
    assert 0x201 not in ids and 0x080 not in ids  # no RPDO, no SYNC: never commanded
    assert 0x000 in ids and 0x601 in ids  # the NMT reset and the SDO reads that found it


def _started(node: CanopenDriveNode, deadline_ms: int | None) -> None:
    """Booted, the RPDO's event timer written by SDO (CiA 301 expedited download, as any
    master sends it), started, and armed with Enable low."""
    node.start()
    for k in range(60):  # through the boot time
        node.poll(0.005 * k)
    if deadline_ms is not None:
        download = [0x2B, 0x00, 0x14, 0x05, *deadline_ms.to_bytes(2, "little"), 0, 0]
        (answer,) = node.on_frame(frame(0x601, download), 0.3)
        assert bytes(answer.data[:4]) == bytes([0x60, 0x00, 0x14, 0x05])  # download confirmed
    node.on_frame(frame(0x000, [0x01, 0x01]), 0.3)
    node.on_frame(frame(0x201, struct.pack("<Hh", 0x0009, 0)), 0.3)
    node.on_frame(frame(0x080, []), 0.3)


def _emergencies(frames: list[can.Message]) -> list[int]:
    return [struct.unpack_from("<H", bytes(f.data))[0] for f in frames if f.arbitration_id == 0x81]


@pytest.mark.parametrize("sync_goes_on", [True, False], ids=["hung rig", "dead rig"])
def test_a_drive_told_a_deadline_stops_when_the_commands_stop(sync_goes_on: bool) -> None:
    """CiA 301 deadline monitoring: the rig writes its RPDO's event timer; when commands stop
    (a hung rig whose kernel still sends SYNC, or a dead one that sends nothing) the drive
    reports EMCY 0x8250 after that time and brings the axis to rest, long before its own
    command timeout (20 cycles) or SYNC timeout (0.5 s) would."""
    node = drive_node()
    _started(node, deadline_ms=30)
    t = 0.3
    for _ in range(40):  # commanded at 0.1 m/s (1000 counts of 0.1 mm/s)
        t += 0.005
        node.on_frame(frame(0x201, struct.pack("<Hh", 0x0007, 1000)), t)
        node.on_frame(frame(0x080, []), t)
    assert node.enabled and node.plant.velocity_m_s > 0.02
    last_command_s, out = t, []
    for ms in range(1, 50):  # SYNC every 5 ms, or nothing; the drive's timers every 1 ms
        t = last_command_s + ms / 1000
        sync = sync_goes_on and ms % 5 == 0
        out += node.on_frame(frame(0x080, []), t) if sync else node.poll(t)
        if _emergencies(out):
            break
    assert _emergencies(out) == [0x8250]
    assert 0.030 < t - last_command_s <= 0.032  # the deadline, on the drive's wall clock
    assert node.fault and not node.enabled and node.setpoint_m_s == 0.0
    assert node.local.data_store[0x1001][0][0] & 0x10  # error register: communication


def test_without_a_deadline_the_drive_waits_for_its_own_timeouts() -> None:
    """The EDS's event timer is 0 (off): what a master that does not write it gets."""
    node = drive_node()
    _started(node, deadline_ms=None)
    t, out = 0.3, []
    node.on_frame(frame(0x201, struct.pack("<Hh", 0x0007, 1000)), t)
    for _ in range(10):  # 50 ms of SYNC without commands: within the 20-cycle timeout
        t += 0.005
        out += node.on_frame(frame(0x080, []), t)
    assert _emergencies(out) == [] and not node.fault


def _eds_without_event_timer(tmp_path: Path) -> Path:
    text = EDS.read_text()
    sub5 = "[1400sub5]\nParameterName=Event timer\nObjectType=0x7\nDataType=0x0006\n"
    sub5 += "AccessType=rw\nDefaultValue=0\nPDOMapping=0\n\n"
    assert sub5 in text
    text = text.replace(sub5, "").replace("SubNumber=4\n\n[1400sub0]", "SubNumber=3\n\n[1400sub0]")
    eds = tmp_path / "no_event_timer.eds"
    eds.write_text(text.replace("DefaultValue=5\nPDOMapping=0\n\n[1400sub1]",
                                "DefaultValue=2\nPDOMapping=0\n\n[1400sub1]"))  # fmt: skip
    return eds


def test_the_rig_tells_the_drive_its_deadline_or_refuses_a_drive_without_one(
    tmp_path: Path,
) -> None:
    """A run writes [drive] command_deadline_ms to the RPDO's event timer before NMT start
    (result.json says so); a drive whose RPDO has none cannot stop by itself when the rig
    stops, so it is not commanded, unless the bench says to rely on its own timeouts."""
    speeds = {"line_speeds_m_min": (30.0,)}
    run = run_campaign(bench(drive=CANOPEN, **speeds), tmp_path / "ok", progress=None).runs[0]
    doc = json.loads((run.folder / "result.json").read_text())
    assert run.outcome.status == "ok" and doc["device"]["command_deadline_ms"] == 100
    assert device_line(doc["device"]).endswith(
        "command deadline 100 ms; its own values given back after the run (0x1400.5 = 0)"
    )
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        writes = [bytes(f.data[:6]) for f in reader if f.arbitration_id == 0x601]
    assert bytes([0x2B, 0x00, 0x14, 0x05, 100, 0]) in writes  # 0x1400.5 = 100 ms
    bare = DriveConfig(protocol="canopen", eds=str(_eds_without_event_timer(tmp_path)))
    run = run_campaign(bench(drive=bare, **speeds), tmp_path / "no", progress=None).runs[0]
    assert run.outcome.status == "aborted" and "no event timer (0x1400.5)" in run.outcome.reason
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        assert 0x201 not in {f.arbitration_id for f in reader}  # never commanded
    trusted = dataclasses.replace(bare, command_deadline_ms=0)
    run = run_campaign(bench(drive=trusted, **speeds), tmp_path / "own", progress=None).runs[0]
    assert run.outcome.status == "ok"
    doc = json.loads((run.folder / "result.json").read_text())
    assert device_line(doc["device"]).endswith("no command deadline (its own timeouts)")


def test_a_deadline_shorter_than_the_rigs_own_gaps_is_refused() -> None:
    from ramprig_configs.tomlconfig import ConfigError

    with pytest.raises(ConfigError, match=r"command_deadline_ms: 10 ms is shorter .* \(15 ms"):
        bench(drive=dataclasses.replace(CANOPEN, command_deadline_ms=10))


def test_a_released_drive_watches_no_deadline() -> None:
    """After a run the rig sends NMT Pre-operational: no PDO is taken there, so no deadline
    runs out, and the drive is not left reporting EMCY 0x8250 after every campaign."""
    node = drive_node()
    _started(node, deadline_ms=30)
    node.on_frame(frame(0x201, struct.pack("<Hh", 0x0009, 0)), 0.305)
    node.on_frame(frame(0x080, []), 0.305)
    node.on_frame(frame(0x000, [0x80, 0x01]), 0.31)
    out = [f for k in range(1, 200) for f in node.poll(0.31 + 0.01 * k)]
    assert _emergencies(out) == [] and not node.fault
    assert node.nmt_state == "PRE-OPERATIONAL"
    assert {bytes(f.data) for f in out if f.arbitration_id == 0x701} == {b"\x7f"}


def test_each_canopen_run_ends_by_releasing_the_drive(campaigns, tmp_path: Path) -> None:
    """After the run's last frame, on its own time line: NMT Pre-operational, then the
    drive's own RPDO deadline (the EDS's 0) written back by SDO and confirmed, CiA 301's
    bytes. The drive's heartbeat from Pre-operational after it (there in a log of a drive on
    a bus) is no incident: the log identifies as the run did, without a warning."""
    run = campaigns["canopen"].runs[0]
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        frames = list(reader)
    in_time = sorted(frames, key=lambda f: f.timestamp)
    released = next(i for i, f in enumerate(in_time) if bytes(f.data) == b"\x80\x01")
    assert in_time[released].arbitration_id == 0x000
    assert [(f.arbitration_id, bytes(f.data)) for f in in_time[released + 1 :]] == [
        (0x601, bytes([0x2B, 0x00, 0x14, 0x05, 0, 0, 0, 0])),  # 0x1400.5 = 0, 2 bytes
        (0x581, bytes([0x60, 0x00, 0x14, 0x05, 0, 0, 0, 0])),  # download confirmed
    ]
    last = in_time[-1]
    beat = can.Message(timestamp=last.timestamp + 0.05, arbitration_id=0x701, data=b"\x7f",
                       is_extended_id=False, is_rx=True)  # fmt: skip
    log = tmp_path / "with_heartbeat.blf"
    with can.Logger(str(log)) as writer:
        for f in [*frames, beat]:
            writer.on_message_received(f)
    result, rec, _ = identify_path(log, bench().campaign, drive=CANOPEN)
    assert result.model.a == run.ident.model.a and rec.after is None


class _LineConfigured(CanopenDriveNode):
    """The drive as the line's own master left it: a 250 ms heartbeat and a 1 s RPDO
    deadline, kept as its power-on values (what 0x1010 "store" would have done), so the
    rig's NMT reset finds them too; ``refuse`` aborts an SDO write of these values back."""

    made: ClassVar[list[_LineConfigured]] = []
    refuse: ClassVar[tuple[int, int] | None] = None

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.made.append(self)

    def _restore_communication(self) -> None:
        super()._restore_communication()
        self.local.data_store[0x1017] = {0: struct.pack("<H", 250)}
        self.local.data_store.setdefault(0x1400, {})[5] = struct.pack("<H", 1000)
        self._rpdo_deadline_s = 1.0

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if self.refuse == (index, subindex) and data == struct.pack("<H", 1000):
            from canopen.sdo import SdoAbortedError

            raise SdoAbortedError(0x08000020)
        super()._on_write(index, subindex, od, data)


def _line_drive_campaign(
    tmp_path: Path,
    monkeypatch,
    refuse: tuple[int, int] | None = None,
    drive: DriveConfig = CANOPEN,
    progress: io.StringIO | None = None,
    report: bool = False,
):
    monkeypatch.setattr("rig.app.embedded.CanopenDriveNode", _LineConfigured)
    monkeypatch.setattr(_LineConfigured, "made", [])
    monkeypatch.setattr(_LineConfigured, "refuse", refuse)
    cfg = bench(drive=drive, line_speeds_m_min=(30.0, 60.0), report=report)
    return run_campaign(cfg, tmp_path / "out", progress=progress), _LineConfigured.made[0]


def _held(node: CanopenDriveNode, index: int, subindex: int) -> int:
    """The value an SDO upload gets from the drive now: what the line's master would read."""
    var = node.local.sdo[index] if not subindex else node.local.sdo[index][subindex]
    return int(var.raw)


def test_what_the_rig_set_on_the_drive_it_gives_back_after_each_run(
    tmp_path: Path, monkeypatch
) -> None:
    """A drive the line's master configured (heartbeat 250 ms, RPDO deadline 1 s): the rig
    runs it with its own (100 ms, 100 ms), and after each run the drive holds the line's
    values again, read from the drive as any master would read them. Left with the rig's
    100 ms deadline, the line's slower set-points would fault it with EMCY 0x8250."""
    result, node = _line_drive_campaign(tmp_path, monkeypatch)
    assert [r.outcome.status for r in result.runs] == ["ok", "ok"]
    assert (_held(node, 0x1017, 0), _held(node, 0x1400, 5)) == (250, 1000)
    assert node.nmt_state == "PRE-OPERATIONAL" and not node.fault
    for run in result.runs:
        device = json.loads((run.folder / "result.json").read_text())["device"]
        assert [(b["object"], b["found"], b["set"]) for b in device["borrowed"]] == [
            ("0x1017", 250, 100),
            ("0x1400.5", 1000, 100),
        ]
        assert device["given_back"] is True and "give_back_problem" not in device
        with can.LogReader(str(run.folder / "frames.blf")) as reader:
            writes = [bytes(f.data[:6]) for f in reader if f.arbitration_id == 0x601]
        # the deadline back first, the last set, then the heartbeat: 1000 and 250 ms
        assert writes[-2:] == [bytes([0x2B, 0x00, 0x14, 0x05, 0xE8, 0x03]),
                               bytes([0x2B, 0x17, 0x10, 0x00, 0xFA, 0x00])]  # fmt: skip
    assert device_line(device).endswith(
        "its own values given back after the run (0x1017 = 250, 0x1400.5 = 1000)"
    )


def test_a_setting_the_drive_will_not_take_back_is_said_and_the_rest_given_back(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """The drive refuses its own deadline back (SDO abort): it keeps the rig's 100 ms, its
    heartbeat is still given back, the run's identification stands, and the console and
    result.json name what the drive kept."""
    shown = io.StringIO()
    result, node = _line_drive_campaign(
        tmp_path, monkeypatch, (0x1400, 5), progress=shown, report=True
    )
    assert [r.outcome.status for r in result.runs] == ["ok", "ok"]
    assert (_held(node, 0x1017, 0), _held(node, 0x1400, 5)) == (250, 100)
    device = json.loads((result.runs[0].folder / "result.json").read_text())["device"]
    assert device["given_back"] is False
    problem = (
        "node 1 keeps what the rig set: the deadline of its commands (RPDO event timer) "
        "0x1400.5 = 100 (it had 1000); 0x1400.5 = 1000: SDO abort 0x08000020 (Data cannot "
        "be transferred or stored to the application)"
    )
    assert device["give_back_problem"] == problem
    assert device["kept"] == ["0x1400.5"]
    assert device_line(device).endswith(
        "its own values given back after the run (0x1017 = 250), NOT 0x1400.5 = 1000"
    )
    page = (result.folder / "report.html").read_text()
    assert f"60 m/min: not given back after the run: {problem}" in html.unescape(page)
    said = shown.getvalue().splitlines()
    assert said.count(f"run 1/2 at 30 m/min: not given back: {problem}") == 1
    assert said.count(f"run 2/2 at 60 m/min: not given back: {problem}") == 1


@contextlib.contextmanager
def _line_drive_on_a_bus(channel: str):
    """The line's drive on a virtual bus of its own, its node started: the master's bus,
    the node, and the drive's side as the rig's loop would pump it."""
    from ramprig_configs.device import device_for
    from rig.io.loop import LocalDrive

    with (
        can.Bus(interface="virtual", channel=channel) as bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
    ):
        node = _LineConfigured(drive_node().plant, device_for(CANOPEN, ROOT / "configs"))
        local = LocalDrive(drive_bus, node, reset_by_rig=True)
        local.start(run=1)
        yield bus, node, local


def test_a_bus_that_takes_no_frame_after_the_run_leaves_the_rest_kept_and_says_so() -> None:
    """The master on its own (``configure``, ``Borrowed``) against the simulated drive: the
    values found are what the drive holds; once the bus refuses frames, nothing more is
    tried and every value still the rig's is named, with the bus's words."""
    from rig.io.canopen_master import configure

    with _line_drive_on_a_bus("give_back_bus_refuses") as (bus, node, local):
        _, report, borrowed = configure(bus, node.device, 1, local=local, sent=[], received=[],
                                        command_deadline_ms=100)  # fmt: skip
        assert [(b["object"], b["found"]) for b in report["borrowed"]] == [
            ("0x1017", 250),
            ("0x1400.5", 1000),
        ]
        assert (_held(node, 0x1017, 0), _held(node, 0x1400, 5)) == (100, 100)

        def refused(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full")

        bus.send = refused  # type: ignore[method-assign]
        problem = borrowed.give_back(after_s=0.0, drive_s=1.0)
    assert problem == (
        "node 1 keeps what the rig set: the producer heartbeat time 0x1017 = 100 (it had 250), "
        "the deadline of its commands (RPDO event timer) 0x1400.5 = 100 (it had 1000); "
        "0x1400.5 = 1000: bus send failed: Transmit buffer full"
    )
    assert (_held(node, 0x1017, 0), _held(node, 0x1400, 5)) == (100, 100)


def _lent_and_killed(channel: str, journal_path: Path | None, deadline_ms: tuple[int, int]):
    """A rig configures the line's drive and is killed (nothing given back); the next, the
    drive not reset, configures it again and gives back. The drive's values after each,
    the second's report, and whether it gave everything back."""
    from rig.io.canopen_master import configure
    from rig.io.lent import Journal

    with _line_drive_on_a_bus(channel) as (bus, node, local):
        held = []
        for reset, deadline in zip((True, False), deadline_ms, strict=True):
            journal = None if journal_path is None else Journal(journal_path)
            _, report, borrowed = configure(bus, node.device, 1, local=local, sent=[],
                                            received=[], reset=reset,
                                            command_deadline_ms=deadline,
                                            journal=journal)  # fmt: skip
            held.append((_held(node, 0x1017, 0), _held(node, 0x1400, 5)))
        given_back = borrowed.give_back(after_s=0.0, drive_s=2.0) is None
        held.append((_held(node, 0x1017, 0), _held(node, 0x1400, 5)))
    return held, report, given_back


def test_a_rig_killed_in_its_run_leaves_the_drives_own_values_to_the_next(
    tmp_path: Path,
) -> None:
    """SIGKILL gives nothing back: the drive keeps the rig's 100 ms heartbeat and deadline.
    Not reset before the next run (``reset_drive = false``), the next rig used to read those
    as the drive's own and give them back as such: the line's master then found a drive
    with a 100 ms deadline. The journal, written before each write, keeps 250 and 1000."""
    journal = tmp_path / "state" / "lent.json"
    held, report, given_back = _lent_and_killed("lent_killed", journal, (100, 100))
    assert held[0] == (100, 100)  # the first rig's, when it was killed
    assert [(b["object"], b["found"], b["set"]) for b in report["borrowed"]] == [
        ("0x1017", 250, 100),
        ("0x1400.5", 1000, 100),
    ]
    assert report["inherited"] == (
        "node 1 still held what a rig that did not give it back had set (0x1017 = 100, "
        "0x1400.5 = 100); its own values from that rig's journal (0x1017 = 250, 0x1400.5 = "
        "1000) are given back"
    )
    assert given_back and held[-1] == (250, 1000)
    assert not journal.exists()  # all given back: nothing lent
    # Without the journal the second rig finds 100 and 100, sets nothing, gives nothing.
    held, report, _ = _lent_and_killed("lent_killed_no_journal", None, (100, 100))
    assert held[-1] == (100, 100) and report["borrowed"] == []


def test_what_a_killed_rig_lent_and_the_next_does_not_set_is_given_back_too(
    tmp_path: Path,
) -> None:
    """The next campaign runs without a command deadline (``command_deadline_ms = 0``): it
    does not touch 0x1400.5, which still holds the killed rig's 100 ms; given back all the
    same. A journal that cannot be read is no journal."""
    journal = tmp_path / "lent.json"
    held, report, given_back = _lent_and_killed("lent_not_set_again", journal, (100, 0))
    assert [(b["object"], b["found"]) for b in report["borrowed"]] == [
        ("0x1017", 250),
        ("0x1400.5", 1000),
    ]
    assert given_back and held[-1] == (250, 1000)
    from rig.io.lent import Journal, Setting

    journal.write_text("{not json")
    assert Journal(journal).earlier() == []
    # A state folder that cannot be written (here its parent is a file) stops no run: the
    # journal says why, and the run's device record carries it.
    (tmp_path / "a_file").write_text("")
    unwritable = Journal(tmp_path / "a_file" / "lent" / "x.json")
    unwritable.write([Setting(0x1017, 0, "the heartbeat", 250, 100)])
    assert unwritable.problem is not None
    assert unwritable.problem.endswith("were this rig killed, the drive's own values would be lost")


def test_a_drive_that_held_a_killed_rigs_values_is_said_on_the_console_and_the_report(
    tmp_path: Path,
) -> None:
    import types

    from rig.app.htmlreport import _warnings
    from rig.app.report import Progress

    _, report, _ = _lent_and_killed("lent_said", tmp_path / "lent.json", (100, 100))
    shown = io.StringIO()
    progress = Progress(shown, 1)
    progress.start(1, 30.0)
    progress.device(types.SimpleNamespace(device=report))
    assert f"run 1/1 at 30 m/min: {report['inherited']}" in shown.getvalue()
    run = types.SimpleNamespace(
        device=report, line_speed_m_min=30.0, outcome=types.SimpleNamespace(status="ok"),
        auto_ramp=None, ident=None, saturation=None, errors=[],
    )  # fmt: skip
    view = types.SimpleNamespace(runs=[run], halted=None, problems=[], history=None)
    assert f"30 m/min: {html.escape(report['inherited'])}" in _warnings(view)


def test_a_give_back_that_breaks_keeps_the_runs_results(tmp_path: Path, monkeypatch) -> None:
    """Whatever goes wrong in giving back, after the run with the drive at rest: the run's
    identification stands and the failure is kept, not taken for a failed start."""
    from rig.io.canopen_master import Borrowed

    def broken(self, after_s: float, drive_s: float) -> str | None:
        raise RuntimeError("injected: the library broke")

    monkeypatch.setattr(Borrowed, "give_back", broken)
    result, _ = _line_drive_campaign(tmp_path, monkeypatch)
    assert [r.outcome.status for r in result.runs] == ["ok", "ok"] and result.halted is None
    device = result.runs[0].device
    assert device is not None and device["given_back"] is False
    assert device["kept"] == ["0x1017", "0x1400.5"]
    assert device_line(device).endswith(
        "its own values NOT given back after the run (0x1017 = 250, 0x1400.5 = 1000)"
    )
    assert device["give_back_problem"] == (
        "giving back what the rig set failed: RuntimeError: injected: the library broke"
    )
    assert result.runs[0].errors == []


def test_a_drive_refused_before_its_start_gets_back_what_was_set(
    tmp_path: Path, monkeypatch
) -> None:
    """The heartbeat is set before the PDO maps are read; a TPDO the run cannot use ends the
    run there, and the drive has its own heartbeat again at once."""
    drive = DriveConfig(protocol="canopen", eds=str(_eds_with_tpdo_type(tmp_path, 255)))
    result, node = _line_drive_campaign(tmp_path, monkeypatch, drive=drive)
    run = result.runs[0]
    assert run.outcome.status == "aborted" and "transmission type 255" in run.outcome.reason
    assert (_held(node, 0x1017, 0), _held(node, 0x1400, 5)) == (250, 1000)
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        writes = [bytes(f.data[:6]) for f in reader
                  if f.arbitration_id == 0x601 and f.data[0] & 0xE0 == 0x20]  # fmt: skip
    assert writes == [
        bytes([0x2B, 0x17, 0x10, 0x00, 100, 0x00]),  # the rig's 100 ms
        bytes([0x2B, 0x17, 0x10, 0x00, 0xFA, 0x00]),
    ]  # and back: 250 ms


@pytest.mark.parametrize(
    ("code", "said"),
    [
        (0x8250, "emergency 0x8250 (RPDO timeout, detail 55)"),
        (0x8130, "emergency 0x8130 (life guard or heartbeat error, detail 55)"),
        (0x5012, "emergency 0x5012 (device hardware, detail 55)"),  # a finer code: its class
        (0xFF42, "emergency 0xFF42 (device specific, detail 55)"),
        (0xE000, "emergency 0xE000 (detail 55)"),  # no such class in CiA 301
    ],
)
def test_an_emergency_is_said_in_cia301s_words(code: int, said: str) -> None:
    """A CANopen drive's EMCY, as CiA 301's table of error codes names it (the codes the
    stack itself sends exactly, the rest by their class), in every reason that quotes it."""
    from rig.core.canopen_codec import CanopenCodec

    emcy = frame(0x081, struct.pack("<HBH3x", code, 0x11, 55))
    assert CanopenCodec(Device.load()).decode(emcy).text() == said
