"""The rig as CANopen master before each run (CiA 301): NMT, SDO, the drive's PDO maps.

Before the first command: NMT reset node and the boot-up; SDO reads of the device type
(0x1000), its name (0x1008, segmented), the identity (0x1018) and every parameter the EDS
lists, for the run's ``result.json``; an SDO write of the producer heartbeat time (0x1017);
SDO reads of the PDO communication and mapping records, so the rig packs and unpacks what
the drive really maps (and, for a SYNC-driven run, refuses a TPDO not sent at every SYNC);
an SDO write of the RPDO's event timer, CiA 301's deadline monitoring, so that the drive
stops by itself when the commands stop, whatever stopped the rig; NMT start. All of it
through the ``canopen`` package's ``RemoteNode`` on a ``Network`` whose bus is ``_Port``:
every frame either way goes to the frame log and the run's recorder, as the run's frames do.

On a drive in this process (the virtual bus) the port pumps it on each send, so the SDO
answer is there when the library looks (no thread, deterministic); on any other bus a
python-can ``Notifier`` feeds the library while the exchange lasts. Nothing here commands
motion: a refusal or silence ends the run before its first set-point.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from ramprig_configs.device import NMT_RESET_NODE, NMT_START, Device
from rig.core.canopen_codec import NMT_BOOT_UP, CanopenCodec, nmt_frame
from rig.errors import RigError, one_line
from rig.io.loop import LocalDrive

Log = Callable[[can.Message], None]


class MasterError(RigError):
    """The drive did not answer, or refused, its configuration: nothing was commanded."""


class _Port:
    """The bus as the ``canopen`` library sees it; every frame also goes to the logs."""

    def __init__(self, bus: can.BusABC, network: canopen.Network, local: LocalDrive | None,
                 sent: list[Log], received: list[Log]) -> None:  # fmt: skip
        self.bus, self.network, self.local = bus, network, local
        self.sent, self.received = sent, received
        self._lock = threading.Lock()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = time.time()
        msg.is_rx = False
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise MasterError(f"bus send failed: {one_line(exc)}") from exc
        with self._lock:
            for log in self.sent:
                log(msg)
        if self.local is not None:
            self.pump()

    def pump(self) -> None:
        """The in-process drive answers; what it sent is read back."""
        assert self.local is not None
        self.local.pump(0.0)
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            self.deliver(frame)

    def deliver(self, frame: can.Message) -> None:
        with self._lock:
            for log in self.received:
                log(frame)
        if not (frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id):
            self.network.notify(frame.arbitration_id, frame.data, frame.timestamp)

    @contextlib.contextmanager
    def listening(self) -> Iterator[None]:
        if self.local is not None:
            yield
            return
        port = self

        class _Feed(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                port.deliver(msg)

        notifier = can.Notifier(self.bus, [_Feed()], timeout=0.01)
        try:
            yield
        finally:
            notifier.stop()

    def wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.local is not None:
                self.pump()
                return done()  # a drive in this process has said all it will
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True


def configure(
    bus: can.BusABC,
    device: Device,
    node_id: int,
    *,
    local: LocalDrive | None = None,
    sent: list[Log],
    received: list[Log],
    reset: bool = True,
    sdo_timeout_s: float = 0.3,
    boot_timeout_s: float = 5.0,
    synchronous: bool = True,
    command_deadline_ms: int = 0,
) -> tuple[CanopenCodec, dict[str, Any]]:
    """The drive configured and started; its codec (PDO maps as read) and what was read.
    ``synchronous`` (a SYNC-driven run): a TPDO that is not sent at every SYNC is refused.
    ``command_deadline_ms``: written to the RPDO's event timer, so that the drive stops on
    its own when the rig stops commanding; a drive that has none is refused (0: not
    written)."""
    network = canopen.Network()
    remote = canopen.RemoteNode(node_id, device.od(node_id))
    network.add_node(remote)
    remote.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
    port = _Port(bus, network, local, sent, received)
    network.bus = port  # type: ignore[assignment]
    booted: list[int] = []
    remote.nmt.add_heartbeat_callback(booted.append)
    with port.listening():
        if reset:
            port.send(nmt_frame(NMT_RESET_NODE, node_id))
            if not port.wait(lambda: NMT_BOOT_UP in booted, boot_timeout_s):
                raise MasterError(
                    f"node {node_id} sent no boot-up within {boot_timeout_s:g} s of the NMT reset"
                )
        report = _read_device(remote, device)
        _write(remote, 0x1017, 0, device.heartbeat_ms, "the producer heartbeat time")
        report["heartbeat_ms"] = device.heartbeat_ms
        try:
            for pdo in (*remote.rpdo.map.values(), *remote.tpdo.map.values()):
                pdo.read()
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise MasterError(f"node {node_id}: reading its PDO maps: {_sdo_text(exc)}") from None
        codec = CanopenCodec(device, node_id, remote)
        report["pdo"] = codec.pdo_layout()
        problem = codec.unsynchronous_feedback() if synchronous else None
        if problem is not None:
            raise MasterError(f"node {node_id}: {problem}")
        if command_deadline_ms:
            _write_deadline(remote, codec, command_deadline_ms)
            report["command_deadline_ms"] = command_deadline_ms
        port.send(nmt_frame(NMT_START, node_id))
    return codec, report


def _read_device(remote: Any, device: Device) -> dict[str, Any]:
    od = remote.object_dictionary
    values: dict[str, Any] = {}
    for index, subindex, name in device.parameters(od):
        key = f"0x{index:04X}" + (f".{subindex}" if subindex else "")
        try:
            raw = remote.sdo.upload(index, subindex)
        except (SdoAbortedError, SdoCommunicationError) as exc:
            if index == 0x1000:  # mandatory: a node that cannot say what it is is not ours
                raise MasterError(
                    f"node {remote.id}: device type (0x1000): {_sdo_text(exc)}"
                ) from None
            values[key] = {"name": name, "error": _sdo_text(exc)}
            continue
        var = od.get_variable(index, subindex)
        value = var.decode_raw(raw) if var is not None else raw.hex()
        values[key] = {"name": name, "value": value}
    device_type = values.get("0x1000", {}).get("value", 0)
    expected = od[0x1000].default
    if isinstance(device_type, int) and expected is not None and device_type != expected:
        raise MasterError(
            f"node {remote.id} is device type 0x{device_type:08X}, its EDS {device.eds.name} "
            f"says 0x{int(expected):08X}: not the drive the bench config describes"
        )
    return {"eds": str(device.eds), "objects": values}


def _write_deadline(remote: Any, codec: CanopenCodec, deadline_ms: int) -> None:
    index, has_timer = codec.command_record
    if not has_timer:
        raise MasterError(
            f"node {remote.id}: its RPDO has no event timer (0x{index:04X}.5) to watch the "
            "rig's commands with: the drive would not stop by itself if the rig stopped "
            "commanding; set [drive] command_deadline_ms = 0 to rely on its own timeouts"
        )
    _write(remote, index, 5, deadline_ms, "the deadline of its commands (RPDO event timer)")


def _write(remote: Any, index: int, subindex: int, value: int, what: str) -> None:
    try:
        var = remote.sdo[index] if not subindex else remote.sdo[index][subindex]
        var.raw = value
    except (SdoAbortedError, SdoCommunicationError) as exc:
        raise MasterError(
            f"node {remote.id} refused {what} (0x{index:04X} = {value}): {_sdo_text(exc)}"
        ) from None


def _sdo_text(exc: Exception) -> str:
    if isinstance(exc, SdoAbortedError):
        return f"SDO abort 0x{exc.code:08X} ({exc})"
    return f"no SDO answer ({exc})"
