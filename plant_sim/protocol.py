"""The drive's side of ``configs/drive.dbc``: frames by message and signal name, via cantools.

Node-scoped messages (DBC attribute ``NodeScoped``) are defined for node 1 and move with the
node id, as CANopen's COB-IDs do. Messages with an ``E2EDataId`` carry an AUTOSAR E2E
profile 2 CRC (cantools' ``autosar.end_to_end``, CRC-8 0x2F over the payload and the data
id) and a 4-bit alive counter. Profile 2 takes the data id from a 16-entry list indexed by the
counter; this protocol uses one id per message for all counter values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

DEFAULT_DBC = Path(__file__).resolve().parent.parent / "configs" / "drive.dbc"
COUNTER_MODULO = 16
MAX_COUNTER_DELTA = 3
"""A jump of more than this many counts means frames were lost or replayed: rejected."""


class FrameError(ValueError):
    """A frame that must not be used: unknown, wrong length, bad CRC or counter."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class CounterCheck:
    """E2E profile 2 receiver check: a repeated counter is stale, a large jump is a gap."""

    last: int | None = None

    def accept(self, counter: int) -> None:
        previous, self.last = self.last, counter
        if previous is None:
            return
        delta = (counter - previous) % COUNTER_MODULO
        if delta == 0:
            raise FrameError("counter", f"alive counter repeated ({counter}): stale frame")
        if delta > MAX_COUNTER_DELTA:
            raise FrameError(
                "counter", f"alive counter jumped from {previous} to {counter}: frames lost"
            )


@dataclass
class Codec:
    """Encodes and decodes the drive's frames for one node id."""

    node_id: int = 1
    dbc_path: Path = DEFAULT_DBC
    _db: Any = field(init=False, repr=False)
    _by_id: dict[int, Any] = field(init=False, repr=False)
    _counters: dict[str, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"node id must be 1..127 (CANopen), got {self.node_id}")
        try:
            self._db = cantools.database.load_file(str(self.dbc_path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ValueError(f"{self.dbc_path}: cannot load the DBC: {exc}") from None
        self._by_id = {self.frame_id(m.name): m for m in self._db.messages}

    def message(self, name: str) -> Any:
        return self._db.get_message_by_name(name)

    def frame_id(self, name: str) -> int:
        msg = self.message(name)
        scoped = _attribute(msg, "NodeScoped")
        return msg.frame_id + (self.node_id - 1 if scoped else 0)

    def cycle_time_s(self, name: str) -> float | None:
        ms = self.message(name).cycle_time
        return ms / 1000 if ms else None

    def encode(
        self, name: str, signals: dict[str, Any], timestamp: float = 0.0, strict: bool = True
    ) -> can.Message:
        """A frame; for E2E messages the alive counter and CRC are filled in here.
        ``strict=False`` skips cantools' range checks for values the caller has clamped."""
        msg = self.message(name)
        data_id = _attribute(msg, "E2EDataId")
        values = dict(signals)
        if data_id:
            counter = (self._counters.get(name, -1) + 1) % COUNTER_MODULO
            self._counters[name] = counter
            values.update(CRC=0, AliveCounter=counter)
        payload = msg.encode(values, strict=strict) if msg.signals else b""
        if data_id:
            payload = bytes(apply_profile2_crc(payload, data_id))
        return can.Message(
            arbitration_id=self.frame_id(name),
            is_extended_id=False,
            data=payload,
            timestamp=timestamp,
        )

    def decode(self, frame: can.Message) -> tuple[str, dict[str, Any]]:
        """Name and signals of a frame of this protocol; ``FrameError`` says why not."""
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            raise FrameError("foreign", f"0x{frame.arbitration_id:X}: not a frame of the drive")
        msg = self._by_id.get(frame.arbitration_id)
        if msg is None:
            raise FrameError("foreign", f"0x{frame.arbitration_id:X}: unknown id")
        if frame.dlc != msg.length:
            raise FrameError(
                "dlc", f"{msg.name}: {frame.dlc} data bytes, the DBC says {msg.length}"
            )
        data_id = _attribute(msg, "E2EDataId")
        if data_id and not check_profile2_crc(bytes(frame.data), data_id):
            raise FrameError("crc", f"{msg.name}: CRC mismatch")
        signals = msg.decode(bytes(frame.data), decode_choices=False) if msg.signals else {}
        return msg.name, signals


def _attribute(msg: Any, name: str) -> int:
    attr = msg.dbc.attributes.get(name) if msg.dbc is not None else None
    return int(attr.value) if attr is not None else 0
