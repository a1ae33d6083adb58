"""The rig as CANopen master before each run (CiA 301): NMT, SDO, the drive's PDO maps.

Before the first command: NMT reset node and the boot-up; SDO reads of the device type
(0x1000), its name (0x1008, segmented), the identity (0x1018) and every parameter the EDS
lists, for the run's ``result.json``; an SDO write of the producer heartbeat time (0x1017);
SDO reads of the PDO communication and mapping records, so the rig packs and unpacks what
the drive really maps (and, for a SYNC-driven run, refuses a TPDO not sent at every SYNC);
an SDO write of the RPDO's event timer, CiA 301's deadline monitoring, so that the drive
stops by itself when the commands stop, whatever stopped the rig; NMT start. Each setting the
rig writes is read first and given back after the run (``Borrowed``), once the drive is
released: the line's own master finds the drive as the rig found it, not with a 100 ms
deadline that its slower, event-driven set-points would run out. All of it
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
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from ramprig_configs.device import NMT_RESET_NODE, NMT_START, Device
from rig.core.canopen_codec import NMT_BOOT_UP, CanopenCodec, nmt_frame
from rig.errors import RigError, one_line
from rig.io.lent import Journal, Setting, object_key
from rig.io.loop import LocalDrive

Log = Callable[[can.Message], None]


class MasterError(RigError):
    """The drive did not answer, or refused, its configuration: nothing was commanded."""


class SilentNodeError(MasterError):
    """Nothing at all from the node: no boot-up, no answer to the first SDO read (what a
    drive at another node id, or none, gives)."""


class _Port:
    """The bus as the ``canopen`` library sees it; every frame also goes to the logs."""

    def __init__(self, bus: can.BusABC, network: canopen.Network, local: LocalDrive | None,
                 sent: list[Log], received: list[Log]) -> None:  # fmt: skip
        self.bus, self.network, self.local = bus, network, local
        self.sent, self.received = sent, received
        self._lock = threading.Lock()
        self.stamp: Callable[[], float] | None = None
        """The time line frames either way are stamped on, where it is not the wall clock's
        (after a lockstep run, whose own runs ahead of it)."""
        self.drive_s = 0.0
        """The in-process drive's time while it is pumped."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = time.time() if self.stamp is None else self.stamp()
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
        self.local.pump(self.drive_s)
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            self.deliver(frame)

    def deliver(self, frame: can.Message) -> None:
        if self.stamp is not None:
            frame.timestamp = self.stamp()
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


