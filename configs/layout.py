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

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
)
from cantools.database.errors import DecodeError, EncodeError


@dataclass(frozen=True, slots=True)
class _Signal:
    name: str
    key: str | None
    """The caller's name for it (None: encoded at ``default``, not decoded)."""
    default: Any
    """What it is sent as when the values leave it out."""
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
    scale: Any
    offset: Any
    rounding: str
    """How cantools' scaled-to-raw rounds, done inline (a call less a signal):
    ``round(value)`` (its identity conversion), ``round((value - offset) / scale)`` (its
    plain linear one), or by calling it (``to_raw``)."""
    linear: bool
    """cantools' raw-to-scaled is ``raw * scale + offset`` (every conversion without a
    value table): done inline."""
    minimum: float | None
    maximum: float | None
    tolerance: float
    """cantools' slack on the range check: a millionth of the scale."""
    choices: Mapping[int, Any] | None


class Layout:
    """Encode and decode one message's payload as cantools' ``Message.encode``
    (``padding=False``) and ``decode`` (``decode_choices=False``) would.

    ``keys`` (the DBC's signal name -> the caller's) renames signals on both ways, so a
    caller with names of its own (``Contract``: ramprig's) builds no dict to translate
    them a frame; a signal it does not name is sent at the DBC's initial value (else 0) and
    left out of what ``decode`` gives."""

    def __init__(self, message: Any, keys: Mapping[str, str] | None = None) -> None:
        self.name = message.name
        self.length = message.length
        named = {s.name: s.name for s in message.signals} if keys is None else keys
        self._signals = tuple(_compile(s, named.get(s.name)) for s in message.signals)
        # What each loop reads of a signal, unpacked from one tuple a signal: attribute
        # reads were most of a frame's time.
        self._encoding = tuple(
            (s.key, s.default, s.rounding, s.scale, s.offset,
             -math.inf if s.minimum is None else s.minimum - s.tolerance,
             math.inf if s.maximum is None else s.maximum + s.tolerance,
             s.low, s.high, s.mask, s.start, s)
            for s in self._signals
        )  # fmt: skip
        self._decoding = tuple(
            (s.key, s.start, s.mask, s.sign_bit, s.linear, s.scale, s.offset, s.to_scaled)
            for s in self._signals
            if s.key is not None
        )

    @classmethod
    def of(cls, message: Any, keys: Mapping[str, str] | None = None) -> Layout | None:
        """A layout, or None where cantools must do it (what this one does not handle)."""
        if message.is_container or message.is_multiplexed() or not message.signals:
            return None
        for s in message.signals:
            if s.byte_order != "little_endian" or s.conversion.is_float:
                return None
        return cls(message, keys)

    def encode(self, values: Mapping[str, Any], strict: bool = True) -> bytes | None:
        """The payload; None for a value that is not a number (a choice's name: cantools')."""
        word = 0
        overflow = None  # raised after every range check, as cantools checks them first
        for key, default, rounding, scale, offset, lo, hi, raw_lo, raw_hi, mask, start, s in (
            self._encoding
        ):  # fmt: skip
            value = default if key is None else values.get(key, default)
            if not isinstance(value, (int, float)):
                return None
            if rounding is _IDENTITY:
                raw = round(value)
            elif rounding is _LINEAR_ROUND:
                raw = round((value - offset) / scale)
            else:
                raw = s.to_raw(value)
            if strict and (value < lo or value > hi) and not (s.choices and raw in s.choices):
                raise self._out_of_range(s, value)
            if raw_lo <= raw <= raw_hi:
                word |= (raw & mask) << start
            elif overflow is None:
                kind = "Signed" if s.sign_bit else "Unsigned"
                overflow = OverflowError(f"{kind} integer value {raw} out of range.")
        if overflow is not None:
            raise overflow
        return word.to_bytes(self.length, "little")

    def _out_of_range(self, s: _Signal, value: float) -> EncodeError:
        """cantools' words for a value outside the signal's range (the minimum first)."""
        if s.minimum is not None and value < s.minimum - s.tolerance:
            return EncodeError(
                f'Expected signal "{s.name}" value greater than or equal to '
                f'{s.minimum} in message "{self.name}", but got {value}.'
            )
        return EncodeError(
            f'Expected signal "{s.name}" value smaller than or equal to '
            f'{s.maximum} in message "{self.name}", but got {value}.'
        )

    def decode(self, data: bytes, scaling: bool = True) -> dict[str, Any]:
        if len(data) != self.length:
            raise DecodeError(f"Wrong data size: {len(data)} instead of {self.length} bytes")
        word = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        for key, start, mask, sign_bit, linear, scale, offset, to_scaled in self._decoding:
            raw = (word >> start) & mask
            if raw & sign_bit:
                raw -= mask + 1
            if scaling:
                raw = raw * scale + offset if linear else to_scaled(raw, False)
            out[key] = raw
        return out


_IDENTITY, _LINEAR_ROUND, _CALL = "identity", "linear", "call"
_ROUNDING = {IdentityConversion: _IDENTITY, LinearConversion: _LINEAR_ROUND}
_LINEAR = (LinearConversion, IdentityConversion, LinearIntegerConversion)


def _compile(signal: Any, key: str | None) -> _Signal:
    bits = signal.length
    mask = (1 << bits) - 1
    signed = signal.is_signed
    conversion = signal.conversion
    return _Signal(
        name=signal.name,
        key=key,
        default=signal.initial if signal.initial is not None else 0,
        start=signal.start,
        mask=mask,
        sign_bit=1 << (bits - 1) if signed else 0,
        low=-(1 << (bits - 1)) if signed else 0,
        high=(1 << (bits - 1)) - 1 if signed else mask,
        to_raw=conversion.numeric_scaled_to_raw,
        to_scaled=conversion.raw_to_scaled,
        scale=conversion.scale,
        offset=conversion.offset,
        rounding=_ROUNDING.get(type(conversion), _CALL),
        linear=type(conversion) in _LINEAR,
        minimum=signal.minimum,
        maximum=signal.maximum,
        tolerance=abs(signal.conversion.scale) * 1e-6,
        choices=signal.conversion.choices,
    )
