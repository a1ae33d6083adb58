"""A campaign folder as a history entry, and appending it without endangering anything.

Everything stored comes from the folder's own files (``campaign.json``, ``summary.json``,
``compensation.json``, the runs' ``result.json``): the end of a campaign and a later
``rig history sync`` store the same entry, so a campaign whose database was down is the
same campaign when it is uploaded. Writing happens after the drive is at rest and every
file is written; any failure is a warning and a ``history.pending`` file in the campaign
folder, which the next campaign in the same place (or ``rig history sync``) uploads.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import socket
import tomllib
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ramprig_configs.device import SAMPLING_WORDS
from rig.app.compensation import COMPENSATION_JSON
from rig.app.config import BenchConfig, HistoryConfig
from rig.app.drift import DriftReport, drift, incomparable, usable
from rig.app.resume import CAMPAIGN_FILE, load_snapshot
from rig.app.summary import SUMMARY_JSON
from rig.errors import RigError, one_line
from rig.io.history_db import (
    SPEED_FIELDS,
    HistoryDB,
    HistoryError,
    StoredCampaign,
    database_url,
    shown,
)
from rig.io.storage import atomic_write_text, versions

FROM_COMPENSATION = ("usable", "advance_s", "setpoint_factor", "residual_mm")
"""The line-speed fields compensation.json gives; the rest come from summary.json."""
HISTORY_FILE = "history.sqlite"
PENDING_FILE = "history.pending"


def now_utc() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="microseconds")


def campaign_identity() -> dict[str, Any]:
    """Written into campaign.json when a campaign starts: what makes it one entry."""
    return {
        "campaign_id": uuid.uuid4().hex,
        "started_utc": now_utc(),
        "host": socket.gethostname(),
        "versions": versions(),
    }


def history_url(cfg: HistoryConfig, out: Path, given: str | None = None) -> str:
    return database_url(given or cfg.url, out / HISTORY_FILE)


def open_history(url: str, cfg: HistoryConfig | None = None) -> HistoryDB:
    cfg = cfg or HistoryConfig()
    return HistoryDB(url, connect_timeout_s=cfg.connect_timeout_s)


def _json_file(folder: Path, name: str) -> Any:
    try:
        return json.loads((folder / name).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RigError(f"{folder}: not a finished campaign (no {name})") from None
    except (OSError, ValueError) as exc:
        raise RigError(f"{folder}: its {name} is unreadable: {one_line(exc)}") from None


def entry(folder: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The campaign row and its line-speed rows, from the folder's files."""
    doc, summary = (_json_file(folder, name) for name in (CAMPAIGN_FILE, SUMMARY_JSON))
    bench = load_snapshot(folder)
    config = {k: doc.get(k) for k in ("bus", "plant", "campaign", "drive")}
    config_hash = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    uid = (
        doc.get("campaign_id")
        or "folder-"
        + hashlib.sha256((folder.resolve().name + config_hash).encode()).hexdigest()[:32]
    )  # a campaign from before the history: the same folder, the same uid
    rows = summary.get("runs") or []
    drive_id, drive_name = drive_identity(folder, bench)
    finished = dt.datetime.fromtimestamp((folder / SUMMARY_JSON).stat().st_mtime, dt.UTC)
    halted = summary.get("halted") or ""
    ok = bool(rows) and all(r.get("status") == "ok" for r in rows) and not halted
    campaign = {
        "uid": uid,
        "drive_id": drive_id,
        "drive_name": drive_name,
        "bench": str(doc.get("source", "")),
        "folder": str(folder.resolve()),
        "host": str(doc.get("host", "")),
        "started_utc": str(doc.get("started_utc") or finished.isoformat(timespec="microseconds")),
        "finished_utc": finished.isoformat(timespec="microseconds"),
        "config_hash": config_hash,
        "status": "ok" if ok else ("halted" if halted else "partial"),
        "halted": halted,
        "versions": doc.get("versions") or {},
        "feedback_read": bench.feedback_read,
    }
    comp = _compensation_rows(folder)
    speeds = []
    for r in rows:
        v = float(r["line_speed_m_min"])
        c = comp.get(v, {})
        a = [r.get(f"a{i}") for i in range(bench.campaign.ident.max_order + 1)]
        speeds.append({
            **{k: r.get(k) for k in SPEED_FIELDS if k not in FROM_COMPENSATION},
            **{k: c.get(k) for k in FROM_COMPENSATION},
            "usable": bool(c.get("usable", False)),
            "run": int(r.get("run") or len(speeds) + 1),
            "line_speed_m_min": v,
            "a": [x for x in a if x is not None] or None,
        })  # fmt: skip
    return campaign, speeds


