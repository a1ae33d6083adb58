"""What a campaign folder keeps for ``--resume``: the snapshot of the bench it ran with, and
its finished runs read back as they were.

A finished run is one with a ``result.json``; one that cannot be read is a one-line error
that names it, before anything is touched. A run killed before its ``result.json`` is set
aside as ``<run>.interrupted`` and runs again.
"""

from __future__ import annotations

import dataclasses
import json
import signal
from pathlib import Path
from typing import Any

from ramprig_configs.tomlconfig import ConfigError, from_table
from rig.app.autoramp import AutoRamp
from rig.app.config import BenchConfig, drive_table, recorded_drive, table_from_json
from rig.app.offline import identify_path
from rig.app.run import RunResult
from rig.app.runfiles import RECORD_FILE, RESULT_FILE
from rig.core.driver import Outcome
from rig.core.recorder import RunRecord
from rig.errors import RigError, one_line
from rig.io.recordfile import read_run_record
from rig.io.storage import run_dir_name

CAMPAIGN_FILE = "campaign.json"


def snapshot(bench: BenchConfig) -> dict[str, Any]:
    """What --resume needs to run the rest exactly as the first start would have."""
    return {
        "bus": dataclasses.asdict(bench.bus),
        "plant": {"path": str(bench.plant_path.resolve())},
        "campaign": dataclasses.asdict(bench.campaign),
        "drive": drive_table(bench),
        "history": dataclasses.asdict(bench.history),
        "source": str(bench.source),
    }


def load_snapshot(folder: Path) -> BenchConfig:
    path = folder / CAMPAIGN_FILE
    if not path.is_file():
        raise RigError(f"{folder}: not a campaign folder (no {CAMPAIGN_FILE})")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        table = {k: table_from_json(doc[k]) for k in ("bus", "plant", "campaign")}
        if "drive" in doc:  # not in the snapshots of older campaigns
            table["drive"] = recorded_drive(doc["drive"])
        if "history" in doc:
            table["history"] = table_from_json(doc["history"])
        source = Path(doc.get("source", path))
        bench = from_table(BenchConfig, table, f"{path}:")
    except ConfigError as exc:
        raise RigError(f"damaged campaign snapshot: {one_line(exc)}") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RigError(f"{path}: unreadable campaign snapshot: {_what(exc)}") from None
    return dataclasses.replace(bench, source=source)


def _what(exc: BaseException) -> str:
    if isinstance(exc, KeyError):
        return f"no key {exc}"
    return one_line(exc)


def set_aside(run_folder: Path, why: str = "interrupted") -> str | None:
    """Keep a run folder under another name (``<run>.<why>``, numbered when taken): a run
    killed before its result.json, a saturated auto-ramp try. Returns the new name."""
    if not run_folder.exists():
        return None
    for n in range(1, 1000):
        target = run_folder.with_name(f"{run_folder.name}.{why}" + ("" if n == 1 else f"-{n}"))
        if not target.exists():
            run_folder.rename(target)
            return target.name
    raise RigError(f"{run_folder}: 999 folders {run_folder.name}.{why}-N already; clear some")


def finished_runs(folder: Path, bench: BenchConfig) -> dict[int, RunResult]:
    """The campaign's finished runs by index, every one readable, or a one-line error."""
    speeds = bench.campaign.line_speeds_m_min
    return {
        i: load_finished_run(folder / run_dir_name(i, v), i, v, bench)
        for i, v in enumerate(speeds, start=1)
        if (folder / run_dir_name(i, v) / RESULT_FILE).exists()
    }


def load_finished_run(run_folder: Path, index: int, v: float, bench: BenchConfig) -> RunResult:
    """A run that has its result.json; a damaged one is a one-line error naming it."""
    path = run_folder / RESULT_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        outcome = Outcome(str(doc["status"]), str(doc.get("reason", "")))
        if outcome.status not in ("ok", "failed", "aborted"):
            raise ValueError(f"status {outcome.status!r}")
        csv = run_folder / RECORD_FILE
        # An aborted run on a full disk may have no record.csv.
        record = read_run_record(csv) if csv.exists() or outcome.status == "ok" else None
        result = None
        if outcome.status == "ok":
            # The exact online model, from the frames (record.csv is rounded to 10 digits).
            result, rec, _ = identify_path(run_folder, bench.campaign)
            record = rec.record
        frames = doc.get("frames", {})
        if not isinstance(frames, dict):
            raise ValueError("frames is not a table")
        auto = AutoRamp.from_dict(doc["auto_ramp"]) if doc.get("auto_ramp") else None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RigError) as exc:
        raise RigError(
            f"{run_folder}: damaged finished run ({_what(exc)}); it is left as it is: move it "
            "aside to run that line speed again"
        ) from None
    ramp = (doc.get("profile") or {}).get("ramp_time_s")
    device = doc.get("device") if isinstance(doc.get("device"), dict) else None
    return RunResult(index, v, run_folder, outcome, result, record or RunRecord.empty(),
                     frames, [], _signal(doc.get("stopped_by")), ramp_time_s=ramp,
                     auto_ramp=auto, device=device)  # fmt: skip


def _signal(name: object) -> int | None:
    """result.json's ``stopped_by`` (a signal's name) as its number."""
    if not isinstance(name, str):
        return None
    try:
        return int(signal.Signals[name])
    except KeyError:
        return None
