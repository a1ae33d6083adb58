"""Records in CSV files: a header row, one sample per row, SI units. The one reader and
writer of them: ``rig identify FILE.csv``, a run's ``record.csv``, ``--resume``. The rig
writes commas; it reads commas, semicolons or tabs, with a decimal comma where the
separator is not one (a spreadsheet's or a drive tool's export in a comma locale).

A CSV holds only numbers; what the run knew besides (how the input behaved between samples,
where its ramp starts, the campaign's identification settings) travels in a sidecar
``<name>.json`` beside it, which ``rig identify`` reads: so ``rig identify <run>/record.csv``
gives the model the campaign gave.
"""

from __future__ import annotations

import csv
import io
import json
import re
import stat
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ident import Record
from rig.core.recorder import RunRecord
from rig.errors import RecordFileError, one_line
from rig.io.storage import atomic_write_text, to_json

RUN_COLUMNS = ("t", "u", "y")
FLAG_COLUMNS = ("saturated",)
SIDECAR_KEYS = ("intersample", "ramp_start_s", "ramp_time_s", "input_final", "ident")


@dataclass(frozen=True)
class CsvLayout:
    """Which columns hold what, and what stands in for a column the file lacks."""

    time_col: str = "t"
    input_col: str = "u"
    output_col: str = "y"
    dt_s: float | None = None
    """Sample interval when the file has no time column."""
    ramp_time_s: float | None = None
    """With ``input_final``: the input is the analytic ramp, not read from the file."""
    input_final: float | None = None
    ramp_start_s: float = 0.0
    intersample: str = "auto"
    """What the input did between samples: auto (from its shape), foh or zoh."""


def sidecar_path(path: Path) -> Path:
    return path.with_suffix(".json")


def write_run_record(path: Path, record: RunRecord, about: dict[str, Any]) -> None:
    """A run's record.csv (t to the microsecond, u and y to 10 significant digits) and its
    sidecar: the record's inter-sample behaviour, ramp and ``about`` (the settings)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    flags = record.saturated is not None and record.saturated.size == len(record)
    w.writerow(RUN_COLUMNS + (FLAG_COLUMNS if flags else ()))
    sat = record.saturated if flags else np.zeros(len(record), dtype=bool)
    for t, u, y, s in zip(record.t_s, record.u, record.y, sat, strict=True):
        row = [f"{t:.6f}", f"{u:.10g}", f"{y:.10g}"]
        w.writerow([*row, int(s)] if flags else row)
    atomic_write_text(path, buf.getvalue())
    moving = np.flatnonzero(record.u != 0)
    start = float(record.t_s[moving[0]]) if moving.size else None
    side = {"intersample": record.intersample, "ramp_start_s": start} | about
    atomic_write_text(sidecar_path(path), to_json(side) + "\n")


def read_sidecar(path: Path) -> dict[str, Any]:
    """What the sidecar of the CSV ``path`` says, or {} without one."""
    side = sidecar_path(path)
    if not side.is_file():
        return {}
    try:
        doc = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RecordFileError(f"{side}: not a record's sidecar: {one_line(exc)}") from None
    if not isinstance(doc, dict):
        raise RecordFileError(f"{side}: not a record's sidecar: not a JSON object")
    return {k: doc[k] for k in SIDECAR_KEYS if k in doc}


def read_run_record(path: Path) -> RunRecord:
    """A run's record.csv as written by ``write_run_record``, with its sidecar."""
    columns, _ = _read_columns(path)
    t, u, y = (_column(path, columns, name, "not a run's record.csv") for name in RUN_COLUMNS)
    saturated = columns.get("saturated")
    return RunRecord(t, u, y, str(read_sidecar(path).get("intersample", "auto")),
                     None if saturated is None else np.asarray(saturated) != 0)  # fmt: skip


@dataclass(frozen=True)
class CsvRecord:
    record: Record
    time_unit: str
    """The unit the file's time column is in (its header's or its units row's; s if it
    says none, or with --dt): the record's times are in s whatever it was."""
    input_unit: str | None = None
    output_unit: str | None = None
    """What the file says the command and the response are in, where it says it: the
    static gain K = 1/a_0 is in output per input unit."""

    def unit_warnings(self) -> list[str]:
        """Command and response in different units: K carries their ratio, not 1 for 1."""
        u, y = self.input_unit, self.output_unit
        if u is None or y is None or u == y:
            return []
        return [f"the command is in {u} and the response in {y}: the gain K = 1/a_0 is in "
                f"{y} per {u}"]  # fmt: skip


