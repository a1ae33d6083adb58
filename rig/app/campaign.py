"""A campaign: one ramp run per line speed, then the gain schedule over line speeds.

On a virtual bus the plant named in the config runs in this process (``rig.app.embedded``); on
any other bus the rig talks to whatever drive answers. Each run starts the simulated drive
afresh (run k's seed, oil temperature and start position), as a bench would home the
carriage between runs.

Before the first command: every profile is checked (speeds, limits, the travel budget), the
campaign folder is locked against a second rig, and the bus is listened to for another
master. The campaign stops after a run that says it must (a stop signal, a drive that did
not come to rest, another master, files that cannot be written); the summary and the Rerun
recording are written whole, at the end, whatever stopped it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import can

from rig.app.autoramp import AutoRamp, next_ramp_time, ramp_try
from rig.app.buscheck import check_bus
from rig.app.compensation import Compensation, compensation, write_compensation
from rig.app.config import BenchConfig, CampaignConfig
from rig.app.drivelink import Codec, DriveLink
from rig.app.embedded import BusError, feedback_delay, halt_mark, open_buses
from rig.app.history import HistoryNote, campaign_identity, now_utc, record_campaign
from rig.app.history import history_url as _url
from rig.app.htmlreport import REPORT_FILE, CampaignView, write_report
from rig.app.plan import planned_runs
from rig.app.report import Progress
from rig.app.resume import (
    CAMPAIGN_FILE,
    finished_runs,
    load_snapshot,
    set_aside,
    snapshot,
)
from rig.app.run import RunResult, run_one
from rig.app.runfiles import add_to_result
from rig.app.summary import halt_to_clear, read_stop, summary_row, write_summary
from rig.app.viz import CampaignRecording, require_display
from rig.core.driver import Driver
from rig.errors import RunRefusedError, StorageError, one_line
from rig.io import signals
from rig.io.halts import Halt
from rig.io.history_db import check_url
from rig.io.loop import LocalDrive
from rig.io.storage import (
    campaign_lock,
    new_campaign_dir,
    run_dir_name,
    write_json,
)


@dataclass
class CampaignResult:
    folder: Path
    runs: list[RunResult]
    rows: list[dict[str, Any]]
    stopped_by: int | None = None
    """The stop signal that ended the campaign (after the drive was brought to rest)."""
    halted: str | None = None
    """Why the campaign stopped before its last run, if it did."""
    halt_marked: bool = False
    """The halt is marked on the real drive: its next campaign needs an acknowledgment."""
    problems: list[str] = field(default_factory=list)
    """Campaign files that could not be written (summary, recording)."""
    compensation: Compensation | None = None
    """What the cut controller needs, from the runs that were made."""
    history: HistoryNote | None = None
    """What became of the history entry, and the drift against the drive's baseline."""

    @property
    def all_ok(self) -> bool:
        return (
            all(r.outcome.status == "ok" for r in self.runs)
            and self.halted is None
            and not self.problems
        )


@dataclass(frozen=True)
class Hooks:
    """What a caller watches while a campaign runs."""

    progress: TextIO | None = sys.stderr
    on_run: Callable[[RunResult], None] | None = None
    on_cycle: Callable[[Driver], None] | None = None
    """Called after every cycle of every run (the driver, sans-IO, read-only)."""
    spawn: bool = False
    """Stream the recording to a live Rerun viewer too."""
    bus_lines: list[str] = field(default_factory=list)
    """What the console says of the bus before the first run (``rig.app.buscheck``)."""


