"""One ramp run: profile, frames on the bus and in the log, record, identification, files.

Nothing is lost: the frame log is written while frames flow and closed whatever happens;
``record.csv`` and ``result.json`` are written atomically, also for a run that failed or was
aborted, with the reason.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

import ident
from ident import IdentError, IdentResult
from rig.config import BenchConfig, CampaignConfig
from rig.driver import MAX_GAP_SHARE, Driver, Outcome, Profile
from rig.framelog import FrameLog
from rig.loop import LocalDrive, SendError, run_lockstep, run_realtime
from rig.protocol import RigCodec
from rig.storage import versions, write_json, write_record_csv

RECORD_FILE, RESULT_FILE = "record.csv", "result.json"


@dataclass
class RunResult:
    index: int
    line_speed_m_min: float
    folder: Path
    outcome: Outcome
    ident: IdentResult | None
    record: tuple[np.ndarray, np.ndarray, np.ndarray]
    counters: dict[str, Any]
    periods_s: list[float]
    interrupted: bool = False
    """Ctrl-C ended it (after the safe ramp-down): the campaign stops after this run."""

    @property
    def setpoint_m_s(self) -> float:
        return self.line_speed_m_min / 60.0


def profile_for(cfg: CampaignConfig, line_speed_m_min: float) -> Profile:
    setpoint = line_speed_m_min / 60.0
    profile = Profile(
        setpoint_m_s=setpoint,
        ramp_time_s=cfg.ramp_time_for(setpoint),
        cycle_s=cfg.cycle_s,
        hold_before_s=cfg.hold_before_s,
        min_record_s=cfg.min_record_s,
        max_record_s=cfg.max_record_s,
        deceleration_m_s2=cfg.deceleration_m_s2,
        settle_check_s=cfg.settle_check_s,
    )
    profile.check(cfg.max_setpoint_m_s, cfg.max_slope_m_s2)
    return profile


def identify_record(
    t_s: np.ndarray, u: np.ndarray, y: np.ndarray, cfg: CampaignConfig, *, quick: bool = False
) -> IdentResult:
    """The one identification both the campaign and ``rig identify`` use; ``quick`` for the
    settling check while recording: the moment method's strict truncation condition, no
    required-length estimate on failure."""
    return ident.identify(
        ident.Record(t_s, u, y),
        order=None if quick else cfg.order,
        max_order=cfg.max_order,
        tail_tolerance=cfg.tail_tolerance,
        estimate_required_length=not quick,
        method="moments" if quick else cfg.method,
    )


def run_one(
    bench: BenchConfig,
    line_speed_m_min: float,
    index: int,
    folder: Path,
    bus: can.BusABC,
    *,
    local: LocalDrive | None = None,
    on_cycle: Any = None,
    frame_log: Callable[[Path], FrameLog] = FrameLog,
) -> RunResult:
    cfg = bench.campaign
    profile = profile_for(cfg, line_speed_m_min)  # refused before any frame is sent
    folder.mkdir(parents=True, exist_ok=True)
    codec = RigCodec(node_id=cfg.node_id)

    def settled(t: np.ndarray, u: np.ndarray, y: np.ndarray) -> bool:
        try:
            identify_record(t, u, y, cfg, quick=True)
        except IdentError:
            return False
        return True

    driver = Driver(
        profile,
        codec,
        settled=settled,
        watchdog_cycles=cfg.watchdog_cycles,
        boot_timeout_s=cfg.boot_timeout_s,
        timestamped=cfg.clock == "free",
        reset_drive=cfg.reset_drive,
    )
    writer = frame_log(folder / f"frames{cfg.frames_suffix}")

    def cycle_hook(d: Driver) -> None:
        if writer.error is not None:
            d.abort(f"{writer.error}; logging stopped")
        if on_cycle is not None:
            on_cycle(d)

    periods: list[float] = []
    interrupted = False
    try:
        if local is not None:
            local.start(run=index)
        while True:
            try:
                if cfg.clock == "lockstep":
                    run_lockstep(
                        driver,
                        bus,
                        writer,
                        local=local,
                        feedback_timeout_s=cfg.feedback_timeout_s,
                        on_cycle=cycle_hook,
                    )
                else:
                    periods += run_realtime(
                        driver, bus, writer, local=local, on_cycle=cycle_hook
                    ).periods_s
                break
            except KeyboardInterrupt:
                # Bring the drive to rest first; the campaign then stops with exit 130.
                interrupted = True
                driver.abort("interrupted (Ctrl-C)")
            except SendError as exc:
                # Nothing more can be commanded: one last try to disable, then the drive's
                # own command timeout takes it to rest.
                _last_disable(bus, codec, driver)
                driver.abort(str(exc))
                driver.outcome = Outcome(
                    "aborted", f"{exc}; the drive's command timeout brings it to rest"
                )
                break
    finally:
        writer.stop()
    outcome = driver.outcome or Outcome("aborted", "the run ended early")
    t, u, y = driver.record()
    result_ident: IdentResult | None = None
    if outcome.status == "ok":
        if driver.record_cycles and driver.gaps > MAX_GAP_SHARE * driver.record_cycles:
            outcome = Outcome(
                "failed",
                f"{driver.gaps} of {driver.record_cycles} feedback samples missing "
                f"(more than {100 * MAX_GAP_SHARE:g}%): not identified",
            )
        else:
            try:
                result_ident = identify_record(t, u, y, cfg)
            except IdentError as exc:
                outcome = Outcome("failed", f"identification: {exc}")
    counters = dataclasses.asdict(driver.counters) | {
        "lost": driver.lost,
        "gaps": driver.gaps,
        "record_cycles": driver.record_cycles,
        "last_feedback_cycle": driver.book.last_valid,
        "aborted_at_cycle": driver.abort_cycle,
        "log_written": writer.written,
        "log_error": writer.error,
    }
    run = RunResult(index, line_speed_m_min, folder, outcome, result_ident, (t, u, y), counters,
                    periods, interrupted)  # fmt: skip
    write_run_files(run, bench, profile)
    return run


def _last_disable(bus: can.BusABC, codec: RigCodec, driver: Driver) -> None:
    with contextlib.suppress(can.CanError):
        bus.send(codec.command(0.0, False, driver.cycle + 1))


def write_run_files(run: RunResult, bench: BenchConfig, profile: Profile) -> None:
    t, u, y = run.record
    write_record_csv(run.folder / RECORD_FILE, t, u, y)
    write_json(run.folder / RESULT_FILE, result_document(run, bench, profile))


def result_document(run: RunResult, bench: BenchConfig, profile: Profile) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "status": run.outcome.status,
        "reason": run.outcome.reason,
        "run": run.index,
        "line_speed_m_min": run.line_speed_m_min,
        "setpoint_m_s": run.setpoint_m_s,
        "profile": dataclasses.asdict(profile),
        "frames": run.counters,
        "config": {
            "bus": dataclasses.asdict(bench.bus),
            "plant": str(bench.plant_path) if bench.embedded else None,
            "campaign": dataclasses.asdict(bench.campaign),
        },
        "versions": versions(),
    }
    if run.periods_s:
        dev = np.abs(np.asarray(run.periods_s) - profile.cycle_s)
        doc["cycle_period_deviation_s"] = {
            "p50": float(np.percentile(dev, 50)),
            "p99": float(np.percentile(dev, 99)),
        }
    doc["identification"] = run.ident.as_dict() if run.ident is not None else None
    return doc