TIME_UNITS_S = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6,
                "min": 60.0}  # fmt: skip
"""Units a time column may say it is in, and a second in each: a trace exported in ms read
as s would give a drive a thousand times too slow, without a word."""


def read_csv_record(path: Path, layout: CsvLayout) -> CsvRecord:
    """The record in ``path``; errors name the file, the line and the column."""
    if (layout.ramp_time_s is None) != (layout.input_final is None):
        raise RecordFileError("--ramp-time and --input-final go together: give both or neither")
    columns, units = _read_columns(path)
    time_col, input_col, output_col = (
        _resolve(columns, name) for name in (layout.time_col, layout.input_col, layout.output_col)
    )
    y = _column(path, columns, output_col, "use --output-col")
    unit = "s"
    if layout.dt_s is not None:
        if not (np.isfinite(layout.dt_s) and layout.dt_s > 0):
            raise RecordFileError(f"--dt must be > 0 s, got {layout.dt_s}")
        t = layout.dt_s * np.arange(y.size)
    else:
        t = _column(path, columns, time_col, "use --time-col, or --dt if it has none")
        given = units.get(time_col, "s")
        unit = given.lower()  # "[S]", "MS": no export means megaseconds
        if unit not in TIME_UNITS_S:
            raise RecordFileError(
                f"{path}: column '{time_col}' is in '{given}', not a unit of time rig "
                f"identify knows ({', '.join(TIME_UNITS_S)}); give the time in s, or use --dt"
            )
        if TIME_UNITS_S[unit] != 1.0:
            t = t * TIME_UNITS_S[unit]
    if layout.ramp_time_s is not None:
        assert layout.input_final is not None
        record = Record.with_ramp_input(
            t, y, layout.ramp_time_s, layout.input_final, start_s=layout.ramp_start_s
        )
        return CsvRecord(record, unit, None, units.get(output_col))
    u = _column(
        path,
        columns,
        input_col,
        "use --input-col, or --ramp-time and --input-final if only the response was recorded",
    )
    return CsvRecord(Record(t, u, y, intersample=layout.intersample), unit,
                     units.get(input_col), units.get(output_col))  # fmt: skip


DELIMITERS = (",", ";", "\t")
"""The separators a record may use: the header's own, the one of these it holds most."""


def _delimiter(header_line: str) -> str:
    """The separator the header uses: of ``DELIMITERS`` the one it holds most (a comma for a
    header of one column). Drive tools and spreadsheets in many locales write semicolons, or
    tabs, with a decimal comma; the header, names only, says which without a guess at the
    numbers."""
    counts = {d: header_line.count(d) for d in DELIMITERS}
    best = max(DELIMITERS, key=counts.__getitem__)
    return best if counts[best] else ","


class _Numbers:
    """A cell's number. In a file not separated by commas a comma may be the decimal sign
    (0,005: a spreadsheet's export in a comma locale); the file must then keep to one
    sign, since in such a locale a point groups thousands (1.234 is 1234 there): a cell
    with a point after cells with a comma, or the reverse, is refused, never guessed."""

    def __init__(self, path: Path, delimiter: str, spaced: bool = False) -> None:
        self.path = path
        self.commas = delimiter != ","
        self.hint = f"; {ONE_COLUMN}" if spaced else ""
        self.sign: str | None = None
        """The decimal sign the file has used so far, and the line it first did."""
        self.sign_line = 0

    def __call__(self, cell: str, name: str, line: int) -> float:
        text = cell
        if self.commas:
            sign = "," if "," in cell else "." if "." in cell else None
            if sign is not None and sign != self.sign:
                if self.sign is not None:
                    raise RecordFileError(
                        f"{self.path} line {line}, column '{name}': '{cell.strip()}' has a "
                        f"decimal {_SIGN_NAMES[sign]} where line {self.sign_line} has a "
                        f"decimal {_SIGN_NAMES[self.sign]}; write the file with one of them"
                    )
                self.sign, self.sign_line = sign, line
            if sign == ",":
                text = cell.replace(",", ".")
        try:
            return float(text)
        except ValueError:
            raise RecordFileError(
                f"{self.path} line {line}, column '{name}': '{cell.strip()}' is not a "
                f"number{self.hint}"
            ) from None


_SIGN_NAMES = {",": "comma", ".": "point"}
ONE_COLUMN = "the header is one column: separate its names with commas, semicolons or tabs"


def _one_spaced_column(names: list[str]) -> bool:
    """A header of one column whose name has spaces in it: columns separated by spaces."""
    return len(names) == 1 and len(names[0].split()) > 1


