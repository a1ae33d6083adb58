"""The error base both sides share, and the one way an exception becomes one line.

``ConfigError``: a config value, a contract file or an option that cannot be used, named by
its key; the CLIs print it as one line with exit code 2. ``one_line``: the text of any
exception (ours or another library's) on one line, for messages that quote it.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range; names the key."""


def one_line(exc: BaseException) -> str:
    """An exception's text on one line, or its type's name when it has none."""
    return " ".join(str(exc).split()) or type(exc).__name__
