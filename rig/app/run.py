"""One ramp run inside the safety net: profile, frames on the bus and in the log, record,
identification, files.

The net: whatever happens inside the cycle loop (an exception of any type from the bus, the
simulated drive, the settling check or the progress display; SIGINT, SIGTERM, SIGHUP), the
driver is told to stop and the loop goes on cycling it through ramp-down, rest and disable.
Only two things end the loop early: the bus refusing frames (one last disable is tried; the
drive's own command timeout does the rest) and the driver itself failing (the loop then
ramps the drive down without it). The drive's command and SYNC timeouts stay the last line.

Nothing is lost: the frame log is written while frames flow and closed whatever happens;
``record.csv`` and ``result.json`` are written atomically, also for a run that failed or was
aborted, with the reason; when the disk is full a short ``result.json`` is still tried.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

import ident
from ident import IdentError, IdentResult
from ramprig_configs.canbus import resolved
from rig.app.config import BenchConfig, CampaignConfig
from rig.app.drivelink import Codec, DriveLink
from rig.app.embedded import rear_budget_m
from rig.app.runfiles import RESERVE_FILE, result_bytes, write_run_files
from rig.core.canopen_codec import CanopenCodec
from rig.core.driver import DISABLE_CYCLES, Driver, Outcome
from rig.core.profile import Profile
from rig.core.recorder import RunRecord, Saturation
from rig.errors import StorageError, one_line
from rig.io import signals
from rig.io.canopen_master import Borrowed, MasterError, SilentNodeError, configure
from rig.io.framelog import FrameLog
from rig.io.kernel_sync import KernelSync, kernel_sync_available
from rig.io.lent import Journal
from rig.io.loop import (
    DriverError,
    LocalDrive,
    Lockstep,
    Log,
    Loop,
    Realtime,
    SendError,
    send_frames,
)
from rig.io.sched import frozen_heap, realtime_scheduling
from rig.io.settle import InlineCheck, ThreadedCheck, worker_switch_interval
from rig.io.storage import Reserve

if TYPE_CHECKING:
    from rig.app.autoramp import AutoRamp

MAX_ERRORS_KEPT = 20


@dataclass
class RunResult:
    index: int
    line_speed_m_min: float
    folder: Path
    outcome: Outcome
    ident: IdentResult | None
    record: RunRecord
    counters: dict[str, Any]
    periods_s: list[float]
    stopped_by: int | None = None
    """The stop signal (SIGINT, SIGTERM, SIGHUP) that ended it, after the safe ramp-down."""
    halt: str | None = None
    """Why the campaign must not go on after this run (the drive did not come to rest,
    another master, a signal, files that cannot be written)."""
    errors: list[str] = field(default_factory=list)
    """Exceptions the safety net caught in the cycle loop."""
    timing: dict[str, Any] = field(default_factory=dict)
    """Realtime: who sent SYNC, the loop's scheduling class, commands late for their SYNC."""
    ramp_time_s: float | None = None
    """The ramp this run was commanded with."""
    auto_ramp: AutoRamp | None = None
    """The runs of this speed that ``auto_ramp`` made, when it was on."""
    device: dict[str, Any] | None = None
    """What the rig read from a CANopen drive by SDO before the run (identity, parameters,
    PDO maps)."""

    @property
    def setpoint_m_s(self) -> float:
        return self.line_speed_m_min / 60.0

    @property
    def saturation(self) -> Saturation | None:
        """Where the drive's limits acted within the record (the ramp and the settling)."""
        return self.record.saturation()