def run_campaign(
    bench: BenchConfig,
    out: Path,
    *,
    name: str | None = None,
    line_speeds_m_min: tuple[float, ...] | None = None,
    progress: TextIO | None = sys.stderr,
    on_run: Callable[[RunResult], None] | None = None,
    on_cycle: Callable[[Driver], None] | None = None,
    spawn: bool = False,
    history_url: str | None = None,
    acknowledged: bool = False,
) -> CampaignResult:
    """``history_url`` over the config's ``[history] url``. On a real drive the rig halted
    a campaign on (``rig.io.halts``), refused before any frame unless ``acknowledged``."""
    speeds = line_speeds_m_min or bench.campaign.line_speeds_m_min
    bench = dataclasses.replace(
        bench, campaign=dataclasses.replace(bench.campaign, line_speeds_m_min=tuple(speeds))
    )
    link = DriveLink.load(bench)
    travel = _check_profiles(bench, link)  # before any folder or frame
    bus_check = check_bus(bench, link.codec())
    if bench.history.enabled:
        check_url(_url(bench.history, out, history_url))
    if spawn:
        require_display("--spawn (it streams to the native Rerun viewer)")
    lines = bus_check.lines() + _clear_halt(bench, acknowledged)
    hooks = Hooks(progress, on_run, on_cycle, spawn, lines)
    with signals.guarded(), open_buses(bench, link) as buses:
        _refuse_if_bus_has_a_master(buses[0], bench, link)
        folder = new_campaign_dir(out, name)
        with campaign_lock(folder):
            write_json(folder / CAMPAIGN_FILE, snapshot(bench) | campaign_identity())
            return _run_speeds(bench, folder, travel, hooks, buses, link, {},
                               resuming=False, history_url=history_url)  # fmt: skip


def resume_campaign(
    folder: Path,
    *,
    progress: TextIO | None = sys.stderr,
    on_run: Callable[[RunResult], None] | None = None,
    on_cycle: Callable[[Driver], None] | None = None,
    spawn: bool = False,
    history_url: str | None = None,
    acknowledged: bool = False,
) -> CampaignResult:
    """Continue a campaign that was killed: finished runs (those with a result.json) stay as
    they are; an unfinished run's folder (one killed before its result.json, or stopped by
    a signal: a person's Ctrl-C) is kept beside as ``<run>.interrupted`` and the run made
    again; the rest runs as it would have. A finished run that cannot be read stops the
    resume before anything is touched, with its name. A campaign the rig halted itself
    (its drive's rest not confirmed, a drive that never came up, another master, a full
    disk) runs on only ``acknowledged``: as a machine after a safety stop restarts only on
    a person's reset, once the cause is cleared; one stopped by a signal was a person's
    own stop."""
    bench = load_snapshot(folder)
    link = DriveLink.load(bench)
    travel = _check_profiles(bench, link)
    bus_check = check_bus(bench, link.codec())
    if bench.history.enabled:
        check_url(_url(bench.history, folder.parent, history_url))
    if spawn:
        require_display("--spawn (it streams to the native Rerun viewer)")
    lines = bus_check.lines()
    with campaign_lock(folder):
        speeds = bench.campaign.line_speeds_m_min
        finished = finished_runs(folder, bench)  # or a one-line error before anything changes
        finished = {i: run for i, run in finished.items() if run.stopped_by is None}
        halt = halt_to_clear(folder) if len(finished) < len(speeds) else None
        if halt is not None and not acknowledged:
            raise RunRefusedError(
                f"{folder}: the rig halted this campaign: {halt}; check the drive and clear "
                "the cause, then resume it with --acknowledge"
            )
        if halt is not None:
            lines = [*lines, f"resuming past the rig's halt, acknowledged: {halt}"]
        left = len(speeds) - len(finished)
        if left:
            lines += _clear_halt(bench, acknowledged, folder if halt is not None else None)
        else:
            lines.append(
                f"nothing left to run: each of the campaign's {len(speeds)} line speed(s) has a "
                "finished run; its summary, recording and report are made again from them"
            )
        hooks = Hooks(progress, on_run, on_cycle, spawn, lines)
        # Nothing left to run: nothing to send, so no bus to need (its interface may be down).
        buses_or_none = open_buses(bench, link) if left else contextlib.nullcontext((None, None))
        with signals.guarded(), buses_or_none as buses:
            if left:
                _refuse_if_bus_has_a_master(buses[0], bench, link)
            return _run_speeds(bench, folder, travel, hooks, buses, link, finished,
                               resuming=True, history_url=history_url,
                               kept_stop=None if left else read_stop(folder))  # fmt: skip


