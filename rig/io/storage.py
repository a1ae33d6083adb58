"""Campaign and run folders, and files that are whole or absent: temp file, then rename."""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import functools
import io
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import RunRefusedError, StorageError, one_line

LOCK_FILE = ".lock"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` whole or is left as it was; OS errors become ``StorageError``."""
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 is for the temp file, not the result
        os.replace(tmp, path)
    except OSError as exc:
        raise StorageError(f"cannot write {path}: {one_line(exc)}") from exc
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                Path(tmp).unlink(missing_ok=True)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


class Reserve:
    """Disk space set aside at a run's start for its result files, given back to write them.

    A run whose log fills the disk must still say how it ended: the space its record.csv and
    result.json need is allocated before the first frame (no space, no run) and freed just
    before they are written."""

    def __init__(self, path: Path, nbytes: int) -> None:
        self.path = path
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                try:
                    os.posix_fallocate(fd, 0, nbytes)
                except OSError as exc:
                    if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                        raise
                    os.write(fd, bytes(nbytes))  # a file system without fallocate
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            self.release()
            raise StorageError(
                f"cannot set aside {nbytes // 1024} KiB for the run's files in {path.parent}: "
                f"{one_line(exc)}"
            ) from exc

    def release(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink(missing_ok=True)


@contextlib.contextmanager
def campaign_lock(folder: Path) -> Iterator[None]:
    """One rig per campaign folder: an OS lock on ``<folder>/.lock``, held while the
    campaign runs and released by the kernel when the process ends, however it ends."""
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise StorageError(f"cannot lock {folder}: {one_line(exc)}") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            who = f" (pid {holder})" if holder.isdigit() else ""
            raise RunRefusedError(
                f"{folder}: another rig{who} is running this campaign; wait for it to end"
            ) from None
        with contextlib.suppress(OSError):  # the pid is a courtesy for the message above
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, to_json(data) + "\n")


def to_json(data: Any, indent: int | None = 2) -> str:
    """Strict JSON: a NaN or an infinity becomes null (``json`` would write ``NaN``)."""
    return json.dumps(_finite(data), indent=indent, default=_jsonable, allow_nan=False)


def _finite(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return _finite(value.tolist())
    return value


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_table_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def new_campaign_dir(out: Path, name: str | None = None) -> Path:
    """``<out>/<name or time stamp>``; a name already taken gets a numbered suffix."""
    base = safe_name(name) if name else time.strftime("%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for n in range(1, 1000):
            path = out / (base if n == 1 else f"{base}-{n}")
            try:
                path.mkdir()
                return path
            except FileExistsError:
                continue
    except OSError as exc:
        raise StorageError(f"cannot make a campaign folder in {out}: {os_sentence(exc)}") from exc
    raise StorageError(f"{out}: too many campaigns named {base}")


_OS_SENTENCES = {
    errno.EEXIST: "it exists and is not a folder",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOSPC: "the disk is full",
    errno.EROFS: "the file system is read-only",
    errno.ENOENT: "no such file or folder",
    errno.ENAMETOOLONG: "the name is too long",
}


def os_sentence(exc: OSError) -> str:
    """An OS error as the words a person reads, not ``[Errno 17] File exists: '...'``."""
    said = _OS_SENTENCES.get(exc.errno or 0)
    return said if said is not None else (exc.strerror or one_line(exc)).lower()


def safe_name(text: str) -> str:
    """A folder name from free text: letters, digits, '.', '-' and '_' only, never a path."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")
    return name[:80] or "run"


def run_dir_name(index: int, line_speed_m_min: float) -> str:
    return safe_name(f"{index:02d}_{line_speed_m_min:g}mpm")


def versions() -> dict[str, str]:
    """The packages a result was made with (a copy: the caller may add to it)."""
    return dict(_versions())


@functools.cache
def _versions() -> dict[str, str]:
    """Read once a process: importlib.metadata parses each package's METADATA file (about
    2 ms apiece), and a campaign asks for them at every run."""
    out = {}
    for dist in ("ramprig", "numpy", "scipy", "control", "python-can", "cantools", "canopen",
                 "rerun-sdk", "matplotlib", "sqlalchemy"):  # fmt: skip
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
