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

import cantools

from ramprig_configs import DRIVE_DBC, path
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
    def __init__(self, db: Any, source: Path, names: Mapping[str, str] | None = None) -> None:
        self.source = source
        self._db = db
        self.names = dict(ROLES) | dict(names or {})
        self._messages = {}
        for role, name in self.names.items():
            try:
                self._messages[role] = db.get_message_by_name(name)
            except KeyError:
                raise ContractError(
                    f"{source}: not the drive's DBC: no message {name!r} for the {role} frame"
                ) from None

    @classmethod
    def load(cls, dbc: Path | None = None, names: Mapping[str, str] | None = None) -> Contract:
        """The bundled ``drive.dbc``, or a DBC file of one's own."""
        source = dbc if dbc is not None else path(DRIVE_DBC)
        try:
            db = cantools.database.load_file(str(source))
        except (OSError, ValueError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ContractError(f"{source}: cannot load the DBC: {exc}") from None
        return cls(db, Path(source), names)

    def message(self, role: str) -> Any:
        """The cantools message that plays ``role``."""
        return self._messages[role]

    def frame_id(self, role: str, node_id: int) -> int:
        msg = self._messages[role]
        return msg.frame_id + (node_id - 1 if self._attribute(msg, "NodeScoped") else 0)

    def data_id(self, role: str) -> int:
        """The E2E profile 2 data id, 0 for an unprotected message."""
        return self._attribute(self._messages[role], "E2EDataId")

    def field(self, role: str, signal: str) -> Field:
        s = self._messages[role].get_signal_by_name(signal)
        return Field(s.name, float(s.scale), float(s.offset), float(s.minimum),
                     float(s.maximum), int(s.length))  # fmt: skip

    def value(self, role: str, signal: str, choice: str) -> int:
        """The number the DBC's value table gives ``choice`` (``VAL_``)."""
        choices = self._messages[role].get_signal_by_name(signal).choices or {}
        for number, named in choices.items():
            if str(named) == choice:
                return int(number)
        raise ContractError(f"{self.source}: {role}.{signal} has no value named {choice!r}")

    def cycle_time_s(self, role: str) -> float | None:
        ms = self._messages[role].cycle_time
        return ms / 1000 if ms else None

    @staticmethod
    def _attribute(msg: Any, name: str) -> int:
        attr = msg.dbc.attributes.get(name) if msg.dbc is not None else None
        return int(attr.value) if attr is not None else 0
