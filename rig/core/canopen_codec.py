"""The rig's side of a CANopen drive: the codec the driver and the recorder use, by PDO map.

Same interface as ``RigCodec`` (the DBC's), so the driver, the recorder, the loops and
``rig identify`` do not know which protocol runs. The ``canopen`` package holds the remote
node: its object dictionary from the EDS, its PDO maps as the drive reported them by SDO
(``rig.io.canopen_master``) or, offline, as the EDS defines them; PDO payloads are packed
and unpacked by the library's PDO variables.

What CANopen does not carry, and how the rig does without: a PDO has no cycle number, so a
command is the next cycle's in the order sent, and a synchronous TPDO answers the latest
SYNC (``*_cycle_modulo = 1``: the recorder's book matches in order); no alive counter or CRC
(``counter=None``); no set-point echo. Frames that are part of the protocol but not the
drive's events (SDO, NMT, SYNC, our RPDO) decode to None.

The four objects the loop reads and writes every cycle are compiled from the maps once
(``PdoField``: a shift and a mask on the payload as one integer), where the library's PDO
variable slices, unpacks and logs at every access: a tenth of a CANopen cycle. An object
the compiled form does not cover (not an integer, not byte-aligned, mapped shorter than its
type) leaves its PDO's two to the library's variables.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import can
import canopen
from canopen.pdo import PdoMap

from ramprig_configs.device import (
    CONTROL_ACTIVE,
    CONTROL_DISABLE,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_NODE,
    STATUS_ACTIVE_MASK,
    STATUS_READY,
    Device,
    DeviceError,
    compiled_fields,
    read_raw,
    to_counts,
)
from ramprig_configs.emergency import emergency_name
from rig.core.codec import Emergency, Event, Feedback, Heartbeat, Rejected, other_heartbeat

NMT_BOOT_UP, NMT_OPERATIONAL = 0, 5
"""CiA 301 NMT states in the heartbeat."""
HEARTBEAT_BASE_ID = 0x700
"""CiA 301: node n's heartbeat (and boot-up) is COB-ID 0x700 + n."""