_BRACKETED_UNIT = re.compile(r"[\[(]\s*([^\[\]()]*?)\s*[\])]\s*$")
"""A unit at the end of a column's name: "t [ms]", "Time (s)"."""


def _unit(text: str) -> str:
    """A unit as a header or a units row gives it: "ms", "[ms]", "(ms)" and "t [ms]" alike."""
    found = _BRACKETED_UNIT.search(text)
    return (found.group(1) if found else text).strip()


def _holds_a_number(cell: str) -> bool:
    """Whether any word of the cell is a number: a units row has none ("m/s", "1/min"), a
    row of numbers separated by spaces has several."""
    for word in cell.split():
        try:
            float(word.replace(",", "."))
        except ValueError:
            continue
        return True
    return False


def _read_columns(path: Path) -> tuple[dict[str, array], dict[str, str]]:
    """The file's columns as arrays of floats, parsed row by row: the memory taken is about
    8 bytes a cell, no more than the text itself (a list of strings would take ten times).
    Separated by commas, semicolons or tabs (``_delimiter``). And each column's unit where
    the file gives one: at the end of its name in brackets, or in a units row right under
    the header (a row of no numbers, as measurement software writes)."""
    check_regular_file(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:  # -sig: a BOM is fine
            delimiter = _delimiter(fh.readline())
            fh.seek(0)
            reader = csv.reader(fh, delimiter=delimiter)
            header = next(reader, None)
            if header is None:
                raise RecordFileError(f"{path} is empty; a CSV record needs a header row")
            names = [h.strip() for h in header]
            seen: set[str] = set()
            for name in names:
                if name in seen:
                    raise RecordFileError(
                        f"{path}: the header names column '{name}' twice; rename one"
                    )
                seen.add(name)
            columns = {n: array("d") for n in names}
            units = {n: _unit(n) for n in names if _BRACKETED_UNIT.search(n)}
            targets = [columns[n] for n in names]
            number = _Numbers(path, delimiter, _one_spaced_column(names))
            first = True
            for row in reader:
                if not row or all(not cell.strip() for cell in row):
                    continue
                if first:
                    first = False
                    if len(row) == len(names) and not any(map(_holds_a_number, row)):
                        units |= {n: _unit(c) for n, c in zip(names, row, strict=True)
                                  if c.strip()}  # fmt: skip
                        continue  # the units row
                if len(row) != len(names):
                    raise RecordFileError(
                        f"{path} line {reader.line_num}: {len(row)} fields, the header has "
                        f"{len(names)}"
                    )
                if number.commas:
                    for name, target, cell in zip(names, targets, row, strict=True):
                        target.append(number(cell, name, reader.line_num))
                    continue
                for name, target, cell in zip(names, targets, row, strict=True):
                    try:  # the rig's own records: the plain float, no call a cell
                        target.append(float(cell))
                    except ValueError:
                        number(cell, name, reader.line_num)  # raises, saying why
    except FileNotFoundError:
        raise RecordFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordFileError(f"{path} is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise RecordFileError(f"{path} is not a text (CSV) file") from None
    except csv.Error as exc:
        raise RecordFileError(f"{path}: not readable as CSV: {exc}") from None
    return columns, units


def check_regular_file(path: Path) -> None:
    """Only regular files: /dev/zero or a FIFO would be read for ever, or block."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise RecordFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordFileError(f"{path}: {one_line(exc)}") from None
    if stat.S_ISDIR(mode):
        raise RecordFileError(f"{path} is a folder, not a file")
    if not stat.S_ISREG(mode):
        raise RecordFileError(f"{path} is not a regular file (a device, FIFO or socket)")


def _resolve(columns: dict[str, array], name: str) -> str:
    """The column ``name`` means: itself, else the one column whose name is it with a unit
    after it ("t" finds "t [ms]", "y" finds "y (m/s)")."""
    if name in columns:
        return name
    with_unit = [c for c in columns if _BRACKETED_UNIT.sub("", c).strip() == name]
    return with_unit[0] if len(with_unit) == 1 else name


def _column(path: Path, columns: dict[str, array], name: str, hint: str) -> np.ndarray:
    if name not in columns:
        have = ", ".join(columns) or "none"
        if _one_spaced_column(list(columns)):
            hint = ONE_COLUMN
        raise RecordFileError(f"{path} has no column '{name}' (columns: {have}); {hint}")
    return np.frombuffer(columns[name], dtype=float)  # the array's own buffer, not a copy
