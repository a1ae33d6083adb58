"""The gain schedule: one row per run, the model's figures with their standard errors,
as ``summary.json`` and ``summary.csv``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rig.app.config import BenchConfig
from rig.app.run import RunResult
from rig.io.storage import write_json, write_table_csv

SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"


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
        "gain": model.gain if model else None,
        "wn_rad_s": model.wn_rad_s if model else None,
        "zeta": model.zeta if model else None,
        "t_eq_s": run.ident.t_eq_s if run.ident else None,
        "fit_percent": run.ident.fit.fit_percent if run.ident else None,
        "dL_mm": 1e3 * run.setpoint_m_s * (run.ident.t_eq_s - design) if run.ident else None,
        "delay_s": run.ident.delay_s if run.ident else None,
        "method": run.ident.method if run.ident else None,
        "ramp_time_s": run.ramp_time_s,
        "saturated_samples": run.saturation.samples if run.saturation else 0,
        "rate_limited": run.saturation is not None and run.ident is not None,
        "ramp_runs": len(run.auto_ramp.tries) if run.auto_ramp else 1,
    }
    limit = run.auto_ramp.rate_limit() if run.auto_ramp else None
    row |= {
        "rate_limit_linear_m_s2": limit["linear_up_to_m_s2"] if limit else None,
        "rate_limit_saturated_m_s2": limit["saturated_from_m_s2"] if limit else None,
    }
    unc = run.ident.uncertainty if run.ident else None
    row |= {
        "gain_std": unc.gain_std if unc else None,
        "wn_std_rad_s": unc.wn_std_rad_s if unc else None,
        "zeta_std": unc.zeta_std if unc else None,
        "t_eq_std_s": unc.t_eq_std_s if unc else None,
        "delay_std_s": unc.delay_std_s if unc else None,
    }
    for i in range(bench.campaign.ident.max_order + 1):
        row[f"a{i}"] = model.a[i] if model and i < len(model.a) else None
    return row


def write_summary(
    folder: Path,
    rows: list[dict[str, Any]],
    halted: str | None = None,
    stopped_by: int | None = None,
) -> None:
    """``stopped_by``: the signal that stopped the campaign (its person's own stop), where
    ``halted`` says why in words; a halt without one was the rig's, for a cause a person
    must clear (``halt_to_clear``)."""
    write_json(folder / SUMMARY_JSON, {"runs": rows, "halted": halted, "stopped_by": stopped_by})
    write_table_csv(folder / SUMMARY_CSV, rows)


def _summary(folder: Path) -> dict[str, Any]:
    try:
        doc = json.loads((folder / SUMMARY_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _halted(doc: dict[str, Any]) -> str | None:
    halted = doc.get("halted")
    return halted if isinstance(halted, str) and halted else None


def read_halted(folder: Path) -> str | None:
    """Why the campaign stopped early, as its summary says (None: it did not, or there is
    no readable summary)."""
    return _halted(_summary(folder))


def read_stop(folder: Path) -> tuple[str | None, int | None]:
    """``read_halted`` and the signal that stopped the campaign, as its summary says: what
    a resume with nothing left to run keeps (its runs say neither)."""
    doc = _summary(folder)
    signum = doc.get("stopped_by")
    return _halted(doc), signum if isinstance(signum, int) else None


def halt_to_clear(folder: Path) -> str | None:
    """Why the rig itself stopped the campaign (the drive's rest not confirmed, a drive that
    never came up, another master, a full disk), as its summary says; None when it was not
    halted or was stopped by a signal (a summary from before ``stopped_by``: by its words)."""
    doc = _summary(folder)
    halted = _halted(doc)
    if halted is None:
        return None
    if "stopped_by" in doc:
        return None if doc["stopped_by"] is not None else halted
    return None if halted.startswith("stopped by ") else halted
