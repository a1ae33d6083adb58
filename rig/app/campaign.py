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
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import can

from ramprig_configs.contract import Contract
from ramprig_configs.tomlconfig import ConfigError, from_table
from rig.app.config import BenchConfig
from rig.app.embedded import BusError, open_buses, travel_budget_m
from rig.app.offline import identify_path
from rig.app.run import RECORD_FILE, RESULT_FILE, RunResult, profile_for, run_one
from rig.app.viz import CampaignRecording
from rig.core.codec import RigCodec
from rig.core.driver import Driver, Outcome
from rig.core.recorder import RunRecord
from rig.errors import RigError, RunRefusedError, StorageError, one_line
from rig.io import signals
from rig.io.loop import LocalDrive
from rig.io.recordfile import read_run_record
from rig.io.storage import (
    campaign_lock,
    new_campaign_dir,
    run_dir_name,
    write_json,
    write_table_csv,
)

SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"
CAMPAIGN_FILE = "campaign.json"


@dataclass
class CampaignResult:
    folder: Path
    runs: list[RunResult]
    rows: list[dict[str, Any]]
    stopped_by: int | None = None
    """The stop signal that ended the campaign (after the drive was brought to rest)."""
    halted: str | None = None
    """Why the campaign stopped before its last run, if it did."""
    problems: list[str] = field(default_factory=list)
    """Campaign files that could not be written (summary, recording)."""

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
) -> CampaignResult:
    speeds = line_speeds_m_min or bench.campaign.line_speeds_m_min
    bench = dataclasses.replace(
        bench, campaign=dataclasses.replace(bench.campaign, line_speeds_m_min=tuple(speeds))
    )
    contract = Contract.load()
    travel = _check_profiles(bench, contract)  # before any folder or frame
    hooks = Hooks(progress, on_run, on_cycle, spawn)
    with signals.guarded(), open_buses(bench, contract) as buses:
        _refuse_if_bus_has_a_master(buses[0], bench, contract)
        folder = new_campaign_dir(out, name)
        with campaign_lock(folder):
            write_json(folder / CAMPAIGN_FILE, snapshot(bench))
            return _run_speeds(bench, folder, travel, hooks, buses, contract, {},
                               resuming=False)  # fmt: skip


def resume_campaign(
    folder: Path,
    *,
    progress: TextIO | None = sys.stderr,
    on_run: Callable[[RunResult], None] | None = None,
    on_cycle: Callable[[Driver], None] | None = None,
    spawn: bool = False,
) -> CampaignResult:
    """Continue a campaign that was killed: finished runs (those with a result.json) stay as
    they are; an unfinished run's folder is kept beside as ``<run>.interrupted``; the rest
    runs as it would have. A finished run that cannot be read stops the resume before
    anything is touched, with its name."""
    bench = load_snapshot(folder)
    contract = Contract.load()
    travel = _check_profiles(bench, contract)
    hooks = Hooks(progress, on_run, on_cycle, spawn)
    with campaign_lock(folder):
        speeds = bench.campaign.line_speeds_m_min
        finished = {
            i: load_finished_run(folder / run_dir_name(i, v), i, v, bench)
            for i, v in enumerate(speeds, start=1)
            if (folder / run_dir_name(i, v) / RESULT_FILE).exists()
        }  # every finished run readable, or a one-line error before anything changes
        with signals.guarded(), open_buses(bench, contract) as buses:
            if len(finished) < len(speeds):
                _refuse_if_bus_has_a_master(buses[0], bench, contract)
            return _run_speeds(bench, folder, travel, hooks, buses, contract, finished,
                               resuming=True)  # fmt: skip


def _check_profiles(bench: BenchConfig, contract: Contract) -> float:
    travel = travel_budget_m(bench)
    codec = RigCodec(node_id=bench.campaign.node_id, contract=contract)
    for v in bench.campaign.line_speeds_m_min:
        profile_for(bench.campaign, v, codec, travel)
    return travel


