"""Re-identification from raw frames: a run folder, or any python-can log file.

The record is rebuilt from the frames alone, with the same rules the driver applied online
(``rig.driver.Book``): commands by their Cycle field, feedback matched by its echo, stale
counters, bad CRCs and duplicates dropped. The record starts at the first enabled command
and ends at the last cycle before the setpoint first steps back from its peak (the
ramp-down), which is where the driver ended it. In a run folder, ``result.json`` supplies the
campaign settings (node id, cycle time, identification options); for a bare log file they
come from the bench config or the options.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from ident import IdentResult
from plant_sim.tomlconfig import from_table
from rig.config import LOG_SUFFIXES, CampaignConfig
from rig.driver import NMT_BOOT_UP, NMT_OPERATIONAL, Book, build_record, build_timed_record
from rig.errors import RigError
from rig.protocol import Feedback, Heartbeat, RigCodec
from rig.run import RESULT_FILE, identify_record


class LogFileError(RigError):
    """A log that cannot be read, or holds no usable run of the drive."""


@dataclass
class OfflineRecord:
    source: Path
    t_s: np.ndarray
    u: np.ndarray
    y: np.ndarray
    commands: int
    feedback: int
    damaged: str | None = None
    """Why reading stopped early, when the log ends in damage (a killed writer)."""


def find_log(folder: Path) -> Path:
    logs = sorted(p for p in folder.glob("frames.*") if p.suffix in LOG_SUFFIXES)
    if not logs:
        raise LogFileError(f"{folder}: no frames.<{'|'.join(s[1:] for s in LOG_SUFFIXES)}> here")
    return logs[0]


def campaign_settings(folder: Path) -> CampaignConfig | None:
    path = folder / RESULT_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        table = dict(doc["config"]["campaign"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise LogFileError(f"{path}: not a ramprig result file: {exc}") from None
    table = {k: v for k, v in table.items() if v is not None}
    return from_table(CampaignConfig, table, f"{path}: config.campaign")


def read_frames(
    path: Path, codec: RigCodec, cycle_s: float, timestamped: bool = False
) -> OfflineRecord:
    if not path.exists():
        raise LogFileError(f"{path}: no such file")
    book = Book(timestamped)
    operational = False
    armed = False
    booted = True  # after one of our NMT resets, only heartbeats after the boot-up count
    n_cmd = n_fb = 0
    damaged = None
    # python-can's parsers meet damaged files with assorted exception types (struct.error,
    # BLFParseError, ValueError, ...): any of them means "not readable", said in one line.
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:
        raise LogFileError(f"{path}: cannot read as a CAN log: {_text(exc)}") from None
    try:
        for frame in reader:
            if codec.is_reset(frame):
                booted = False
                continue
            cmd = codec.decode_command(frame)
            if cmd is not None:
                cycle, setpoint, enable = cmd
                full = _unwrap_command(book, cycle)
                book.command(full, setpoint, enable, frame.timestamp)
                n_cmd += 1
                armed = armed or operational  # the driver arms at the tick after the heartbeat
                continue
            event = codec.decode(frame)
            if isinstance(event, Heartbeat) and event.nmt_state == NMT_BOOT_UP:
                booted = True
            elif isinstance(event, Heartbeat) and event.nmt_state == NMT_OPERATIONAL and booted:
                operational = True
            elif isinstance(event, Feedback) and armed:
                book.add(event, frame.timestamp)
                n_fb += 1
    except Exception as exc:
        raise LogFileError(f"{path}: log file is damaged or truncated: {_text(exc)}") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    start, end = _record_span(book)
    if start is None or end is None:
        raise LogFileError(
            f"{path}: no ramp run of node {codec.node_id} in it "
            f"({n_cmd} commands, {n_fb} feedback frames)"
        )
    if timestamped:
        t, u, y = build_timed_record(book, start, end)
    else:
        t, u, y = build_record(book, start, end, cycle_s)
    return OfflineRecord(path, t, u, y, n_cmd, n_fb, damaged)


def _text(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _unwrap_command(book: Book, echoed: int) -> int:
    if book.latest_command < 0:
        return echoed
    step = (echoed - book.latest_command) % 65536
    return book.latest_command + step if step < 32768 else book.latest_command - (65536 - step)


def _record_span(book: Book) -> tuple[int | None, int | None]:
    cycles = sorted(book.commands)
    enabled = [c for c in cycles if book.enabled[c]]
    if not enabled:
        return None, None
    start = enabled[0]
    peak = max(abs(book.commands[c]) for c in enabled)
    if peak == 0:
        return None, None
    reached = next(c for c in enabled if abs(book.commands[c]) == peak)
    end = reached
    for c in cycles[cycles.index(reached) + 1 :]:
        if abs(book.commands[c]) < peak:
            break
        end = c
    return start, end


def identify_path(
    path: Path,
    fallback: CampaignConfig,
    node_id: int | None = None,
    overrides: dict[str, Any] | None = None,
    dbc: Path | None = None,
) -> tuple[IdentResult, OfflineRecord, CampaignConfig]:
    """Identify from a run folder or a log file; settings from the run, else ``fallback``,
    then ``overrides`` (CampaignConfig fields)."""
    if path.is_dir():
        log = find_log(path)
        cfg = campaign_settings(path) or fallback
    else:
        log, cfg = path, fallback
    if overrides:
        cfg = dataclasses.replace(cfg, **overrides)
    node = node_id if node_id is not None else cfg.node_id
    codec = RigCodec(node_id=node) if dbc is None else RigCodec(node_id=node, dbc_path=dbc)
    rec = read_frames(log, codec, cfg.cycle_s, timestamped=cfg.clock == "free")
    return identify_record(rec.t_s, rec.u, rec.y, cfg), rec, cfg