class CanopenCodec:
    command_cycle_modulo = 1
    feedback_cycle_modulo = 1
    nmt_boot_up = NMT_BOOT_UP
    nmt_operational = NMT_OPERATIONAL

    def __init__(self, device: Device, node_id: int = 1, remote: Any | None = None) -> None:
        """``remote``: a ``canopen.RemoteNode`` whose PDO maps were read from the drive;
        without one, the maps are the EDS's own."""
        self.device = device
        self.node_id = node_id
        if remote is None:
            remote = canopen.RemoteNode(node_id, device.od(node_id))
            canopen.Network().add_node(remote)
            for pdo in (*remote.rpdo.map.values(), *remote.tpdo.map.values()):
                pdo.read(from_od=True)
        self.remote = remote
        objects = device.objects
        self._rpdo = _map_with(remote.rpdo, device, objects.setpoint, objects.control_word)
        self._tpdo = _map_with(remote.tpdo, device, objects.actual_velocity, objects.status_word)
        self._tpdo_bytes = math.ceil(self._tpdo.length / 8)
        od = remote.object_dictionary
        self.sync_id = int(od[0x1005].default) & 0x7FF if 0x1005 in od else 0x80
        self.nmt_id = 0
        self.command_id = self._rpdo.cob_id
        self.feedback_id = self._tpdo.cob_id
        self.heartbeat_id = HEARTBEAT_BASE_ID + node_id
        self.emergency_id = 0x80 + node_id
        self.sdo_request_id = 0x600 + node_id
        self.sdo_response_id = 0x580 + node_id
        self._master_ids = frozenset(
            (self.sync_id, self.nmt_id, self.command_id, self.sdo_request_id)
        )
        self._not_events = self._master_ids | {self.sdo_response_id}
        self._setpoint_scale = objects.setpoint_m_s
        self._setpoint_var = self._rpdo[objects.setpoint]
        self._rpdo_fields = compiled_fields(self._rpdo[objects.control_word], self._setpoint_var)
        """The command's control word and set-point (None: the library's variables)."""
        self._tpdo_fields = compiled_fields(
            self._tpdo[objects.status_word], self._tpdo[objects.actual_velocity]
        )
        """The feedback's status word and velocity (None: the library's variables)."""
        self._rpdo_bytes = len(self._rpdo.data)
        self._command_word = int.from_bytes(self._rpdo.data, "little")
        """The RPDO's payload as the rig last built it (objects it does not set stay)."""

    @property
    def heartbeat_period_s(self) -> float:
        return self.device.heartbeat_ms / 1000

    @property
    def setpoint_resolution_m_s(self) -> float:
        return self._setpoint_scale

    def quantise(self, setpoint_m_s: float) -> float:
        return round(setpoint_m_s / self._setpoint_scale) * self._setpoint_scale

    def pdo_layout(self) -> dict[str, Any]:
        """The two PDOs as used, for the run's result."""
        return {name: {"cob_id": pdo.cob_id, "map": [
            {"index": f"0x{v.index:04X}", "subindex": v.subindex, "name": v.name,
             "offset_bits": v.offset, "length_bits": v.length} for v in pdo.map if v.length]}
            for name, pdo in (("rpdo", self._rpdo), ("tpdo", self._tpdo))}  # fmt: skip

    @property
    def command_record(self) -> tuple[int, bool]:
        """The RPDO's communication record (0x14xx) and whether it has an event timer
        (sub-index 5: CiA 301's deadline monitoring of a received PDO)."""
        record = self._rpdo.com_record.od
        return record.index, 5 in record

    def unsynchronous_feedback(self) -> str | None:
        """Why the drive's TPDO cannot be read as one answer per SYNC, or None. A SYNC-driven
        run takes the TPDO after each SYNC as that SYNC's answer (``feedback_sampled``): so
        it must be sent at every SYNC (transmission type 1). Event-driven, every n-th SYNC,
        on change or on request only, it is no such answer."""
        kind = self._tpdo.trans_type
        if kind == 1:
            return None
        what = (
            "acyclic synchronous, sent at a SYNC only after an event" if kind == 0
            else f"sent once every {kind} SYNCs" if kind is not None and 2 <= kind <= 240
            else "sent on a remote request only" if kind in (252, 253)
            else "event-driven, sent on its own timer or on change" if kind in (254, 255)
            else "reserved"
        )  # fmt: skip
        return (
            f"its TPDO 0x{self.feedback_id:03X} (the actual velocity) has transmission type "
            f"{kind} ({what}); a SYNC-driven run reads one TPDO per SYNC, transmission type 1: "
            'map it so, or run the drive with clock = "free"'
        )

    # -- sending ------------------------------------------------------------------------

    def command(self, setpoint_m_s: float, enable: bool, cycle: int) -> can.Message:
        control = CONTROL_ACTIVE if enable else CONTROL_DISABLE
        counts = to_counts(setpoint_m_s, self._setpoint_scale, self._setpoint_var.od)
        fields = self._rpdo_fields
        if fields is None:
            objects = self.device.objects
            self._rpdo[objects.control_word].raw = control
            self._setpoint_var.raw = counts
            data = bytes(self._rpdo.data)
        else:
            word = fields[0].write(self._command_word, control)
            self._command_word = word = fields[1].write(word, counts)
            data = word.to_bytes(self._rpdo_bytes, "little")
        return can.Message(arbitration_id=self.command_id, data=data, is_extended_id=False)

    def sync(self) -> can.Message:
        return can.Message(arbitration_id=self.sync_id, data=b"", is_extended_id=False)

    def reset_node(self) -> can.Message:
        return nmt_frame(NMT_RESET_NODE, self.node_id)

    @property
    def cycle_payload_bytes(self) -> tuple[int, ...]:
        """The data bytes of each frame of one cycle: SYNC (no counter), RPDO, TPDO."""
        return (0, self._rpdo_bytes, self._tpdo_bytes)

    def heard_node(self, frame: can.Message) -> tuple[int, int] | None:
        """Another node's heartbeat (CiA 301: 0x700 + its node id): its id and NMT state."""
        return other_heartbeat(frame, HEARTBEAT_BASE_ID, self.node_id, 1)

    def is_master_frame(self, frame: can.Message) -> bool:
        """SYNC, NMT, our RPDO or an SDO request to our drive: frames only a master sends."""
        return not frame.is_extended_id and frame.arbitration_id in self._master_ids

    def release(self) -> can.Message:
        """After a run: NMT Pre-operational, where the drive takes no PDO and watches no
        deadline (left Operational, it would report the deadline's EMCY after every run)."""
        return nmt_frame(NMT_PRE_OPERATIONAL, self.node_id)

    def is_release(self, frame: can.Message) -> bool:
        """Our ``release``, read back from a log: what the drive says after it is no fault."""
        return self._is_nmt(frame, NMT_PRE_OPERATIONAL)

    def is_reset(self, frame: can.Message) -> bool:
        return self._is_nmt(frame, NMT_RESET_NODE)

    def _is_nmt(self, frame: can.Message, command: int) -> bool:
        if frame.arbitration_id != self.nmt_id or frame.is_extended_id or len(frame.data) != 2:
            return False
        return frame.data[0] == command and frame.data[1] in (0, self.node_id)

    # -- receiving ----------------------------------------------------------------------

    def decode(self, frame: can.Message) -> Event | Rejected | None:
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return Rejected.FOREIGN
        fid = frame.arbitration_id
        data = bytes(frame.data)
        if fid in self._not_events:
            return None
        if fid == self.heartbeat_id:
            if len(data) != 1:
                return Rejected.DLC
            return Heartbeat(data[0] & 0x7F)
        if fid == self.emergency_id:
            if len(data) != 8:
                return Rejected.DLC
            code, _register, detail = struct.unpack_from("<HBH", data)
            return Emergency(code, detail, emergency_name(code))
        if fid != self.feedback_id:
            return Rejected.FOREIGN
        if len(data) != self._tpdo_bytes:
            return Rejected.DLC
        objects = self.device.objects
        fields = self._tpdo_fields
        if fields is None:
            pdo = self._tpdo
            pdo.data = bytearray(data)
            status = int(read_raw(pdo[objects.status_word]))
            counts = int(read_raw(pdo[objects.actual_velocity]))
        else:
            word = int.from_bytes(data, "little")
            status, counts = fields[0].read(word), fields[1].read(word)
        velocity = counts * objects.actual_velocity_m_s
        bit = objects.saturated_bit
        return Feedback(
            cycle=0,
            velocity_m_s=velocity,
            setpoint_echo_m_s=math.nan,
            enabled=(status & STATUS_ACTIVE_MASK) == STATUS_ACTIVE_MASK,
            saturated=bit is not None and bool(status >> bit & 1),
            fault=not status & STATUS_READY,
            command_valid=True,
            counter=None,
        )

    def decode_command(self, frame: can.Message) -> tuple[int, float, bool] | None:
        if frame.arbitration_id != self.command_id or frame.is_extended_id:
            return None
        data = bytes(frame.data)
        if len(data) != self._rpdo_bytes:
            return None
        fields = self._rpdo_fields
        if fields is None:
            objects = self.device.objects
            pdo = self._rpdo
            saved = pdo.data
            pdo.data = bytearray(data)
            try:
                control = int(read_raw(pdo[objects.control_word]))
                counts = int(read_raw(pdo[objects.setpoint]))
            finally:
                pdo.data = saved
        else:
            word = int.from_bytes(data, "little")
            control, counts = fields[0].read(word), fields[1].read(word)
        return 0, counts * self._setpoint_scale, (control & CONTROL_ACTIVE) == CONTROL_ACTIVE


def nmt_frame(command: int, node_id: int) -> can.Message:
    """NMT ``command`` for ``node_id`` (0: every node)."""
    return can.Message(arbitration_id=0, data=bytes([command, node_id]), is_extended_id=False)


def _map_with(pdos: Any, device: Device, *indices: int) -> PdoMap:
    for pdo in pdos.map.values():
        if pdo.enabled and all(any(v.index == i and v.length for v in pdo.map) for i in indices):
            return pdo
    names = ", ".join(f"0x{i:04X}" for i in indices)
    raise DeviceError(
        f"{device.eds}: no enabled PDO of node maps {names} (drive.objects names them)"
    )
