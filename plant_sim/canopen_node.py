"""The simulated drive as a CANopen device (CiA 301 / CiA 408), still with no I/O.

The ``canopen`` package serves the object dictionary of the drive's EDS: its ``LocalNode``
answers SDO (expedited and segmented), its ``NmtSlave`` sends the boot-up and the producer
heartbeat, its PDO maps (read from the dictionary, or as the master configured them by SDO)
decode the RPDO and encode the TPDO, its ``EmcyProducer`` sends emergencies. The library
sends on a ``Network`` whose "bus" is an outbox: every frame it sends is collected and
returned by ``on_frame``/``poll``, and its periodic heartbeat runs on the drive's own clock
(the cycle count in sync mode), so a lockstep run stays deterministic.

Written here, because the library leaves it to the application: the NMT state changes'
effect on the drive (reset node restarts it as at power-on, reset communication restores
0x1000-0x1FFF, Stopped and Pre-operational take the axis to rest), the CiA 408 device
state machine on the control word, applying the synchronous RPDO at SYNC and sampling the
synchronous TPDO at it (or, set so, after the cycle), the length check of a received PDO
(EMCY 0x8210), the error register and the pre-defined error field. The physics and the
safety rules are ``DriveNode``'s.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import can
import canopen
from canopen.pdo import PdoMap
from canopen.sdo import SdoAbortedError

from plant_sim.config import Node
from plant_sim.faults import FaultInjector
from plant_sim.node import DriveNode, NmtState
from plant_sim.plant import Plant
from ramprig_configs.device import (
    CONTROL_ACTIVE,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    STATUS_READY,
    Device,
    compiled_fields,
    read_raw,
    to_counts,
)

EMCY_PDO_LENGTH = 0x8210
"""CiA 301: PDO not processed due to length error."""
EMCY_RPDO_TIMEOUT = 0x8250
"""CiA 301: RPDO timeout, the deadline of the RPDO's event timer passed."""
EVENT_TIMER = 5
"""Sub-index of a PDO communication record: the event timer (an RPDO's deadline), ms."""
ABORT_CANNOT_STORE = 0x08000020
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_COMMUNICATION = 0x10
_COMMAND_FOR = {
    NmtState.OPERATIONAL: NMT_START,
    NmtState.STOPPED: NMT_STOP,
    NmtState.PRE_OPERATIONAL: NMT_PRE_OPERATIONAL,
}


class _Periodic:
    """A periodic frame the library asked for (the heartbeat), due on the drive's clock."""

    def __init__(self, msg: can.Message, period_s: float, next_s: float) -> None:
        self.msg, self.period_s, self.next_s = msg, period_s, next_s
        self.stopped = False

    def stop(self) -> None:
        self.stopped = True

    def modify_data(self, msg: can.Message) -> None:
        self.msg = msg


