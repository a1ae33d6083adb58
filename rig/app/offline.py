"""Re-identification from raw frames: a run folder, or any python-can log file.

The log is replayed through the same ``Recorder`` the driver fed online: our frames (this
node's commands, SYNC, NMT) as sent, everything else as received. So the record, its span
and its verdict (too much feedback missing: not identified) are the ones the campaign had.
A run the campaign ended aborted is not identified here either: in a run folder by its
result.json; in a bare log by what the drive reported within the record that the rig aborts
a run on (an emergency, its fault flag, a reboot, leaving Operational). One after the record
(the hold had settled) is said, and the record identified. In a run folder,
``result.json`` supplies the campaign settings (node id, cycle time, identification
settings); for a bare log file they come from the bench config or the options. A log that
ends in damage (a writer killed mid-frame) is read up to the damage, with a warning.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from can.io.canutils import CanutilsLogReader

from ident import IdentResult
from ramprig_configs.contract import Contract
from ramprig_configs.device import (
    DriveConfig,
    FeedbackSampling,
    contract_for,
    device_for,
    feedback_read,
    feedback_sampling,
)
from ramprig_configs.tomlconfig import ConfigError, from_table
from rig.app.config import LOG_SUFFIXES, CampaignConfig, recorded_drive, table_from_json
from rig.app.drivelink import Codec
from rig.app.run import identify_record
from rig.app.runfiles import RESULT_FILE
from rig.core.canopen_codec import CanopenCodec
from rig.core.codec import RigCodec
from rig.core.recorder import Recorder, RunRecord
from rig.errors import RigError, one_line


class LogFileError(RigError):
    """A log that cannot be read, or holds no usable run of the drive."""


@dataclass
class OfflineRecord:
    source: Path
    record: RunRecord
    commands: int
    feedback: int
    damaged: str | None = None
    """Why reading stopped early, when the log ends in damage (a killed writer)."""
    bad_lines: int = 0
    """Lines of a text log that do not parse: skipped (and said)."""
    after: str | None = None
    """What the drive reported after the record that the rig aborts a run on (said)."""
    read_as: str = "after_cycle"
    """How its feedback was read: ``feedback_sampled``'s rule, or "bus" (timestamps)."""


class LogSource:
    """A CAN log's frames by python-can's readers, with one rule for bad lines in every
    text format (.log, .asc, .trc): skipped and counted, never the whole file lost. A
    candump .log is parsed line by line (python-can's parser stops at the first bad one);
    the .asc and .trc readers skip what they cannot parse themselves, and their frame lines
    (timestamped lines of .asc, the non-comment lines of .trc) that gave no frame are
    counted here. Binary logs (.blf, .mf4) end at damage."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.bad_lines = 0
        self._reader: Any = None

    def frames(self) -> Iterator[can.Message]:
        suffix = self.path.suffix.lower()
        if suffix == ".log":
            return self._canutils()
        try:
            self._reader = can.LogReader(str(self.path))
        except Exception as exc:
            raise LogFileError(f"{self.path}: cannot read as a CAN log: {one_line(exc)}") from None
        if suffix in (".asc", ".trc"):
            return self._counted(iter(self._reader), suffix)
        return iter(self._reader)

    def _canutils(self) -> Iterator[can.Message]:
        for line in self._lines():
            if not line.strip():
                continue
            try:
                yield from CanutilsLogReader(io.StringIO(line))
            except (ValueError, IndexError):
                self.bad_lines += 1

    def _counted(self, frames: Iterator[can.Message], suffix: str) -> Iterator[can.Message]:
        read = 0
        for frame in frames:
            read += 1
            yield frame
        candidates = sum(1 for line in self._lines() if _frame_line(line, suffix))
        self.bad_lines = max(candidates - read, 0)

    def _lines(self) -> list[str]:
        try:
            return self.path.read_text(encoding="ascii", errors="replace").splitlines()
        except OSError as exc:
            raise LogFileError(f"{self.path}: cannot read as a CAN log: {one_line(exc)}") from None

    def close(self) -> None:
        stop = getattr(self._reader, "stop", None)
        if stop is not None:
            stop()


_ASC_EVENTS = ("Start of measurement", "TriggerBlock", "Status:", "Statistic:")


def _frame_line(line: str, suffix: str) -> bool:
    """A line of a text log that ought to hold one frame."""
    text = line.strip()
    if not text:
        return False
    if suffix == ".trc":
        return not text.startswith(";")
    first = text.split(maxsplit=1)[0]
    try:
        float(first)
    except ValueError:
        return False
    return not any(event in text for event in _ASC_EVENTS)


def find_log(folder: Path) -> Path:
    logs = _logs(folder)
    if logs:
        return logs[0]
    runs = sorted(p.name for p in folder.glob("*/") if _logs(p))
    if (folder / "campaign.json").is_file() and runs:
        shown = ", ".join(runs[:6]) + (", ..." if len(runs) > 6 else "")
        raise LogFileError(f"{folder}: a campaign folder, not a run's; identify one of its "
                           f"runs ({shown}), e.g. rig identify {folder / runs[0]}")  # fmt: skip
    raise LogFileError(f"{folder}: no frames.<{'|'.join(s[1:] for s in LOG_SUFFIXES)}> here")


def _logs(folder: Path) -> list[Path]:
    """A run folder's frame logs (any writer python-can reads)."""
    return sorted(p for p in folder.glob("frames.*") if p.suffix in LOG_SUFFIXES)