def _clear_halt(bench: BenchConfig, acknowledged: bool, said: Path | None = None) -> list[str]:
    """Refuse a campaign on a drive the rig halted the last campaign on, unless it is
    acknowledged: then the mark goes, and the console's line says so (unless the halt was
    the campaign ``said``, whose acknowledgment the resume has said already)."""
    mark = halt_mark(bench)
    halt = mark.read() if mark is not None else None
    if mark is None or halt is None:
        return []
    if not acknowledged:
        raise RunRefusedError(
            f"the rig halted the last campaign on this drive ({halt.folder}, {halt.at_utc} "
            f"UTC): {halt.reason}; check the drive and clear the cause, then start again "
            "with --acknowledge"
        )
    mark.clear()
    if said is not None and halt.folder == str(said.resolve()):
        return []
    return [f"the drive's last halt acknowledged ({halt.folder}): {halt.reason}"]


def _check_profiles(bench: BenchConfig, link: DriveLink) -> float:
    _, travel, _ = planned_runs(bench, link.codec())
    return travel


def _run_speeds(
    bench: BenchConfig,
    folder: Path,
    travel_m: float,
    hooks: Hooks,
    buses: tuple[can.BusABC, LocalDrive | None] | tuple[None, None],
    link: DriveLink,
    finished: dict[int, RunResult],
    resuming: bool,
    history_url: str | None = None,
    kept_stop: tuple[str | None, int | None] | None = None,
) -> CampaignResult:
    """``kept_stop``: every run is kept (``buses`` are None: nothing is sent), and the
    campaign stopped as its summary says (its halt, if any, was marked on the drive when it
    happened, and may have been acknowledged since: it is not marked again)."""
    bus, local = buses
    speeds = bench.campaign.line_speeds_m_min
    names = [run_dir_name(i, v) for i, v in enumerate(speeds, start=1)]
    result = CampaignResult(folder, [], [])
    if kept_stop is not None:
        result.halted, result.stopped_by = kept_stop
    show = Progress(hooks.progress, len(speeds))
    for line in hooks.bus_lines:
        show.say(line)
    recording = CampaignRecording(folder, folder.name, names, spawn=hooks.spawn,
                                  schedule=bench.campaign.report or hooks.spawn)  # fmt: skip

    def on_cycle(driver: Driver) -> None:
        show.cycle(driver)
        if hooks.on_cycle is not None:
            hooks.on_cycle(driver)

    try:
        for i, v in enumerate(speeds, start=1):
            signum = signals.requested()
            if signum is not None:
                result.stopped_by = signum
                result.halted = f"stopped by {signals.name(signum)}"
                break
            show.start(i, v)
            if i in finished:
                run = finished[i]
                show.kept(run)
            else:
                run_folder = folder / names[i - 1]
                set_aside(run_folder)
                codec = link.codec()
                one = functools.partial(run_one, bench, v, i, run_folder, bus, local=local,
                                        on_cycle=on_cycle, travel_m=travel_m,
                                        codec=codec)  # fmt: skip
                run = _run_speed(bench.campaign, one, codec, travel_m, show)
            result.runs.append(run)
            result.rows.append(summary_row(run, bench))
            recording.add_run(run)
            if hooks.spawn:  # the live viewer follows the schedule run by run
                _show_schedule(recording, result, _compensation(result, bench), bench)
            if hooks.on_run is not None:
                hooks.on_run(run)
            if run.halt is not None:
                result.stopped_by = run.stopped_by
                result.halted = run.halt
                break
    finally:
        show.close()
        result.compensation = _compensation(result, bench)
        try:
            _write_campaign_files(result, recording, bench, resuming, history_url)
        finally:
            if kept_stop is None:
                _mark_halt(result, bench)
    return result


def _mark_halt(result: CampaignResult, bench: BenchConfig) -> None:
    """The rig's own halt, marked on a real drive for the next campaign (not a signal's:
    that was a person's own stop)."""
    if result.halted is None or result.stopped_by is not None:
        return
    try:
        mark = halt_mark(bench)
        if mark is None:
            return
        problem = mark.write(Halt(result.halted, str(result.folder.resolve()), now_utc()))
    except Exception as exc:  # the campaign's files are written; say what is missing
        problem = f"the halt could not be marked on the drive: {one_line(exc)}"
    if problem is not None:
        result.problems.append(problem)
    result.halt_marked = problem is None


