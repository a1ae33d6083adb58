"""Typed errors of the identification core.

Every message says what is wrong and what to change, so the CLI can print it as one line.
All are ``ValueError`` subclasses: they describe a bad value, never a programming error.
"""

from __future__ import annotations


class IdentError(ValueError):
    """Base of every error ``ident`` raises on purpose."""


class RecordError(IdentError):
    """The arrays do not form a usable record (lengths, NaN, time order, too short)."""


class InputError(IdentError):
    """The input does not settle to a usable final value, or does not move."""


class OutputError(IdentError):
    """The response's final value is near zero or of the opposite sign to the input's."""


class NotSettledError(IdentError):
    """The record ends before the response has settled (truncation condition, eq. 16).

    ``required_s`` is the record length after the ramp start that the estimate asks for.
    """

    def __init__(self, message: str, required_s: float | None = None) -> None:
        super().__init__(message)
        self.required_s = required_s


class ModelError(IdentError):
    """Coefficients that do not form a valid all-pole model."""