def _compensation_rows(folder: Path) -> dict[float, dict[str, Any]]:
    try:
        doc = json.loads((folder / COMPENSATION_JSON).read_text(encoding="utf-8"))
        return {float(r["line_speed_m_min"]): r for r in doc.get("speeds", [])}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def drive_identity(folder: Path, bench: BenchConfig) -> tuple[str, str]:
    """(id, name): CANopen's identity object if a run read it, else the config's name."""
    for result in sorted(folder.glob("*/result.json")):
        try:
            device = json.loads(result.read_text(encoding="utf-8")).get("device") or {}
            objects = device.get("objects") or {}
            vendor = objects["0x1018.1"]["value"]
            product = objects["0x1018.2"]["value"]
            serial = objects.get("0x1018.4", {}).get("value", 0)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        name = (objects.get("0x1008") or {}).get("value") or "CANopen drive"
        return f"canopen:{int(vendor):04X}:{int(product):04X}:{int(serial)}", str(name)
    name = bench.drive.name or _plant_name(bench) or bench.source.stem
    return name, name


def _plant_name(bench: BenchConfig) -> str | None:
    if not bench.embedded:
        return None
    try:
        return str(tomllib.loads(bench.plant_path.read_text(encoding="utf-8")).get("name") or "")
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class HistoryNote:
    """What the end of a campaign says about the history."""

    stored: bool
    message: str
    campaign: StoredCampaign | None = None
    """This campaign as the history holds it."""
    baseline: StoredCampaign | None = None
    drift: DriftReport | None = None
    """This campaign against the baseline; None when it is the baseline."""
    campaigns: tuple[StoredCampaign, ...] = ()
    """The drive's campaigns in the history, oldest first, this one included."""


def store_folder(db: HistoryDB, folder: Path) -> tuple[str, dict[str, Any]]:
    """(what happened, the campaign's row); the pending mark goes once it is stored."""
    campaign, speeds = entry(folder)
    what = db.store(campaign, speeds)
    (folder / PENDING_FILE).unlink(missing_ok=True)
    return what, campaign


def record_campaign(folder: Path, bench: BenchConfig, url: str) -> HistoryNote:
    """Append a finished campaign and compare it with its drive's baseline; never raises
    for the database's sake: the campaign is on disk whatever happens here."""
    cfg = bench.history
    try:
        with open_history(url, cfg) as db:
            _, row = store_folder(db, folder)
            uploaded = sync_pending(db, folder.parent, skip=folder)
            campaigns = db.campaigns(row["drive_id"])
        campaign = next(c for c in campaigns if c.uid == row["uid"])
        base = baseline_of(campaigns)
        report = against_baseline(campaign, base, cfg)
    except Exception as exc:  # a database that is down, or a bug here: a warning, not a loss
        return _not_written(folder, exc)
    more = f", and {uploaded} earlier campaign(s) that were pending" if uploaded else ""
    return HistoryNote(True, f"history: stored in {shown(url)}{more}", campaign, base, report,
                       tuple(campaigns))  # fmt: skip


def history_at(folder: Path, bench: BenchConfig, url: str | None = None) -> HistoryNote | None:
    """The drive's history as the campaign's end found it (its campaigns up to this one,
    their baseline among them), for its report made again; None when the history is off,
    not there, or does not hold the campaign. ``RigError`` when it cannot be read: the
    report says so and goes without it, as a campaign's does when its database is down."""
    if not bench.history.enabled:
        return None
    url = history_url(bench.history, folder.parent, url)
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).is_file():
        return None  # no history beside the campaign: reading one must not start one
    try:
        row, _ = entry(folder)
        with open_history(url, bench.history) as db:
            campaigns = db.campaigns(row["drive_id"])
    except RigError:
        raise
    except Exception as exc:
        raise RigError(f"the history at {shown(url)} could not be read: {one_line(exc)}") from None
    uids = [c.uid for c in campaigns]
    if row["uid"] not in uids:
        return None
    upto = campaigns[: uids.index(row["uid"]) + 1]
    campaign, base = upto[-1], baseline_of(upto)
    report = against_baseline(campaign, base, bench.history)
    return HistoryNote(True, "", campaign, base, report, tuple(upto))