def profile_for(
    cfg: CampaignConfig,
    line_speed_m_min: float,
    codec: Codec,
    travel_m: float = math.inf,
    ramp_time_s: float | None = None,
    travel_behind_m: float = math.inf,
) -> Profile:
    """The run's profile, checked against the limits and the frame's setpoint resolution;
    ``ramp_time_s`` instead of the config's (an auto-ramp try)."""
    setpoint = line_speed_m_min / 60.0
    profile = Profile(
        setpoint_m_s=setpoint,
        ramp_time_s=cfg.ramp_time_for(setpoint) if ramp_time_s is None else ramp_time_s,
        cycle_s=cfg.cycle_s,
        hold_before_s=cfg.hold_before_s,
        min_record_s=cfg.min_record_s,
        max_record_s=cfg.max_record_s,
        deceleration_m_s2=cfg.deceleration_m_s2,
        settle_check_s=cfg.settle_check_s,
        rest_band_m_s=cfg.rest_band_m_s,
        rest_hold_s=cfg.rest_hold_s,
        rest_timeout_s=cfg.rest_timeout_s,
        travel_m=travel_m,
        travel_behind_m=travel_behind_m,
        response_timeout_s=cfg.response_timeout_s,
        overspeed_ratio=cfg.overspeed_ratio,
        underspeed_ratio=cfg.underspeed_ratio,
    )
    profile.check(cfg.max_setpoint_m_s, cfg.max_slope_m_s2, codec.setpoint_resolution_m_s)
    return profile


def identify_record(record: RunRecord, cfg: CampaignConfig, *, quick: bool = False) -> IdentResult:
    """The one identification both the campaign and ``rig identify`` use: the campaign's
    ``ident.Settings``; ``quick`` for the settling check while recording (the moment
    method's strict truncation condition over the ladder, no required-length estimate)."""
    settings = cfg.ident
    if quick:
        # Judged as the final identification will judge it: the refined method judges the
        # rule's moment model, the moment method its own order's.
        order = settings.order if settings.method == "moments" else None
        settings = dataclasses.replace(
            settings, method="moments", order=order, estimate_required_length=False
        )
    rec = ident.Record(record.t_s, record.u, record.y, intersample=record.intersample)
    result = ident.identify(rec, settings)
    saturation = record.saturation()
    if saturation is None or quick:
        return result
    return dataclasses.replace(result, warnings=(*result.warnings, saturation.text()))


def run_one(
    bench: BenchConfig,
    line_speed_m_min: float,
    index: int,
    folder: Path,
    bus: can.BusABC,
    *,
    local: LocalDrive | None = None,
    on_cycle: Callable[[Driver], None] | None = None,
    frame_log: Callable[[Path], FrameLog] = FrameLog,
    travel_m: float = math.inf,
    codec: Codec | None = None,
    ramp_time_s: float | None = None,
) -> RunResult:
    cfg = bench.campaign
    codec = codec if codec is not None else DriveLink.load(bench).codec()
    behind_m = rear_budget_m(bench)  # both checked before any frame
    profile = profile_for(cfg, line_speed_m_min, codec, travel_m, ramp_time_s, behind_m)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(f"cannot start the run in {folder}: {one_line(exc)}") from exc
    try:
        reserve = Reserve(folder / RESERVE_FILE, result_bytes(profile))  # no space, no run
    except StorageError:
        with contextlib.suppress(OSError):
            folder.rmdir()  # nothing happened: no empty run folder to mislead a --resume
        raise
    try:
        try:
            writer = frame_log(folder / f"frames{cfg.frames_suffix}")
        except OSError as exc:
            raise StorageError(f"cannot start the run in {folder}: {one_line(exc)}") from exc
        driver, loop, errors, halt, device, timing = _drive_run(
            bench, profile, codec, bus, local, writer, on_cycle, index
        )
        run = _conclude(driver, loop, writer, errors, halt, cfg, index, line_speed_m_min, folder)
        run.ramp_time_s = profile.ramp_time_s
        run.device = device
        run.timing = timing
    finally:
        reserve.release()
    write_run_files(run, bench, profile, driver)
    return run