def _run_speeds(
    bench: BenchConfig,
    folder: Path,
    travel_m: float,
    hooks: Hooks,
    buses: tuple[can.BusABC, LocalDrive | None],
    contract: Contract,
    finished: dict[int, RunResult],
    resuming: bool,
) -> CampaignResult:
    bus, local = buses
    speeds = bench.campaign.line_speeds_m_min
    names = [run_dir_name(i, v) for i, v in enumerate(speeds, start=1)]
    result = CampaignResult(folder, [], [])
    show = _Progress(hooks.progress, len(speeds))
    recording = CampaignRecording(folder, folder.name, names, spawn=hooks.spawn)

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
                _set_aside(run_folder)
                codec = RigCodec(node_id=bench.campaign.node_id, contract=contract)
                run = run_one(bench, v, i, run_folder, bus, local=local, on_cycle=on_cycle,
                              travel_m=travel_m, codec=codec)  # fmt: skip
                show.done(run)
            result.runs.append(run)
            result.rows.append(summary_row(run, bench))
            recording.add_run(run)
            if hooks.on_run is not None:
                hooks.on_run(run)
            if run.halt is not None:
                result.stopped_by = run.stopped_by
                result.halted = run.halt
                break
    finally:
        _write_campaign_files(result, recording, resuming)
    return result


def _write_campaign_files(
    result: CampaignResult, recording: CampaignRecording, resuming: bool
) -> None:
    """The summary and the recording, each whole or not at all; a resume that did not get
    as far as the runs (a damaged run, a busy bus) leaves the old ones as they are."""
    try:
        if result.runs or not resuming:
            for write in (lambda: write_summary(result.folder, result.rows), recording.save):
                try:
                    write()
                except StorageError as exc:
                    result.problems.append(str(exc))
    finally:
        recording.close()


def _refuse_if_bus_has_a_master(bus: can.BusABC, bench: BenchConfig, contract: Contract) -> None:
    """Listen before the first command: SYNC, NMT or this node's commands from anyone else
    mean a second master would command the drive alongside this rig."""
    codec = RigCodec(node_id=bench.campaign.node_id, contract=contract)
    listen_s = bench.campaign.listen_s
    deadline = time.monotonic() + listen_s
    while (left := deadline - time.monotonic()) > 0:
        frame = bus.recv(timeout=left)
        if frame is not None and frame.is_rx and codec.is_master_frame(frame):
            raise RunRefusedError(
                f"another master is on the bus (frame 0x{frame.arbitration_id:03X} heard "
                f"within {listen_s:g} s, before this rig sent anything); stop it first"
            )


def snapshot(bench: BenchConfig) -> dict[str, Any]:
    """What --resume needs to run the rest exactly as the first start would have."""
    return {
        "bus": dataclasses.asdict(bench.bus),
        "plant": {"path": str(bench.plant_path.resolve())},
        "campaign": dataclasses.asdict(bench.campaign),
        "source": str(bench.source),
    }


def load_snapshot(folder: Path) -> BenchConfig:
    path = folder / CAMPAIGN_FILE
    if not path.is_file():
        raise RigError(f"{folder}: not a campaign folder (no {CAMPAIGN_FILE})")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        table = {k: _drop_none(doc[k]) for k in ("bus", "plant", "campaign")}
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


def _drop_none(table: Any) -> Any:
    if isinstance(table, dict):
        return {k: _drop_none(v) for k, v in table.items() if v is not None}
    return table


def _set_aside(run_folder: Path) -> None:
    """A run killed before its result.json: keep its partial frames under another name."""
    if not run_folder.exists():
        return
    for n in range(1, 1000):
        target = run_folder.with_name(
            f"{run_folder.name}.interrupted" + ("" if n == 1 else f"-{n}")
        )
        if not target.exists():
            run_folder.rename(target)
            return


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
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RigError) as exc:
        raise RigError(
            f"{run_folder}: damaged finished run ({_what(exc)}); it is left as it is: move it "
            "aside to run that line speed again"
        ) from None
    return RunResult(index, v, run_folder, outcome, result, record or RunRecord.empty(),
                     frames, [])  # fmt: skip


def summary_row(run: RunResult, bench: BenchConfig) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run": run.index,
        "line_speed_m_min": run.line_speed_m_min,
        "status": run.outcome.status,
        "reason": run.outcome.reason,
    }
    model = run.ident.model if run.ident is not None else None
    design = bench.campaign.design_t_eq_s
    row |= {
        "order": model.order if model else None,
        "K": model.gain if model else None,
        "wn_rad_s": model.wn_rad_s if model else None,
        "zeta": model.zeta if model else None,
        "T_eq_s": run.ident.lag_s if run.ident else None,
        "fit_percent": run.ident.fit.fit_percent if run.ident else None,
        "dL_mm": 1e3 * run.setpoint_m_s * (run.ident.lag_s - design) if run.ident else None,
        "Td_s": run.ident.delay_s if run.ident else None,
        "method": run.ident.method if run.ident else None,
    }
    unc = run.ident.uncertainty if run.ident else None
    row |= {
        "K_std": unc.K_std if unc else None,
        "wn_std_rad_s": unc.wn_std_rad_s if unc else None,
        "zeta_std": unc.zeta_std if unc else None,
        "T_eq_std_s": unc.t_eq_std_s if unc else None,
        "Td_std_s": unc.delay_std_s if unc else None,
    }
    for i in range(bench.campaign.ident.max_order + 1):
        row[f"a{i}"] = model.a[i] if model and i < len(model.a) else None
    return row


