"""The rig's side of ``configs/drive.dbc``, from the DBC alone (never plant_sim's code).

The DBC is the contract: a real drive implements it without any of this project's code, so
the rig reads it with cantools as an outside party would. Node-scoped ids move with the node
id; E2E-protected messages (``E2EDataId``) carry an AUTOSAR profile 2 CRC and alive counter.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

from rig.errors import RigError

DEFAULT_DBC = Path(__file__).resolve().parent.parent / "configs" / "drive.dbc"
SETPOINT_RESOLUTION_M_S = 1e-4
NMT_RESET_NODE = 0x81


class Rejected(Enum):
    """Why a received frame is not used: each is counted separately."""

    FOREIGN = "foreign"  # not one of the drive's frames: another node, unknown id
    DLC = "dlc"
    CRC = "crc"
    COUNTER = "counter"


@dataclass(frozen=True)
class Feedback:
    cycle: int
    velocity_m_s: float
    setpoint_echo_m_s: float
    enabled: bool
    saturated: bool
    fault: bool
    command_valid: bool
    counter: int


@dataclass(frozen=True)
class Heartbeat:
    nmt_state: int


@dataclass(frozen=True)
class Emergency:
    error_code: int
    detail: int


Event = Feedback | Heartbeat | Emergency


class DbcError(RigError):
    """The DBC cannot be read or lacks what the rig needs."""


class RigCodec:
    def __init__(self, node_id: int = 1, dbc_path: Path = DEFAULT_DBC) -> None:
        try:
            self.db = cantools.database.load_file(str(dbc_path))
            self._command = self.db.get_message_by_name("RigCommand")
            self._feedback = self.db.get_message_by_name("DriveFeedback")
            self._heartbeat = self.db.get_message_by_name("Heartbeat")
            self._emergency = self.db.get_message_by_name("Emergency")
            self._sync = self.db.get_message_by_name("SYNC")
            self._nmt = self.db.get_message_by_name("NMT")
        except (OSError, KeyError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise DbcError(f"{dbc_path}: not the drive's DBC: {exc}") from None
        self.node_id = node_id
        self.command_id = self._scoped(self._command)
        self.feedback_id = self._scoped(self._feedback)
        self.heartbeat_id = self._scoped(self._heartbeat)
        self.emergency_id = self._scoped(self._emergency)
        self.sync_id = self._sync.frame_id
        self.nmt_id = self._nmt.frame_id
        self._command_counter = 0

    def _scoped(self, msg: Any) -> int:
        attr = msg.dbc.attributes.get("NodeScoped")
        return msg.frame_id + (self.node_id - 1 if attr is not None and attr.value else 0)

    @staticmethod
    def _data_id(msg: Any) -> int:
        return int(msg.dbc.attributes["E2EDataId"].value)

    # -- sending ------------------------------------------------------------------------

    def command(self, setpoint_m_s: float, enable: bool, cycle: int) -> can.Message:
        self._command_counter = (self._command_counter + 1) % 16
        payload = self._command.encode(
            {
                "CRC": 0,
                "AliveCounter": self._command_counter,
                "Enable": int(enable),
                "VelocitySetpoint": quantise(setpoint_m_s),
                "Cycle": cycle % 65536,
            },
            strict=True,
        )
        data = bytes(apply_profile2_crc(payload, self._data_id(self._command)))
        return can.Message(arbitration_id=self.command_id, data=data, is_extended_id=False)

    def sync(self) -> can.Message:
        return can.Message(arbitration_id=self.sync_id, data=b"", is_extended_id=False)

    def reset_node(self) -> can.Message:
        """CANopen NMT reset node for our drive: it restarts as at power-on."""
        data = self._nmt.encode({"Command": NMT_RESET_NODE, "NodeId": self.node_id})
        return can.Message(arbitration_id=self.nmt_id, data=data, is_extended_id=False)

    def is_master_frame(self, frame: can.Message) -> bool:
        """SYNC, NMT or this node's command: frames only a bus master sends."""
        return not frame.is_extended_id and frame.arbitration_id in (
            self.sync_id,
            self.nmt_id,
            self.command_id,
        )

    def is_reset(self, frame: can.Message) -> bool:
        """One of our NMT resets, read back from a log."""
        if frame.arbitration_id != self.nmt_id or frame.is_extended_id or len(frame.data) != 2:
            return False
        return frame.data[0] == NMT_RESET_NODE and frame.data[1] in (0, self.node_id)

    # -- receiving ----------------------------------------------------------------------

    def decode(self, frame: can.Message) -> Event | Rejected | None:
        """The drive's event, the reason it is rejected, or None for frames that are part of
        the protocol but not the drive's (our own commands and SYNCs echoed)."""
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return Rejected.FOREIGN
        fid = frame.arbitration_id
        if fid in (self.command_id, self.sync_id, self.nmt_id):
            return None
        msg = {
            self.feedback_id: self._feedback,
            self.heartbeat_id: self._heartbeat,
            self.emergency_id: self._emergency,
        }.get(fid)
        if msg is None:
            return Rejected.FOREIGN
        data = bytes(frame.data)
        if len(data) != msg.length:
            return Rejected.DLC
        if msg is self._heartbeat:
            return Heartbeat(int(msg.decode(data, decode_choices=False)["NmtState"]))
        if msg is self._emergency:
            s = msg.decode(data, decode_choices=False)
            return Emergency(int(s["ErrorCode"]), int(s["FaultDetail"]))
        if not check_profile2_crc(data, self._data_id(msg)):
            return Rejected.CRC
        s = msg.decode(data, decode_choices=False)
        return Feedback(
            cycle=int(s["Cycle"]),
            velocity_m_s=float(s["MeasuredVelocity"]),
            setpoint_echo_m_s=float(s["SetpointEcho"]),
            enabled=bool(s["Enabled"]),
            saturated=bool(s["Saturated"]),
            fault=bool(s["Fault"]),
            command_valid=bool(s["CommandValid"]),
            counter=int(s["AliveCounter"]),
        )

    def decode_command(self, frame: can.Message) -> tuple[int, float, bool] | None:
        """(cycle, setpoint, enable) of one of our own commands, read back from a log."""
        if frame.arbitration_id != self.command_id or frame.is_extended_id:
            return None
        data = bytes(frame.data)
        if len(data) != self._command.length or not check_profile2_crc(
            data, self._data_id(self._command)
        ):
            return None
        s = self._command.decode(data, decode_choices=False)
        return int(s["Cycle"]), float(s["VelocitySetpoint"]), bool(s["Enable"])


def quantise(setpoint_m_s: float) -> float:
    """What the frame carries: the setpoint at the DBC's 0.1 mm/s resolution."""
    return round(setpoint_m_s / SETPOINT_RESOLUTION_M_S) * SETPOINT_RESOLUTION_M_S