def _drive_run(
    bench: BenchConfig,
    profile: Profile,
    codec: Codec,
    bus: can.BusABC,
    local: LocalDrive | None,
    writer: FrameLog,
    on_cycle: Callable[[Driver], None] | None,
    index: int,
) -> tuple[Driver, Loop, list[str], str | None, dict[str, Any] | None, dict[str, Any]]:
    """The run on the bus, inside the net; the frame log is closed whatever happens. A
    CANopen drive is configured first (``rig.io.canopen_master``), its frames logged and
    recorded like the run's; a refusal stops the campaign before any set-point."""
    cfg = bench.campaign
    canopen = isinstance(codec, CanopenCodec)

    def settled(record: RunRecord) -> bool:
        try:
            identify_record(record, cfg, quick=True)
        except IdentError:
            return False
        return True

    realtime = cfg.clock != "lockstep"
    check = ThreadedCheck(settled) if realtime else InlineCheck(settled)
    driver = Driver(
        profile,
        codec,
        settle=check,
        watchdog_cycles=cfg.watchdog_cycles,
        boot_timeout_s=cfg.boot_timeout_s,
        timestamped=cfg.clock == "free",
        feedback_sampled=bench.drive.sampling,
        reset_drive=cfg.reset_drive and not canopen,  # the CANopen master resets it itself
    )
    kernel = cfg.clock == "realtime" and local is None and cfg.kernel_sync
    loop: Loop
    if kernel and kernel_sync_available(bus):
        # The watchdog's budget of silent cycles, for the kernel's SYNC as for feedback.
        loop = KernelSync(bus, writer, behind_limit_cycles=cfg.watchdog_cycles,
                          sync_lost_periods=cfg.watchdog_cycles)  # fmt: skip
    elif realtime:
        loop = Realtime(bus, writer, local=local)
    else:
        loop = Lockstep(bus, writer, local=local, feedback_timeout_s=cfg.feedback_timeout_s)

    def cycle_hook(d: Driver) -> None:
        if writer.error is not None:
            d.abort(f"{writer.error}; logging stopped")
        if on_cycle is not None:
            on_cycle(d)

    errors: list[str] = []
    halt: str | None = None
    device: dict[str, Any] | None = None
    switch = worker_switch_interval() if realtime else contextlib.nullcontext()
    timing: dict[str, Any] = {"clock": cfg.clock}
    scheduling = (
        realtime_scheduling(cfg.realtime_priority) if realtime else contextlib.nullcontext()
    )
    heap = frozen_heap() if realtime else contextlib.nullcontext()
    try:
        with signals.guarded(), switch, heap, scheduling as scheduled:
            if realtime:
                timing["scheduling"] = scheduled
                timing["sync"] = (
                    "the kernel's cyclic sender (SocketCAN broadcast manager)"
                    if isinstance(loop, KernelSync)
                    else "the rig's loop"
                )
            if local is not None:
                local.start(run=index)
            if isinstance(codec, CanopenCodec):
                codec, device, borrowed = configure(
                    bus, codec.device, codec.node_id, local=local,
                    sent=[writer, driver.sent], received=[writer, driver.on_frame],
                    reset=cfg.reset_drive, sdo_timeout_s=bench.drive.sdo_timeout_s,
                    boot_timeout_s=cfg.boot_timeout_s, synchronous=cfg.clock != "free",
                    command_deadline_ms=bench.drive.command_deadline_ms,
                    journal=_journal(bench, codec.node_id, local),
                )  # fmt: skip
                driver.use_codec(codec)
            halt = drive(driver, loop, bus, codec, writer, cycle_hook, errors)
            if isinstance(codec, CanopenCodec):
                release(bus, codec, driver, writer, local, borrowed, device)
    except MasterError as exc:  # the drive refused its configuration: nothing was commanded
        hint = driver.recorder.silence_hint() if isinstance(exc, SilentNodeError) else ""
        errors.append(f"{exc}{hint}")
        halt = f"CANopen configuration: {exc}{hint}"
        driver.halt(f"the run could not start: {halt}")
    except Exception as exc:  # starting the embedded drive failed: nothing was commanded
        errors.append(f"{type(exc).__name__}: {one_line(exc)}")
        if not driver.done:
            driver.halt(f"the run could not start: {errors[-1]}")
    finally:
        loop.close()
        check.close()
        writer.stop()
    if isinstance(loop, KernelSync):
        timing["late_commands"] = loop.late_commands
        timing["fallback"] = loop.fallback
    return driver, loop, errors, halt, device, timing