def run_document(folder: Path) -> dict[str, Any] | None:
    """The run's result.json, or None for a folder without one."""
    path = folder / RESULT_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        return doc
    except (OSError, ValueError) as exc:
        raise LogFileError(f"{path}: not a ramprig result file: {one_line(exc)}") from None


def campaign_settings(folder: Path, doc: dict[str, Any]) -> CampaignConfig:
    path = folder / RESULT_FILE
    try:
        table = table_from_json(dict(doc["config"]["campaign"]))
        return from_table(CampaignConfig, table, f"{path}: config.campaign")
    except (KeyError, TypeError) as exc:
        raise LogFileError(f"{path}: not a ramprig result file: no {exc}") from None
    except ConfigError as exc:
        raise LogFileError(str(exc)) from None


def drive_settings(folder: Path, doc: dict[str, Any]) -> DriveConfig | None:
    """The run's ``[drive]`` (its protocol, EDS and mapping); None for a run from before
    there was a choice (ramprig's DBC)."""
    table = doc.get("config", {}).get("drive") if isinstance(doc.get("config"), dict) else None
    if table is None:
        return None
    try:
        return from_table(
            DriveConfig, recorded_drive(dict(table)), f"{folder / RESULT_FILE}: config.drive"
        )
    except (TypeError, ValueError) as exc:
        raise LogFileError(f"{folder / RESULT_FILE}: config.drive: {one_line(exc)}") from None
    except ConfigError as exc:
        raise LogFileError(str(exc)) from None


def offline_codec(
    drive: DriveConfig, folder: Path, node_id: int, dbc: Path | None = None,
    eds: Path | None = None,
) -> Codec:  # fmt: skip
    """The codec a log is read with: ``eds`` (a CANopen drive's), else the drive's own
    protocol; a CANopen log is read with the EDS's PDO maps."""
    if eds is not None:
        drive = dataclasses.replace(drive, protocol="canopen", eds=str(eds.resolve()))
    if drive.protocol == "canopen":
        return CanopenCodec(device_for(drive, folder), node_id)
    if dbc is not None:
        return RigCodec(node_id=node_id, contract=Contract.for_drive(dbc, drive.dbc_names))
    return RigCodec(node_id=node_id, contract=contract_for(drive, folder))


def read_frames(
    path: Path,
    codec: Codec,
    cycle_s: float,
    timestamped: bool = False,
    feedback_sampled: FeedbackSampling = "after_cycle",
) -> tuple[OfflineRecord, Recorder]:
    """The log replayed through a ``Recorder``: the record and the recorder's verdicts."""
    if not path.exists():
        raise LogFileError(f"{path}: no such file")
    recorder = Recorder(codec, cycle_s, timestamped, feedback_sampled)
    damaged = None
    source = LogSource(path)
    # python-can's parsers meet damaged files with assorted exception types (struct.error,
    # BLFParseError, ValueError, ...): at the start it means "not readable", later "ends
    # damaged" (what came before stands). Text logs skip and count a bad line instead.
    read: list[can.Message] = []
    try:
        frames = source.frames()
        while True:
            try:
                read.append(next(frames))
            except StopIteration:
                break
            except Exception as exc:
                damaged = one_line(exc)
                break
    finally:
        source.close()
    # In the bus's order, by timestamp (a stable sort: a log already in order is unchanged).
    # A logger on a socket of its own (candump) can write two senders' frames out of order:
    # on a multi-CPU machine the kernel hands each frame to the sockets one after another,
    # and the rig's next command can reach the logger's socket before the drive's answer
    # to the last; the kernel's timestamps, taken as the frame entered the bus, do not swap.
    read.sort(key=lambda frame: frame.timestamp)
    for frame in read:
        if codec.is_master_frame(frame):
            recorder.sent(frame)  # in a log of our run these are ours
        else:
            recorder.received(frame)
    book = recorder.book
    record = recorder.record()
    if not len(record):
        what = "damaged or truncated" if damaged else "no ramp run"
        raise LogFileError(
            f"{path}: {what}: no ramp run of node {codec.node_id} in it ({len(book.commands)} "
            f"commands, {len(book.feedback) + len(book.stream)} feedback frames)"
            + _undecoded(read, codec, len(book.commands))
            + _other_nodes(recorder.heard, codec.node_id)
        )
    feedback = len(book.feedback) + len(book.stream)
    rec = OfflineRecord(path, record, len(book.commands), feedback, damaged, source.bad_lines,
                        read_as=feedback_read(feedback_sampled, timestamped))  # fmt: skip
    return rec, recorder


