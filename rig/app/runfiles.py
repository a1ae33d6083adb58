"""A run's files: ``record.csv`` and ``result.json``, written whole, on a full disk too.

The space both need is set aside when the run starts (``result_bytes``) and given back just
before they are written; a file that still cannot be written makes the run aborted and a
short ``result.json`` is tried so that the reason survives if any byte can.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.app.config import BenchConfig, drive_table
from rig.core.driver import Driver, Outcome
from rig.core.profile import Profile
from rig.errors import StorageError, one_line
from rig.io import signals
from rig.io.recordfile import write_run_record
from rig.io.storage import to_json, versions, write_json

if TYPE_CHECKING:
    from rig.app.run import RunResult

RECORD_FILE, RESULT_FILE, RESERVE_FILE = "record.csv", "result.json", ".reserve"
RECORD_CSV_BYTES_PER_ROW = 32
RESULT_JSON_BYTES = 64 * 1024


def result_bytes(profile: Profile) -> int:
    """Room for the longest record.csv this profile can give, and for result.json."""
    cycles = (profile.hold_before_s + profile.ramp_time_s + profile.max_record_s) / profile.cycle_s
    return int(RECORD_CSV_BYTES_PER_ROW * (cycles + 10)) + RESULT_JSON_BYTES


def write_run_files(run: RunResult, bench: BenchConfig, profile: Profile, driver: Driver) -> None:
    """record.csv, then result.json (its presence marks the run finished for --resume).

    A file that cannot be written makes the run aborted, the campaign stops after it, and
    a short result.json is still tried so that the reason survives if any byte can."""
    problems = []
    try:
        about = {"ramp_time_s": profile.ramp_time_s, "input_final": profile.setpoint_m_s,
                 "ident": dataclasses.asdict(bench.campaign.ident)}  # fmt: skip
        write_run_record(run.folder / RECORD_FILE, run.record, about)
    except StorageError as exc:
        problems.append(str(exc))
    if problems:
        _storage_failed(run, problems[0])
    doc = result_document(run, bench, profile, driver)
    try:
        write_json(run.folder / RESULT_FILE, doc)
        return
    except StorageError as exc:
        problems.append(str(exc))
    _storage_failed(run, problems[-1])
    short = {k: doc[k] for k in ("status", "reason", "run", "line_speed_m_min")}
    short["reason"] = run.outcome.reason
    short["status"] = run.outcome.status
    try:
        write_json(run.folder / RESULT_FILE, short)
    except StorageError:
        with contextlib.suppress(OSError):  # the last resort: the bytes that fit
            (run.folder / RESULT_FILE).write_text(to_json(short, indent=None))


def add_to_result(run: RunResult, extra: dict[str, Any]) -> None:
    """Keys the campaign learns after the run (its auto-ramp tries), added to result.json.
    When that cannot be written the run keeps the file it had and the campaign stops."""
    path = run.folder / RESULT_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        write_json(path, doc | extra)
    except (OSError, ValueError, StorageError) as exc:
        problem = f"{path}: the auto-ramp tries could not be added: {one_line(exc)}"
        run.errors.append(problem)
        run.halt = run.halt or problem


def _storage_failed(run: RunResult, problem: str) -> None:
    reason = f"{run.outcome.reason}; {problem}" if run.outcome.reason else problem
    run.outcome = Outcome("aborted", reason)
    run.halt = run.halt or problem


def result_document(
    run: RunResult, bench: BenchConfig, profile: Profile, driver: Driver
) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "status": run.outcome.status,
        "reason": run.outcome.reason,
        "run": run.index,
        "line_speed_m_min": run.line_speed_m_min,
        "setpoint_m_s": run.setpoint_m_s,
        "profile": dataclasses.asdict(profile),
        "frames": run.counters,
        "motion": dataclasses.asdict(driver.motion),
        "errors": run.errors,
        "stopped_by": None if run.stopped_by is None else signals.name(run.stopped_by),
        "config": {
            "bus": dataclasses.asdict(bench.bus),
            "plant": str(bench.plant_path) if bench.embedded else None,
            "campaign": dataclasses.asdict(bench.campaign),
            "drive": drive_table(bench),
        },
        "versions": versions(),
    }
    if run.device is not None:
        doc["device"] = run.device
    if run.timing:
        doc["timing"] = run.timing
    if run.periods_s:
        dev = np.abs(np.asarray(run.periods_s) - profile.cycle_s)
        doc["cycle_period_deviation_s"] = {
            "p50": float(np.percentile(dev, 50)),
            "p99": float(np.percentile(dev, 99)),
        }
    sat = run.saturation
    doc["saturation"] = None if sat is None else {
        "samples": sat.samples,
        "of": sat.of,
        "span_s": list(sat.span_s),
        "rate_limited": True,
        "note": sat.text(),
    }  # fmt: skip
    doc["identification"] = run.ident.as_dict() if run.ident is not None else None
    return doc
