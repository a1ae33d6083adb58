"""Real SocketCAN: the rig and the plant as two processes on vcan0, can-utils as outside peers.

These need a ``vcan0`` interface. On this project's machines the kernel has none, so CI runs
them inside a virtme-ng VM (``.ci/vm-tests``); on any Linux box with vcan:

    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
    .venv/bin/python -m pytest -m socketcan

Without vcan0 they are skipped, except where RAMPRIG_REQUIRE_VCAN=1 (inside the CI VM),
where a missing vcan0 is a failure: these tests must never pass by being skipped there.
"""

from __future__ import annotations

import dataclasses
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from ramprig_configs.device import DriveConfig
from rig.app.campaign import run_campaign
from rig.app.config import BenchConfig, BusConfig, CampaignConfig, PlantRef
from rig.app.offline import identify_path
from rig.app.run import RunResult
from rig.io.halts import HaltMark

ROOT = Path(__file__).parent.parent
DEFAULT_PLANT = ROOT / "configs" / "plant" / "flying_saw.toml"
# An emulated VM runs Python some 30x slower: a settle check can hold the rig longer than a
# real drive's SYNC timeout, or (SYNC from the kernel, which does not wait) its command
# timeout. Both sides get time to spare; nothing else changes.
PLANT = Path(os.environ.get("TMPDIR", "/tmp")) / "ramprig_socketcan_plant.toml"
PLANT.write_text(
    DEFAULT_PLANT.read_text() + "\n[node]\nsync_timeout_s = 10.0\ncommand_timeout_cycles = 400\n"
)
SLOW = {"feedback_timeout_s": 2.0, "report": False}  # no plots: minutes under emulation
TRAVEL = {"travel_m": 4.7}  # the default drive's stroke ahead of its start position
CHANNEL = "vcan0"
HOW = "run them with .ci/vm-tests, or create vcan0 (see this file's docstring)"

pytestmark = pytest.mark.socketcan


@pytest.fixture(scope="module", autouse=True)
def vcan() -> Iterator[None]:
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        if os.environ.get("RAMPRIG_REQUIRE_VCAN") == "1":
            pytest.fail(f"{CHANNEL} is missing inside the VM: the socketcan tests did not run")
        pytest.skip(f"no {CHANNEL} on this machine: {HOW}")
    yield
    DBC_PLANT.stop()


class PlantProcess:
    """``python -m plant_sim`` on vcan0 in its own process, as a drive on a bench."""

    def __init__(self, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plant_sim", "--interface", "socketcan", "--channel",
             CHANNEL, "--plant", str(PLANT), "--quiet", *extra],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        self._wait_for_heartbeat()

    def _wait_for_heartbeat(self) -> None:
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            deadline = time.monotonic() + 120  # an emulated VM imports numpy slowly
            while time.monotonic() < deadline:
                frame = bus.recv(timeout=1.0)
                if frame is not None and frame.arbitration_id == 0x701:
                    return
                if self.proc.poll() is not None:
                    raise RuntimeError(f"plant process died: {self.proc.stderr.read()}")
        raise RuntimeError("no heartbeat from the plant process")

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.kill()


class SharedPlant:
    """One DBC drive process for the DBC tests, as a bench drive stays powered between
    campaigns (the rig resets it by NMT at each run): starting one costs some 15 s in the
    emulated VM. ``fresh`` gives one as at power-on, for a test compared with the virtual
    bus's reference (each reset moves a drive to its next run's seed)."""

    def __init__(self) -> None:
        self.process: PlantProcess | None = None
        self.used = False

    def get(self, fresh: bool = False) -> PlantProcess:
        p = self.process
        if p is None or p.proc.poll() is not None or (fresh and self.used):
            self.stop()
            p = self.process = PlantProcess()
        self.used = True
        return p

    def stop(self) -> None:
        if self.process is not None:
            self.process.stop()
        self.process, self.used = None, False


DBC_PLANT = SharedPlant()


@pytest.fixture
def plant() -> PlantProcess:
    return DBC_PLANT.get()


@pytest.fixture
def fresh_plant() -> PlantProcess:
    return DBC_PLANT.get(fresh=True)


