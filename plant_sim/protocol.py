"""The drive's side of the CAN contract: frames by role and signal name, via cantools.

Everything about a frame comes from the ``Contract`` (``ramprig_configs.contract``): ids,
lengths, signal layouts, node scoping, E2E data ids, protocol values. Messages with an E2E
data id carry an AUTOSAR E2E profile 2 CRC (cantools' ``autosar.end_to_end``, CRC-8 0x2F over
the payload and the data id) and an alive counter. Profile 2 takes the data id from a
16-entry list indexed by the counter; this protocol uses one id per message for all values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from ramprig_configs.contract import Contract
from ramprig_configs.e2e import apply_profile2_crc, check_profile2_crc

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

    modulo: int = 16
    last: int | None = None

    def accept(self, counter: int) -> None:
        previous, self.last = self.last, counter
        if previous is None:
            return
        delta = (counter - previous) % self.modulo
        if delta == 0:
            raise FrameError("counter", f"alive counter repeated ({counter}): stale frame")
        if delta > MAX_COUNTER_DELTA:
            raise FrameError(
                "counter", f"alive counter jumped from {previous} to {counter}: frames lost"
            )


@dataclass
class Codec:
    """Encodes and decodes the drive's frames for one node id, by role (``Contract``)."""

    node_id: int = 1
    contract: Contract = field(default_factory=Contract.load)
    _by_id: dict[int, str] = field(init=False, repr=False)
    _ids: dict[str, int] = field(init=False, repr=False)
    _counters: dict[str, int] = field(init=False, repr=False, default_factory=dict)
    _e2e: dict[str, tuple[int, int] | None] = field(init=False, repr=False)
    """role -> (alive counter modulo, data id) of a protected message, else None."""

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"node id must be 1..127 (CANopen), got {self.node_id}")
        c = self.contract
        self._ids = {role: c.frame_id(role, self.node_id) for role in c.names}
        self._by_id = {fid: role for role, fid in self._ids.items()}
        self._e2e = {
            role: (c.field(role, "AliveCounter").modulo, c.data_id(role))
            if c.protected(role)
            else None
            for role in c.names
        }

    def message(self, role: str) -> Any:
        return self.contract.message(role)

    def frame_id(self, role: str) -> int:
        return self._ids[role]

    def cycle_time_s(self, role: str) -> float | None:
        return self.contract.cycle_time_s(role)

    def counter_check(self, role: str) -> CounterCheck | None:
        """The receiver's alive-counter check for ``role``'s frames (None: not protected)."""
        if not self.contract.protected(role):
            return None
        return CounterCheck(self.contract.field(role, "AliveCounter").modulo)

    def encode(
        self, role: str, signals: dict[str, Any], timestamp: float = 0.0, strict: bool = True
    ) -> can.Message:
        """A frame; for E2E messages the alive counter and CRC are filled in here.
        ``strict=False`` skips cantools' range checks for values the caller has clamped."""
        e2e = self._e2e[role]
        if e2e is None:
            payload = self.contract.encode(role, signals, strict=strict)
        else:
            modulo, data_id = e2e
            counter = (self._counters.get(role, -1) + 1) % modulo
            self._counters[role] = counter
            values = signals | {"CRC": 0, "AliveCounter": counter}
            payload = apply_profile2_crc(self.contract.encode(role, values, strict), data_id)
        return can.Message(
            arbitration_id=self._ids[role],
            is_extended_id=False,
            data=payload,
            timestamp=timestamp,
        )

    def decode(self, frame: can.Message) -> tuple[str, dict[str, Any]]:
        """Role and signals of a frame of this protocol; ``FrameError`` says why not."""
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            raise FrameError("foreign", f"0x{frame.arbitration_id:X}: not a frame of the drive")
        role = self._by_id.get(frame.arbitration_id)
        if role is None:
            raise FrameError("foreign", f"0x{frame.arbitration_id:X}: unknown id")
        msg = self.contract.message(role)
        if frame.dlc != msg.length:
            raise FrameError(
                "dlc", f"{msg.name}: {frame.dlc} data bytes, the DBC says {msg.length}"
            )
        data = bytes(frame.data)
        e2e = self._e2e[role]
        if e2e is not None and not check_profile2_crc(data, e2e[1]):
            raise FrameError("crc", f"{msg.name}: CRC mismatch")
        return role, self.contract.decode(role, data)
