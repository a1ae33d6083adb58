"""The drive's CAN contract, loaded once from its DBC and handed to both sides.

The DBC says everything about a frame: its id (node-scoped messages, DBC attribute
``NodeScoped``, move with the node id as CANopen's COB-IDs do), its length, every signal's
size, scale, offset and range, the E2E data id of protected messages (``E2EDataId``), the
names of protocol values (``VAL_`` tables: NMT commands and states, EMCY codes). The rig's
codec and the simulated drive's codec each read them from one ``Contract`` instead of
typing a number twice. Roles name what a frame is for; ``names`` maps them to a DBC's own
message names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ramprig_configs import DRIVE_DBC, path
from ramprig_configs.filecache import while_unchanged
from ramprig_configs.tomlconfig import ConfigError

ROLES = {
    "nmt": "NMT",
    "sync": "SYNC",
    "command": "RigCommand",
    "feedback": "DriveFeedback",
    "heartbeat": "Heartbeat",
    "emergency": "Emergency",
}
"""Each role and the message that plays it in ramprig's own DBC."""

SIGNALS: dict[str, dict[str, bool]] = {
    "nmt": {"Command": True, "NodeId": True},
    "sync": {},
    "command": {"VelocitySetpoint": True, "Enable": True, "Cycle": False,
                "AliveCounter": False, "CRC": False},
    "feedback": {"MeasuredVelocity": True, "Enabled": True, "Fault": True, "Saturated": False,
                 "CommandValid": False, "SetpointEcho": False, "Cycle": False,
                 "AliveCounter": False, "CRC": False},
    "heartbeat": {"NmtState": True},
    "emergency": {"ErrorCode": True, "ErrorRegister": False, "FaultDetail": False},
}  # fmt: skip
"""Each role's signals by their names in ramprig's DBC (the codecs' keys), and whether a
drive's DBC must have them. Without a Cycle, frames match in order; the E2E CRC and alive
counter only where the DBC declares both and an ``E2EDataId``."""


@dataclass(frozen=True)
class DbcNames:
    """``[drive.dbc_names]``: the messages and signals of a drive's own DBC that play
    ramprig's roles (defaults: ramprig's DBC). Sizes, scales, byte order and ids come from
    the DBC; the alive counter and CRC are used where the DBC has them (and an E2EDataId),
    the cycle echo where it has one; Saturated is optional."""

    command: str = "RigCommand"
    feedback: str = "DriveFeedback"
    heartbeat: str = "Heartbeat"
    emergency: str = "Emergency"
    nmt: str = "NMT"
    sync: str = "SYNC"
    setpoint: str = "VelocitySetpoint"
    """command: the velocity set-point, m/s after the DBC's scale."""
    enable: str = "Enable"
    actual_velocity: str = "MeasuredVelocity"
    """feedback: the measured velocity, m/s after the DBC's scale."""
    status: str = "Enabled"
    """feedback: the drive is enabled."""
    fault: str = "Fault"
    saturated: str = "Saturated"
    alive_counter: str = "AliveCounter"
    crc: str = "CRC"
    cycle: str = "Cycle"

    def messages(self) -> dict[str, str]:
        return {role: getattr(self, role) for role in ROLES}

    def signals(self) -> dict[str, dict[str, str]]:
        """role -> {ramprig's name -> this DBC's}, where they differ."""
        both = {"AliveCounter": self.alive_counter, "CRC": self.crc, "Cycle": self.cycle}
        table = {
            "command": {"VelocitySetpoint": self.setpoint, "Enable": self.enable, **both},
            "feedback": {"MeasuredVelocity": self.actual_velocity, "Enabled": self.status,
                         "Fault": self.fault, "Saturated": self.saturated, **both},
        }  # fmt: skip
        return {role: {k: v for k, v in m.items() if k != v} for role, m in table.items()}


class ContractError(ConfigError):
    """A DBC that cannot be read, or lacks what a role needs."""


@dataclass(frozen=True)
class Field:
    """One signal as the DBC defines it: what a codec needs to fill it in and read it."""

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    bits: int

    @property
    def modulo(self) -> int:
        """Values a counter of this size takes before it wraps."""
        return 1 << self.bits

    def clamp(self, value: float) -> float:
        return min(max(value, self.minimum), self.maximum)

    def quantise(self, value: float) -> float:
        """What the frame carries for ``value``: a whole number of steps of the scale."""
        return round((value - self.offset) / self.scale) * self.scale + self.offset


