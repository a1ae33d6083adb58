"""The rig's side of the CAN contract (``ramprig_configs.contract``), never plant_sim's code.

The DBC is the contract: a real drive implements it without any of this project's code, so
the rig reads it with cantools as an outside party would, and takes every size, scale, range
and protocol value from it. E2E-protected messages carry an AUTOSAR profile 2 CRC and an
alive counter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import can

from ramprig_configs.contract import Contract
from ramprig_configs.e2e import apply_profile2_crc, check_profile2_crc
from ramprig_configs.emergency import emergency_name


class Rejected(Enum):
    """Why a received frame is not used: each is counted separately."""

    FOREIGN = "foreign"  # not one of the drive's frames: another node, unknown id
    DLC = "dlc"
    CRC = "crc"
    COUNTER = "counter"


class Feedback(NamedTuple):
    """A named tuple: immutable, and made in a third of a frozen dataclass's time (one a
    cycle)."""

    cycle: int
    velocity_m_s: float
    setpoint_echo_m_s: float
    enabled: bool
    saturated: bool
    fault: bool
    command_valid: bool
    counter: int | None
    """The alive counter; None for a protocol without one (CANopen PDOs)."""


@dataclass(frozen=True)
class Heartbeat:
    nmt_state: int


@dataclass(frozen=True)
class Emergency:
    error_code: int
    detail: int
    name: str = ""
    """The code in words (``ramprig_configs.emergency``), as the codec's protocol names it."""

    def text(self) -> str:
        named = f"{self.name}, " if self.name else ""
        return f"emergency 0x{self.error_code:04X} ({named}detail {self.detail})"


Event = Feedback | Heartbeat | Emergency


def other_heartbeat(
    frame: can.Message, base_id: int | None, own_node: int, length: int
) -> tuple[int, int] | None:
    """``frame`` as another node's heartbeat at ``base_id`` + node id: (node, NMT state).
    What a rig that hears nothing of its drive tells its user: a drive at another node id."""
    if base_id is None or frame.is_extended_id or frame.is_remote_frame or frame.is_error_frame:
        return None
    node = frame.arbitration_id - base_id
    if not 1 <= node <= 127 or node == own_node or len(frame.data) != length:
        return None
    return node, frame.data[0] & 0x7F