def _conclude(
    driver: Driver,
    loop: Loop,
    writer: FrameLog,
    errors: list[str],
    halt: str | None,
    cfg: CampaignConfig,
    index: int,
    line_speed_m_min: float,
    folder: Path,
) -> RunResult:
    """The record, its identification if the run went well, and why the campaign stops."""
    outcome = driver.outcome or Outcome("aborted", "the run ended early")
    recorder = driver.recorder
    record = recorder.record()
    result_ident: IdentResult | None = None
    if outcome.status == "ok":
        outcome, result_ident = _identify(record, recorder.verdict(), cfg)
    counters = dataclasses.asdict(driver.counters) | {
        "lost": driver.lost,
        "gaps": recorder.gaps(),
        "record_cycles": recorder.record_cycles,
        "last_feedback_cycle": recorder.book.last_valid,
        "aborted_at_cycle": driver.abort_cycle,
        "log_written": writer.written,
        "log_error": writer.error,
    }
    if isinstance(loop, Lockstep):  # a drive that keeps the rig waiting shows here
        counters["feedback_waits_timed_out"] = loop.waits_timed_out
    stopped_by = signals.requested()
    if stopped_by is not None:
        halt = f"stopped by {signals.name(stopped_by)}"
    elif driver.rest_problem is not None:
        halt = driver.rest_problem
    elif driver.never_up is not None:
        halt = driver.never_up
    elif driver.counters.foreign_master:
        halt = "another master is on the bus"
    elif writer.error is not None:
        halt = writer.error  # a full disk: the next run could not log either
    return RunResult(index, line_speed_m_min, folder, outcome, result_ident, record, counters,
                     loop.periods_s, stopped_by, halt, errors)  # fmt: skip


def drive(
    driver: Driver,
    loop: Loop,
    bus: can.BusABC,
    codec: Codec,
    log: Log,
    hook: Callable[[Driver], None],
    errors: list[str],
) -> str | None:
    """Cycle the driver until it is done, whatever a cycle raises (the module's net).
    Returns why the campaign must stop when the driver itself failed."""
    while not driver.done:
        try:
            loop.cycle(driver)
            signum = signals.requested()
            if signum is not None:
                driver.abort(f"stopped by {signals.name(signum)}")
            hook(driver)
        except SendError as exc:
            # Nothing more can be commanded: one last try to disable, then the drive's
            # own command timeout takes it to rest.
            with contextlib.suppress(can.CanError):
                bus.send(codec.command(0.0, False, driver.cycle + 1))
            driver.halt(f"{exc}; the drive's command timeout brings it to rest (not confirmed)")
        except DriverError as exc:
            errors.append(f"driver: {exc}")
            emergency_stop(bus, codec, driver, log, loop)
            reason = (
                f"internal error in the driver ({exc}); the drive was ramped down and "
                "disabled without it, its rest not confirmed"
            )
            driver.halt(reason)
            return reason
        except BaseException as exc:  # anything at all: the drive comes to rest first
            if len(errors) < MAX_ERRORS_KEPT:
                errors.append(f"{type(exc).__name__}: {one_line(exc)}")
            driver.abort(f"error in the run loop: {type(exc).__name__}: {one_line(exc)}")
            loop.after_error(driver)
    return None


