"""A campaign: one ramp run per line speed, then the gain schedule over line speeds.

On a virtual bus the plant named in the config runs in this process (``LocalDrive``); on any
other bus the rig talks to whatever drive answers. Each run starts the simulated drive
afresh (run k's seed, oil temperature and mid-stroke position), as a bench would home the
carriage between runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import can
import numpy as np

from plant_sim import Plant
from plant_sim.node import DriveNode
from plant_sim.tomlconfig import ConfigError, from_table
from rig.config import BenchConfig
from rig.driver import Driver, Outcome
from rig.errors import RigError
from rig.loop import LocalDrive
from rig.offline import identify_path
from rig.run import RECORD_FILE, RESULT_FILE, RunResult, profile_for, run_one
from rig.storage import new_campaign_dir, run_dir_name, write_json, write_table_csv
from rig.viz import CampaignRecording

SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"
CAMPAIGN_FILE = "campaign.json"


class BusError(RigError):
    """The CAN bus cannot be opened as configured."""


@dataclass
class CampaignResult:
    folder: Path
    runs: list[RunResult]
    rows: list[dict[str, Any]]

    @property
    def all_ok(self) -> bool:
        return all(r.outcome.status == "ok" for r in self.runs)


@contextlib.contextmanager
def open_buses(bench: BenchConfig) -> Iterator[tuple[can.BusABC, LocalDrive | None]]:
    """The rig's bus and, on a virtual bus, the in-process drive on a second handle."""
    kwargs = bench.bus.bus_kwargs()
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, ValueError, OSError, ImportError) as exc:
        what = ", ".join(f"{k}={v}" for k, v in kwargs.items()) or "python-can's configuration"
        raise BusError(f"cannot open the CAN bus ({what}): {' '.join(str(exc).split())}") from None
    drive_bus = None
    try:
        local = None
        if bench.embedded:
            plant = Plant.from_toml(bench.plant_path)
            # The embedded drive follows the campaign: its node id, its cycle, and SYNC-driven
            # unless the campaign is for a free-running drive.
            node_cfg = dataclasses.replace(
                plant.config.node,
                node_id=bench.campaign.node_id,
                cycle_s=bench.campaign.cycle_s,
                mode="free" if bench.campaign.clock == "free" else "sync",
            )
            plant = Plant.from_config(dataclasses.replace(plant.config, node=node_cfg))
            drive_bus = can.Bus(**kwargs)
            local = LocalDrive(drive_bus, DriveNode(plant), reset_by_rig=bench.campaign.reset_drive)
        yield bus, local
    finally:
        bus.shutdown()
        if drive_bus is not None:
            drive_bus.shutdown()


def run_campaign(
    bench: BenchConfig,
    out: Path,
    *,
    name: str | None = None,
    line_speeds_m_min: tuple[float, ...] | None = None,
    progress: TextIO | None = sys.stderr,
    on_run: Callable[[RunResult], None] | None = None,
    spawn: bool = False,
) -> CampaignResult:
    speeds = line_speeds_m_min or bench.campaign.line_speeds_m_min
    bench = dataclasses.replace(
        bench, campaign=dataclasses.replace(bench.campaign, line_speeds_m_min=tuple(speeds))
    )
    for v in speeds:  # every profile is checked before the first frame
        profile_for(bench.campaign, v)
    folder = new_campaign_dir(out, name)
    write_json(folder / CAMPAIGN_FILE, snapshot(bench))
    return _run_speeds(bench, folder, progress, on_run, spawn)


def resume_campaign(
    folder: Path,
    *,
    progress: TextIO | None = sys.stderr,
    on_run: Callable[[RunResult], None] | None = None,
    spawn: bool = False,
) -> CampaignResult:
    """Continue a campaign that was killed: finished runs (those with a result.json) stay as
    they are; an unfinished run's folder is kept beside as ``<run>.interrupted``; the rest
    runs as it would have."""
    bench = load_snapshot(folder)
    for v in bench.campaign.line_speeds_m_min:
        profile_for(bench.campaign, v)
    return _run_speeds(bench, folder, progress, on_run, spawn)


