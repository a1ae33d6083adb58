"""The rig's error tree: one base the CLI turns into ``error: <one line>`` and exit 2."""


class RigError(Exception):
    """Base of errors the rig raises on purpose about its inputs (files, options, configs)."""


class RecordFileError(RigError):
    """A record file that cannot be read as asked: missing, no header, unknown column."""
