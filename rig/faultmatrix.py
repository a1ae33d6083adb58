"""The fault matrix: every fault the rig must survive, run over the virtual bus, checked.

Each case runs one ramp at 30 m/min against the default drive with the plant simulator's
seeded fault injection (or a failing bus or frame log), and checks what the rig promises:
rejected frames are counted and kept out of the record, a lost drive is caught within the
watchdog's cycles and brought to rest along the deceleration and disabled, the run says why
it ended, and every frame written to the log reads back. ``bench/faults.py`` prints the table;
``tests/test_faults.py`` runs the same cases.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from rig.campaign import open_buses
from rig.config import DEFAULT_CONFIG, BenchConfig, BusConfig, PlantRef, load_bench
from rig.framelog import FrameLog
from rig.loop import LocalDrive
from rig.run import RunResult, run_one

LINE_SPEED_M_MIN = 30.0
WATCHDOG_CYCLES = 20
DEFAULT_PLANT = DEFAULT_CONFIG.parent / "plant" / "flying_saw.toml"
# The ramp starts after ~45 boot/arm cycles and a 0.5 s hold: 0.8 s of drive time is mid-ramp.
MID_RAMP_S = 0.8


@dataclass(frozen=True)
class FaultCase:
    name: str
    faults: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"
    reason: str = ""
    """A piece of the reason the run must give."""
    identified: bool = True
    rejected: tuple[str, ...] = ()
    """Rejection reasons that must have been counted."""
    onset_s: float | None = None
    """Drive time at which the fault starts, for 'detected after N cycles'."""
    max_detect_cycles: int | None = None
    send_fails_after: int | None = None
    log_fails_after: int | None = None


CASES: tuple[FaultCase, ...] = (
    FaultCase("none"),
    FaultCase("feedback dropped 1%", {"drop_probability": 0.01}),
    FaultCase("feedback dropped 5%", {"drop_probability": 0.05}),
    FaultCase(
        "feedback dropped 20%",
        {"drop_probability": 0.2},
        status="failed",
        reason="feedback samples missing",
        identified=False,
    ),
    FaultCase("feedback delayed/reordered 10%", {"delay_probability": 0.1, "delay_s": 0.012}),
    FaultCase("feedback duplicated 10%", {"duplicate_probability": 0.1}, rejected=("counter",)),
    FaultCase("corrupted CRC 5%", {"corrupt_crc_probability": 0.05}, rejected=("crc",)),
    FaultCase("stale alive counter 5%", {"stale_counter_probability": 0.05}, rejected=("counter",)),
    FaultCase(
        "drive stops answering mid-ramp",
        {"stop_after_s": MID_RAMP_S},
        status="aborted",
        reason="watchdog",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=WATCHDOG_CYCLES + 1,
    ),
    FaultCase(
        "drive reboots mid-run",
        {"reboot_at_s": MID_RAMP_S},
        status="aborted",
        reason="rebooted",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=2,
    ),
    FaultCase(
        "drive emergency 0x5000",
        {"emergency_at_s": MID_RAMP_S, "emergency_code": 0x5000},
        status="aborted",
        reason="0x5000",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=2,
    ),
    FaultCase(
        "foreign node, 10 frames/cycle",
        {"foreign_frames_per_cycle": 10},
        rejected=("foreign", "dlc"),
    ),
    FaultCase(
        "bus send fails",
        status="aborted",
        reason="bus send failed",
        identified=False,
        send_fails_after=400,
    ),
    FaultCase(
        "log disk full",
        status="aborted",
        reason="No space left",
        identified=False,
        log_fails_after=500,
    ),
)


@dataclass
class Row:
    fault: str
    detected: str
    drive: str
    frames_kept: int
    frames_logged: int
    frames_received: int
    status: str
    reason: str
    held: bool
    why: list[str]


class _FailingBus:
    """A bus whose send raises after ``after`` frames, as a dead adapter does."""

    def __init__(self, bus: can.BusABC, after: int) -> None:
        self._bus, self._left = bus, after

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._left -= 1
        if self._left < 0:
            raise can.CanOperationError("Transmit buffer full (injected)")
        self._bus.send(msg, timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def _failing_log(after: int) -> Callable[[Path], FrameLog]:
    class FullDisk(FrameLog):
        def __call__(self, frame: can.Message) -> None:
            if self.error is None and self.written >= after:
                full = OSError(errno.ENOSPC, "No space left on device")
                self.error = f"frame log {self.path.name}: {full}"
                return
            super().__call__(frame)

    return FullDisk


def bench_for(case: FaultCase, folder: Path, channel: str) -> BenchConfig:
    base = load_bench()
    plant = folder / "plant.toml"
    faults = "".join(f"{k} = {v!r}\n" for k, v in case.faults.items())
    plant.write_text(DEFAULT_PLANT.read_text() + ("\n[faults]\n" + faults if faults else ""))
    campaign = dataclasses.replace(
        base.campaign, line_speeds_m_min=(LINE_SPEED_M_MIN,), watchdog_cycles=WATCHDOG_CYCLES
    )
    return dataclasses.replace(
        base,
        bus=BusConfig(interface="virtual", channel=channel),
        plant=PlantRef(path=str(plant)),
        campaign=campaign,
    )


def run_case(case: FaultCase, folder: Path, channel: str | None = None) -> Row:
    folder.mkdir(parents=True, exist_ok=True)
    bench = bench_for(case, folder, channel or f"faults_{abs(hash(case.name))}")
    frame_log = _failing_log(case.log_fails_after) if case.log_fails_after else FrameLog
    with open_buses(bench) as (bus, local):
        assert local is not None
        rig_bus = _FailingBus(bus, case.send_fails_after) if case.send_fails_after else bus
        run = run_one(
            bench, LINE_SPEED_M_MIN, 1, folder / "run", rig_bus, local=local, frame_log=frame_log
        )
        drive = _drive_state(local, bench.campaign.cycle_s, run)
    return _check(case, run, drive, bench.campaign.cycle_s)


def _drive_state(local: LocalDrive, cycle_s: float, run: RunResult) -> str:
    """Where the drive ends; if the rig fell silent, let the drive's own clock run on
    (2 s), as a real drive's would, before looking."""
    node = local.node
    now = (run.counters.get("sent", 0) // 2) * cycle_s
    for k in range(1, 401):
        local.pump(now + k * cycle_s)
    v = node.plant.velocity_m_s
    state = "at rest" if abs(v) < 1e-3 else f"MOVING {v:+.3f} m/s"
    return f"{state}, {'enabled' if node.enabled else 'disabled'}"


def _check(case: FaultCase, run: RunResult, drive: str, cycle_s: float) -> Row:
    c = run.counters
    why: list[str] = []
    if run.outcome.status != case.status:
        why.append(f"status {run.outcome.status}, expected {case.status}")
    if case.reason and case.reason not in run.outcome.reason:
        why.append(f"reason {run.outcome.reason!r} lacks {case.reason!r}")
    if (run.ident is not None) != case.identified:
        why.append("identified" if run.ident is not None else "not identified")
    for reason in case.rejected:
        if not c["rejected"].get(reason) and not (reason == "counter" and c.get("duplicate")):
            why.append(f"no {reason} rejections counted")
    if drive != "at rest, disabled":
        why.append(f"drive {drive}")
    detected = _detected(case, c, cycle_s)
    if case.max_detect_cycles is not None:
        n = _detect_cycles(case, c, cycle_s)
        if n is None or n > case.max_detect_cycles:
            why.append(f"detected after {n} cycles, limit {case.max_detect_cycles}")
    log = run.folder / "frames.blf"
    with can.LogReader(str(log)) as reader:
        kept = sum(1 for _ in reader)
    if kept != c["log_written"]:
        why.append(f"{c['log_written']} frames logged, {kept} read back")
    return Row(
        case.name,
        detected,
        drive,
        kept,
        c["log_written"],
        c["received"],
        run.outcome.status,
        run.outcome.reason,
        not why,
        why,
    )


def _detect_cycles(case: FaultCase, c: dict[str, Any], cycle_s: float) -> int | None:
    if c.get("aborted_at_cycle") is None or case.onset_s is None:
        return None
    # Rig cycle k ends at drive time (k + 1) T.
    return int(c["aborted_at_cycle"] - round(case.onset_s / cycle_s) + 1)


def _detected(case: FaultCase, c: dict[str, Any], cycle_s: float) -> str:
    if case.onset_s is not None:
        n = _detect_cycles(case, c, cycle_s)
        return "-" if n is None else f"after {n} cycles"
    parts = [f"{k} {v}" for k, v in sorted(c["rejected"].items()) if v]
    parts += [f"{k} {c[k]}" for k in ("duplicate", "late", "lost", "gaps") if c.get(k)]
    if c.get("log_error"):
        parts.append("log error")
    if c.get("aborted_at_cycle") is not None and not parts:
        parts.append(f"at cycle {c['aborted_at_cycle']}")
    return ", ".join(parts) or "-"


def run_matrix(out: Path, cases: tuple[FaultCase, ...] = CASES) -> list[Row]:
    return [run_case(case, out / f"{i:02d}") for i, case in enumerate(cases, start=1)]


def format_rows(rows: list[Row]) -> str:
    head = (
        f"{'fault':<32}{'detected':<34}{'drive at end':<20}{'kept/logged/recv':<18}"
        f"{'status':<9}held"
    )
    lines = [head]
    for r in rows:
        frames = f"{r.frames_kept}/{r.frames_logged}/{r.frames_received}"
        lines.append(
            f"{r.fault:<32}{r.detected[:33]:<34}{r.drive:<20}{frames:<18}{r.status:<9}"
            f"{'yes' if r.held else 'NO: ' + '; '.join(r.why)}"
        )
    return "\n".join(lines)


def run_sigkill(folder: Path) -> Row:
    """The rig process killed (SIGKILL) in its second run, then ``--resume``: the first run
    must stay untouched, the killed run's frames readable, and the campaign complete."""
    folder.mkdir(parents=True, exist_ok=True)
    plant = folder / "plant.toml"
    plant.write_text(DEFAULT_PLANT.read_text())
    bench = folder / "bench.toml"
    bench.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "sigkill"\n[plant]\npath = "{plant}"\n'
        "[campaign]\nline_speeds_m_min = [30.0, 45.0]\nclock = 'realtime'\nhold_before_s = 0.2\n"
    )
    out = folder / "out"
    rig = [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())"]
    proc = subprocess.Popen(
        [*rig, "campaign", str(bench), "--out", str(out), "--name", "c", "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    first = out / "c" / "01_30mpm" / "result.json"
    deadline = time.monotonic() + 60
    while not first.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    why: list[str] = []
    before = first.read_bytes() if first.exists() else b""
    killed = out / "c" / "02_45mpm" / "frames.blf"
    kept = 0
    if killed.exists():
        with can.LogReader(str(killed)) as reader:
            kept = sum(1 for _ in reader)
    else:
        why.append("no frames from the killed run")
    resumed = subprocess.run(
        [*rig, "campaign", "--resume", str(out / "c"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if resumed.returncode != 0:
        why.append(f"--resume exit {resumed.returncode}: {resumed.stderr.strip()[-200:]}")
    if not before or first.read_bytes() != before:
        why.append("the finished run changed")
    summary = out / "c" / "summary.json"
    statuses = (
        [r["status"] for r in json.loads(summary.read_text())["runs"]] if summary.exists() else []
    )
    if statuses != ["ok", "ok"]:
        why.append(f"after --resume: {statuses}")
    return Row(
        "rig killed (SIGKILL), --resume",
        "process gone",
        "own timeout",
        kept,
        kept,
        kept,
        "resumed" if not why else "broken",
        "",
        not why,
        why,
    )