class Contract:
    def __init__(
        self,
        db: Any,
        source: Path,
        names: Mapping[str, str] | None = None,
        signals: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        """``names``: role -> message name; ``signals``: role -> {ramprig's signal name ->
        the DBC's}, for a drive's own DBC."""
        self.source = source
        self._db = db
        self.names = dict(ROLES) | dict(names or {})
        self._messages = {}
        self._signals: dict[str, dict[str, str]] = {}
        """role -> {ramprig's name -> the DBC's}, for the signals the message has."""
        for role, name in self.names.items():
            try:
                msg = self._messages[role] = db.get_message_by_name(name)
            except KeyError:
                raise ContractError(
                    f"{source}: not the drive's DBC: no message {name!r} for the {role} frame"
                ) from None
            renamed = dict((signals or {}).get(role, {}))
            present = {sig.name for sig in msg.signals}
            self._signals[role] = {}
            for key, required in SIGNALS[role].items():
                actual = renamed.get(key, key)
                if actual in present:
                    self._signals[role][key] = actual
                elif required or key in renamed:
                    raise ContractError(
                        f"{source}: message {name} ({role}) has no signal {actual!r}"
                    )
        # What every frame asks for, read from the DBC once: its attributes, and the values
        # a message's signals that ramprig does not set are sent with.
        self._data_ids = {r: self._attribute(m, "E2EDataId") for r, m in self._messages.items()}
        self._scoped = {r: self._attribute(m, "NodeScoped") for r, m in self._messages.items()}
        self._protected = {
            r: bool(self._data_ids[r]) and {"CRC", "AliveCounter"} <= set(self._signals[r])
            for r in self._messages
        }
        from ramprig_configs.layout import Layout  # cantools', as the db is

        self._fields: dict[tuple[str, str], Field] = {}
        self._layouts = {
            r: Layout.of(m, {dbc: key for key, dbc in self._signals[r].items()})
            for r, m in self._messages.items()
        }
        """Each message's layout compiled once, by ramprig's signal names (None: cantools
        encodes it)."""
        self._initial = {
            r: {sig.name: sig.initial if sig.initial is not None else 0 for sig in m.signals}
            for r, m in self._messages.items()
        }

    @classmethod
    def load(
        cls,
        dbc: Path | None = None,
        names: Mapping[str, str] | None = None,
        signals: Mapping[str, Mapping[str, str]] | None = None,
    ) -> Contract:
        """The bundled ``drive.dbc``, or a DBC file of one's own."""
        source = dbc if dbc is not None else path(DRIVE_DBC)
        try:
            db = _parse(str(source))
        except OSError as exc:
            raise ContractError(f"{source}: cannot load the DBC: {exc}") from None
        return cls(db, Path(source), names, signals)

    @classmethod
    def for_drive(cls, dbc: Path | None, names: DbcNames) -> Contract:
        """A drive's DBC with its names (``[drive]``)."""
        return cls.load(dbc, names.messages(), names.signals())

    def has(self, role: str, signal: str) -> bool:
        """Whether the drive's DBC has ``signal`` (ramprig's name) in ``role``'s message."""
        return signal in self._signals[role]

    def protected(self, role: str) -> bool:
        """E2E profile 2: an ``E2EDataId`` and both a CRC and an alive counter."""
        return self._protected[role]

    def encode(self, role: str, values: Mapping[str, Any], strict: bool = True) -> bytes:
        """A payload from values by ramprig's signal names; what the message lacks is left
        out, what only the drive's DBC has is sent as its initial value (or 0)."""
        layout = self._layouts[role]
        if layout is not None and (payload := layout.encode(values, strict)) is not None:
            return payload
        msg = self._messages[role]
        if not msg.signals:
            return b""
        names = self._signals[role]
        data = dict(self._initial[role])
        data.update({names[k]: v for k, v in values.items() if k in names})
        return bytes(msg.encode(data, strict=strict))

    def decode(self, role: str, data: bytes, scaling: bool = True) -> dict[str, Any]:
        """A payload's values by ramprig's signal names (the ones the message has)."""
        layout = self._layouts[role]
        if layout is not None:
            return layout.decode(data, scaling)
        msg = self._messages[role]
        if not msg.signals:
            return {}
        raw = msg.decode(data, decode_choices=False, scaling=scaling)
        return {key: raw[name] for key, name in self._signals[role].items()}

    def message(self, role: str) -> Any:
        """The cantools message that plays ``role``."""
        return self._messages[role]

    def frame_id(self, role: str, node_id: int) -> int:
        return self._messages[role].frame_id + (node_id - 1 if self._scoped[role] else 0)

    def data_id(self, role: str) -> int:
        """The E2E profile 2 data id, 0 for an unprotected message."""
        return self._data_ids[role]

    def field(self, role: str, signal: str) -> Field:
        """Signal ``signal`` (ramprig's name) of ``role``'s message as the DBC defines it."""
        known = self._fields.get((role, signal))
        if known is None:
            s = self._messages[role].get_signal_by_name(self._signals[role][signal])
            known = self._fields[role, signal] = Field(
                s.name, float(s.scale), float(s.offset), float(s.minimum), float(s.maximum),
                int(s.length),
            )  # fmt: skip
        return known

    def choices(self, role: str, signal: str) -> dict[int, str]:
        """The DBC's value table of a signal (``VAL_``), number to name; empty without one."""
        sig = self._messages[role].get_signal_by_name(self._signals[role][signal])
        return {int(number): str(named) for number, named in (sig.choices or {}).items()}

    def value(self, role: str, signal: str, choice: str, standard: int | None = None) -> int:
        """The number the DBC's value table gives ``choice`` (``VAL_``); a DBC without a
        table for the signal gets ``standard`` (CiA 301's number), if there is one."""
        sig = self._messages[role].get_signal_by_name(self._signals[role][signal])
        choices = sig.choices or {}
        for number, named in choices.items():
            if str(named) == choice:
                return int(number)
        if not choices and standard is not None:
            return standard
        raise ContractError(f"{self.source}: {role}.{signal} has no value named {choice!r}")

    def cycle_time_s(self, role: str) -> float | None:
        ms = self._messages[role].cycle_time
        return ms / 1000 if ms else None

    @staticmethod
    def _attribute(msg: Any, name: str) -> int:
        attr = msg.dbc.attributes.get(name) if msg.dbc is not None else None
        return int(attr.value) if attr is not None else 0


@while_unchanged
def _parse(source: str) -> Any:
    """The DBC as cantools reads it. Nothing changes a loaded database, so contracts share
    one while the file is unchanged."""
    import cantools  # when a contract is loaded, not when its names are read

    try:
        return cantools.database.load_file(source)
    except (OSError, ValueError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise ContractError(f"{source}: cannot load the DBC: {exc}") from None
    except Exception as exc:  # cantools' parser errors: a file that is not a DBC
        raise ContractError(f"{source}: not a DBC: {type(exc).__name__}: {exc}") from None
