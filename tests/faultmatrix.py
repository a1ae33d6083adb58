"""The fault matrix: every fault the rig must survive, each run and checked from outside.

Run rows: one 30 m/min ramp of the default drive on the virtual bus (``rig.app.run.run_one``),
with the plant simulator's seeded fault injection or a failure injected around the rig (a
failing bus, a simulation or a settling check that raises, a full frame log, a second
master). A tap on the rig's bus records every frame that crossed it, as candump would, and
the frames are decoded with cantools from the DBC alone. A row holds only when the run ends
as the case says, every frame logged reads back, the simulated drive is at rest and
disabled at the end, the last command sent was Enable low with setpoint 0, and (where the
drive still answers) its measured speed stayed inside the rest band before that disable.

Process rows run ``rig`` as a user does, in a subprocess: SIGTERM and SIGHUP mid-ramp, a
second rig on the same campaign folder, a disk that fills up (a tmpfs of a few sizes in a
mount namespace), a resume that finds a damaged run, SIGKILL then ``--resume``; and refusals
before any frame: a negative line speed, a run longer than the travel, a second master.
Every process row is bounded in time. ``bench/faults.py`` prints the table;
``tests/test_faults.py`` runs the same rows.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import can
import canopen
import cantools

import rig.app.run
from ramprig_configs.device import Device, DriveConfig
from rig.app.campaign import run_campaign
from rig.app.config import DEFAULT_CONFIG, BenchConfig, BusConfig, PlantRef, load_bench
from rig.app.embedded import open_buses, travel_budget_m
from rig.app.run import RunResult, run_one
from rig.cli import main
from rig.io.framelog import FrameLog
from rig.io.loop import LocalDrive

ROOT = Path(__file__).resolve().parent.parent
DBC = cantools.database.load_file(str(ROOT / "configs" / "drive.dbc"))
COMMAND, FEEDBACK = DBC.get_message_by_name("RigCommand"), DBC.get_message_by_name("DriveFeedback")
LINE_SPEED_M_MIN = 30.0
WATCHDOG_CYCLES = 20
DEFAULT_PLANT = DEFAULT_CONFIG.parent / "plant" / "flying_saw.toml"
# The ramp starts after ~45 boot/arm cycles and a 0.5 s hold: 0.8 s of drive time is mid-ramp.
MID_RAMP_S = 0.8
CYCLE_S = 0.005
DEADLINE_CYCLES = 10
"""The command deadline a case tells the drive, shorter than its own 20-cycle timeout, so
that the row shows the deadline's EMCY (0x8250)."""
TRAVEL_MARGIN_M = 0.2
"""The rig's default end-stop margin (campaign.travel_margin_m): a carriage that goes no
further than this the wrong way reaches no end stop the budget kept it clear of."""
OVERTRAVEL_SWITCH_M = 0.2
TRAVEL_BEHIND_M = 0.3
"""The simulated drive's stroke behind its start position, to the rear end stop."""
REST_BAND_M_S = 0.005
REST_CYCLES = 50
PROCESS_TIMEOUT_S = 180.0
SIGNAL_AGAIN_S = 0.002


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
    recv_fails: range | None = None
    """recv calls (counted from 0) that raise CanOperationError: a bus-off and recovery."""
    log_fails_after: int | None = None
    inject: str | None = None
    """'simulation raises', 'settling check raises' or 'second master'."""
    campaign: dict[str, Any] = field(default_factory=dict)
    rest_confirmed: bool = True
    """The drive answers to the end: its rest must be seen before the disable."""
    disabled_last: bool = True
    """The last command on the bus is Enable low at 0 (not when the bus refuses frames)."""
    commanded: bool = True
    """False: the run must end without ever enabling the drive (a refused configuration, a
    drive that keeps an error)."""
    protocol: str = "dbc"
    """'canopen': the drive serves configs/drive.eds and the rig is its CANopen master."""
    drive: dict[str, Any] = field(default_factory=dict)
    """``[drive]`` settings of the case (with ``protocol``)."""
    ramped: bool = True
    """False: the drive may be enabled, but no set-point other than 0 may reach it."""
    max_backward_m: float | None = None
    """How far the carriage may go against the commanded direction, from where it was when
    it was first enabled (the simulated drive's position, cycle by cycle)."""
    max_travel_m: float | None = None
    """How far the carriage may go in the commanded direction, from where it was when it
    was first enabled (the simulated drive's position): a drive the rig cannot see."""
    plant: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Settings of the simulated drive's other sections, by section (``{"cylinder": ...}``)."""
    commands_stop_after: int | None = None
    """The rig's command frames stop reaching the bus after this many (a hung loop whose
    SYNC the kernel goes on sending); the rig itself runs on, unaware."""


REVERSED = FaultCase(
    "drive runs against its command (polarity reversed)",
    {"reversed_command": True},
    status="aborted",
    reason="moves against its command",
    identified=False,
    max_backward_m=TRAVEL_MARGIN_M,
)
"""The valve wired the wrong way round: stopped before it goes the end-stop margin back."""

CREEP_BACK = FaultCase(
    "drive creeps back at setpoint 0 (not slowing down)",
    {"creep_m_s": -0.05},
    status="aborted",
    reason="does not follow its stop",
    identified=False,
    rest_confirmed=False,
    ramped=False,
    # The hold at zero (0.25 s) and one window of the stop check (0.5 s) at 0.05 m/s; 0.25 m
    # back by the rest timeout without either check.
    max_backward_m=0.05,
)
"""A valve's null offset the hold at zero finds: at a zero set-point only Enable low stops it."""

SCALING = FaultCase(
    "its axis runs at 3 times its set-point (a scaling wrong)",
    {"setpoint_gain": 3.0},
    status="aborted",
    reason="overspeed: the drive runs at",
    identified=False,
)
"""Identified as K = 3 before the overspeed check, and every higher speed run at 3 times."""

SCALING_SATURATED = dataclasses.replace(
    SCALING,
    name="its axis runs at 3 times its set-point, saturated (96 m/min)",
    reason="flat at 1.538 m/s for 0.5 s (campaign.response_timeout_s): the drive reports "
    "itself saturated",
    campaign={"line_speeds_m_min": (96.0,)},
    rest_confirmed=False,
)
"""At its pump's stroke limit (1.54 m/s) below twice its set-point: no overspeed. At the
ramp-down its scaled command stays above the limit until the set-point is down to 0.52 m/s,
and the stop check finds it flat: disabled at once. The reason used to blame a stuck valve
or a frozen feedback; the drive's Saturated flag, set for most of the window, says why."""

