"""What a rig has set on a drive and not yet given back, on disk before each write.

A rig killed outright (SIGKILL, a power cut) gives nothing back: the drive keeps the rig's
heartbeat and command deadline. On a bench whose drive is not reset before a run
(``reset_drive = false``) the next rig would read those as the drive's own and, after its
run, give them back as such. The journal is written before the rig's first write to a drive
and removed once everything is given back; the next rig that finds one, and finds the drive
still holding what it says was set, gives back the values the journal says were found.

One file per drive (bus interface, channel, node id) in the rig's state folder:
``$RAMPRIG_STATE_DIR``, else ``$XDG_STATE_HOME/ramprig``, else ``~/.local/state/ramprig``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import StorageError
from rig.io.storage import atomic_write_text


@dataclass(frozen=True)
class Setting:
    """One object the rig set on the drive for its runs, and the value it found there."""

    index: int
    subindex: int
    what: str
    found: int
    value: int

    @property
    def key(self) -> str:
        return object_key(self.index, self.subindex)

    def as_dict(self) -> dict[str, Any]:
        return {"object": self.key, "what": self.what, "found": self.found, "set": self.value}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Setting:
        index, _, sub = str(doc["object"]).partition(".")
        return cls(int(index, 16), int(sub or 0), str(doc["what"]), int(doc["found"]),
                   int(doc["set"]))  # fmt: skip


def object_key(index: int, subindex: int) -> str:
    """An object dictionary entry as CiA 301 writes it: 0x1017, 0x1400.5."""
    return f"0x{index:04X}" + (f".{subindex}" if subindex else "")


def state_dir() -> Path:
    if os.environ.get("RAMPRIG_STATE_DIR"):
        return Path(os.environ["RAMPRIG_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state"
    return Path(base) / "ramprig"


class Journal:
    """The journal of one drive: read once when the rig starts with it, rewritten before
    each write, removed when nothing is lent any more."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.problem: str | None = None
        """Why the journal could not be written (the run goes on; a rig killed in it would
        leave the drive's values unknown, as before there was a journal)."""

    @classmethod
    def for_drive(cls, interface: object, channel: object, node_id: int) -> Journal:
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{interface}-{channel}-node{node_id}")
        return cls(state_dir() / "lent" / f"{name}.json")

    def earlier(self) -> list[Setting]:
        """What an earlier rig set and did not give back; empty if there is no journal or
        it cannot be read (then nothing is known, as without one)."""
        try:
            doc = json.loads(self.path.read_text())
            return [Setting.from_dict(entry) for entry in doc["lent"]]
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return []

    def write(self, settings: list[Setting]) -> None:
        """The journal holds ``settings`` (removed when there are none)."""
        if not settings:
            self.clear()
            return
        doc = {"pid": os.getpid(), "lent": [s.as_dict() for s in settings]}
        try:
            atomic_write_text(self.path, json.dumps(doc, indent=2) + "\n")
        except StorageError as exc:
            self.problem = f"{exc}: were this rig killed, the drive's own values would be lost"

    def clear(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink(missing_ok=True)