class Borrowed:
    """What the rig changed on the drive before a run, to give back after it; in the
    drive's journal before each write (``rig.io.lent``), so that a rig killed in the run
    leaves the drive's own values to the next one."""

    def __init__(
        self,
        remote: Any,
        port: _Port,
        journal: Journal | None = None,
        earlier: Sequence[Setting] = (),
    ) -> None:
        self.remote, self._port, self._journal = remote, port, journal
        self.settings: list[Setting] = []
        self._earlier = {s.key: s for s in earlier}
        """What a rig that did not give it back set on the drive (not reset since)."""
        self.inherited: list[Setting] = []
        """Those the drive still held: the rig set them again, the journal's found kept."""

    def set(self, index: int, subindex: int, value: int, what: str) -> None:
        """``value`` written, the value found kept first (where it differs, to give back);
        a value an earlier rig set and never gave back is not the drive's own: the one that
        rig found is."""
        try:
            found = int(_variable(self.remote, index, subindex).raw)
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise MasterError(
                f"node {self.remote.id}: reading {what} ({object_key(index, subindex)}) "
                f"before setting it: {_sdo_text(exc)}"
            ) from None
        earlier = self._earlier.pop(object_key(index, subindex), None)
        if earlier is not None and found == earlier.value != earlier.found:
            self.inherited.append(earlier)
            found = earlier.found
        setting = Setting(index, subindex, what, found, value)
        if found != value:
            self._journaled([*self.settings, setting, *self._earlier.values()])
        _write(self.remote, index, subindex, value, what)
        if found != value:
            self.settings.append(setting)

    def adopt_earlier(self) -> None:
        """What an earlier rig set and this run does not set again, but the drive still
        holds: given back after the run with the rest."""
        for earlier in list(self._earlier.values()):
            with contextlib.suppress(SdoAbortedError, SdoCommunicationError):
                held = int(_variable(self.remote, earlier.index, earlier.subindex).raw)
                if held == earlier.value:
                    self.inherited.append(earlier)
                    self.settings.append(earlier)
        self._earlier.clear()
        self._journaled(self.settings)

    def inherited_text(self) -> str | None:
        """What the drive held from a rig that did not give it back, and what it gets."""
        if not self.inherited:
            return None
        held = ", ".join(f"{s.key} = {s.value}" for s in self.inherited)
        own = ", ".join(f"{s.key} = {s.found}" for s in self.inherited)
        return (
            f"node {self.remote.id} still held what a rig that did not give it back had set "
            f"({held}); its own values from that rig's journal ({own}) are given back"
        )

    @property
    def journal_problem(self) -> str | None:
        return None if self._journal is None else self._journal.problem

    def _journaled(self, settings: list[Setting]) -> None:
        if self._journal is not None:
            self._journal.write(settings)

    def give_back(self, after_s: float, drive_s: float) -> str | None:
        """Each setting back to the value found, once the drive is released (in
        Pre-operational no deadline runs, whatever the value), its frames on the run's time
        line after ``after_s``. None: all given back; else what the drive keeps, and why."""
        if not self.settings:
            return None
        port = self._port
        offset = max(after_s - time.time(), 0.0)
        port.stamp = lambda: time.time() + offset
        port.drive_s = drive_s
        try:
            with port.listening():
                return self.restore()
        finally:
            port.stamp = None

    def restore(self) -> str | None:
        """``give_back`` on a port already listening, the last set first. A value the drive
        refuses is kept and the rest given back; once it does not answer (or the bus takes
        no frame), the rest is kept."""
        kept: list[Setting] = []
        problem: str | None = None
        answering = True
        for setting in reversed(self.settings):
            if not answering:
                kept.append(setting)
                continue
            try:
                _variable(self.remote, setting.index, setting.subindex).raw = setting.found
            except (SdoAbortedError, SdoCommunicationError, MasterError) as exc:
                kept.append(setting)
                answering = isinstance(exc, SdoAbortedError)
                why = str(exc) if isinstance(exc, MasterError) else _sdo_text(exc)
                problem = problem or f"{setting.key} = {setting.found}: {why}"
        self.settings = kept[::-1]
        self._journaled(self.settings)
        if not kept:
            return None
        what = ", ".join(f"{s.what} {s.key} = {s.value} (it had {s.found})" for s in self.settings)
        return f"node {self.remote.id} keeps what the rig set: {what}; {problem}"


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
    journal: Journal | None = None,
) -> tuple[CanopenCodec, dict[str, Any], Borrowed]:
    """The drive configured and started; its codec (PDO maps as read), what was read, and
    what was set (to give back after the run).
    ``journal``: what is set is kept there before it is written; a drive not reset takes
    what an earlier rig left in it for what that rig set, not for its own.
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
    earlier = journal.earlier() if journal is not None and not reset else []
    borrowed = Borrowed(remote, port, journal, earlier)
    booted: list[int] = []
    remote.nmt.add_heartbeat_callback(booted.append)
    with port.listening():
        if reset:
            port.send(nmt_frame(NMT_RESET_NODE, node_id))
            if not port.wait(lambda: NMT_BOOT_UP in booted, boot_timeout_s):
                raise SilentNodeError(
                    f"node {node_id} sent no boot-up within {boot_timeout_s:g} s of the NMT reset"
                )
        report = _read_device(remote, device)
        try:
            codec = _set_up(remote, device, borrowed, report, synchronous, command_deadline_ms)
        except MasterError as exc:  # refused before its start: what was set goes back now
            borrowed.adopt_earlier()
            kept = borrowed.restore()
            if kept is None:
                raise
            raise MasterError(f"{exc}; {kept}") from None
        borrowed.adopt_earlier()
        report["borrowed"] = [s.as_dict() for s in borrowed.settings]
        inherited = borrowed.inherited_text()
        if inherited is not None:
            report["inherited"] = inherited
        port.send(nmt_frame(NMT_START, node_id))
    return codec, report, borrowed


def _set_up(
    remote: Any,
    device: Device,
    borrowed: Borrowed,
    report: dict[str, Any],
    synchronous: bool,
    command_deadline_ms: int,
) -> CanopenCodec:
    """The heartbeat, the PDO maps as the drive has them, the deadline: the codec."""
    node_id = remote.id
    borrowed.set(0x1017, 0, device.heartbeat_ms, "the producer heartbeat time")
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
        _set_deadline(borrowed, codec, command_deadline_ms)
        report["command_deadline_ms"] = command_deadline_ms
    return codec


def _read_device(remote: Any, device: Device) -> dict[str, Any]:
    od = remote.object_dictionary
    values: dict[str, Any] = {}
    for index, subindex, name in device.parameters(od):
        key = object_key(index, subindex)
        try:
            raw = remote.sdo.upload(index, subindex)
        except (SdoAbortedError, SdoCommunicationError) as exc:
            if index == 0x1000:  # mandatory: a node that cannot say what it is is not ours
                error = MasterError if isinstance(exc, SdoAbortedError) else SilentNodeError
                raise error(f"node {remote.id}: device type (0x1000): {_sdo_text(exc)}") from None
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


def _set_deadline(borrowed: Borrowed, codec: CanopenCodec, deadline_ms: int) -> None:
    index, has_timer = codec.command_record
    if not has_timer:
        raise MasterError(
            f"node {codec.node_id}: its RPDO has no event timer (0x{index:04X}.5) to watch the "
            "rig's commands with: the drive would not stop by itself if the rig stopped "
            "commanding; set [drive] command_deadline_ms = 0 to rely on its own timeouts"
        )
    borrowed.set(index, 5, deadline_ms, "the deadline of its commands (RPDO event timer)")


def _variable(remote: Any, index: int, subindex: int) -> Any:
    return remote.sdo[index] if not subindex else remote.sdo[index][subindex]


def _write(remote: Any, index: int, subindex: int, value: int, what: str) -> None:
    try:
        _variable(remote, index, subindex).raw = value
    except (SdoAbortedError, SdoCommunicationError) as exc:
        raise MasterError(
            f"node {remote.id} refused {what} ({object_key(index, subindex)} = {value}): "
            + _sdo_text(exc)
        ) from None


def _sdo_text(exc: Exception) -> str:
    if isinstance(exc, SdoAbortedError):
        reason = SdoAbortedError.CODES.get(exc.code)
        return f"SDO abort 0x{exc.code:08X}" + (f" ({reason})" if reason else "")
    return f"no SDO answer ({exc})"
