"""Campaign and run folders, and files that are whole or absent: temp file, then rename."""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from rig.config import safe_name


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 is for the temp file, not the result
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_jsonable) + "\n")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_record_csv(path: Path, t_s: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "u", "y"])
    for row in zip(t_s, u, y, strict=True):
        w.writerow([f"{row[0]:.6f}", f"{row[1]:.10g}", f"{row[2]:.10g}"])
    atomic_write_text(path, buf.getvalue())


def write_table_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def new_campaign_dir(out: Path, name: str | None = None) -> Path:
    """``<out>/<name or time stamp>``; a name already taken gets a numbered suffix."""
    out.mkdir(parents=True, exist_ok=True)
    base = safe_name(name) if name else time.strftime("%Y%m%d-%H%M%S")
    for n in range(1, 1000):
        path = out / (base if n == 1 else f"{base}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{out}: too many campaigns named {base}")


def run_dir_name(index: int, line_speed_m_min: float) -> str:
    return safe_name(f"{index:02d}_{line_speed_m_min:g}mpm")


def versions() -> dict[str, str]:
    out = {}
    for dist in ("ramprig", "numpy", "scipy", "control", "python-can", "cantools", "rerun-sdk"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