def _run_speed(
    cfg: CampaignConfig,
    one: Callable[..., RunResult],
    codec: Codec,
    travel_m: float,
    show: Progress,
) -> RunResult:
    """One line speed: one run, or with ``auto_ramp`` runs with longer ramps until one
    stays linear (``rig.app.autoramp``); the saturated tries are kept beside the run."""
    run = one()
    show.device(run)
    show.done(run)
    if not cfg.auto_ramp:
        return run
    auto = AutoRamp()
    while True:
        if run.saturation is None or run.outcome.status != "ok" or run.halt is not None:
            auto.tries.append(ramp_try(run))
            break
        longer = next_ramp_time(cfg, run, len(auto.tries) + 1, codec, travel_m)
        if isinstance(longer, str):
            auto.tries.append(ramp_try(run))
            auto.stopped = longer
            break
        aside = set_aside(run.folder, f"saturated-{len(auto.tries) + 1}")
        auto.tries.append(ramp_try(run, aside))
        show.retry(run, aside, longer)
        run = one(ramp_time_s=longer)
        show.done(run)
    run.auto_ramp = auto
    if len(auto.tries) > 1:
        show.note(auto.text())
    add_to_result(run, {"auto_ramp": auto.as_dict()})
    return run


def _show_schedule(
    recording: CampaignRecording, result: CampaignResult, comp: Compensation, bench: BenchConfig
) -> None:
    try:
        recording.show_schedule(result.rows, comp, bench.campaign.design_t_eq_s)
    except Exception as exc:  # a plot's bug costs the recording its schedule, nothing more
        problem = (
            f"the recording's schedule could not be drawn ({type(exc).__name__}: {one_line(exc)})"
        )
        if problem not in result.problems:
            result.problems.append(problem)


def _compensation(result: CampaignResult, bench: BenchConfig) -> Compensation:
    return compensation(result.rows, bench.campaign.design_t_eq_s, *feedback_delay(bench))


def _write_campaign_files(
    result: CampaignResult,
    recording: CampaignRecording,
    bench: BenchConfig,
    resuming: bool,
    history_url: str | None,
) -> None:
    """The summary, the compensation, the recording, the history entry and the report, each
    whole or not at all; a resume that did not get as far as the runs (a damaged run, a busy
    bus) leaves the old ones as they are. The history comes after every run (the drive at
    rest) and the files it is made of, before the report that shows it."""
    comp = result.compensation
    try:
        if not result.runs and resuming:
            return
        writes = [
            lambda: write_summary(result.folder, result.rows, result.halted, result.stopped_by),
            recording.save,
        ]
        plots = bench.campaign.report
        if comp is not None:
            writes.insert(1, lambda: write_compensation(result.folder, comp))
            if plots:
                _show_schedule(recording, result, comp, bench)
        for write in writes:
            try:
                write()
            except StorageError as exc:
                result.problems.append(str(exc))
        if bench.history.enabled and result.runs:
            url = _url(bench.history, result.folder.parent, history_url)
            result.history = record_campaign(result.folder, bench, url)
        if comp is not None and plots:
            _write_report(result, comp, bench)
    finally:
        recording.close()


def _write_report(result: CampaignResult, comp: Compensation, bench: BenchConfig) -> None:
    view = CampaignView(result.folder, bench, result.runs, result.rows, comp, result.halted,
                        list(result.problems), result.history)  # fmt: skip
    try:
        write_report(view)
    except StorageError as exc:
        result.problems.append(str(exc))
    except Exception as exc:  # a bug in a plot must not cost the campaign its files
        result.problems.append(
            f"{REPORT_FILE} could not be made (internal error {type(exc).__name__}: "
            f"{one_line(exc)}); rig report {result.folder} tries again"
        )


def _refuse_if_bus_has_a_master(bus: can.BusABC, bench: BenchConfig, link: DriveLink) -> None:
    """Listen before the first command: SYNC, NMT or this node's commands from anyone else
    mean a second master would command the drive alongside this rig."""
    codec = link.codec()
    listen_s = bench.campaign.listen_s
    deadline = time.monotonic() + listen_s
    while (left := deadline - time.monotonic()) > 0:
        frame = bus.recv(timeout=left)
        if frame is not None and frame.is_rx and codec.is_master_frame(frame):
            raise RunRefusedError(
                f"another master is on the bus (frame 0x{frame.arbitration_id:03X} heard "
                f"within {listen_s:g} s, before this rig sent anything); stop it first"
            )


__all__ = ["BusError", "CampaignResult", "Hooks", "resume_campaign", "run_campaign"]
