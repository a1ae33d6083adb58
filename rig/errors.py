"""The rig's error tree: the CLI prints each as ``error: <one line>`` with its exit code.

``RigError`` (exit 2): bad input, refused before anything is sent. ``RunRefusedError`` (exit 1):
the input is fine but the bench is not (another master on the bus, a campaign folder in use
by another rig). ``StorageError`` (exit 1): a file the rig must write cannot be written (a
full disk); the drive was brought to rest first.
"""

from ramprig_configs.errors import ConfigError, one_line

EXIT_OK, EXIT_RUN_FAILED, EXIT_BAD_INPUT, EXIT_DRIFT = 0, 1, 2, 3
"""EXIT_DRIFT: every run went well but the drive has drifted from its baseline
(``rig.app.drift``): a line's scheduler re-commissions on it."""


class RigError(Exception):
    """Base of errors the rig raises on purpose about its inputs (files, options, configs)."""

    exit_code = EXIT_BAD_INPUT


class RecordFileError(RigError):
    """A record file that cannot be read as asked: missing, no header, unknown column."""


class RunRefusedError(RigError):
    """The bench is not safe to command: nothing was sent."""

    exit_code = EXIT_RUN_FAILED


class StorageError(RigError):
    """A file of the campaign cannot be written."""

    exit_code = EXIT_RUN_FAILED


__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_DRIFT",
    "EXIT_OK",
    "EXIT_RUN_FAILED",
    "ConfigError",
    "RecordFileError",
    "RigError",
    "RunRefusedError",
    "StorageError",
    "one_line",
]