def socketcan_bench(**campaign) -> BenchConfig:
    return BenchConfig(
        bus=BusConfig(interface="socketcan", channel=CHANNEL),
        plant=PlantRef(path=str(PLANT)),
        campaign=CampaignConfig(**(SLOW | TRAVEL | campaign)),
    )


def virtual_bench(**campaign) -> BenchConfig:
    return BenchConfig(
        bus=BusConfig(interface="virtual", channel="socketcan_reference"),
        plant=PlantRef(path=str(PLANT)),
        campaign=CampaignConfig(**campaign),
    )


REFERENCE = os.environ.get("RAMPRIG_VM_REFERENCE")
"""The virtual-bus campaigns the VM's are compared with, run on the host beforehand by
``.ci/vm-tests`` (``write_references``): the same deterministic lockstep runs, minutes
faster than under emulation. Without the file they run here. Another CPU (the emulated one)
rounds the physics and the fits in its own last bits, so the comparison is of what crossed
the bus (the same commands, velocities within one step of the frame's 1 um/s) and of the
models to 1e-5 of their largest coefficient, not bit for bit."""


def _reference_benches() -> dict[str, BenchConfig]:
    return {
        "dbc": virtual_bench(line_speeds_m_min=(30.0, 90.0)),
        "canopen": dataclasses.replace(virtual_bench(line_speeds_m_min=(30.0,)), drive=CANOPEN),
    }


def _models(bench: BenchConfig, out: Path) -> list[dict]:
    return [_run_doc(r) for r in run_campaign(bench, out, progress=None).runs]


def _run_doc(r: RunResult) -> dict:
    counted = {k: v for k, v in r.counters.items() if v and not isinstance(v, str)}
    return {"status": r.outcome.status, "a": list(r.ident.model.a) if r.ident else None,
            "delay_s": r.ident.delay_s if r.ident else None,
            "u": r.record.u.tolist(), "y": r.record.y.tolist(), "counters": counted}  # fmt: skip


def write_references(path: str) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        refs = {name: _models(b, Path(tmp) / name) for name, b in _reference_benches().items()}
    Path(path).write_text(json.dumps(refs))


def reference(name: str, out: Path) -> list[dict]:
    if REFERENCE and Path(REFERENCE).is_file():
        return json.loads(Path(REFERENCE).read_text())[name]
    return _models(_reference_benches()[name], out)


def _same_models(over_vcan: list[dict], ref: list[dict]) -> None:
    for a, b in zip(over_vcan, ref, strict=True):
        assert a["status"] == b["status"] == "ok", (a["status"], b["status"])
        assert a["u"] == b["u"]  # the rig's commands, bit for bit
        # Which of the run's counters were not zero (waits timed out, late, duplicate or
        # rejected feedback), over vcan and on the virtual bus: what a mismatch is made of.
        why = f"counters over vcan {a.get('counters')}, on the virtual bus {b.get('counters')}"
        np.testing.assert_allclose(a["y"], b["y"], rtol=0, atol=1.01e-6, err_msg=why)
        assert len(a["a"]) == len(b["a"])  # the same order
        # The fits' round-off against the largest coefficient (an order-4 fit's a_4 is a
        # millionth of a_0 and carries the CPU's last bits relatively larger).
        np.testing.assert_allclose(a["a"], b["a"], rtol=1e-5, atol=1e-7 * max(map(abs, b["a"])))
        assert a["delay_s"] == pytest.approx(b["delay_s"], abs=1e-6)


def test_lockstep_campaign_matches_the_virtual_bus(
    fresh_plant: PlantProcess, tmp_path: Path
) -> None:
    runs = run_campaign(
        socketcan_bench(line_speeds_m_min=(30.0, 90.0)), tmp_path, progress=None
    ).runs
    _same_models([_run_doc(r) for r in runs], reference("dbc", tmp_path / "reference"))
    # Each cycle waits for the drive's answer, not for the timeout (2 s here; its boot's
    # 40 cycles once waited it out). An emulated guest may stall now and then.
    assert max(r.counters["feedback_waits_timed_out"] for r in runs) <= 2


