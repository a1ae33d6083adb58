"""A DBC message's signal layout compiled once into shifts and masks on one integer.

cantools encodes a frame through several generic layers a call (the signals' names checked
against the message, each value's type dispatched, ``bitstruct`` formats for both byte
orders, the payload rebuilt from two integers): a sixth of the lockstep loop, for frames
that are a handful of little-endian integer fields. A ``Layout`` does the same for such a
message with one shift and mask a signal, and keeps cantools' own conversion objects for
the scaling, so the numbers (rounding, int or float) are cantools' to the bit; a message
with a big-endian, float or multiplexed signal has no layout and stays with cantools.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database.errors import DecodeError, EncodeError


@dataclass(frozen=True, slots=True)
class _Signal:
    name: str
    start: int
    mask: int
    sign_bit: int
    """0 for an unsigned signal."""
    low: int
    high: int
    """The raw range its bits hold."""
    to_raw: Any
    """cantools' own scaled-to-raw (its rounding)."""
    to_scaled: Any
    minimum: float | None
    maximum: float | None
    tolerance: float
    """cantools' slack on the range check: a millionth of the scale."""
    choices: Mapping[int, Any] | None


class Layout:
    """Encode and decode one message's payload as cantools' ``Message.encode``
    (``padding=False``) and ``decode`` (``decode_choices=False``) would."""

    def __init__(self, message: Any) -> None:
        self.name = message.name
        self.length = message.length
        self._signals = tuple(_compile(s) for s in message.signals)

    @classmethod
    def of(cls, message: Any) -> Layout | None:
        """A layout, or None where cantools must do it (what this one does not handle)."""
        if message.is_container or message.is_multiplexed() or not message.signals:
            return None
        for s in message.signals:
            if s.byte_order != "little_endian" or s.conversion.is_float:
                return None
        return cls(message)

    def encode(self, values: Mapping[str, Any], strict: bool = True) -> bytes | None:
        """The payload; None for a value that is not a number (a choice's name: cantools')."""
        word = 0
        overflow = None  # raised after every range check, as cantools checks them first
        for s in self._signals:
            value = values[s.name]
            if not isinstance(value, (int, float)):
                return None
            raw = s.to_raw(value)
            if strict and not (s.choices and raw in s.choices):
                if s.minimum is not None and value < s.minimum - s.tolerance:
                    raise EncodeError(
                        f'Expected signal "{s.name}" value greater than or equal to '
                        f'{s.minimum} in message "{self.name}", but got {value}.'
                    )
                if s.maximum is not None and value > s.maximum + s.tolerance:
                    raise EncodeError(
                        f'Expected signal "{s.name}" value smaller than or equal to '
                        f'{s.maximum} in message "{self.name}", but got {value}.'
                    )
            if s.low <= raw <= s.high:
                word |= (raw & s.mask) << s.start
            elif overflow is None:
                kind = "Signed" if s.sign_bit else "Unsigned"
                overflow = OverflowError(f"{kind} integer value {raw} out of range.")
        if overflow is not None:
            raise overflow
        return word.to_bytes(self.length, "little")

    def decode(self, data: bytes, scaling: bool = True) -> dict[str, Any]:
        if len(data) != self.length:
            raise DecodeError(f"Wrong data size: {len(data)} instead of {self.length} bytes")
        word = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        for s in self._signals:
            raw = (word >> s.start) & s.mask
            if raw & s.sign_bit:
                raw -= s.mask + 1
            out[s.name] = s.to_scaled(raw, False) if scaling else raw
        return out


def _compile(signal: Any) -> _Signal:
    bits = signal.length
    mask = (1 << bits) - 1
    signed = signal.is_signed
    return _Signal(
        name=signal.name,
        start=signal.start,
        mask=mask,
        sign_bit=1 << (bits - 1) if signed else 0,
        low=-(1 << (bits - 1)) if signed else 0,
        high=(1 << (bits - 1)) - 1 if signed else mask,
        to_raw=signal.conversion.numeric_scaled_to_raw,
        to_scaled=signal.conversion.raw_to_scaled,
        minimum=signal.minimum,
        maximum=signal.maximum,
        tolerance=abs(signal.conversion.scale) * 1e-6,
        choices=signal.conversion.choices,
    )