FROZEN = FaultCase(
    "velocity feedback frozen mid-hold",
    {"frozen_feedback_at_s": MID_RAMP_S + 0.4},
    status="aborted",
    reason="does not follow its stop",
    identified=False,
    rest_confirmed=False,
)
"""The response reads flat, so the hold settles; at the ramp-down it does not fall. Held
enabled for the whole rest timeout (5 s) before the stop check; disabled 0.5 s after its
set-point fell."""

FROZEN_ON_RAMP = FaultCase(
    "velocity feedback frozen on the ramp, out of the band",
    {"frozen_feedback_at_s": MID_RAMP_S},
    status="aborted",
    reason="underspeed: the drive's measured speed has not risen for 0.5 s",
    identified=False,
    rest_confirmed=False,
    max_travel_m=0.4,  # 264 mm (CANopen: 313) with the check; 4.4 m without it
)
"""Frozen at 8 mm/s (CANopen, its own timing: 79 mm/s), out of the rest band: the response
check had seen it answer. Without the underspeed check the rig held the set-point until the
travel budget ran out by the command alone, the carriage running on unseen, 4.4 m of the
4.5 allowed; now it is ramped down 0.5 s after the freeze."""

PUMP_LOST = FaultCase(
    "its pump stops mid-hold (no flow, the drive still enabled)",
    {"pump_lost_at_s": MID_RAMP_S + 0.4},
    status="aborted",
    reason="underspeed: the drive's measured speed has not risen for 0.5 s",
    identified=False,
    rest_confirmed=False,
    onset_s=MID_RAMP_S + 0.4,
    max_detect_cycles=160,  # 144: its fall below half the set-point, then one window
)
"""The carriage stops, the drive says it is enabled and echoes its set-point: the rig used
to hold that set-point until the travel budget ran out by the command alone (9 s more, 4.4
m commanded of a carriage standing 0.19 m along)."""

