"""A CANopen drive as its EDS and the bench's ``[drive]`` mapping describe it, for both sides.

The EDS (read by the ``canopen`` package) gives the object dictionary: types, defaults, the
PDO communication and mapping records. The mapping says what the EDS cannot: which object
is the velocity set-point and which the actual velocity, and their units. ``rig`` builds its
master from this object and ``plant_sim`` serves it; neither types an index twice.

CiA 408's device state machine, as this project's drives implement it (``configs/drive.eds``
says where that departs from the profile): control word D|H|M (0x0007) makes the device
ACTIVE, D|R (0x0009) disables it and resets a fault; the status word mirrors D/H/M of the
state reached in bits 0-2 and sets bit 3 while no fault is pending.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ramprig_configs import path as bundled
from ramprig_configs.contract import Contract, DbcNames
from ramprig_configs.filecache import while_unchanged
from ramprig_configs.tomlconfig import ConfigError, bounded

if TYPE_CHECKING:  # canopen (and python-can under it) load when a device does, not before
    import canopen

DRIVE_EDS = "drive.eds"

CONTROL_ACTIVE = 0x0007
"""D|H|M: device mode active, the set-point drives the axis."""
CONTROL_DISABLE = 0x0009
"""D|R: disabled, and a pending fault reset."""
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
"""CiA 301 NMT commands, as master and slave send and read them."""
NMT_STATE_NAMES = {0: "boot-up", 4: "Stopped", 5: "Operational", 127: "Pre-operational"}
"""CiA 301's NMT states, as a heartbeat carries them (bit 7 aside, node guarding's toggle)."""
STATUS_ACTIVE_MASK = 0x0007
STATUS_READY = 0x0008
"""Set while no fault is pending."""

FeedbackSampling = Literal["at_sync", "after_cycle"]
"""When the feedback frame that answers SYNC k measured the velocity: at that SYNC (a CiA
301 synchronous TPDO: sampled when the SYNC comes, sent at once), or at the end of the
cycle the SYNC began (a drive that runs its cycle first and answers at its end, as
ramprig's DBC describes). One cycle apart: read with the other rule, a model comes out one
cycle too slow or too fast."""


SAMPLING_WORDS: dict[str, str] = {
    "at_sync": "sampled at each SYNC",
    "after_cycle": "measured at the end of each cycle",
    "bus": "timed by the bus (a free-running drive)",
}
"""How a record read its feedback, in words: by each rule, or by bus timestamps."""


def feedback_read(sampling: FeedbackSampling, timestamped: bool) -> str:
    """How a record reads its feedback (a key of ``SAMPLING_WORDS``): by the drive's rule,
    or, a free-running drive's, by bus timestamps whatever the rule."""
    return "bus" if timestamped else sampling


def feedback_sampling(protocol: str, given: FeedbackSampling | None) -> FeedbackSampling:
    """The drive's rule: as given, else its protocol's (CANopen's is CiA 301's)."""
    if given is not None:
        return given
    return "at_sync" if protocol == "canopen" else "after_cycle"


@dataclass(frozen=True)
class DeviceObjects:
    """Which objects the rig commands and reads, and their units (``[drive.objects]``)."""

    setpoint: int = bounded(0x6300, min=0x1000, max=0xFFFF)
    setpoint_m_s: float = bounded(1e-4, min=1e-9, max=1.0, min_exclusive=True)
    """Metres per second per count of the set-point."""
    actual_velocity: int = bounded(0x6301, min=0x1000, max=0xFFFF)
    actual_velocity_m_s: float = bounded(1e-6, min=1e-9, max=1.0, min_exclusive=True)
    control_word: int = bounded(0x6040, min=0x1000, max=0xFFFF)
    status_word: int = bounded(0x6041, min=0x1000, max=0xFFFF)
    saturated_bit: int | None = bounded(8, min=0, max=15)
    """Status-word bit set while a limit of the drive acted (manufacturer-specific); none:
    the rig cannot see saturation."""


@dataclass(frozen=True)
class DriveConfig:
    """``[drive]``: the protocol the drive speaks and what describes it."""

    protocol: Literal["dbc", "canopen"] = "dbc"
    name: str | None = None
    """How the history knows this drive (``rig history --drive``) when it tells no CANopen
    identity (0x1018) of its own: a DBC drive. Default: the simulated plant's name on the
    virtual bus, else the bench config's file name."""
    dbc: str | None = None
    """The drive's DBC, relative to the bench config's folder; ramprig's drive.dbc if not
    given. Its names: ``dbc_names``."""
    dbc_names: DbcNames = field(default_factory=DbcNames)
    eds: str | None = None
    """The drive's EDS, relative to the bench config's folder; the bundled drive.eds if
    not given."""
    objects: DeviceObjects = field(default_factory=DeviceObjects)
    heartbeat_ms: int = bounded(100, min=10, max=10000)
    """Producer heartbeat time the rig writes to 0x1017; it gives up on the drive after
    three periods without one."""
    sdo_timeout_s: float = bounded(0.3, min=0.01, max=10.0)
    command_deadline_ms: int = bounded(100, min=0, max=65535)
    """CANopen: written to the event timer of the drive's RPDO (0x14xx.5), CiA 301's deadline
    monitoring: no command for this long and the drive itself reports EMCY 0x8250 and takes
    its fault reaction, whatever became of the rig (a hung process whose kernel still sends
    SYNC, a dead one, a pulled cable). 0: not written, the drive's own timeouts only."""
    feedback_sampled: FeedbackSampling | None = None
    """When the drive's feedback answering SYNC k measured the velocity (``FeedbackSampling``);
    not given: at the SYNC for CANopen, after the cycle for a DBC drive. Not used for a
    free-running drive (``clock = "free"``), whose feedback is timed by the bus."""

    @property
    def sampling(self) -> FeedbackSampling:
        return feedback_sampling(self.protocol, self.feedback_sampled)


class DeviceError(ConfigError):
    """An EDS that cannot be read, or that lacks what the mapping names."""


@dataclass(frozen=True)
class PdoEntry:
    """One mapped object, where it sits in its PDO."""

    index: int
    subindex: int
    offset_bits: int
    length_bits: int


class Device:
    """One EDS and one mapping; ``od(node_id)`` gives each node its own dictionary."""

    def __init__(self, eds: Path, objects: DeviceObjects, heartbeat_ms: int = 100) -> None:
        self.eds = eds
        self.objects = objects
        self.heartbeat_ms = heartbeat_ms
        from canopen.objectdictionary import ODVariable

        od = self.od(1)
        for name in ("setpoint", "actual_velocity", "control_word", "status_word"):
            index = getattr(objects, name)
            obj = od.get(index)
            if not isinstance(obj, ODVariable):
                raise DeviceError(f"{eds}: drive.objects.{name}: no variable 0x{index:04X}")
            if not obj.pdo_mappable:
                raise DeviceError(
                    f"{eds}: drive.objects.{name}: 0x{index:04X} ({obj.name}) cannot be mapped "
                    "to a PDO (PDOMapping=0)"
                )

    @classmethod
    def load(cls, eds: Path | None = None, objects: DeviceObjects | None = None,
             heartbeat_ms: int = 100) -> Device:  # fmt: skip
        """The bundled ``drive.eds``, or a device of one's own."""
        return cls(eds if eds is not None else bundled(DRIVE_EDS), objects or DeviceObjects(),
                   heartbeat_ms)  # fmt: skip

    def od(self, node_id: int) -> canopen.ObjectDictionary:
        """The EDS's object dictionary, a fresh one each call (the rig's node and the
        simulated drive's must not share one), parsed once while the file is unchanged."""
        try:
            return pickle.loads(_parsed_od(str(self.eds), node_id))
        except OSError as exc:
            raise DeviceError(f"{self.eds}: cannot load the EDS: {exc}") from None

    def parameters(self, od: canopen.ObjectDictionary) -> list[tuple[int, int, str]]:
        """(index, subindex, name) of what the rig reads into each run's result: the
        identity and versions, and every readable parameter of the device (manufacturer
        and profile objects that no PDO carries)."""
        from canopen.objectdictionary import ODArray, ODRecord, ODVariable

        mapped = {
            self.objects.setpoint,
            self.objects.actual_velocity,
            self.objects.control_word,
            self.objects.status_word,
        }
        out: list[tuple[int, int, str]] = []
        for obj in od.values():
            index = obj.index
            communication = index in (0x1000, 0x1008, 0x1009, 0x100A, 0x1017, 0x1018)
            if not communication and (index < 0x2000 or index in mapped):
                continue
            members: list[Any] = (
                [obj] if isinstance(obj, ODVariable) else
                [m for m in obj.values() if m.subindex > 0] if isinstance(obj, ODRecord | ODArray)
                else []
            )  # fmt: skip
            for var in members:
                if var.readable:
                    out.append((index, var.subindex, var.name))
        return out


def type_limits(od: Any) -> tuple[int, int]:
    """The integer range of an object's data type."""
    bits = len(od)
    if od.data_type in (0x2, 0x3, 0x4):  # INTEGER8/16/32
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


@while_unchanged
def _parsed_od(eds: str, node_id: int) -> bytes:
    """An EDS parsed (canopen's ``import_od``: 4 ms, three times a CANopen run) and pickled:
    each caller unpickles a dictionary of its own in a twentieth of that."""
    import canopen

    try:
        return pickle.dumps(canopen.import_od(eds, node_id))
    except (OSError, ValueError, KeyError) as exc:
        raise DeviceError(f"{eds}: cannot load the EDS: {exc}") from None
    except Exception as exc:  # configparser's errors: a file that is not an EDS
        raise DeviceError(f"{eds}: not an EDS: {type(exc).__name__}: {exc}") from None


def read_raw(var: Any) -> Any:
    """A PDO variable's value, as canopen's ``Variable.raw`` gives it, without the log
    line that property formats at every read whether anyone logs or not (a tenth of a
    CANopen cycle)."""
    return var.od.decode_raw(var.data)


class PdoField:
    """One mapped integer object as bits of its PDO's payload (little-endian, as CiA 301
    packs PDOs): the value canopen's ``read_raw`` of the variable gives, and the payload its
    ``raw`` setter leaves, without the variable's slicing, struct and log line. Compiled
    once from a map, for the objects both sides read and write every cycle."""

    def __init__(self, var: Any) -> None:
        from canopen.objectdictionary.datatypes import SIGNED_TYPES

        self.shift = var.offset
        self.mask = (1 << var.length) - 1
        self.sign_bit = 1 << (var.length - 1) if var.od.data_type in SIGNED_TYPES else 0

    @classmethod
    def of(cls, var: Any) -> PdoField | None:
        """None where the library must do it: not an integer object, not on byte
        boundaries, or mapped with fewer bits than its type has."""
        from canopen.objectdictionary.datatypes import INTEGER_TYPES

        od = var.od
        if od.data_type not in INTEGER_TYPES or var.offset % 8 or var.length != len(od):
            return None
        return cls(var)

    def read(self, word: int) -> int:
        raw = (word >> self.shift) & self.mask
        return raw - (self.mask + 1) if raw & self.sign_bit else raw

    def write(self, word: int, value: int) -> int:
        return (word & ~(self.mask << self.shift)) | ((value & self.mask) << self.shift)


def compiled_fields(*variables: Any) -> tuple[PdoField, ...] | None:
    """Each of a PDO's ``variables`` as a ``PdoField``, in order; None when any one cannot
    be (the library's variables then do them all)."""
    fields = tuple(PdoField.of(var) for var in variables)
    return None if None in fields else fields  # type: ignore[return-value]


def to_counts(value: float, scale: float, od: Any) -> int:
    """``value`` in counts of ``scale``, held inside the object's type (NaN: 0)."""
    counts = round(value / scale) if math.isfinite(value) else 0
    lo, hi = type_limits(od)
    return int(min(max(counts, lo), hi))


def device_for(drive: DriveConfig, folder: Path) -> Device:
    """The device a bench config's ``[drive]`` describes (paths relative to ``folder``)."""
    eds = None
    if drive.eds is not None:
        eds = Path(drive.eds) if Path(drive.eds).is_absolute() else folder / drive.eds
        if not eds.is_file():
            raise DeviceError(f"drive.eds: {eds}: no such file")
    return Device.load(eds, drive.objects, drive.heartbeat_ms)


def contract_for(drive: DriveConfig, folder: Path) -> Contract:
    """The DBC a bench config's ``[drive]`` names, with its names (paths relative to
    ``folder``)."""
    dbc = None
    if drive.dbc is not None:
        dbc = Path(drive.dbc) if Path(drive.dbc).is_absolute() else folder / drive.dbc
        if not dbc.is_file():
            raise DeviceError(f"drive.dbc: {dbc}: no such file")
    return Contract.for_drive(dbc, drive.dbc_names)