class RigCodec:
    def __init__(self, node_id: int = 1, contract: Contract | None = None) -> None:
        self.contract = contract if contract is not None else Contract.load()
        c = self.contract
        self.node_id = node_id
        self.command_id = c.frame_id("command", node_id)
        self.feedback_id = c.frame_id("feedback", node_id)
        self.heartbeat_id = c.frame_id("heartbeat", node_id)
        self.emergency_id = c.frame_id("emergency", node_id)
        self.sync_id = c.frame_id("sync", node_id)
        self.nmt_id = c.frame_id("nmt", node_id)
        self._command = c.message("command")
        self._feedback = c.message("feedback")
        self._heartbeat = c.message("heartbeat")
        self._emergency = c.message("emergency")
        self._names = c.choices("emergency", "ErrorCode")
        """The DBC's names of its EMCY codes (its value table), before CiA 301's."""
        self._nmt = c.message("nmt")
        self._setpoint = c.field("command", "VelocitySetpoint")
        self._command_protected = c.protected("command")
        self._feedback_protected = c.protected("feedback")
        self._command_counter_modulo = (
            c.field("command", "AliveCounter").modulo if self._command_protected else 1
        )
        self.command_cycle_modulo = _modulo(c, "command")
        """Commands carry their cycle in this many values (1: none, they count in order)."""
        self.feedback_cycle_modulo = _modulo(c, "feedback")
        """Feedback echoes the command's cycle in this many values (1: none, it answers the
        latest SYNC)."""
        self._reset = c.value("nmt", "Command", "ResetNode", 0x81)
        self.nmt_boot_up = c.value("heartbeat", "NmtState", "BootUp", 0)
        self.nmt_operational = c.value("heartbeat", "NmtState", "Operational", 5)
        self._command_counter = 0
        self._own_ids = frozenset((self.command_id, self.sync_id, self.nmt_id))
        self._events = {
            self.feedback_id: self._feedback,
            self.heartbeat_id: self._heartbeat,
            self.emergency_id: self._emergency,
        }
        scoped = c.frame_id("heartbeat", 2) != c.frame_id("heartbeat", 1)
        self._heartbeat_base = c.frame_id("heartbeat", 1) - 1 if scoped else None
        """Node n's heartbeat is at this id + n (CiA 301's 0x700), or one id for all."""
        self._command_data_id = c.data_id("command")
        self._feedback_data_id = c.data_id("feedback")

    @property
    def heartbeat_period_s(self) -> float | None:
        """The drive's heartbeat period (the DBC's cycle time), None if it has none."""
        return self.contract.cycle_time_s("heartbeat")

    @property
    def setpoint_resolution_m_s(self) -> float:
        return self._setpoint.scale

    def quantise(self, setpoint_m_s: float) -> float:
        """What the frame carries: the setpoint at the DBC's resolution."""
        return self._setpoint.quantise(setpoint_m_s)

    # -- sending ------------------------------------------------------------------------

    def command(self, setpoint_m_s: float, enable: bool, cycle: int) -> can.Message:
        self._command_counter = (self._command_counter + 1) % self._command_counter_modulo
        data = self.contract.encode(
            "command",
            {
                "CRC": 0,
                "AliveCounter": self._command_counter,
                "Enable": int(enable),
                "VelocitySetpoint": self.quantise(setpoint_m_s),
                "Cycle": cycle % self.command_cycle_modulo,
            },
        )
        if self._command_protected:
            data = apply_profile2_crc(data, self._command_data_id)
        return can.Message(arbitration_id=self.command_id, data=data, is_extended_id=False)

    def sync(self) -> can.Message:
        return can.Message(arbitration_id=self.sync_id, data=b"", is_extended_id=False)

    def reset_node(self) -> can.Message:
        """CANopen NMT reset node for our drive: it restarts as at power-on."""
        data = self.contract.encode("nmt", {"Command": self._reset, "NodeId": self.node_id})
        return can.Message(arbitration_id=self.nmt_id, data=data, is_extended_id=False)

    @property
    def cycle_payload_bytes(self) -> tuple[int, ...]:
        """The data bytes of each frame of one cycle: SYNC, command, feedback."""
        return (0, self._command.length, self._feedback.length)

    def heard_node(self, frame: can.Message) -> tuple[int, int] | None:
        """Another node's heartbeat in this protocol's layout: its node id and NMT state."""
        return other_heartbeat(frame, self._heartbeat_base, self.node_id, self._heartbeat.length)

    def is_master_frame(self, frame: can.Message) -> bool:
        """SYNC, NMT or this node's command: frames only a bus master sends."""
        return not frame.is_extended_id and frame.arbitration_id in self._own_ids

    def is_release(self, frame: can.Message) -> bool:
        """The rig releases only a CANopen drive after a run (its deadline): this drive's
        NMT frames from the rig are resets."""
        return False

    def is_reset(self, frame: can.Message) -> bool:
        """One of our NMT resets, read back from a log."""
        if frame.arbitration_id != self.nmt_id or frame.is_extended_id:
            return False
        if len(frame.data) != self._nmt.length:
            return False
        s = self.contract.decode("nmt", bytes(frame.data))
        return s["Command"] == self._reset and s["NodeId"] in (0, self.node_id)

    # -- receiving ----------------------------------------------------------------------

    def decode(self, frame: can.Message) -> Event | Rejected | None:
        """The drive's event, the reason it is rejected, or None for frames that are part of
        the protocol but not the drive's (our own commands and SYNCs echoed)."""
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return Rejected.FOREIGN
        fid = frame.arbitration_id
        if fid in self._own_ids:
            return None
        msg = self._events.get(fid)
        if msg is None:
            return Rejected.FOREIGN
        data = bytes(frame.data)
        if len(data) != msg.length:
            return Rejected.DLC
        c = self.contract
        if msg is self._heartbeat:
            return Heartbeat(int(c.decode("heartbeat", data)["NmtState"]))
        if msg is self._emergency:
            s = c.decode("emergency", data)
            code = int(s["ErrorCode"])
            return Emergency(code, int(s.get("FaultDetail", 0)), emergency_name(code, self._names))
        if self._feedback_protected and not check_profile2_crc(data, self._feedback_data_id):
            return Rejected.CRC
        s = c.decode("feedback", data)
        counter = s.get("AliveCounter") if self._feedback_protected else None
        return Feedback(
            cycle=int(s.get("Cycle", 0)),
            velocity_m_s=float(s["MeasuredVelocity"]),
            setpoint_echo_m_s=float(s.get("SetpointEcho", math.nan)),
            enabled=bool(s["Enabled"]),
            saturated=bool(s.get("Saturated", 0)),
            fault=bool(s["Fault"]),
            command_valid=bool(s.get("CommandValid", 1)),
            counter=None if counter is None else int(counter),
        )

    def decode_command(self, frame: can.Message) -> tuple[int, float, bool] | None:
        """(cycle, setpoint, enable) of one of our own commands, read back from a log."""
        if frame.arbitration_id != self.command_id or frame.is_extended_id:
            return None
        data = bytes(frame.data)
        if len(data) != self._command.length:
            return None
        if self._command_protected and not check_profile2_crc(data, self._command_data_id):
            return None
        s = self.contract.decode("command", data)
        return int(s.get("Cycle", 0)), float(s["VelocitySetpoint"]), bool(s["Enable"])


def _modulo(contract: Contract, role: str) -> int:
    return contract.field(role, "Cycle").modulo if contract.has(role, "Cycle") else 1