ESTOP = FaultCase(
    "its enable chain opens mid-hold (an E-stop)",
    {"enable_lost_at_s": MID_RAMP_S + 0.4},
    status="aborted",
    reason="reports itself not enabled while commanded enabled",
    identified=False,
    onset_s=MID_RAMP_S + 0.4,
    max_detect_cycles=3,
)
"""No fault, no EMCY: only the drive's status says it dropped out. The rig used to hold its
set-point against it until the commanded travel ran out (4.5 m of command, 9 s)."""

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
        rest_confirmed=False,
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
        "drive boots with an emergency it keeps",
        {"boot_emergency_code": 0x5000},
        status="aborted",
        reason="emergency 0x5000 (Hardware, detail 0) before the run and has not reset it",
        identified=False,
        commanded=False,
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
        rest_confirmed=False,
        disabled_last=False,
    ),
    FaultCase(
        "bus recv raises (bus-off, recovers)",
        status="aborted",
        reason="error in the run loop: CanOperationError",
        identified=False,
        recv_fails=range(600, 603),
    ),
    FaultCase(
        "log disk full",
        status="aborted",
        reason="No space left",
        identified=False,
        log_fails_after=500,
    ),
    FaultCase(
        "simulation raises mid-ramp (plant NaN)",
        status="aborted",
        reason="error in the run loop: PlantDivergedError",
        identified=False,
        inject="simulation raises",
        onset_s=MID_RAMP_S,
        max_detect_cycles=1,
    ),
    FaultCase(
        "settling check raises",
        status="aborted",
        reason="the settling check failed: RuntimeError",
        identified=False,
        inject="settling check raises",
    ),
    FaultCase(
        "second master appears mid-ramp",
        status="aborted",
        reason="another master on the bus",
        identified=False,
        inject="second master",
        onset_s=MID_RAMP_S,
        max_detect_cycles=1,
    ),
    FaultCase(
        "drive creeps at setpoint 0 (not ramped)",
        {"creep_m_s": 0.02},
        status="aborted",
        reason="not at rest before the ramp",
        identified=False,
        rest_confirmed=False,
        ramped=False,
        campaign={"rest_timeout_s": 1.0},
    ),
    CREEP_BACK,
    dataclasses.replace(
        CREEP_BACK,
        name="drive creeps back at setpoint 0 (rear travel)",
        reason="rear travel: the carriage went 0.1",
        # A response time that leaves the rear travel alone to stop it: the rear end stop is
        # 0.3 m behind the start, 0.1 m once the margin is kept; 0.25 m back by the rest
        # timeout without the check, 52 mm short of the end stop.
        campaign={"response_timeout_s": 30.0},
        max_backward_m=0.11,
    ),
    FaultCase(
        "travel budget runs out in the hold",
        status="aborted",
        reason="travel budget",
        identified=False,
        # The first settling check only after 2 s held: the travel runs out before it.
        campaign={"travel_m": 0.95, "settle_check_s": 2.0},
    ),
    REVERSED,
    dataclasses.replace(
        REVERSED,
        name="drive runs against its command at 96 m/min",
        campaign={"line_speeds_m_min": (96.0,)},  # 1.6 m/s: the fastest the limits allow
    ),
    dataclasses.replace(
        REVERSED,
        name="feedback with the wrong sign",
        faults={"reversed_feedback": True},
        max_backward_m=0.0,  # the carriage itself moves as commanded
    ),
    FaultCase(
        "valve and feedback both reversed, overtravel switches",
        {"reversed_command": True, "reversed_feedback": True},
        status="aborted",
        reason="reports itself not enabled while commanded enabled",
        identified=False,
        # Every frame says the carriage goes ahead while it goes back: no rig can see it.
        # The switch 0.2 m before the rear end stop (0.1 m behind the start) opens the
        # enable chain, the drive says so, and the rig cuts the set-point: the carriage
        # stops 202 mm back, 98 mm short of the end stop. Without the switches it hits it.
        plant={"cylinder": {"overtravel_switch_m": OVERTRAVEL_SWITCH_M}},
        max_backward_m=TRAVEL_BEHIND_M - 0.05,
    ),
    ESTOP,
    dataclasses.replace(ESTOP, name="canopen: its enable chain opens mid-hold", protocol="canopen"),
    FaultCase(
        "its own speed limit below the set-point",
        {"setpoint_limit_m_s": 0.4},
        status="aborted",
        reason="the drive applies +0.4000 m/s of the",
        identified=False,
    ),
    SCALING,
    dataclasses.replace(
        SCALING, name="canopen: its axis runs at 3 times its set-point", protocol="canopen"
    ),
    SCALING_SATURATED,
    dataclasses.replace(
        SCALING_SATURATED, name="canopen: 3 times its set-point, saturated", protocol="canopen"
    ),
    FaultCase(
        "velocity feedback dead (tacho unplugged)",
        {"dead_feedback": True},
        status="aborted",
        reason="does not follow its command",
        identified=False,
        rest_confirmed=False,
        max_travel_m=0.3,  # 227 mm with the check; without it the travel budget, 4.5 m
    ),
    FROZEN,
    FROZEN_ON_RAMP,
    PUMP_LOST,
    dataclasses.replace(PUMP_LOST, name="canopen: its pump stops mid-hold", protocol="canopen"),
    dataclasses.replace(
        FROZEN_ON_RAMP, name="canopen: velocity feedback frozen on the ramp", protocol="canopen"
    ),
    dataclasses.replace(
        FROZEN, name="canopen: velocity feedback frozen mid-hold", protocol="canopen"
    ),
    FaultCase("canopen: none", protocol="canopen"),
    FaultCase(
        "canopen: heartbeat lost mid-ramp",
        {"heartbeat_stop_at_s": MID_RAMP_S},
        status="aborted",
        reason="heartbeat lost",
        identified=False,
        onset_s=MID_RAMP_S,
        # 3 periods of 100 ms after the last heartbeat, which came up to a period before.
        max_detect_cycles=61,
        protocol="canopen",
    ),
    FaultCase(
        "canopen: drive goes to NMT Stopped mid-ramp",
        {"nmt_stop_at_s": MID_RAMP_S},
        status="aborted",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=WATCHDOG_CYCLES + 1,
        rest_confirmed=False,
        protocol="canopen",
    ),
    FaultCase(
        "canopen: EMCY 0x5000",
        {"emergency_at_s": MID_RAMP_S, "emergency_code": 0x5000},
        status="aborted",
        reason="0x5000",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=2,
        protocol="canopen",
    ),
    FaultCase(
        "canopen: boots with an EMCY it keeps",
        {"boot_emergency_code": 0x5000},
        status="aborted",
        reason="emergency 0x5000 (device hardware, detail 0) before the run and has not reset it",
        identified=False,
        commanded=False,
        protocol="canopen",
    ),
    FaultCase(
        "canopen: SDO abort on the heartbeat write",
        {"sdo_abort_index": 0x1017},
        status="aborted",
        reason="SDO abort 0x08000020",
        identified=False,
        commanded=False,
        protocol="canopen",
    ),
    FaultCase(
        "canopen: the rig's commands stop, its SYNC goes on",
        status="aborted",
        reason="emergency 0x8250 (RPDO timeout, detail",
        identified=False,
        onset_s=MID_RAMP_S,
        max_detect_cycles=DEADLINE_CYCLES + 2,
        disabled_last=False,
        protocol="canopen",
        drive={"command_deadline_ms": round(1000 * DEADLINE_CYCLES * CYCLE_S)},
        commands_stop_after=round(MID_RAMP_S / CYCLE_S),
    ),
    FaultCase(
        "canopen: TPDO of the wrong length, foreign node",
        {"foreign_frames_per_cycle": 10},
        rejected=("foreign", "dlc"),
        protocol="canopen",
    ),
    FaultCase(
        "canopen: a second node on the bus",
        rejected=("foreign",),
        inject="second node",
        protocol="canopen",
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


# -- what crossed the bus ------------------------------------------------------------------


@dataclass
class Audit:
    """The rig's commands and the drive's feedback as an outside observer decodes them."""

    last_command: tuple[bool, float] | None
    """(Enable, setpoint) of the last command frame."""
    peak_setpoint_m_s: float
    before_disable_m_s: list[float]
    """Measured velocities of the feedback received in the REST_CYCLES command cycles before
    the first disable that follows the last enabled command."""
    ever_enabled: bool = False
    """Any command frame with Enable high."""
    last_m_s: list[float] = field(default_factory=list)
    """Measured velocities of the last REST_CYCLES feedback frames."""

    @property
    def disabled_at_zero(self) -> bool:
        return self.last_command is not None and self.last_command == (False, 0.0)

    def rested(self, band_m_s: float = REST_BAND_M_S) -> bool:
        """Inside the band all the last REST_CYCLES cycles, with feedback in half of them."""
        seen = self.before_disable_m_s
        return 2 * len(seen) >= REST_CYCLES and all(abs(v) <= band_m_s for v in seen)

    def rested_at_end(self, band_m_s: float = REST_BAND_M_S) -> bool:
        """Inside the band in the last REST_CYCLES feedback frames: a drive that stopped by
        itself, its disable never having reached it."""
        seen = self.last_m_s
        return len(seen) == REST_CYCLES and all(abs(v) <= band_m_s for v in seen)


def _dbc_frame(frame: can.Message) -> tuple[str, bool, float] | None:
    """('command', Enable, setpoint) or ('feedback', -, velocity), by the DBC alone."""
    if frame.is_extended_id or len(frame.data) != 8:
        return None
    if frame.arbitration_id == COMMAND.frame_id:
        s = COMMAND.decode(bytes(frame.data), decode_choices=False)
        return "command", bool(s["Enable"]), float(s["VelocitySetpoint"])
    if frame.arbitration_id == FEEDBACK.frame_id:
        s = FEEDBACK.decode(bytes(frame.data), decode_choices=False)
        return "feedback", False, float(s["MeasuredVelocity"])
    return None


def _canopen_frames() -> Callable[[can.Message], tuple[str, bool, float] | None]:
    """The same, by the canopen package and configs/drive.eds alone (node 1, the EDS's
    PDO maps; control word 0x0007 enables, 0x6300 in 0.1 mm/s, 0x6301 in um/s)."""
    network = canopen.Network()
    node = network.add_node(1, str(ROOT / "configs" / "drive.eds"))
    for pdo in (*node.rpdo.map.values(), *node.tpdo.map.values()):
        pdo.read(from_od=True)
    rpdo, tpdo = node.rpdo[1], node.tpdo[1]

    def decode(frame: can.Message) -> tuple[str, bool, float] | None:
        if frame.is_extended_id:
            return None
        for pdo, kind in ((rpdo, "command"), (tpdo, "feedback")):
            if frame.arbitration_id == pdo.cob_id and len(frame.data) == len(pdo.data):
                pdo.data = bytearray(frame.data)
                if kind == "command":
                    return kind, pdo[0x6040].raw & 0x7 == 0x7, pdo[0x6300].raw * 1e-4
                return kind, False, pdo[0x6301].raw * 1e-6
        return None

    return decode


def audit(frames: list[can.Message], protocol: str = "dbc") -> Audit:
    commands: list[tuple[int, bool, float]] = []
    feedback: list[tuple[int, float]] = []
    decode = _canopen_frames() if protocol == "canopen" else _dbc_frame
    for k, frame in enumerate(frames):
        seen = decode(frame)
        if seen is None:
            continue
        kind, enable, value = seen
        if kind == "command":
            commands.append((k, enable, value))
        else:
            feedback.append((k, value))
    if not commands:
        return Audit(None, 0.0, [])
    enabled = [j for j, (_, enable, _) in enumerate(commands) if enable]
    before: list[float] = []
    if enabled:
        after = range(enabled[-1] + 1, len(commands))
        disable = next((j for j in after if not commands[j][1]), len(commands))
        first = max(disable - REST_CYCLES, 0)
        lo = commands[first][0]
        hi = commands[disable][0] if disable < len(commands) else len(frames)
        before = [v for k, v in feedback if lo < k < hi]
    _, enable, setpoint = commands[-1]
    peak = max(abs(s) for _, _, s in commands)
    last = [v for _, v in feedback][-REST_CYCLES:]
    return Audit((enable, setpoint), peak, before, bool(enabled), last)


def _speeds(seen: Audit) -> str:
    v = seen.before_disable_m_s
    worst = max((abs(x) for x in v), default=float("nan"))
    return f"{len(v)} samples in the last {REST_CYCLES} cycles, largest |v| {worst:.3g} m/s"


def log_frames(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


class Tap:
    """The rig's bus as the rig sees it, recording every frame that crossed it in order;
    optionally refusing sends after ``send_fails_after`` frames, or raising on some
    ``recv`` calls."""

    def __init__(
        self,
        bus: can.BusABC,
        send_fails_after: int | None = None,
        recv_fails: range = range(0),
        commands_stop_after: int | None = None,
        command_id: int = 0,
    ) -> None:
        self._bus = bus
        self._send_left = send_fails_after
        self._recv_fails = recv_fails
        self._recv_calls = 0
        self._commands_left = commands_stop_after
        self._command_id = command_id
        self.frames: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._send_left is not None:
            self._send_left -= 1
            if self._send_left < 0:
                raise can.CanOperationError("Transmit buffer full (injected)")
        if self._commands_left is not None and msg.arbitration_id == self._command_id:
            self._commands_left -= 1
            if self._commands_left < 0:
                return  # never reaches the bus
        self._bus.send(msg, timeout)
        self.frames.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        call, self._recv_calls = self._recv_calls, self._recv_calls + 1
        if call in self._recv_fails:
            raise can.CanOperationError("bus-off (injected)")
        frame = self._bus.recv(timeout)
        if frame is not None:
            self.frames.append(frame)
        return frame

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


# -- run rows ------------------------------------------------------------------------------


def _toml(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else repr(value)


def bench_for(case: FaultCase, folder: Path, channel: str) -> BenchConfig:
    base = load_bench()
    plant = folder / "plant.toml"
    faults = "".join(f"{k} = {_toml(v)}\n" for k, v in case.faults.items())
    text = DEFAULT_PLANT.read_text()
    for section, values in case.plant.items():
        header = f"[{section}]\n"
        assert header in text, f"the default plant has no {header}"
        text = text.replace(header, header + "".join(f"{k} = {_toml(v)}\n"
                                                     for k, v in values.items()))  # fmt: skip
    plant.write_text(text + ("\n[faults]\n" + faults if faults else ""))
    settings = {
        "line_speeds_m_min": (LINE_SPEED_M_MIN,),
        "watchdog_cycles": WATCHDOG_CYCLES,
        "rest_band_m_s": REST_BAND_M_S,
        "rest_hold_s": REST_CYCLES * base.campaign.cycle_s,
    }
    campaign = dataclasses.replace(base.campaign, **(settings | case.campaign))
    return dataclasses.replace(
        base,
        bus=BusConfig(interface="virtual", channel=channel),
        plant=PlantRef(path=str(plant)),
        campaign=campaign,
        drive=DriveConfig(protocol=case.protocol, **case.drive),  # type: ignore[arg-type]
    )


@contextlib.contextmanager
def _injected(case: FaultCase, local: LocalDrive, channel: str) -> Iterator[Callable | None]:
    """The failure the case injects around the rig; yields the run's on_cycle hook."""
    if case.inject == "simulation raises":
        from plant_sim.hydraulic import PlantDivergedError

        pump, fired = local.pump, []

        def raising_pump(now_s: float) -> None:
            if now_s >= MID_RAMP_S and not fired:
                fired.append(now_s)
                raise PlantDivergedError("injected: the simulation produced NaN")
            pump(now_s)

        local.pump = raising_pump  # type: ignore[method-assign]
        try:
            yield None
        finally:  # the drive's own clock after the run is the drive's, not the injection's
            local.pump = pump  # type: ignore[method-assign]
    elif case.inject == "settling check raises":
        identify = rig.app.run.identify_record

        def raising(*args: Any, quick: bool = False, **kwargs: Any) -> Any:
            if quick:
                raise RuntimeError("injected: the settling check broke")
            return identify(*args, quick=quick, **kwargs)

        with mock.patch.object(rig.app.run, "identify_record", raising):
            yield None
    elif case.inject == "second master":
        with can.Bus(interface="virtual", channel=channel) as other:
            sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)

            def hook(driver: Any) -> None:
                # The rig's cycle k ends at drive time (k + 1) T: the SYNC lands in that cycle.
                if driver.cycle + 1 == round(MID_RAMP_S / driver.profile.cycle_s):
                    other.send(sync)

            yield hook
    elif case.inject == "second node":
        yield from _second_node(channel)
    else:
        yield None


def _second_node(channel: str) -> Iterator[Callable]:
    """Node 2, another CANopen drive on the same bus, started and answering every SYNC."""
    from plant_sim import Plant
    from plant_sim.canopen_node import CanopenDriveNode

    with can.Bus(interface="virtual", channel=channel) as bus:
        plant = Plant.from_toml(DEFAULT_PLANT)
        node_cfg = dataclasses.replace(plant.config.node, node_id=2)
        other = CanopenDriveNode(plant, Device.load(), node_cfg)
        start = can.Message(arbitration_id=0, data=bytes([0x01, 2]), is_extended_id=False)
        for frame in [*other.start(0.0), *other.on_frame(start, 0.0)]:
            bus.send(frame)

        def hook(driver: Any) -> None:
            now = driver.cycle * driver.profile.cycle_s
            while (frame := bus.recv(timeout=0.0)) is not None:
                for out in other.on_frame(frame, now):
                    bus.send(out)
            for out in other.poll(now):
                bus.send(out)

        yield hook


def run_case(case: FaultCase, folder: Path, channel: str | None = None) -> Row:
    folder.mkdir(parents=True, exist_ok=True)
    channel = channel or f"faults_{abs(hash(case.name))}"
    bench = bench_for(case, folder, channel)
    frame_log = _failing_log(case.log_fails_after) if case.log_fails_after else FrameLog
    with open_buses(bench) as (bus, local):
        assert local is not None
        command_id = 0x201 if case.protocol == "canopen" else COMMAND.frame_id
        tap = Tap(bus, case.send_fails_after, case.recv_fails or range(0),
                  case.commands_stop_after, command_id)  # fmt: skip
        positions: list[float] = []
        with _injected(case, local, channel) as hook:

            def watched(driver: Any) -> None:
                if driver.enabled or positions:
                    positions.append(local.node.plant.position_m)
                if hook is not None:
                    hook(driver)

            (speed,) = bench.campaign.line_speeds_m_min
            run = run_one(bench, speed, 1, folder / "run", tap, local=local,
                          frame_log=frame_log, on_cycle=watched,
                          travel_m=travel_budget_m(bench))  # fmt: skip
        drive = _drive_state(local, bench.campaign.cycle_s, run)
    backward = max(0.0, positions[0] - min(positions)) if positions else 0.0
    forward = max(0.0, max(positions) - positions[0]) if positions else 0.0
    seen = audit(tap.frames, case.protocol)
    return _check(case, run, drive, seen, bench.campaign.cycle_s, backward, forward)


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


def _check(
    case: FaultCase,
    run: RunResult,
    drive: str,
    seen: Audit,
    cycle_s: float,
    backward_m: float,
    forward_m: float,
) -> Row:
    c = run.counters
    why: list[str] = []
    if case.max_travel_m is not None and forward_m > case.max_travel_m:
        why.append(f"the carriage went {forward_m * 1e3:.0f} mm, limit "
                   f"{case.max_travel_m * 1e3:.0f} mm")  # fmt: skip
    if case.max_backward_m is not None and backward_m > case.max_backward_m + 1e-4:
        why.append(f"the carriage went {backward_m * 1e3:.0f} mm the wrong way, limit "
                   f"{case.max_backward_m * 1e3:.0f} mm")  # fmt: skip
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
    if not case.commanded:
        if seen.ever_enabled or seen.peak_setpoint_m_s != 0.0:
            why.append(f"the drive was commanded: enabled {seen.ever_enabled}, peak set-point "
                       f"{seen.peak_setpoint_m_s:g} m/s")  # fmt: skip
    elif not case.ramped and seen.peak_setpoint_m_s != 0.0:
        why.append(f"ramped: peak set-point {seen.peak_setpoint_m_s:g} m/s")
    elif case.disabled_last and not seen.disabled_at_zero:
        why.append(f"last command on the bus {seen.last_command}, not (Enable low, 0)")
    stopped_itself = case.commands_stop_after is not None
    if case.commanded and case.rest_confirmed and stopped_itself and not seen.rested_at_end():
        why.append(f"the drive did not stop by itself: last speeds {seen.last_m_s[-3:]}")
    elif case.commanded and case.rest_confirmed and not stopped_itself and not seen.rested():
        why.append(f"not at rest before the disable: {_speeds(seen)}")
    said = ("did not come to rest", "not confirmed")
    if not case.rest_confirmed and not any(w in run.outcome.reason for w in said):
        why.append("the run does not say that the rest was not confirmed")
    detected = _detected(case, c, cycle_s)
    if case.max_detect_cycles is not None:
        n = _detect_cycles(case, c, cycle_s)
        if n is None or n > case.max_detect_cycles:
            why.append(f"detected after {n} cycles, limit {case.max_detect_cycles}")
    kept = len(log_frames(run.folder / "frames.blf"))
    if kept != c["log_written"]:
        why.append(f"{c['log_written']} frames logged, {kept} read back")
    rest = (
        "rest seen"
        if seen.rested() or (stopped_itself and seen.rested_at_end())
        else ("rest not seen")
    )
    return Row(case.name, detected, f"{drive}; {rest}", kept, c["log_written"], c["received"],
               run.outcome.status, run.outcome.reason, not why, why)  # fmt: skip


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
        f"{'fault':<52}{'detected':<22}{'drive at end':<36}{'kept/logged/recv':<18}"
        f"{'status':<20}held"
    )
    lines = [head]
    for r in rows:
        frames = f"{r.frames_kept}/{r.frames_logged}/{r.frames_received}"
        lines.append(
            f"{r.fault[:51]:<52}{r.detected[:21]:<22}{r.drive[:35]:<36}{frames:<18}"
            f"{r.status[:19]:<20}{'yes' if r.held else 'NO: ' + '; '.join(r.why)}"
        )
    return "\n".join(lines)


# -- process rows: rig as a user runs it -----------------------------------------------------


def rig_command(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())", *args]


def _bench_file(folder: Path, channel: str, extra: str = "", plant: Path = DEFAULT_PLANT) -> Path:
    bench = folder / "bench.toml"
    bench.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n[plant]\npath = "{plant}"\n'
        f"[campaign]\n{extra}"
    )
    return bench


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists():
            return True
        time.sleep(0.02)
    return path.exists()