class _Outbox:
    """What canopen's ``Network`` takes for a bus."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.tasks: list[_Periodic] = []
        self.clock_s = 0.0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.frames.append(msg)

    def send_periodic(self, msg: can.Message, period: float) -> _Periodic:
        self.tasks = [t for t in self.tasks if not t.stopped]
        task = _Periodic(msg, period, self.clock_s + period)
        self.tasks.append(task)
        return task

    def due(self, clock_s: float) -> list[can.Message]:
        out = []
        for task in self.tasks:
            if not task.stopped and clock_s >= task.next_s:
                out.append(_copy(task.msg))
                # On the period's grid (no drift from rounding), unless far behind.
                task.next_s = max(task.next_s + task.period_s, clock_s + 0.5 * task.period_s)
        return out

    def take(self) -> list[can.Message]:
        out, self.frames = self.frames, []
        return out


class CanopenDriveNode(DriveNode):
    protocol = "canopen"

    def __init__(self, plant: Plant, device: Device, node: Node | None = None) -> None:
        self.device = device
        super().__init__(plant, None, node)

    # -- the protocol side --------------------------------------------------------------

    def _setup_protocol(self, codec: Any) -> None:
        node_id = self.config.node_id
        od = self.device.od(node_id)
        self._outbox = _Outbox()
        self.network = canopen.Network(self._outbox)  # type: ignore[arg-type]
        self.local = canopen.LocalNode(node_id, od)
        self.network.add_node(self.local)
        self.network.unsubscribe(0, self.local.nmt.on_command)
        self.network.subscribe(0, self._on_nmt)
        self.local._write_callbacks.insert(0, self._on_write)  # before the heartbeat's
        self.local.add_read_callback(self._on_read)
        self._power_on_config = self.config
        self._now_s = 0.0
        self._sync_id = int(od[0x1005].default) & 0x7FF
        objects = self.device.objects
        self._rpdo = self._map_with(self.local.rpdo, objects.setpoint, objects.control_word)
        self._tpdo = self._map_with(self.local.tpdo, objects.actual_velocity, objects.status_word)
        self._rpdo.add_callback(self._on_rpdo)
        self._compile_pdos()
        self._received: tuple[bool, float] | None = None
        self._listens = {0, self.local.sdo.rx_cobid, self._rpdo.cob_id}
        self._last_rpdo_s: float | None = None
        """When the last RPDO came in Operational: deadline monitoring runs from the first."""

    def _map_with(self, pdos: Any, *indices: int) -> PdoMap:
        """The enabled PDO that maps all ``indices``, as the dictionary holds it now."""
        for pdo in pdos.map.values():
            pdo.read(from_od=False)
            if pdo.enabled and all(_maps(pdo, i) for i in indices):
                return pdo
        names = ", ".join(f"0x{i:04X}" for i in indices)
        raise ValueError(f"{self.device.eds}: no enabled PDO maps {names}")

    def _command_check(self) -> None:
        return None  # PDOs carry no alive counter

    def _fault_injector(self) -> FaultInjector:
        return FaultInjector(self.plant.config.faults, self.plant.config.seed, self._tpdo.cob_id,
                             feedback_length=len(self._tpdo.data))  # fmt: skip

    @property
    def nmt_state(self) -> str:
        return self.local.nmt.state

    def _boot(self, now_s: float) -> None:
        """Power-on or reset node: the dictionary as the EDS has it, then boot-up."""
        super()._boot(now_s)
        self.local.data_store.clear()
        self._restore_communication()
        self._received = None

    def _restore_communication(self) -> None:
        self.config = self._power_on_config
        for index in [i for i in self.local.data_store if i < 0x2000]:
            del self.local.data_store[index]
        for pdo in (self._rpdo, self._tpdo):
            pdo.read(from_od=False)
        self._compile_pdos()
        record = self._rpdo.com_record.od
        timer = record[EVENT_TIMER].default if EVENT_TIMER in record else 0
        self._rpdo_deadline_s = int(timer or 0) / 1000
        self._last_rpdo_s = None

    def _compile_pdos(self) -> None:
        """The four live objects compiled from the maps as they stand (``PdoField``; None:
        the library's variables pack and unpack them), after every read of the maps. The
        library still receives the RPDO (the network calls ``_on_rpdo`` with its data)."""
        objects = self.device.objects
        velocity = self._tpdo[objects.actual_velocity]
        self._tpdo_fields = compiled_fields(self._tpdo[objects.status_word], velocity)
        self._rpdo_fields = compiled_fields(
            self._rpdo[objects.control_word], self._rpdo[objects.setpoint]
        )
        self._tpdo_word = int.from_bytes(self._tpdo.data, "little")
        self._tpdo_bytes = len(self._tpdo.data)
        self._velocity_od = velocity.od

    def _set_nmt(self, state: NmtState) -> None:
        """The drive's NMT state, and the library's (whose heartbeat carries it)."""
        self.nmt = state
        self.local.nmt.send_command(_COMMAND_FOR[state])
        self._last_rpdo_s = None  # monitoring starts again with the next RPDO
        if state is not NmtState.OPERATIONAL:
            self._to_rest()

    def _to_rest(self) -> None:
        """Outside Operational no set-point arrives: disabled, the axis brought to rest."""
        self.enabled = False
        self._enable_seen_low = False
        self.setpoint_m_s = 0.0
        self._received = None

    # -- frames in -----------------------------------------------------------------------

    def _on_command(self, frame: can.Message, now_s: float) -> None:
        self._now_s = now_s
        self._outbox.clock_s = self._clock(now_s)
        fid = frame.arbitration_id
        data = bytes(frame.data)
        if fid == self._rpdo.cob_id and len(data) != len(self._rpdo.data):
            self.status.rejected["dlc"] += 1
            self._pending.append(self._emcy(EMCY_PDO_LENGTH, len(data)))
            return
        if fid not in self._listens:
            self.status.rejected["foreign"] += 1
            return
        self.network.notify(fid, bytearray(data), frame.timestamp)
        self._pending += self._outbox.take()

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2:
            self.status.rejected["dlc"] += 1
            return
        command, node_id = data[0], data[1]
        if node_id not in (0, self.config.node_id):
            return
        if command == NMT_RESET_NODE:
            self._reset_node(self._now_s)
        elif command == NMT_RESET_COMMUNICATION:
            self._to_rest()
            self.nmt = NmtState.BOOT_UP
            self._restore_communication()
        elif command == NMT_START and self.nmt is not NmtState.BOOT_UP:
            for pdo in (self._rpdo, self._tpdo):  # as the master may have mapped them
                pdo.read(from_od=False)
            self._compile_pdos()
            self._set_nmt(NmtState.OPERATIONAL)
        elif command == NMT_STOP:
            self._set_nmt(NmtState.STOPPED)
        elif command == NMT_PRE_OPERATIONAL:
            self._set_nmt(NmtState.PRE_OPERATIONAL)

    def _on_rpdo(self, pdo: PdoMap) -> None:
        """Synchronous RPDO: kept, and applied at the next SYNC."""
        if self.nmt is not NmtState.OPERATIONAL:
            return
        objects = self.device.objects
        fields = self._rpdo_fields
        if fields is None:
            control = int(read_raw(pdo[objects.control_word]))
            counts = int(read_raw(pdo[objects.setpoint]))
        else:
            word = int.from_bytes(pdo.data, "little")
            control, counts = fields[0].read(word), fields[1].read(word)
        setpoint = counts * objects.setpoint_m_s
        self._received = ((control & CONTROL_ACTIVE) == CONTROL_ACTIVE, setpoint)
        self._last_rpdo_s = self._now_s

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == self.plant.config.faults.sdo_abort_index:
            self._faults.count("sdo_abort")
            raise SdoAbortedError(ABORT_CANNOT_STORE)
        if index == 0x2001:
            timeout = struct.unpack("<H", data)[0]
            self.config = dataclasses.replace(self.config, command_timeout_cycles=timeout)
        if index == self._rpdo.com_record.od.index and subindex == EVENT_TIMER:
            self._rpdo_deadline_s = struct.unpack("<H", data)[0] / 1000

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        """Live values for an SDO read: what the drive is doing, its parameters."""
        objects = self.device.objects
        if index == objects.status_word:
            return self._status_word()
        if index == objects.actual_velocity:
            return to_counts(self.measured_m_s(), objects.actual_velocity_m_s, od)
        config = self.plant.config
        travel = config.travel_ahead_m
        return {
            0x2000: round(self.config.cycle_s * 1e6),
            0x2001: self.config.command_timeout_cycles,
            0x2002: round(travel * 1000) if math.isfinite(travel) else 0xFFFFFFFF,
            0x2003: round(config.sensor.delay_s * 1e6),
        }.get(index)

    # -- time and the cycle --------------------------------------------------------------

    def _due(self, now_s: float) -> list[can.Message]:
        self._rpdo_deadline(now_s)
        return super()._due(now_s)

    def _rpdo_deadline(self, now_s: float) -> None:
        """CiA 301 deadline monitoring on the wall clock (``now_s``), not on SYNC: a master
        that stops commanding stops the axis, whether its SYNC goes on (a hung process
        whose kernel still sends it) or not (a dead one). Reported once, until the next
        RPDO; the fault clears as any other, on a command with Enable low."""
        last, deadline = self._last_rpdo_s, self._rpdo_deadline_s
        if last is None or not deadline or now_s - last <= deadline:
            return
        self._last_rpdo_s = None
        if self.nmt is NmtState.OPERATIONAL and not self.fault:
            self._received = None
            self._enter_safe_state(EMCY_RPDO_TIMEOUT, round(1000 * (now_s - last)))

    def _nmt_due(self, clock: float) -> list[can.Message]:
        out: list[can.Message] = []
        if self.nmt is NmtState.BOOT_UP:
            self._outbox.clock_s = clock
            self.local.nmt.send_command(NMT_RESET_NODE)  # the library's boot-up frame
            self._set_nmt(NmtState.PRE_OPERATIONAL)  # and its heartbeat producer
            out += self._outbox.take() + self._boot_emergency()
        at = self._faults.config.nmt_stop_at_s
        if at is not None and clock >= at and self.nmt is NmtState.OPERATIONAL:
            self._faults.count("nmt_stop")
            self._set_nmt(NmtState.STOPPED)
        out += self._outbox.take()
        stop = self._faults.config.heartbeat_stop_at_s
        heartbeats = self._outbox.due(clock)
        if stop is None or clock < stop:
            out += heartbeats
        return out

    def _cycle(self) -> list[can.Message]:
        if self._received is not None:
            enable, setpoint = self._received
            self._received = None
            self._accept(enable, setpoint)
        return super()._cycle()

    def _feedback(self, u: float) -> can.Message | None:
        if self.nmt is not NmtState.OPERATIONAL:
            return None
        objects = self.device.objects
        pdo = self._tpdo
        status = self._status_word()
        counts = to_counts(self.measured_m_s(), objects.actual_velocity_m_s, self._velocity_od)
        fields = self._tpdo_fields
        if fields is None:
            pdo[objects.status_word].raw = status
            pdo[objects.actual_velocity].raw = counts
            data = bytes(pdo.data)
        else:
            word = fields[0].write(self._tpdo_word, status)
            self._tpdo_word = word = fields[1].write(word, counts)
            data = word.to_bytes(self._tpdo_bytes, "little")
        return can.Message(arbitration_id=pdo.cob_id, data=data, is_extended_id=False)

    def _status_word(self) -> int:
        word = CONTROL_ACTIVE if self.enabled else 0x0001
        if not self.fault:
            word |= STATUS_READY
        bit = self.device.objects.saturated_bit
        if bit is not None and self.plant.saturation.any:
            word |= 1 << bit
        return word

    def _emcy(self, code: int, detail: int) -> can.Message:
        register = 0
        if code:
            register = ERROR_REGISTER_GENERIC
            if code & 0xF000 == 0x8000:
                register |= ERROR_REGISTER_COMMUNICATION
        store = self.local.data_store
        store[0x1001] = {0: bytes([register])}
        if code:
            field = store.setdefault(0x1003, {})
            count = min(field.get(0, b"\0")[0] + 1, 4)
            for sub in range(count, 1, -1):  # newest first
                field[sub] = field.get(sub - 1, bytes(4))
            field[1] = struct.pack("<I", code)
            field[0] = bytes([count])
        self.local.emcy.send(code, register, struct.pack("<H", min(max(detail, 0), 0xFFFF)))
        return self._outbox.frames.pop()


def _maps(pdo: PdoMap, index: int) -> bool:
    return any(var.index == index and var.length for var in pdo.map)


def _copy(frame: can.Message) -> can.Message:
    return can.Message(arbitration_id=frame.arbitration_id, data=bytes(frame.data),
                       is_extended_id=frame.is_extended_id)  # fmt: skip