def _undecoded(frames: list[can.Message], codec: Codec, commands: int) -> str:
    """Why frames on the command's id gave no command: a log of the other protocol (a
    CANopen drive's RPDO read with the DBC, or the reverse); said with what to give."""
    on_id = sum(f.arbitration_id == codec.command_id and not f.is_extended_id for f in frames)
    if commands or not on_id:
        return ""
    if isinstance(codec, CanopenCodec):
        return (f"; its {on_id} frames on the RPDO's id 0x{codec.command_id:03X} do not "
                "decode with the EDS's PDO mapping: another mapping (--config), or a drive "
                "on ramprig's DBC (without --eds)?")  # fmt: skip
    return (f"; its {on_id} frames on the command's id 0x{codec.command_id:03X} do not "
            "decode with the DBC: a CANopen drive's log? give --eds (and --config with its "
            "PDO mapping)")  # fmt: skip


def _other_nodes(heard: dict[int, int], node_id: int) -> str:
    """The nodes whose heartbeats the log holds, where the one asked for gave nothing: a
    fact, not a guess at which run the log holds (a drive at another id than the rig
    commanded leaves both)."""
    if not heard:
        return ""
    nodes = ", ".join(map(str, sorted(heard)))
    return f"; the heartbeats in it are of node {nodes}, not node {node_id} (--node-id)"


def identify_path(
    path: Path,
    fallback: CampaignConfig,
    node_id: int | None = None,
    overrides: dict[str, Any] | None = None,
    dbc: Path | None = None,
    *,
    drive: DriveConfig | None = None,
    eds: Path | None = None,
    folder: Path | None = None,
    feedback_sampled: FeedbackSampling | None = None,
) -> tuple[IdentResult, OfflineRecord, CampaignConfig]:
    """Identify from a run folder or a log file; settings from the run, else ``fallback``
    (and ``drive``, with EDS paths relative to ``folder``), then ``overrides``
    (``ident.Settings`` fields) and ``feedback_sampled``."""
    drive = drive if drive is not None else DriveConfig()
    folder = folder if folder is not None else Path.cwd()
    if path.is_dir():
        log = find_log(path)
        doc = run_document(path)
        cfg = campaign_settings(path, doc) if doc is not None else fallback
        if doc is not None:
            drive, folder = drive_settings(path, doc) or DriveConfig(), path
        if doc is not None and doc.get("status") == "aborted":
            raise LogFileError(
                f"{path}: the campaign ended this run aborted ({doc.get('reason', '')}); it is "
                "not identified (record.csv holds what was recorded)"
            )
    else:
        log, cfg = path, fallback
    if overrides:
        cfg = dataclasses.replace(cfg, ident=dataclasses.replace(cfg.ident, **overrides))
    node = node_id if node_id is not None else cfg.node_id
    codec = offline_codec(drive, folder, node, dbc, eds)
    protocol = "canopen" if isinstance(codec, CanopenCodec) else "dbc"
    sampled = feedback_sampling(protocol, feedback_sampled or drive.feedback_sampled)
    rec, recorder = read_frames(log, codec, cfg.cycle_s, timestamped=cfg.clock == "free",
                                feedback_sampled=sampled)  # fmt: skip
    verdict = recorder.verdict()
    if verdict is not None:
        raise LogFileError(f"{log}: {verdict}")
    incident = recorder.incident()
    if incident is not None and incident.within:
        raise LogFileError(f"{log}: {incident.text()}, and the rig aborts a run on that: "
                           "not identified")  # fmt: skip
    if incident is not None:
        rec.after = (f"{incident.text()}: the rig aborts a run on that; the record before "
                     "it is identified")  # fmt: skip
    return identify_record(rec.record, cfg), rec, cfg
