"""The frame log: a python-can writer chosen by suffix, flushed as frames flow, never fatal.

A writer that fails (disk full) must not stop the run mid-ramp: the error is kept, logging
stops, and the loop aborts the run through the safe ramp-down. Flushing every
``FLUSH_EVERY`` frames (and BLF containers of 2 KB) keeps all but the last few dozen frames
readable even if the process is killed outright.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import can

from rig.errors import one_line

FLUSH_EVERY = 40
BLF_CONTAINER_BYTES = 2048
BLF_COMPRESSION = 1
"""zlib's fastest level: on 2 KB containers it gives a log 6 % larger than the default
level 6 in 10 % less of the loop's time for it (3.0 against 3.2 us a frame)."""


class FrameLog:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.writer: Any
        if path.suffix.lower() == ".blf":
            # Directly: ``can.Logger`` reads the installed packages' entry points for writer
            # plugins at every log it opens (milliseconds a run).
            self.writer = can.BLFWriter(str(path), max_container_size=BLF_CONTAINER_BYTES,
                                        compression_level=BLF_COMPRESSION)  # fmt: skip
        else:
            self.writer = can.Logger(str(path))
        self.error: str | None = None
        self.written = 0

    def __call__(self, frame: can.Message) -> None:
        if self.error is not None:
            return
        if isinstance(frame.channel, str):
            # BLF keeps channel numbers only, taken from the digits of a name: a virtual
            # channel "bench_20261214" would overflow the field. One bus per log anyway.
            frame.channel = None
        try:
            self.writer(frame)
            self.written += 1
            if self.written % FLUSH_EVERY == 0:
                file = getattr(self.writer, "file", None)
                if file is not None:
                    file.flush()
        except (OSError, ValueError, struct.error) as exc:
            self.error = f"frame log {self.path.name}: {one_line(exc)}"

    def stop(self) -> None:
        try:
            self.writer.stop()
        except (OSError, ValueError) as exc:
            if self.error is None:
                self.error = f"frame log {self.path.name}: {one_line(exc)}"
