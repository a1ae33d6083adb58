"""A real drive the rig halted a campaign on, remembered until a person clears the cause.

A campaign the rig halts itself (its drive's rest not confirmed, a drive that never came
up, another master, a full disk) leaves a mark for its drive (bus interface, channel, node
id) in the rig's state folder (``rig.io.lent.state_dir``). Every later campaign on that
drive, new or resumed, is refused before its first frame until it is started with
``--acknowledge``, which removes the mark: as a machine after a safety stop restarts only on
a person's reset, and a line that re-identifies its drive on a schedule does not command a
faulted one again by itself. A drive simulated in the rig's process starts afresh with
every campaign and gets no mark.
"""

from __future__ import annotations

import contextlib
import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from rig.errors import StorageError
from rig.io.lent import state_dir
from rig.io.storage import atomic_write_text


@dataclass(frozen=True)
class Halt:
    reason: str
    folder: str
    """The campaign that halted."""
    at_utc: str


class HaltMark:
    def __init__(self, path: Path) -> None:
        self.path = path

    @classmethod
    def for_drive(cls, interface: object, channel: object, node_id: int) -> HaltMark:
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{interface}-{channel}-node{node_id}")
        return cls(state_dir() / "halted" / f"{name}.json")

    def read(self) -> Halt | None:
        """The halt, or None if there is no mark. A mark that cannot be read still stands:
        what it said is lost, not cleared."""
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            return Halt(str(doc["reason"]), str(doc["folder"]), str(doc["at_utc"]))
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return Halt(f"its halt mark {self.path} cannot be read ({exc})", "?", "?")

    def write(self, halt: Halt) -> str | None:
        """The mark, or why it could not be written (the campaign's own error says the halt
        either way)."""
        try:
            atomic_write_text(self.path, json.dumps(asdict(halt), indent=2) + "\n")
        except StorageError as exc:
            return f"{exc}: the next campaign on this drive will not know of this halt"
        return None

    def clear(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink(missing_ok=True)