def write_summary(folder: Path, rows: list[dict[str, Any]]) -> None:
    write_json(folder / SUMMARY_JSON, {"runs": rows})
    write_table_csv(folder / SUMMARY_CSV, rows)


def format_summary(rows: list[dict[str, Any]], design_t_eq_s: float) -> str:
    head = (
        f"{'v_line m/min':>12} {'status':<8} {'n':>2} {'K':>7} {'wn rad/s':>15} "
        f"{'zeta':>13} {'Td ms':>6} {'T_eq s':>7} {'fit %':>6} {'dL mm':>7}"
    )
    lines = [head]
    for r in rows:
        if r["order"] is None:
            lines.append(f"{r['line_speed_m_min']:>12g} {r['status']:<8} {r['reason']}")
            continue
        wn = _pm(r["wn_rad_s"], r.get("wn_std_rad_s"), 3)
        zeta = _pm(r["zeta"], r.get("zeta_std"), 3)
        td = "-" if not r.get("Td_s") else f"{1e3 * r['Td_s']:.1f}"
        lines.append(
            f"{r['line_speed_m_min']:>12g} {r['status']:<8} {r['order']:>2} {r['K']:>7.4f} "
            f"{wn:>15} {zeta:>13} {td:>6} {r['T_eq_s']:>7.4f} {r['fit_percent']:>6.2f} "
            f"{r['dL_mm']:>7.2f}"
        )
    lines.append(
        f"+-: 95% intervals. T_eq = a_1/a_0 + Td. dL: cut-length error v_line (T_eq - "
        f"T_eq_design), T_eq_design {design_t_eq_s:.4f} s"
    )
    return "\n".join(lines)


def _pm(value: float | None, std: float | None, digits: int) -> str:
    """value +- 1.96 std (the 95% interval), or the value alone."""
    if value is None:
        return "-"
    if std is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f}+-{1.96 * std:.{digits}f}"


class _Progress:
    """One line per run that updates while the run goes: phase, time, setpoint, velocity.

    A terminal that goes away (SIGHUP, a closed pipe) silences it; it never stops a run."""

    def __init__(self, stream: TextIO | None, total: int) -> None:
        self.stream = stream
        self.total = total
        self.live = stream is not None and _isatty(stream)
        self._count = 0
        self._label = ""

    def start(self, index: int, v: float) -> None:
        self._label = f"run {index}/{self.total} at {v:g} m/min"
        self._count = 0

    def cycle(self, driver: Driver) -> None:
        self._count += 1
        if not self.live or self._count % 40:
            return
        t = driver.cycle * driver.profile.cycle_s
        fb = driver.last_velocity_m_s
        v = "-" if fb is None else f"{fb:+.4f}"
        self._print(
            f"\r{self._label}: {driver.phase.value:<13} t {t:7.2f} s  "
            f"setpoint {driver.setpoint_m_s:+.4f}  v {v} m/s ",
            end="",
        )

    def kept(self, run: RunResult) -> None:
        self._print(f"{self._label}: {run.outcome.status}, kept from before")

    def done(self, run: RunResult) -> None:
        if self.live:
            self._print("\r\033[K", end="")
        model = run.ident.model if run.ident else None
        what = (
            f"order {model.order}, wn {model.wn_rad_s:.3f} rad/s, zeta {model.zeta:.3f}"
            if model and model.wn_rad_s is not None
            else (f"order {model.order}" if model else run.outcome.reason)
        )
        self._print(f"{self._label}: {run.outcome.status} ({what}) -> {run.folder}")

    def _print(self, text: str, end: str = "\n") -> None:
        if self.stream is None:
            return
        try:
            print(text, end=end, file=self.stream, flush=True)
        except (OSError, ValueError):
            self.stream = None
            self.live = False


def _isatty(stream: TextIO) -> bool:
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return stream.isatty()
    return False


__all__ = ["BusError", "CampaignResult", "ConfigError", "format_summary", "run_campaign"]