def test_candump_log_gives_the_same_model(plant: PlantProcess, tmp_path: Path) -> None:
    if shutil.which("candump") is None:
        pytest.fail("candump (can-utils) is not installed")
    dump = subprocess.Popen(["candump", "-l", CHANNEL], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(0.5)
        run = run_campaign(
            socketcan_bench(line_speeds_m_min=(30.0,)), tmp_path / "out", progress=None
        ).runs[0]
        time.sleep(0.5)
    finally:
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=10)
    (log,) = tmp_path.glob("candump-*.log")
    result, rec, _ = identify_path(log, CampaignConfig())
    assert rec.commands > 100
    assert result.model.a == run.ident.model.a


def test_foreign_frames_from_cansend_are_counted_and_ignored(
    plant: PlantProcess, tmp_path: Path
) -> None:
    if shutil.which("cansend") is None:
        pytest.fail("cansend (can-utils) is not installed")
    stop = threading.Event()

    def chatter() -> None:
        while not stop.is_set():
            for frame in ("5A5#DEADBEEF", "12345678#0102", "181#01"):  # unknown, extended, DLC
                subprocess.run(["cansend", CHANNEL, frame], check=False)
            time.sleep(0.01)

    thread = threading.Thread(target=chatter)
    thread.start()
    try:
        run = run_campaign(
            socketcan_bench(line_speeds_m_min=(30.0,)), tmp_path, progress=None
        ).runs[0]
    finally:
        stop.set()
        thread.join()
    assert run.outcome.status == "ok", run.outcome.reason
    assert run.counters["rejected"].get("foreign", 0) > 0
    assert run.counters["rejected"].get("dlc", 0) > 0


def test_realtime_cycle_period_over_vcan(plant: PlantProcess, tmp_path: Path) -> None:
    """SYNC from the kernel's cyclic sender, the loop following it. The run must finish;
    its timing is printed, not asserted (an emulated VM's timing says little): the SYNC
    period on the wire from candump's own timestamps, and the loop's view of it."""
    dump = _candump("-t", "a", f"{CHANNEL},080:7FF")
    try:
        run = run_campaign(
            socketcan_bench(line_speeds_m_min=(30.0,), clock="realtime", watchdog_cycles=200),
            tmp_path,
            progress=None,
        ).runs[0]
        time.sleep(0.5)
    finally:
        dump.terminate()
        out, _ = dump.communicate(timeout=30)
    wire_s = np.diff([float(line.split()[0].strip("()")) for line in out.splitlines() if line])
    doc = json.loads((run.folder / "result.json").read_text())
    dev, timing = doc["cycle_period_deviation_s"], doc["timing"]
    wire_dev_ms = 1e3 * np.abs(wire_s - 0.005)
    print(
        f"\nrealtime over vcan0, plant in another process, SYNC by {timing['sync']}, "
        f"{timing['scheduling']}:\n  SYNC period on the wire (candump -t a, {wire_s.size} "
        f"periods): median {1e3 * np.median(wire_s):.3f} ms, deviation p50 "
        f"{np.percentile(wire_dev_ms, 50):.3f} ms, p99 {np.percentile(wire_dev_ms, 99):.3f} ms"
        f"\n  the loop's (kernel timestamps): deviation p50 {1e3 * dev['p50']:.3f} ms, p99 "
        f"{1e3 * dev['p99']:.3f} ms; commands late for their SYNC {timing['late_commands']}; "
        f"run {doc['status']}" + (f" ({run.outcome.reason})" if run.outcome.reason else "")
    )
    # The kernel's SYNC does not wait for a slow guest: under emulation the loop is often
    # late and the run may end "failed" for missing samples, and the drive process can fall
    # behind it too (its heartbeat, on its cycle count, comes late: the rig aborts for the
    # silent drive, as it must; or its status says "enabled" too late in the hold at zero,
    # and the rig does not ramp it), or the loop may give up following the kernel's SYNC
    # and end the run on its own. Either way it must end safely, the drive at rest; an
    # abort for anything else fails.
    fell_behind = run.outcome.status == "aborted" and run.outcome.reason.startswith(
        ("heartbeat lost", "watchdog", "realtime:", "the drive did not say it is enabled")
    )
    assert run.outcome.status in ("ok", "failed") or fell_behind, run.outcome.reason
    # At rest: confirmed, or never commanded to move (a run that ended in the drive's boot),
    # or, where the drive process fell so far behind that its feedback stopped (an emulated
    # guest on a slow host: "ran flat at 0.49 m/s" on its last frame), what the rig owes a
    # drive it cannot see: its last command Enable low at 0, and the halt marked so that
    # no campaign starts on the drive again until acknowledged.
    if not (doc["motion"]["rest_confirmed"] or doc["motion"]["commanded_m"] == 0.0):
        assert fell_behind, (run.outcome.reason, doc["motion"])
        assert _last_command(run.folder / "frames.blf") == (0, 0.0)
        halt = HaltMark.for_drive("socketcan", CHANNEL, 1).read()  # the run's rest problem
        assert halt is not None and halt.reason in run.outcome.reason, (halt, run.outcome.reason)
    assert "kernel" in timing["sync"]
    assert wire_s.size > 100  # the SYNCs were on the wire, and candump saw them