def _journal(bench: BenchConfig, node_id: int, local: LocalDrive | None) -> Journal | None:
    """The drive's journal of what the rig lends it; none for an in-process drive, which
    dies with the rig: nothing of it outlives a kill."""
    if local is not None:
        return None
    kwargs = resolved(bench.bus.bus_kwargs())  # the bus is open: it resolves
    return Journal.for_drive(kwargs.get("interface"), kwargs.get("channel"), node_id)


def release(
    bus: can.BusABC,
    codec: CanopenCodec,
    driver: Driver,
    log: Log,
    local: LocalDrive | None,
    borrowed: Borrowed,
    device: dict[str, Any],
) -> None:
    """The run is over and the drive disabled: NMT Pre-operational, so that its deadline
    does not fault it (EMCY 0x8250) once the commands have stopped; then what the rig set on
    it is given back (``device["given_back"]``; else what it kept, and why). A bus that
    refuses the frame leaves the drive to that fault, which is safe."""
    book, period_s = driver.recorder.book, driver.profile.cycle_s
    last_s = book.sent_at.get(book.latest_command, 0.0)
    # After the run's last frame, on the run's own time line (a lockstep run's runs ahead of
    # the wall clock), so that a log replayed in time order ends with it.
    at_s = max(time.time(), last_s + period_s)
    drive_s = (driver.cycle + 1) * period_s
    lent = bool(borrowed.settings)
    try:
        send_frames(bus, [codec.release()], log, driver.sent, timestamp=at_s)
    except SendError as exc:
        problem: str | None = f"the drive keeps what the rig set, not released: {exc}"
    else:
        try:
            if local is not None:  # the simulated drive takes it now, as one on the bus would
                local.pump(drive_s)
            problem = borrowed.give_back(after_s=at_s, drive_s=drive_s)
        except Exception as exc:  # the run is over, its drive at rest: its results stand
            problem = f"giving back what the rig set failed: {type(exc).__name__}: {one_line(exc)}"
    if borrowed.journal_problem is not None:
        device["journal_problem"] = borrowed.journal_problem
    if lent:
        device["given_back"] = problem is None
        if problem is not None:
            device["give_back_problem"] = problem
            device["kept"] = [s.key for s in borrowed.settings]


def emergency_stop(bus: can.BusABC, codec: Codec, driver: Driver, log: Log, loop: Loop) -> None:
    """Ramp the setpoint down and disable with the codec alone, at the configured
    deceleration, one command and SYNC a cycle (the driver's own state is not trusted).
    Nothing else sends SYNC meanwhile (a kernel's cyclic SYNC is stopped first)."""
    loop.close()
    p = driver.profile
    step = p.deceleration_m_s2 * p.cycle_s
    setpoint = driver.setpoint_m_s
    cycle = driver.cycle
    disable_left = DISABLE_CYCLES
    local = loop.local
    while disable_left > 0:
        cycle += 1
        setpoint = math.copysign(max(abs(setpoint) - step, 0.0), setpoint)
        enable = setpoint != 0.0
        if not enable:
            disable_left -= 1
        try:
            send_frames(bus, [codec.command(setpoint, enable, cycle), codec.sync()], log)
        except SendError:
            return
        if local is not None:
            with contextlib.suppress(Exception):
                local.pump(cycle * p.cycle_s)
        else:
            time.sleep(p.cycle_s)
        with contextlib.suppress(Exception):
            while (frame := bus.recv(timeout=0.0)) is not None:
                log(frame)


def _identify(
    record: RunRecord, verdict: str | None, cfg: CampaignConfig
) -> tuple[Outcome, IdentResult | None]:
    if verdict is not None:
        return Outcome("failed", verdict), None
    try:
        return Outcome("ok"), identify_record(record, cfg)
    except IdentError as exc:
        return Outcome("failed", f"identification: {exc}"), None
    except Exception as exc:  # a bug in identification must not lose the run's files
        return Outcome("failed", f"identification: internal error {type(exc).__name__}: "
                       f"{one_line(exc)}"), None  # fmt: skip