def _stderr_is_one_line_errors(stderr: str, why: list[str]) -> None:
    lines = [line for line in stderr.splitlines() if line.strip()]
    one_line = ("error: ", "warning: ")  # a warning: the history could not be written either
    if "Traceback" in stderr or not lines or not all(ln.startswith(one_line) for ln in lines):
        why.append(f"stderr is not one-line errors: {stderr.strip()[-300:]!r}")


def _process_row(fault: str, detected: str, drive: str, frames: int, status: str,
                 reason: str, why: list[str]) -> Row:  # fmt: skip
    return Row(fault, detected, drive, frames, frames, frames, status, reason, not why, why)


def _start_campaign(folder: Path, channel: str, extra: str = "") -> tuple[subprocess.Popen, Path]:
    """``rig campaign`` in a subprocess: realtime, 30 and 45 m/min, into ``folder/out/c``."""
    folder.mkdir(parents=True, exist_ok=True)
    speeds = "line_speeds_m_min = [30.0, 45.0]\nclock = 'realtime'\n"
    bench = _bench_file(folder, channel, speeds + extra)
    out = folder / "out"
    proc = subprocess.Popen(
        rig_command("campaign", str(bench), "--out", str(out), "--name", "c", "--quiet"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, out


SIGNAL_DELAYS_S = (0.9, 1.3, 1.8)
"""After the run's frame log appears: boot 0.2 s, arm, hold 0.5 s, into the ramp. A loaded
machine's realtime loop runs late and may not be ramping yet: the row is tried again later
(still inside the first run's hold), and only for that (every other check of each try
counts)."""
NOT_MOVING = "the drive was not moving when the signal came"


def run_signal(folder: Path, sig: signal.Signals, every_s: float | None = None) -> Row:
    """SIGTERM or SIGHUP mid-ramp of a realtime campaign: the rig brings the drive to rest,
    writes the run, and exits 128 + N; the frame log shows the rest and the disable.
    ``every_s``: the signal again at that interval until the rig exits (an impatient
    operator, a supervisor's retries): each one lands in some wait of the stop's ramp-down,
    its files or its exit, and none may hang it or change how it ends."""
    for attempt, delay_s in enumerate(SIGNAL_DELAYS_S):
        row = _signal_once(folder / f"try{attempt}", sig, every_s, delay_s)
        if row.why != [NOT_MOVING]:
            return row
    return row


def _signal_once(folder: Path, sig: signal.Signals, every_s: float | None, delay_s: float) -> Row:
    proc, out = _start_campaign(folder, f"signal_{sig.name}_{every_s}_{delay_s}")
    why: list[str] = []
    run = out / "c" / "01_30mpm"
    repeating = threading.Event()
    if _wait_for(run / "frames.blf", proc):
        time.sleep(delay_s)
        proc.send_signal(sig)
        if every_s is not None:
            threading.Thread(target=_signal_until_exit, args=(proc, sig, every_s, repeating),
                             daemon=True).start()  # fmt: skip
    try:
        _, stderr = proc.communicate(timeout=PROCESS_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, stderr = proc.communicate()
        why.append("did not end in time")
    if every_s is not None and not repeating.is_set():
        why.append("the repeated signals never started")
    # A repeated signal that comes once the CLI has put the default handler back, as the
    # interpreter exits with everything written, ends the process by the signal itself:
    # the shell's $? is 128 + N either way.
    exits = (128 + sig,) if every_s is None else (128 + sig, -sig)
    if proc.returncode not in exits:
        why.append(f"exit {proc.returncode}, expected {128 + sig}")
    try:
        json.loads((out / "c" / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        why.append(f"summary.json: {exc}")
    _stderr_is_one_line_errors(stderr, why)
    doc = _result(run, why)
    if doc and f"stopped by {sig.name}" not in doc.get("reason", ""):
        why.append(f"reason {doc.get('reason')!r}")
    if (out / "c" / "02_45mpm").exists():
        why.append("the second run started after the signal")
    frames = log_frames(run / "frames.blf") if (run / "frames.blf").exists() else []
    seen = audit(frames)
    if seen.peak_setpoint_m_s <= 0:
        why.append(NOT_MOVING)
    if not seen.disabled_at_zero:
        why.append(f"last command {seen.last_command}")
    if not seen.rested():
        why.append(f"not at rest before the disable: {_speeds(seen)}")
    again = "" if every_s is None else f", again every {1e3 * every_s:g} ms"
    return _process_row(f"{sig.name} mid-ramp{again}", f"exit {proc.returncode}",
                        "rest seen, disabled" if seen.rested() else "rest NOT seen",
                        len(frames), doc.get("status", "-") if doc else "-",
                        doc.get("reason", "") if doc else "", why)  # fmt: skip


def _signal_until_exit(proc: subprocess.Popen, sig: signal.Signals, every_s: float,
                       started: threading.Event) -> None:  # fmt: skip
    started.set()
    with contextlib.suppress(ProcessLookupError):
        while proc.poll() is None:
            proc.send_signal(sig)
            time.sleep(every_s)


def _result(run: Path, why: list[str]) -> dict[str, Any] | None:
    try:
        return json.loads((run / "result.json").read_text())
    except (OSError, ValueError) as exc:
        why.append(f"{run.name}/result.json: {exc}")
        return None


def run_second_rig(folder: Path) -> Row:
    """A second ``rig campaign --resume`` on a folder whose campaign is running: refused in
    one line (exit 1); the first rig finishes untouched."""
    first, out = _start_campaign(folder, "second_rig")
    why: list[str] = []
    if not _wait_for(out / "c" / "01_30mpm" / "frames.blf", first):
        why.append("the first rig did not start its run")
    second = subprocess.run(
        rig_command("campaign", "--resume", str(out / "c"), "--quiet"),
        capture_output=True,
        text=True,
        timeout=PROCESS_TIMEOUT_S,
    )
    if second.returncode != 1 or "another rig (pid" not in second.stderr:
        why.append(f"second rig: exit {second.returncode}, {second.stderr.strip()[-200:]!r}")
    _stderr_is_one_line_errors(second.stderr, why)
    try:
        first.communicate(timeout=PROCESS_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        first.kill()
        why.append("the first rig did not finish")
    if first.returncode != 0:
        why.append(f"first rig: exit {first.returncode}")
    summary = out / "c" / "summary.json"
    statuses = _statuses(summary)
    if statuses != ["ok", "ok"]:
        why.append(f"first rig's runs: {statuses}")
    if list((out / "c").glob("*.interrupted*")):
        why.append("a run folder was set aside")
    return _process_row("second rig on the campaign folder", f"exit {second.returncode}",
                        "first rig unaffected", 0, "refused", second.stderr.strip()[:80],
                        why)  # fmt: skip


def _statuses(summary: Path) -> list[str]:
    if not summary.exists():
        return []
    return [r["status"] for r in json.loads(summary.read_text())["runs"]]


def small_disk(size_kib: int, argv: list[str], copy_to: Path, timeout_s: float) -> tuple[int, str]:
    """Run ``argv`` with its working folder on a tmpfs of ``size_kib`` (a private mount
    namespace), then copy what it wrote to ``copy_to``; (exit code, stderr). Exit 97: no
    tmpfs could be mounted here."""
    mount_point = Path(tempfile.mkdtemp(prefix="ramprig-disk-"))
    script = (
        'mount -t tmpfs -o size="$3"k ramprig-full "$1" || exit 97; mnt="$1"; copy="$2"; '
        'shift 3; cd "$mnt"; "$@"; rc=$?; cp -a "$mnt/." "$copy/"; exit $rc'
    )
    prefix = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-rm"]
    cmd = [*prefix, "sh", "-c", script, "sh", str(mount_point), str(copy_to), str(size_kib), *argv]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        return -1, f"timed out after {timeout_s:g} s: {exc.stderr or ''}"
    finally:
        shutil.rmtree(mount_point, ignore_errors=True)
    return done.returncode, done.stderr


DISK_SIZES_KIB = (64, 120, 260, 400)
"""No room for even the first run's files; full mid-run 1; full mid-run 4; every run fits
but the recording does not (with max_record_s = 5: 100 KiB set aside per run)."""


def run_disk_full(folder: Path, size_kib: int) -> Row:
    """A campaign on a disk of ``size_kib``: it never hangs, ends with exit 1 and one-line
    errors, every run it started says how it ended, every drive was brought to rest."""
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / "written"
    copy.mkdir(exist_ok=True)
    bench = _bench_file(folder, f"disk_{size_kib}", "max_record_s = 5.0\n")
    if shutil.which("unshare") is None:
        return _process_row(f"disk full ({size_kib} KiB)", "-", "-", 0, "skipped", "",
                            ["no unshare(1) here"])  # fmt: skip
    start = time.monotonic()
    code, stderr = small_disk(size_kib, rig_command("campaign", str(bench), "--out", "logs",
                              "--name", "c", "--quiet"), copy, PROCESS_TIMEOUT_S)  # fmt: skip
    elapsed = time.monotonic() - start
    why: list[str] = []
    if code == 97:
        why.append(f"no tmpfs could be mounted: {stderr.strip()[-200:]}")
        return _process_row(f"disk full ({size_kib} KiB)", "-", "-", 0, "-", "", why)
    if code != 1:
        why.append(f"exit {code}, expected 1")
    _stderr_is_one_line_errors(stderr, why)
    campaign = copy / "logs" / "c"
    runs = sorted(p for p in campaign.glob("0*") if p.is_dir()) if campaign.exists() else []
    statuses = []
    for run in runs:
        doc = _result(run, why)
        if doc is None:
            continue
        statuses.append(doc["status"])
        motion = doc.get("motion") or {}
        if motion.get("commanded_m", 0) > 0 and not motion.get("rest_confirmed"):
            why.append(f"{run.name}: the drive's rest was not confirmed")
        if (run / ".reserve").exists():
            why.append(f"{run.name}: the space reserve was left behind")
    leftovers = [p.name for p in campaign.rglob(".*.*")] if campaign.exists() else []
    if leftovers:
        why.append(f"temporary files left: {leftovers}")
    rrd = campaign / "campaign.rrd"
    if rrd.exists():
        from rerun.chunk import RrdReader

        try:
            RrdReader(str(rrd)).store()
        except Exception as exc:
            why.append(f"campaign.rrd unreadable: {exc}")
    last = stderr.strip().splitlines()[-1] if stderr.strip() else ""
    counts = ", ".join(f"{statuses.count(s)} {s}" for s in ("ok", "aborted") if s in statuses)
    return _process_row(f"disk full ({size_kib} KiB)", f"{elapsed:.0f} s, exit {code}",
                        f"{len(runs)} runs, rest confirmed", 0, counts or "no run",
                        last[:90], why)  # fmt: skip


def run_halted_resume(folder: Path) -> Row:
    """A campaign the rig halted itself (the feedback froze on the ramp: the run aborted,
    its rest unconfirmed) resumes only acknowledged: its error line says how, a plain
    --resume is refused in one line (exit 1) with nothing touched, and --acknowledge runs
    the next line speed (which aborts again on the same fault, its drive brought to rest)."""
    folder.mkdir(parents=True, exist_ok=True)
    plant = folder / "plant.toml"
    plant.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\nfrozen_feedback_at_s = 0.8\n")
    speeds = "line_speeds_m_min = [30.0, 60.0]\nreport = false\n"
    bench = _bench_file(folder, f"halted_{folder.name}", speeds, plant)
    out = folder / "out"
    campaign = out / "c"
    why: list[str] = []
    code, err = _quiet_main(["campaign", str(bench), "--out", str(out), "--name", "c",
                             "--no-history"])  # fmt: skip
    hint = f"rig campaign --resume {campaign} --acknowledge runs the 1 line speed(s) left"
    cause = "error: the campaign stopped after the 30 m/min run (underspeed): the drive's rest"
    if code != 1 or not err.strip().endswith(hint) or cause not in err:
        why.append(f"the halted campaign: exit {code}, {err.strip()[-160:]!r}")
    kept = _campaign_files(campaign)
    code, err = _quiet_main(["campaign", "--resume", str(campaign), "--quiet"])
    if code != 1 or "the rig halted this campaign" not in err or "--acknowledge" not in err:
        why.append(f"plain resume: exit {code}, {err.strip()!r}")
    if err.count("\n") != 1:
        why.append("the refusal is not one line")
    if _campaign_files(campaign) != kept or (campaign / "02_60mpm").exists():
        why.append("the refused resume touched the campaign")
    refused = err.strip()
    code, err = _quiet_main(["campaign", "--resume", str(campaign), "--acknowledge"])
    if not err.startswith("resuming past the rig's halt, acknowledged: "):
        why.append(f"acknowledged resume did not say so: {err.strip()[:120]!r}")
    doc = _result(campaign / "02_60mpm", why) or {}
    if doc.get("status") != "aborted" or not (doc.get("motion") or {}).get("commanded_m"):
        why.append(f"acknowledged resume: 60 m/min {doc.get('status')}, {doc.get('reason')!r}")
    return _process_row("resume after the rig's own halt", "refused, exit 1",
                        "runs on --acknowledge", 0, "refused", refused[:80], why)  # fmt: skip


def run_failed_resume(folder: Path) -> Row:
    """A resume that finds a damaged finished run names it in one line and changes
    nothing: the summary and the recording stay byte for byte."""
    folder.mkdir(parents=True, exist_ok=True)
    plant = folder / "plant.toml"
    plant.write_text('kind = "linear"\na = [1.0, 0.2, 0.01]\n')
    bench = _bench_file(folder, "failed_resume", "line_speeds_m_min = [30.0, 45.0, 60.0]\n",
                        plant)  # fmt: skip
    out = folder / "out"
    why: list[str] = []
    code = _quiet_main(["campaign", str(bench), "--out", str(out), "--name", "c", "--quiet"])[0]
    if code != 0:
        why.append(f"the campaign: exit {code}")
    campaign = out / "c"
    # The third run "was killed": no result.json; the second is damaged.
    (campaign / "03_60mpm" / "result.json").unlink()
    damaged = campaign / "02_45mpm" / "result.json"
    doc = json.loads(damaged.read_text())
    del doc["status"]
    damaged.write_text(json.dumps(doc))
    kept = _campaign_files(campaign)
    code, err = _quiet_main(["campaign", "--resume", str(campaign), "--quiet"])
    if code != 2 or "02_45mpm" not in err or "damaged finished run" not in err:
        why.append(f"resume: exit {code}, {err.strip()!r}")
    if err.count("\n") != 1:
        why.append("not one line")
    now = _campaign_files(campaign)
    why += [f"{name} changed" for name, data in kept.items() if now[name] != data]
    if (campaign / "03_60mpm.interrupted").exists():
        why.append("the unfinished run was set aside although nothing ran")
    snapshot = campaign / "campaign.json"
    snapshot.write_text("{not json")
    code, err = _quiet_main(["campaign", "--resume", str(campaign), "--quiet"])
    if code != 2 or "unreadable campaign snapshot" not in err or err.count("\n") != 1:
        why.append(f"malformed snapshot: exit {code}, {err.strip()!r}")
    return _process_row("resume finds a damaged finished run", "named, exit 2",
                        "nothing ran", 0, "refused", err.strip()[:80], why)  # fmt: skip


def _campaign_files(campaign: Path) -> dict[str, bytes]:
    """What a refused or failed resume must leave byte for byte."""
    return {n: (campaign / n).read_bytes() for n in ("summary.json", "summary.csv", "campaign.rrd")}


def _quiet_main(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def run_refusals(folder: Path) -> list[Row]:
    """Refused before any frame: a negative line speed, a run longer than the travel, and
    a second master heard while listening. Nothing is sent, no campaign folder is made."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    out = folder / "out"
    for fault, argv, expect in (
        ("negative line speed", ["run", "--line-speed", "-30"], "line speed is > 0"),
        ("run longer than the travel", ["run", "--line-speed", "90",
         str(_bench_file(folder, "travel", "travel_m = 1.5\n"))], "needs at least"),
    ):  # fmt: skip
        why: list[str] = []
        code, err = _quiet_main([*argv, "--out", str(out), "--quiet"])
        if code != 2 or expect not in err or err.count("\n") != 1:
            why.append(f"exit {code}, {err.strip()!r}")
        if out.exists():
            why.append("a campaign folder was made")
        rows.append(_process_row(fault, "before any frame", "untouched", 0, "refused",
                                 err.strip()[:80], why))  # fmt: skip
    rows.append(_second_master_before_start(folder))
    return rows


def _second_master_before_start(folder: Path) -> Row:
    channel = "second_master_before"
    bench = load_bench()
    bench = dataclasses.replace(
        bench,
        bus=BusConfig(interface="virtual", channel=channel),
        campaign=dataclasses.replace(bench.campaign, line_speeds_m_min=(30.0,)),
    )
    why: list[str] = []
    heard: list[can.Message] = []
    stop = threading.Event()
    with can.Bus(interface="virtual", channel=channel) as other:

        def master() -> None:
            sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
            while not stop.is_set():
                other.send(sync)
                while (frame := other.recv(timeout=0.005)) is not None:
                    heard.append(frame)

        thread = threading.Thread(target=master)
        thread.start()
        try:
            run_campaign(bench, folder / "out2", progress=None)
            why.append("the campaign ran")
        except Exception as exc:
            message = str(exc)
            if "another master is on the bus" not in message:
                why.append(f"{type(exc).__name__}: {message}")
        finally:
            stop.set()
            thread.join()
    commands = [f for f in heard if f.arbitration_id == COMMAND.frame_id]
    if commands:
        why.append(f"the rig sent {len(commands)} commands")
    if (folder / "out2").exists():
        why.append("a campaign folder was made")
    return _process_row("second master on the bus at the start", "while listening",
                        "untouched", len(heard), "refused", "another master is on the bus",
                        why)  # fmt: skip


def run_sigkill(folder: Path) -> Row:
    """The rig process killed (SIGKILL) in its second run, then ``--resume``: the first run
    must stay untouched, the killed run's frames readable, and the campaign complete."""
    proc, out = _start_campaign(folder, "sigkill", "hold_before_s = 0.2\n")
    first = out / "c" / "01_30mpm" / "result.json"
    _wait_for(out / "c" / "02_45mpm" / "frames.blf", proc, PROCESS_TIMEOUT_S)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    why: list[str] = []
    before = first.read_bytes() if first.exists() else b""
    killed = out / "c" / "02_45mpm" / "frames.blf"
    kept = len(log_frames(killed)) if killed.exists() else 0
    if not kept:
        why.append("no frames from the killed run")
    resumed = subprocess.run(
        rig_command("campaign", "--resume", str(out / "c"), "--quiet"),
        capture_output=True,
        text=True,
        timeout=PROCESS_TIMEOUT_S,
    )
    if resumed.returncode != 0:
        why.append(f"--resume exit {resumed.returncode}: {resumed.stderr.strip()[-200:]}")
    if not before or first.read_bytes() != before:
        why.append("the finished run changed")
    statuses = _statuses(out / "c" / "summary.json")
    if statuses != ["ok", "ok"]:
        why.append(f"after --resume: {statuses}")
    interrupted = out / "c" / "02_45mpm.interrupted" / "frames.blf"
    if not interrupted.exists() or len(log_frames(interrupted)) != kept:
        why.append("the killed run's frames were not kept aside")
    return _process_row("rig killed (SIGKILL), --resume", "process gone", "own timeout", kept,
                        "resumed" if not why else "broken", "", why)  # fmt: skip


def run_process_rows(out: Path) -> list[Row]:
    rows = [
        run_signal(out / "sigterm", signal.SIGTERM),
        run_signal(out / "sighup", signal.SIGHUP),
        run_signal(out / "sigterm_again", signal.SIGTERM, every_s=SIGNAL_AGAIN_S),
    ]
    rows.append(run_second_rig(out / "second_rig"))
    rows += [run_disk_full(out / f"disk_{s}", s) for s in DISK_SIZES_KIB]
    rows.append(run_failed_resume(out / "failed_resume"))
    rows.append(run_halted_resume(out / "halted_resume"))
    rows += run_refusals(out / "refusals")
    rows.append(run_sigkill(out / "sigkill"))
    return rows