RIG_COMMAND = cantools.database.load_file(str(ROOT / "configs" / "drive.dbc")).get_message_by_name(
    "RigCommand"
)
"""The rig's command as any observer of the bus decodes it: with cantools, from the DBC."""


def _last_command(blf: Path) -> tuple[int, float]:
    """Enable and set-point of the last command in a run's log."""
    with can.LogReader(str(blf)) as reader:
        last = [f for f in reader if f.arbitration_id == RIG_COMMAND.frame_id][-1]
    s = RIG_COMMAND.decode(bytes(last.data))
    return int(s["Enable"]), float(s["VelocitySetpoint"])


def test_killing_the_plant_mid_run_aborts_safely_and_keeps_the_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The drive process killed while the carriage moves: ``rig campaign`` (here, in this
    process: a second interpreter costs most of a minute in the emulated VM) aborts the
    run through its watchdog, exits 1 and keeps the frame log whole. Its halt (the rest
    not confirmed) is marked for the drive: the next campaign on it is refused before any
    frame until acknowledged."""
    from rig.cli import main

    plant = DBC_PLANT.get()  # the DBC tests' drive: this one kills it
    bench_toml = tmp_path / "bench.toml"
    bench_toml.write_text(
        f'[bus]\ninterface = "socketcan"\nchannel = "{CHANNEL}"\n'
        "[campaign]\nline_speeds_m_min = [30.0]\nmin_record_s = 5.0\nfeedback_timeout_s = 0.2\n"
        "travel_m = 4.7\nreport = false\n"
    )
    frames = tmp_path / "c" / "01_30mpm" / "frames.blf"
    # Killed while the carriage moves: as soon as the bus carries an enabled set-point of at
    # least 0.1 m/s (decoded with cantools from the DBC, as any observer would).
    command = RIG_COMMAND
    killed, done = threading.Event(), threading.Event()

    def kill_when_moving() -> None:
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            while not done.is_set():
                frame = bus.recv(timeout=0.5)
                if frame is None or frame.arbitration_id != command.frame_id:
                    continue
                s = command.decode(bytes(frame.data))
                if s["Enable"] and s["VelocitySetpoint"] >= 0.1:
                    plant.kill()
                    killed.set()
                    return

    watcher = threading.Thread(target=kill_when_moving)
    watcher.start()
    start = time.monotonic()
    try:
        code = main(["campaign", str(bench_toml), "--out", str(tmp_path), "--name", "c",
                     "--quiet"])  # fmt: skip
    finally:
        done.set()
        watcher.join(timeout=10)
    print(f"\nkill test: the campaign ended after {time.monotonic() - start:.1f} s")
    assert killed.is_set(), "the carriage never moved: the drive was not killed"
    assert code == 1  # the run was aborted
    doc = json.loads((tmp_path / "c" / "01_30mpm" / "result.json").read_text())
    assert doc["status"] == "aborted" and doc["reason"].startswith("watchdog"), doc["reason"]
    with can.LogReader(str(frames)) as reader:
        assert sum(1 for _ in reader) == doc["frames"]["log_written"]
    halt = HaltMark.for_drive("socketcan", CHANNEL, 1).read()
    assert halt is not None and "rest was not confirmed" in halt.reason, halt
    capsys.readouterr()
    assert main(["campaign", str(bench_toml), "--out", str(tmp_path), "--name", "d",
                 "--quiet"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "the rig halted the last campaign on this drive" in err and "--acknowledge" in err
    assert not (tmp_path / "d").exists()


EDS = ROOT / "configs" / "drive.eds"
# An emulated VM is slow: its SDO answers, and the loop's gaps between commands (each cycle
# waits up to SLOW's feedback_timeout_s), which the drive's deadline must allow.
CANOPEN = DriveConfig(protocol="canopen", sdo_timeout_s=5.0, command_deadline_ms=3000)


@pytest.fixture(scope="module")
def canopen_plant():
    """One CANopen plant process for the CANopen tests (the last in this file; the DBC
    tests' drive is stopped first, so no other node 1 shares vcan0 with it)."""
    DBC_PLANT.stop()  # one drive of node 1 on vcan0 at a time
    p = PlantProcess("--eds", str(EDS))
    yield p
    p.stop()


def _candump(*args: str, cwd: Path | None = None) -> subprocess.Popen:
    if shutil.which("candump") is None or shutil.which("cansend") is None:
        pytest.fail("candump/cansend (can-utils) are not installed")
    proc = subprocess.Popen(["candump", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    time.sleep(0.5)
    return proc


def _first_line(dump: subprocess.Popen) -> list[str]:
    out, _ = dump.communicate(timeout=60)
    return out.split()


def test_canopen_campaign_matches_the_virtual_bus_and_candump_reads_it(
    canopen_plant: PlantProcess, tmp_path: Path
) -> None:
    dump = _candump("-l", CHANNEL, cwd=tmp_path)
    try:
        bench = dataclasses.replace(socketcan_bench(line_speeds_m_min=(30.0,)), drive=CANOPEN)
        over_vcan = run_campaign(bench, tmp_path / "vcan", progress=None).runs[0]
        time.sleep(0.5)
    finally:
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=10)
    _same_models([_run_doc(over_vcan)], reference("canopen", tmp_path / "reference"))
    doc = json.loads((over_vcan.folder / "result.json").read_text())
    assert doc["device"]["objects"]["0x1018.1"]["value"] == 0x0A17
    assert doc["device"]["given_back"] is True
    # The drive process holds its own RPDO deadline again (the EDS's 0), asked with cansend:
    # CiA 301 expedited upload response 0x4B (2 bytes), index 0x1400, sub 5, 0x0000.
    answer = _candump("-n", "1", f"{CHANNEL},581:7FF")
    subprocess.run(["cansend", CHANNEL, "601#4000140500000000"], check=True)
    assert _first_line(answer)[1:] == ["581", "[8]", "4B", "00", "14", "05", "00", "00", "00", "00"]
    (log,) = tmp_path.glob("candump-*.log")
    result, rec, _ = identify_path(log, CampaignConfig(), drive=CANOPEN)
    assert rec.commands > 100
    # A PDO carries no cycle number: each TPDO counts for the last command before it. On a
    # guest with two CPUs candump's socket can get the rig's next RPDO before the TPDO it
    # answered (the kernel hands a frame to one socket after another): 1 to 3 of 370
    # samples one cycle off, read in file order. The kernel's timestamps keep the bus's
    # order, and the offline reader replays by them: the same record, the same model.
    shifted = np.nonzero(np.asarray(rec.record.y) != np.asarray(over_vcan.record.y))[0]
    assert len(rec.record) == len(over_vcan.record) and not shifted.size, shifted.tolist()
    assert result.model.a == over_vcan.ident.model.a


def test_cansend_sdo_upload_of_the_vendor_id(canopen_plant: PlantProcess) -> None:
    dump = _candump("-n", "1", f"{CHANNEL},581:7FF")
    subprocess.run(["cansend", CHANNEL, "601#4018100100000000"], check=True)
    # CiA 301 expedited upload response: 0x43 (4 bytes), index 0x1018, sub 1, 0x00000A17.
    assert _first_line(dump)[1:] == ["581", "[8]", "43", "18", "10", "01", "17", "0A", "00", "00"]


def test_cansend_nmt_reset_gives_a_boot_up(canopen_plant: PlantProcess) -> None:
    """Its heartbeats share the id: the boot-up (one 0x00 byte) must be among what follows."""
    dump = _candump(f"{CHANNEL},701:7FF")
    subprocess.run(["cansend", CHANNEL, "000#8101"], check=True)
    seen: list[list[str]] = []
    deadline = time.monotonic() + 60
    assert dump.stdout is not None
    while time.monotonic() < deadline:
        ready, _, _ = select.select([dump.stdout], [], [], 1.0)
        if not ready:
            continue
        line = dump.stdout.readline().split()
        seen.append(line)
        if line[1:] == ["701", "[1]", "00"]:
            break
    dump.terminate()
    dump.wait(timeout=10)
    assert ["701", "[1]", "00"] in [s[1:] for s in seen], seen


def test_a_canopen_only_master_drives_the_plant_process(canopen_plant: PlantProcess) -> None:
    script = ROOT / "tests" / "data" / "canopen_master.py"
    done = subprocess.run([sys.executable, str(script), str(EDS), "socketcan", CHANNEL],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout)
    assert out["name"] == "ramprig flying-saw drive" and out["vendor"] == 0x0A17
    assert out["status"] & 0x000F == 0x000F
    assert 0.08 < out["velocities"][-1] < 0.105


def _deadline_ms() -> int:
    """The drive process's RPDO deadline (0x1400.5) as any master reads it: a CiA 301
    expedited upload with cansend, its 2-byte answer (0x4B) read with candump."""
    answer = _candump("-n", "1", f"{CHANNEL},581:7FF")
    subprocess.run(["cansend", CHANNEL, "601#4000140500000000"], check=True)
    line = _first_line(answer)[1:]
    assert line[:6] == ["581", "[8]", "4B", "00", "14", "05"], line
    return int(line[7] + line[6], 16)


def test_a_rig_killed_with_the_drive_configured_leaves_the_next_its_own_values(
    canopen_plant: PlantProcess, tmp_path: Path
) -> None:
    """A rig that configured the drive process and died before giving anything back (here
    it configures and walks away: a second interpreter to SIGKILL costs a minute in the
    emulated VM) leaves the drive with its 3000 ms deadline. A campaign that does not reset
    the drive (``reset_drive = false``) reads 3000, finds the dead rig's journal, and gives
    back the EDS's 0 that the dead rig found."""
    from ramprig_configs.device import device_for
    from rig.io.canopen_master import configure
    from rig.io.lent import Journal

    journal = Journal.for_drive("socketcan", CHANNEL, 1)
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        configure(bus, device_for(CANOPEN, ROOT / "configs"), 1, sent=[], received=[],
                  sdo_timeout_s=5.0, command_deadline_ms=3000, journal=journal)  # fmt: skip
    assert journal.path.exists() and _deadline_ms() == 3000
    bench = socketcan_bench(line_speeds_m_min=(30.0,), reset_drive=False)
    run = run_campaign(dataclasses.replace(bench, drive=CANOPEN), tmp_path, progress=None).runs[0]
    device = json.loads((run.folder / "result.json").read_text())["device"]
    assert device["inherited"].startswith("node 1 still held what a rig that did not give it")
    assert [(b["object"], b["found"], b["set"]) for b in device["borrowed"]] == [
        ("0x1400.5", 0, 3000)
    ]
    assert device["given_back"] is True and _deadline_ms() == 0
    assert not journal.path.exists()


def test_a_missing_can_interface_says_how_to_make_one() -> None:
    """With SocketCAN in the kernel, a channel that is not there is the kernel's ENODEV:
    the one line says how to list the interfaces and make a virtual one."""
    from ramprig_configs.canbus import BusOpenError, open_bus

    with pytest.raises(BusOpenError) as caught:
        open_bus({"interface": "socketcan", "channel": "nosuch7"})
    assert "there is no CAN interface nosuch7 here" in str(caught.value)
    assert "ip link add dev nosuch7 type vcan" in str(caught.value)