def _run_speeds(
    bench: BenchConfig,
    folder: Path,
    progress: TextIO | None,
    on_run: Callable[[RunResult], None] | None,
    spawn: bool,
) -> CampaignResult:
    speeds = bench.campaign.line_speeds_m_min
    runs: list[RunResult] = []
    rows: list[dict[str, Any]] = []
    show = _Progress(progress, len(speeds))
    names = [run_dir_name(i, v) for i, v in enumerate(speeds, start=1)]
    recording = CampaignRecording(folder, folder.name, names, spawn=spawn)
    try:
        with open_buses(bench) as (bus, local):
            for i, v in enumerate(speeds, start=1):
                run_folder = folder / names[i - 1]
                show.start(i, v)
                if (run_folder / RESULT_FILE).exists():
                    run = load_finished_run(run_folder, i, v, bench)
                    show.kept(run)
                else:
                    _set_aside(run_folder)
                    run = run_one(bench, v, i, run_folder, bus, local=local, on_cycle=show.cycle)
                    show.done(run)
                runs.append(run)
                rows.append(summary_row(run, bench))
                recording.add_run(run)
                if on_run is not None:
                    on_run(run)
                if run.interrupted:
                    raise KeyboardInterrupt
    finally:
        write_summary(folder, rows)
        recording.close()
    return CampaignResult(folder, runs, rows)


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
        doc = json.loads(path.read_text())
        table = {k: _drop_none(doc[k]) for k in ("bus", "plant", "campaign")}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RigError(f"{path}: unreadable campaign snapshot: {exc}") from None
    return dataclasses.replace(
        from_table(BenchConfig, table, f"{path}:"), source=Path(doc.get("source", path))
    )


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
    try:
        doc = json.loads((run_folder / RESULT_FILE).read_text())
        data = np.genfromtxt(run_folder / RECORD_FILE, delimiter=",", names=True, ndmin=1)
    except (OSError, ValueError) as exc:
        raise RigError(f"{run_folder}: unreadable finished run: {exc}") from None
    record = (
        (np.atleast_1d(data["t"]), np.atleast_1d(data["u"]), np.atleast_1d(data["y"]))
        if data.size
        else (np.empty(0), np.empty(0), np.empty(0))
    )
    outcome = Outcome(doc["status"], doc.get("reason", ""))
    result = None
    if outcome.status == "ok":
        # The exact online model, from the frames (record.csv is rounded to 10 digits).
        result, rec, _ = identify_path(run_folder, bench.campaign)
        record = (rec.t_s, rec.u, rec.y)
    return RunResult(index, v, run_folder, outcome, result, record, doc.get("frames", {}), [])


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
    for i in range(bench.campaign.max_order + 1):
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
    """One line per run that updates while the run goes: phase, time, setpoint, velocity."""

    def __init__(self, stream: TextIO | None, total: int) -> None:
        self.stream = stream
        self.total = total
        self.live = stream is not None and stream.isatty()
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
        assert self.stream is not None
        print(
            f"\r{self._label}: {driver.phase.value:<13} t {t:7.2f} s  "
            f"setpoint {driver.setpoint_m_s:+.4f}  v {v} m/s ",
            end="",
            file=self.stream,
            flush=True,
        )

    def kept(self, run: RunResult) -> None:
        if self.stream is not None:
            print(f"{self._label}: {run.outcome.status}, kept from before", file=self.stream)

    def done(self, run: RunResult) -> None:
        if self.stream is None:
            return
        if self.live:
            print("\r\033[K", end="", file=self.stream)
        model = run.ident.model if run.ident else None
        what = (
            f"order {model.order}, wn {model.wn_rad_s:.3f} rad/s, zeta {model.zeta:.3f}"
            if model and model.wn_rad_s is not None
            else (f"order {model.order}" if model else run.outcome.reason)
        )
        print(f"{self._label}: {run.outcome.status} ({what}) -> {run.folder}", file=self.stream)


__all__ = ["BusError", "CampaignResult", "ConfigError", "format_summary", "run_campaign"]