def _not_written(folder: Path, exc: Exception) -> HistoryNote:
    """The warning, and the mark the next campaign here (or rig history sync) uploads by."""
    reason = one_line(exc)
    if not isinstance(exc, RigError):
        reason = f"{type(exc).__name__}: {reason}"
    with contextlib.suppress(Exception):  # a full disk: the warning still says what to run
        atomic_write_text(folder / PENDING_FILE, f"{now_utc()} {reason}\n")
    return HistoryNote(
        False, f"history not written ({reason}); `rig history sync {folder}` uploads it "
        "later, as the next campaign here will try to",
    )  # fmt: skip


def sync_pending(db: HistoryDB, out: Path, *, skip: Path | None = None) -> int:
    """Upload the campaigns under ``out`` whose history write failed."""
    done = 0
    for mark in sorted(out.glob(f"*/{PENDING_FILE}")):
        if skip is not None and mark.parent.resolve() == skip.resolve():
            continue
        try:
            store_folder(db, mark.parent)
            done += 1
        except RigError:  # this one stays pending; `rig history sync` names it
            continue
    return done


def campaign_folders(paths: list[Path]) -> list[Path]:
    """Each path a campaign folder, or a folder of them (like logs/)."""
    out = []
    for path in paths:
        if (path / CAMPAIGN_FILE).is_file():
            out.append(path)
        elif path.is_dir():
            out += sorted(p.parent for p in path.glob(f"*/{CAMPAIGN_FILE}"))
        else:
            raise RigError(f"{path}: no such folder")
    return out


def baseline_of(campaigns: Sequence[StoredCampaign]) -> StoredCampaign | None:
    """The one marked with ``rig history --baseline``, else the drive's first campaign with a
    usable line speed (its commissioning). A mark on a campaign without one (``--baseline``
    refuses that now; an older rig did not) is passed over: there is nothing to compare
    with it."""
    candidates = [c for c in campaigns if comparable(c)]
    marked = next((c for c in candidates if c.baseline), None)
    return marked or next(iter(candidates), None)


def comparable(campaign: StoredCampaign) -> bool:
    """It has a line speed a later campaign can be compared with: it can be a baseline."""
    return any(usable(s) is None for s in campaign.speeds)


def uncompared(baseline: StoredCampaign | None, campaign_words: str) -> str:
    """Why a campaign is not compared (``against_baseline`` gave None): it is the baseline,
    or there is none yet, its drive never identified at any line speed (every campaign
    halted or failed), which is no drive's commissioning."""
    if baseline is None:
        return (
            "no baseline yet: no campaign of this drive has an identified line speed; the "
            "first that has becomes it"
        )
    return f"{campaign_words} is the drive's baseline; later campaigns are compared with it"


def against_baseline(
    campaign: StoredCampaign, baseline: StoredCampaign | None, cfg: HistoryConfig
) -> DriftReport | None:
    """None when the campaign is the baseline (or there is none yet). A campaign that read
    its feedback by another rule than the baseline is not compared: one cycle of T_eq is the
    rule's, not the drive's, and would raise the alarm on an unchanged drive."""
    if baseline is None or baseline.uid == campaign.uid:
        return None
    ours, theirs = stored_feedback_read(campaign), stored_feedback_read(baseline)
    if ours != theirs:
        note = (f"its feedback {SAMPLING_WORDS[ours]}, the baseline's "
                f"{SAMPLING_WORDS[theirs]} (feedback_sampled): a cycle of T_eq is the rule's, "
                f"not the drive's; make a campaign read as this one the baseline "
                f"(rig history --baseline {campaign.uid[:8]})")  # fmt: skip
        return incomparable(campaign.drive_id, baseline.uid, campaign.uid, campaign.speeds,
                            note, tolerance_mm=cfg.tolerance_mm)  # fmt: skip
    return drift(campaign.drive_id, baseline.uid, baseline.speeds, campaign.uid, campaign.speeds,
                 tolerance_mm=cfg.tolerance_mm,
                 cut_after_sync_s=cfg.cut_after_sync_s)  # fmt: skip


def stored_feedback_read(campaign: StoredCampaign) -> str:
    """Its rule; a campaign stored before the history kept it was read after the cycle."""
    return campaign.feedback_read or "after_cycle"


__all__ = ["HistoryError", "HistoryNote", "record_campaign"]
